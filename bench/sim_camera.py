"""Benchmark of the simulated camera: render speed, live pacing, and the fast mode's error.

Run: ``python bench/sim_camera.py`` (about 1-2 min on a busy 2-core machine). Figures are medians
of several repeats and are printed beside their targets. ``--threads 1`` (the default) pins numba
(and OpenCV) to one core, the budget the simulated camera has on a lab PC running the daemon.

The error that matters is the displacement a DIC measurement reads off fast-mode frames that it
would not read off exact-mode frames of the same instants: subsets on a grid over the gauge section
are tracked with ``dic_core.tracking.SubsetTracker`` on both, from each mode's own reference frame
(t = 0), and ``|u_fast - u_exact|`` is reported. Frames are noiseless floats there, so the figure
is the renderer's bias alone; the extensometer section adds the 2-grey-level sensor noise and
8-bit quantisation the live demo has.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import cv2
import numba
import numpy as np

from dic_core.synthetic import quantise
from dic_core.tracking import SubsetTracker
from drivers.base import EndOfStream
from drivers.simulated.camera import SimulatedCamera
from drivers.simulated.clock import TestClock
from drivers.simulated.tensile import TensileTestModel

#: Nominal strains at which the tracking bias is measured: the elastic range, then plastic/necking.
BIAS_STRAINS = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.05, 0.20, 0.30)
#: The live demo's two-point extensometer (reference px): subsets 51 px, gauge 625 px.
EXTENSOMETER = ((287.5, 400.0), (912.5, 400.0))


def median_time(fn, repeats: int) -> tuple[float, float]:
    """Median wall time and median CPU time of this thread (less sensitive to a busy machine)."""
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.thread_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.thread_time() - c)
    return statistics.median(wall), statistics.median(cpu)


def interior(model: TensileTestModel, t: float, shape, inset: float = 2.0) -> np.ndarray:
    """Pixels at least ``inset`` px inside the specimen's outline at test time ``t``."""
    d = model.deformation(t)
    x, y = np.meshgrid(np.arange(shape[1], dtype=float), np.arange(shape[0], dtype=float))
    X, Y = d.inverse(x, y)
    return np.abs(Y - model.axis_y) < model.half_width_px(X) - inset


def gauge_grid(model: TensileTestModel) -> np.ndarray:
    """12 x 3 points over the parallel section, clear of its ends and (for 51 px subsets, down to
    the 30 %-strain neck) of the outline."""
    a, b = model.gauge_section
    xs = np.linspace(a + 40, b - 40, 12)
    ys = model.axis_y + np.array([-20.0, 0.0, 20.0])
    return np.array([(x, y) for y in ys for x in xs])


def exact_params(d, points: np.ndarray) -> np.ndarray:
    """Affine subset parameters (u, ux, uy, v, vx, vy) of the model's exact deformation ``d``."""
    X, Y = points[:, 0], points[:, 1]
    lam = d.transverse_stretch(X)
    h = 1e-3
    dlam = (d.transverse_stretch(X + h) - d.transverse_stretch(X - h)) / (2 * h)
    return np.column_stack([d.axial_displacement(X), d.axial_strain(X), np.zeros_like(X),
                            (lam - 1) * (Y - d.axis_y), dlam * (Y - d.axis_y), lam - 1])


def tracking_bias(model, fast: SimulatedCamera, exact: SimulatedCamera, *, subset: int,
                  strains=BIAS_STRAINS) -> list[tuple[float, int, np.ndarray, np.ndarray]]:
    """Per strain: (strain, points compared, |u_fast - u_exact|, |v_fast - v_exact|), px."""
    pts = gauge_grid(model)
    kw = dict(subset_size=subset, tolerance=1e-6, max_iterations=100, min_zncc=0.5)
    tf = SubsetTracker(fast.render(0.0, noise_sigma=-1), pts, **kw)
    te = SubsetTracker(exact.render(0.0, noise_sigma=-1), pts, **kw)
    out = []
    for e in strains:
        t = model.time_at_strain(e)
        # Start both at the exact solution: the result is then independent of the path.
        g = exact_params(model.deformation(t), pts)
        rf = tf.track(fast.render(t, noise_sigma=-1), guess=g)
        re = te.track(exact.render(t, noise_sigma=-1), guess=g)
        ok = rf.converged & re.converged
        out.append((e, int(ok.sum()), np.abs(rf.u - re.u)[ok], np.abs(rf.v - re.v)[ok]))
    return out


def extensometer_errors(model, cam: SimulatedCamera, times: np.ndarray, *, noisy: bool,
                        seed: int = 7) -> np.ndarray:
    """Two-point extensometer strain minus the model's true strain at each of ``times``.

    ``noisy``: 2 grey levels of Gaussian noise and 8-bit quantisation, the same realisation for
    every camera (seeded per instant), so fast and exact frames differ only by their rendering.
    """
    pa, pb = (np.array(p) for p in EXTENSOMETER)

    def frame(t, k):
        img = cam.render(t, noise_sigma=-1)
        return quantise(img, noise_sigma=2.0, rng=np.random.default_rng([seed, k])) if noisy else img

    tracker = SubsetTracker(frame(0.0, 0), np.array([pa, pb]), subset_size=51,
                            tolerance=1e-4 if noisy else 1e-6)
    err = []
    for k, t in enumerate(times, start=1):  # in order, each from the previous solution, as live
        r = tracker.track(frame(t, k))
        gauge = (pb[0] + r.u[1]) - (pa[0] + r.u[0])
        err.append(gauge / (pb[0] - pa[0]) - 1.0
                   - model.extensometer_strain(pa[0], pb[0], t))
    return np.array(err)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1, help="numba and OpenCV threads (default 1)")
    p.add_argument("--repeats", type=int, default=9, help="repeats per timing (median)")
    p.add_argument("--live-s", type=float, default=4.0, help="wall seconds of live streaming")
    args = p.parse_args()
    cv2.setNumThreads(args.threads)
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    model = TensileTestModel()
    h, w = model.image_height, model.image_width
    print(f"simulated camera, {w}x{h}, {args.threads} thread(s), medians of {args.repeats}; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")

    fast = SimulatedCamera(model, TestClock(0.0), mode="fast")
    t = time.perf_counter()
    fast.prepare()
    print(f"  texture + spline coefficients (2x supersampled, once per model) + kernel load: "
          f"{time.perf_counter() - t:.2f} s")
    fast.render(0.0, noise_sigma=-1)  # numba kernels: load from the cache (or compile) once

    rng = np.random.default_rng(0)
    for tt in (0.0, 30.0, 100.0, 250.0, 300.0):
        dt, cpu = median_time(lambda: fast.render(tt, rng=rng), args.repeats)
        print(f"  fast render at t={tt:5.0f} s: {dt * 1e3:6.1f} ms/frame wall ({1 / dt:5.1f} fps), "
              f"{cpu * 1e3:5.1f} ms CPU   target <= 60 ms wall (10 fps live)")

    exact = SimulatedCamera(model, TestClock(0.0), mode="exact")
    dt, _ = median_time(lambda: exact.render(250.0, rng=rng), max(3, args.repeats // 3))
    print(f"  exact render (2x2 samples/px): {dt:6.2f} s/frame wall   (accuracy mode, no target)")

    for tt in (30.0, 100.0, 250.0, 300.0):
        a = fast.render(tt, noise_sigma=-1)
        b = exact.render(tt, noise_sigma=-1)
        inside = interior(model, tt, a.shape)
        err = (a - b)[inside]
        edge = model.specimen_mask(*model.deformation(tt).inverse(
            *np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float)))) & ~inside
        print(f"  fast vs exact grey at t={tt:5.0f} s: RMS {np.sqrt(np.mean(err ** 2)):.4f} "
              f"(bias {err.mean():+.5f}, max {np.abs(err).max():.3f}) on the interior, "
              f"RMS {np.sqrt(np.mean((a - b)[edge] ** 2)):.2f} on the outline   "
              f"target well under the 2-grey sensor noise")

    print("  tracking bias |fast - exact| on 36 gauge-section subsets, noiseless frames "
          "(target <= 0.003 px max):")
    worst = 0.0
    for subset in (51, 31):
        for e, n, du, dv in tracking_bias(model, fast, exact, subset=subset):
            worst = max(worst, du.max(), dv.max())
            print(f"    subset {subset} at strain {e * 100:5.2f} %: {n:2d} points, "
                  f"u max {du.max():.6f} median {np.median(du):.6f} px, "
                  f"v max {dv.max():.6f} median {np.median(dv):.6f} px")
    print(f"    worst {worst:.6f} px   target <= 0.003 px")

    # The demo's extensometer through the elastic range (true strain 0.05 - 1 %).
    times = np.linspace(model.time_at_strain(0.0005), model.time_at_strain(0.01), 20)
    for noisy in (False, True):
        ef = extensometer_errors(model, fast, times, noisy=noisy) * 1e6
        ee = extensometer_errors(model, exact, times, noisy=noisy) * 1e6
        what = "same 2-grey noise, 8-bit" if noisy else "noiseless"
        print(f"  extensometer (51 px subsets, 625 px gauge), {what}, {times.size} instants at "
              f"0.05-1 %: error std {ef.std():.1f} / max {np.abs(ef).max():.1f} microstrain on "
              f"fast frames, {ee.std():.1f} / {np.abs(ee).max():.1f} on exact frames; "
              f"fast - exact max {np.abs(ef - ee).max():.2f}   target: fast = exact")

    # Live: a 300 s test at 75x so the whole test streams in about 4 s of wall time.
    speed = model.duration_s / args.live_s
    clock = TestClock.start_now(speed, lead_s=0.05)
    n = 0
    with SimulatedCamera(model, clock, fps=10.0, mode="fast") as cam:
        try:
            while True:
                if cam.read(timeout=1.0) is not None:
                    n += 1
        except EndOfStream:
            pass
        info = cam.describe()
    print(f"  live at 10 fps for {args.live_s:.0f} s: {n} frames delivered, "
          f"{info['frames_dropped_behind']} dropped (renderer behind)   target 0 dropped")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
