"""Dot-centre accuracy and speed: each figure printed beside its target.

    python bench/targets.py [--trials 20]

Dots rendered with exact sub-pixel centres (supersampled, anti-aliased), contrast 160 grey levels,
Gaussian noise sigma 2. Errors are per-axis RMS (x and y pooled) and radial RMS (sqrt of the mean
squared 2-D error = sqrt(2) x per-axis), over all dots of all trials.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from dic_core.dot_targets import (CentreMethod, Dot, SegmentationOptions, ThresholdMethod, segment_dots,
                                  start_tracks, track_dots)
from dic_core.synthetic_targets import render_dots_image

SHAPE = (260, 320)


def errors(method, radius, noise, trials, seed, *, with_sigma=False, threshold=ThresholdMethod.OTSU,
           **render):
    rng = np.random.default_rng(seed)
    out, sigmas = [], []
    for _ in range(trials):
        c = np.array([[45 + i * 75 + rng.uniform(0, 1), 45 + j * 75 + rng.uniform(0, 1)]
                      for j in range(3) for i in range(4)])
        img = render_dots_image(SHAPE, c, radius, noise_sigma=noise, rng=rng, **render)
        dots = segment_dots(img, options=SegmentationOptions(centre=method, threshold=threshold))
        if len(dots) != len(c):
            raise SystemExit(f"{method.value}: {len(dots)} of {len(c)} dots found ({render})")
        p = np.array([[d.x_px, d.y_px] for d in dots])
        nearest = np.argmin(np.linalg.norm(p[:, None] - c[None], axis=2), axis=0)
        out.append(p[nearest] - c)
        sigmas += [dots[i].centre_sigma_px for i in nearest]
    e = np.concatenate(out)
    return (e, np.array(sigmas, dtype=float)) if with_sigma else e


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=20)
    args = ap.parse_args()
    targets = {CentreMethod.MODEL_FIT: "<= 0.005",
               CentreMethod.GREY_CENTROID: "<= 0.005 (issue: grey centroid ~0.006)",
               CentreMethod.ELLIPSE_FIT: "<= 0.005",
               CentreMethod.BINARY_CENTROID: "~0.05 (the thesis's method, for comparison)"}
    print(f"dot centre error at noise sigma 2, contrast 160, {args.trials} x 12 dots per cell")
    print(f"{'method':16s} {'radius px':>9s} {'axis RMS px':>12s} {'radial RMS px':>14s} {'bias px':>8s}  target")
    for method in CentreMethod:
        for radius in (5.0, 8.0, 12.0):
            e = errors(method, radius, 2.0, args.trials, seed=int(radius))
            axis = np.sqrt(np.mean(e ** 2))
            radial = np.sqrt(np.mean(np.sum(e ** 2, axis=1)))
            bias = np.abs(e.mean(axis=0)).max()
            print(f"{method.value:16s} {radius:9.0f} {axis:12.5f} {radial:14.5f} {bias:8.5f}  {targets[method]}")
    e = errors(CentreMethod.GREY_CENTROID, 8.0, 0.0, 3, seed=0)
    print(f"grey centroid, no noise, radius 8: axis RMS {np.sqrt(np.mean(e ** 2)):.5f} px "
          "(renderer + method floor; target ~0)")
    for radius in (5.0, 8.0, 12.0):
        e, s = errors(CentreMethod.MODEL_FIT, radius, 2.0, args.trials, seed=int(radius),
                      with_sigma=True)
        print(f"model fit, radius {radius:.0f}: stated centre sigma (Cramer-Rao from the Jacobian) "
              f"mean {np.mean(s):.4f} px per axis vs scatter {np.sqrt(np.mean(e ** 2)):.4f}")
    print("harder light and optics, radius 8, noise sigma 2 (axis RMS / max error, px):")
    for label, render in (("shading 0.3 GL/px", dict(shading_per_px=(0.3, -0.2),
                                                      threshold=ThresholdMethod.ADAPTIVE)),
                          ("blur sigma 1 px", dict(blur_sigma=1.0))):
        row = []
        for method in (CentreMethod.MODEL_FIT, CentreMethod.ELLIPSE_FIT, CentreMethod.GREY_CENTROID):
            e = errors(method, 8.0, 2.0, args.trials, seed=8, **render)
            row.append(f"{method.value} {np.sqrt(np.mean(e ** 2)):.4f} / {np.abs(e).max():.4f}")
        print(f"  {label:18s} " + "   ".join(row))

    # speed: a 1280 x 960 frame with 40 dots
    rng = np.random.default_rng(5)
    c = np.array([[80 + i * 140 + rng.uniform(0, 1), 80 + j * 160 + rng.uniform(0, 1)]
                  for j in range(5) for i in range(8)])
    img = render_dots_image((960, 1280), c, 10.0, noise_sigma=2.0, rng=rng, supersample=2)
    times = {}
    for method in CentreMethod:
        ts = []
        for _ in range(5):
            t0 = time.perf_counter()
            segment_dots(img, options=SegmentationOptions(centre=method))
            ts.append(time.perf_counter() - t0)
        times[method] = np.median(ts)
        print(f"segment 40 dots in 1280x960 ({method.value}): median {1e3 * times[method]:.0f} ms "
              "(no target in the issue; live tracking at 10 fps needs < 100 ms)")
    state, _ = start_tracks([Dot(x, y, 300, 1, 150) for x, y in c])
    ts = []
    for k in range(50):
        t0 = time.perf_counter()
        state, _ = track_dots(state, [Dot(x, y + 0.5 * k, 300, 1, 150) for x, y in c])
        ts.append(time.perf_counter() - t0)
    print(f"Hungarian identities for 40 dots: median {1e3 * np.median(ts):.2f} ms per frame "
          "(no target in the issue; negligible beside segmentation)")


if __name__ == "__main__":
    main()
