"""Sequences: incremental reference to large strain, feature-based guesses for rotations."""
from __future__ import annotations

import numpy as np
import pytest

from dic_core import synthetic as S
from dic_core.roi import grid_points
from dic_core.seeds import GuessStatus, feature_guess, zncc_seed
from dic_core.sequence import SequenceTracker
from dic_core.tracking import PointStatus

from dicdata import CENTRE, SHAPE, render


def test_incremental_reference_tracks_a_ramp_to_40_percent():
    pts = grid_points(SHAPE, subset_size=21, step=12, border=0)
    pts = pts[np.abs(pts[:, 0] - CENTRE[0]) <= 50]  # stays in view at 40 %
    ref = render(seed=20)
    seq = SequenceTracker(ref, pts, reference_mode="incremental", subset_size=21,
                          update_strain=0.12)
    for k, e in enumerate(np.linspace(0.05, 0.40, 8)):
        r = seq.track(render(S.UniformStrain(e, centre=CENTRE), seed=21 + k))
    d = S.UniformStrain(0.40, centre=CENTRE)
    ut, vt = d.displacement(*pts.T)
    ok = r.status == PointStatus.CONVERGED
    assert ok.all()
    assert len(seq.updates) >= 2  # the reference really moved on
    assert np.sqrt(np.mean((r.u - ut) ** 2 + (r.v - vt) ** 2)) < 0.02
    # Gradients are composed back to the original reference (Lagrangian).
    assert np.median(r.gradients[:, 0, 0]) == pytest.approx(0.40, abs=2e-3)
    assert np.median(r.gradients[:, 1, 1]) == pytest.approx(-0.12, abs=2e-3)


@pytest.mark.parametrize("degrees", [30, 180])
def test_large_rotations_are_found_by_features(degrees):
    d = S.Rotation(degrees, centre=CENTRE)
    pts = grid_points(SHAPE, subset_size=31, step=15, border=0)
    pts = pts[np.hypot(pts[:, 0] - CENTRE[0], pts[:, 1] - CENTRE[1]) < 70]
    r = SequenceTracker(render(seed=30), pts, subset_size=31).track(render(d, seed=31))
    ut, vt = d.displacement(*pts.T)
    assert np.all(r.status == PointStatus.CONVERGED)
    assert np.sqrt(np.mean((r.u - ut) ** 2 + (r.v - vt) ** 2)) < 0.01


def test_feature_guess_recovers_the_affine_map():
    d = S.Rotation(90, centre=CENTRE)
    pts = np.array([[CENTRE[0] + 30, CENTRE[1]]])
    g = feature_guess(render(seed=40), render(d, seed=41), pts)
    assert g.status == GuessStatus.OK and g.n_inliers >= 20
    assert np.allclose(g.matrix[:, :2], [[0, 1], [-1, 0]], atol=0.01)
    ut, vt = d.displacement(*pts.T)
    # A guess: IC-GN takes it from within a pixel or two.
    assert abs(g.params[0, 0] - ut[0]) < 1.0 and abs(g.params[0, 3] - vt[0]) < 1.0


def test_feature_guess_without_texture_says_so():
    flat = np.full(SHAPE, 128, dtype=np.uint8)
    g = feature_guess(flat, flat, np.array([[50.0, 50.0]]))
    assert g.status == GuessStatus.TOO_FEW_MATCHES


def test_zncc_seed_finds_an_integer_shift():
    u, v, c = zncc_seed(render(seed=50), render(S.Translation(13.0, -7.0), seed=51),
                        (120, 100), subset_size=31, search_radius=20)
    assert (u, v) == (13.0, -7.0) and c > 0.9


def test_points_lost_at_a_reference_update_come_back_when_they_correlate_again():
    """Glare over part of the specimen in frames 2-3, while the incremental reference moves on
    at every frame: the points under it fail, and once the glare is gone they are found again
    against the first reference, on the true displacement (before, they were dropped for the
    rest of the test)."""
    pts = grid_points(SHAPE, subset_size=21, step=12, border=0)
    pts = pts[np.abs(pts[:, 0] - CENTRE[0]) <= 60]
    seq = SequenceTracker(render(seed=60), pts, reference_mode="incremental", subset_size=21,
                          update_strain=0.004)  # a new reference at every frame
    glare = (slice(60, 110), slice(70, 130))
    # the points whose whole 21 px subset the glare covers
    under = (pts[:, 1] >= 70) & (pts[:, 1] <= 100) & (pts[:, 0] >= 80) & (pts[:, 0] <= 120)
    assert under.sum() >= 6
    strains = np.linspace(0.005, 0.04, 7)
    for k, e in enumerate(strains):
        img = render(S.UniformStrain(e, centre=CENTRE), seed=61 + k)
        if k in (2, 3):
            img = img.copy()
            img[glare] = 250
        r = seq.track(img)
        if k == 3:
            assert not (r.status[under] == PointStatus.CONVERGED).any()
    assert len(seq.updates) >= 6
    ut, vt = S.UniformStrain(strains[-1], centre=CENTRE).displacement(*pts.T)
    err = np.hypot(r.u - ut, r.v - vt)
    assert (r.status[under] == PointStatus.CONVERGED).all()
    assert err[under].max() < 0.03, err[under]


def test_big_frames_find_their_keypoints_averaged_down_and_scaled_back():
    """The same 30 degree rotation, keypoints found on the frame averaged down by 3: the guess
    lands within a pixel or two of the truth in full-frame pixels (IC-GN takes it from there)."""
    from dic_core.seeds import feature_scale

    pts = grid_points(SHAPE, subset_size=31, step=15, border=0)
    pts = pts[np.hypot(pts[:, 0] - CENTRE[0], pts[:, 1] - CENTRE[1]) < 70]
    # the smallest whole factor that brings the frame under the limit
    assert feature_scale((200, 240), max_pixels=6000) == 3  # 48000 / 9 = 5333 <= 6000 < 12000
    assert feature_scale((200, 240), max_pixels=5333) == 4  # 5333.3 > 5333: 3 is not enough
    assert feature_scale((3456, 5184)) == 3 and feature_scale((800, 1280)) == 1
    big = S.make_speckle(3 * SHAPE[1], 3 * SHAPE[0], seed=7, mean_radius=4.5)
    ref3 = S.render(big, (3 * SHAPE[0], 3 * SHAPE[1]), noise_sigma=1.0, rng=np.random.default_rng(1))
    d3 = S.Rotation(30, centre=(1.5 * SHAPE[1], 1.5 * SHAPE[0]))
    cur3 = S.render(big, (3 * SHAPE[0], 3 * SHAPE[1]), d3, noise_sigma=1.0, rng=np.random.default_rng(2))
    pts3 = 3 * pts + 1
    assert feature_scale(ref3.shape, max_pixels=ref3.size // 8) == 3
    g = feature_guess(ref3, cur3, pts3, max_pixels=ref3.size // 8)
    assert g.status == GuessStatus.OK
    ut3, vt3 = d3.displacement(*pts3.T)
    assert np.hypot(g.params[:, 0] - ut3, g.params[:, 3] - vt3).max() < 2.0
