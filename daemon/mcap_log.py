"""The MCAP recording of a run: one channel per stream, log time on the host clock.

Channels
--------
``/camera/image``  foxglove.CompressedImage (protobuf) — every frame, PNG (lossless) or JPEG.
``/load``          JSON — every raw load sample: host_time (receipt), sync_time (device clock mapped
                   onto the host clock, or the receipt stamp), device_time, load_n, position_mm, raw.
``/results``       JSON — per analysed frame: load at the frame, extensometer, tracked points.
``/events``        JSON — start, stop, faults, reconnections, marks, with their source.
``/status``        JSON — the daemon's status every two seconds (rates, queues, disk, errors).

Log times are host CLOCK_MONOTONIC stamps shifted by one fixed offset to the Unix epoch (measured
once when the file is opened and stored in the metadata ``strainwatch.clock``), so viewers show
wall-clock dates while the order and spacing of all streams stays that of the monotonic clock.
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import time
from pathlib import Path
from typing import Any, Iterator

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

IMAGE_TOPIC = "/camera/image"
LOAD_TOPIC = "/load"
RESULTS_TOPIC = "/results"
EVENTS_TOPIC = "/events"
STATUS_TOPIC = "/status"
MCAP_MAGIC = b"\x89MCAP0\r\n"

_LOAD_SCHEMA = {
    "type": "object", "title": "strainwatch.LoadSample",
    "properties": {"host_time": {"type": "number"}, "sync_time": {"type": "number"},
                   "device_time": {"type": ["number", "null"]},
                   "load_n": {"type": "number"}, "position_mm": {"type": ["number", "null"]},
                   "raw": {"type": "string"}},
}
_RESULT_SCHEMA = {
    "type": "object", "title": "strainwatch.FrameResult",
    "properties": {"frame": {"type": "integer"}, "host_time": {"type": "number"},
                   "test_time": {"type": "number"}, "load_n": {"type": ["number", "null"]},
                   "extensometer": {"type": ["object", "null"]}, "points": {"type": "object"}},
}
_STATUS_SCHEMA = {
    "type": "object", "title": "strainwatch.Status",
    "properties": {"host_time": {"type": "number"}, "frames_captured": {"type": "integer"},
                   "load_rate_hz": {"type": "number"}, "disk_free_mb": {"type": ["number", "null"]}},
}
_EVENT_SCHEMA = {
    "type": "object", "title": "strainwatch.Event",
    "properties": {"host_time": {"type": "number"}, "kind": {"type": "string"},
                   "source": {"type": "string"}, "text": {"type": "string"}},
}


class McapRecorder:
    """Writes one run to an MCAP file. Not thread-safe: one writer thread owns it."""

    def __init__(self, path: str | Path, *, chunk_size: int = 4 * 1024 * 1024) -> None:
        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="strainwatch")
        self.clock_offset_s = time.time() - time.monotonic()
        self._writer.add_metadata("strainwatch.clock", {
            "monotonic_to_unix_offset_s": repr(self.clock_offset_s),
            "note": "log_time = (host CLOCK_MONOTONIC + offset) * 1e9"})
        image_schema = register_schema(self._writer, CompressedImage)
        self._image_ch = self._writer.register_channel(IMAGE_TOPIC, "protobuf", image_schema)
        self._json_ch = {}
        for topic, schema in ((LOAD_TOPIC, _LOAD_SCHEMA), (RESULTS_TOPIC, _RESULT_SCHEMA),
                              (EVENTS_TOPIC, _EVENT_SCHEMA), (STATUS_TOPIC, _STATUS_SCHEMA)):
            sid = self._writer.register_schema(schema["title"], "jsonschema",
                                               json.dumps(schema).encode())
            self._json_ch[topic] = self._writer.register_channel(topic, "json", sid)
        self._seq: dict[int, int] = {}
        self.counts = {IMAGE_TOPIC: 0, LOAD_TOPIC: 0, RESULTS_TOPIC: 0, EVENTS_TOPIC: 0,
                       STATUS_TOPIC: 0}
        self._closed = False
        self.synced_offset = self.complete_offset = 0
        self.sync()  # header, metadata and schemas are on disk before the first frame

    def _log_ns(self, host_time: float) -> int:
        return int(round((host_time + self.clock_offset_s) * 1e9))

    def _add(self, channel: int, topic: str, host_time: float, data: bytes) -> None:
        seq = self._seq.get(channel, 0)
        self._seq[channel] = seq + 1
        t = self._log_ns(host_time)
        self._writer.add_message(channel_id=channel, log_time=t, publish_time=t, data=data,
                                 sequence=seq)
        self.counts[topic] += 1
        # The writer emits a chunk whole once it is full: the file now ends on a record boundary.
        self.complete_offset = self._file.tell()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})

    def write_image(self, host_time: float, encoded: bytes, fmt: str, *, frame_id: str = "camera") -> None:
        msg = CompressedImage(frame_id=frame_id, data=encoded, format=fmt)
        ns = self._log_ns(host_time)
        msg.timestamp.seconds, msg.timestamp.nanos = divmod(ns, 1_000_000_000)
        self._add(self._image_ch, IMAGE_TOPIC, host_time, msg.SerializeToString())

    def write_json(self, topic: str, host_time: float, payload: dict[str, Any]) -> None:
        self._add(self._json_ch[topic], topic, host_time,
                  json.dumps(payload, separators=(",", ":"), allow_nan=False).encode())

    def sync(self) -> None:
        """Close the chunk in progress, write it out and fsync: a crash after this loses nothing
        written before it (``strainwatch recover`` gets it back even without the summary)."""
        self._writer.flush()
        self._file.flush()
        os.fsync(self._file.fileno())
        self.synced_offset = self.complete_offset = self._file.tell()

    def seal_after_failure(self) -> None:
        """After a write failed (disk full): cut the file back to the end of the last chunk written
        whole and end it with DataEnd + Footer: a valid MCAP without summary (readers scan it)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._file.truncate(self.complete_offset)
            self._file.seek(self.complete_offset)
            builder = RecordBuilder()
            DataEnd(data_section_crc=0).write(builder)
            Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
            self._file.write(builder.end() + MCAP_MAGIC)
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            with contextlib.suppress(OSError):
                self._file.close()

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
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist; give a run.mcap or the folder of a run")
    return [path]


#: No record of ours comes near this (chunks are 4 MiB, a frame tens of MiB); a damaged or hostile
#: file claiming more is refused instead of being allocated.
RECORD_SIZE_LIMIT = 256 * 1024 * 1024


def open_reader(f):
    """An MCAP reader for an open file, with a bound on the size of any one record."""
    from mcap.reader import SeekingReader

    return SeekingReader(f, record_size_limit=RECORD_SIZE_LIMIT)


def read_messages(path: str | Path, topics: list[str] | None = None) -> Iterator[tuple[str, int, Any]]:
    """Yield ``(topic, log_time_ns, decoded)`` from a run (a file, or a folder of segments), in
    log-time order. JSON channels decode to dicts; ``/camera/image`` to a foxglove CompressedImage.
    """
    for file in run_files(path):
        with open(file, "rb") as f:
            reader = open_reader(f)
            for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
                if channel.message_encoding == "json":
                    yield channel.topic, message.log_time, json.loads(message.data)
                elif schema is not None and schema.name == "foxglove.CompressedImage":
                    img = CompressedImage()
                    img.ParseFromString(message.data)
                    yield channel.topic, message.log_time, img
                else:
                    yield channel.topic, message.log_time, message.data


def message_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic of a run (file or folder of segments), from the summary statistics.

    Raises ValueError for a file without summary (cut off mid-write: recover it first).
    """
    counts: dict[str, int] = {}
    for file in run_files(path):
        with open(file, "rb") as f:
            summary = open_reader(f).get_summary()
        if summary is None or summary.statistics is None:
            raise ValueError(f"{file} has no summary (was it cut off mid-write?)")
        for c, n in summary.statistics.channel_message_counts.items():
            topic = summary.channels[c].topic
            counts[topic] = counts.get(topic, 0) + n
    return counts
