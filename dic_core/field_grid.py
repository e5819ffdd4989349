"""The full field's grid chosen from the pattern: subset size for a stated displacement noise,
grid step for a point budget.

The subset is the smallest candidate whose predicted displacement noise, the 90th percentile
over the specimen's patterned subsets of ``sqrt(2) * sigma / sqrt(SSSIG)`` [1]_, is at or below
the target, and that spans at least two speckles (a subset of one speckle matches its
neighbours nearly as well as itself; [2]_ asks three for a cold start, a warm-started field
needs less). The step is the smallest that keeps the grid within the point budget, and at least
a third of the subset (closer points share most of their pixels: they add cost, not
information).

Only patterned subsets count: background and blank grips would otherwise set the percentile
(:data:`~dic_core.roi.MIN_SUBSET_CONTRAST`), and the speckle size is measured on patches inside
the specimen for the same reason.

References
----------
.. [1] Pan, B., Xie, H., Wang, Z., Qian, K., Wang, Z. "Study on subset size selection in digital
       image correlation for speckle patterns." Opt. Express 16 (2008) 7037-7048.
.. [2] Reu, P. "All about speckles: speckle size measurement." Exp. Tech. 38 (2014) 1-2.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .field import field_points
from .interpolation import as_float_image, node_gradients, spline_image
from .pattern_quality import estimate_noise, speckle_size
from .roi import MIN_SUBSET_CONTRAST

#: candidate subset sizes, px
SUBSET_SIZES = (15, 17, 19, 21, 25, 31, 41, 51, 61)
#: the patches the speckle size and the noise are measured on, px (up to ``_PATCHES`` of them)
_PATCH = 64
_PATCHES = 16


@dataclass(frozen=True)
class FieldGrid:
    """The field's grid and how it was chosen.

    Attributes
    ----------
    points : (N, 2) x, y of the grid points, px.
    subset_size, step : int
        Subset side and grid spacing, px.
    predicted_noise : float
        90th percentile of the predicted displacement noise at that subset size, px (NaN when
        the subset size was given, not chosen).
    speckle_size : float
        Speckle size, px (NaN when not measured).
    chosen : str
        How subset and step were chosen, in words (for the run's events).
    """

    points: np.ndarray
    subset_size: int
    step: int
    predicted_noise: float
    speckle_size: float
    chosen: str


def choose_field_grid(reference: np.ndarray, *, region: tuple[float, float, float, float] | None = None,
                      subset_size: int | None = None, step: int | None = None,
                      target_noise: float = 0.02, max_points: int = 10_000,
                      min_contrast: float = MIN_SUBSET_CONTRAST) -> FieldGrid:
    """Choose the field's subset size and step from the reference image (see the module docstring).

    Parameters
    ----------
    reference : ndarray, 2-D
        The reference image.
    region : (x_min, y_min, x_max, y_max), optional
        The specimen region, px (default: the whole image; patternless subsets are left out).
    subset_size, step : int, optional
        Given values are kept; None chooses.
    target_noise : float
        Displacement noise the subset is chosen for, px.
    max_points : int
        The point budget the step is chosen for.
    min_contrast : float
        Least grey-level standard deviation of a patterned subset.

    Returns
    -------
    FieldGrid
        Its ``points`` may be fewer than two: the region holds no pattern (the caller says so).
    """
    if target_noise <= 0:
        raise ValueError(f"target_noise must be > 0 px, got {target_noise}")
    if max_points < 2:
        raise ValueError(f"max_points must be >= 2, got {max_points}")
    img = as_float_image(reference)
    noise, speckle = float("nan"), float("nan")
    words = []
    if subset_size is None:
        subset_size, noise, speckle = _choose_subset(img, region, target_noise, min_contrast)
        words.append(f"subset {subset_size} px for {target_noise:g} px displacement noise "
                     f"(predicted {noise:.3f} px; speckles {speckle:.1f} px)")
    else:
        words.append(f"subset {subset_size} px (configured)")
    if step is None:
        step = max(4, math.ceil(subset_size / 3))
        points = field_points(img, subset_size=subset_size, step=step, region=region,
                              min_contrast=min_contrast)
        while len(points) > max_points:
            # the count falls about as 1/step^2: jump close, then step by one
            step = max(step + 1, int(step * math.sqrt(len(points) / max_points)))
            points = field_points(img, subset_size=subset_size, step=step, region=region,
                                  min_contrast=min_contrast)
        words.append(f"step {step} px for at most {max_points} points")
    else:
        points = field_points(img, subset_size=subset_size, step=step, region=region,
                              min_contrast=min_contrast)
        words.append(f"step {step} px (configured)")
    return FieldGrid(points=points, subset_size=int(subset_size), step=int(step),
                     predicted_noise=noise, speckle_size=speckle, chosen=", ".join(words))


def _choose_subset(img: np.ndarray, region, target_noise: float,
                   min_contrast: float) -> tuple[int, float, float]:
    """(subset size, its predicted noise, speckle size) over the patterned subsets of ``region``."""
    coarse = field_points(img, subset_size=_PATCH + 1, step=_PATCH, region=region,
                          min_contrast=min_contrast)
    if len(coarse) == 0:  # a small specimen: fall back to the smallest candidate's grid
        coarse = field_points(img, subset_size=SUBSET_SIZES[0], step=SUBSET_SIZES[0],
                              region=region, min_contrast=min_contrast)
    if len(coarse) == 0:
        return SUBSET_SIZES[0], float("nan"), float("nan")
    pick = coarse[np.linspace(0, len(coarse) - 1, min(_PATCHES, len(coarse))).astype(int)]
    half = _PATCH // 2
    patches = [img[max(0, int(y) - half):int(y) + half, max(0, int(x) - half):int(x) + half]
               for x, y in pick]
    patches = [p for p in patches if min(p.shape) >= 8]
    sizes = [speckle_size(p) for p in patches]
    speckle = float(np.nanmedian(sizes)) if np.isfinite(sizes).any() else float("nan")
    sigma = float(np.median([estimate_noise(p) for p in patches]))
    # the gradients once; a subset's SSSIG is a box sum of an integral image
    _, gx, gy = node_gradients(spline_image(img))
    ix = _integral(gx * gx)
    iy = _integral(gy * gy)
    chosen = None
    for s in SUBSET_SIZES:
        pts = field_points(img, subset_size=s, step=max(s // 2, 4), region=region,
                           min_contrast=min_contrast)
        if len(pts) == 0:
            continue
        energy = np.maximum(np.minimum(_box(ix, pts, s), _box(iy, pts, s)), 0.0)
        with np.errstate(divide="ignore"):
            predicted = float(np.percentile(math.sqrt(2.0) * sigma / np.sqrt(energy), 90,
                                              method="higher"))
        chosen = (s, predicted)
        if predicted <= target_noise and not (np.isfinite(speckle) and s < 2 * speckle):
            break
    if chosen is None:
        return SUBSET_SIZES[0], float("nan"), speckle
    return chosen[0], chosen[1], speckle


def _integral(a: np.ndarray) -> np.ndarray:
    out = np.zeros((a.shape[0] + 1, a.shape[1] + 1))
    np.cumsum(np.cumsum(a, axis=0), axis=1, out=out[1:, 1:])
    return out


def _box(integral: np.ndarray, points: np.ndarray, size: int) -> np.ndarray:
    """Sums over the ``size`` px squares centred on whole-pixel ``points``."""
    h = size // 2
    x = points[:, 0].astype(int)
    y = points[:, 1].astype(int)
    x0, x1, y0, y1 = x - h, x + h + 1, y - h, y + h + 1
    return integral[y1, x1] - integral[y0, x1] - integral[y1, x0] + integral[y0, x0]
