"""The recorder side of a run: the one thread that owns the MCAP writer (:class:`RunRecorder`).

Every frame, load sample, result, event and status of a run reaches it through the record queue;
it writes them to the segmented MCAP, hands the data to the OS and fsyncs it on schedule
(:class:`daemon.workers.SyncPolicy`), and, when the disk fills or the folder goes, seals what is on
disk and keeps the run (and its live view) going without a recording.
"""
from __future__ import annotations

import logging
import queue
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from daemon.config import RecordingConfig
from daemon.events import Event, EventKind
from daemon.field_messages import FieldUpdate
from daemon.log_images import recorded_image
from daemon.mcap_log import EVENTS_TOPIC, IMAGE_TOPIC, LOAD_TOPIC, RESULTS_TOPIC, STATUS_TOPIC
from daemon.queue_items import (
    EndOfRun,
    RecordFrame,
    RecordItem,
    RecordLoad,
    RecordMetadata,
    RecordResult,
    SetRecording,
    StatusReport,
    UnexpectedItem,
    ViewDrop,
    item_name,
    item_stamp,
)
from daemon.run_summary import RunSummary
from daemon.segments import SegmentedRecorder
from daemon.workers import ByteBudget, SyncPolicy, put_or_count

if TYPE_CHECKING:
    from daemon.field_hook import FieldHook

__all__ = ["RunRecorder"]

logger = logging.getLogger(__name__)


def _same_disk(path: Path | None, folder: Path) -> bool:
    """Whether the file ``path`` (None: no file) is on the file system of ``folder``."""
    if path is None:
        return False
    try:
        return path.resolve().parent.stat().st_dev == folder.stat().st_dev and path.is_file()
    except OSError:
        return False


class RunRecorder:
    """Drains the record queue into the run's :class:`SegmentedRecorder` (the ``recorder`` thread).

    Parameters
    ----------
    recorder : SegmentedRecorder
        The run's MCAP segments; this class is the only writer.
    record_q, view_q : queue.Queue
        The run's record queue (read here) and live-view queue (a recording failure is told there).
    config : RecordingConfig
        The image format and JPEG quality of recorded frames.
    summary : RunSummary
        The counts this side keeps: frames recorded, frames not recorded, unencodable items.
    event : callable
        ``event(kind, source, text)``: logs an event of the run (the recording switched).
    unexpected : callable
        ``unexpected(err)``: reports a queue item no consumer handles (a defect).
    out_dir : Path
        The run's folder (where the MCAP is).
    view_file : Path or None
        The file the live view is saved to; on the disk of ``out_dir``, a full disk ends it too.
    has_view : bool
        Whether the run has a live view.
    """

    def __init__(self, recorder: SegmentedRecorder, *, record_q: queue.Queue, view_q: queue.Queue,
                 config: RecordingConfig, summary: RunSummary,
                 event: Callable[[EventKind, str, str], None],
                 unexpected: Callable[[UnexpectedItem], None], out_dir: Path,
                 view_file: Path | None, has_view: bool) -> None:
        self.recorder = recorder
        self.record_q = record_q
        self.view_q = view_q
        self.config = config
        self.summary = summary
        self.event = event
        self.unexpected = unexpected
        self.out_dir = out_dir
        self.view_file = view_file
        self.has_view = has_view
        #: when the recorder hands its data to the OS and fsyncs it (kill -9 and power cuts)
        self.sync_policy = SyncPolicy()
        #: why the recording stopped (disk full, folder gone), None while it records
        self.recording_error: str | None = None
        #: the full field, whose updates it writes (set once the run has made it)
        self.field: FieldHook | None = None
        #: the bytes of the frames queued for it (``recording.queue_mb``), given back as written
        self.frame_bytes = ByteBudget(int(config.queue_mb * 1e6))

    def record(self) -> None:
        """The one thread that owns the MCAP writer. It hands the data to the OS once the oldest
        of it is half a second old and fsyncs every second (:class:`SyncPolicy`)."""
        policy = self.sync_policy
        while True:
            try:
                item = self.record_q.get(timeout=policy.wait_s(time.monotonic()))
            except queue.Empty:
                item = None
            if isinstance(item, EndOfRun):
                break
            if isinstance(item, RecordFrame):
                self.frame_bytes.give_back(item.nbytes)  # written or not, it leaves the queue
            if item is not None:
                if self.recording_error is None:
                    try:
                        self.write(item)
                        policy.written(item_stamp(item), time.monotonic())
                    except OSError as err:
                        self._recording_failed(err)
                    except UnexpectedItem as err:
                        self.unexpected(err)
                    except (ValueError, TypeError) as err:  # a message that cannot be encoded
                        self.summary.dropped.add("unencodable")
                        print(f"strainwatch: a {item_name(item)} could not be recorded: {err}",
                              file=sys.stderr, flush=True)
                elif isinstance(item, RecordFrame):
                    self.summary.dropped.add("frames_not_recorded")
                elif not isinstance(item, RecordItem):  # not written either way: still a defect
                    self.unexpected(UnexpectedItem("recorder", item))
            now = time.monotonic()
            if self.recording_error is None and (policy.flush_due(now) or policy.fsync_due(now)):
                fsync = policy.fsync_due(now)
                try:
                    self.recorder.sync(fsync=fsync)
                    policy.synced(time.monotonic(), fsync=fsync)
                except OSError as err:
                    self._recording_failed(err)
        if self.recording_error is None:
            try:
                self.recorder.close()
            except OSError as err:
                self._recording_failed(err)
        self._count_recorded()

    def _count_recorded(self) -> None:
        """The summary's recorded counts from what the log files hold."""
        self.summary.frames_recorded = self.recorder.recorded(IMAGE_TOPIC)
        self.summary.load_samples_recorded = self.recorder.recorded(LOAD_TOPIC)

    def _recording_failed(self, err: OSError) -> None:
        """Disk full or folder gone: stop recording, keep what is on disk valid (and indexed),
        keep the view. The counts become what the sealed file holds."""
        self.recording_error = f"{type(err).__name__}: {err}"
        logger.debug("recording failed", exc_info=err)
        written = self.summary.frames_recorded
        try:
            sealed = self.recorder.seal_after_failure()
            kept = (f"{self.recorder.path} is valid and indexed, with what was written whole "
                    f"({sealed.text()})" if sealed is not None else "no segment was open")
        except OSError as err2:
            kept = (f"{self.recorder.path} could not be sealed ({err2}); "
                    f"run `strainwatch recover {self.recorder.path}` once there is space")
        self._count_recorded()
        lost = written - self.summary.frames_recorded
        if lost > 0:  # written to the log, but in the part the full disk cut off
            self.summary.dropped.add("frames_not_recorded", lost)
        drop_view = self.has_view and _same_disk(self.view_file, self.out_dir)
        if drop_view:
            # its file fills the same disk: end it here rather than have it cut anywhere
            view = (f"The live view's file {self.view_file} is on the same disk: it stops here "
                    "(it holds the view up to now; give --rrd PATH on another disk to keep it "
                    "going)")
        else:
            view = "The live view keeps running"
        text = (f"RECORDING STOPPED: {self.recording_error}. {kept}. {view}; free disk space "
                "and start a new run to record again.")
        print(f"strainwatch: {text}", file=sys.stderr, flush=True)
        item = Event.now(EventKind.ERROR, "recorder", text)
        put_or_count(self.view_q, item, self.summary.dropped, "view")
        if drop_view:
            self.view_q.put(ViewDrop())

    def write(self, item) -> None:
        """Write one item of the record queue; :class:`UnexpectedItem` for one it does not handle."""
        rec, cfg = self.recorder, self.config
        match item:
            case RecordFrame(frame=f):
                image = recorded_image(f, cfg.image_format, jpeg_quality=cfg.jpeg_quality)
                if rec.write_image(f.host_time, image):
                    self.summary.frames_recorded += 1
                else:
                    self.summary.frames_not_recorded_while_stopped += 1
            case RecordLoad(sample=s, sync_time=sync_time):
                rec.write_json(LOAD_TOPIC, s.host_time, {
                    "host_time": s.host_time, "sync_time": sync_time, "device_time": s.device_time,
                    "load_n": s.load_n, "position_mm": s.position_mm, "raw": s.raw,
                    "round_trip_s": s.round_trip_s, "late": s.late, "overload": s.overload})
            case RecordResult(result=r):
                rec.write_json(RESULTS_TOPIC, r.host_time, r.to_json())
            case Event():
                rec.write_json(EVENTS_TOPIC, item.host_time, item.to_json())
            case FieldUpdate():
                self.field.write(rec, item)
            case StatusReport(status=status):
                rec.write_json(STATUS_TOPIC, item.host_time, status)
            case RecordMetadata(name=name, data=data):
                rec.add_metadata(name, data)
            case SetRecording(on=on):
                path = rec.open_segment() if on else rec.close_segment()
                self.event(EventKind.RECORDING, "recorder",
                           f"recording {'started' if on else 'stopped'}" + (f": {path}" if path else ""))
            case _:
                raise UnexpectedItem("recorder", item)
