"""Accuracy of dic_core against exactly known deformations (issue 3, "Accuracy").

Synthetic speckle rendered analytically with pixel integration (no interpolation bias in the
images), Gaussian noise of 2 grey levels in both images, subset 31, step 10, points at least 40 px
from the border. Every figure is printed beside its target.

    /work/venv/bin/python bench/accuracy.py            # all synthetic cases + real data
    /work/venv/bin/python bench/accuracy.py --quick    # smaller images, fewer repeats
    /work/venv/bin/python bench/accuracy.py --cases translation,rotation
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dic_core import synthetic as S  # noqa: E402
from dic_core.interpolation import node_gradients, spline_image  # noqa: E402
from dic_core.roi import grid_points  # noqa: E402
from dic_core.sequence import SequenceTracker  # noqa: E402
from dic_core.strain import strain_at_points  # noqa: E402
from dic_core.tracking import PointStatus, SubsetTracker  # noqa: E402
from dic_core.extensometer import extensometer_strain  # noqa: E402

SUBSET = 31
STEP = 10
NOISE = 2.0
SUPERSAMPLE = 4

ROWS = []


def report(name, measured, target, ok=None, note=""):
    ok_s = "" if ok is None else ("PASS" if ok else "MISS")
    ROWS.append((name, measured, target, ok_s, note))
    print(f"  {name:<52} {measured:>24}   target {target:<18} {ok_s:<4} {note}", flush=True)


def noise_floor_px(clean: np.ndarray, pts: np.ndarray, half: int, sigma: float):
    """Translation floor sqrt(2) sigma / sqrt(sum fx^2) and the affine-shape-function floor."""
    _, gx, gy = node_gradients(spline_image(clean))
    ft, fa = [], []
    for x, y in np.rint(pts).astype(int):
        sl = np.s_[y - half:y + half + 1, x - half:x + half + 1]
        fx = gx[sl].ravel()
        fy = gy[sl].ravel()
        yy, xx = np.mgrid[-half:half + 1, -half:half + 1]
        xi, eta = xx.ravel().astype(float), yy.ravel().astype(float)
        J = np.c_[fx, fx * xi, fx * eta, fy, fy * xi, fy * eta]
        H = J.T @ J
        ft.append(2 * sigma ** 2 / (fx @ fx))
        fa.append(2 * sigma ** 2 * np.linalg.inv(H)[0, 0])
    return float(np.sqrt(np.mean(ft))), float(np.sqrt(np.mean(fa)))


class Bench:
    def __init__(self, args):
        self.a = args
        self.rng = np.random.default_rng(2026)
        # The tracker's defaults unless an option is given on the command line (issue 13: the
        # figures are for the defaults only).
        self.opts = dict(subset_size=SUBSET)
        if args.order is not None:
            self.opts["spline_order"] = args.order
        if args.prefilter is not None:
            self.opts["prefilter_sigma"] = args.prefilter

    def pattern(self, w, h, seed=7):
        return S.make_speckle(w, h, mean_radius=self.a.speckle_radius, coverage=self.a.coverage,
                              seed=seed)

    def img(self, pat, shape, d=None, noise=NOISE):
        return S.render(pat, shape, d, supersample=SUPERSAMPLE, noise_sigma=noise, rng=self.rng)

    # --- cases -------------------------------------------------------------------------------

    def interpolation_bias(self):
        print("Interpolation bias (noise-free float images, x shifts 0..1 px, subset 31):")
        n = 256
        pat = self.pattern(n, n, seed=3)
        pts = grid_points((n, n), subset_size=SUBSET, step=STEP, border=25)
        ref = S.render(pat, (n, n), supersample=SUPERSAMPLE, bit_depth=None)
        shifted = [S.render(pat, (n, n), S.Translation(s, 0), supersample=SUPERSAMPLE,
                            bit_depth=None) for s in np.arange(0, 1.0001, 0.1)]
        for order, pf in ((3, 0.0), (3, 0.5), (3, 0.8), (5, 0.0), (5, 0.5)):
            tr = SubsetTracker(ref, pts, subset_size=SUBSET, spline_order=order,
                               prefilter_sigma=pf, tolerance=1e-6)
            b = []
            for s, im in zip(np.arange(0, 1.0001, 0.1), shifted):
                r = tr.track(im)
                b.append(float(np.mean(r.u - s)))
            curve = " ".join(f"{x * 1e3:+.2f}" for x in b)
            report(f"bias, {'cubic' if order == 3 else 'quintic'} prefilter {pf}",
                   f"{np.max(np.abs(b)):.5f} px", "(choose <= 0.0005)", None,
                   f"curve (mpx): {curve}")

    def translation(self):
        n = 320 if self.a.quick else 560
        reps = 2 if self.a.quick else 8
        print(f"Sub-pixel translation 0..1 px in x and in y ({n}x{n}, {reps} noise draws of "
              "both images):")
        pat = self.pattern(n, n)
        pts = grid_points((n, n), subset_size=SUBSET, step=STEP, border=40 - SUBSET // 2)
        clean = S.render(pat, (n, n), supersample=SUPERSAMPLE, bit_depth=None)
        f_t, f_a = noise_floor_px(clean, pts, SUBSET // 2, NOISE)
        shifts = np.round(np.arange(0, 1.0001, 0.1), 1)
        moved = {(axis, s): S.render(pat, (n, n), S.Translation(s, 0) if axis == 0
                                     else S.Translation(0, s), supersample=SUPERSAMPLE,
                                     bit_depth=None)
                 for axis in (0, 1) for s in shifts}
        report("noise floor from images (translation formula)", f"{f_t:.5f} px", "~0.0046 px")
        report("noise floor for the affine shape function", f"{f_a:.5f} px", "(information)")
        for sf_name in ("default", "translation"):
            errs, biases, exx9, exx11 = [], [], [], []
            t_dic = 0.0
            for rep in range(reps):
                ref = S.quantise(clean, noise_sigma=NOISE, rng=self.rng)
                sf = {} if sf_name == "default" else {"shape_function": sf_name}
                tr = SubsetTracker(ref, pts, **sf, **self.opts)
                for (axis, s), img in moved.items():
                    im = S.quantise(img, noise_sigma=NOISE, rng=self.rng)
                    t0 = time.perf_counter()
                    r = tr.track(im)
                    t_dic += time.perf_counter() - t0
                    eu = r.u - (s if axis == 0 else 0.0)
                    ev = r.v - (s if axis == 1 else 0.0)
                    errs.append(np.r_[eu, ev])
                    biases.append((axis, s, float(np.mean(eu if axis == 0 else ev))))
                    if rep < 2:
                        for w, acc in ((9, exx9), (11, exx11)):
                            f = strain_at_points(pts, r.u, r.v, subset_size=SUBSET,
                                                 strain_window=w, step=STEP)
                            acc.append(np.nanstd(f.exx))
            e = np.concatenate(errs)
            rms = float(np.sqrt(np.mean(e ** 2)))
            fails = int(np.sum(~np.isfinite(e)))
            report(f"[{sf_name}] RMS error, all shifts", f"{rms:.5f} px",
                   f"<= {1.05 * f_t:.5f} (5 %)", rms <= 1.05 * f_t,
                   f"ratio {rms / f_t:.3f} to the translation floor, {rms / f_a:.3f} to the "
                   f"affine floor; failed points {fails}")
            by = {}
            for axis, s, bb in biases:
                by.setdefault((axis, s), []).append(bb)
            mb = {k: float(np.mean(v)) for k, v in by.items()}
            worst = max(abs(v) for v in mb.values())
            se = rms / np.sqrt(len(pts) / (SUBSET / STEP) ** 2 * reps)
            report(f"[{sf_name}] worst mean bias over 0.1 px steps", f"{worst:.5f} px",
                   "<= 0.0005 px", worst <= 0.0005,
                   f"(noise std error of each mean ~{se:.5f} px)")
            for axis in (0, 1):
                curve = " ".join(f"{mb[(axis, s)] * 1e3:+.2f}" for s in shifts)
                print(f"    {'xy'[axis]}-bias curve (mpx): {curve}")
            if sf_name == "default":
                report("strain noise std exx, strain window 9", f"{np.mean(exx9) * 1e6:.1f} ue",
                       "<= 50 microstrain", np.mean(exx9) <= 50e-6, "VSG 111 px")
                report("strain noise std exx, strain window 11",
                       f"{np.mean(exx11) * 1e6:.1f} ue", "<= 50 microstrain",
                       np.mean(exx11) <= 50e-6, "VSG 131 px")
            report(f"[{sf_name}] time per point (this case)",
                   f"{t_dic / (len(errs) * len(pts)) * 1e6:.0f} us", "(information)")

    def _field_case(self, label, d, shape, pts, target_rms, shape_function=None,
                    informational=False):
        pat = self.pattern(shape[1], shape[0], seed=11)
        ref = self.img(pat, shape)
        im = self.img(pat, shape, d)
        opts = dict(self.opts)
        if shape_function is not None:  # None: the default ("auto")
            opts["shape_function"] = shape_function
        seq = SequenceTracker(ref, pts, **opts)
        t0 = time.perf_counter()
        r = seq.track(im)
        dt = time.perf_counter() - t0
        ut, vt = d.displacement(pts[:, 0], pts[:, 1])
        ok = r.status == PointStatus.CONVERGED
        err = np.r_[(r.u - ut)[ok], (r.v - vt)[ok]]
        rms = float(np.sqrt(np.mean(err ** 2))) if ok.any() else float("nan")
        nfail = int((~ok).sum())
        report(f"{label}: failed points", f"{nfail} of {len(pts)}", "0",
               None if informational else nfail == 0)
        report(f"{label}: RMS error", f"{rms:.5f} px", f"<= {target_rms}",
               None if informational else rms <= target_rms, f"{dt:.2f} s")
        return r, ok

    def _inside_points(self, d, shape, margin=40):
        """Grid points >= margin px from the border in both the reference and deformed image."""
        pts = grid_points(shape, subset_size=SUBSET, step=STEP, border=margin - SUBSET // 2)
        u, v = d.displacement(pts[:, 0], pts[:, 1])
        x, y = pts[:, 0] + u, pts[:, 1] + v
        keep = ((x >= margin) & (y >= margin) & (x <= shape[1] - 1 - margin)
                & (y <= shape[0] - 1 - margin))
        return pts[keep]

    def uniform_strain(self):
        shape = (400, 500) if self.a.quick else (500, 700)
        c = ((shape[1] - 1) / 2, (shape[0] - 1) / 2)
        print(f"Uniform strain, Poisson 0.3 ({shape[1]}x{shape[0]}):")
        for e in (0.001, 0.01, 0.05, 0.20):
            d = S.UniformStrain(e, centre=c)
            pts = self._inside_points(d, shape)
            r, ok = self._field_case(f"strain {e * 100:g} %", d, shape, pts, 0.006)
            sf = strain_at_points(pts, np.where(ok, r.u, np.nan), np.where(ok, r.v, np.nan),
                                  subset_size=SUBSET, strain_window=9, step=STEP)
            lx, ly = d.stretch
            exx_t = 0.5 * (lx * lx - 1)
            report(f"strain {e * 100:g} %: median Green-Lagrange exx", f"{np.nanmedian(sf.exx):.6f}",
                   f"{exx_t:.6f}", abs(np.nanmedian(sf.exx) - exx_t) <= max(20e-6, 0.005 * exx_t))

    def rotation(self):
        n = 360 if self.a.quick else 500
        c = ((n - 1) / 2, (n - 1) / 2)
        print(f"Rigid rotation about the centre ({n}x{n}, points in a disc):")
        for deg in (2, 10, 45, 90, 180):
            d = S.Rotation(deg, centre=c)
            pts = grid_points((n, n), subset_size=SUBSET, step=STEP, border=25)
            # Points whose subsets stay >= 40 px inside the image at any angle.
            pts = pts[np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1]) <= n / 2 - 40 - SUBSET * 0.71]
            self._field_case(f"rotation {deg} deg", d, (n, n), pts, 0.006)

    def necking(self):
        shape = (300, 500)
        c = ((shape[1] - 1) / 2, (shape[0] - 1) / 2)
        d = S.NeckingBand(peak_strain=0.3, width=30.0, centre=c)
        print("Necking band, 30 % peak strain, Gaussian width 30 px, default settings:")
        pts = self._inside_points(d, shape)
        r, ok = self._field_case("necking band (default)", d, shape, pts, 0.01)
        report("necking band: points registered second order",
               f"{int(np.sum(r.second_order & ok))} of {int(ok.sum())}", "(information)")
        # Peak strain: du/dx at the points on the band centre line, from the subset gradients.
        g = r.gradients
        on = ok & (np.abs(pts[:, 0] - c[0]) <= STEP / 2)
        peak = float(np.median(g[on, 0, 0]))
        true = float(np.median(d.strain(pts[on, 0])))
        report("necking band: peak engineering strain du/dx", f"{peak:.4f}",
               f"{true:.4f} +- 3 %", abs(peak - true) <= 0.03 * true)
        for sf in ("affine", "quadratic"):
            self._field_case(f"necking band ({sf}, for comparison)", d, shape, pts, 0.01, sf,
                             informational=True)

    def ramp(self):
        shape = (300, 640)
        c = ((shape[1] - 1) / 2, (shape[0] - 1) / 2)
        n_frames = 30
        final = S.UniformStrain(0.5, centre=c)
        pts = self._inside_points(final, shape)
        pat = self.pattern(shape[1], shape[0], seed=5)
        ref = self.img(pat, shape)
        frames = [self.img(pat, shape, S.UniformStrain(0.5 * k / n_frames, centre=c))
                  for k in range(1, n_frames + 1)]
        # Extensometer: the two points nearest to +-100 px from the centre on the axis.
        ia = int(np.argmin(np.hypot(pts[:, 0] - (c[0] - 100), pts[:, 1] - c[1])))
        ib = int(np.argmin(np.hypot(pts[:, 0] - (c[0] + 100), pts[:, 1] - c[1])))
        for mode in ("incremental", "fixed"):
            print(f"30-frame ramp of uniform strain to 50 % ({mode} reference, "
                  f"{shape[1]}x{shape[0]}):")
            seq = SequenceTracker(ref, pts, reference_mode=mode, **self.opts)
            t0 = time.perf_counter()
            for im in frames:
                r = seq.track(im)
            dt = time.perf_counter() - t0
            ut, vt = final.displacement(pts[:, 0], pts[:, 1])
            ok = r.status == PointStatus.CONVERGED
            err = np.r_[(r.u - ut)[ok], (r.v - vt)[ok]]
            rms = float(np.sqrt(np.mean(err ** 2)))
            report(f"ramp ({mode}): points tracked to the end", f"{ok.sum()} of {len(pts)}",
                   "all", ok.all(), f"reference updates at frames {seq.updates}; "
                   f"{int(np.sum(r.second_order & ok))} points second order")
            report(f"ramp ({mode}): RMS at 50 % vs first frame", f"{rms:.5f} px", "<= 0.007",
                   rms <= 0.007, f"{dt:.1f} s for 30 frames")
            es = extensometer_strain(pts[ia], pts[ib], (r.u[ia], r.v[ia]), (r.u[ib], r.v[ib]))
            rel = abs(es - 0.5) / 0.5
            report(f"ramp ({mode}): extensometer strain", f"{es:.5f} ({rel * 100:.3f} % off)",
                   "0.5 within 0.5 %", rel <= 0.005)

    def star(self):
        """Spatial resolution (issue 13 §2): a vertical sinusoid whose period falls from 300 px
        to 10 px along x (the DIC Challenge 2.0 star's idea along one axis), subset 21."""
        shape, subset = (121, 3000), 21
        d = S.SweptSinusoid(amplitude=0.5, period_start=300.0, period_end=10.0,
                            length=float(shape[1]))
        print(f"Swept sinusoid v = 0.5 px sin(phase(x)), period 300 -> 10 px over {shape[1]} px "
              f"(DIC Challenge 2.0 star, along one axis), subset {subset}:")
        pat = self.pattern(shape[1], shape[0], seed=11)
        ref, cur = self.img(pat, shape), self.img(pat, shape, d)
        gx, gy = np.meshgrid(np.arange(12, shape[1] - 12, 2.0), np.arange(30.0, 91.0, 10.0))
        pts = np.c_[gx.ravel(), gy.ravel()]
        xs = gx[0]
        truth = d.displacement(xs, 0 * xs)[1]
        for label, shape_function in (("default", None), ("affine", "affine"),
                                      ("quadratic", "quadratic")):
            opts = {**self.opts, "subset_size": subset}
            if shape_function is not None:
                opts["shape_function"] = shape_function
            r = SubsetTracker(ref, pts, **opts).track(cur)
            v = np.where(r.status == PointStatus.CONVERGED, r.v, np.nan).reshape(gx.shape)
            v = np.nanmean(v, axis=0)
            ratio = _amplitude_ratio(xs, v, d)
            p90, p50 = _period_at(xs, ratio, d, 0.9), _period_at(xs, ratio, d, 0.5)
            curve = " ".join(f"{d.period(x):.0f}:{q:.2f}" for x, q in
                             zip(xs[::150], ratio[::150]) if np.isfinite(q))
            target90 = "<= 90 px" if label == "default" else "(information)"
            target50 = "<= 46 px" if label == "default" else "(information)"
            ok = label == "default"
            report(f"star ({label}): period at 90 % amplitude", f"{p90:.1f} px", target90,
                   p90 <= 90 if ok else None, f"RMS error {np.sqrt(np.nanmean((v - truth) ** 2)):.4f} px")
            report(f"star ({label}): period at 50 % amplitude", f"{p50:.1f} px", target50,
                   p50 <= 46 if ok else None, f"period:ratio {curve}")

    def real(self):
        from bench.real_data import run_real  # noqa: WPS433

        run_real(report, order=self.opts.get("spline_order", 5),
                 prefilter=self.opts.get("prefilter_sigma", 0.5))


def _amplitude_ratio(xs, v, d) -> np.ndarray:
    """Measured over true amplitude along x: the in-phase least-squares fit of ``v`` to the
    true sinusoid over one local period around each abscissa."""
    phase = d.phase(xs)
    out = np.full(len(xs), np.nan)
    for i, x in enumerate(xs):
        half = 0.5 * d.period(x)
        w = (np.abs(xs - x) <= half) & np.isfinite(v)
        if w.sum() < 4:
            continue
        A = np.c_[np.sin(phase[w]), np.cos(phase[w]), np.ones(w.sum())]
        coef, *_ = np.linalg.lstsq(A, v[w], rcond=None)
        out[i] = coef[0] / d.amplitude
    return out


def _period_at(xs, ratio, d, level: float) -> float:
    """The longest period at which the amplitude ratio has fallen below ``level`` (scanning
    from the long periods to the short ones); 0 when it never does."""
    below = np.flatnonzero(np.isfinite(ratio) & (ratio < level))
    return float(d.period(xs[below[0]])) if below.size else 0.0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smaller images, one noise draw")
    ap.add_argument("--cases", default="bias,translation,strain,rotation,necking,ramp,star,real")
    ap.add_argument("--order", type=int, default=None,
                    help="spline order (3 or 5; default: the tracker's, 5, see the bias table)")
    ap.add_argument("--prefilter", type=float, default=None,
                    help="Gaussian pre-filter sigma, px (default: the tracker's, 0.5)")
    ap.add_argument("--speckle-radius", type=float, default=1.5, dest="speckle_radius",
                    help="make_speckle mean_radius (default 1.5 px; the module default is 2.5)")
    ap.add_argument("--coverage", type=float, default=0.35)
    args = ap.parse_args(argv)
    b = Bench(args)
    print(f"speckle mean_radius {args.speckle_radius} px, coverage {args.coverage}, "
          f"spline order {args.order or 'default'}, prefilter "
          f"{'default' if args.prefilter is None else args.prefilter} px, subset {SUBSET}, "
          f"step {STEP}, noise {NOISE} grey levels, supersample {SUPERSAMPLE}")
    table = {"bias": b.interpolation_bias, "translation": b.translation,
             "strain": b.uniform_strain, "rotation": b.rotation, "necking": b.necking,
             "ramp": b.ramp, "star": b.star, "real": b.real}
    for name in args.cases.split(","):
        t0 = time.perf_counter()
        table[name.strip()]()
        print(f"  ({name}: {time.perf_counter() - t0:.1f} s)\n", flush=True)
    n_miss = sum(1 for r in ROWS if r[3] == "MISS")
    print(f"{sum(1 for r in ROWS if r[3] == 'PASS')} pass, {n_miss} miss")
    return 0


if __name__ == "__main__":
    sys.exit(main())
