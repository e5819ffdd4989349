"""Peak memory of the log-reading commands on hostile logs (issue 10): decompression bombs and
huge frames (PNG and raw). Each command runs in a fresh child process; its peak RSS
(``ru_maxrss``) is printed beside the target (<= 1 GiB, no traceback).

    .venv/bin/python bench/hostile_memory.py            # every case
    .venv/bin/python bench/hostile_memory.py --timeout 60 --cases zstd-bomb,huge-png
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from daemon.log_images import ImageSchema  # noqa: E402
from daemon.mcap_log import CHUNK_SIZE_LIMIT, IMAGE_TOPIC  # noqa: E402
from hostile_files import (GIB, image_message, lz4_zeros, png_zeros,  # noqa: E402
                           raw_image_message, strainwatch_measured, write_bomb_log, write_log,
                           write_run_log, zstd_zeros)

TARGET_BYTES = GIB


def build(folder: Path) -> dict[str, Path]:
    cases = {}
    cases["zstd-bomb"] = folder / "zstd-bomb.mcap"  # 98 KB, 3 GiB decoded, declared 3 GiB
    write_bomb_log(cases["zstd-bomb"], zstd_zeros(3 * GIB), declared_size=3 * GIB)
    cases["zstd-bomb-past-declared"] = folder / "zstd-past.mcap"  # declared: the real chunk's size
    write_bomb_log(cases["zstd-bomb-past-declared"], zstd_zeros(3 * GIB))
    cases["lz4-bomb"] = folder / "lz4-bomb.mcap"  # 4.2 MB, 1 GiB decoded
    write_bomb_log(cases["lz4-bomb"], lz4_zeros(GIB), codec="lz4")
    cases["huge-png"] = folder / "huge-png.mcap"  # a 60000 x 60000 frame (3.5 MB)
    write_run_log(cases["huge-png"], frames=2, image=png_zeros(60000, 60000), chunk_size=1 << 20)
    cases["big-png"] = folder / "big-png.mcap"  # 30000 x 30000: under OpenCV's own 1 Gpx cap
    write_run_log(cases["big-png"], frames=2, image=png_zeros(30000, 30000), chunk_size=1 << 20)
    # the worst a log within the limits can do: one frame just under the chunk limit (127 MiB)
    cases["largest-frame"] = folder / "largest-frame.mcap"
    write_log(cases["largest-frame"], [(IMAGE_TOPIC, image_message(
        b"\x89PNG\r\n\x1a\n" + bytes((CHUNK_SIZE_LIMIT >> 20) - 1 << 20)))])
    # raw frames: one that declares 60000 x 60000 px over 12 bytes of data, and the largest that
    # is decoded (8192 x 7680 px, 16 bit: 120 MiB, in a chunk under the limit)
    cases["huge-raw"] = folder / "huge-raw.mcap"
    write_log(cases["huge-raw"], [(IMAGE_TOPIC, raw_image_message(60000, 60000, bytes(12)))] * 2,
              image_schema=ImageSchema.RAW)
    cases["largest-raw-frame"] = folder / "largest-raw-frame.mcap"
    write_log(cases["largest-raw-frame"], [(IMAGE_TOPIC, raw_image_message(
        8192, 7680, bytes(8192 * 7680 * 2), encoding="mono16", step=8192 * 2))],
        image_schema=ImageSchema.RAW)
    return cases


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timeout", type=float, default=120, help="per command, s")
    ap.add_argument("--cases", default=None, help="comma-separated case names")
    ap.add_argument("--commands", default="recover,replay,export", help="comma-separated")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="strainwatch-hostile-") as tmp:
        folder = Path(tmp)
        cases = build(folder)
        chosen = args.cases.split(",") if args.cases else list(cases)
        missed = 0
        print(f"{'case':26s} {'command':8s} {'exit':>5s} {'peak RSS':>10s}  target <= 1 GiB   first line")
        for name in chosen:
            log = cases[name]
            argv = {"recover": ["recover", str(log), "-o", str(folder / f"{name}.fixed.mcap")],
                    "replay": ["replay", str(log), "--save", str(folder / f"{name}.rrd")],
                    "export": ["export", str(log), "--csv", str(folder / f"{name}.csv"),
                               "--frames", str(folder / f"{name}-frames")]}
            for command in args.commands.split(","):
                m = strainwatch_measured(*argv[command], timeout=args.timeout)
                traceback = "Traceback" in m.stderr
                ok = m.max_rss_bytes <= TARGET_BYTES and not traceback and m.returncode >= 0
                missed += not ok
                lines = [ln for ln in (m.stderr + m.stdout).splitlines() if ln.strip()]
                first = ("TRACEBACK: " + lines[-1]) if traceback else (lines[0] if lines else "")
                print(f"{name:26s} {command:8s} {m.returncode:5d} {m.max_rss_bytes / 2**20:8.0f} MiB"
                      f"  {'met' if ok else 'MISSED':15s}  {first[:110]}", flush=True)
    print(f"{missed} missed")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
