"""The live view's memory per frame, by the Rerun SDK's batch size (issue 10: the soak's growth).

Feeds ``daemon.live_view.LiveView`` synthetic frames as fast as it takes them — a 1280 x 800 JPEG
(~250 kB), 22 points with arrows, the extensometer with its label and tags, 5 loads and a status
every 10 frames, the curves when due — into a file sink, each configuration in a process of its
own, and prints the RSS every 1000 frames and its least-squares slope after the warm-up, beside
the target (flat: the soak's 10 MB/h at 10 frames/s is 0.28 MB per 1000 frames).

    .venv/bin/python bench/view_memory.py                       # 12000 frames, 2 MiB / 256 KiB / 64 KiB
    .venv/bin/python bench/view_memory.py --frames 30000 --flush-kib 256

Found (2-core machine, beside a test suite and 6 CPU hogs; 12000 frames, RSS at the end):
default 2 MiB batches grow 15-25 MB per 1000 frames; 256 KiB, 2.6 MB per 1000 (312 MB at the
end, against 236 MB at the start); 64 KiB, 6 MB per 1000. The Python heap (tracemalloc) grows
1.1 MB over 3000 frames and the Arrow pool stays at 11-27 MB: the growth is the SDK's native
memory. The daemon batches at 256 KiB (daemon.runner.VIEW_FLUSH_NUM_BYTES).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TARGET_MB_PER_1000 = 0.28


def _rss_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return float(line.split()[1]) / 1024
    return float("nan")


def feed(frames: int, flush_bytes: int | None, rrd: str, footer: bool) -> dict:
    """One configuration, in this process: RSS every 1000 frames, CPU seconds."""
    sys.path.insert(0, str(ROOT))
    import cv2
    import rerun as rr

    from daemon.live_view import LiveView
    from dic_core.extensometer_reading import ExtensometerReading, ExtensometerStatus

    config = None if flush_bytes is None else rr.ChunkBatcherConfig(flush_num_bytes=flush_bytes)
    rec = rr.RecordingStream("strainwatch-view-memory", batcher_config=config)
    rec.save(rrd, write_footer=footer)  # the daemon writes none (daemon.runner.open_recording)
    view = LiveView(rec)
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 255, (800, 1280)).astype(np.uint8), (0, 0), 1.0)
    jpegs = []
    for i in range(8):
        img = base.copy()
        img[i * 50, :] = 255
        jpegs.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes())
    points = np.array([[100.0 + 40 * i, 400.0] for i in range(22)])
    status = np.zeros(len(points), np.uint8)
    rss = []
    for i in range(frames + 1):
        t, strain = i / 10, 1e-5 * i
        for k in range(5):
            view.load(t + k / 50, 70_000 * strain + k, 0.01 * i)
        if i % 10 == 0:
            view.status(t, {"frame_rate_hz": 10.0, "load_rate_hz": 50.0})
        reading = ExtensometerReading(
            status=ExtensometerStatus(list(ExtensometerStatus)[0]), point_a=(300.0, 400.0),
            point_b=(900.0, 400.0), current_a=(300.0, 400.0),
            current_b=(900.0 + 600 * strain, 400.0), l0_px=600.0, length_px=600 * (1 + strain),
            strain=strain, zncc=(0.99, 0.99))
        view.frame(frame=i, test_time=t, jpeg=jpegs[i % 8], points=points, u=np.full(22, 0.1),
                   v=np.zeros(22), status=status, extensometer=reading, load_n=70_000 * strain)
        if i % 1000 == 0:
            rss.append(_rss_mb())
    rec.flush()
    return {"rss_mb": rss, "cpu_s": time.process_time()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12000)
    ap.add_argument("--flush-kib", type=int, action="append", default=None,
                    help="batch size(s) to try, KiB; 0: the SDK's default (default: 0, 256, 64)")
    ap.add_argument("--warmup", type=int, default=3000, help="frames left out of the slope")
    ap.add_argument("--rrd", default="/dev/null", help="where the recording goes")
    ap.add_argument("--footer", action="store_true",
                    help="write the .rrd footer (the SDK's default; the daemon writes none)")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        print(json.dumps(feed(args.frames, args.child or None, args.rrd, args.footer)))
        return 0
    met_any = False
    for kib in args.flush_kib or [0, 256, 64]:
        out = subprocess.run([sys.executable, __file__, "--frames", str(args.frames), "--rrd",
                              args.rrd, "--child", str(kib * 1024)]
                             + (["--footer"] if args.footer else []), capture_output=True,
                             text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        rss = np.array(r["rss_mb"])
        at = np.arange(len(rss)) * 1000
        warm = at >= args.warmup
        slope = float(np.polyfit(at[warm], rss[warm], 1)[0] * 1000) if warm.sum() >= 3 else float("nan")
        met = abs(slope) <= TARGET_MB_PER_1000
        met_any |= met
        name = "SDK default (2 MiB)" if kib == 0 else f"{kib} KiB"
        print(f"batches {name:>20}: RSS {rss[0]:.0f} -> {rss[-1]:.0f} MB over {args.frames} frames, "
              f"{slope:+.2f} MB per 1000 frames after {args.warmup} (target <= "
              f"{TARGET_MB_PER_1000} -> {'met' if met else 'MISSED'}), CPU {r['cpu_s']:.1f} s")
        print("   RSS every 1000 frames:", " ".join(f"{v:.0f}" for v in rss), flush=True)
    return 0 if met_any else 1


if __name__ == "__main__":
    sys.exit(main())
