"""SubsetTracker (IC-GN, ZNSSD, B-spline) against exactly known synthetic displacements."""
from __future__ import annotations

import numpy as np
import pytest

from dic_core import synthetic as S
from dic_core.tracking import PointStatus, SubsetTracker

from dicdata import CENTRE, SHAPE, pattern, render, rms, tracking_grid, tracking_reference


@pytest.fixture(scope="module")
def ref():
    return tracking_reference()


@pytest.fixture(scope="module")
def pts():
    return tracking_grid()


@pytest.mark.parametrize("shift", [(0.0, 0.0), (0.25, 0.0), (0.5, 0.5), (0.8, -0.3), (3.4, 2.2)])
def test_subpixel_translation_is_measured_to_the_noise_floor(ref, pts, shift):
    tr = SubsetTracker(ref, pts, subset_size=31)
    r = tr.track(render(S.Translation(*shift), seed=1))
    assert np.all(r.status == PointStatus.CONVERGED)
    eu, ev = r.u - shift[0], r.v - shift[1]
    # Floor for this pattern and noise ~0.004 px; the mean over ~150 overlapping subsets is
    # good to ~0.001 px (3 sigma below); bench/accuracy.py measures the bias to 0.0001 px.
    assert rms(np.r_[eu, ev]) < 0.006
    assert abs(eu.mean()) < 0.003 and abs(ev.mean()) < 0.003
    assert np.all(r.zncc > 0.99)
    # The uncertainty estimate is of the right size.
    assert 0.5 < np.median(r.sigma_u) / rms(eu) < 2.0


def test_quintic_spline_has_less_interpolation_bias_than_cubic(pts):
    """Noise-free images: what is left is the interpolation bias (largest near 0.25 px)."""
    ref = render(noise=0, bit_depth=None)
    img = render(S.Translation(0.25, 0.0), noise=0, bit_depth=None)
    bias = {}
    for order in (3, 5):
        r = SubsetTracker(ref, pts, spline_order=order, tolerance=1e-6).track(img)
        bias[order] = float(np.mean(r.u - 0.25))
    assert abs(bias[5]) < 0.0003
    assert abs(bias[3]) > 2 * abs(bias[5])


def test_uniform_strain_gives_the_displacement_gradients(ref, pts):
    d = S.UniformStrain(0.05, centre=CENTRE)
    keep = np.abs(pts[:, 0] - CENTRE[0]) < 70
    tr = SubsetTracker(ref, pts[keep], subset_size=31)
    r = tr.track(render(d, seed=2))
    assert np.all(r.status == PointStatus.CONVERGED)
    ut, vt = d.displacement(*pts[keep].T)
    assert rms(np.r_[r.u - ut, r.v - vt]) < 0.008
    g = r.gradients
    assert np.median(g[:, 0, 0]) == pytest.approx(0.05, abs=2e-4)
    assert np.median(g[:, 1, 1]) == pytest.approx(-0.015, abs=2e-4)
    assert np.abs(np.median(g[:, 0, 1])) < 2e-4


def test_quadratic_shape_function_follows_a_necking_band(ref):
    d = S.NeckingBand(peak_strain=0.15, width=30.0, centre=CENTRE)
    pts = np.array([[CENTRE[0], CENTRE[1]], [CENTRE[0] + 20, CENTRE[1] - 20]])
    img = render(d, seed=3)
    q = SubsetTracker(ref, pts, subset_size=31, shape_function="quadratic").track(img)
    a = SubsetTracker(ref, pts, subset_size=31, shape_function="affine").track(img)
    ut, vt = d.displacement(*pts.T)
    assert np.all(q.status == PointStatus.CONVERGED)
    err_q = np.hypot(q.u - ut, q.v - vt)
    err_a = np.hypot(a.u - ut, a.v - vt)
    assert err_q.max() < 0.02
    assert err_q[1] < err_a[1]
    assert q.gradients[0, 0, 0] == pytest.approx(d.strain(pts[0, 0]), rel=0.03)


def test_consecutive_frames_start_from_the_previous_solution(ref, pts):
    tr = SubsetTracker(ref, pts, subset_size=31)
    tr.track(render(S.Translation(2.3, 1.1), seed=4))
    img = render(S.Translation(2.35, 1.12), seed=5)
    second = tr.track(img)
    assert np.all(second.status == PointStatus.CONVERGED)
    # A start 0.05 px off converges in about two iterations; a start from zero needs more.
    zero = SubsetTracker(ref, pts, subset_size=31).track(img, guess=np.zeros_like(second.params))
    assert second.iterations.mean() <= 2.5
    assert second.iterations.mean() < zero.iterations.mean()
    assert rms(second.u - 2.35) < 0.006


def test_a_jump_is_re_seeded_by_propagation_and_search(ref, pts):
    tr = SubsetTracker(ref, pts, subset_size=31, search_radius=20)
    tr.track(render(S.Translation(0.2, 0.1), seed=6))
    r = tr.track(render(S.Translation(9.6, -7.3), seed=7))
    ok = r.status == PointStatus.CONVERGED
    # Points whose subsets left the image are LOST; every other point is found again.
    inside = (pts[:, 0] + 9.6 + 16 < SHAPE[1]) & (pts[:, 1] - 7.3 - 16 > 0)
    assert ok[inside].all()
    assert rms(r.u[ok] - 9.6) < 0.006 and rms(r.v[ok] + 7.3) < 0.006


@pytest.mark.parametrize("shape, shift, seed", [
    ((320, 400), (12.0, -7.0), 5), ((320, 400), (12.0, -7.0), 6), ((320, 400), (12.0, -7.0), 7),
    ((400, 600), (25.0, -17.0), 3), ((400, 600), (25.0, -17.0), 4)])
def test_a_subset_that_left_the_image_is_lost_not_a_false_match(shape, shift, seed):
    """A cold pair shifted right and up: the subsets along the top and right edges left the
    image. Searched for elsewhere (one row out), or started from zero where no converged
    neighbour reached them (a band of rows out), IC-GN (free to shear) lifted false matches
    from ZNCC 0.6 to 0.97 and reported them converged 20-35 px wrong (5 of 9,204 points of a
    1200 x 800 pair, 8 of 177,835 of an 18 Mpx one); they are LOST, and every converged point
    is right."""
    half = 10
    pat = S.make_speckle(shape[1], shape[0], seed=seed, mean_radius=2.5)
    ref = render(shape=shape, pat=pat, seed=1)
    cur = render(S.Translation(*shift), shape=shape, pat=pat, seed=2)
    gy, gx = np.mgrid[14:shape[0] - 10:10, 14:shape[1] - 10:10]
    pts = np.c_[gx.ravel(), gy.ravel()].astype(float)
    r = SubsetTracker(ref, pts, subset_size=2 * half + 1).track(cur)
    ok = r.status == PointStatus.CONVERGED
    err = np.hypot(r.u - shift[0], r.v - shift[1])
    assert err[ok].max() < 0.2
    left = (pts[:, 0] + shift[0] + half > shape[1] - 1) | (pts[:, 1] + shift[1] - half < 0)
    assert left.sum() > 30 and not ok[left].any()
    assert ok[~left].mean() > 0.97


def test_bad_frames_never_raise(ref, pts):
    tr = SubsetTracker(ref, pts, subset_size=31)
    black = tr.track(np.zeros(SHAPE, dtype=np.uint8))
    assert not np.any(black.status == PointStatus.CONVERGED)
    noise = tr.track(np.random.default_rng(9).integers(0, 255, SHAPE).astype(np.uint8))
    assert np.mean(noise.status == PointStatus.CONVERGED) < 0.05
    nan = tr.track(np.full(SHAPE, np.nan))
    assert not np.any(nan.status == PointStatus.CONVERGED)
    small = tr.track(render(seed=8)[:100, :100])  # a frame of the wrong size
    inside = (pts[:, 0] + 15 <= 98) & (pts[:, 1] + 15 <= 98)  # 1 px clear of the edge
    outside = (pts[:, 0] + 15 > 99) | (pts[:, 1] + 15 > 99)
    assert np.all(small.status[inside] == PointStatus.CONVERGED)
    assert not np.any(small.status[outside] == PointStatus.CONVERGED)
    # ... and the tracker recovers on the next good frame.
    good = tr.track(render(S.Translation(0.4, 0.0), seed=10))
    assert np.all(good.status == PointStatus.CONVERGED)
    assert np.isnan(black.u).all()  # failed points report no displacement


def test_points_outside_or_masked_are_flagged(ref):
    mask = np.ones(SHAPE, dtype=bool)
    mask[80:120, 100:140] = False
    pts = np.array([[120.0, 100.0], [5.0, 5.0], [60.0, 60.0], [-50.0, 10.0]])
    r = SubsetTracker(ref, pts, mask=mask).track(render(S.Translation(0.3, 0.3), seed=11))
    assert list(r.status) == [PointStatus.MASKED, PointStatus.LOST, PointStatus.CONVERGED,
                              PointStatus.LOST]


def test_subsets_leave_out_masked_pixels(ref):
    """A subset half over a hole: the masked pixels (here garbage) do not spoil the match."""
    img = render(S.Translation(0.4, 0.2), seed=12).copy()
    mask = np.ones(SHAPE, dtype=bool)
    mask[:, 125:] = False
    img[:, 129:] = 0  # garbage beyond the mask (and beyond the spline support of its edge)
    r = SubsetTracker(ref, np.array([[118.0, 100.0]]), mask=mask).track(img)
    assert r.status[0] == PointStatus.CONVERGED
    assert abs(r.u[0] - 0.4) < 0.02 and abs(r.v[0] - 0.2) < 0.02


def test_sixteen_bit_and_sub_pixel_points(ref):
    pts = np.array([[100.3, 90.7], [140.5, 110.25]])
    img8 = render(S.Translation(0.6, -0.4), seed=13)
    r8 = SubsetTracker(ref, pts).track(img8)
    r16 = SubsetTracker(ref.astype(np.uint16) * 257, pts).track(img8.astype(np.uint16) * 257)
    assert np.allclose(r8.u, r16.u, atol=1e-9) and np.allclose(r8.v, r16.v, atol=1e-9)
    assert np.allclose(r8.u, 0.6, atol=0.02) and np.allclose(r8.v, -0.4, atol=0.02)


def test_patch_mode_equals_whole_frame_mode(ref, pts):
    img = render(S.UniformStrain(0.01, centre=CENTRE), seed=14)
    a = SubsetTracker(ref, pts[:6], patch_mode=True).track(img)
    b = SubsetTracker(ref, pts[:6], patch_mode=False).track(img)
    assert np.all(a.status == PointStatus.CONVERGED)
    assert np.allclose(a.u, b.u, atol=1e-5) and np.allclose(a.v, b.v, atol=1e-5)


def test_reset_reference(ref, pts):
    tr = SubsetTracker(ref, pts[:10])
    new_ref = render(S.Translation(5.0, 0.0), seed=15)
    tr.reset_reference(new_ref)
    r = tr.track(render(S.Translation(5.5, 0.0), seed=16))
    assert np.allclose(r.u, 0.5, atol=0.02)


def test_options_are_checked():
    img = np.zeros((50, 50), dtype=np.uint8)
    with pytest.raises(ValueError, match="shape_function"):
        SubsetTracker(img, np.zeros((1, 2)), shape_function="cubic")
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        SubsetTracker(img, np.zeros(3))
    with pytest.raises(ValueError, match="2-D"):
        SubsetTracker(img, np.array([[25.0, 25.0]])).track(np.zeros((50, 50, 3)))
