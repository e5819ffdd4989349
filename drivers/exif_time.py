"""When a picture was taken, from its EXIF tags: ``DateTimeOriginal`` with ``SubSecTimeOriginal``.

A DSLR or a machine-vision camera writes the moment of exposure into every JPEG and TIFF it
saves; the file's modification time is the moment it was copied. A recording replayed from its
files is timed by the former where the files carry it.

The tags are read by a small parser of our own over a bounded prefix of the file (no pixel is
decoded, no new dependency; the TIFF structure is the one :mod:`drivers.image_files` reads for
the image size): JPEG's APP1 ``Exif`` segment, or a TIFF's own IFD0, then the Exif IFD. A damaged
or hostile file gives no time (None), never an exception or an unbounded read.

References: CIPA DC-008 (Exif 2.3), tags 0x8769 (Exif IFD pointer), 0x9003 DateTimeOriginal,
0x9291 SubSecTimeOriginal; TIFF 6.0 for the IFD layout; ITU-T T.81 for JPEG markers.
"""
from __future__ import annotations

import datetime as dt
import os
import struct
from collections.abc import Callable
from pathlib import Path

__all__ = ["exif_capture_time", "exif_capture_time_of_bytes"]

_EXIF_IFD = 0x8769
_DATE_TIME_ORIGINAL = 0x9003
_SUBSEC_ORIGINAL = 0x9291
_ASCII = 2
_LONG = 4
#: APP1 (at most 64 KiB) comes before the image data, in the first few segments of a JPEG
_JPEG_PREFIX = 256 * 1024
#: entries read of one IFD (a camera writes a few dozen)
_MAX_ENTRIES = 512

ReadAt = Callable[[int, int], bytes]


def _entries(read_at: ReadAt, offset: int, order: str) -> dict[int, tuple[int, int, bytes]]:
    """The entries of the IFD at ``offset``: tag -> (type, count, the 4-byte value field)."""
    if offset < 8:
        return {}
    head = read_at(offset, 2)
    if len(head) < 2:
        return {}
    (n,) = struct.unpack(order + "H", head)
    body = read_at(offset + 2, 12 * min(n, _MAX_ENTRIES))
    out = {}
    for i in range(len(body) // 12):
        tag, typ, count = struct.unpack_from(order + "HHI", body, 12 * i)
        out[tag] = (typ, count, body[12 * i + 8: 12 * i + 12])
    return out


def _ascii(read_at: ReadAt, entry: tuple[int, int, bytes] | None, order: str) -> str | None:
    if entry is None or entry[0] != _ASCII or not 0 < entry[1] <= 64:
        return None
    _, count, value = entry
    if count <= 4:
        raw = value[:count]
    else:
        (at,) = struct.unpack(order + "I", value)
        raw = read_at(at, count)
        if len(raw) < count:
            return None
    return raw.split(b"\0", 1)[0].decode("ascii", "replace").strip() or None


def _from_tiff(read_at: ReadAt) -> float | None:
    """The capture time in a TIFF structure (a TIFF file, or the payload of JPEG's APP1);
    ``read_at(offset, n)`` reads up to ``n`` bytes at ``offset`` from its start."""
    head = read_at(0, 8)
    if len(head) < 8 or head[:2] not in (b"II", b"MM"):
        return None
    order = "<" if head[:2] == b"II" else ">"
    magic, ifd0 = struct.unpack_from(order + "HI", head, 2)
    if magic != 42:
        return None
    pointer = _entries(read_at, ifd0, order).get(_EXIF_IFD)
    if pointer is None or pointer[0] != _LONG:
        return None
    (exif_at,) = struct.unpack(order + "I", pointer[2])
    exif = _entries(read_at, exif_at, order)
    text = _ascii(read_at, exif.get(_DATE_TIME_ORIGINAL), order)
    if text is None:
        return None
    try:
        when = dt.datetime.strptime(text[:19], "%Y:%m:%d %H:%M:%S")
    except ValueError:
        return None  # "    :  :     :  :  " (a camera whose clock was never set) or garbage
    seconds = when.replace(tzinfo=dt.UTC).timestamp()
    subsec = _ascii(read_at, exif.get(_SUBSEC_ORIGINAL), order)
    if subsec is not None and subsec.isdigit():
        seconds += int(subsec) / 10 ** len(subsec)  # decimal digits of a fraction: "05" = 0.05 s
    return seconds


def _from_jpeg(data: bytes) -> float | None:
    at = 2
    while at + 4 <= len(data):
        if data[at] != 0xFF:
            return None
        marker = data[at + 1]
        if marker == 0xFF:  # fill byte
            at += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            at += 2
            continue
        if marker in (0xDA, 0xD9):  # start of scan / end: no EXIF before the image data
            return None
        (length,) = struct.unpack_from(">H", data, at + 2)
        if length < 2:
            return None
        if marker == 0xE1 and data[at + 4: at + 10] == b"Exif\0\0":
            return _from_tiff(_bytes_reader(data[at + 10: at + 2 + length]))
        at += 2 + length
    return None


def _bytes_reader(block: bytes) -> ReadAt:
    return lambda offset, n: block[offset:offset + n]


def _is_tiff(head: bytes) -> bool:
    return head[:4] in (b"II*\0", b"MM\0*")


def exif_capture_time_of_bytes(data: bytes) -> float | None:
    """The EXIF capture time of an encoded JPEG or TIFF: seconds of the camera's clock (its wall
    time read as UTC), or None when it holds none or cannot be read."""
    try:
        if data[:2] == b"\xff\xd8":
            return _from_jpeg(data)
        if _is_tiff(data):
            return _from_tiff(_bytes_reader(data))
    except struct.error:  # cut short: a truncated or hostile file
        return None
    return None


def exif_capture_time(path: str | os.PathLike) -> float | None:
    """The EXIF capture time of the picture at ``path`` (see :func:`exif_capture_time_of_bytes`);
    None also for a file that cannot be read. A TIFF is read where its IFDs point, a few hundred
    bytes; a JPEG's first 256 kB."""
    try:
        with Path(path).open("rb") as f:
            head = f.read(4)
            if not _is_tiff(head):
                f.seek(0)
                return exif_capture_time_of_bytes(f.read(_JPEG_PREFIX))

            def read_at(offset: int, n: int) -> bytes:
                f.seek(offset)
                return f.read(n)

            try:
                return _from_tiff(read_at)
            except struct.error:
                return None
    except (OSError, ValueError, OverflowError):  # unreadable; an offset past any file
        return None
