"""Known-answer tests of dot segmentation, sub-pixel centres and identities across frames."""
from __future__ import annotations

import numpy as np
import pytest

from dic_core.dot_targets import (CentreMethod, Dot, Polarity, SegmentationOptions, TargetStatus,
                                  ThresholdMethod, pair_distances, segment_dots, start_tracks,
                                  threshold_mask, track_dots)
from dic_core.synthetic import pixel_grid
from dic_core.synthetic_targets import render_dots_image

SHAPE = (200, 260)


def grid_centres(rng, spacing=60.0):
    return np.array([[40 + i * spacing + rng.uniform(0, 1), 40 + j * spacing + rng.uniform(0, 1)]
                     for j in range(3) for i in range(4)])


def centre_errors(method, *, radius, noise, trials, seed):
    rng = np.random.default_rng(seed)
    errs = []
    for _ in range(trials):
        c = grid_centres(rng)
        img = render_dots_image(SHAPE, c, radius, noise_sigma=noise, rng=rng)
        dots = segment_dots(img, options=SegmentationOptions(centre=method))
        assert len(dots) == len(c)
        p = np.array([[d.x_px, d.y_px] for d in dots])
        nearest = np.argmin(np.linalg.norm(p[:, None] - c[None], axis=2), axis=0)
        errs.append(p[nearest] - c)
    return np.concatenate(errs)


@pytest.mark.parametrize("method", [CentreMethod.GREY_CENTROID, CentreMethod.ELLIPSE_FIT])
def test_noiseless_centres_are_exact(method):
    e = centre_errors(method, radius=8, noise=0.0, trials=2, seed=0)
    assert np.sqrt(np.mean(e ** 2)) < 0.002


@pytest.mark.parametrize("method, limit", [(CentreMethod.GREY_CENTROID, 0.008),
                                           (CentreMethod.ELLIPSE_FIT, 0.006),
                                           (CentreMethod.BINARY_CENTROID, 0.09)])
def test_centre_accuracy_at_noise_sigma_2(method, limit):
    e = centre_errors(method, radius=8, noise=2.0, trials=4, seed=1)
    rms = np.sqrt(np.mean(e ** 2))  # per axis
    assert rms < limit
    if method is CentreMethod.BINARY_CENTROID:
        assert rms > 0.02  # the thesis's method really is an order of magnitude worse


def test_bright_dots_and_manual_threshold():
    rng = np.random.default_rng(2)
    c = grid_centres(rng)
    img = render_dots_image(SHAPE, c, 7, dot=210.0, ground=50.0, noise_sigma=1.0, rng=rng)
    for opts in (SegmentationOptions(polarity=Polarity.BRIGHT),
                 SegmentationOptions(polarity=Polarity.BRIGHT, threshold=ThresholdMethod.MANUAL,
                                     manual_threshold=130.0)):
        dots = segment_dots(img, options=opts)
        p = np.array([[d.x_px, d.y_px] for d in dots])
        assert len(p) == 12
        assert np.max(np.min(np.linalg.norm(p[:, None] - c[None], axis=2), axis=0)) < 0.05
    with pytest.raises(ValueError, match="manual_threshold"):
        SegmentationOptions(threshold=ThresholdMethod.MANUAL)


def test_adaptive_threshold_under_uneven_light():
    rng = np.random.default_rng(3)
    c = grid_centres(rng)
    img = render_dots_image(SHAPE, c, 7, noise_sigma=1.0, rng=rng).astype(float)
    x, _ = pixel_grid(SHAPE)
    lit = np.clip(img * (0.35 + 0.65 * x / SHAPE[1]), 0, 255).astype(np.uint8)  # dark on the left
    found = segment_dots(lit, options=SegmentationOptions(threshold=ThresholdMethod.ADAPTIVE,
                                                          min_contrast=10))
    assert len(found) == 12


def test_filters_and_hole_filling():
    rng = np.random.default_rng(4)
    img = render_dots_image(SHAPE, [[60.3, 60.7]], 9, noise_sigma=1.0, rng=rng).astype(float)
    yy, xx = np.mgrid[0:SHAPE[0], 0:SHAPE[1]]
    img[(xx - 60) ** 2 + (yy - 60) ** 2 <= 4] = 200  # a specular highlight on the dot
    img[(((xx - 180) / 24.0) ** 2 + ((yy - 60) / 4.0) ** 2) <= 1] = 40  # a scratch: not round
    img[140:142, 40:42] = 40  # a speck: too small
    img[(xx - 180) ** 2 + (yy - 150) ** 2 <= 81] = 185  # a faint smudge: too little contrast
    img = np.clip(img, 0, 255).astype(np.uint8)
    mask = threshold_mask(img)
    assert mask[60, 60]  # the highlight was filled
    dots = segment_dots(img)
    assert len(dots) == 1
    assert abs(dots[0].x_px - 60.3) < 0.1 and abs(dots[0].y_px - 60.7) < 0.1
    assert dots[0].circularity > 0.9


def test_dots_on_a_bright_plate_over_a_dark_background_survive_hole_filling():
    rng = np.random.default_rng(5)
    c = np.array([[80.2, 100.4], [180.6, 99.7]])
    img = render_dots_image(SHAPE, c, 6, noise_sigma=1.0, rng=rng).astype(float)
    img[:50, :] = 70
    img[150:, :] = 70  # dark background above and below a bright plate
    dots = segment_dots(np.clip(img, 0, 255).astype(np.uint8))
    p = np.array([[d.x_px, d.y_px] for d in dots])
    assert p.shape == (2, 2)
    np.testing.assert_allclose(p, c, atol=0.05)


def _dots(points):
    return [Dot(float(x), float(y), 100.0, 1.0, 150.0) for x, y in points]


def test_identities_stable_with_lost_and_recovered_targets():
    start = np.array([[50.0, 50.0], [150.0, 52.0], [250.0, 49.0]])
    velocity = np.array([[0.0, 4.0], [0.0, 6.0], [0.0, 8.0]])  # moving apart: a stretching bar
    state, ref = start_tracks(_dots(start))
    assert [t.status for t in ref] == [TargetStatus.REFERENCE] * 3
    for frame in range(1, 7):
        pos = start + frame * velocity
        # shuffled detection order; target 1 hidden in frames 3 and 4
        seen = [1, 2, 0] if frame not in (3, 4) else [2, 0]
        state, tracked = track_dots(state, _dots(pos[seen]))
        by_id = {t.id: t for t in tracked}
        assert sorted(by_id) == [0, 1, 2]  # never renumbered
        for i in range(3):
            if frame in (3, 4) and i == 1:
                assert by_id[1].status is TargetStatus.LOST
                np.testing.assert_allclose([by_id[1].x_px, by_id[1].y_px], pos[1])  # predicted
            else:
                want = TargetStatus.RECOVERED if (frame == 5 and i == 1) else TargetStatus.TRACKED
                assert by_id[i].status is want
                np.testing.assert_allclose([by_id[i].x_px, by_id[i].y_px], pos[i])


def test_new_target_gets_a_new_id():
    state, _ = start_tracks(_dots([[50, 50], [150, 50]]))
    state, tracked = track_dots(state, _dots([[51, 50], [151, 50], [100, 150]]))
    assert [(t.id, t.status) for t in tracked] == [(0, TargetStatus.TRACKED), (1, TargetStatus.TRACKED),
                                                   (2, TargetStatus.NEW)]


def test_pair_distances_and_strain():
    ref = {0: np.array([0.0, 0.0]), 1: np.array([0.0, 50.0]), 2: np.array([30.0, 0.0])}
    now = {0: np.array([0.0, 0.0]), 1: np.array([0.0, 50.1]), 2: np.array([29.991, 0.0])}
    r = pair_distances(now, ref, [(0, 1), (0, 2), (1, 5)])
    assert r[0].distance_mm == pytest.approx(50.1) and r[0].strain == pytest.approx(0.002)
    assert r[1].strain == pytest.approx(-0.0003)
    assert np.isnan(r[2].distance_mm) and np.isnan(r[2].strain)
