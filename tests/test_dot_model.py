"""Known-answer tests of the model-fitted dot centre (dic_core.dot_model) and its use by
segment_dots: exact centres without noise, the Cramer-Rao-level accuracy with noise, ellipses,
sloping light, blur, a stated uncertainty that matches the scatter, and clear errors."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage
from scipy.special import ndtr

from dic_core.dot_model import FitStatus, conic_through, fit_dot_model
from dic_core.dot_targets import CentreMethod, SegmentationOptions, segment_dots

SHAPE = (200, 260)


def render_ellipses(centres, *, semi_axes=(8.0, 8.0), angle_deg=0.0, ramp=(0.0, 0.0),
                    blur_sigma=0.0, noise=0.0, rng=None, supersample=8, dot=40.0, ground=200.0):
    """Dark ellipses, pixel-area integrated (supersampled), on a ground sloping by ``ramp``
    grey levels per px, optionally blurred, with Gaussian noise, quantised to 8 bits."""
    s = supersample
    h, w = SHAPE
    ys, xs = np.mgrid[0:h * s, 0:w * s]
    X, Y = (xs + 0.5) / s - 0.5, (ys + 0.5) / s - 0.5
    t = np.deg2rad(angle_deg)
    a, b = semi_axes
    cover = np.zeros(X.shape)
    for cx, cy in centres:
        u = (X - cx) * np.cos(t) + (Y - cy) * np.sin(t)
        v = -(X - cx) * np.sin(t) + (Y - cy) * np.cos(t)
        rho = np.hypot(u / a, v / b)
        # signed distance to the edge, to first order, anti-aliased over one sub-sample
        grad = np.hypot(u / a ** 2, v / b ** 2) / np.maximum(rho, 1e-9)
        cover = np.maximum(cover, np.clip(0.5 - (rho - 1) / grad * s, 0.0, 1.0))
    img = (ground + (dot - ground) * cover).reshape(h, s, w, s).mean(axis=(1, 3))
    yy, xx = np.mgrid[0:h, 0:w]
    img = img + ramp[0] * (xx - w / 2) + ramp[1] * (yy - h / 2)
    if blur_sigma:
        img = ndimage.gaussian_filter(img, blur_sigma)
    if noise:
        img = img + rng.normal(0.0, noise, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def grid(rng):
    return np.array([[45 + i * 60 + rng.uniform(0, 1), 45 + j * 55 + rng.uniform(0, 1)]
                     for j in range(3) for i in range(4)])


def centre_errors(method, trials, seed, **render):
    rng = np.random.default_rng(seed)
    errs, sigmas = [], []
    for _ in range(trials):
        c = grid(rng)
        dots = segment_dots(render_ellipses(c, rng=rng, **render),
                            options=SegmentationOptions(centre=method))
        assert len(dots) == len(c), f"{len(dots)} of {len(c)} dots found"
        p = np.array([[d.x_px, d.y_px] for d in dots])
        nearest = np.argmin(np.linalg.norm(p[:, None] - c[None], axis=2), axis=0)
        errs.append(p[nearest] - c)
        sigmas += [dots[i].centre_sigma_px for i in nearest]
    return np.concatenate(errs), np.array(sigmas, dtype=float)


def rms(e):
    return float(np.sqrt(np.mean(e ** 2)))


@pytest.mark.parametrize("render", [dict(semi_axes=(8.0, 8.0)),
                                    dict(semi_axes=(10.0, 6.5), angle_deg=30.0),
                                    dict(semi_axes=(7.0, 7.0), blur_sigma=1.2)])
def test_noiseless_centres_are_exact(render):
    e, _ = centre_errors(CentreMethod.MODEL_FIT, trials=1, seed=0, **render)
    assert rms(e) < 0.0015  # 8-bit quantisation is the only noise left


def test_beats_the_ellipse_fit_and_states_its_own_uncertainty():
    model, sigma = centre_errors(CentreMethod.MODEL_FIT, trials=4, seed=1, noise=2.0)
    ellipse, _ = centre_errors(CentreMethod.ELLIPSE_FIT, trials=4, seed=1, noise=2.0)
    # the same images: bench/targets.py measures 0.0029 vs 0.0040 px per axis at radius 8
    assert rms(model) < 0.0036
    assert rms(model) < 0.85 * rms(ellipse)
    # the standard error from the residual and Jacobian describes the real scatter
    assert 0.75 < rms(model) / np.mean(sigma) < 1.3


def test_sloping_light_does_not_pull_the_centre():
    # 0.3 grey levels per px: a 5 GL shading across each 16 px dot, +-40 GL across the image
    e, _ = centre_errors(CentreMethod.MODEL_FIT, trials=1, seed=2, ramp=(0.3, -0.2))
    assert np.abs(e).max() < 0.004


def test_fitted_ellipse_and_edge_points_are_the_rendered_ones():
    img = render_ellipses([(100.3, 90.6)], semi_axes=(11.0, 7.0), angle_deg=25.0).astype(float)
    win = img[60:122, 70:132]
    fit = fit_dot_model(win, x0=100.0, y0=91.0, radius_px=8.8, background=200.0, contrast=150.0,
                        origin=(70, 60))
    assert fit.status is FitStatus.CONVERGED
    assert (fit.x_px, fit.y_px) == pytest.approx((100.3, 90.6), abs=2e-3)
    a, b, c = fit.conic
    axes = np.sort(np.linalg.eigvalsh([[a, b], [b, c]]) ** -0.5)
    assert axes == pytest.approx([7.0, 11.0], abs=0.02)
    assert fit.contrast == pytest.approx(160.0, abs=1.0)
    assert fit.background == pytest.approx(200.0, abs=0.5)
    edge = fit.edge_points(32)
    t = np.deg2rad(25.0)
    d = edge - [100.3, 90.6]
    u, v = d @ [np.cos(t), np.sin(t)], d @ [-np.sin(t), np.cos(t)]
    assert np.abs((u / 11.0) ** 2 + (v / 7.0) ** 2 - 1).max() < 0.01
    assert conic_through(edge, (fit.x_px, fit.y_px)) == pytest.approx(fit.conic, rel=1e-6)


def test_a_window_without_a_dot_does_not_converge_to_a_centre():
    flat = np.random.default_rng(4).normal(200.0, 2.0, (40, 40))
    fit = fit_dot_model(flat, x0=20.0, y0=20.0, radius_px=6.0, background=200.0, contrast=150.0)
    assert fit.status is not FitStatus.CONVERGED or fit.contrast < 20.0


@pytest.mark.parametrize("kwargs, message", [
    (dict(radius_px=0.0), "radius_px and contrast must be positive"),
    (dict(contrast=-5.0), "invert bright dots"),
    (dict(conic=(0.01, 0.2, 0.01)), "not an ellipse"),
    (dict(supersample=0), "supersample must be >= 1"),
])
def test_bad_arguments_say_what_to_do(kwargs, message):
    args = dict(x0=10.0, y0=10.0, radius_px=5.0, background=200.0, contrast=150.0) | kwargs
    with pytest.raises(ValueError, match=message):
        fit_dot_model(np.zeros((20, 20)), **args)


def _model_and_jacobian(p: np.ndarray, x: np.ndarray, y: np.ndarray, ox: np.ndarray,
                        oy: np.ndarray, w_min: float):
    """The fit's model and its Jacobian at pixels ``x, y``, written again in vectorised numpy:
    an independent check of the compiled per-pixel kernel the fit uses."""
    cx, cy, a, b, c, bg, gx, gy, C, w = p
    w = np.sqrt(w * w + w_min * w_min)
    dxp, dyp = x - cx, y - cy
    dx = dxp[:, None] + ox[None]
    dy = dyp[:, None] + oy[None]
    rho = np.sqrt(np.maximum(a * dx * dx + 2 * b * dx * dy + c * dy * dy, 0.0) + 1e-12)
    det = a * c - b * b
    rm = det ** -0.25  # the ellipse's geometric-mean radius: distance ~ rm (1 - rho)
    z = rm * (1.0 - rho) / w
    cover = ndtr(z)
    model = bg + gx * dxp + gy * dyp - C * cover.mean(axis=1)
    k = -C * np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)  # dI/dz per sub-sample
    om = (1.0 - rho) / w
    kr = k * rm / (w * rho)
    J = np.empty((len(x), 10))
    J[:, 0] = (kr * (a * dx + b * dy)).mean(axis=1) - gx
    J[:, 1] = (kr * (b * dx + c * dy)).mean(axis=1) - gy
    J[:, 2] = (k * (-rm * c / (4 * det) * om) - 0.5 * kr * dx * dx).mean(axis=1)
    J[:, 3] = (k * (rm * b / (2 * det) * om) - kr * dx * dy).mean(axis=1)
    J[:, 4] = (k * (-rm * a / (4 * det) * om) - 0.5 * kr * dy * dy).mean(axis=1)
    J[:, 5] = 1.0
    J[:, 6] = dxp
    J[:, 7] = dyp
    J[:, 8] = -cover.mean(axis=1)
    J[:, 9] = (k * (-z / w)).mean(axis=1) * p[9] / w
    return model, J


def test_compiled_normal_equations_match_the_numpy_model():
    """The fit's kernel against an independent numpy evaluation, and both against finite
    differences of the model."""
    from dic_core.dot_model import _normal_equations, _subpixel_offsets

    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[0:24, 0:24]
    x, y = xx.ravel().astype(float), yy.ravel().astype(float)
    g = rng.normal(120.0, 30.0, x.size)
    p = np.array([11.7, 12.2, 1.1 / 36, 0.002, 0.9 / 36, 198.0, 0.3, -0.2, 150.0, 0.4])
    ox, oy = _subpixel_offsets(4)
    model, J = _model_and_jacobian(p, x, y, ox, oy, 0.25)
    H, grad, cost = _normal_equations(p, x, y, g, len(x), ox, oy, np.zeros(1), 0.25)
    r = g - model
    assert cost == pytest.approx(r @ r, rel=1e-10)
    np.testing.assert_allclose(grad, J.T @ r, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(H, J.T @ J, rtol=1e-8, atol=1e-10)
    for k in range(10):
        h = 1e-6 * max(abs(p[k]), 1e-2)
        up, down = p.copy(), p.copy()
        up[k] += h
        down[k] -= h
        numeric = (_model_and_jacobian(up, x, y, ox, oy, 0.25)[0]
                   - _model_and_jacobian(down, x, y, ox, oy, 0.25)[0]) / (2 * h)
        assert np.abs(numeric - J[:, k]).max() <= 1e-6 * np.abs(numeric).max() + 1e-9
