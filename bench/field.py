"""Full-field updates per second beside an extensometer measured at every frame.

    python bench/field.py [--seconds 20] [--fps 10] [--subset 21 --step 11 | --auto]

1280 x 800 synthetic speckle frames stretched a little more at every frame (0.02 % per frame,
Poisson 0.3); the real field worker (its own process at nice +10, as in the daemon) is offered
every frame and takes the newest whenever it is free, while this process measures a demo-like
extensometer (two bands of 9 subsets of 51 px) at every frame, paced at ``--fps``. Targets
(issue 13): >= 5 full-field updates per second with >= 8,000 points (subset 21, strain
included), the extensometer still reported at every frame.

The machine is shared: the load average is printed before and after, and the figures hold for
that load only. Measured on 2026-12-17 (2 shared cores, load average 17 -> 12, ``--nice 0``):
8,165 points, 0.39 updates/s (target 5: MISSED; 2.8 s per update), the extensometer measured at
all 100 frames but at 123 ms median per frame against 100 ms between frames (MISSED). At the
daemon's nice +10 under a load of 22 the field process got ~3 % of a core and gave no update in
2.5 minutes.

Measured on 2026-12-25, quiet (load average 0.3 -> 0.9), the daemon's field settings (shape
function auto, nice +10): at 10 frames/s, 8,165 points (subset 21, step 11), 9.74 updates/s
(0.081 s median per update), the extensometer at all 200 frames, 10.9 ms median, 0 late: met;
``--auto`` (subset 19, step 10 chosen from the pattern), 9,625 points, 9.99 updates/s. At
30 frames/s: 5.71 updates/s (0.176 s per update: five frames' motion between updates), and the
extensometer measured every frame but 4 of 300 late (85.9 ms max). In the whole demo daemon,
whose simulated camera renders on the same cores, 5,123 points updated about 1.5 times a second.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import threading
import time

import cv2
import numpy as np

from daemon.config import parse_config
from daemon.field_worker import FieldWorker, field_settings
from dic_core import synthetic
from dic_core.extensometer import gauge_band_points
from dic_core.tracking import PointStatus, SubsetTracker
from drivers.base import Frame

SHAPE = (800, 1280)
TARGET_UPDATES_PER_S = 5.0
TARGET_POINTS = 8000
STRAIN_PER_FRAME = 2e-4


def frames(n: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """The reference (rendered) and ``n`` stretched frames (warped from a 2x render: fast, and
    exact enough for a speed benchmark)."""
    pattern = synthetic.make_speckle(SHAPE[1], SHAPE[0], seed=2)
    reference = synthetic.render(pattern, SHAPE, noise_sigma=2.0, rng=np.random.default_rng(0))
    centre = np.array([SHAPE[1] / 2, SHAPE[0] / 2])
    rng = np.random.default_rng(1)
    out = []
    for k in range(1, n + 1):
        lx, ly = 1 + STRAIN_PER_FRAME * k, 1 - 0.3 * STRAIN_PER_FRAME * k
        m = np.array([[lx, 0, centre[0] * (1 - lx)], [0, ly, centre[1] * (1 - ly)]])
        img = cv2.warpAffine(reference.astype(np.float32), m, SHAPE[::-1], flags=cv2.INTER_CUBIC,
                             borderMode=cv2.BORDER_REFLECT)
        img += rng.normal(0, 1.0, img.shape).astype(np.float32)
        out.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return reference, out


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--subset", type=int, default=21, help="field subset, px (the target's: 21)")
    ap.add_argument("--step", type=int, default=11, help="field grid step, px")
    ap.add_argument("--auto", action="store_true",
                    help="subset and step as the daemon chooses them by default (from the pattern)")
    ap.add_argument("--nice", type=int, default=10,
                    help="the field process' niceness (the daemon's: 10; 0 on a shared machine "
                         "where other users' work would starve it)")
    args = ap.parse_args()
    load_before = os.getloadavg()
    n = int(args.seconds * args.fps)
    print(f"rendering {n} frames of {SHAPE[1]} x {SHAPE[0]} ...", flush=True)
    reference, stretched = frames(n)
    # the daemon's field settings (shape function, search radius, ...) but for the grid
    defaults = field_settings(parse_config({"camera": {"url": "sim://tensile"}}))
    settings = dataclasses.replace(defaults, subset_size=None if args.auto else args.subset,
                                   step=None if args.auto else args.step, nice=args.nice)
    updates: list[tuple[float, float, float]] = []  # (wall time, compute s, converged fraction)
    grid: dict[str, int] = {}
    first = threading.Event()

    def deliver(u):
        updates.append((time.monotonic(), u.compute_s, float(u.result.converged.mean())))
        grid.update(points=len(u.result.points), subset=u.subset_size, step=u.step)
        first.set()

    events: list[str] = []
    worker = FieldWorker(settings, deliver=deliver, event=lambda k, t: events.append(f"{k}: {t}"))
    worker.start()
    a, b = np.array([320.0, 400.0]), np.array([960.0, 400.0])
    bands = np.vstack([gauge_band_points(m, half_length=0, half_width=40, step=10, angle_deg=0.0)
                       for m in (a, b)])
    ext = SubsetTracker(reference, bands, subset_size=51, search_radius=40)
    # the field's reference first (its process starting, kernels loading), then the clock runs
    worker.offer(Frame(index=0, host_time=time.monotonic(), image=reference), 0.0)
    if not first.wait(timeout=600):
        raise SystemExit(f"the field worker gave no update in 600 s: {events}")
    updates.clear()
    ext_ms, late = [], 0
    interval = 1.0 / args.fps
    t0 = time.monotonic()
    for k, image in enumerate(stretched, start=1):
        due = t0 + (k - 1) * interval
        time.sleep(max(0.0, due - time.monotonic()))
        s = time.perf_counter()
        r = ext.track(image)
        ext_ms.append(1e3 * (time.perf_counter() - s))
        late += time.monotonic() > due + interval  # not done before the next frame was due
        if not (r.status == PointStatus.CONVERGED).all():
            events.append(f"extensometer: frame {k}: {(r.status != 0).sum()} points not converged")
        worker.offer(Frame(index=k, host_time=time.monotonic(), image=image), k * interval)
    wall = time.monotonic() - t0
    worker.close()
    load_after = os.getloadavg()
    rate = len(updates) / wall
    compute = np.array([u[1] for u in updates]) if updates else np.array([np.nan])
    n_points = grid["points"]
    print(f"\nfull field, {n_points} points (subset {grid['subset']}, step {grid['step']}"
          f"{', chosen from the pattern' if args.auto else ''}; strain window 7; shape function "
          f"{settings.shape_function}), {SHAPE[1]} x {SHAPE[0]}, {len(stretched)} frames at "
          f"{args.fps:g} fps over {wall:.1f} s")
    print(f"  points per update        {n_points:8d}      target >= {TARGET_POINTS}   "
          f"{verdict(n_points >= TARGET_POINTS)}")
    print(f"  field updates per second {rate:8.2f}      target >= {TARGET_UPDATES_PER_S:g}      "
          f"{verdict(rate >= TARGET_UPDATES_PER_S)}")
    print(f"  field update, compute    {np.median(compute):8.3f} s median, {compute.max():.3f} s max "
          f"(in the field process, strain included)")
    if updates:
        print(f"  points converged         {100 * np.mean([u[2] for u in updates]):8.1f} %")
    print(f"  extensometer             {len(ext_ms)} of {len(stretched)} frames measured, "
          f"{np.median(ext_ms):.1f} ms median, {np.max(ext_ms):.1f} ms max per frame; "
          f"{late} frames not done before the next was due   target: every frame   "
          f"{verdict(len(ext_ms) == len(stretched) and late == 0)}")
    print(f"  field process niceness   {args.nice:8d}      (the daemon's: 10)")
    print(f"  frames the field skipped  {worker.skipped} (offered while it was busy)")
    print(f"  load average             {load_before[0]:.1f} before, {load_after[0]:.1f} after, on "
          f"{os.cpu_count()} cores: the machine is shared, these figures hold for that load")
    if rate < TARGET_UPDATES_PER_S:
        need = 1.0 / TARGET_UPDATES_PER_S
        print(f"  limit: one update takes {np.median(compute):.2f} s of the field process' share "
              f"of the CPU (nice {args.nice:+d}, beside the extensometer and the other users); the target "
              f"needs {need:.2f} s: IC-GN over {n_points} subsets of {grid['subset']} px and the frame's "
              "B-spline, each update")
    for e in events[:10]:
        print(f"  note: {e}")


if __name__ == "__main__":
    main()
