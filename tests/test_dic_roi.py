"""Regions of interest and grids of points, like a real specimen with a hole."""
from __future__ import annotations

import numpy as np
import pytest

from dic_core.roi import (Circle, Polygon, Rectangle, RegionOfInterest, grid_points,
                          roi_from_dict, roi_mask)


def test_grid_in_a_rectangle_minus_a_hole():
    roi = RegionOfInterest(include=(Rectangle(20, 20, 180, 120),), exclude=(Circle(100, 70, 25),))
    pts = grid_points((150, 200), subset_size=21, step=10, roi=roi)
    assert len(pts) > 50
    assert np.all(roi.contains(pts[:, 0], pts[:, 1]))
    assert not np.any(np.hypot(pts[:, 0] - 100, pts[:, 1] - 70) <= 25)
    assert pts[:, 0].min() >= 20 and pts[:, 1].max() <= 120
    # Subsets fit the image.
    full = grid_points((150, 200), subset_size=21, step=10)
    assert full[:, 0].min() >= 10 and full[:, 0].max() <= 189


def test_polygon_contains():
    tri = Polygon(((0, 0), (100, 0), (0, 100)))
    assert list(tri.contains(np.array([10, 60, 90]), np.array([10, 60, 5]))) == [True, False, True]


def test_mask_excludes_only_the_holes():
    roi = RegionOfInterest(include=(Rectangle(0, 0, 50, 50),), exclude=(Circle(60, 60, 5),))
    m = roi_mask(roi, (100, 100))
    assert m[60, 60] == False and m[90, 90] == True  # noqa: E712
    assert roi_mask(roi, (100, 100), exclusions_only=False)[90, 90] == False  # noqa: E712


def test_roi_from_yaml_mapping():
    roi = roi_from_dict({"include": [{"rectangle": [10, 10, 90, 60]},
                                     {"polygon": [[100, 0], [150, 0], [150, 50]]}],
                         "exclude": [{"circle": [50, 35, 10]}]})
    assert roi.contains(20, 20) and roi.contains(140, 10) and not roi.contains(50, 35)
    with pytest.raises(ValueError, match="rectangle, polygon or circle"):
        roi_from_dict({"include": [{"ellipse": [1, 2, 3]}]})
    with pytest.raises(ValueError, match="unknown ROI keys"):
        roi_from_dict({"inclde": []})
