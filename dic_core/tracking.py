"""Subset tracking of points of interest through a sequence of images (the live tracker).

:class:`SubsetTracker` keeps one reference image and a set of points; every call of
:meth:`SubsetTracker.track` registers all points in a new image by IC-GN (see :mod:`.icgn`),
each starting from its own previous solution, so consecutive frames of a test converge in a few
iterations. The first image (no previous solution: a pair) starts from a few seed points found by
an integer-pixel ZNCC search and propagates to every other point from its converged neighbours
(see :mod:`.reseeding`). Points that failed are re-seeded the same way and, failing that, by the
ZNCC search in a window; :meth:`SubsetTracker.retry` re-seeds or re-registers only chosen points
of the last image. A bad frame never raises: its points are marked LOST / DIVERGED /
LOW_CORRELATION instead.

The default shape function ``auto`` registers every point with the first-order (affine) shape
function and switches to the second-order one only the subsets that a score test finds curved
(see :mod:`.shape_choice`): the noise of affine subsets on smooth fields, the accuracy of
quadratic ones across a necking band.

With few points (extensometers) the deformed image's B-spline is computed only on small patches
around each subset instead of the whole frame, which keeps a two-point extensometer under a few
milliseconds per frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import icgn as _k
from . import reseeding as _rs
from . import shape_choice as _sc
from .icgn_reference import subset_statistics
from .interpolation import PAD, node_gradients, prepare_image, spline_image
from .patches import MAX_SHARED_PATCH, group_patches, kept_part, point_crops
from .point_status import PointStatus  # noqa: F401  (public here since the start)
from .reseeding import _index_v, shift_params  # noqa: F401  (public here since the start)


@dataclass(frozen=True)
class TrackResult:
    """Registration of every point in one image (Lagrangian: deformed = reference + (u, v)).

    Attributes
    ----------
    points : (N, 2) float64, x, y of each point in the reference image, px.
    u, v : (N,) displacement, px.
    zncc : (N,) zero-normalised cross-correlation at the solution (NaN where not computed).
    iterations : (N,) IC-GN iterations of the last attempt.
    status : (N,) int8 :class:`PointStatus` codes.
    params : (N, 6) or (N, 12) shape-function parameters (u, ux, uy, v, vx, vy[, ...]), see icgn.
    sigma_u, sigma_v : (N,) one-sigma displacement uncertainty estimated from the residual and the
        subset's intensity gradients, px.
    second_order : (N,) bool, points registered with the second-order shape function (with
        ``auto``, those whose subsets the score test found curved).
    """

    points: np.ndarray
    u: np.ndarray
    v: np.ndarray
    zncc: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    params: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    sigma_u: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sigma_v: np.ndarray = field(default_factory=lambda: np.zeros(0))
    second_order: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    @property
    def converged(self) -> np.ndarray:
        """Boolean mask of CONVERGED points."""
        return self.status == PointStatus.CONVERGED

    @property
    def gradients(self) -> np.ndarray:
        """(N, 2, 2) displacement gradients [[du/dx, du/dy], [dv/dx, dv/dy]] at each point."""
        p = self.params
        if p.shape[1] == 6:
            return np.stack([p[:, [1, 2]], p[:, [4, 5]]], axis=1)
        return np.stack([p[:, [1, 2]], p[:, [7, 8]]], axis=1)


def typical_motion(result: TrackResult) -> float:
    """How far the tracked points moved: the median displacement of the converged ones, px.

    The median, not the largest: a specimen that moves moves many points, while the largest of
    some forty points' noise alone reaches 0.05 px. Used to tell a specimen at rest (e.g. while
    frames are averaged into the reference).

    Returns
    -------
    float
        The median of ``hypot(u, v)`` over CONVERGED points; 0.0 when no points were tracked,
        infinite when points were tracked but none converged (nothing shows the specimen at rest).
    """
    ok = np.asarray(result.status) == PointStatus.CONVERGED
    if len(ok) == 0:
        return 0.0
    if not ok.any():
        return float("inf")
    return float(np.median(np.hypot(result.u[ok], result.v[ok])))


class SubsetTracker:
    """Track points of a fixed reference image through deformed images by subset DIC.

    Parameters
    ----------
    reference : ndarray, 2-D, uint8 / uint16 / float
        Reference image.
    points : (N, 2) array_like
        x, y of the points of interest in the reference image, px (sub-pixel positions allowed).
    subset_size : int
        Side of the square subset, px (odd; an even size is raised by one).
    shape_function : {'auto', 'affine', 'quadratic', 'translation'}
        Subset shape function: first order (affine), second order (quadratic), rigid
        (translation, zero order), or ``auto`` (default): affine, and quadratic for the subsets
        the score test finds curved (see :mod:`.shape_choice`). With ``auto`` and ``quadratic``
        the results carry the twelve second-order parameters.
    search_radius : int
        Half-width (px) of the integer-pixel ZNCC search of the seed points of a cold start and
        of points being re-seeded.
    spline_order : {5, 3}
        B-spline interpolation order (default 5, quintic: see bench/accuracy.py's bias table).
    prefilter_sigma : float
        Gaussian pre-filter (px) applied to both images (default 0.5; 0: none).
    mask : ndarray of bool, optional
        Usable reference pixels (False in holes/notches); subsets leave those pixels out.
    min_zncc : float
        Converged points below this correlation are reported LOW_CORRELATION.
    max_iterations : int
        IC-GN iteration limit.
    tolerance : float
        Convergence: largest motion of a subset corner caused by the last increment, px.
    patch_mode : {'auto', True, False}
        Interpolate on per-point patches (fast for a few points) or on the whole frame.
    seeds : int
        Number of seed points of a cold start (spread over the points; every point when there
        are fewer).
    second_order_threshold : float
        ``auto``: the score over which a subset is registered with the second-order shape
        function (:data:`.shape_choice.SCORE_THRESHOLD`).
    """

    def __init__(self, reference: np.ndarray, points: np.ndarray, *, subset_size: int = 31,
                 shape_function: str = "auto", search_radius: int = 30, spline_order: int = 5,
                 prefilter_sigma: float = 0.5, mask: np.ndarray | None = None,
                 min_zncc: float = 0.9, max_iterations: int = 30, tolerance: float = 1e-3,
                 patch_mode: str | bool = "auto", seeds: int = 9,
                 second_order_threshold: float = _sc.SCORE_THRESHOLD):
        self.npar = _k.check_shape_function(shape_function)
        if subset_size < 5:
            raise ValueError(f"subset_size must be >= 5 px, got {subset_size}")
        if search_radius < 0:
            raise ValueError(f"search_radius must be >= 0, got {search_radius}")
        if not 0.0 <= min_zncc < 1.0:
            raise ValueError(f"min_zncc must be in [0, 1), got {min_zncc}")
        if patch_mode not in ("auto", True, False):
            raise ValueError(f"patch_mode must be 'auto', True or False, got {patch_mode!r}")
        if seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {seeds}")
        if not second_order_threshold > 0:
            raise ValueError(f"second_order_threshold must be > 0, got {second_order_threshold}")
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"points must have shape (N, 2) (x, y), got {pts.shape}")
        self.shape_function = shape_function
        self.subset_size = int(subset_size) | 1
        self.half = self.subset_size // 2
        self.search_radius = int(search_radius)
        self.spline_order = int(spline_order)
        self.prefilter_sigma = float(prefilter_sigma)
        self.min_zncc = float(min_zncc)
        self.max_iterations = int(max_iterations)
        self.tolerance = float(tolerance)
        self.patch_mode = patch_mode
        self.seeds = int(seeds)
        self.second_order_threshold = float(second_order_threshold)
        self.points = np.ascontiguousarray(pts)
        self._mask_in = mask
        self._tree = cKDTree(self.points) if len(self.points) else None
        self._nb: np.ndarray | None = None
        self.reset_reference(reference)

    # --- reference ---------------------------------------------------------------------------

    def reset_reference(self, reference: np.ndarray) -> None:
        """Use ``reference`` as the new reference image (same points); forget previous solutions."""
        ref = np.asarray(reference)
        if ref.ndim == 3 and ref.shape[2] == 1:
            ref = ref[:, :, 0]
        prepared, F, Fx, Fy = self._reference_fields(ref)
        self.shape = prepared.shape
        if self._mask_in is None:
            M = np.ones(self.shape, dtype=np.uint8)
        else:
            M = np.asarray(self._mask_in).astype(np.uint8)
            if M.shape != self.shape:
                raise ValueError(f"mask shape {M.shape} differs from the reference {self.shape}")
        self._pixels = _k.ReferencePixels(F.ravel(), Fx.ravel(), Fy.ravel(),
                                          np.ascontiguousarray(M).ravel(), self.shape[1])
        # The pre-filtered reference as float32 for the integer-pixel ZNCC search.
        self._ref32 = prepared.astype(np.float32)
        n = len(self.points)
        self._cx = np.rint(self.points[:, 0]).astype(np.int64)
        self._cy = np.rint(self.points[:, 1]).astype(np.int64)
        self._dx = self.points[:, 0] - self._cx
        self._dy = self.points[:, 1] - self._cy
        # Points whose centre lies outside the image cannot be handled by the kernel's index math.
        inside = ((self._cx >= 0) & (self._cy >= 0) & (self._cx < self.shape[1])
                  & (self._cy < self.shape[0]))
        self._cx_safe = np.where(inside, self._cx, 0)
        self._cy_safe = np.where(inside, self._cy, 0)
        sf = self.shape_function
        self._first, self._second = subset_statistics(
            F, Fx, Fy, M, self._cx_safe, self._cy_safe, self._dx, self._dy, self.half,
            first_order=sf != "quadratic", second_order=sf in ("quadratic", "auto"))
        for stats in (self._first, self._second):
            if stats is not None:
                stats.ok[~inside] = _k.ST_LOST
        if sf == "translation":
            _k.restrict_to_translation(self._first.hinv)
        #: Kernel status of each point before any image: 0 where the tracker can register it.
        self._ok = (self._second if sf == "quadratic" else self._first).ok
        self._p = np.zeros((n, self.npar))
        self._prev_ok = np.zeros(n, dtype=bool)  # no previous solution yet: cold start
        # Change of each point's solution over the last frame, for a constant-velocity guess.
        self._velocity = np.zeros((n, self.npar))
        self._last: FrameRun | None = None

    def _spline_margin(self) -> int:
        """Pixels a spline patch needs beyond what it serves: the spline pre-filter's boundary
        error decays as 0.268**d (0.43**d for the quintic), and a Gaussian pre-filter reaches
        4 sigma."""
        return (12 if self.spline_order == 3 else 18) + int(np.ceil(4 * self.prefilter_sigma))

    def _reference_fields(self, ref: np.ndarray):
        """The pre-filtered reference and its spline values and gradients at every pixel (F, Fx,
        Fy), full size. For a few points on a large frame (an extensometer's marks on 5 Mpx) only
        the regions of their subsets are computed, each with the spline's margin, and the rest is
        left zero (no subset reads it): 0.85 s -> a few ms per reference at 2448 x 2048. The
        values inside differ from the whole frame's by the pre-filter's boundary error across
        the margin (below 1e-6 of the grey levels)."""
        rows, cols = ref.shape[:2]
        margin = self._spline_margin()
        reach = self.half + 2  # a subset, and a pixel's rounding either way
        n = len(self.points)
        sparse = self.patch_mode is not False and 0 < n and (
            n * (2 * (reach + margin) + 1) ** 2 < 0.25 * rows * cols)
        if not sparse:
            prepared = prepare_image(ref, prefilter_sigma=self.prefilter_sigma)
            F, Fx, Fy = node_gradients(spline_image(prepared, order=self.spline_order))
            return prepared, F, Fx, Fy
        x, y = np.rint(self.points[:, 0]).astype(int), np.rint(self.points[:, 1]).astype(int)
        fields = [np.zeros((rows, cols)) for _ in range(4)]
        # a crop under 9 px a side is off the frame: its points are LOST anyway
        for box in point_crops(x, y, reach + margin, (rows, cols), min_side=9):
            px0, py0, px1, py1 = box
            crop = prepare_image(ref[py0:py1 + 1, px0:px1 + 1], prefilter_sigma=self.prefilter_sigma)
            parts = (crop, *node_gradients(spline_image(crop, order=self.spline_order)))
            kept, there = kept_part(box, (rows, cols), margin)
            for full, part in zip(fields, parts):
                full[there] = part[kept]
        return tuple(fields)

    def _search_windows(self, image: np.ndarray, idx: np.ndarray, p: np.ndarray) -> np.ndarray:
        """``image`` pre-filtered, as float32, inside the ZNCC search windows of the points
        ``idx`` (subset plus search radius around the prediction in ``p``, as
        :func:`dic_core.reseeding.zncc_search` places them) and zero elsewhere."""
        rows, cols = image.shape
        margin = int(np.ceil(4 * self.prefilter_sigma)) + 1  # the Gaussian's reach
        reach = self.half + self.search_radius + 2
        out = np.zeros((rows, cols), dtype=np.float32)
        iv = _index_v(p.shape[1])
        pu = np.nan_to_num(p[idx, 0], nan=0.0, posinf=0.0, neginf=0.0)
        pv = np.nan_to_num(p[idx, iv], nan=0.0, posinf=0.0, neginf=0.0)
        x = np.rint(np.clip(self.points[idx, 0] + pu, -reach, cols + reach)).astype(int)
        y = np.rint(np.clip(self.points[idx, 1] + pv, -reach, rows + reach)).astype(int)
        for box in point_crops(x, y, reach + margin, (rows, cols)):
            px0, py0, px1, py1 = box
            crop = prepare_image(image[py0:py1 + 1, px0:px1 + 1], prefilter_sigma=self.prefilter_sigma)
            kept, there = kept_part(box, (rows, cols), margin)
            out[there] = crop[kept]
        return out

    # --- tracking ----------------------------------------------------------------------------

    def track(self, image: np.ndarray, *, guess: np.ndarray | None = None,
              reseed: bool = True) -> TrackResult:
        """Register every point in ``image`` against the reference (see the class docstring).

        ``guess`` (N, npar), optional, replaces the previous solutions as initial parameters
        (NaN rows: use the previous solution). ``reseed=False`` skips the re-seeding of failed
        points (propagation and ZNCC search), for callers with their own fallback (a cold start
        still propagates from its seeds); :meth:`retry` re-seeds them later without registering
        the others again.

        Never raises for a bad frame (wrong content, NaNs, a different size): points are marked
        LOST, DIVERGED or LOW_CORRELATION instead. A non-2-D array raises ValueError.
        """
        img = np.asarray(image)
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[:, :, 0]
        if img.ndim != 2:
            raise ValueError(f"expected a 2-D grey frame, got shape {img.shape}")
        # Constant-velocity prediction: a steadily loaded specimen moves about as much in this
        # frame as in the last one, which keeps the guess within IC-GN's reach at high rates.
        p = self._p + np.where(self._prev_ok[:, None], self._velocity, 0.0)
        prev_ok = self._prev_ok.copy()
        if guess is not None:
            g = np.asarray(guess, dtype=np.float64)
            if g.shape != p.shape:
                raise ValueError(f"guess must have shape {p.shape}, got {g.shape}")
            fin = np.isfinite(g).all(axis=1)
            p[fin] = g[fin]
            prev_ok |= fin
        fr = FrameRun(self, img, p)
        usable = self._ok == _k.ST_CONVERGED
        known = usable & prev_ok
        need = usable & ~prev_ok
        if need.any() and not known.any():
            self._cold_start(fr, usable)
        else:
            if need.any():
                # Points without a good previous solution start from their neighbours' motion.
                p[need] = _rs.predict(np.flatnonzero(need), known, p, self.points, self.npar)
            fr.attempt(usable)
        if reseed:
            self._reseed(fr, usable)
        self._last = fr
        return self._finish(fr)

    def retry(self, guess: np.ndarray | None = None, *, reseed: bool = True) -> TrackResult:
        """Register chosen points of the last image again; the others keep their result.

        ``guess`` (N, npar): points whose row is finite start again from it. Then, with
        ``reseed``, every point that is still not good is re-seeded (propagation from converged
        neighbours, ZNCC search) — the work :meth:`track` skips with ``reseed=False``, done
        without registering the converged points again or recomputing the image's spline.
        """
        fr = self._last
        if fr is None:
            raise ValueError("retry() needs an image: call track() first")
        usable = self._ok == _k.ST_CONVERGED
        if guess is not None:
            g = np.asarray(guess, dtype=np.float64)
            if g.shape != fr.p.shape:
                raise ValueError(f"guess must have shape {fr.p.shape}, got {g.shape}")
            fin = np.isfinite(g).all(axis=1) & usable
            fr.p[fin] = g[fin]
            fr.attempt(fin)
        if reseed:
            self._reseed(fr, usable)
        return self._finish(fr)

    def _neighbours(self) -> np.ndarray:
        if self._nb is None:
            self._nb = _rs.neighbour_table(self.points, self._tree)
        return self._nb

    def _cold_start(self, fr: FrameRun, usable: np.ndarray) -> None:
        """No previous solution anywhere: seeds by ZNCC search, then propagation from them."""
        seeds = _rs.choose_seeds(self.points, np.flatnonzero(usable), self.seeds)
        if self.search_radius > 0:
            found = _rs.zncc_search(self._ref32, fr.image32(seeds, fr.p), self._cx, self._cy,
                                    self.half, self.search_radius, seeds, fr.p, self.npar)
        else:
            found = np.ones(len(seeds), dtype=bool)
        active = np.zeros(len(self.points), dtype=bool)
        active[seeds[found]] = True
        fr.attempt(active)
        good = fr.good()
        if good.any():
            _rs.propagate(fr.attempt, fr.good, good, usable, fr.p, fr.zncc, self._neighbours(),
                          self.points, self.npar)
        # Points no wave reached (an island of points, or a band whose neighbours all left the
        # image) start from the nearest converged points' motion; from zero when none converged.
        rest = usable & ~fr.attempted
        now = fr.good()
        if rest.any() and now.any():
            idx = np.flatnonzero(rest)
            fr.p[idx] = _rs.predict(idx, now, fr.p, self.points, self.npar)
            # those the prediction puts outside the image have left it: LOST (started from zero,
            # IC-GN found false matches there at ZNCC 0.90-0.98, 20-35 px wrong)
            out = idx[_rs.subset_outside(self.points[idx], fr.p[idx], self.half, fr.image.shape)]
            fr.status[out] = _k.ST_LOST
            rest[out] = False
        elif rest.any():
            fr.p[rest] = 0.0
        if rest.any():
            fr.attempt(rest)

    def _reseed(self, fr: FrameRun, usable: np.ndarray) -> None:
        """Re-seed failures by propagation from converged neighbours, then by an integer-pixel
        ZNCC search (and propagate again from what the search found)."""
        good = fr.good()
        if not (usable & ~good).any():
            return
        nb = self._neighbours()
        good = _rs.propagate(fr.attempt, fr.good, good, usable, fr.p, fr.zncc, nb, self.points,
                             self.npar)
        bad = usable & ~good
        if not bad.any() or self.search_radius <= 0:
            return
        idx = np.flatnonzero(bad)
        p = fr.p
        # Search around the neighbours' prediction, else around the last good solution.
        guess = fr.p_before.copy()
        if good.any():
            guess[idx] = _rs.predict(idx, good, p, self.points, self.npar)
            # Where the converged neighbours put the subset outside the image, it has left the
            # image: it stays LOST. A search elsewhere would only find a false match, and
            # IC-GN, free to shear it, can lift a false match's ZNCC from 0.6 to 0.97 (seen at
            # the edges of a 12 px shift: 20-35 px wrong, reported converged).
            idx = idx[~_rs.subset_outside(self.points[idx], guess[idx], self.half, fr.image.shape)]
            if not idx.size:
                return
        p[idx] = guess[idx]
        found = _rs.zncc_search(self._ref32, fr.image32(idx, p), self._cx, self._cy, self.half,
                                self.search_radius, idx, p, self.npar)
        retry = np.zeros(len(self.points), dtype=bool)
        retry[idx[found]] = True
        fr.attempt(retry)
        good = fr.good()
        if (usable & ~good).any():
            _rs.propagate(fr.attempt, fr.good, good, usable, p, fr.zncc, nb, self.points,
                          self.npar)

    def _finish(self, fr: FrameRun) -> TrackResult:
        """The result of the frame, and the solutions remembered for the next frame."""
        n = len(self.points)
        npar = self.npar
        st, zn = fr.status, fr.zncc
        usable = self._ok == _k.ST_CONVERGED
        good = fr.good() & usable
        status = st.copy()
        status[(st == _k.ST_CONVERGED) & ~(zn >= self.min_zncc)] = PointStatus.LOW_CORRELATION
        status[st == _k.ST_OUTSIDE_PATCH] = PointStatus.LOST
        status[~usable] = self._ok[~usable]
        # Remember solutions for the next frame; failed points keep their last good one.
        p = fr.p
        both = good & fr.prev_ok_before
        velocity = fr.velocity_before.copy()
        velocity[both] = p[both] - fr.p_before[both]
        velocity[~good] = 0.0
        self._velocity = velocity
        self._p = fr.p_before.copy()
        self._p[good] = p[good]
        self._prev_ok = good.copy()
        p_out = np.where(good[:, None], p, np.nan)
        iv = _index_v(npar)
        second = fr.second & good
        var_u = np.zeros(n)
        var_v = np.zeros(n)
        for stats, rows in ((self._first, ~second), (self._second, second)):
            if stats is not None and n:
                jv = _index_v(stats.npar)
                var_u[rows] = np.abs(stats.hinv[rows, 0, 0])
                var_v[rows] = np.abs(stats.hinv[rows, jv, jv])
        sig_u = np.where(good, fr.sigma_res * np.sqrt(var_u), np.nan)
        sig_v = np.where(good, fr.sigma_res * np.sqrt(var_v), np.nan)
        return TrackResult(points=self.points.copy(), u=p_out[:, 0].copy(),
                           v=p_out[:, iv].copy(), zncc=zn.copy(), iterations=fr.iterations.copy(),
                           status=status.astype(np.int8), params=p_out, sigma_u=sig_u,
                           sigma_v=sig_v, second_order=second)

    # --- interpolation patches ----------------------------------------------------------------

    def _patches(self, img: np.ndarray, idx: np.ndarray, p: np.ndarray, slack: float):
        """B-spline patches covering each predicted warped subset plus ``slack``: one patch for
        neighbouring subsets whose own patches would overlap more than they add (a gauge mark's
        band of subsets shares one), one per subset elsewhere. Returns the patches' coefficients
        (K, H, W), their boxes (K, 6) and each point's patch (len(idx),)."""
        rows, cols = img.shape
        margin = self._spline_margin()
        h = self.half
        corners = np.array([[-h, -h], [h, -h], [-h, h], [h, h]], dtype=np.float64)
        xs = self.points[idx, 0:1] + corners[None, :, 0] + p[idx, 0:1] + (
            p[idx, 1:2] * corners[None, :, 0] + p[idx, 2:3] * corners[None, :, 1])
        iv = _index_v(p.shape[1])
        ys = self.points[idx, 1:2] + corners[None, :, 1] + p[idx, iv:iv + 1] + (
            p[idx, iv + 1:iv + 2] * corners[None, :, 0]
            + p[idx, iv + 2:iv + 3] * corners[None, :, 1])
        ext = slack + (0.0 if p.shape[1] == 6 else 0.25 * h)
        x0 = np.floor(xs.min(1) - ext).astype(int) - margin
        x1 = np.ceil(xs.max(1) + ext).astype(int) + margin
        y0 = np.floor(ys.min(1) - ext).astype(int) - margin
        y1 = np.ceil(ys.max(1) + ext).astype(int) + margin
        group, spans = group_patches(x0, y0, x1, y1, max_side=MAX_SHARED_PATCH)
        wmax = int((spans[:, 2] - spans[:, 0]).max()) + 1
        hmax = int((spans[:, 3] - spans[:, 1]).max()) + 1
        C = np.zeros((len(spans), hmax + 2 * PAD, wmax + 2 * PAD))
        box = np.zeros((len(spans), 6))
        for g, (gx0, gy0, gx1, gy1) in enumerate(spans):
            px0 = int(np.clip(gx0, 0, cols - 1))
            py0 = int(np.clip(gy0, 0, rows - 1))
            px1 = int(np.clip(gx1, 0, cols - 1))
            py1 = int(np.clip(gy1, 0, rows - 1))
            sub = img[py0:py1 + 1, px0:px1 + 1]
            if sub.shape[0] < 8 or sub.shape[1] < 8:
                box[g] = (px0, py0, 1.0, 1.0, 0.0, 0.0)  # empty box: its points go global
                continue
            c = spline_image(sub, order=self.spline_order,
                             prefilter_sigma=self.prefilter_sigma).coefficients
            C[g, :c.shape[0], :c.shape[1]] = c
            box[g] = (px0, py0,
                      px0 if px0 == 0 else px0 + margin, py0 if py0 == 0 else py0 + margin,
                      px1 if px1 == cols - 1 else px1 - margin,
                      py1 if py1 == rows - 1 else py1 - margin)
        return C, box, group


class FrameRun:
    """The registration of one image: its splines (made when first needed), the current
    parameters ``p`` and the kernel's outputs per point, and :meth:`attempt`, which registers
    chosen points from ``p`` with the tracker's shape function."""

    def __init__(self, tracker: SubsetTracker, image: np.ndarray, p: np.ndarray):
        t = self.tracker = tracker
        self.image = image
        self.rows, self.cols = image.shape
        n = len(t.points)
        self.p = p
        self.p_before = t._p.copy()
        self.prev_ok_before = t._prev_ok.copy()
        self.velocity_before = t._velocity.copy()
        self.zncc = np.full(n, np.nan)
        self.iterations = np.zeros(n, dtype=np.int64)
        self.status = np.full(n, _k.ST_DIVERGED, dtype=np.int64)
        self.sigma_res = np.full(n, np.nan)
        self.score = np.full(n, np.nan)
        self.second = np.zeros(n, dtype=bool)
        self.attempted = np.zeros(n, dtype=bool)
        self._prepared: np.ndarray | None = None
        self._image32: np.ndarray | None = None
        self._whole: np.ndarray | None = None
        usable = int(np.count_nonzero(t._ok == _k.ST_CONVERGED))
        self.use_patches = t.patch_mode is True or (
            t.patch_mode == "auto"
            and usable * (t.subset_size + 40.0) ** 2 < 0.25 * self.rows * self.cols)

    def prepared(self) -> np.ndarray:
        """The whole frame as float, pre-filtered (only made when patches do not suffice)."""
        if self._prepared is None:
            self._prepared = prepare_image(self.image, prefilter_sigma=self.tracker.prefilter_sigma)
        return self._prepared

    def image32(self, idx: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The pre-filtered frame as float32, for the integer-pixel ZNCC search of the points
        ``idx`` around their predictions in ``p``. With patches (a few points on a large frame)
        only those search windows are filled, since the search reads nothing else (74 ms ->
        ~1 ms at 2448 x 2048); else the whole frame, once per frame."""
        if self.use_patches:
            return self.tracker._search_windows(self.image, idx, p)
        if self._image32 is None:
            self._image32 = self.prepared().astype(np.float32)
        return self._image32

    def _whole_spline(self):
        if self._whole is None:
            c = spline_image(self.prepared(), order=self.tracker.spline_order).coefficients[None]
            self._whole = (c, np.array([[0.0, 0.0, 0.0, 0.0, self.cols - 1.0, self.rows - 1.0]]))
        return self._whole

    def good(self) -> np.ndarray:
        return (self.status == _k.ST_CONVERGED) & (self.zncc >= self.tracker.min_zncc)

    def _kernel(self, stats, C, pidx, box, active, p, score):
        t = self.tracker
        _k.icgn_track(t._pixels, stats, C, pidx, box, self.rows, self.cols, t.spline_order,
                      t._cx_safe, t._cy_safe, t._dx, t._dy, t.half, active, p, t.max_iterations,
                      t.tolerance, self.zncc, self.iterations, self.status, self.sigma_res,
                      score_stats=t._second if score else None,
                      score=self.score if score else None)

    def _run(self, stats, active, p, score=False):
        """Register the active points with ``stats``' shape function from ``p`` (updated)."""
        if not active.any():
            return
        n = len(active)
        if self.use_patches:
            idx = np.flatnonzero(active)
            C, box, group = self.tracker._patches(self.image, idx, self.p, slack=4.0)
            pidx = np.zeros(n, dtype=np.int64)
            pidx[idx] = group
            self._kernel(stats, C, pidx, box, active, p, score)
            again = active & (self.status == _k.ST_OUTSIDE_PATCH)
            if not again.any():
                return
            active = again
        c, box = self._whole_spline()
        self._kernel(stats, c, np.zeros(n, dtype=np.int64), box, active, p, score)

    def attempt(self, active: np.ndarray) -> None:
        """Register the active points from ``p``; ``p`` and the outputs are updated."""
        active = active.copy()
        self.attempted |= active
        t = self.tracker
        if t.shape_function == "quadratic":
            self.second[active] = True
            self._run(t._second, active, self.p)
        elif t.shape_function != "auto":
            self._run(t._first, active, self.p)
        else:
            self._attempt_auto(active)

    def _attempt_auto(self, active: np.ndarray) -> None:
        t = self.tracker
        incoming = self.p.copy()
        p6 = _sc.to_first_order(self.p)
        self.score[active] = np.nan
        self._run(t._first, active, p6, score=True)
        usable2 = t._second.ok == _k.ST_CONVERGED
        redo = _sc.needs_second_order(active & usable2, self.status, self.zncc, self.score,
                                      min_zncc=t.min_zncc, threshold=t.second_order_threshold,
                                      score_scale=_sc.noise_correlation_factor(t.prefilter_sigma))
        # Affine results everywhere first; the quadratic ones replace them where they converge.
        self.p[active] = _sc.to_second_order(p6[active])
        self.second[active] = False
        if not redo.any():
            return
        first = (self.zncc.copy(), self.iterations.copy(), self.status.copy(),
                 self.sigma_res.copy())
        # Start from the affine solution and the incoming second-order terms.
        p12 = self.p.copy()
        p12[redo] = _sc.to_second_order(p6[redo], incoming[redo])
        self._run(t._second, redo, p12)
        keep = redo & (self.status == _k.ST_CONVERGED) & (
            (first[2] != _k.ST_CONVERGED) | ~(self.zncc < first[0]))
        self.p[keep] = p12[keep]
        self.second[keep] = True
        back = redo & ~keep
        for now, before in zip((self.zncc, self.iterations, self.status, self.sigma_res), first):
            now[back] = before[back]
