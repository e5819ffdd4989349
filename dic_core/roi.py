"""Regions of interest and grids of points of interest, in the lab's terms.

A region of interest (ROI) is a union of shapes (rectangles, polygons, circles) minus excluded
shapes (holes, notches). :func:`grid_points` lays points on a regular grid (step) such that each
point's square subset fits the image and its centre lies in the ROI; :func:`roi_mask` gives the
pixel mask that the tracker uses to leave excluded pixels out of subsets.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Rectangle:
    """Axis-aligned rectangle, corners (x0, y0) .. (x1, y1) inclusive, px."""

    x0: float
    y0: float
    x1: float
    y1: float

    def contains(self, x, y):
        return (x >= self.x0) & (x <= self.x1) & (y >= self.y0) & (y <= self.y1)


@dataclass(frozen=True)
class Circle:
    """Disc of ``radius`` about ``(cx, cy)``, px."""

    cx: float
    cy: float
    radius: float

    def contains(self, x, y):
        return (x - self.cx) ** 2 + (y - self.cy) ** 2 <= self.radius ** 2


@dataclass(frozen=True)
class Polygon:
    """Simple polygon with vertices ``[(x, y), ...]`` (even-odd rule), px."""

    vertices: tuple

    def contains(self, x, y):
        v = np.asarray(self.vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
            raise ValueError("a polygon needs at least 3 (x, y) vertices")
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        inside = np.zeros(np.broadcast(x, y).shape, dtype=bool)
        xj, yj = v[-1]
        for xi, yi in v:
            crosses = (yi > y) != (yj > y)
            with np.errstate(divide="ignore", invalid="ignore"):
                xc = (xj - xi) * (y - yi) / (yj - yi) + xi
            inside ^= crosses & (x < xc)
            xj, yj = xi, yi
        return inside


@dataclass(frozen=True)
class RegionOfInterest:
    """Union of ``include`` shapes minus the union of ``exclude`` shapes.

    An empty ``include`` means the whole image.
    """

    include: tuple = field(default_factory=tuple)
    exclude: tuple = field(default_factory=tuple)

    def contains(self, x, y):
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if self.include:
            inside = np.zeros(np.broadcast(x, y).shape, dtype=bool)
            for s in self.include:
                inside |= s.contains(x, y)
        else:
            inside = np.ones(np.broadcast(x, y).shape, dtype=bool)
        for s in self.exclude:
            inside &= ~s.contains(x, y)
        return inside


def roi_mask(roi: RegionOfInterest | None, shape: tuple[int, int], *,
             exclusions_only: bool = True) -> np.ndarray:
    """Boolean pixel mask of an image of ``shape``.

    With ``exclusions_only`` (the default, what subsets need) only excluded shapes are False:
    subsets near the ROI's outer edge may still use the pattern beyond it.
    """
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    if roi is None:
        return np.ones(shape, dtype=bool)
    if exclusions_only:
        return RegionOfInterest(include=(), exclude=roi.exclude).contains(xx, yy)
    return roi.contains(xx, yy)


def grid_points(shape: tuple[int, int], *, subset_size: int = 31, step: int = 10,
                roi: RegionOfInterest | None = None, border: int = 0) -> np.ndarray:
    """Points of interest on a regular grid of ``step`` px inside ``roi``.

    Every point's subset lies inside the image (plus ``border`` px), and its centre in the ROI.

    Returns
    -------
    (N, 2) float64 array of x, y, row by row.
    """
    if step < 1:
        raise ValueError(f"step must be >= 1 px, got {step}")
    if subset_size < 5:
        raise ValueError(f"subset_size must be >= 5 px, got {subset_size}")
    half = int(subset_size) // 2 + int(border)
    rows, cols = shape
    if rows <= 2 * half or cols <= 2 * half:
        raise ValueError(f"image {cols}x{rows} is too small for subset {subset_size}: "
                         "use a smaller subset")
    xs = np.arange(half, cols - half, step, dtype=np.float64)
    ys = np.arange(half, rows - half, step, dtype=np.float64)
    # Centre the grid in the available span so both sides get the same margin.
    xs += np.floor((cols - 1 - half - xs[-1]) / 2)
    ys += np.floor((rows - 1 - half - ys[-1]) / 2)
    X, Y = np.meshgrid(xs, ys)
    pts = np.c_[X.ravel(), Y.ravel()]
    if roi is not None:
        pts = pts[roi.contains(pts[:, 0], pts[:, 1])]
    return pts


def roi_from_dict(spec: dict) -> RegionOfInterest:
    """ROI from a mapping (as read from a YAML file)::

        include:
          - {rectangle: [x0, y0, x1, y1]}
          - {polygon: [[x, y], [x, y], [x, y]]}
        exclude:
          - {circle: [cx, cy, radius]}
    """
    if not isinstance(spec, dict):
        raise ValueError("an ROI must be a mapping with 'include' and/or 'exclude' lists")
    unknown = set(spec) - {"include", "exclude"}
    if unknown:
        raise ValueError(f"unknown ROI keys {sorted(unknown)}; use 'include' and 'exclude'")

    def shape(item):
        if not isinstance(item, dict) or len(item) != 1:
            raise ValueError(f"each ROI shape is one of rectangle/polygon/circle, got {item!r}")
        (kind, val), = item.items()
        if kind == "rectangle":
            x0, y0, x1, y1 = (float(a) for a in val)
            return Rectangle(min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1))
        if kind == "circle":
            cx, cy, r = (float(a) for a in val)
            return Circle(cx, cy, r)
        if kind == "polygon":
            return Polygon(tuple((float(a), float(b)) for a, b in val))
        raise ValueError(f"unknown ROI shape {kind!r}; use rectangle, polygon or circle")

    return RegionOfInterest(include=tuple(shape(s) for s in spec.get("include") or ()),
                            exclude=tuple(shape(s) for s in spec.get("exclude") or ()))
