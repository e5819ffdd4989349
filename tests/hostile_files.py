"""Builders of hostile and damaged inputs: real MCAP logs written with the writer then damaged,
decompression bombs that are small on disk and huge decoded, image headers that lie.

Bombs are built from their formats' own block structure (no gigabytes pass through a compressor
here): a zstd frame of RLE blocks, an lz4 frame repeating one compressed block, a PNG whose
deflate stream repeats one fully flushed segment of zeros.
"""
from __future__ import annotations

import contextlib
import json
import struct
import subprocess
import sys
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import mcap.writer
from mcap.reader import make_reader

from daemon.log_images import ImageSchema, LoggedImage
from daemon.mcap_log import EVENTS_TOPIC, IMAGE_TOPIC, LOAD_TOPIC, RESULTS_TOPIC, McapRecorder

GIB = 1 << 30


def zstd_zeros(n_bytes: int) -> bytes:
    """A zstd frame that decodes to ``n_bytes`` zeros: RLE blocks of 128 KiB, 4 bytes each
    (3 GiB of zeros in 98 KiB), with no content size in the frame header."""
    block = 128 * 1024
    out = bytearray(b"\x28\xb5\x2f\xfd" + bytes([0x00, 7 << 3]))  # no FCS, window 128 KiB
    n_blocks = -(-n_bytes // block)
    for k in range(n_blocks):
        size = min(block, n_bytes - k * block)
        last = 1 if k == n_blocks - 1 else 0
        out += (last | (1 << 1) | (size << 3)).to_bytes(3, "little") + b"\x00"
    return bytes(out)


def lz4_zeros(n_bytes: int) -> bytes:
    """An lz4 frame that decodes to ``n_bytes`` zeros (a multiple of 4 MiB): one compressed
    4 MiB block of zeros repeated, independent blocks, no content size or checksum."""
    import lz4.frame

    block = 4 << 20
    frame = lz4.frame.compress(bytes(block), block_size=lz4.frame.BLOCKSIZE_MAX4MB,
                               block_linked=False, content_checksum=False, store_size=False)
    header, rest = frame[:7], frame[7:]  # magic, FLG, BD, HC
    size = struct.unpack_from("<I", rest)[0] & 0x7FFFFFFF
    one = rest[:4 + size]
    assert rest[4 + size:4 + size + 4] == b"\x00\x00\x00\x00"  # then the end mark
    return header + one * (n_bytes // block) + b"\x00\x00\x00\x00"


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_zeros(width: int, height: int, *, colour_type: int = 0, bit_depth: int = 8,
              truncate: bool = False) -> bytes:
    """A valid PNG of ``width`` x ``height`` black pixels, a few MB for gigapixels: the deflate
    stream repeats one segment that codes 16 MiB of zeros and ends on a full flush."""
    channels = {0: 1, 2: 3, 4: 2, 6: 4}[colour_type]
    row = 1 + width * channels * bit_depth // 8
    raw_total = row * height  # filter byte 0 and zero pixels: every raw byte is zero
    seg_len = 16 << 20
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    segment = c.compress(bytes(seg_len)) + c.flush(zlib.Z_FULL_FLUSH)
    tail_len = raw_total % seg_len
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    tail = c.compress(bytes(tail_len)) + c.flush(zlib.Z_FINISH)
    adler = ((raw_total % 65521) << 16) | 1  # adler32 of zeros: a = 1, b = n mod 65521
    stream = (b"\x78\xda" + segment * (raw_total // seg_len) + tail + struct.pack(">I", adler))
    if truncate:
        stream = stream[:len(stream) // 2]
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    idat = b"".join(_png_chunk(b"IDAT", stream[k:k + (1 << 24)])
                    for k in range(0, len(stream), 1 << 24))
    return b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + idat + (
        b"" if truncate else _png_chunk(b"IEND", b""))


def small_png() -> bytes:
    import cv2
    import numpy as np

    ok, enc = cv2.imencode(".png", (np.arange(64 * 48) % 251).astype(np.uint8).reshape(48, 64))
    return enc.tobytes()


def result_payload(k: int, t: float) -> dict:
    """A /results message as the pipeline writes it (extensometer, points)."""
    return {"frame": k, "host_time": t, "test_time": t - 100.0, "device_time": None,
            "load_n": 10.0 * k, "position_mm": 0.01 * k, "load_method": "interpolated",
            "extensometer": {"point_a": [10.0, 5.0], "point_b": [50.0, 5.0],
                             "current_a": [10.0, 5.0], "current_b": [50.0 + 0.04 * k, 5.0],
                             "l0_px": 40.0, "length_px": 40.0 + 0.04 * k, "strain": 0.001 * k,
                             "status": "converged", "zncc": [0.99, 0.99]},
            "dots": None, "dot_pairs": None,
            "points": {"x": [10.0, 20.0], "y": [5.0, 5.0], "u": [0.1 * k, None],
                       "v": [0.0, None], "zncc": [0.99, None], "status": ["converged", "lost"]}}


def write_run_log(path: Path, *, frames: int = 6, image: bytes | LoggedImage | None = None,
                  chunk_size: int = 64 * 1024) -> dict[str, int]:
    """A small real log (McapRecorder): frames (``image``: PNG bytes, or a LoggedImage), results,
    loads and events; returns the counts."""
    img = image if isinstance(image, LoggedImage) else LoggedImage.compressed(
        image if image is not None else small_png(), "png")
    rec = McapRecorder(path, chunk_size=chunk_size, image_schema=img.schema)
    rec.add_metadata("strainwatch.timeline", {"run_start_host_time": "100.0"})
    for k in range(frames):
        t = 100.0 + k * 0.1
        rec.write_image(t, img)
        for j in range(5):
            rec.write_json(LOAD_TOPIC, t + j * 0.02, {"host_time": t + j * 0.02,
                                                      "sync_time": t + j * 0.02,
                                                      "load_n": 10.0 * k + j, "raw": f"{k} N"})
        rec.write_json(RESULTS_TOPIC, t, result_payload(k, t))
        if k == 0:
            rec.write_json(EVENTS_TOPIC, t, {"host_time": t, "kind": "start", "source": "test",
                                             "text": "started"})
    rec.close()
    return {"frames": frames, "loads": 5 * frames, "results": frames}


@contextlib.contextmanager
def compressed_as(payload: bytes, *, codec: str = "zstd", on_chunk: int = 1):
    """While active, the mcap writer's ``on_chunk``-th chunk (from 0) carries ``payload`` as its
    compressed data instead of the real one (its declared size and CRC stay the real chunk's)."""
    if codec == "zstd":
        owner, name = mcap.writer.zstandard, "compress"
    else:
        owner, name = mcap.writer.lz4.frame, "compress"
    real = getattr(owner, name)
    calls = {"n": 0}

    def fake(data, *a, **kw):
        calls["n"] += 1
        return payload if calls["n"] - 1 == on_chunk else real(data, *a, **kw)

    setattr(owner, name, fake)
    try:
        yield
    finally:
        setattr(owner, name, real)


def write_bomb_log(path: Path, payload: bytes, *, codec: str = "zstd",
                   declared_size: int | None = None, steps: int = 12) -> None:
    """A real log (frames, loads, results; small chunks) whose second chunk is ``payload`` (a
    bomb); ``declared_size`` rewrites that chunk's declared uncompressed size in place."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from mcap.writer import CompressionType, Writer
    from mcap_protobuf.schema import register_schema

    img = small_png()
    with compressed_as(payload, codec=codec), open(path, "wb") as f:
        w = Writer(f, chunk_size=4096,
                   compression=CompressionType.ZSTD if codec == "zstd" else CompressionType.LZ4)
        w.start(profile="", library="hostile test")
        image_ch = w.register_channel(IMAGE_TOPIC, "protobuf", register_schema(w, CompressedImage))
        json_ch = {t: w.register_channel(t, "json", w.register_schema(t, "jsonschema", b"{}"))
                   for t in (LOAD_TOPIC, RESULTS_TOPIC)}
        for k in range(steps):
            t = 100.0 + k * 0.1
            ns = int(t * 1e9)
            msg = CompressedImage(frame_id="camera", data=img, format="png")
            w.add_message(image_ch, log_time=ns, publish_time=ns, data=msg.SerializeToString(),
                          sequence=k)
            for j in range(5):
                w.add_message(json_ch[LOAD_TOPIC], log_time=ns + j, publish_time=ns + j,
                              sequence=5 * k + j, data=json.dumps(
                                  {"host_time": t, "load_n": float(k), "raw": "x"}).encode())
            w.add_message(json_ch[RESULTS_TOPIC], log_time=ns, publish_time=ns, sequence=k,
                          data=json.dumps(result_payload(k, t)).encode())
        w.finish()
    if declared_size is not None:
        offset = chunk_offsets(path)[1]
        with open(path, "r+b") as f:  # opcode, length, start time, end time, then the size
            f.seek(offset + 1 + 8 + 16)
            f.write(struct.pack("<Q", declared_size))


def write_log(path: Path, messages: list[tuple[str, bytes]], *,
              channels: dict[str, tuple[str, str, str]] | None = None,
              chunk_size: int = 1 << 20, image_schema: ImageSchema = ImageSchema.COMPRESSED) -> None:
    """A log written with the mcap writer holding ``messages`` [(topic, data)] 0.1 s apart.
    ``channels`` maps a topic to (message encoding, schema name, schema encoding); by default
    strainwatch's: protobuf ``image_schema`` for /camera/image, JSON for the others."""
    from mcap.writer import Writer
    from mcap_protobuf.schema import register_schema

    channels = channels or {}
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        w.start(profile="", library="hostile test")
        ids: dict[str, int] = {}
        for k, (topic, data) in enumerate(messages):
            if topic not in ids:
                if topic in channels:
                    enc, name, schema_enc = channels[topic]
                    sid = w.register_schema(name, schema_enc, b"{}")
                elif topic == IMAGE_TOPIC:
                    enc, sid = "protobuf", register_schema(w, image_schema.message_type)
                else:
                    enc, sid = "json", w.register_schema(topic, "jsonschema", b"{}")
                ids[topic] = w.register_channel(topic, enc, sid)
            ns = 10**11 + k * 10**8
            w.add_message(ids[topic], log_time=ns, publish_time=ns, data=data, sequence=k)
        w.finish()


def image_message(data: bytes, fmt: str = "png") -> bytes:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    return CompressedImage(frame_id="camera", data=data, format=fmt).SerializeToString()


def raw_image_message(width: int, height: int, data: bytes, *, encoding: str = "mono8",
                      step: int | None = None) -> bytes:
    """A foxglove.RawImage message as it is given (nothing checked: it may lie)."""
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    return RawImage(frame_id="camera", width=width, height=height, encoding=encoding,
                    step=width if step is None else step, data=data).SerializeToString()


def chunk_offsets(path: Path) -> list[int]:
    with open(path, "rb") as f:
        return sorted(ci.chunk_start_offset for ci in make_reader(f).get_summary().chunk_indexes)


@dataclass(frozen=True)
class Measured:
    returncode: int
    stdout: str
    stderr: str
    max_rss_bytes: int
    seconds: float


_MEASURE = """
import resource, subprocess, sys, json
try:
    p = subprocess.run(sys.argv[2:], capture_output=True, text=True, timeout=float(sys.argv[1]))
    rc, out, err = p.returncode, p.stdout, p.stderr
except subprocess.TimeoutExpired as e:
    rc, out, err = -9, (e.stdout or b"").decode(errors="replace"), "TIMEOUT " + (e.stderr or b"").decode(errors="replace")
print(json.dumps({"rc": rc, "out": out, "err": err,
                  "rss_kib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))
"""


def measure(*argv: str, timeout: float = 120) -> Measured:
    """Run a command in a fresh child process and return its peak resident memory (the
    ``ru_maxrss`` of ``RUSAGE_CHILDREN`` in a parent that has run nothing else)."""
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", _MEASURE, str(timeout), *argv],
                       capture_output=True, text=True, timeout=timeout + 60)
    r = json.loads(p.stdout)
    return Measured(r["rc"], r["out"], r["err"], r["rss_kib"] * 1024, time.monotonic() - t0)


def strainwatch_measured(*args: str, timeout: float = 120) -> Measured:
    return measure(sys.executable, "-m", "daemon.cli", *args, timeout=timeout)


