"""A run recorded as a sequence of MCAP segments: ``run.mcap``, ``run-0001.mcap``, ``run-0002.mcap``...

Long runs rotate into a new segment by size or age, and ``strainwatch ctl stop`` / ``start`` close
and open segments without stopping the daemon. Each segment is a complete MCAP file with the run's
metadata repeated, so any one of them explains itself; replay and export take the folder as one run.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from daemon.log_images import ImageSchema, LoggedImage
from daemon.mcap_log import IMAGE_TOPIC, McapRecorder, segment_path
from daemon.mcap_seal import SealedLog

logger = logging.getLogger(__name__)


class SegmentedRecorder:
    """Same writing interface as :class:`McapRecorder`, over a sequence of segment files."""

    def __init__(self, folder: Path, *, chunk_size: int, segment_bytes: int | None = None,
                 segment_seconds: float | None = None,
                 image_schema: ImageSchema = ImageSchema.RAW) -> None:
        self.folder = Path(folder)
        self.chunk_size = chunk_size
        #: the schema of every segment's /camera/image (the recording format's)
        self.image_schema = image_schema
        self.segment_bytes = segment_bytes
        self.segment_seconds = segment_seconds
        self._metadata: list[tuple[str, dict[str, str]]] = []
        self._index = 0
        self._layouts_written = 0
        self._current: McapRecorder | None = None
        self._opened_at = 0.0
        self.closed_segments: list[Path] = []
        self.counts: dict[str, int] = {}
        self.open_segment()

    # --- segments -------------------------------------------------------------------------
    @property
    def recording(self) -> bool:
        return self._current is not None

    @property
    def path(self) -> Path:
        return self._current.path if self._current else segment_path(self.folder, self._index)

    def open_segment(self) -> Path:
        if self._current is not None:
            return self._current.path
        path = segment_path(self.folder, self._index)
        while path.exists():  # never overwrite a segment
            self._index += 1
            path = segment_path(self.folder, self._index)
        # the first segment's layout is written here, the later ones' by child processes
        self._current = McapRecorder(path, chunk_size=self.chunk_size, image_schema=self.image_schema,
                                     layout_in_child=self._layouts_written > 0)
        self._layouts_written += 1
        self._opened_at = time.monotonic()
        for name, data in self._metadata:
            self._current.add_metadata(name, data)
        self._current.add_metadata("strainwatch.segment", {"index": str(self._index)})
        logger.info("segment %d opened: %s", self._index, path)
        return path

    def close_segment(self) -> Path | None:
        if self._current is None:
            return None
        rec, self._current = self._current, None
        self._index += 1
        rec.close()
        self._merge_counts(rec)
        self.closed_segments.append(rec.path)
        logger.info("segment closed: %s (%s)", rec.path, rec.counts)
        return rec.path

    def _merge_counts(self, rec: McapRecorder) -> None:
        for k, v in rec.counts.items():
            self.counts[k] = self.counts.get(k, 0) + v

    def _maybe_rotate(self) -> None:
        rec = self._current
        if rec is None:
            return
        too_big = self.segment_bytes is not None and rec.complete_offset >= self.segment_bytes
        too_old = (self.segment_seconds is not None
                   and time.monotonic() - self._opened_at >= self.segment_seconds)
        if too_big or too_old:
            self.close_segment()
            self.open_segment()

    # --- the McapRecorder interface ----------------------------------------------------------
    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        data = {k: str(v) for k, v in data.items()}
        self._metadata.append((name, data))
        if self._current is not None:
            self._current.add_metadata(name, data)

    def write_image(self, host_time: float, image: LoggedImage) -> bool:
        """False when no segment is open (recording stopped by ``ctl stop``)."""
        if self._current is None:
            return False
        self._current.write_image(host_time, image)
        self._maybe_rotate()
        return True

    def write_protobuf(self, topic: str, host_time: float, message) -> bool:
        if self._current is None:
            return False
        self._current.write_protobuf(topic, host_time, message)
        return True

    def write_json(self, topic: str, host_time: float, payload: dict) -> bool:
        if self._current is None:
            return False
        self._current.write_json(topic, host_time, payload)
        return True

    def sync(self, *, fsync: bool = True) -> None:
        if self._current is not None:
            self._current.sync(fsync=fsync)
            self._maybe_rotate()

    def seal_after_failure(self) -> SealedLog | None:
        """Seal the segment being written after a failed write (see
        :meth:`McapRecorder.seal_after_failure`); the counts are then what the files hold."""
        if self._current is None:
            return None
        rec, self._current = self._current, None
        try:
            return rec.seal_after_failure()
        finally:
            self._merge_counts(rec)

    def close(self) -> None:
        self.close_segment()

    def recorded(self, topic: str) -> int:
        """Messages of ``topic`` written in every segment so far (after a seal: in the files)."""
        live = self._current.counts.get(topic, 0) if self._current else 0
        return self.counts.get(topic, 0) + live

    @property
    def frames_recorded(self) -> int:
        return self.recorded(IMAGE_TOPIC)
