"""A few subsets on a large frame (an extensometer's gauge marks): the reference is computed only
around the subsets, and the deformed frame's splines once per group of neighbouring subsets; the
results must be those of the whole-frame computation, and the truth."""
from __future__ import annotations

import numpy as np
import pytest
from dicdata import pattern, render

from dic_core import synthetic as S
from dic_core.patches import group_patches
from dic_core.tracking import PointStatus, SubsetTracker

SHAPE = (480, 900)  # large against the points' subsets: the sparse path is taken
CENTRE = ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)


def _marks() -> np.ndarray:
    """Two gauge-mark bands of 5 subsets across the specimen, and a lone point near a corner."""
    band = [(x, y) for x in (200.0, 700.0) for y in np.linspace(200.0, 280.0, 5)]
    return np.array(band + [(30.0, 30.0)])


@pytest.fixture(scope="module")
def images():
    pat = pattern(seed=4, w=SHAPE[1], h=SHAPE[0])
    d = S.UniformStrain(0.002, centre=CENTRE)
    ref = render(seed=1, shape=SHAPE, pat=pat)
    return ref, [render(S.Translation(0.37, -0.21), seed=2, shape=SHAPE, pat=pat),
                 render(d, seed=3, shape=SHAPE, pat=pat)], d


def test_sparse_reference_and_shared_patches_match_the_whole_frame_and_the_truth(images):
    ref, (shifted, stretched), d = images
    pts = _marks()
    for image, truth in ((shifted, (np.full(len(pts), 0.37), np.full(len(pts), -0.21))),
                         (stretched, d.displacement(*pts.T))):
        sparse = SubsetTracker(ref, pts, subset_size=41, shape_function="affine").track(image)
        whole = SubsetTracker(ref, pts, subset_size=41, shape_function="affine",
                              patch_mode=False).track(image)
        assert np.all(sparse.status == PointStatus.CONVERGED)
        assert np.all(whole.status == PointStatus.CONVERGED)
        # the same numbers to far below the noise floor (~0.005 px here) ...
        np.testing.assert_allclose(sparse.u, whole.u, atol=2e-5)
        np.testing.assert_allclose(sparse.v, whole.v, atol=2e-5)
        # ... and the truth to the noise floor
        assert np.max(np.abs(sparse.u - truth[0])) < 0.02
        assert np.max(np.abs(sparse.v - truth[1])) < 0.02


def test_neighbouring_subsets_share_a_patch_and_distant_ones_do_not():
    pts = _marks()
    r = 40
    x, y = pts[:, 0].astype(int), pts[:, 1].astype(int)
    group, spans = group_patches(x - r, y - r, x + r, y + r, max_side=400)
    assert list(group) == [0] * 5 + [1] * 5 + [2]  # a band each, the lone point alone
    assert spans[0].tolist() == [200 - r, 200 - r, 200 + r, 280 + r]
    # a side limit splits a long row
    row = np.arange(0, 1000, 20)
    g, _ = group_patches(row - r, np.zeros_like(row) - r, row + r, np.zeros_like(row) + r,
                          max_side=200)
    assert g.max() > 0 and np.all(np.diff(g) >= 0)
