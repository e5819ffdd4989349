"""The zstd level of the log's chunks.

The mcap package's writer compresses every chunk with ``zstandard.compress(data)``: zstd's default
level, 3, with no option to choose another. A recording of raw frames spends most of its CPU
there: a 5 Mpx speckle frame took 19 ms at level 3 and 5 ms at level 1, to the same size (0.95
bytes a pixel; camera noise leaves little for a byte-wise compressor to find at any level), so a
30 frames/s camera fits on a fraction of a core (bench/recording.py). :func:`use_fast_chunks`
gives that writer the same call at :data:`CHUNK_ZSTD_LEVEL`; the files are ordinary zstd chunks,
which every MCAP reader decodes whatever the level.
"""
from __future__ import annotations

import mcap.writer
import zstandard

__all__ = ["CHUNK_ZSTD_LEVEL", "use_fast_chunks"]

#: zstd level of the chunks strainwatch writes (the writer's own: 3)
CHUNK_ZSTD_LEVEL = 1


class _ChunkCompressor:
    """Stands in for the ``zstandard`` module inside :mod:`mcap.writer`, which calls only its
    ``compress``. A compressor per call: recorders in several threads share this object."""

    @staticmethod
    def compress(data: bytes) -> bytes:
        return zstandard.ZstdCompressor(level=CHUNK_ZSTD_LEVEL).compress(data)


def use_fast_chunks() -> bool:
    """Have the mcap writer compress chunks at :data:`CHUNK_ZSTD_LEVEL`. Only the writer this was
    written against (it names the ``zstandard`` module and calls its ``compress``) is changed;
    another version keeps its own level (correct, only slower). Returns whether it applies."""
    current = getattr(mcap.writer, "zstandard", None)
    if current is _ChunkCompressor:
        return True
    if current is not zstandard:
        return False
    mcap.writer.zstandard = _ChunkCompressor
    return True
