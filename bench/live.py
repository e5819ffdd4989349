"""The live pipeline at camera rate: frames in, every frame recorded, strain in the Rerun stream.

    python bench/live.py [--sizes 1920x1080,2448x2048] [--fps 30] [--seconds 10] [--repeats 3]
                         [--formats raw,png] [--field] [--baseline-only]

The daemon's own :class:`daemon.pipeline.Run` — capture thread, tracker, recorder (MCAP, every
frame) and live view (a headless .rrd, Rerun's file sink) — fed by a camera of pre-rendered frames
(:class:`SequenceCamera`: it costs the pipeline nothing to render, as a machine-vision camera
costs nothing but the copy). The frames are a speckled strip stretched about the frame's centre,
so the gauge strain at every frame is known. The camera keeps time like a real one: frame k is
exposed at ``t0 + k / fps`` whether or not it is read, the driver holds the last 4 (a V4L2 ring),
and frames overwritten before they were read are counted lost (``frames_lost.behind``).

Extensometer mode, as the issue's: a gauge-mark band per mark (9 subsets of 51 px, as the demo),
no grid, the field off unless ``--field``. For each frame size and recording format it prints:

* paced at ``--fps``: frames captured, recorded, analysed (target >= 99 % at 5 Mpx, 30 frames/s,
  every frame recorded lossless), lost before delivery, and the latency from a frame's exposure to
  its strain being logged to the Rerun stream (median and p99; target p99 <= 20 ms at 30
  frames/s);
* the analysis capacity: frames per second the tracker measures, on its own thread, fed as fast
  as it takes them (target >= 300 frames/s at 1920 x 1080);
* the recording's CPU and bytes per frame (each format encoded as the recorder does it);
* the same for a naive baseline in the same run: OpenCV template matching (TM_CCOEFF_NORMED) of
  each mark's 51 px subset with a parabolic peak fit, its capacity and its strain error.

Medians over ``--repeats`` runs; the load average is printed before and after (the machine is
shared: the figures hold for that load).

Measured on 2026-12-25, 2 shared cores, load average ~1, 300 frames at 30 frames/s, 3 runs each:

* 2448 x 2048, raw recording: 300 of 300 recorded and analysed (target 99 %: met), none lost;
  latency median 8.5 ms, p99 17.4 ms (target 20 ms: met); the process 41 ms CPU per frame
  (1.24 cores), 4.76 MB per frame in the MCAP, max RSS 1.28 GB. Analysis capacity 405 frames/s
  (2.5 ms per frame). PNG: 114 ms per frame to encode (3.4 cores), so the recorder falls behind
  (its queue is bounded by ``recording.queue_mb``).
* 1920 x 1080, raw: 300 of 300, p99 13.5 ms, 0.72 cores; PNG 300 of 300, p99 12.3 ms, 2.1 cores.
  Analysis capacity 289-300 frames/s (3.3 ms CPU per frame; target 300: at the bar, missed in
  one run of two). With the full field beside it (``--field``): 300 of 300 analysed, p99 24.4 ms.
* Baseline (template matching): 3,200-3,400 frames/s, 77 and 28 microstrain max error against
  strainwatch's 21 and 20 on the same frames: 10x faster, 1.4-3.7x less accurate.

What it took (this session): the extensometer's reference is computed only around its subsets
(0.85 s -> 40 ms per reference at 5 Mpx: 24 frames were skipped at every start), a band's
subsets share one spline patch (9 patches -> 1 per mark: 6.2 -> 3 ms per frame), the ZNCC search
prepares only its windows, raw frames in zstd level-1 chunks instead of PNG, the live view's
pictures at 15 a second at most (its numbers at every frame) and logged after the numbers.
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# the daemon's own default (daemon/cli.py): the footerless file sink's warning is expected
os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd::file_sink=error")

from daemon.chunk_level import CHUNK_ZSTD_LEVEL  # noqa: E402
from daemon.config import RunConfig  # noqa: E402
from daemon.load_history import LoadHistory  # noqa: E402
from daemon.log_images import encode_image  # noqa: E402
from daemon.measurement import Measurement, prepare_kernels  # noqa: E402
from daemon.pipeline import Run  # noqa: E402
from daemon.runner import open_recording  # noqa: E402
from dic_core import synthetic  # noqa: E402
from drivers.base import Camera, EndOfStream, Frame, FrameLoss  # noqa: E402

TARGET_ANALYSED = 0.99
TARGET_P99_MS = 20.0
TARGET_CAPACITY = 300.0
#: distinct frames rendered (played forth and back: the strain rises and falls smoothly)
DISTINCT = 40
STRAIN_PER_FRAME = 1e-4
POISSON = 0.3
SUBSET = 51
BAND_HALF_WIDTH = 40


class SequenceCamera(Camera):
    """Pre-rendered frames delivered at ``fps`` like a free-running camera (``fps`` None: as fast
    as they are read, every one, like a file camera at ``pace=fast``).

    Frame k is exposed at ``t0 + k / fps`` (t0: the first read); ``read`` returns the oldest frame
    exposed and not yet read, waiting for the next exposure if none is. The driver holds at most
    ``ring`` frames: older ones are overwritten and counted lost (behind), as V4L2 does.
    """

    def __init__(self, frames: list[np.ndarray], *, count: int, fps: float | None, ring: int = 4):
        super().__init__()
        self.frames, self.count, self.fps, self.ring = frames, count, fps, ring
        self._next = 0
        self._t0: float | None = None
        #: index -> exposure time of the frames delivered (for the latency)
        self.exposed: dict[int, float] = {}

    @property
    def waits_for_reader(self) -> bool:
        return self.fps is None

    def _do_open(self) -> None:
        pass

    def _do_close(self) -> None:
        pass

    def image(self, k: int) -> np.ndarray:
        return self.frames[forth_and_back(k, len(self.frames))]

    def _do_read(self, timeout: float) -> Frame | None:
        if self._next >= self.count:
            raise EndOfStream(f"{self.count} frames delivered")
        now = time.monotonic()
        if self.fps is None:
            t = now
        else:
            if self._t0 is None:
                self._t0 = now
            newest = int((now - self._t0) * self.fps)  # the last frame exposed by now
            if newest - self._next >= self.ring:  # overwritten in the ring before they were read
                lost = min(newest - self.ring + 1, self.count) - self._next
                self._count_lost(FrameLoss.BEHIND, lost)
                self._next += lost
                if self._next >= self.count:
                    raise EndOfStream(f"{self.count} frames exposed")
            t = self._t0 + self._next / self.fps
            if t > now:
                if t - now > timeout:
                    time.sleep(timeout)
                    return None
                time.sleep(t - now)
        k = self._next
        self._next += 1
        self.exposed[k] = t
        return Frame(index=k, host_time=t, image=self.image(k), device_time=k / (self.fps or 30.0))

    def describe(self) -> dict:
        return {"driver": "SequenceCamera", "fps": self.fps, "frames": self.count}


def render_frames(width: int, height: int, n: int) -> tuple[list[np.ndarray], float, float]:
    """``n`` frames of a speckled strip, frame k stretched by ``k * STRAIN_PER_FRAME`` along x
    about the centre (Poisson contraction across), 2 grey levels of noise; and the marks' x."""
    rng = np.random.default_rng(7)
    # a speckle pattern rendered at a quarter of the size and enlarged: exact rendering of 5 Mpx
    # takes minutes, and the bench measures speed (the strain error is a sanity check)
    small = synthetic.render(synthetic.make_speckle(width / 2, height / 2, seed=3),
                             (height // 2, width // 2), bit_depth=None)
    base = cv2.resize(small.astype(np.float32), (width, height), interpolation=cv2.INTER_CUBIC)
    # The stretch by a cubic B-spline in double precision: OpenCV's warps round positions to
    # 1/32 px, which put 2-4e-4 of error into a 256 px gauge.
    coeffs = ndimage.spline_filter(base.astype(np.float64), order=3, mode="mirror")
    cx, cy = width / 2, height / 2
    frames = []
    for k in range(n):
        lx, ly = 1 + STRAIN_PER_FRAME * k, 1 - POISSON * STRAIN_PER_FRAME * k
        # output (row, col) -> input: the inverse of x' = c + l (x - c) on each axis
        img = ndimage.affine_transform(coeffs, [1 / ly, 1 / lx], offset=[cy - cy / ly, cx - cx / lx],
                                       order=3, prefilter=False, mode="mirror")
        img += rng.normal(0, 2.0, img.shape)
        frames.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return frames, 0.3 * width, 0.7 * width


def forth_and_back(k: int, n: int) -> int:
    """Which of ``n`` distinct frames is frame ``k``: 0 .. n-1, then back down, and again."""
    period = 2 * (n - 1)
    j = k % period
    return j if j < n else period - j


def true_strain(k: int) -> float:
    return STRAIN_PER_FRAME * forth_and_back(k, DISTINCT)


def run_config(width: int, height: int, xa: float, xb: float, *, fmt: str, field: bool) -> RunConfig:
    y = height / 2
    return RunConfig.model_validate({
        "camera": {"url": "sim://tensile"},  # not opened: the bench hands Run its camera
        "tracking": {"extensometer": {
            "point_a": [xa, y], "point_b": [xb, y], "subset_size": SUBSET,
            "band": {"half_length_px": 0, "half_width_px": BAND_HALF_WIDTH, "step_px": 10}},
            "search_radius": 20},
        "recording": {"image_format": fmt},
        "field": {"enabled": field},
    })


def one_run(frames, xa, xb, *, width, height, fps, count, fmt, field) -> dict:
    config = run_config(width, height, xa, xb, fmt=fmt, field=field)
    cam = SequenceCamera(frames, count=count, fps=fps)
    latencies: list[float] = []
    strain_err: list[float] = []
    with tempfile.TemporaryDirectory(prefix="strainwatch-live-") as tmp:
        rrd = Path(tmp) / "live.rrd"
        (Path(tmp) / "run").mkdir()
        rec, _ = open_recording("file", rrd)
        run = Run(config, camera=cam, load_source=None, out_dir=Path(tmp) / "run", rec=rec,
                  progress=lambda line: None)
        view = run.view
        draw = view.frame

        def frame_logged(**kw):  # the strain is in the Rerun stream when this returns
            draw(**kw)
            exposed = cam.exposed.get(kw["frame"])
            if exposed is not None:
                latencies.append(time.monotonic() - exposed)
            ext = kw.get("extensometer")
            if ext is not None and ext.strain is not None:
                strain_err.append(ext.strain - true_strain(kw["frame"]))

        view.frame = frame_logged
        r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        cam.open()
        summary = run.run()
        cam.close()
        wall = time.monotonic() - t0
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        rec.flush(timeout_sec=30)
        rec.disconnect()
        mcap_bytes = sum(f.stat().st_size for f in (Path(tmp) / "run").glob("*.mcap"))
        rss_mb = r1.ru_maxrss / 1024
    lat = np.array(latencies) * 1e3
    return {"captured": summary.frames_captured, "recorded": summary.frames_recorded,
            "analysed": summary.frames_analysed, "skipped": summary.frames_skipped_by_analysis,
            "lost": summary.frames_lost.total, "wall": wall, "count": count,
            "cpu_per_frame_ms": 1e3 * ((r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime))
            / max(summary.frames_captured, 1),
            "lat_p50": float(np.percentile(lat, 50)) if len(lat) else float("nan"),
            "lat_p99": float(np.percentile(lat, 99)) if len(lat) else float("nan"),
            "strain_err": float(np.max(np.abs(strain_err))) if strain_err else float("nan"),
            "mcap_mb_per_frame": mcap_bytes / 1e6 / max(summary.frames_recorded, 1),
            "max_rss_mb": rss_mb, "error": summary.error}


def tracker_capacity(frames, xa, xb, *, width, height, n: int) -> tuple[float, float]:
    """Frames per second Measurement.measure keeps up with on one thread (and its CPU per frame)."""
    config = run_config(width, height, xa, xb, fmt="raw", field=False)
    m = Measurement(config.tracking)
    no_load = LoadHistory().at(0.0)  # no load source: every frame carries no load
    cam = SequenceCamera(frames, count=n + 1, fps=None)
    cam.open()
    m.measure(cam.read(), no_load, test_time=0.0, tare_n=0.0)  # the reference
    t, c = time.perf_counter(), time.thread_time()
    for _ in range(n):
        m.measure(cam.read(), no_load, test_time=0.0, tare_n=0.0)
    wall, cpu = time.perf_counter() - t, time.thread_time() - c
    return n / wall, 1e3 * cpu / n


def baseline(frames, xa, xb, *, width, height, n: int) -> tuple[float, float]:
    """OpenCV template matching with a parabolic peak fit per axis: frames per second on one
    thread, and its largest strain error over the frames."""
    y = int(height / 2)
    h = SUBSET // 2
    search = 20
    ref = frames[0]
    marks = [(int(round(xa)), y), (int(round(xb)), y)]
    templates = [ref[my - h:my + h + 1, mx - h:mx + h + 1] for mx, my in marks]

    def peak(c: np.ndarray) -> tuple[float, float]:
        _, _, _, (px, py) = cv2.minMaxLoc(c)
        dx = dy = 0.0
        if 0 < px < c.shape[1] - 1:
            a, b, d = c[py, px - 1], c[py, px], c[py, px + 1]
            dx = 0.5 * (a - d) / (a - 2 * b + d) if a - 2 * b + d != 0 else 0.0
        if 0 < py < c.shape[0] - 1:
            a, b, d = c[py - 1, px], c[py, px], c[py + 1, px]
            dy = 0.5 * (a - d) / (a - 2 * b + d) if a - 2 * b + d != 0 else 0.0
        return px + dx - search, py + dy - search

    errs = []
    t = time.perf_counter()
    for k in range(n):
        img = frames[k % len(frames)]
        xs = []
        for (mx, my), tpl in zip(marks, templates):
            win = img[my - h - search:my + h + search + 1, mx - h - search:mx + h + search + 1]
            u, _v = peak(cv2.matchTemplate(win, tpl, cv2.TM_CCOEFF_NORMED))
            xs.append(mx + u)
        errs.append((xs[1] - xs[0]) / (marks[1][0] - marks[0][0]) - 1 - STRAIN_PER_FRAME * (k % len(frames)))
    return n / (time.perf_counter() - t), float(np.max(np.abs(errs)))


def recording_cost(frame: np.ndarray, fmt: str, repeats: int = 5) -> tuple[float, float]:
    """CPU ms and bytes per pixel of one frame's encoding as ``fmt``: PNG/JPEG as the recorder
    encodes it, raw as the MCAP writer compresses its chunks (zstd at strainwatch's level);
    bench/recording.py measures the whole recorder (chunks, CRCs, the write)."""
    import zstandard

    cpu = []
    for _ in range(repeats):
        c = time.thread_time()
        if fmt == "raw":
            data = zstandard.ZstdCompressor(level=CHUNK_ZSTD_LEVEL).compress(frame.tobytes())
        else:
            data = encode_image(frame, fmt)
        cpu.append(time.thread_time() - c)
    return 1e3 * statistics.median(cpu), len(data) / frame.size


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1920x1080,2448x2048")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--seconds", type=float, default=10.0, help="of paced frames per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--formats", default="raw,png", help="recording formats to run (raw, png, jpeg)")
    ap.add_argument("--field", action="store_true", help="the full field on beside the extensometer")
    ap.add_argument("--capacity-frames", type=int, default=300)
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f}  ({os.cpu_count()} cores)", flush=True)
    secs = prepare_kernels(run_config(1280, 800, 300, 900, fmt="raw", field=False).tracking)
    print(f"kernels ready in {secs:.1f} s", flush=True)
    for size in args.sizes.split(","):
        width, height = (int(v) for v in size.lower().split("x"))
        t = time.perf_counter()
        frames, xa, xb = render_frames(width, height, DISTINCT)
        print(f"\n== {width} x {height} ({width * height / 1e6:.1f} Mpx), {DISTINCT} distinct "
              f"frames rendered in {time.perf_counter() - t:.1f} s", flush=True)
        for fmt in args.formats.split(","):
            ms, bpp = recording_cost(frames[1], fmt)
            print(f"recording {fmt:4s}: {ms:6.1f} ms CPU per frame, {bpp:.3f} bytes/px "
                  f"({ms * args.fps / 1e3:.2f} cores at {args.fps:g} frames/s)", flush=True)
        cap = [tracker_capacity(frames, xa, xb, width=width, height=height, n=args.capacity_frames)
               for _ in range(args.repeats)]
        fps_cap = statistics.median(c[0] for c in cap)
        target = f"  (target >= {TARGET_CAPACITY:g}: {verdict(fps_cap >= TARGET_CAPACITY)})" \
            if (width, height) == (1920, 1080) else ""
        print(f"analysis capacity (extensometer, one thread): {fps_cap:.0f} frames/s, "
              f"{statistics.median(c[1] for c in cap):.2f} ms CPU per frame{target}", flush=True)
        base = [baseline(frames, xa, xb, width=width, height=height, n=args.capacity_frames)
                for _ in range(args.repeats)]
        print(f"baseline (cv2.matchTemplate + parabola): "
              f"{statistics.median(b[0] for b in base):.0f} frames/s, max strain error "
              f"{base[0][1] * 1e6:.0f} microstrain (ratio strainwatch/baseline capacity "
              f"{fps_cap / statistics.median(b[0] for b in base):.2f})", flush=True)
        count = int(args.fps * args.seconds)
        for fmt in args.formats.split(","):
            runs = [one_run(frames, xa, xb, width=width, height=height, fps=args.fps, count=count,
                            fmt=fmt, field=args.field) for _ in range(args.repeats)]
            for r in runs:
                if r["error"]:
                    print(f"  run error: {r['error']}")
            med = {k: statistics.median(r[k] for r in runs)
                   for k in runs[0] if isinstance(runs[0][k], (int, float))}
            share = med["analysed"] / count
            print(f"paced {args.fps:g} frames/s, recording {fmt}{' + field' if args.field else ''}, "
                  f"{count} frames exposed (medians of {len(runs)}):\n"
                  f"  recorded {med['recorded']:.0f}, analysed {med['analysed']:.0f} "
                  f"({100 * share:.1f} %, target >= {100 * TARGET_ANALYSED:g} %: "
                  f"{verdict(share >= TARGET_ANALYSED and med['recorded'] == count)}), "
                  f"skipped by the analysis {med['skipped']:.0f}, lost before delivery "
                  f"{med['lost']:.0f}\n"
                  f"  latency exposure -> strain in the Rerun stream: median {med['lat_p50']:.1f} ms,"
                  f" p99 {med['lat_p99']:.1f} ms (target <= {TARGET_P99_MS:g}: "
                  f"{verdict(med['lat_p99'] <= TARGET_P99_MS)})\n"
                  f"  process CPU {med['cpu_per_frame_ms']:.1f} ms per frame "
                  f"({med['cpu_per_frame_ms'] * args.fps / 1e3:.2f} cores), MCAP "
                  f"{med['mcap_mb_per_frame']:.2f} MB per frame, max RSS {med['max_rss_mb']:.0f} MB,"
                  f" strain error max {med['strain_err'] * 1e6:.1f} microstrain", flush=True)
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
