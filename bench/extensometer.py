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

from dic_core.extensometer import extensometer_strain, gauge_band_points, mark_displacement
from dic_core.tracking import PointStatus, SubsetTracker
from drivers.simulated.camera import SimulatedCamera
from drivers.simulated.clock import TestClock
from drivers.simulated.tensile import TensileTestModel

TARGET_REL = 0.005
ISO_ABS_UM = 1.5  # ISO 9513 class 0.5: 0.5 % of reading or 1.5 um, whichever is larger


def run(mode: str, n_frames: int, subset: int, seed: int = 1, band=None,
        reference_frames: int = 1) -> dict:
    """``band``: None (one subset per mark) or (half_length, half_width, step) px;
    ``reference_frames``: the reference is the mean of that many frames of the specimen at rest
    (each with its own noise), as the daemon's ``tracking.reference_frames`` does."""
    model = TensileTestModel(seed=seed)
    camera = SimulatedCamera(model, TestClock(t0=0.0, speed=1.0), mode=mode, noise_sigma=2.0, seed=seed)
    xa, xb = model.gauge_marks
    marks = np.array([[xa, model.axis_y], [xb, model.axis_y]])
    if band is None:
        points, n_a = marks, 1
    else:
        pa, pb = (gauge_band_points(m, half_length=band[0], half_width=band[1], step=band[2])
                  for m in marks)
        points, n_a = np.vstack([pa, pb]), len(pa)
    l0_mm = (xb - xa) * model.mm_per_px
    # a third of the frames in the elastic range and a third in the knee, where relative
    # errors are hardest
    t_yield, t_knee = model.time_at_strain(model.yield_strain), model.time_at_strain(0.01)
    n3 = n_frames // 3
    times = np.concatenate([np.linspace(0, t_yield, n3, endpoint=False),
                            np.linspace(t_yield, t_knee, n3, endpoint=False),
                            np.linspace(t_knee, model.duration_s * 0.999, n_frames - 2 * n3)])
    tracker = None
    rows, track_s = [], []
    for k, t in enumerate(times):
        img = camera.render(float(t), rng=camera.frame_rng(k))
        if tracker is None:
            extra = [camera.render(float(t), rng=camera.frame_rng(10_000 + j))
                     for j in range(reference_frames - 1)]
            reference = np.mean([img, *extra], axis=0) if extra else img
            tracker = SubsetTracker(reference, points, subset_size=subset)
            continue
        t0 = time.perf_counter()
        r = tracker.track(img)
        track_s.append(time.perf_counter() - t0)
        conv = r.status == PointStatus.CONVERGED
        u, v = np.where(conv, r.u, np.nan), np.where(conv, r.v, np.nan)
        w = 1.0 / (r.sigma_u ** 2 + r.sigma_v ** 2)
        da, _ = mark_displacement(points[:n_a], u[:n_a], v[:n_a], marks[0], weights=w[:n_a])
        db, _ = mark_displacement(points[n_a:], u[n_a:], v[n_a:], marks[1], weights=w[n_a:])
        if not np.all(np.isfinite(np.r_[da, db])):
            rows.append((t, np.nan, np.nan))
            continue
        meas = extensometer_strain(marks[0], marks[1], da, db)
        true = model.extensometer_strain(xa, xb, float(t))
        rows.append((t, true, meas))
    a = np.array(rows, dtype=float)
    return {"mode": mode, "subset": subset, "band": band, "points": len(points),
            "reference_frames": reference_frames, "t": a[:, 0], "true": a[:, 1], "meas": a[:, 2],
            "l0_mm": l0_mm, "uts": model.uts_strain, "track_ms": 1e3 * np.median(track_s)}


def strain_noise_bounds(model: TensileTestModel, subset: int, noise_sigma: float = 2.0) -> dict:
    """Cramer-Rao bounds (std, strain) of any unbiased estimator of the gauge strain, from the
    reference image's intensity gradients with noise ``noise_sigma`` in both images [1]_:
    one ``subset`` per mark, and every pixel of the parallel section between the marks
    (the slope of u(x) fitted to all of them -- the most any single frame can tell).

    .. [1] Wang, Y. Q., Sutton, M. A., et al. "Quantitative error assessment in pattern
       matching: effects of intensity pattern noise, interpolation, strain and image contrast
       on motion measurements." Strain 45 (2009) 160-178.
    """
    img = SimulatedCamera(model, TestClock(t0=0.0, speed=1.0), mode="exact", noise_sigma=0.0,
                          seed=0).render(0.0, rng=np.random.default_rng(0)).astype(float)
    # a fourth-order difference: central differences smooth a 2.5-px speckle's gradients
    gx = np.zeros_like(img)
    gx[:, 2:-2] = (img[:, :-4] - 8 * img[:, 1:-3] + 8 * img[:, 3:-1] - img[:, 4:]) / 12.0
    (xa, xb), y = model.gauge_marks, model.axis_y
    h = subset // 2
    var_u = [2 * noise_sigma ** 2 / np.sum(gx[int(y) - h:int(y) + h + 1, int(x) - h:int(x) + h + 1] ** 2)
             for x in (xa, xb)]
    two = np.sqrt(sum(var_u)) / (xb - xa)
    half_w = int(model.half_width_px(np.array([model.centre_x]))[0]) - 2
    sec = gx[int(y) - half_w:int(y) + half_w + 1, int(xa):int(xb) + 1]
    xs = np.arange(int(xa), int(xb) + 1) - 0.5 * (xa + xb)
    whole = np.sqrt(2 * noise_sigma ** 2 / np.sum(sec ** 2 * xs[None, :] ** 2))
    return {"two_subsets": float(two), "whole_section": float(whole)}


def report(res: dict) -> None:
    true, meas = res["true"], res["meas"]
    lost = int(np.isnan(meas).sum())
    err = meas - true
    iso = ISO_ABS_UM * 1e-3 / res["l0_mm"]
    where = ("one per mark" if res["band"] is None else
             f"{res['points'] // 2} per mark in a band +-{res['band'][0]:g} x +-{res['band'][1]:g} px")
    if res["reference_frames"] > 1:
        where += f", reference the mean of {res['reference_frames']} frames at rest"
    print(f"\n== render mode {res['mode']}, extensometer subsets {res['subset']} px ({where}), "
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
    p.add_argument("--band", default="", help="half_length,half_width,step px (e.g. 45,45,15): "
                   "a band of subsets at each mark instead of one")
    p.add_argument("--reference-frames", type=int, default=1,
                   help="average this many frames at rest into the reference "
                   "(tracking.reference_frames)")
    args = p.parse_args()
    band = tuple(float(x) for x in args.band.split(",")) if args.band else None
    b = strain_noise_bounds(TensileTestModel(seed=1), args.subset)
    e_mid = 0.5 * TensileTestModel(seed=1).yield_strain
    print(f"Cramer-Rao bound of the strain noise (std), noise sigma 2 in both images: "
          f"two {args.subset}-px subsets {1e6 * b['two_subsets']:.1f} ue; every pixel of the "
          f"parallel section between the marks {1e6 * b['whole_section']:.1f} ue.\n"
          f"0.5 % of a mid-elastic reading ({1e6 * e_mid:.0f} ue) is {1e6 * TARGET_REL * e_mid:.1f} ue: "
          "within reach of no single-frame estimator above that bound.")
    for mode in args.modes.split(","):
        report(run(mode, args.frames, args.subset, band=band,
                   reference_frames=args.reference_frames))


if __name__ == "__main__":
    main()
