"""Image sequences: fixed or incremental reference, results always against the first image.

With a **fixed** reference every image is correlated with the first one (the most accurate choice
while the correlation holds). With an **incremental** reference the tracker switches to the current
image as the new reference whenever the correlation degrades (median ZNCC below ``update_zncc``)
or the deformation since the reference grows past ``update_strain``; every point is then tracked
from its current position, and the displacements and deformation gradients are composed back to
the original reference (Lagrangian)::

    U_total = U_ref + u_increment,      F_total = F_increment @ F_ref.

A point that is not converged when the reference is updated cannot be placed in the new reference:
it is marked LOST from then on, never invented.

Limitations: a reference mask (holes) applies to the original reference only — after the first
update subsets are no longer masked; with the quadratic shape function the composed result carries
first-order gradients composed exactly but second-order terms of the last increment only.

References
----------
.. [1] Pan, B., Dafang, W., Yong, X. "Incremental calculation for large deformation measurement
       using reliability-guided digital image correlation." Opt. Lasers Eng. 50 (2012) 586-592.
"""
from __future__ import annotations

import enum
from typing import Any

import numpy as np

from .seeds import GuessStatus, feature_guess
from .shape_choice import to_second_order
from .tracking import PointStatus, SubsetTracker, TrackResult, _index_v


class ReferenceMode(str, enum.Enum):
    FIXED = "fixed"
    INCREMENTAL = "incremental"


def _grad_from_params(p: np.ndarray, npar: int) -> np.ndarray:
    iv = _index_v(npar)
    g = np.empty((len(p), 2, 2))
    g[:, 0, 0], g[:, 0, 1] = p[:, 1], p[:, 2]
    g[:, 1, 0], g[:, 1, 1] = p[:, iv + 1], p[:, iv + 2]
    return g


class SequenceTracker:
    """Track points through a sequence; results are against the first (original) reference.

    Parameters
    ----------
    reference : ndarray
        The original reference image.
    points : (N, 2) array_like
        Points of interest in the original reference, px.
    reference_mode : {'fixed', 'incremental'}
        See the module docstring.
    update_zncc : float
        Incremental mode: update the reference when the median ZNCC of converged points falls
        below this.
    update_strain : float
        Incremental mode: update the reference when the median of the largest displacement-gradient
        component since the reference exceeds this (0.2 = 20 %).
    feature_fallback : float
        When fewer than this fraction of the points converge, a feature-based guess (SIFT
        matches, RANSAC affine, local affine fits) re-seeds the failed points: large jumps,
        rotations up to 180 degrees. 0 disables it.
    feature_method : {'sift', 'akaze'}
    **tracker_options
        Passed to :class:`SubsetTracker` (subset_size, shape_function, spline_order, ...).
    """

    def __init__(self, reference: np.ndarray, points: np.ndarray, *,
                 reference_mode: str = "fixed", update_zncc: float = 0.9,
                 update_strain: float = 0.2, feature_fallback: float = 0.9,
                 feature_method: str = "sift", **tracker_options):
        self.mode = ReferenceMode(reference_mode)
        if not 0 < update_strain:
            raise ValueError(f"update_strain must be > 0, got {update_strain}")
        self.update_zncc = float(update_zncc)
        self.update_strain = float(update_strain)
        self.points = np.asarray(points, dtype=np.float64)
        self._opts: dict[str, Any] = dict(tracker_options)
        self.feature_fallback = float(feature_fallback)
        self.feature_method = feature_method
        self._ref_image = np.asarray(reference)
        #: the first reference, against which points lost at an update are found again
        self._first = np.asarray(reference)
        self._mask = tracker_options.get("mask")
        self._tracker = SubsetTracker(reference, self.points, **tracker_options)
        self.npar = self._tracker.npar
        n = len(self.points)
        self._alive = np.ones(n, dtype=bool)  # still placed in the current reference
        self._U = np.zeros((n, 2))  # displacement of the current reference from the original
        self._F = np.tile(np.eye(2), (n, 1, 1))  # deformation gradient of the current reference
        self._idx = np.arange(n)  # tracker row -> original point
        # last two increments, for a constant-velocity initial guess
        self._last: np.ndarray | None = None
        self._before: np.ndarray | None = None
        self.reference_index = 0
        self.frames_seen = 0
        #: Frame indices at which the reference was updated.
        self.updates: list[int] = []

    def track(self, image: np.ndarray) -> TrackResult:
        """Register ``image``; returns results against the original reference."""
        self.frames_seen += 1
        guess = None
        if self._last is not None and self._before is not None:
            guess = 2.0 * self._last - self._before  # extrapolate the motion
            guess[~np.isfinite(guess).all(axis=1)] = np.nan
        r = self._tracker.track(image, guess=guess, reseed=False)
        ok = r.status == PointStatus.CONVERGED
        if len(ok) and ok.mean() < self.feature_fallback:
            r = self._feature_rescue(image, r)
        elif not ok.all():
            # A few failures: re-seed only them (propagation, ZNCC search), on the same spline.
            r = self._tracker.retry()
        self._before, self._last = self._last, np.where(
            (r.status == PointStatus.CONVERGED)[:, None], r.params, self._last
            if self._last is not None else np.nan)
        out = self._compose(r)
        if self.mode is ReferenceMode.INCREMENTAL:
            self._maybe_update(image, r)
        return out

    def _feature_rescue(self, image: np.ndarray, r: TrackResult) -> TrackResult:
        """Re-seed failed points from a feature-based guess when too few converged."""
        ok = r.status == PointStatus.CONVERGED
        mask = None if self._mask is None or self.mode is ReferenceMode.INCREMENTAL else self._mask
        fg = feature_guess(self._ref_image, image, self._tracker.points,
                           method=self.feature_method, mask=mask)
        if fg.status != GuessStatus.OK:
            return self._tracker.retry()
        g = fg.params
        if self.npar == 12:
            g = to_second_order(g)
        # The failed points start from the features' guess; the converged ones keep their result.
        return self._tracker.retry(np.where(ok[:, None], np.nan, g))

    def _compose(self, r: TrackResult) -> TrackResult:
        n = len(self.points)
        npar = self.npar
        iv = _index_v(npar)
        idx = self._idx
        u = np.full(n, np.nan)
        v = np.full(n, np.nan)
        zn = np.full(n, np.nan)
        it = np.zeros(n, dtype=r.iterations.dtype)
        st = np.full(n, PointStatus.LOST, dtype=np.int8)
        su = np.full(n, np.nan)
        sv = np.full(n, np.nan)
        params = np.full((n, npar), np.nan)
        second = np.zeros(n, dtype=bool)
        second[idx] = r.second_order
        u[idx] = self._U[idx, 0] + r.u
        v[idx] = self._U[idx, 1] + r.v
        zn[idx], it[idx], st[idx] = r.zncc, r.iterations, r.status
        su[idx], sv[idx] = r.sigma_u, r.sigma_v
        Finc = np.eye(2) + _grad_from_params(r.params, npar)
        Ft = Finc @ self._F[idx]
        params[idx] = r.params
        params[idx, 0], params[idx, iv] = u[idx], v[idx]
        params[idx, 1], params[idx, 2] = Ft[:, 0, 0] - 1.0, Ft[:, 0, 1]
        params[idx, iv + 1], params[idx, iv + 2] = Ft[:, 1, 0], Ft[:, 1, 1] - 1.0
        return TrackResult(points=self.points.copy(), u=u, v=v, zncc=zn, iterations=it,
                           status=st, params=params, sigma_u=su, sigma_v=sv, second_order=second)

    def _reacquire(self, converged: np.ndarray, image: np.ndarray, k: int = 4) -> np.ndarray:
        """The points that are not in the new reference, found again in ``image`` against the
        *first* reference, so that a point lost to glare or a shadow comes back once it
        correlates again instead of being dropped for the rest of the test.

        Each starts from its ``k`` nearest converged neighbours, extrapolated to it with their
        own deformation gradients (``U_n + (F_n - I)(X - X_n)``, inverse-distance weighted);
        its displacement and gradient are then measured, not extrapolated: a point comes back
        only where it converges with the tracker's correlation threshold. Returns the indices
        of the points back (their ``_U`` and ``_F`` set)."""
        lost = np.setdiff1d(np.arange(len(self.points)), converged)
        if len(lost) == 0 or len(converged) < 3:
            return lost[:0]
        X = self.points
        d = np.hypot(*(X[lost][:, None, :] - X[converged][None, :, :]).transpose(2, 0, 1))
        near = np.argsort(d, axis=1)[:, :min(k, len(converged))]
        w = 1.0 / np.maximum(np.take_along_axis(d, near, axis=1), 1e-9)
        n_idx = converged[near]
        grad = self._F[n_idx] - np.eye(2)
        guess_u = self._U[n_idx] + np.einsum("mkij,mkj->mki", grad, X[lost][:, None, :] - X[n_idx])
        guess_u = (w[..., None] * guess_u).sum(axis=1) / w.sum(axis=1)[:, None]
        guess_g = (w[..., None, None] * grad).sum(axis=1) / w.sum(axis=1)[:, None, None]
        iv = _index_v(self.npar)
        params = np.zeros((len(lost), self.npar))
        params[:, 0], params[:, iv] = guess_u[:, 0], guess_u[:, 1]
        params[:, 1], params[:, 2] = guess_g[:, 0, 0], guess_g[:, 0, 1]
        params[:, iv + 1], params[:, iv + 2] = guess_g[:, 1, 0], guess_g[:, 1, 1]
        opts: dict[str, Any] = {**self._opts, "patch_mode": True}
        r = SubsetTracker(self._first, X[lost], **opts).track(image, guess=params, reseed=False)
        back = r.status == PointStatus.CONVERGED
        self._U[lost[back]] = np.c_[r.u[back], r.v[back]]
        self._F[lost[back]] = np.eye(2) + _grad_from_params(r.params[back], self.npar)
        return lost[back]

    def _maybe_update(self, image: np.ndarray, r: TrackResult) -> None:
        ok = r.status == PointStatus.CONVERGED
        if not ok.any():
            return
        g = _grad_from_params(r.params[ok], self.npar)
        since = float(np.median(np.abs(g).reshape(len(g), 4).max(axis=1)))
        if np.median(r.zncc[ok]) >= self.update_zncc and since <= self.update_strain:
            return
        idx = self._idx[ok]
        Finc = np.eye(2) + g
        self._U[idx] += np.c_[r.u[ok], r.v[ok]]
        self._F[idx] = Finc @ self._F[idx]
        idx = np.sort(np.concatenate([idx, self._reacquire(idx, image)]))
        self._alive[:] = False
        self._alive[idx] = True
        self._idx = idx
        pos = self.points[idx] + self._U[idx]
        fresh: dict[str, Any] = {**self._opts, "mask": None}
        self._tracker = SubsetTracker(image, pos, **fresh)
        self._ref_image = np.asarray(image)
        self._last = self._before = None
        self.reference_index = self.frames_seen
        self.updates.append(self.frames_seen)
