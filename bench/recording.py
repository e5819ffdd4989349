"""Cost of recording a frame (``recording.image_format``): CPU per frame and bytes per pixel of
``raw`` (foxglove.RawImage, compressed in the MCAP writer's zstd chunks at strainwatch's level 1)
and ``png`` (OpenCV PNG, zlib level 1, then the same chunks), through the real recorder
(:class:`daemon.mcap_log.McapRecorder`: message, chunk, CRC, compression, the write to the file).

Frames are speckle images (``dic_core.synthetic``, 2 grey levels of sensor noise, each frame its
own noise, so no chunk holds two equal frames) of a 5 Mpx machine-vision camera (2448 x 2048) and
of the demo's camera (1280 x 800), 8-bit, and 16-bit for the large one. CPU is the recorder
thread's own time (``time.thread_time``: the machine is shared), per frame, the median of the
repeats; the target is a 30 frames/s camera on one core: <= 33 ms a frame.

The row ``raw zstd-3`` is what the mcap package's writer does on its own (``zstandard.compress``,
level 3, no option for the level); strainwatch has it compress at level 1
(:mod:`daemon.chunk_level`), and this benchmark swaps level 3 back in for that row only.

    .venv/bin/python bench/recording.py [--repeats 5] [--frames 8]
"""
from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import tempfile
import time
import types
from pathlib import Path

import mcap.writer
import numpy as np
import zstandard

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from daemon.log_images import ImageSchema, LoggedImage, encode_image  # noqa: E402
from daemon.mcap_log import McapRecorder  # noqa: E402
from dic_core import synthetic  # noqa: E402

TARGET_MS = 1000.0 / 30
SHAPES = ((2048, 2448), (800, 1280))


def speckle_frames(shape: tuple[int, int], n: int, bits: int) -> list[np.ndarray]:
    pattern = synthetic.make_speckle(shape[1], shape[0], seed=2)
    clean = synthetic.render(pattern, shape, bit_depth=None)
    rng = np.random.default_rng(0)
    return [synthetic.quantise(clean, noise_sigma=2.0, rng=rng, bit_depth=bits) for _ in range(n)]


def raw(image: np.ndarray) -> LoggedImage:
    return LoggedImage.from_pixels(image)


def png(image: np.ndarray) -> LoggedImage:
    return LoggedImage.compressed(encode_image(image, "png"), "png")


@contextlib.contextmanager
def writer_zstd_level(level: int | None):
    """The mcap writer's chunks compressed at ``level`` (None: strainwatch's) meanwhile."""
    if level is None:
        yield
        return
    compressor = zstandard.ZstdCompressor(level=level)
    real = mcap.writer.zstandard
    mcap.writer.zstandard = types.SimpleNamespace(compress=compressor.compress)
    try:
        yield
    finally:
        mcap.writer.zstandard = real


def one_pass(folder: Path, frames: list[np.ndarray], fmt: str) -> tuple[float, float]:
    """(CPU ms per frame, bytes per pixel) of recording ``frames`` into a new file."""
    with writer_zstd_level(3 if fmt == "raw zstd-3" else None):
        return _one_pass(folder, frames, fmt.split()[0])


def _one_pass(folder: Path, frames: list[np.ndarray], fmt: str) -> tuple[float, float]:
    rec = McapRecorder(folder / f"{fmt}.mcap", image_schema=ImageSchema.for_format(fmt),
                       viewer_layout=False)
    make = raw if fmt == "raw" else png
    start = rec.complete_offset
    t0 = time.thread_time()
    for k, image in enumerate(frames):
        rec.write_image(100.0 + 0.1 * k, make(image))
    rec.sync(fsync=False)  # the last chunk compressed and written too
    cpu = time.thread_time() - t0
    size = rec.complete_offset - start
    rec.close()
    (folder / f"{fmt}.mcap").unlink()
    return 1000.0 * cpu / len(frames), size / (len(frames) * frames[0].size)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--frames", type=int, default=8, help="distinct frames per pass")
    args = ap.parse_args()
    cases = [(shape, 8) for shape in SHAPES] + [(SHAPES[0], 16)]
    print(f"{'frame':>16s} {'bits':>4s} {'format':>10s} {'CPU ms/frame':>13s} {'bytes/px':>9s}  "
          f"target <= {TARGET_MS:.0f} ms (30 frames/s on one core)")
    with tempfile.TemporaryDirectory(prefix="strainwatch-recording-") as tmp:
        for shape, bits in cases:
            frames = speckle_frames(shape, args.frames, bits)
            for fmt in ("raw", "png", "raw zstd-3"):
                runs = [one_pass(Path(tmp), frames, fmt) for _ in range(args.repeats)]
                ms = statistics.median(r[0] for r in runs)
                bpp = statistics.median(r[1] for r in runs)
                verdict = "met" if ms <= TARGET_MS else "MISSED"
                print(f"{shape[1]:>7d} x {shape[0]:<6d} {bits:>4d} {fmt:>10s} {ms:13.1f} {bpp:9.3f}  "
                      f"{verdict}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
