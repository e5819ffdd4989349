"""One run of the daemon: capture, load reader, tracker and sinks, joined by bounded queues.

::

    camera --capture--> record queue ----------------------> recorder (MCAP, every frame)
                   \\--> latest-frame slot --tracker--> record queue, view queue --> Rerun
    load source --load reader--> load history (interpolation) + record queue + view queue

Capture never waits on analysis: the tracker takes the newest frame and counts the frames it
skipped; every frame still goes to the MCAP. The supervisor (``Run.run``) watches every thread: a
thread that fails stops the run cleanly with the error printed and logged as an event.

``Run`` is the supervisor: it owns the capture, load and tracker threads, starts and stops every
thread in order and builds the status; each other concern is a collaborator of its own:
:class:`daemon.run_recorder.RunRecorder` (the ``recorder`` thread and the MCAP),
:class:`daemon.run_view.ViewFeed` (the ``view`` thread, its queue and picture bound),
:class:`daemon.arming.Arming` (when the run is armed, loading already under way),
:class:`daemon.run_watch.RunWatch` (device faults, frames lost, load silent or slow) and
:class:`daemon.run_control.RunControl` (``strainwatch ctl``: tare, reference, mark, snapshot).
"""
from __future__ import annotations

import collections
import dataclasses
import json
import logging
import queue
import shutil
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

from daemon.arming import Arming
from daemon.clock_sync import DeviceClock
from daemon.config import RunConfig
from daemon.control_messages import ControlReply, ControlRequest
from daemon.events import Event, EventKind
from daemon.extensometer_watch import ExtensometerWatch
from daemon.field_hook import FieldHook
from daemon.live_view import LiveView
from daemon.load_history import LoadHistory
from daemon.log_images import ImageSchema
from daemon.measurement import Measurement
from daemon.queue_items import (
    RecordFrame,
    RecordLoad,
    RecordMetadata,
    RecordResult,
    SetRecording,
    StatusReport,
    UnexpectedItem,
    ViewLoad,
)
from daemon.run_control import RunControl
from daemon.run_health import report
from daemon.run_recorder import RunRecorder
from daemon.run_summary import RunSummary, status_line, summary_text
from daemon.run_view import ViewFeed
from daemon.run_watch import RunWatch
from daemon.segments import SegmentedRecorder
from daemon.supervision import SupervisedDevice
from daemon.workers import END, LatestSlot, Worker, put_or_count
from drivers.base import Camera, EndOfStream, LoadSource, TestMachine
from drivers.triggers import Observation

__all__ = ["Run", "RunSummary", "status_line", "summary_text"]

logger = logging.getLogger(__name__)


class Run:
    """Runs one test from open devices to a finalised MCAP (and whatever Rerun sink ``rec`` has)."""

    def __init__(self, config: RunConfig, *, camera: Camera, load_source: LoadSource | None,
                 out_dir: Path, rec=None, max_frames: int | None = None,
                 metadata: dict[str, dict[str, str]] | None = None,
                 progress: Callable[[str], None] | None = None, progress_every_s: float = 2.0,
                 t_start: float | None = None, mapping=None, machine: TestMachine | None = None,
                 view_file: Path | None = None):
        self.config = config
        self.camera = camera
        self.load_source = load_source
        self.max_frames = max_frames if max_frames is not None else config.max_frames
        self.view = (LiveView(rec, arrow_scale=config.display.grid_arrow_scale,
                              specimen=config.specimen) if rec is not None else None)
        self.out_dir = Path(out_dir)
        #: the file the live view is saved to (headless), None when it goes to a viewer
        self.view_file = view_file
        rc = config.recording
        self.recorder = SegmentedRecorder(
            self.out_dir, chunk_size=rc.chunk_size,
            segment_bytes=None if rc.segment_mb is None else int(rc.segment_mb * 1e6),
            segment_seconds=None if rc.segment_minutes is None else 60.0 * rc.segment_minutes,
            image_schema=ImageSchema.for_format(rc.image_format))
        self.summary = RunSummary(mcap_path=self.recorder.path, expects_load=load_source is not None)
        for name, data in (metadata or {}).items():
            self.recorder.add_metadata(name, data)
        self.progress = progress or (lambda line: print(line, file=sys.stderr, flush=True))
        self.progress_every_s = progress_every_s
        self.history = LoadHistory()
        self.device_clock = DeviceClock()
        self.measurement = Measurement(config.tracking, mapping=mapping)
        self.stop_event = threading.Event()
        self._record_q: queue.Queue = queue.Queue(maxsize=20_000)
        self._view_feed = ViewFeed(self.view, summary=self.summary,
                                   display=lambda: self.config.display,  # may change on SIGHUP
                                   test_time=self.test_time, unexpected=self._unexpected)
        self._view_q = self._view_feed.queue
        self._recording = RunRecorder(self.recorder, record_q=self._record_q, view_q=self._view_q,
                                      config=config.recording, summary=self.summary,
                                      event=self.event, unexpected=self._unexpected,
                                      out_dir=self.out_dir, view_file=view_file,
                                      has_view=self.view is not None)
        #: when the recorder hands its data to the OS and fsyncs it (kill -9 and power cuts)
        self.sync_policy = self._recording.sync_policy
        self._slot = LatestSlot()
        self._load_stop = threading.Event()
        self._failed: list[Worker] = []
        #: host time of test time 0 on the viewer's timeline: when the run was set up
        self.t_start = time.monotonic() if t_start is None else t_start
        self._last = {"strain": None, "load": None}
        self._control = RunControl(capacity_n=config.load.capacity_n, last=self._last,
                                   event=self.event, status=self.status,
                                   recording_error=lambda: self.recording_error,
                                   set_recording=self._set_recording, out_dir=self.out_dir)
        self.camera_link = SupervisedDevice(camera, "camera", event=self._device_event,
                                            stop=self.stop_event,
                                            give_up_after_s=config.camera.give_up_after_s)
        self.load_link = (SupervisedDevice(load_source, "load", event=self._device_event,
                                           stop=self.stop_event,
                                           give_up_after_s=config.load.give_up_after_s)
                          if load_source else None)
        self._ext_watch = ExtensometerWatch()
        self._watch = RunWatch(camera, load_source, history=self.history, summary=self.summary,
                               machine=machine, event=self.event, t_start=self.t_start)
        self.notices = self._watch.notices
        self._frame_times: collections.deque[float] = collections.deque(maxlen=2000)
        self._frame_drop_said = -float("inf")
        #: the testing machine the daemon starts once armed (the simulated rig), or None
        self.machine = machine
        self._arming = Arming(self.measurement, self.history, config=config,
                              has_load=load_source is not None, machine=machine, event=self.event)
        #: the full-field strain map beside the extensometer (None: field.enabled is false)
        self.field = FieldHook.for_run(self)
        self._recording.field = self._view_feed.field = self.field

    @property
    def recording_error(self) -> str | None:
        """Why the recording stopped (disk full, folder gone), None while it records."""
        return self._recording.recording_error

    @recording_error.setter
    def recording_error(self, text: str | None) -> None:
        self._recording.recording_error = text

    @property
    def tare_n(self) -> float:
        """The load tared by ``strainwatch ctl tare`` (N), 0 before."""
        return self._control.tare_n

    @tare_n.setter
    def tare_n(self, load_n: float) -> None:
        self._control.tare_n = load_n

    @property
    def armed_at(self) -> float | None:
        """Host time the run was armed (reference settled, load arriving), None before."""
        return self._arming.armed_at

    # --- helpers --------------------------------------------------------------------------
    def test_time(self, host_time: float) -> float:
        return host_time - self.t_start

    def _fail(self, worker: Worker) -> None:
        self._failed.append(worker)
        self.stop_event.set()

    def event(self, kind: EventKind, source: str, text: str, host_time: float | None = None) -> None:
        """Log an event (``/events``, the live view); a ``kind`` not in EventKind is refused."""
        item = Event.now(kind, source, text, host_time)
        logger.debug("event %s from %s: %s", kind, source, text)
        # events are rare and precious: wait for room rather than drop one
        put_or_count(self._record_q, item, self.summary.dropped, "events", timeout=5.0)
        put_or_count(self._view_q, item, self.summary.dropped, "view")

    def _device_event(self, kind: EventKind, source: str, text: str) -> None:
        """A supervisor's fault or reconnection: counted, logged, on the console."""
        self._watch.device_event(kind, source, text)

    # --- threads --------------------------------------------------------------------------
    def _capture(self) -> None:
        try:
            while not self.stop_event.is_set():
                if self.camera.wants_observations:  # a camera triggered on load or strain
                    self.camera.observe(Observation(time_s=self.test_time(time.monotonic()),
                                                    load_n=self._last["load"],
                                                    strain=self._last["strain"]))
                try:
                    frame = self.camera_link.read(timeout=0.25)
                except EndOfStream:
                    self.summary.stop_reason = "end of the recorded or simulated test"
                    self.stop_event.set()
                    break
                self._watch.source_events(self.camera, "camera")
                self.summary.frames_lost = self._watch.frames_lost()
                if frame is None:
                    continue
                self.summary.frames_captured += 1
                if self.summary.frames_captured == 1:
                    self._say_frame_times()
                self._frame_times.append(frame.host_time)
                self._record_frame(frame)
                if self.camera.waits_for_reader:  # a recording: every frame analysed, none skipped
                    if not self._slot.put_when_taken(frame, stop=self.stop_event):
                        break
                else:
                    self._slot.put(frame)
                if self.max_frames is not None and self.summary.frames_captured >= self.max_frames:
                    self.summary.stop_reason = f"{self.max_frames} frames captured"
                    self.stop_event.set()
        finally:
            self._slot.close()

    def _record_frame(self, frame) -> None:
        """Queue a frame for the recorder. Every frame is recorded, unless the frames waiting
        already hold ``recording.queue_mb`` (or the queue is full) for a second: then the disk
        or the encoding cannot keep up, and the frame is counted as not recorded and said (at
        most one event a second), rather than memory growing without bound."""
        item = RecordFrame(frame)
        budget = self._recording.frame_bytes
        if budget.take(item.nbytes, timeout=1.0):
            if put_or_count(self._record_q, item, self.summary.dropped, "frames_not_recorded",
                            timeout=1.0):
                return
            budget.give_back(item.nbytes)
        else:
            self.summary.dropped.add("frames_not_recorded")
        now = time.monotonic()
        if now - self._frame_drop_said >= 1.0:
            self._frame_drop_said = now
            n = self.summary.dropped.snapshot().get("frames_not_recorded", 0)
            self.event(EventKind.FAULT, "recorder",
                       f"frame {frame.index} not recorded ({n} so far): the recorder is "
                       f"{budget.held / 1e6:.0f} MB behind (recording.queue_mb "
                       f"{self.config.recording.queue_mb:g}); the disk or the "
                       f"{self.config.recording.image_format} encoding cannot keep up")

    def _say_frame_times(self) -> None:
        """Where the frames' times come from, once, in the log and on the console; a time the
        driver had to assume is a warning."""
        source = self.camera.describe().get("time_source")
        if not source:
            return
        assumed = str(source).startswith("ASSUMED")
        self.event(EventKind.WARNING if assumed else EventKind.FRAME_TIMES, "camera",
                   f"frame times: {source}")
        if assumed:
            print(f"strainwatch: WARNING: camera: frame times: {source}", file=sys.stderr, flush=True)
        else:
            print(f"strainwatch: camera: frame times from {source}", flush=True)

    def _load_reader(self) -> None:
        src, link = self.load_source, self.load_link
        assert src is not None and link is not None
        while True:
            # After the stop, keep draining until the source has nothing more: no sample lost.
            stopping = self._load_stop.is_set()
            try:
                sample = link.read(timeout=0.0 if stopping else 0.2)
            except EndOfStream as end:  # a finite source (the simulated UTM) has said all
                self._watch.source_events(src, "load")
                self.event(EventKind.END, "load", f"load source finished: {end}")
                return
            self._watch.source_events(src, "load")
            if sample is None:
                if stopping:
                    return
                continue
            sync_time = sample.host_time
            if sample.device_time is not None:
                # The device's own clock, mapped onto ours, beats the receipt stamp (which carries
                # transmission and scheduling delays); never later than the receipt, though.
                self.device_clock.add(sample.device_time, sample.host_time)
                mapped = self.device_clock.host_time(sample.device_time)
                if mapped is not None:
                    sync_time = min(mapped, sample.host_time)
            synced = dataclasses.replace(sample, host_time=sync_time)
            self.history.append(synced, receipt_time=sample.host_time, epoch=self.device_clock.resets)
            self.summary.load_samples += 1
            self._last["load"] = sample.load_n
            put_or_count(self._record_q, RecordLoad(sample, sync_time), self.summary.dropped,
                         "load_samples", timeout=1.0)
            put_or_count(self._view_q, ViewLoad(synced), self.summary.dropped, "view")

    def _tracker(self) -> None:
        failures = 0
        while True:
            frame = self._slot.get(timeout=0.25)
            if frame is END:
                return
            if frame is None:
                continue
            if self.load_source is not None and self._load_expected(frame.host_time):
                # The load at the frame needs the sample after it; it arrives within ~1/rate (a
                # machine that waits for us at every frame waits for this too, however long).
                paced = self.machine is not None and self.machine.paces_frames
                self.history.wait_beyond(frame.host_time, timeout=10.0 if paced else 0.5)
            if self._control.reference_requested.is_set():
                self._control.reference_requested.clear()
                self.measurement.reset()
                if self.field is not None:
                    self.field.reset()
                self.event(EventKind.REFERENCE, "daemon", f"frame {frame.index} is the new reference")
            load = self.history.at(frame.host_time, clock_fit=self.device_clock.fit,
                                   epoch=self.device_clock.resets)
            if self.machine is not None:
                self.machine.frame_measured(frame.index)  # a lock-step rig may move on now
            try:
                result = self.measurement.measure(frame, load,
                                                  test_time=self.test_time(frame.host_time),
                                                  tare_n=self.tare_n)
            except Exception as err:  # one bad frame must not end a test; many in a row do
                failures += 1
                self.event(EventKind.ERROR, "tracker", f"frame {frame.index} not analysed: "
                           f"{type(err).__name__}: {err}")
                if failures >= 10:
                    raise
                continue
            failures = 0
            while self.measurement.notes:
                self.event(EventKind.REFERENCE, "tracker", self.measurement.notes.pop(0))
            if self.armed_at is None:
                self._arming.check(frame, result)
            self.summary.frames_analysed += 1
            if result.extensometer is not None:
                self._last["strain"] = result.extensometer.strain
                self._control.strains.add(frame.host_time, self._last["strain"])
                self._ext_watch.band_sizes = self.measurement.band_sizes
                for kind, text in self._ext_watch.see(frame.index, result.extensometer):
                    report(self.event, self._watch.notices, "extensometer", (kind, text),
                           time.monotonic())
            self._control.last_frame = (frame, result)
            if self.field is not None and self.measurement.reference_ready:
                self.field.offer(frame, result.test_time)
            put_or_count(self._record_q, RecordResult(result), self.summary.dropped, "results",
                         timeout=1.0)
            self._view_feed.offer(frame, result)

    def _load_expected(self, t: float) -> bool:
        """Whether a sample beyond ``t`` may still come soon: not while the load source is being
        reopened, nor when it has been silent for a while (the frame then has no load)."""
        latest = self.history.latest_time
        return (self.load_link is not None and self.load_link.healthy and latest is not None
                and t - latest < 2.0)

    def _record(self) -> None:
        """The ``recorder`` thread (:meth:`RunRecorder.record`)."""
        self._recording.record()

    def _write(self, item) -> None:
        """Write one record item (:meth:`RunRecorder.write`)."""
        self._recording.write(item)

    def _draw(self, item) -> None:
        """Show one view item (:meth:`ViewFeed.draw`)."""
        self._view_feed.draw(item)

    def _unexpected(self, err: UnexpectedItem) -> None:
        """A queue item no consumer handles (a defect): counted, on the console, in the log."""
        self.summary.dropped.add("unexpected")
        logger.debug("unexpected queue item: %r", err.item)
        print(f"strainwatch: {err}", file=sys.stderr, flush=True)
        self.event(EventKind.ERROR, "daemon", str(err))

    # --- supervisor -----------------------------------------------------------------------
    def run(self) -> RunSummary:
        # stamped at the run's start, before the devices opened: it comes first in the log
        self.event(EventKind.START, "daemon", "run started", host_time=self.t_start)
        for warning in self.measurement.coverage_warnings():
            print(f"strainwatch: calibration coverage: {warning}", file=sys.stderr, flush=True)
            self.event(EventKind.WARNING, "calibration", warning)
        workers = {"recorder": Worker("recorder", self._record, self._fail)}
        if self.view is not None:
            workers["view"] = Worker("view", self._view_feed.show, self._fail)
        workers["tracker"] = Worker("tracker", self._tracker, self._fail)
        if self.load_source is not None:
            workers["load"] = Worker("load", self._load_reader, self._fail)
        workers["capture"] = Worker("capture", self._capture, self._fail)
        if self.field is not None:
            self.field.start()
        for name, w in workers.items():
            if name == "capture":
                self._wait_for_load()
            w.start()
        last_report = time.monotonic()
        try:
            while not self.stop_event.wait(0.2):
                self._watch.watch_load()
                if time.monotonic() - last_report >= self.progress_every_s:
                    last_report = time.monotonic()
                    self._watch.watch_rates_and_losses()
                    status = self.status()
                    self.progress(status_line(status))
                    put_or_count(self._record_q, StatusReport(status), self.summary.dropped, "status")
                    put_or_count(self._view_q, StatusReport(status), self.summary.dropped, "view")
        except KeyboardInterrupt:
            self.summary.stop_reason = "interrupted"
        self.stop_event.set()
        if self._failed:
            w = self._failed[0]
            self.summary.error = f"{w.name} thread failed: {type(w.error).__name__}: {w.error}"
            self.summary.stop_reason = self.summary.stop_reason or "error"
            print(f"strainwatch: {self.summary.error}\n{w.error_trace}", file=sys.stderr, flush=True)
            self.event(EventKind.ERROR, w.name, self.summary.error)
        self._shutdown(workers)
        return self.summary

    def _wait_for_load(self, timeout: float = 15.0) -> None:
        """Start capturing once the load source talks, so the first frame has a load beside it."""
        if self.load_source is None:
            return
        deadline = time.monotonic() + timeout
        while self.history.latest_time is None and not self.stop_event.is_set():
            if time.monotonic() > deadline:
                self.event(EventKind.WARNING, "load", f"no load sample within {timeout:.0f} s of opening the "
                           "load source; recording frames anyway (check the port, baud rate, profile)")
                return
            time.sleep(0.02)

    def stop(self, reason: str = "stop requested") -> None:
        if not self.stop_event.is_set():
            self.summary.stop_reason = self.summary.stop_reason or reason
        self.stop_event.set()

    def _shutdown(self, workers: dict[str, Worker]) -> None:
        # Order matters: no frame, load or result that arrived may miss the recorder.
        if self.machine is not None:
            self.machine.stopping()
        workers["capture"].join(timeout=10)
        workers["tracker"].join(timeout=30)
        if self.field is not None:
            self.field.close()
        if "load" in workers:
            self._load_stop.set()
            workers["load"].join(timeout=10)
        self._watch.watch_load()
        self._watch.watch_rates_and_losses()  # the last frames lost, before the stop event
        self.summary.longest_load_gap_s = self._watch.load_silence.longest_s
        self.event(EventKind.STOP, "daemon", f"run stopped: {self.summary.stop_reason or 'stop requested'}")
        self.summary.frames_skipped_by_analysis = self._slot.skipped
        self.summary.extensometer = self._ext_watch.summary()
        self.summary.last_strain = self._last["strain"]
        self.summary.mcap_path = self.recorder.path
        # what the devices say of themselves at the end (a camera's frames exposed, dropped)
        lost = self.summary.frames_lost
        self._record_q.put(RecordMetadata("strainwatch.devices_end", {
            "camera": json.dumps(self.camera.describe(), default=str),
            "frames_lost": json.dumps({**dataclasses.asdict(lost), "total": lost.total}),
            "load": json.dumps(self.load_source.describe(), default=str)
            if self.load_source is not None else "none"}))
        if self.machine is not None:
            # the machine's whole schedule (a simulated rig's truth at every instant)
            self._record_q.put(RecordMetadata("strainwatch.machine",
                                              {"description": json.dumps(self.machine.describe())}))
        self._record_q.put(END)
        workers["recorder"].join()
        try:
            self.summary.recording_error = self.recording_error
        finally:
            if "view" in workers:
                self._view_q.put(END)
                workers["view"].join(timeout=30)
            self.summary.wall_s = time.monotonic() - self.t_start
            stuck = [n for n, w in workers.items() if w.is_alive()]
            if stuck and self.summary.error is None:
                self.summary.error = f"threads did not stop in time: {', '.join(stuck)}"

    def status(self) -> dict[str, Any]:
        """Everything a user asks about a running test, as one JSON-able dict."""
        s, now = self.summary, time.monotonic()
        # rates over the last two seconds, whoever asks and however often
        load_rate = self.history.rate_hz(now, 2.0)
        frame_rate = sum(1 for t in list(self._frame_times) if t > now - 2.0) / 2.0
        fit = self.device_clock.fit
        try:
            disk_free_mb = shutil.disk_usage(self.out_dir).free / 1e6
        except OSError:
            disk_free_mb = None
        return {
            "host_time": now, "uptime_s": now - self.t_start,
            "frames_captured": s.frames_captured, "frames_recorded": s.frames_recorded,
            "frames_analysed": s.frames_analysed, "frames_skipped_by_analysis": self._slot.skipped,
            "dropped": s.dropped.snapshot(), "frame_rate_hz": frame_rate,
            "load_samples": s.load_samples, "load_rate_hz": load_rate,
            "load_n": self._last["load"], "tare_n": self.tare_n, "strain": self._last["strain"],
            "clock_fit": None if fit is None else {
                "a": fit[0], "b": fit[1], "samples": self.device_clock.fit_samples,
                "span_s": self.device_clock.fit_span_s},
            "queue_record": self._record_q.qsize(), "queue_view": self._view_q.qsize(),
            "disk_free_mb": disk_free_mb, "recording": self.recorder.recording,
            "segment": str(self.recorder.path) if self.recorder.recording else None,
            "frames_lost": {**dataclasses.asdict(s.frames_lost), "total": s.frames_lost.total},
            "no_load_s": self._watch.load_silence.silent_for(now),
            "restarts": s.restarts,
            "last_error": self._last_error(),
        }

    def _last_error(self) -> str | None:
        """The recording's failure, else a device being reopened now, else the last fault."""
        if self.recording_error:
            return self.recording_error
        for name, link in (("camera", self.camera_link), ("load", self.load_link)):
            if link is not None and not link.healthy:
                return f"{name}: {link.last_error} (reconnecting)"
        return self._watch.last_fault

    # --- control (strainwatch ctl ...) ----------------------------------------------------
    def control(self, request: ControlRequest) -> ControlReply:
        """Answer one control request (called from the control socket's thread)."""
        return self._control.answer(request)

    def _set_recording(self, on: bool) -> None:
        """Ask the recorder to open (``on``) or close a segment (ctl start, ctl stop)."""
        put_or_count(self._record_q, SetRecording(on), self.summary.dropped, "control", timeout=5.0)

    def reload(self, new: RunConfig) -> tuple[list[str], list[str]]:
        """Apply the runtime-safe part of a changed config (SIGHUP); refuse the rest, with reasons."""
        applied, refused = [], []
        for section in RunConfig.model_fields:
            if getattr(new, section) == getattr(self.config, section):
                continue
            if section == "display" or section == "field" and FieldHook.reloadable(
                    self.config.field, new.field):
                applied.append(section)
            else:
                refused.append(f"{section} (needs a restart: it sets up devices, the reference "
                               "or the recording)")
        if applied:
            self.config = self.config.model_copy(update={
                "display": new.display, "field": new.field if "field" in applied else self.config.field})
            if self.view is not None:
                self.view.arrow_scale = new.display.grid_arrow_scale
        text = (f"config reloaded: applied {', '.join(applied) or 'nothing'}"
                + (f"; refused {'; '.join(refused)}" if refused else ""))
        self.event(EventKind.CONFIG, "daemon", text)
        return applied, refused

