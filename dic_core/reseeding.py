"""Initial guesses inside :class:`.tracking.SubsetTracker`: seeds, propagation, prediction, search.

- **Cold start** (no point has a previous solution, e.g. the first image of a pair): a few seed
  points spread over the grid get an integer-pixel guess by exhaustive ZNCC search
  (:func:`choose_seeds`, :func:`zncc_search`), are registered, and every other point starts from
  its converged neighbour's solution (:func:`propagate`). A neighbour's solution shifted to the
  point is within a few thousandths of a pixel of the answer on a smooth field, so IC-GN needs
  about two iterations where a start from zero needs five.
- **Re-seeding** of points that failed in a frame: the same propagation from converged
  neighbours, then the ZNCC search around the neighbours' prediction (:func:`predict`).

Propagation runs in waves (every failed point next to a point that converged in the previous wave
starts from its best-correlated converged neighbour), which keeps the work parallel while
honouring the order of correlation quality locally, as reliability-guided DIC does [1].

References
----------
.. [1] Pan, B. "Reliability-guided digital image correlation for image deformation measurement."
       Appl. Opt. 48 (2009) 1535-1542.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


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


def neighbour_table(points: np.ndarray, tree: cKDTree | None, k: int = 9) -> np.ndarray:
    """(N, k - 1) indices of each point's nearest neighbours (empty when there are too few)."""
    n = len(points)
    k = min(k, n)
    if k < 2 or tree is None:
        return np.full((n, 0), -1)
    _, nb = tree.query(points, k=k)
    return np.asarray(nb).reshape(n, k)[:, 1:]


def choose_seeds(points: np.ndarray, candidates: np.ndarray, n_seeds: int) -> np.ndarray:
    """About ``n_seeds`` of the ``candidates`` (indices into ``points``) spread over their extent.

    The candidates nearest the nodes of a regular lattice over the candidates' bounding box;
    every candidate when there are no more than ``n_seeds``.
    """
    candidates = np.asarray(candidates, dtype=np.int64)
    if len(candidates) <= n_seeds:
        return candidates
    pc = points[candidates]
    lo, hi = pc.min(axis=0), pc.max(axis=0)
    side = max(1, int(round(np.sqrt(n_seeds))))
    fx = (np.arange(side) + 0.5) / side
    gx, gy = np.meshgrid(lo[0] + fx * (hi[0] - lo[0]), lo[1] + fx * (hi[1] - lo[1]))
    _, nearest = cKDTree(pc).query(np.c_[gx.ravel(), gy.ravel()])
    return np.unique(candidates[np.asarray(nearest)])


def propagate(attempt, is_good, good, usable, p, zn, nb, points, npar) -> np.ndarray:
    """Reliability-guided propagation in waves from the ``good`` points; returns the new good.

    ``attempt(active)`` registers the active points from ``p`` (updated in place) and
    ``is_good()`` returns which points are now good. Every failed usable point next to a point
    that became good in the previous wave starts from its best-correlated good neighbour's
    solution (shifted to its position); the waves run until no point is added.
    """
    if nb.shape[1] == 0:
        return good
    frontier = good.copy()
    while True:
        bad = usable & ~good
        if not bad.any() or not frontier.any():
            return good
        cand_idx = np.flatnonzero(bad)
        nbs = nb[cand_idx]
        has = frontier[nbs].any(axis=1)
        cand_idx, nbs = cand_idx[has], nbs[has]
        if cand_idx.size == 0:
            return good
        # Best good neighbour by ZNCC (only good neighbours count).
        score = np.where(good[nbs], np.nan_to_num(zn[nbs], nan=-2.0), -2.0)
        best = nbs[np.arange(len(nbs)), np.argmax(score, axis=1)]
        p[cand_idx] = shift_params(p[best], points[cand_idx] - points[best], npar)
        active = np.zeros(len(good), dtype=bool)
        active[cand_idx] = True
        attempt(active)
        new_good = is_good()
        frontier = new_good & ~good
        good = new_good


def predict(idx: np.ndarray, good: np.ndarray, p: np.ndarray, points: np.ndarray,
            npar: int) -> np.ndarray:
    """Initial parameters for points ``idx`` from the nearest good neighbours (their median)."""
    gidx = np.flatnonzero(good)
    tree = cKDTree(points[gidx])
    k = min(6, len(gidx))
    _, nb = tree.query(points[idx], k=k)
    nb = np.atleast_2d(nb).reshape(len(idx), k)
    out = np.empty((len(idx), npar))
    for r, i in enumerate(idx):
        cand = gidx[nb[r]]
        # Median of the neighbours' predictions resists one wrong neighbour.
        preds = shift_params(p[cand], points[i] - points[cand], npar)
        out[r] = np.median(preds, axis=0)
    return out


def subset_outside(points: np.ndarray, p: np.ndarray, half: int, shape: tuple[int, ...]) -> np.ndarray:
    """Whether each point's subset, displaced by the parameters ``p`` (its centre moved by
    ``u, v`` and its corners by the gradients), reaches outside an image of ``shape``."""
    npar = p.shape[1]
    iv = _index_v(npar)
    rows, cols = shape[:2]
    corners = np.array([[-half, -half], [half, -half], [-half, half], [half, half]], float)
    u = np.nan_to_num(p[:, 0:1]) + (np.nan_to_num(p[:, 1:2]) * corners[None, :, 0]
                                    + np.nan_to_num(p[:, 2:3]) * corners[None, :, 1])
    v = np.nan_to_num(p[:, iv:iv + 1]) + (np.nan_to_num(p[:, iv + 1:iv + 2]) * corners[None, :, 0]
                                          + np.nan_to_num(p[:, iv + 2:iv + 3]) * corners[None, :, 1])
    xs = points[:, 0:1] + corners[None, :, 0] + u
    ys = points[:, 1:2] + corners[None, :, 1] + v
    return (xs.min(1) < 0) | (ys.min(1) < 0) | (xs.max(1) > cols - 1) | (ys.max(1) > rows - 1)


def zncc_search(ref32: np.ndarray, img32: np.ndarray, cx: np.ndarray, cy: np.ndarray, half: int,
                radius: int, idx: np.ndarray, p: np.ndarray, npar: int,
                min_zncc: float = 0.3) -> np.ndarray:
    """Integer-pixel ZNCC search around each point's prediction in ``p``; returns found.

    The subset of point k (centre ``cx[k], cy[k]`` in the float32 reference ``ref32``) is
    matched (OpenCV ``TM_CCOEFF_NORMED``) in a window of ``radius`` px around its predicted
    position in ``img32``. Found points get the integer displacement in ``p`` and keep the
    predicted displacement gradients (they help strained subsets converge).
    """
    import cv2  # only needed here; keeps the import of the tracker light

    rows, cols = img32.shape
    h, r = half, radius
    iv = _index_v(npar)
    found = np.zeros(len(idx), dtype=bool)
    for m, k in enumerate(idx):
        x0, y0 = int(cx[k]), int(cy[k])
        tpl = ref32[y0 - h:y0 + h + 1, x0 - h:x0 + h + 1]
        pu = p[k, 0] if np.isfinite(p[k, 0]) else 0.0
        pv = p[k, iv] if np.isfinite(p[k, iv]) else 0.0
        ex, ey = int(round(x0 + pu)), int(round(y0 + pv))
        wx0, wy0 = max(ex - h - r, 0), max(ey - h - r, 0)
        wx1, wy1 = min(ex + h + r, cols - 1), min(ey + h + r, rows - 1)
        if wx1 - wx0 < 2 * h or wy1 - wy0 < 2 * h or tpl.shape != (2 * h + 1, 2 * h + 1):
            continue
        res = cv2.matchTemplate(img32[wy0:wy1 + 1, wx0:wx1 + 1], tpl, cv2.TM_CCOEFF_NORMED)
        _, best, _, loc = cv2.minMaxLoc(res)
        if not np.isfinite(best) or best < min_zncc:
            continue
        q = np.zeros(npar)
        grad = [1, 2, iv + 1, iv + 2]
        q[grad] = np.nan_to_num(p[k, grad])
        q[0] = wx0 + loc[0] + h - x0
        q[iv] = wy0 + loc[1] + h - y0
        p[k] = q
        found[m] = True
    return found
