"""Image files and encoded frames, read safely: the header is parsed and checked before any pixel
is decoded.

OpenCV allocates whatever size an image header declares (up to its own cap of 2^30 pixels, a
gigabyte per channel) and gives ``None`` or a partial image for a damaged file. Here the
header of PNG, TIFF, JPEG and BMP files is read by a small parser of our own (no new dependency):
the size is capped (``MAX_IMAGE_PIXELS``) before decoding, multi-page TIFFs, float samples and
truncated files are refused with a message naming the file and the fix, and the decoded image
must have the size its header declared. Other formats are refused (OpenCV would decode them
without a size check).

References: PNG (ISO/IEC 15948) IHDR; TIFF 6.0 (and BigTIFF) IFDs; JPEG (ITU-T T.81) SOFn
markers; BMP BITMAPINFOHEADER.
"""
from __future__ import annotations

import enum
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from drivers.safe_files import FileTypeError, open_regular_file

#: Largest image decoded: 8192 x 8192 (67 Mpx; 128 MiB as 16-bit grey). Beyond any camera a DIC
#: set-up uses at its frame rate, far below OpenCV's own 1 Gpx cap.
MAX_IMAGE_PIXELS = 8192 * 8192
#: Largest decoded image in memory (a 67 Mpx 16-bit grey image is 128 MiB; as stored, colour and
#: alpha multiply it).
MAX_DECODED_BYTES = 256 << 20
#: Largest image file read into memory (a 67 Mpx 16-bit grey TIFF, uncompressed, is 128 MiB).
MAX_IMAGE_FILE_BYTES = 512 << 20
_MAX_TIFF_PAGES = 10_000
_MAX_TIFF_ARRAY = 1 << 20


class ImageFormat(enum.Enum):
    PNG = "PNG"
    TIFF = "TIFF"
    JPEG = "JPEG"
    BMP = "BMP"


class ImageFileError(ValueError):
    """An image that cannot be read safely; the message names the file, the problem and the fix."""


@dataclass(frozen=True)
class ImageHeader:
    """What an image file's header declares, read without decoding it."""

    format: ImageFormat
    width: int
    height: int
    channels: int  #: samples per pixel (1 grey, 2 grey + alpha, 3 colour, 4 colour + alpha)
    bits: int  #: bits per sample
    pages: int = 1  #: full-resolution images in the file (TIFF)
    float_samples: bool = False  #: TIFF SampleFormat 3 (IEEE float)
    complete: bool = True  #: the file holds everything its header points at (end marker, strips)

    @property
    def pixels(self) -> int:
        return self.width * self.height

    @property
    def size_text(self) -> str:
        return f"{self.width} x {self.height} px"


ReadAt = Callable[[int, int], bytes]


class _Short(Exception):
    pass


def _need(data: bytes, n: int) -> bytes:
    if len(data) < n:
        raise _Short
    return data


def _png(read_at: ReadAt, size: int) -> ImageHeader:
    head = _need(read_at(8, 25), 25)
    length, kind = struct.unpack(">I4s", head[:8])
    if kind != b"IHDR" or length != 13:
        raise ImageFileError("its first PNG chunk is not IHDR (a damaged PNG)")
    w, h, depth, colour = struct.unpack(">IIBB", head[8:18])
    channels = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}.get(colour)
    if channels is None:
        raise ImageFileError(f"PNG colour type {colour} does not exist (a damaged PNG)")
    tail = read_at(max(0, size - 12), 12)
    return ImageHeader(ImageFormat.PNG, w, h, channels, depth, complete=tail[4:8] == b"IEND")


_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg(read_at: ReadAt, size: int) -> ImageHeader:
    pos = 2
    while pos < size:
        m = _need(read_at(pos, 4), 2)
        if m[0] != 0xFF:
            raise ImageFileError(f"no JPEG marker at byte {pos} (a damaged JPEG)")
        marker = m[1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            pos += 2
            continue
        if marker in (0xD9, 0xDA):
            break  # end of image, or the scan before any frame header
        (length,) = struct.unpack(">H", _need(m, 4)[2:4])
        if marker in _SOF:
            sof = _need(read_at(pos + 4, 6), 6)
            bits, h, w, channels = struct.unpack(">BHHB", sof)
            tail = read_at(max(0, size - 1024), 1024)
            return ImageHeader(ImageFormat.JPEG, w, h, channels, bits,
                               complete=b"\xff\xd9" in tail)
        pos += 2 + length
    raise ImageFileError("no JPEG frame header (SOF) before the image data (a damaged JPEG)")


_TIFF_TYPES = {1: 1, 3: 2, 4: 4, 16: 8}  # BYTE, SHORT, LONG, LONG8: bytes per value


def _tiff(read_at: ReadAt, size: int) -> ImageHeader:
    head = _need(read_at(0, 16), 8)
    e = "<" if head[:2] == b"II" else ">"
    version = struct.unpack(e + "H", head[2:4])[0]
    big = version == 43
    if big:
        first = struct.unpack(e + "Q", _need(head, 16)[8:16])[0]
    else:
        first = struct.unpack(e + "I", head[4:8])[0]
    if first >= size:
        raise ImageFileError(f"its image directory (at byte {first}) is past the end of the file: "
                             "the TIFF is cut off; copy it again")
    count_fmt, entry_len, off_fmt = ("Q", 20, "Q") if big else ("H", 12, "I")
    count_len, off_len = (8, 8) if big else (2, 4)

    def values(entry: bytes, n_max: int = _MAX_TIFF_ARRAY) -> list[int]:
        typ = struct.unpack(e + "H", entry[2:4])[0]
        count = struct.unpack(e + ("Q" if big else "I"), entry[4:4 + off_len])[0]
        width = _TIFF_TYPES.get(typ)
        if width is None or count == 0 or count > n_max:
            return []
        raw = entry[4 + off_len:4 + 2 * off_len]
        if width * count > off_len:
            raw = read_at(struct.unpack(e + off_fmt, raw)[0], width * count)
            if len(raw) < width * count:
                raise ImageFileError("a TIFF tag points past the end of the file (truncated)")
        code = {1: "B", 2: "H", 4: "I", 8: "Q"}[width]
        return list(struct.unpack(e + code * count, raw[:width * count]))

    pages, seen, offset, first_tags = 0, set(), first, None
    while offset and len(seen) < _MAX_TIFF_PAGES:
        if offset in seen or offset >= size:
            break  # a loop in the IFD chain, or a dangling pointer: stop counting there
        seen.add(offset)
        n = struct.unpack(e + count_fmt, _need(read_at(offset, count_len), count_len))[0]
        if n > 4096:
            raise ImageFileError(f"a TIFF directory claims {n} entries (a damaged TIFF)")
        table = _need(read_at(offset + count_len, n * entry_len + off_len), n * entry_len + off_len)
        tags = {}
        for k in range(n):
            entry = table[k * entry_len:(k + 1) * entry_len]
            tags[struct.unpack(e + "H", entry[:2])[0]] = entry
        subfile = values(tags[254])[0] if 254 in tags and values(tags[254]) else 0
        if not subfile & 1:  # bit 0: a reduced-resolution copy (a thumbnail), not a page
            pages += 1
            if first_tags is None:
                first_tags = tags
        offset = struct.unpack(e + off_fmt, table[n * entry_len:n * entry_len + off_len])[0]
    if first_tags is None:
        raise ImageFileError("no image directory in this TIFF (a damaged TIFF)")

    def one(tag: int, default: int | None = None) -> int:
        v = values(first_tags[tag]) if tag in first_tags else []
        if not v:
            if default is None:
                raise ImageFileError(f"the TIFF lacks tag {tag} (image size); a damaged TIFF")
            return default
        return v[0]

    w, h = one(256), one(257)
    channels = one(277, 1)
    bits = one(258, 1)
    float_samples = one(339, 1) == 3
    complete = True
    for off_tag, len_tag in ((273, 279), (324, 325)):  # strips, tiles
        if off_tag in first_tags and len_tag in first_tags:
            offs, lens = values(first_tags[off_tag]), values(first_tags[len_tag])
            if offs and len(offs) == len(lens):
                complete = max(o + n for o, n in zip(offs, lens)) <= size
    return ImageHeader(ImageFormat.TIFF, w, h, channels, bits, pages=pages,
                       float_samples=float_samples, complete=complete)


def _bmp(read_at: ReadAt, size: int) -> ImageHeader:
    head = _need(read_at(0, 30), 30)
    w, h = struct.unpack("<ii", head[18:26])
    bits = struct.unpack("<H", head[28:30])[0]
    return ImageHeader(ImageFormat.BMP, abs(w), abs(h), 1 if bits <= 8 else 3, 8)


_SIGNATURES = ((b"\x89PNG\r\n\x1a\n", _png), (b"II*\x00", _tiff), (b"MM\x00*", _tiff),
               (b"II+\x00", _tiff), (b"MM\x00+", _tiff), (b"\xff\xd8", _jpeg), (b"BM", _bmp))


def read_header(read_at: ReadAt, size: int, *, name: str) -> ImageHeader:
    """The header of an encoded image, from ``read_at(offset, n)`` over its ``size`` bytes.

    Raises
    ------
    ImageFileError
        If the bytes are not a PNG, TIFF, JPEG or BMP image, or the header is damaged.
    """
    start = read_at(0, 8)
    for magic, parse in _SIGNATURES:
        if start.startswith(magic):
            try:
                return parse(read_at, size)
            except _Short:
                raise ImageFileError(f"{name}: the file ends inside its image header (truncated)") from None
            except ImageFileError as err:
                raise ImageFileError(f"{name}: {err}") from None
    shown = start[:8].decode("ascii", "replace") if start else "nothing"
    raise ImageFileError(f"{name}: not a PNG, TIFF, JPEG or BMP image (it starts with {shown!r}); "
                         "give an image file in one of those formats")


def check_header(header: ImageHeader, *, name: str, max_pixels: int = MAX_IMAGE_PIXELS) -> None:
    """Refuse what is not decoded: too large, empty, several pages, float samples, cut off."""
    if header.width < 1 or header.height < 1:
        raise ImageFileError(f"{name}: the header declares {header.size_text} (a damaged image)")
    if header.pixels > max_pixels:
        raise ImageFileError(f"{name}: {header.size_text} ({header.pixels / 1e6:.0f} Mpx) is larger "
                             f"than strainwatch decodes ({max_pixels / 1e6:.0f} Mpx); crop or bin "
                             "the image, or check the file is not damaged")
    if header.pages > 1:
        raise ImageFileError(f"{name}: a TIFF with {header.pages} pages; strainwatch reads one image "
                             "per file: split it into single images (e.g. `tiffsplit`)")
    if header.float_samples:
        raise ImageFileError(f"{name}: floating-point samples; save it as 8- or 16-bit integers")
    if header.bits > 16:
        raise ImageFileError(f"{name}: {header.bits}-bit samples; save it as 8- or 16-bit images")
    if not header.complete:
        raise ImageFileError(f"{name}: the {header.format.value} file is cut off (its end is "
                             "missing); copy it again from the camera or the original")


def decode_image(data: bytes, *, name: str = "image", grey: bool = True,
                 max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """Decode an encoded image after checking its header.

    Parameters
    ----------
    data : bytes
        The encoded image (a file's content, or a logged frame).
    name : str
        How the image is named in error messages (its path, or "frame 12").
    grey : bool
        True: a greyscale image (colour converted, alpha dropped), uint8 or uint16 kept.
        False: as stored (BGR / BGRA). Either way an EXIF orientation is not applied (nor do
        the camera drivers apply it).
    max_pixels : int
        Largest width x height decoded.

    Raises
    ------
    ImageFileError
        If the image is not a readable PNG/TIFF/JPEG/BMP, or fails a check of
        :func:`check_header`, or does not decode to the size its header declares.
    """
    import cv2

    view = memoryview(data)
    header = read_header(lambda o, n: bytes(view[o:o + n]), len(view), name=name)
    check_header(header, name=name, max_pixels=max_pixels)
    decoded = header.pixels * (1 if grey else header.channels) * (2 if header.bits > 8 else 1)
    if decoded > MAX_DECODED_BYTES:
        raise ImageFileError(f"{name}: {header.size_text} with {header.channels} channels of "
                             f"{header.bits} bits is {decoded >> 20} MiB decoded, more than "
                             f"{MAX_DECODED_BYTES >> 20} MiB; read it as grey, or crop it")
    # The pixels as stored: an EXIF orientation is not applied (IMREAD_UNCHANGED ignores it too),
    # as the camera drivers decode their files; a logged JPEG then decodes to the frame analysed.
    flags = (cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH | cv2.IMREAD_IGNORE_ORIENTATION) if grey \
        else cv2.IMREAD_UNCHANGED
    img = cv2.imdecode(np.frombuffer(view, np.uint8), flags)
    if img is None:
        raise ImageFileError(f"{name}: the {header.format.value} data could not be decoded "
                             "(damaged); copy the file again")
    if img.shape[:2] != (header.height, header.width):
        raise ImageFileError(f"{name}: decoded to {img.shape[1]} x {img.shape[0]} px but its header "
                             f"says {header.size_text} (a damaged file)")
    if img.dtype not in (np.uint8, np.uint16):
        raise ImageFileError(f"{name}: unsupported pixel type {img.dtype}; use 8- or 16-bit images")
    return img


def _file_header(f, name: str, max_pixels: int) -> ImageHeader:
    size = os.fstat(f.fileno()).st_size

    def read_at(offset: int, n: int) -> bytes:
        f.seek(offset)
        return f.read(n)

    header = read_header(read_at, size, name=name)
    check_header(header, name=name, max_pixels=max_pixels)
    return header


def read_image_header(path: str | Path, *, max_pixels: int = MAX_IMAGE_PIXELS) -> ImageHeader:
    """The checked header of an image file (see :func:`check_header`), nothing decoded.

    Raises
    ------
    ImageFileError
        If the path is missing, not a regular file, or not an image strainwatch decodes.
    """
    try:
        with open_regular_file(path, what="image", max_bytes=MAX_IMAGE_FILE_BYTES) as f:
            return _file_header(f, str(path), max_pixels)
    except FileTypeError as err:
        raise ImageFileError(str(err)) from None
    except OSError as err:
        raise ImageFileError(f"{path}: cannot read it ({err.strerror})") from None


def check_image_series(paths, *, min_side: int = 1, why_min: str = "",
                       max_pixels: int = MAX_IMAGE_PIXELS) -> ImageHeader:
    """Check every image of a series before any is decoded: each readable, at least ``min_side``
    px a side, and all the size of the first (the reference). Returns the first one's header.

    Raises
    ------
    ImageFileError
        Naming the file; for a size mismatch both files and both sizes.
    """
    paths = [str(p) for p in paths]
    first = read_image_header(paths[0], max_pixels=max_pixels)
    if min(first.width, first.height) < min_side:
        raise ImageFileError(f"{paths[0]} is {first.size_text}: smaller than {min_side} px a side"
                             + (f" ({why_min})" if why_min else ""))
    for p in paths[1:]:
        h = read_image_header(p, max_pixels=max_pixels)
        if (h.width, h.height) != (first.width, first.height):
            raise ImageFileError(f"{p} is {h.size_text} but {paths[0]} is {first.size_text}: the "
                                 "images of a series must come from one camera at one resolution")
    return first


def read_image(path: str | Path, *, grey: bool = True, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """Read an image file safely (see :func:`decode_image`): a regular file of bounded size (a
    FIFO or a device is refused, not waited on), its header checked before the rest is read.

    Raises
    ------
    ImageFileError
        If the path is missing, not a regular file, empty, too large, or not a readable image.
    """
    name = str(path)
    try:
        with open_regular_file(path, what="image", max_bytes=MAX_IMAGE_FILE_BYTES) as f:
            _file_header(f, name, max_pixels)
            f.seek(0)
            data = f.read(MAX_IMAGE_FILE_BYTES + 1)
    except FileTypeError as err:
        raise ImageFileError(str(err)) from None
    except OSError as err:
        raise ImageFileError(f"{name}: cannot read it ({err.strerror})") from None
    return decode_image(data, name=name, grey=grey, max_pixels=max_pixels)
