"""Soak: the daemon's memory over a long run (issue 10: RSS grew 3.6 MB/min over 25 minutes).

Runs the demo rig (1280 x 800 at 10 frames/s, the demo's extensometer, grid and dots, the UTM at
50 Hz) for ``--minutes`` of wall time, samples the daemon's RSS every few seconds, prints it
every minute, and at the end the least-squares slope of RSS after the warm-up, beside the target.

    .venv/bin/python bench/soak.py                        # short: 5 minutes of real time
    .venv/bin/python bench/soak.py --minutes 60           # the real-time soak (an hour, or more)
    .venv/bin/python bench/soak.py --minutes 8 --pacing lock-step --speed 20   # quick, accelerated

Flat means: after the warm-up, RSS grows by at most ``--target-mb-per-h`` (default 10 MB/h, so
under 80 MB over an 8-hour test, against the 1.7 GB the issue measured). The slope is fitted by
least squares over every sample after the warm-up, so one garbage-collection step does not
decide it; the RSS at the start and end of that window is printed beside it.

The test lasts longer than the soak (the model's ``duration_s`` is set to fit), frames are
recorded as JPEG in 5-minute segments and closed segments are deleted as they appear (``--keep``
keeps them), and the live view's .rrd goes to ``--rrd`` (default: ``/dev/null``, so the SDK's
file sink is exercised without filling the disk). ``--env NAME=VALUE`` sets the daemon's
environment (e.g. ``MALLOC_ARENA_MAX=2`` to compare).

Found so far (2-core machine shared with other work, load average ~14): with tracking, +471 MB/h
over 6.4 min after warm-up (+20 MB per 1000 frames); ``--no-tracking``, flat (-39 MB/h over
3.4 min, 404 -> 403 MB). Bisected in the fifth session: without the live view the daemon is flat
(524-527 MB over 7 min); the Python heap and the Arrow pool stay flat with it; the growth is the
Rerun SDK's native memory and follows its batch size (bench/view_memory.py: 15-25 MB per 1000
frames with its 2 MiB batches, 2.6 MB at 256 KiB). The daemon now batches at 256 KiB.

Sixth session, quiet machine, the daemon at 256 KiB batches: still +711 MB/h over 12 min (+19.9 MB
per 1000 frames), so the batch size was not the daemon's growth. 7-minute soaks side by side
(warm-up 1.5 min), each a change tried alone: as it is +693 MB/h; MIMALLOC_PURGE_DELAY=0 and
MIMALLOC_ABANDONED_PAGE_PURGE=1 +584 (mimalloc, linked by the Rerun SDK, peaked at 5.8 MiB
committed: not it); MALLOC_ARENA_MAX=2 +446; malloc_trim(0) every 30 s +521; the view flushing
the SDK every second +434, and with the .rrd on a real file +678: all within the spread of the
baseline (430-710 MB/h). memray --native over 5.5 min: what is left at the end is the trackers'
reference data and the simulated camera's texture, so the growth is freed at exit (held by a live
object, not leaked). Not found yet.

Seventh session: found. memray's high-water mark holds 1.07 GB as one mimalloc arena (the Rerun
SDK allocates with mimalloc: memray sees its arenas, not what is in them) and an 84 MB buffer of
the .rrd encoder's thread. The SDK's file sink keeps the footer's chunk index in memory until the
file is closed: ~300 bytes a chunk, growing with every chunk logged, /dev/null or not (100,000
chunks of a scalar: +31 MB with the footer, +0.0 MB with ``write_footer=False``). The daemon now
writes its .rrd without a footer and adds it when the run ends (daemon/rrd_footer.py). 7 minutes, quiet machine, the
field on (the new default): +115 MB/h after warm-up (+3.3 MB per 1000 frames; 573 -> 588 MB),
against +430..+710 MB/h before: six times less, still not the 10 MB/h target. What is left is not
found yet.

Eighth session, the real-time soak: 60 minutes at 10 frames/s, field on, beside other work on
~1 core (test suites, benches): +47.1 MB/h after a 10-minute warm-up (600.4 -> 633.7 MB over 50
minutes, +1.47 MB per 1000 frames; target 10 MB/h: MISSED), and the threads grew 26 -> 48, two
at every 5-minute segment. The Rerun SDK keeps the two threads (and some memory) of every
blueprint it saves for the life of the process, and each segment's .rbl layout was one; RSS
stepped up with them. Later segments' layouts are now written by child processes
(daemon/log_blueprint.py). With that, 22 minutes beside the CI suite: threads flat at 26 through
3 rotations, +20.8 MB/h after a 6-minute warm-up (594.4 -> 601.7 MB over 16 minutes, +0.61 MB
per 1000 frames): halved, still MISSED; a 1-hour soak of this code is still to be run.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daemon.config import bundled_config_path  # noqa: E402


def proc_memory(pid: int) -> dict[str, float]:
    """RSS, its anonymous part (heap, arenas, numpy) and threads of a process, MB."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "RssAnon", "RssFile", "Threads"):
            fields[key] = float(value.split()[0])
    return {"rss_mb": fields["VmRSS"] / 1024, "anon_mb": fields.get("RssAnon", 0.0) / 1024,
            "threads": fields.get("Threads", 0.0)}


def soak_config(folder: Path, *, minutes: float, speed: float, pacing: str, fps: float,
                tracking: bool) -> Path:
    cfg = yaml.safe_load(bundled_config_path("demo").read_text())
    # the test outlasts the soak: fracture after the soak's test time, with room for the arming
    cfg["simulation"].update(speed=speed, pacing=pacing)
    cfg["simulation"]["model"]["duration_s"] = float(minutes * 60 * speed * 1.5 + 600)
    cfg["camera"]["url"] = f"sim://tensile?fps={fps:g}&mode=fast&noise=2"
    cfg["recording"] = {"image_format": "jpeg", "jpeg_quality": 80, "segment_minutes": 5}
    if not tracking:
        cfg["tracking"] = {}
    path = folder / "soak.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def slope_mb_per_h(t_s: np.ndarray, rss_mb: np.ndarray) -> float:
    """Least-squares slope of RSS against time, MB per hour."""
    if len(t_s) < 3:
        return float("nan")
    return float(np.polyfit(t_s / 3600.0, rss_mb, 1)[0])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=5.0,
                    help="wall minutes to run (default 5; 60 or more for the real soak)")
    ap.add_argument("--warmup-minutes", type=float, default=None,
                    help="left out of the slope (default: a sixth of the run, 1.5-10 min)")
    ap.add_argument("--every-s", type=float, default=5.0, help="RSS sample interval, s")
    ap.add_argument("--print-every-s", type=float, default=60.0, help="printed line interval, s")
    ap.add_argument("--speed", type=float, default=1.0, help="test seconds per wall second")
    ap.add_argument("--pacing", choices=("wall", "lock-step"), default="wall")
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--no-tracking", action="store_true", help="no DIC (capture and sinks only)")
    ap.add_argument("--rrd", default="/dev/null", help="where the live view's .rrd goes")
    ap.add_argument("--env", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--out", type=Path, default=None, help="run folder (default: a temporary one)")
    ap.add_argument("--keep", action="store_true", help="keep closed MCAP segments")
    ap.add_argument("--target-mb-per-h", type=float, default=10.0)
    args = ap.parse_args()
    warmup_min = (args.warmup_minutes if args.warmup_minutes is not None
                  else min(10.0, max(1.5, args.minutes / 6)))

    tmp = tempfile.TemporaryDirectory(prefix="strainwatch-soak-")
    folder = Path(tmp.name)
    out = args.out or folder / "run"
    cfg = soak_config(folder, minutes=args.minutes, speed=args.speed, pacing=args.pacing,
                      fps=args.fps, tracking=not args.no_tracking)
    env = dict(os.environ)
    for item in args.env:
        name, _, value = item.partition("=")
        env[name] = value
    cmd = [sys.executable, "-m", "daemon.cli", "run", "-c", str(cfg), "--headless", "--out",
           str(out), "--rrd", args.rrd, "--socket", str(folder / "c.sock")]
    print(f"soak: {args.minutes:g} min, pacing {args.pacing}, speed {args.speed:g}, "
          f"{args.fps:g} frames/s, tracking {'off' if args.no_tracking else 'on'}, "
          f"warm-up {warmup_min:g} min, env {args.env or 'default'}", flush=True)
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    last_status = [""]
    frames = [0]
    tail: list[str] = []

    def read_output() -> None:
        for line in proc.stdout:
            if line.startswith("t="):
                last_status[0] = line.strip()
                frames[0] = int(line.split("frames ", 1)[1].split()[0])
            else:
                tail.append(line.rstrip())
                del tail[:-40]

    reader = threading.Thread(target=read_output, daemon=True)
    reader.start()
    samples: list[tuple[float, dict]] = []
    t0 = time.monotonic()
    next_print = 0.0
    try:
        while proc.poll() is None and time.monotonic() - t0 < 60 * args.minutes:
            t = time.monotonic() - t0
            try:
                samples.append((t, {**proc_memory(proc.pid), "frames": frames[0]}))
            except (FileNotFoundError, ProcessLookupError):
                break
            if not args.keep:  # closed segments are complete: free the disk
                segments = sorted(out.glob("run-*.mcap")) + [out / "run.mcap"]
                newest = max(segments, key=lambda p: p.stat().st_mtime if p.exists() else 0)
                for p in segments:
                    if p != newest and p.exists():
                        p.unlink()
            if t >= next_print:
                m = samples[-1][1]
                print(f"{t / 60:6.1f} min  RSS {m['rss_mb']:8.1f} MB (anon {m['anon_mb']:8.1f})  "
                      f"threads {m['threads']:.0f}  | {last_status[0][:110]}", flush=True)
                next_print += args.print_every_s
            time.sleep(args.every_s)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=120)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        reader.join(timeout=10)
    ended_early = time.monotonic() - t0 < 60 * args.minutes - 2 * args.every_s
    t = np.array([s[0] for s in samples])
    rss = np.array([s[1]["rss_mb"] for s in samples])
    anon = np.array([s[1]["anon_mb"] for s in samples])
    warm = t >= 60 * warmup_min
    slope = slope_mb_per_h(t[warm], rss[warm])
    slope_anon = slope_mb_per_h(t[warm], anon[warm])
    print("\n".join(tail[-12:]))
    if ended_early:
        print(f"the daemon ended after {t[-1] / 60 if len(t) else 0:.1f} min (exit {proc.returncode}), "
              f"before the {args.minutes:g} min asked", flush=True)
    if warm.sum() >= 3:
        met = abs(slope) <= args.target_mb_per_h
        print(f"RSS after warm-up ({warmup_min:g} min): {rss[warm][0]:.1f} -> {rss[warm][-1]:.1f} MB "
              f"over {(t[warm][-1] - t[warm][0]) / 60:.1f} min; peak {rss.max():.1f} MB")
        f = np.array([s[1]["frames"] for s in samples])[warm]
        if f[-1] > f[0]:
            per_frame = np.polyfit(f, rss[warm], 1)[0]
            print(f"RSS per 1000 frames after warm-up: {1000 * per_frame:+.2f} MB "
                  f"({f[-1] - f[0]} frames, {(f[-1] - f[0]) / (t[warm][-1] - t[warm][0]):.1f} /s)")
        print(f"RSS slope after warm-up: {slope:+.1f} MB/h (anonymous memory {slope_anon:+.1f} MB/h)"
              f"   target: flat, |slope| <= {args.target_mb_per_h:g} MB/h  -> "
              f"{'met' if met else 'MISSED'}")
    else:
        print("too few samples after the warm-up to fit a slope: run longer")
        met = False
    tmp.cleanup() if args.out is None else None
    return 0 if met and not ended_early else 1


if __name__ == "__main__":
    sys.exit(main())
