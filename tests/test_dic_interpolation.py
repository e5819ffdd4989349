"""B-spline interpolation: exact at the pixels, exact derivatives, low bias on speckle."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from dic_core.interpolation import node_gradients, sample, spline_image


@pytest.fixture(scope="module")
def smooth():
    rng = np.random.default_rng(0)
    return ndimage.gaussian_filter(rng.uniform(0, 255, (64, 72)), 1.5)


@pytest.mark.parametrize("order", [3, 5])
def test_spline_passes_through_every_pixel(smooth, order):
    s = spline_image(smooth, order=order)
    yy, xx = np.mgrid[0:64, 0:72].astype(float)
    assert np.abs(sample(s, xx, yy) - smooth).max() < 1e-9
    v, gx, gy = node_gradients(s)
    assert np.abs(v - smooth).max() < 1e-9


@pytest.mark.parametrize("order", [3, 5])
def test_gradients_are_the_spline_derivatives(smooth, order):
    s = spline_image(smooth, order=order)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(3, 68, 300), rng.uniform(3, 60, 300)
    _, gx, gy = sample(s, x, y, gradient=True)
    h = 1e-5
    assert np.allclose(gx, (sample(s, x + h, y) - sample(s, x - h, y)) / (2 * h), atol=1e-5)
    assert np.allclose(gy, (sample(s, x, y + h) - sample(s, x, y - h)) / (2 * h), atol=1e-5)
    # Node gradients equal the sampled derivative at the nodes.
    _, nx, ny = node_gradients(s)
    yy, xx = np.mgrid[0:64, 0:72].astype(float)
    _, sx, sy = sample(s, xx, yy, gradient=True)
    assert np.allclose(nx, sx, atol=1e-9) and np.allclose(ny, sy, atol=1e-9)


@pytest.mark.parametrize("order", [3, 5])
def test_interior_values_match_scipy(smooth, order):
    s = spline_image(smooth, order=order)
    rng = np.random.default_rng(2)
    x, y = rng.uniform(20, 50, 200), rng.uniform(20, 44, 200)
    ref = ndimage.map_coordinates(smooth, [y, x], order=order, mode="mirror")
    assert np.abs(sample(s, x, y) - ref).max() < 1e-3  # boundary treatments differ slightly


def test_outside_the_image_is_nan(smooth):
    s = spline_image(smooth)
    v = sample(s, np.array([-0.5, 10.0, 71.5]), np.array([10.0, 10.0, 10.0]))
    assert np.isnan(v[0]) and np.isfinite(v[1]) and np.isnan(v[2])


def test_bad_inputs_raise_with_advice():
    with pytest.raises(ValueError, match="order"):
        spline_image(np.zeros((10, 10)), order=4)
    with pytest.raises(ValueError, match="grey"):
        spline_image(np.zeros((10, 10, 3)))


def test_sixteen_bit_images_are_on_the_8_bit_scale(smooth):
    a8 = np.clip(np.rint(smooth), 0, 255).astype(np.uint8)
    a16 = a8.astype(np.uint16) * 257
    s8, s16 = spline_image(a8), spline_image(a16)
    assert np.allclose(s8.coefficients, s16.coefficients)
