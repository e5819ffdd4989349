"""The MCAP recording of a run: one channel per stream, log time on the host clock.

Channels (``docs/log-schema.md`` has every field, unit and clock)
--------
``/camera/image``        every frame, in the recording's ``image_format`` (:mod:`daemon.log_images`):
                         foxglove.RawImage (protobuf; ``raw``, the default: the pixels, mono8 or
                         mono16 little-endian) or foxglove.CompressedImage (``png``, lossless, or
                         ``jpeg``). One schema per file, chosen when it is opened.
``/load``                JSON — every raw load sample: host_time (receipt), sync_time (device clock
                         mapped onto the host clock, or the receipt stamp), device_time, load_n,
                         position_mm, raw.
``/results``             JSON — per analysed frame: load at the frame, extensometer, dots, points.
``/events``              JSON — start, armed, stop, faults, reconnections, marks, with their source.
``/status``              JSON — the daemon's status every two seconds (rates, queues, disk, errors).
``/log``                 foxglove.Log — every event again, for viewers' log panels.
``/camera/annotations``  foxglove.ImageAnnotations — per analysed frame, the live view's drawing
                         (points by status, displacements, extensometer and its strain, dots).
``/camera/overlay``      foxglove.CompressedImage — the same drawing as a transparent PNG (Rerun).
``/plot/load``           strainwatch.plot.Load (protobuf) — every load sample, to plot.
``/plot/strain``         strainwatch.plot.Strain (protobuf) — per analysed frame: load, strains (%).
``/field``               strainwatch.field.FieldUpdate (protobuf) — every full-field update: per
                         grid point x, y, u, v, exx, eyy, exy, zncc, status (packed arrays).

The JSON channels are what strainwatch's readers use; the protobuf ones after ``/camera/image`` are
written from the same payloads, for Foxglove and Rerun (whose MCAP importer decodes protobuf and
leaves JSON as raw bytes). Each file gets ``<stem>.rbl`` beside it: the Rerun layout for
``rerun run.mcap run.rbl``.

Log times are host CLOCK_MONOTONIC stamps shifted by one fixed offset to the Unix epoch (measured
once when the file is opened and stored in the metadata ``strainwatch.clock``), so viewers show
wall-clock dates while the order and spacing of all streams stays that of the monotonic clock.
Publish times are the log times, except on ``/load`` and ``/plot/load``: the sample's sync_time.
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import time
import warnings
from pathlib import Path
from typing import Any, Callable, Iterator

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Log_pb2 import Log
from google.protobuf.message import DecodeError
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from daemon.field_messages import FieldUpdateMessage
from daemon.log_messages import PlotLoad, PlotStrain, event_log, plot_load, plot_strain
from daemon.log_images import ImageSchema, LoggedImage
from daemon.chunk_level import use_fast_chunks
from daemon.log_overlay import image_annotations, overlay_from_result, overlay_png
from daemon.log_schemas import EVENT_SCHEMA, LOAD_SCHEMA, RESULT_SCHEMA, STATUS_SCHEMA
from daemon.mcap_seal import LogFile, SealedLog, seal_log
from drivers.image_files import ImageFileError

# Re-exported: the limits, the problem types and McapFileError are part of this module's API.
from daemon.mcap_read import (CHUNK_SIZE_LIMIT, MAGIC, RECORD_SIZE_LIMIT, LogMessage,  # noqa: F401
                              McapFileError, McapScan, ProblemKind, ReadProblem, log_time_text,
                              metadata_records)

# chunks at zstd level 1, not the writer's 3: a 5 Mpx raw frame costs 5 ms, not 19 (chunk_level)
use_fast_chunks()

IMAGE_TOPIC = "/camera/image"
LOAD_TOPIC = "/load"
RESULTS_TOPIC = "/results"
EVENTS_TOPIC = "/events"
STATUS_TOPIC = "/status"
MCAP_MAGIC = MAGIC

LOG_TOPIC = "/log"
ANNOTATIONS_TOPIC = "/camera/annotations"
OVERLAY_TOPIC = "/camera/overlay"
PLOT_LOAD_TOPIC = "/plot/load"
PLOT_STRAIN_TOPIC = "/plot/strain"
FIELD_TOPIC = "/field"
#: JSON channels and their schemas (daemon.log_schemas)
JSON_SCHEMAS = {LOAD_TOPIC: LOAD_SCHEMA, RESULTS_TOPIC: RESULT_SCHEMA, EVENTS_TOPIC: EVENT_SCHEMA,
                STATUS_TOPIC: STATUS_SCHEMA}
#: ``/camera/image``'s message type by the file's image schema (chosen when it is opened)
IMAGE_TYPES = {schema: schema.message_type for schema in ImageSchema}
#: the other protobuf channels and their message types, in the order they are registered (after
#: ``/camera/image``)
PROTOBUF_TYPES = {LOG_TOPIC: Log, ANNOTATIONS_TOPIC: ImageAnnotations,
                  OVERLAY_TOPIC: CompressedImage, PLOT_LOAD_TOPIC: PlotLoad,
                  PLOT_STRAIN_TOPIC: PlotStrain, FIELD_TOPIC: FieldUpdateMessage}


class McapRecorder:
    """Writes one run to an MCAP file. Not thread-safe: one writer thread owns it."""

    def __init__(self, path: str | Path, *, chunk_size: int = 4 * 1024 * 1024,
                 image_schema: ImageSchema = ImageSchema.RAW, viewer_layout: bool = True,
                 layout_in_child: bool = False, clock_offset_s: float | None = None) -> None:
        """``image_schema``: the schema of ``/camera/image`` (``ImageSchema.for_format`` of the
        recording format); every frame written must have it. ``viewer_layout``: also write
        ``<stem>.rbl`` beside the file, the Rerun layout for ``rerun run.mcap run.rbl`` (see
        :mod:`daemon.log_blueprint`); by a child process with ``layout_in_child`` (a run's
        later segments: the Rerun SDK keeps what each layout it writes costs).
        ``clock_offset_s``: the monotonic-to-Unix offset to use (a re-analysis keeps its source
        run's log times); by default the one measured now."""
        self.path = Path(path)
        self.image_schema = image_schema
        self._file = LogFile(self.path)  # unbuffered: tell() is what the file holds
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="strainwatch")
        self.clock_offset_s = (time.time() - time.monotonic() if clock_offset_s is None
                               else float(clock_offset_s))
        self._writer.add_metadata("strainwatch.clock", {
            "monotonic_to_unix_offset_s": repr(self.clock_offset_s),
            "note": "log_time = (host CLOCK_MONOTONIC + offset) * 1e9"})
        self._channel: dict[str, int] = {}
        # one schema record per message type: with png or jpeg, one for both image channels;
        # the RawImage schema only in a file whose frames are raw
        schema_ids: dict[type, int] = {}
        for topic, message_type in {IMAGE_TOPIC: image_schema.message_type, **PROTOBUF_TYPES}.items():
            if message_type not in schema_ids:
                schema_ids[message_type] = register_schema(self._writer, message_type)
            self._channel[topic] = self._writer.register_channel(topic, "protobuf",
                                                                 schema_ids[message_type])
        for topic, schema in JSON_SCHEMAS.items():
            sid = self._writer.register_schema(schema["title"], "jsonschema",
                                               json.dumps(schema).encode())
            self._channel[topic] = self._writer.register_channel(topic, "json", sid)
        self._seq: dict[int, int] = {}
        self.counts = dict.fromkeys(self._channel, 0)
        self._last_event_time = -float("inf")
        #: (width, height) of the last frame written: the size of the overlay drawn over it
        self._image_size: tuple[int, int] | None = None
        self._closed = False
        self.synced_offset = self.complete_offset = 0
        self.sync()  # header, metadata and schemas are on disk before the first frame
        if viewer_layout:
            from daemon.log_blueprint import write_layout

            write_layout(self.path, in_child=layout_in_child)

    def _log_ns(self, host_time: float) -> int:
        return int(round((host_time + self.clock_offset_s) * 1e9))

    def _add(self, topic: str, host_time: float, data: bytes, *,
             publish_time: float | None = None) -> None:
        channel = self._channel[topic]
        seq = self._seq.get(channel, 0)
        self._seq[channel] = seq + 1
        t = self._log_ns(host_time)
        self._writer.add_message(channel_id=channel, log_time=t, sequence=seq, data=data,
                                 publish_time=t if publish_time is None else self._log_ns(publish_time))
        self.counts[topic] += 1
        # The writer emits a chunk whole once it is full: the file now ends on a record boundary.
        self.complete_offset = self._file.tell()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})
        self.complete_offset = self._file.tell()

    def write_image(self, host_time: float, image: LoggedImage, *, frame_id: str = "camera") -> None:
        """Write a frame to ``/camera/image``.

        Raises
        ------
        ValueError
            If ``image`` does not have the file's image schema (``image_schema``).
        """
        if image.schema is not self.image_schema:
            raise ValueError(f"a {image.schema.value} frame cannot be written to {self.path}, whose "
                             f"{IMAGE_TOPIC} channel is {self.image_schema.value} (one schema per "
                             "file, chosen by the recording format when it was opened)")
        self._add(IMAGE_TOPIC, host_time, image.serialized(self._log_ns(host_time), frame_id))
        self._image_size = image.size

    def write_protobuf(self, topic: str, host_time: float, message) -> None:
        """Write a protobuf ``message`` (of the channel's registered type) to ``topic``."""
        self._add(topic, host_time, message.SerializeToString())

    def write_json(self, topic: str, host_time: float, payload: dict[str, Any]) -> None:
        """Write ``payload`` to the JSON channel ``topic``, and what viewers show of it to the
        protobuf channels made from that channel (``/log``, ``/plot/*``, ``/camera/annotations``
        and ``/camera/overlay``)."""
        sync_time = payload.get("sync_time") if topic == LOAD_TOPIC else None
        if isinstance(sync_time, bool) or not isinstance(sync_time, (int, float)):
            sync_time = None
        if topic == EVENTS_TOPIC:
            # Events come from several threads, each stamped when it happened (a device event by
            # the device's thread, "armed" at its frame): the log time never goes back on the
            # channel, and the event's own instant is its publish time (and its host_time).
            sync_time = host_time
            host_time = self._last_event_time = max(host_time, self._last_event_time)
        self._add(topic, host_time, json.dumps(payload, separators=(",", ":"), allow_nan=False).encode(),
                  publish_time=sync_time)
        if topic == LOAD_TOPIC:
            msg = plot_load(payload)
            if msg is not None:
                self._add(PLOT_LOAD_TOPIC, host_time, msg.SerializeToString(), publish_time=sync_time)
        elif topic == EVENTS_TOPIC:
            self._add(LOG_TOPIC, host_time, event_log(payload, self._log_ns(sync_time)).SerializeToString(),
                      publish_time=sync_time)
        elif topic == RESULTS_TOPIC:
            self._write_result_views(host_time, payload)

    def _write_result_views(self, host_time: float, result: dict[str, Any]) -> None:
        msg = plot_strain(result)
        if msg is not None:
            self._add(PLOT_STRAIN_TOPIC, host_time, msg.SerializeToString())
        overlay = overlay_from_result(result)
        if overlay.empty:
            return
        self._add(ANNOTATIONS_TOPIC, host_time,
                  image_annotations(overlay, self._log_ns(host_time)).SerializeToString())
        if self._image_size is not None:  # the frame comes first: its result is measured on it
            msg = CompressedImage(frame_id="camera", data=overlay_png(overlay, *self._image_size),
                                  format="png")
            msg.timestamp.FromNanoseconds(self._log_ns(host_time))
            self._add(OVERLAY_TOPIC, host_time, msg.SerializeToString())

    def sync(self, *, fsync: bool = True) -> None:
        """Close the chunk in progress and hand it to the OS (a ``kill -9`` after this loses
        nothing written before it) and, with ``fsync``, to the disk (nor does a power cut).
        ``strainwatch recover`` gets it all back even without the summary."""
        self._writer.flush()
        self.complete_offset = self._file.tell()
        if fsync:
            os.fsync(self._file.fileno())
            self.synced_offset = self.complete_offset

    def seal_after_failure(self) -> SealedLog:
        """After a write failed (disk full): cut the file back to the end of the last chunk written
        whole and end it with its summary and index (:func:`daemon.mcap_seal.seal_log`): a valid,
        indexed MCAP that any reader opens. ``counts`` become what the file holds."""
        if self._closed:
            raise OSError(f"{self.path} is already closed")
        self._closed = True
        try:
            sealed = seal_log(self._file.fileno(), self.path, end=self.complete_offset)
        finally:
            with contextlib.suppress(OSError):
                self._file.close()
        self.counts = {**{topic: 0 for topic in self.counts}, **sealed.messages}
        return sealed

    def close(self) -> None:
        """Finish the file: write the summary and index, then close it. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()


_SEGMENT = re.compile(r"^run(?:-(\d{4,}))?\.mcap$")


def segment_path(folder: Path, index: int) -> Path:
    """Segment ``index`` of a run: ``run.mcap``, then ``run-0001.mcap``, ``run-0002.mcap``..."""
    return folder / ("run.mcap" if index == 0 else f"run-{index:04d}.mcap")


def run_files(path: str | Path) -> list[Path]:
    """The MCAP files of a run, in order: a file as itself, or the segments in a run's folder."""
    path = Path(path)
    if path.is_dir():
        found = [(int(m.group(1) or 0), p) for p in path.iterdir()
                 if (m := _SEGMENT.match(p.name)) and p.is_file()]
        if not found:
            raise FileNotFoundError(f"{path} holds no run.mcap or run-NNNN.mcap segments")
        return [p for _, p in sorted(found)]
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist; give a run.mcap or the folder of a run")
    if not path.is_file():
        raise FileNotFoundError(f"{path} is not a regular file (a pipe or a device?); give a "
                                "run.mcap or the folder of a run")
    return [path]


def warn_problem(problem: ReadProblem) -> None:
    """The default ``on_problem``: a :class:`LogReadWarning` (printed once per distinct problem)."""
    warnings.warn(str(problem), LogReadWarning, stacklevel=4)


class LogReadWarning(UserWarning):
    """Damage found in a log read without an ``on_problem`` callback (the message says where)."""


#: Undecodable messages reported one by one per topic and file; the rest are counted in one line.
_TOLD_PER_TOPIC = 3
_JSON_TOPICS = (LOAD_TOPIC, RESULTS_TOPIC, EVENTS_TOPIC, STATUS_TOPIC)
_IMAGE_SCHEMAS = {schema.value: schema for schema in ImageSchema}
_COMPRESSED = ImageSchema.COMPRESSED.value
_SKIP = object()


class _Decoder:
    """Decodes one file's messages, checking that strainwatch's topics carry what they should:
    a wrong schema is reported once per channel, undecodable messages a few times per topic."""

    def __init__(self, path: Path, report: Callable[[ReadProblem], None]) -> None:
        self.path, self.report = path, report
        self._channel_ok: dict[int, bool] = {}
        self._bad: dict[str, int] = {}

    def _channel_fits(self, lm: LogMessage) -> bool:
        ch = lm.channel
        ok = self._channel_ok.get(ch.id)
        if ok is None:
            schema = lm.schema.name if lm.schema is not None else "none"
            want = None
            if ch.topic in _JSON_TOPICS and ch.message_encoding != "json":
                want = "JSON"
            elif ch.topic == IMAGE_TOPIC and (ch.message_encoding != "protobuf"
                                              or schema not in _IMAGE_SCHEMAS):
                want = f"{' or '.join(_IMAGE_SCHEMAS)} (protobuf)"
            ok = self._channel_ok[ch.id] = want is None
            if not ok:
                self.report(ReadProblem(self.path, lm.offset, ProblemKind.WRONG_SCHEMA,
                                        f"channel {ch.topic} has schema {schema[:60]!r} with "
                                        f"encoding {ch.message_encoding[:30]!r}, not {want}",
                                        "its messages are skipped"))
        return ok

    def _undecodable(self, lm: LogMessage, why: str) -> object:
        topic = lm.channel.topic
        n = self._bad[topic] = self._bad.get(topic, 0) + 1
        if n <= _TOLD_PER_TOPIC:
            self.report(ReadProblem(self.path, lm.offset, ProblemKind.BAD_MESSAGE,
                                    f"a {topic} message at log time "
                                    f"{log_time_text(lm.message.log_time)} {why}",
                                    "that message is skipped"
                                    + (" (further ones on this topic are counted at the end)"
                                       if n == _TOLD_PER_TOPIC else "")))
        return _SKIP

    def decode(self, lm: LogMessage) -> object:
        if not self._channel_fits(lm):
            return _SKIP
        data = lm.message.data
        if lm.channel.message_encoding == "json":
            try:
                value = json.loads(data)
            except (ValueError, RecursionError) as err:
                return self._undecodable(lm, f"is not valid JSON ({type(err).__name__})")
            if lm.channel.topic in _JSON_TOPICS and not isinstance(value, dict):
                return self._undecodable(lm, f"holds a JSON {type(value).__name__}, not an object")
            return value
        if lm.channel.topic == IMAGE_TOPIC:  # the channel fits: one of the image schemas
            message_type = _IMAGE_SCHEMAS[lm.schema.name].message_type
            msg = self._protobuf(lm, message_type)
            if msg is _SKIP:
                return msg
            try:
                return LoggedImage.from_message(msg)
            except ImageFileError as err:
                return self._undecodable(lm, f"is {err}")
        if lm.schema is not None and lm.schema.name == _COMPRESSED:
            return self._protobuf(lm, CompressedImage)
        return data

    def _protobuf(self, lm: LogMessage, message_type: type) -> object:
        msg = message_type()
        try:
            msg.ParseFromString(lm.message.data)
        except (DecodeError, ValueError, RuntimeError) as err:
            return self._undecodable(lm, f"is not a valid {message_type.__name__} "
                                     f"({type(err).__name__})")
        return msg

    def finish(self) -> None:
        for topic, n in sorted(self._bad.items()):
            if n > _TOLD_PER_TOPIC:
                self.report(ReadProblem(self.path, None, ProblemKind.BAD_MESSAGE,
                                        f"{n} {topic} messages in all could not be decoded",
                                        f"they are skipped ({n - _TOLD_PER_TOPIC} more than "
                                        "listed above)"))


def read_messages(path: str | Path, topics: list[str] | None = None, *,
                  on_problem: Callable[[ReadProblem], None] | None = None
                  ) -> Iterator[tuple[str, int, Any]]:
    """Yield ``(topic, log_time_ns, decoded)`` from a run (a file, or a folder of segments), in
    log-time order, each topic's messages in the order they were recorded (see
    :meth:`McapScan.messages`). JSON channels decode to their values (dicts on strainwatch's topics);
    ``/camera/image`` to a :class:`~daemon.log_images.LoggedImage` (from a foxglove RawImage or
    CompressedImage: ``.pixels()`` is the frame); other foxglove CompressedImage channels to
    that message; other channels give their bytes.

    A damaged or hostile log is read in bounded memory (see :mod:`daemon.mcap_read`): each piece
    of damage (a cut-off end, a chunk with a bad CRC, a decompression bomb, a message that does
    not decode) is passed to ``on_problem`` as a :class:`ReadProblem` and skipped, and everything
    else is still read. Without ``on_problem`` each is a :class:`LogReadWarning`.

    Raises
    ------
    FileNotFoundError
        If ``path`` is neither a file nor a run's folder.
    McapFileError
        If a file is not an MCAP log at all.
    """
    report = on_problem or warn_problem
    for file in run_files(path):
        decoder = _Decoder(file, report)
        with McapScan(file, on_problem=report, topics=topics) as scan:
            for lm in scan.messages():
                value = decoder.decode(lm)
                if value is not _SKIP:
                    yield lm.channel.topic, lm.message.log_time, value
        decoder.finish()


def check_log(path: str | Path) -> list[Path]:
    """The files of a run (see :func:`run_files`), each checked to start like an MCAP file.

    Raises
    ------
    FileNotFoundError
        If ``path`` is neither a file nor a run's folder.
    McapFileError
        If a file cannot be opened or is not an MCAP file.
    """
    files = run_files(path)
    for file in files:
        McapScan(file, on_problem=lambda p: None, chunks=False).close()
    return files


def read_metadata(path: str | Path, *, on_problem: Callable[[ReadProblem], None] | None = None
                  ) -> dict[str, dict[str, str]]:
    """The metadata records (name -> key/value strings) of a run's first file."""
    return metadata_records(run_files(path)[0], on_problem=on_problem or warn_problem)


def open_reader(f):
    """An mcap SeekingReader for an open file, with a bound on the size of any one record
    (for well-formed files; :func:`read_messages` is the reader that survives damage)."""
    from mcap.reader import SeekingReader

    return SeekingReader(f, record_size_limit=RECORD_SIZE_LIMIT)


def message_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic of a run (file or folder of segments), from the summary statistics.

    Raises ValueError for a file without a (usable) summary: cut off mid-write (recover it
    first), damaged, or not an MCAP file.
    """
    counts: dict[str, int] = {}
    for file in run_files(path):
        problems: list[ReadProblem] = []
        with McapScan(file, on_problem=problems.append, chunks=False) as scan:
            summary = scan.summary
        if summary is None or summary.statistics is None:
            why = f": {problems[0]}" if problems else " (was it cut off mid-write?)"
            raise ValueError(f"{file} has no usable summary{why}")
        for c, n in summary.statistics.channel_message_counts.items():
            topic = summary.channels[c].topic if c in summary.channels else f"channel {c}"
            counts[topic] = counts.get(topic, 0) + n
    return counts
