"""The frames of ``/camera/image``: what the log keeps of a frame, and the frame read back.

A run records its frames in its ``recording.image_format`` (:func:`recorded_image`):

``raw``   ``foxglove.RawImage``: the frame's pixels, encoding ``mono8`` or ``mono16`` (16-bit
          samples little-endian, as the Foxglove schema defines ``mono16``; rows of ``step`` =
          width x bytes per sample, no padding). Lossless, and the cheapest to record by far: the
          MCAP writer's zstd chunk compression costs a few ms a frame where PNG costs tens to
          hundreds (figures in :class:`daemon.config.RecordingConfig`). Every frame is written as
          its pixels, however it arrived: the channel's schema is fixed when the file opens, and a
          frame that arrived as a PNG or JPEG file is exactly those pixels.
``png``   ``foxglove.CompressedImage``: a frame that arrived encoded (a folder of PNG or JPEG
          files, a camera's JPEGs: ``Frame.encoded``) keeps its own bytes, which decode to exactly
          the frame that was analysed (every driver or wrapper that changes ``Frame.image`` drops
          ``encoded``); any other frame is PNG-encoded (lossless, 8 or 16 bit). The format that
          keeps a camera's files byte for byte.
``jpeg``  ``foxglove.CompressedImage``: a frame that arrived as a JPEG keeps its bytes, any other
          is JPEG-encoded (16-bit frames by their high byte). Small, but not the analysed pixels.

One channel per topic: a file's ``/camera/image`` has one schema, chosen by the recording format
when the file is opened (:class:`ImageSchema`). :class:`LoggedImage` is the one type both sides
use: the recorder writes one per frame, and :func:`daemon.mcap_log.read_messages` yields one per
``/camera/image`` message of either schema, checked (a RawImage whose size, step and data do not
agree is reported as undecodable, never yielded). Readers do not look at the schema:
:meth:`LoggedImage.pixels` is the frame as analysed, :meth:`LoggedImage.image_file` its bytes as
an image file (the export's ``--frames``).
"""
from __future__ import annotations

import enum
import struct
from dataclasses import dataclass, field

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

from daemon.log_overlay import image_size
from drivers.base import Frame
from drivers.image_files import MAX_IMAGE_PIXELS, ImageFileError, decode_image

__all__ = ["ImageSchema", "LoggedImage", "encode_image", "recorded_image"]

#: The RawImage encodings read, and their bytes per sample (``8UC1``/``16UC1``: the schema's
#: synonyms of ``mono8``/``mono16``). Written: ``mono8`` and ``mono16``.
RAW_ENCODINGS = {"mono8": 1, "8UC1": 1, "mono16": 2, "16UC1": 2}
#: Formats a frame that arrived encoded may have and be kept in (drivers set these).
_KEPT_FORMATS = {"png", "jpeg"}


class ImageSchema(enum.Enum):
    """The schema of a file's ``/camera/image`` channel (the value: its schema name)."""

    RAW = "foxglove.RawImage"
    COMPRESSED = "foxglove.CompressedImage"

    @property
    def message_type(self) -> type:
        return RawImage if self is ImageSchema.RAW else CompressedImage

    @classmethod
    def for_format(cls, image_format: str) -> ImageSchema:
        """The channel's schema for a ``recording.image_format``."""
        return cls.RAW if image_format == "raw" else cls.COMPRESSED


def encode_image(image: np.ndarray, fmt: str, *, jpeg_quality: int = 95) -> bytes:
    """PNG (lossless, 8 or 16 bit; zlib level 1) or JPEG bytes of a grey image."""
    if fmt == "png":
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        img8 = image if image.dtype == np.uint8 else (image >> 8).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {image.dtype} {image.shape} image as {fmt}")
    return buf.tobytes()


@dataclass(frozen=True)
class LoggedImage:
    """One frame as ``/camera/image`` holds it: raw pixels (``schema`` RAW: ``encoding``,
    ``width``, ``height``, ``step``) or an image file's bytes (COMPRESSED: ``format`` says which).

    A RAW one is checked when it is made (:class:`ImageFileError` if its size, step, encoding
    and data do not agree, or it is larger than ``MAX_IMAGE_PIXELS``), so :meth:`pixels` of it
    never fails; a COMPRESSED one is checked when it is decoded.
    """

    schema: ImageSchema
    data: bytes = field(repr=False)
    #: COMPRESSED: the format as stored ("png", "jpeg"; a hostile log may say anything); RAW: "raw"
    format: str
    encoding: str = ""
    width: int = 0
    height: int = 0
    step: int = 0

    def __post_init__(self) -> None:
        if self.schema is ImageSchema.RAW:
            self._check_raw()

    def _check_raw(self) -> None:
        what = f"a RawImage of {self.width} x {self.height} px {self.encoding[:20]!r}"
        bpp = RAW_ENCODINGS.get(self.encoding)
        if bpp is None:
            raise ImageFileError(f"{what}: encoding {self.encoding[:20]!r} is not one of "
                                 f"{', '.join(RAW_ENCODINGS)} (grey 8 or 16 bit)")
        if self.width < 1 or self.height < 1:
            raise ImageFileError(f"{what}: an empty image")
        if self.width * self.height > MAX_IMAGE_PIXELS:
            raise ImageFileError(f"{what}: {self.width * self.height / 1e6:.0f} Mpx is larger than "
                                 f"strainwatch decodes ({MAX_IMAGE_PIXELS / 1e6:.0f} Mpx)")
        if self.step < self.width * bpp or self.step % bpp:
            raise ImageFileError(f"{what}: a row step of {self.step} bytes, not a whole number of "
                                 f"samples of at least {self.width * bpp} bytes")
        if len(self.data) != self.step * self.height:
            raise ImageFileError(f"{what}: {len(self.data)} bytes of data, not {self.height} rows "
                                 f"of {self.step} bytes ({self.step * self.height})")

    # --- made by the recorder ----------------------------------------------------------------
    @classmethod
    def from_pixels(cls, image: np.ndarray) -> LoggedImage:
        """The RAW image of a 2-D 8- or 16-bit grey frame.

        Raises
        ------
        ValueError
            For a colour, float or empty frame, or one larger than the log's readers decode.
        """
        if image.ndim != 2 or image.dtype.kind != "u" or image.dtype.itemsize not in (1, 2):
            raise ValueError(f"a {image.dtype} frame of shape {image.shape}: frames are recorded as "
                             "2-D 8- or 16-bit grey images")
        h, w = image.shape
        bpp = image.dtype.itemsize
        data = np.ascontiguousarray(image, dtype=image.dtype.newbyteorder("<")).tobytes()
        return cls(ImageSchema.RAW, data, "raw", "mono8" if bpp == 1 else "mono16", w, h, w * bpp)

    @classmethod
    def compressed(cls, data: bytes, fmt: str) -> LoggedImage:
        """The COMPRESSED image of an image file's bytes (``fmt``: "png", "jpeg")."""
        return cls(ImageSchema.COMPRESSED, bytes(data), fmt)

    # --- read from the log -------------------------------------------------------------------
    @classmethod
    def from_message(cls, message: RawImage | CompressedImage) -> LoggedImage:
        """The frame of a decoded ``/camera/image`` message (:class:`ImageFileError` for a
        RawImage that does not hold the image it declares)."""
        if isinstance(message, RawImage):
            return cls(ImageSchema.RAW, message.data, "raw", message.encoding, message.width,
                       message.height, message.step)
        return cls.compressed(message.data, message.format)

    def serialized(self, log_ns: int, frame_id: str = "camera") -> bytes:
        """The protobuf encoding of :meth:`message` (what the log holds).

        A RAW one is encoded here, not by the protobuf library: with a frame's megabytes in
        ``data`` the library copies them twice (into the message, then out of it), ~7 ms for a
        5 Mpx frame; here they are copied once. The bytes are the library's own, field for field
        (proto3: fields in number order, zeros and empty strings left out; width, height and step
        are fixed32, the timestamp's seconds and nanos varints; tests compare the two).
        """
        if self.schema is ImageSchema.COMPRESSED:
            return self.message(log_ns, frame_id).SerializeToString()
        seconds, nanos = divmod(log_ns, 1_000_000_000)
        stamp = (_varint_field(1, seconds) if seconds else b"") + (
            _varint_field(2, nanos) if nanos else b"")
        head = b"".join((_bytes_head(1, len(stamp)), stamp, _fixed32_field(2, self.width),
                         _fixed32_field(3, self.height), _bytes_field(4, self.encoding.encode()),
                         _fixed32_field(5, self.step), _bytes_head(6, len(self.data))))
        tail = _bytes_field(7, frame_id.encode()) if frame_id else b""
        return b"".join((head, self.data, tail))

    def message(self, log_ns: int, frame_id: str = "camera") -> RawImage | CompressedImage:
        """The protobuf message of its schema, stamped ``log_ns``."""
        if self.schema is ImageSchema.RAW:
            msg = RawImage(frame_id=frame_id, width=self.width, height=self.height,
                           encoding=self.encoding, step=self.step, data=self.data)
        else:
            msg = CompressedImage(frame_id=frame_id, data=self.data, format=self.format)
        msg.timestamp.FromNanoseconds(log_ns)
        return msg

    @property
    def size(self) -> tuple[int, int] | None:
        """``(width, height)``; for a COMPRESSED one from its header (None if unreadable there)."""
        if self.schema is ImageSchema.RAW:
            return self.width, self.height
        return image_size(self.data, self.format)

    @property
    def nbytes(self) -> int:
        return len(self.data)

    def pixels(self, *, name: str = "a frame in the log") -> np.ndarray:
        """The frame as it was analysed: a 2-D uint8 or uint16 array (a copy, writable).

        Raises
        ------
        ImageFileError
            A COMPRESSED one that is not a PNG/TIFF/JPEG/BMP of a size strainwatch decodes, or
            does not decode (``name`` names it in the message).
        """
        if self.schema is ImageSchema.COMPRESSED:
            return decode_image(self.data, name=name, grey=True)
        bpp = RAW_ENCODINGS[self.encoding]
        rows = np.frombuffer(self.data, np.dtype("<u2") if bpp == 2 else np.uint8)
        rows = rows.reshape(self.height, self.step // bpp)[:, :self.width]
        return rows.astype(np.uint16 if bpp == 2 else np.uint8)  # native order, contiguous

    def image_file(self) -> tuple[bytes, str]:
        """``(bytes, format)`` of the frame as an image file: a COMPRESSED one's own bytes and
        format (unchecked: the caller checks them), a RAW one as a lossless PNG (8 or 16 bit)."""
        if self.schema is ImageSchema.COMPRESSED:
            return self.data, self.format
        return encode_image(self.pixels(), "png"), "png"

    def in_schema(self, schema: ImageSchema, pixels: np.ndarray) -> LoggedImage:
        """This image if it has ``schema``, else the same ``pixels`` (its own, decoded) in it:
        raw pixels, or a PNG (lossless either way)."""
        if schema is self.schema:
            return self
        if schema is ImageSchema.RAW:
            return LoggedImage.from_pixels(pixels)
        return LoggedImage.compressed(encode_image(pixels, "png"), "png")


def _varint(n: int) -> bytes:
    n &= (1 << 64) - 1  # a negative int64 is ten bytes, as protobuf writes it
    out = bytearray()
    while n > 0x7F:
        out.append(n & 0x7F | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _varint_field(number: int, value: int) -> bytes:
    return _varint(number << 3) + _varint(value) if value else b""


def _fixed32_field(number: int, value: int) -> bytes:  # width, height, step are fixed32
    return _varint(number << 3 | 5) + struct.pack("<I", value) if value else b""


def _bytes_head(number: int, length: int) -> bytes:
    return _varint(number << 3 | 2) + _varint(length)


def _bytes_field(number: int, value: bytes) -> bytes:
    return _bytes_head(number, len(value)) + value if value else b""


def recorded_image(frame: Frame, image_format: str, *, jpeg_quality: int = 95) -> LoggedImage:
    """What the log keeps of ``frame`` in the recording format ``image_format`` (see the module's
    docstring): raw, its pixels; png, the bytes it arrived in (PNG or JPEG) or a PNG of it;
    jpeg, the JPEG it arrived as or a JPEG of it.

    Raises
    ------
    ValueError
        For a frame that is not a 2-D 8- or 16-bit grey image (raw).
    """
    if image_format == "raw":
        return LoggedImage.from_pixels(frame.image)
    arrived = frame.encoded_format if frame.encoded is not None else None
    if (image_format == "png" and arrived in _KEPT_FORMATS) or (image_format == "jpeg"
                                                               and arrived == "jpeg"):
        return LoggedImage.compressed(frame.encoded, arrived)
    return LoggedImage.compressed(encode_image(frame.image, image_format,
                                               jpeg_quality=jpeg_quality), image_format)
