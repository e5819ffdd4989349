"""Patches of a frame shared by neighbouring subsets, and the part of a crop that is kept.

A few subsets on a large frame (an extensometer's gauge marks) need splines and pre-filtered
pixels only around themselves: :func:`group_patches` groups neighbouring subsets into one patch
when that costs no more than theirs apart, and :func:`kept_part` says which part of a crop, clear
of its edges by the filters' margin, is exact.
"""
from __future__ import annotations

import numpy as np

__all__ = ["MAX_SHARED_PATCH", "group_patches", "kept_part", "point_crops"]


def kept_part(crop: tuple[int, int, int, int], shape: tuple[int, int], margin: int):
    """For a crop (x0, y0, x1, y1 inclusive) of a frame of ``shape``: the slices of the crop's
    part clear of its edges by ``margin`` (except where they are the frame's edges, which the
    crop shares), in the crop and in the frame."""
    x0, y0, x1, y1 = crop
    rows, cols = shape
    ix0, iy0 = (0 if x0 == 0 else margin), (0 if y0 == 0 else margin)
    ix1 = x1 - x0 + 1 - (0 if x1 == cols - 1 else margin)
    iy1 = y1 - y0 + 1 - (0 if y1 == rows - 1 else margin)
    return ((slice(iy0, iy1), slice(ix0, ix1)),
            (slice(y0 + iy0, y0 + iy1), slice(x0 + ix0, x0 + ix1)))


#: The largest side (px) of a patch shared by neighbouring subsets: beyond, they get their own.
MAX_SHARED_PATCH = 400


def group_patches(x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray, *,
                   max_side: int) -> tuple[np.ndarray, np.ndarray]:
    """Points (their patch extents, inclusive px) grouped in order: a point joins the group
    before it when the union's area is at most the two areas apart (it costs no more to
    prefilter once) and its sides stay within ``max_side``. Returns each point's group and
    the groups' extents (K, 4: x0, y0, x1, y1)."""
    group = np.zeros(len(x0), dtype=np.int64)
    spans: list[list[int]] = []
    for n in range(len(x0)):
        if spans:
            gx0, gy0, gx1, gy1 = spans[-1]
            ux0, uy0 = min(gx0, x0[n]), min(gy0, y0[n])
            ux1, uy1 = max(gx1, x1[n]), max(gy1, y1[n])
            union = (ux1 - ux0 + 1) * (uy1 - uy0 + 1)
            apart = ((gx1 - gx0 + 1) * (gy1 - gy0 + 1)
                     + (x1[n] - x0[n] + 1) * (y1[n] - y0[n] + 1))
            if union <= apart and max(ux1 - ux0, uy1 - uy0) < max_side:
                spans[-1] = [int(ux0), int(uy0), int(ux1), int(uy1)]
                group[n] = len(spans) - 1
                continue
        spans.append([int(x0[n]), int(y0[n]), int(x1[n]), int(y1[n])])
        group[n] = len(spans) - 1
    return group, np.array(spans, dtype=np.int64)


def point_crops(x: np.ndarray, y: np.ndarray, reach: int, shape: tuple[int, int], *,
                min_side: int = 1) -> list[tuple[int, int, int, int]]:
    """The crops of a frame of ``shape`` (rows, cols) that cover the square of half-side
    ``reach`` around each point (``x``, ``y``: integer px), neighbours sharing one
    (:func:`group_patches`): (x0, y0, x1, y1) inclusive, clipped to the frame; crops whose side
    is under ``min_side`` px there (off the frame) are left out."""
    rows, cols = shape
    _, spans = group_patches(x - reach, y - reach, x + reach, y + reach, max_side=MAX_SHARED_PATCH)
    out = []
    for gx0, gy0, gx1, gy1 in spans:
        box = (max(int(gx0), 0), max(int(gy0), 0), min(int(gx1), cols - 1), min(int(gy1), rows - 1))
        if box[2] - box[0] + 1 >= min_side and box[3] - box[1] + 1 >= min_side:
            out.append(box)
    return out
