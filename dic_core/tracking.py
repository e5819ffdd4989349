"""Subset tracking of points of interest through a sequence of images (the live tracker).

:class:`SubsetTracker` keeps one reference image and a set of points; every call of
:meth:`SubsetTracker.track` registers all points in a new image by IC-GN (see :mod:`.icgn`),
each starting from its own previous solution, so consecutive frames of a test converge in a few
iterations. Points that failed are re-seeded from their converged neighbours' motion and, failing
that, by an integer-pixel ZNCC search in a window. A bad frame never raises: its points are marked
LOST / DIVERGED / LOW_CORRELATION instead.

With few points (extensometers) the deformed image's B-spline is computed only on small patches
around each subset instead of the whole frame, which keeps a two-point extensometer under a few
milliseconds per frame.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from . import icgn as _k
from .interpolation import PAD, node_gradients, prepare_image, spline_image


class PointStatus(enum.IntEnum):
    """Outcome of registering one point in one image."""

    CONVERGED = 0  #: IC-GN converged with a good correlation
    DIVERGED = 1  #: no convergence (or a flat, patternless subset)
    LOST = 2  #: the subset left the image (or no match was found in the search window)
    MASKED = 3  #: the point lies in an excluded area of the reference
    LOW_CORRELATION = 4  #: converged, but ZNCC below the tracker's ``min_zncc``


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


def _index_v(npar: int) -> int:
    return 3 if npar == 6 else 6


def shift_params(p: np.ndarray, offset: np.ndarray, npar: int) -> np.ndarray:
    """Shape parameters of a neighbouring point at ``offset`` (dx, dy) from the point of ``p``.

    The displacement field of the subset is re-expanded about the neighbour (exact for affine,
    and for quadratic to second order).
    """
    p = np.atleast_2d(p)
    out = p.copy()
    ox, oy = offset[..., 0], offset[..., 1]
    if npar == 6:
        out[:, 0] = p[:, 0] + p[:, 1] * ox + p[:, 2] * oy
        out[:, 3] = p[:, 3] + p[:, 4] * ox + p[:, 5] * oy
        return out
    for b in (0, 6):
        u, ux, uy, uxx, uxy, uyy = (p[:, b + i] for i in range(6))
        out[:, b] = (u + ux * ox + uy * oy + 0.5 * uxx * ox ** 2 + uxy * ox * oy
                     + 0.5 * uyy * oy ** 2)
        out[:, b + 1] = ux + uxx * ox + uxy * oy
        out[:, b + 2] = uy + uxy * ox + uyy * oy
    return out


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
    shape_function : {'affine', 'quadratic', 'translation'}
        First- or second-order subset shape function ('translation': rigid, zero order).
    search_radius : int
        Half-width (px) of the integer-pixel ZNCC search used to re-seed lost points.
    spline_order : {3, 5}
        B-spline interpolation order of the deformed image.
    prefilter_sigma : float
        Gaussian pre-filter (px) applied to both images (0: none).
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
    """

    def __init__(self, reference: np.ndarray, points: np.ndarray, *, subset_size: int = 31,
                 shape_function: str = "affine", search_radius: int = 30, spline_order: int = 3,
                 prefilter_sigma: float = 0.0, mask: np.ndarray | None = None,
                 min_zncc: float = 0.9, max_iterations: int = 30, tolerance: float = 1e-3,
                 patch_mode: str | bool = "auto"):
        self.npar = _k.check_shape_function(shape_function)
        if subset_size < 5:
            raise ValueError(f"subset_size must be >= 5 px, got {subset_size}")
        if search_radius < 0:
            raise ValueError(f"search_radius must be >= 0, got {search_radius}")
        if not 0.0 <= min_zncc < 1.0:
            raise ValueError(f"min_zncc must be in [0, 1), got {min_zncc}")
        if patch_mode not in ("auto", True, False):
            raise ValueError(f"patch_mode must be 'auto', True or False, got {patch_mode!r}")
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
        self.points = np.ascontiguousarray(pts)
        self._mask_in = mask
        self._tree = cKDTree(self.points) if len(self.points) else None
        self.reset_reference(reference)

    # --- reference ---------------------------------------------------------------------------

    def reset_reference(self, reference: np.ndarray) -> None:
        """Use ``reference`` as the new reference image (same points); forget previous solutions."""
        ref = np.asarray(reference)
        if ref.ndim == 3 and ref.shape[2] == 1:
            ref = ref[:, :, 0]
        spl = spline_image(ref, order=self.spline_order, prefilter_sigma=self.prefilter_sigma)
        F, Fx, Fy = node_gradients(spl)
        self.shape = spl.shape
        if self._mask_in is None:
            M = np.ones(self.shape, dtype=np.uint8)
        else:
            M = np.asarray(self._mask_in).astype(np.uint8)
            if M.shape != self.shape:
                raise ValueError(f"mask shape {M.shape} differs from the reference {self.shape}")
        self._F, self._Fx, self._Fy, self._M = F, Fx, Fy, np.ascontiguousarray(M)
        # The raw (pre-filtered) reference as float32 for the integer-pixel ZNCC search.
        self._ref32 = prepare_image(ref, prefilter_sigma=self.prefilter_sigma).astype(np.float32)
        n = len(self.points)
        self._cx = np.rint(self.points[:, 0]).astype(np.int64)
        self._cy = np.rint(self.points[:, 1]).astype(np.int64)
        self._dx = self.points[:, 0] - self._cx
        self._dy = self.points[:, 1] - self._cy
        npar = self.npar
        self._fm = np.zeros(n)
        self._df = np.zeros(n)
        self._hinv = np.zeros((n, npar, npar))
        self._sj = np.zeros((n, npar))
        self._sjf = np.zeros((n, npar))
        self._ok = np.zeros(n, dtype=np.int64)
        # Points whose centre lies outside the image cannot be handled by the kernel's index math.
        inside = ((self._cx >= 0) & (self._cy >= 0) & (self._cx < self.shape[1])
                  & (self._cy < self.shape[0]))
        cx = np.where(inside, self._cx, 0)
        cy = np.where(inside, self._cy, 0)
        if n:
            _k.precompute_reference(F, Fx, Fy, self._M, cx, cy, self._dx, self._dy, self.half,
                                    npar, self._fm, self._df, self._hinv, self._sj, self._sjf,
                                    self._ok)
        self._ok[~inside] = _k.ST_LOST
        if self.shape_function == "translation":
            _k.restrict_to_translation(self._hinv)
        self._p = np.zeros((n, npar))
        self._prev_ok = np.zeros(n, dtype=bool)  # no previous solution yet: start from zero
        # Change of each point's solution over the last frame, for a constant-velocity guess.
        self._velocity = np.zeros((n, npar))
        self._first = True

    # --- tracking ----------------------------------------------------------------------------

    def _patches(self, img: np.ndarray, idx: np.ndarray, p: np.ndarray, slack: float):
        """Per-point B-spline patches covering each predicted warped subset plus ``slack``."""
        rows, cols = img.shape
        # The spline pre-filter's boundary error decays as 0.268**d (0.43**d for the quintic),
        # and a Gaussian pre-filter reaches 4 sigma.
        margin = (12 if self.spline_order == 3 else 18) + int(np.ceil(4 * self.prefilter_sigma))
        h = self.half
        corners = np.array([[-h, -h], [h, -h], [-h, h], [h, h]], dtype=np.float64)
        xs = self.points[idx, 0:1] + corners[None, :, 0] + p[idx, 0:1] + (
            p[idx, 1:2] * corners[None, :, 0] + p[idx, 2:3] * corners[None, :, 1])
        iv = _index_v(self.npar)
        ys = self.points[idx, 1:2] + corners[None, :, 1] + p[idx, iv:iv + 1] + (
            p[idx, iv + 1:iv + 2] * corners[None, :, 0]
            + p[idx, iv + 2:iv + 3] * corners[None, :, 1])
        ext = slack + (0.0 if self.npar == 6 else 0.25 * h)
        x0 = np.floor(xs.min(1) - ext).astype(int)
        x1 = np.ceil(xs.max(1) + ext).astype(int)
        y0 = np.floor(ys.min(1) - ext).astype(int)
        y1 = np.ceil(ys.max(1) + ext).astype(int)
        wmax = int((x1 - x0).max()) + 2 * margin + 1
        hmax = int((y1 - y0).max()) + 2 * margin + 1
        C = np.zeros((len(idx), hmax + 2 * PAD, wmax + 2 * PAD))
        box = np.zeros((len(idx), 6))
        for n, k in enumerate(idx):
            px0 = int(np.clip(x0[n] - margin, 0, cols - 1))
            py0 = int(np.clip(y0[n] - margin, 0, rows - 1))
            px1 = int(np.clip(px0 + wmax - 1, 0, cols - 1))
            py1 = int(np.clip(py0 + hmax - 1, 0, rows - 1))
            sub = img[py0:py1 + 1, px0:px1 + 1]
            if sub.shape[0] < 8 or sub.shape[1] < 8:
                box[n] = (px0, py0, 1.0, 1.0, 0.0, 0.0)  # empty box: the point goes global
                continue
            c = spline_image(sub, order=self.spline_order,
                             prefilter_sigma=self.prefilter_sigma).coefficients
            C[n, :c.shape[0], :c.shape[1]] = c
            box[n] = (px0, py0,
                      px0 if px0 == 0 else px0 + margin, py0 if py0 == 0 else py0 + margin,
                      px1 if px1 == cols - 1 else px1 - margin,
                      py1 if py1 == rows - 1 else py1 - margin)
        return C, box

    def _run(self, C, pidx, pbox, rows, cols, active, p, out):
        zn, it, st, sr = out
        _k.icgn_track(self._F, self._Fx, self._Fy, self._M, C, pidx, pbox, rows, cols,
                      self.spline_order, self._cx_safe, self._cy_safe, self._dx, self._dy,
                      self.half, self.npar, self._fm, self._df, self._hinv, self._sj, self._sjf,
                      self._ok, active, p, self.max_iterations, self.tolerance, zn, it, st, sr)

    def track(self, image: np.ndarray, *, guess: np.ndarray | None = None,
              reseed: bool = True) -> TrackResult:
        """Register every point in ``image`` against the reference (see the class docstring).

        ``guess`` (N, 6 or 12), optional, replaces the previous solutions as initial parameters
        (NaN rows: use the previous solution). ``reseed=False`` skips the re-seeding of failed
        points (propagation and ZNCC search), for callers with their own fallback.

        Never raises for a bad frame (wrong content, NaNs, a different size): points are marked
        LOST, DIVERGED or LOW_CORRELATION instead. A non-2-D array raises ValueError.
        """
        img = np.asarray(image)
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[:, :, 0]
        if img.ndim != 2:
            raise ValueError(f"expected a 2-D grey frame, got shape {img.shape}")
        n = len(self.points)
        npar = self.npar
        rows, cols = img.shape
        _fimg = []

        def fimg_():
            # The whole frame as float (pre-filtered), only when patches do not suffice.
            if not _fimg:
                _fimg.append(prepare_image(img, prefilter_sigma=self.prefilter_sigma))
            return _fimg[0]

        self._cx_safe = np.where(self._ok == _k.ST_LOST, 0, self._cx)
        self._cy_safe = np.where(self._ok == _k.ST_LOST, 0, self._cy)
        zn = np.full(n, np.nan)
        it = np.zeros(n, dtype=np.int64)
        st = np.full(n, _k.ST_DIVERGED, dtype=np.int64)
        sr = np.full(n, np.nan)
        out = (zn, it, st, sr)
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
        usable = self._ok == _k.ST_CONVERGED
        # Points without a good previous solution start from their neighbours' motion.
        need = usable & ~prev_ok
        if need.any() and (usable & prev_ok).any():
            p[need] = self._predict(np.flatnonzero(need), usable & prev_ok, p)

        full = None  # whole-frame spline, computed only if needed

        def whole():
            nonlocal full
            if full is None:
                c = spline_image(fimg_(), order=self.spline_order).coefficients[None]
                full = (c, np.array([[0.0, 0.0, 0.0, 0.0, cols - 1.0, rows - 1.0]]))
            return full

        use_patches = self.patch_mode is True or (
            self.patch_mode == "auto"
            and usable.sum() * (self.subset_size + 40.0) ** 2 < 0.25 * rows * cols)

        def attempt(active):
            if not active.any():
                return
            idx = np.flatnonzero(active)
            if use_patches:
                C, box = self._patches(img, idx, p, slack=4.0)
                pidx = np.zeros(n, dtype=np.int64)
                pidx[idx] = np.arange(len(idx))
                self._run(C, pidx, box, rows, cols, active, p, out)
                again = active & (st == _k.ST_OUTSIDE_PATCH)
                if not again.any():
                    return
                active = again
            c, box = whole()
            self._run(c, np.zeros(n, dtype=np.int64), box, rows, cols, active, p, out)

        def is_good():
            return (st == _k.ST_CONVERGED) & (zn >= self.min_zncc)

        attempt(usable.copy())
        good = is_good()
        # Re-seed failures by reliability-guided propagation from converged neighbours, then by
        # an integer-pixel ZNCC search (and propagate again from what the search found).
        if reseed:
            good = self._propagate(attempt, is_good, good, usable, p, zn)
        bad = usable & ~good
        if reseed and bad.any() and self.search_radius > 0:
            idx = np.flatnonzero(bad)
            # Search around the neighbours' prediction, else around the last good solution.
            guess = self._p.copy()  # the last good solution
            if good.any():
                guess[idx] = self._predict(idx, good, p)
            p[idx] = guess[idx]
            found = self._zncc_search(fimg_(), idx, p)
            retry = np.zeros(n, dtype=bool)
            retry[idx[found]] = True
            attempt(retry)
            good = is_good()
            if (usable & ~good).any():
                good = self._propagate(attempt, is_good, good, usable, p, zn)
        status = st.copy()
        status[(st == _k.ST_CONVERGED) & ~(zn >= self.min_zncc)] = PointStatus.LOW_CORRELATION
        status[st == _k.ST_OUTSIDE_PATCH] = PointStatus.LOST
        status[~usable] = self._ok[~usable]
        # Remember solutions for the next frame; failed points keep their last good one.
        both = good & self._prev_ok
        self._velocity[both] = p[both] - self._p[both]
        self._velocity[~good] = 0.0
        self._p[good] = p[good]
        self._prev_ok = good.copy()
        p_out = np.where(good[:, None], p, np.nan)
        iv = _index_v(npar)
        var_u = np.abs(self._hinv[:, 0, 0]) if n else np.zeros(0)
        var_v = np.abs(self._hinv[:, iv, iv]) if n else np.zeros(0)
        sig_u = np.where(good, sr * np.sqrt(var_u), np.nan)
        sig_v = np.where(good, sr * np.sqrt(var_v), np.nan)
        return TrackResult(points=self.points.copy(), u=p_out[:, 0].copy(),
                           v=p_out[:, iv].copy(), zncc=zn, iterations=it,
                           status=status.astype(np.int8), params=p_out, sigma_u=sig_u,
                           sigma_v=sig_v)

    # --- re-seeding --------------------------------------------------------------------------

    def _neighbours(self) -> np.ndarray:
        """(N, k) indices of each point's nearest neighbours (-1: none), built once."""
        if getattr(self, "_nb", None) is None:
            n = len(self.points)
            k = min(9, n)
            if k < 2:
                self._nb = np.full((n, 0), -1)
            else:
                _, nb = self._tree.query(self.points, k=k)
                self._nb = np.asarray(nb).reshape(n, k)[:, 1:]
        return self._nb

    def _propagate(self, attempt, is_good, good, usable, p, zn) -> np.ndarray:
        """Reliability-guided propagation in waves.

        Every failed point next to a point that converged in the previous wave starts again from
        its best-correlated converged neighbour's solution (shifted to its position); the waves
        run until no point is added. Waves keep the work parallel while honouring the order of
        correlation quality locally.
        """
        nb = self._neighbours()
        if nb.shape[1] == 0:
            return good
        frontier = good.copy()
        tried = np.zeros(len(good), dtype=bool)
        while True:
            bad = usable & ~good
            if not bad.any() or not frontier.any():
                return good
            cand_idx = np.flatnonzero(bad)
            nbs = nb[cand_idx]
            fr = frontier[nbs]
            has = fr.any(axis=1)
            cand_idx, nbs = cand_idx[has], nbs[has]
            if cand_idx.size == 0:
                return good
            # Best converged neighbour by ZNCC (only good neighbours count).
            score = np.where(good[nbs], np.nan_to_num(zn[nbs], nan=-2.0), -2.0)
            best = nbs[np.arange(len(nbs)), np.argmax(score, axis=1)]
            p[cand_idx] = shift_params(p[best], self.points[cand_idx] - self.points[best],
                                       self.npar)
            active = np.zeros(len(good), dtype=bool)
            active[cand_idx] = True
            tried |= active
            attempt(active)
            new_good = is_good()
            frontier = new_good & ~good
            good = new_good

    def _predict(self, idx: np.ndarray, good: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Initial parameters for points ``idx`` from the nearest good neighbours."""
        gidx = np.flatnonzero(good)
        tree = cKDTree(self.points[gidx])
        k = min(6, len(gidx))
        _, nb = tree.query(self.points[idx], k=k)
        nb = np.atleast_2d(nb).reshape(len(idx), k)
        out = np.empty((len(idx), self.npar))
        for r, i in enumerate(idx):
            cand = gidx[nb[r]]
            # Median of the neighbours' predictions resists one wrong neighbour.
            preds = shift_params(p[cand], self.points[i] - self.points[cand], self.npar)
            out[r] = np.median(preds, axis=0)
        return out

    def _zncc_search(self, fimg: np.ndarray, idx: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Integer-pixel ZNCC search around each point's prediction; updates p; returns found."""
        img32 = fimg.astype(np.float32)
        rows, cols = img32.shape
        h, r = self.half, self.search_radius
        iv = _index_v(self.npar)
        found = np.zeros(len(idx), dtype=bool)
        for m, k in enumerate(idx):
            x0, y0 = int(self._cx[k]), int(self._cy[k])
            tpl = self._ref32[y0 - h:y0 + h + 1, x0 - h:x0 + h + 1]
            pu = p[k, 0] if np.isfinite(p[k, 0]) else 0.0
            pv = p[k, iv] if np.isfinite(p[k, iv]) else 0.0
            ex, ey = int(round(x0 + pu)), int(round(y0 + pv))
            wx0, wy0 = max(ex - h - r, 0), max(ey - h - r, 0)
            wx1, wy1 = min(ex + h + r, cols - 1), min(ey + h + r, rows - 1)
            if wx1 - wx0 < 2 * h or wy1 - wy0 < 2 * h or tpl.shape != (2 * h + 1, 2 * h + 1):
                continue
            win = img32[wy0:wy1 + 1, wx0:wx1 + 1]
            res = cv2.matchTemplate(win, tpl, cv2.TM_CCOEFF_NORMED)
            _, best, _, loc = cv2.minMaxLoc(res)
            if not np.isfinite(best) or best < 0.3:
                continue
            q = np.zeros(self.npar)
            # Keep the neighbours' strain in the guess: it helps strained subsets converge.
            q[[1, 2, iv + 1, iv + 2]] = np.nan_to_num(p[k, [1, 2, iv + 1, iv + 2]])
            q[0] = wx0 + loc[0] + h - x0
            q[iv] = wy0 + loc[1] + h - y0
            p[k] = q
            found[m] = True
        return found
