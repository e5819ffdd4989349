"""Accuracy of the live two-point extensometer on the simulated tensile test, per phase.

Frames are rendered by the simulated camera at chosen test times (both render modes, sensor
noise 2 grey levels), tracked in order by the daemon's tracker exactly as live, and compared
with the model's true strain between the two material points. Prints each figure beside its
target (issue 2: within 0.5 % of reading over the elastic and plastic range).

    python bench/extensometer.py [--frames 60] [--modes exact,fast]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from dic_core.extensometer import extensometer_strain
from dic_core.tracking import PointStatus, SubsetTracker
from drivers.simulated.camera import SimulatedCamera
from drivers.simulated.clock import TestClock
from drivers.simulated.tensile import TensileTestModel

TARGET_REL = 0.005
ISO_ABS_UM = 1.5  # ISO 9513 class 0.5: 0.5 % of reading or 1.5 um, whichever is larger


def run(mode: str, n_frames: int, subset: int, seed: int = 1) -> dict:
    model = TensileTestModel(seed=seed)
    camera = SimulatedCamera(model, TestClock(t0=0.0, speed=1.0), mode=mode, noise_sigma=2.0, seed=seed)
    xa, xb = model.gauge_marks
    points = np.array([[xa, model.axis_y], [xb, model.axis_y]])
    l0_mm = (xb - xa) * model.mm_per_px
    # denser sampling of the elastic range and the knee, where relative errors are hardest
    t_knee = model.time_at_strain(0.01)
    times = np.concatenate([np.linspace(0, t_knee, n_frames // 2, endpoint=False),
                            np.linspace(t_knee, model.duration_s * 0.999, n_frames - n_frames // 2)])
    tracker = None
    rows, track_s = [], []
    for k, t in enumerate(times):
        img = camera.render(float(t), rng=camera.frame_rng(k))
        if tracker is None:
            tracker = SubsetTracker(img, points, subset_size=subset)
            continue
        t0 = time.perf_counter()
        r = tracker.track(img)
        track_s.append(time.perf_counter() - t0)
        if not np.all(r.status == PointStatus.CONVERGED):
            rows.append((t, np.nan, np.nan))
            continue
        meas = extensometer_strain(r.points[0], r.points[1], np.array([r.u[0], r.v[0]]),
                                   np.array([r.u[1], r.v[1]]))
        true = model.extensometer_strain(xa, xb, float(t))
        rows.append((t, true, meas))
    a = np.array(rows, dtype=float)
    return {"mode": mode, "subset": subset, "t": a[:, 0], "true": a[:, 1], "meas": a[:, 2],
            "l0_mm": l0_mm, "uts": model.uts_strain, "track_ms": 1e3 * np.median(track_s)}


def report(res: dict) -> None:
    true, meas = res["true"], res["meas"]
    lost = int(np.isnan(meas).sum())
    err = meas - true
    iso = ISO_ABS_UM * 1e-3 / res["l0_mm"]
    print(f"\n== render mode {res['mode']}, extensometer subsets {res['subset']} px, "
          f"L0 {res['l0_mm']:.1f} mm, median track {res['track_ms']:.1f} ms/frame, lost {lost} ==")
    print(f"{'range':32s} {'n':>4s} {'max |rel|':>10s} {'median':>8s} {'max |abs|':>10s} "
          f"{'std':>8s}   target")
    for name, sel in [("elastic (< 0.08 %)", (true > 1e-4) & (true < 8e-4)),
                      ("yield knee (0.08 .. 1 %)", (true >= 8e-4) & (true < 0.01)),
                      ("plastic (1 % .. uniform)", (true >= 0.01) & (true <= res["uts"])),
                      ("necking (to fracture)", true > res["uts"])]:
        sel = sel & ~np.isnan(meas)
        if not sel.any():
            continue
        rel = np.abs(err[sel]) / true[sel]
        print(f"{name:32s} {sel.sum():4d} {100 * rel.max():9.3f}% {100 * np.median(rel):7.3f}% "
              f"{1e6 * np.abs(err[sel]).max():7.1f} ue {1e6 * err[sel].std():6.1f} ue   "
              f"<= {100 * TARGET_REL:.1f} % of reading"
              + ("" if rel.max() <= TARGET_REL else
                 f"  MISSED; ISO 9513 cl. 0.5 abs. limit {1e6 * iso:.0f} ue "
                 f"{'met' if np.abs(err[sel]).max() <= iso else 'missed'}"))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--modes", default="exact,fast")
    p.add_argument("--subset", type=int, default=51)
    args = p.parse_args()
    for mode in args.modes.split(","):
        report(run(mode, args.frames, args.subset))


if __name__ == "__main__":
    main()
