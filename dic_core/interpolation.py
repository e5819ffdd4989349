"""B-spline interpolation of images for sub-pixel correlation.

An image is represented by the coefficients of an interpolating B-spline (cubic by default,
quintic as an option): the spline passes through every pixel value and is continuous with its
derivatives, so it can be sampled at any sub-pixel position without the quantised look-up tables
that cap the accuracy of e.g. OpenCV's ``remap`` (1/32 px). The coefficients are computed once per
image with an exact recursive pre-filter (``scipy.ndimage.spline_filter``, mirror boundaries) and
stored with a padding border so that the compiled samplers need no bounds logic.

An optional Gaussian low-pass (``prefilter_sigma``) applied to *both* images before the spline
damps the high frequencies that the spline reproduces worst, which removes most of the remaining
interpolation bias (the S-shaped error against the fractional shift) at a small cost in noise.

References
----------
.. [1] Unser, M. "Splines: a perfect fit for signal and image processing." IEEE Signal Processing
       Magazine 16 (1999) 22-38.
.. [2] Schreier, H. W., Braasch, J. R., Sutton, M. A. "Systematic errors in digital image
       correlation caused by intensity interpolation." Opt. Eng. 39 (2000) 2915-2921.
.. [3] Pan, B. "Bias error reduction of digital image correlation using Gaussian pre-filtering."
       Opt. Lasers Eng. 51 (2013) 1161-1167.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy import ndimage

#: Padding (pixels) around the coefficient array: the quintic sampler reaches 3 px beyond a node.
PAD = 4

#: Supported spline orders.
ORDERS = (3, 5)


@dataclass(frozen=True)
class SplineImage:
    """Interpolating B-spline of an image.

    Attributes
    ----------
    coefficients : ndarray, float64, shape (rows + 2*PAD, cols + 2*PAD)
        Spline coefficients; pixel (r, c) of the image is node (r + PAD, c + PAD).
    order : int
        3 (cubic) or 5 (quintic).
    shape : tuple of int
        Shape (rows, cols) of the image.
    prefilter_sigma : float
        Standard deviation (px) of the Gaussian low-pass applied before the spline (0: none).
    """

    coefficients: np.ndarray
    order: int
    shape: tuple[int, int]
    prefilter_sigma: float = 0.0


def as_float_image(image: np.ndarray) -> np.ndarray:
    """Grey image as float64 on the 8-bit scale (16-bit images are divided by 257)."""
    a = np.asarray(image)
    if a.ndim != 2:
        raise ValueError(f"expected a 2-D grey image, got shape {a.shape}; convert colour images "
                         "to grey first (e.g. cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))")
    if a.dtype == np.uint16:
        return a.astype(np.float64) / 257.0
    if a.dtype == np.uint8:
        return a.astype(np.float64)
    if np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer):
        return a.astype(np.float64)
    raise ValueError(f"unsupported image dtype {a.dtype}; pass uint8, uint16 or float images")


def prepare_image(image: np.ndarray, *, prefilter_sigma: float = 0.0) -> np.ndarray:
    """Float64 image with the optional Gaussian pre-filter applied (used for both images)."""
    img = as_float_image(image)
    if prefilter_sigma < 0:
        raise ValueError(f"prefilter_sigma must be >= 0, got {prefilter_sigma}")
    if prefilter_sigma > 0:
        img = ndimage.gaussian_filter(img, prefilter_sigma, mode="mirror", truncate=4.0)
    return img


def spline_image(image: np.ndarray, *, order: int = 3, prefilter_sigma: float = 0.0) -> SplineImage:
    """Compute the interpolating B-spline coefficients of ``image``.

    Parameters
    ----------
    image : ndarray, 2-D
        uint8, uint16 or float grey image.
    order : {3, 5}
        Spline order: 3 (cubic, default) or 5 (quintic, lower bias on sharp speckles, ~2x slower).
    prefilter_sigma : float
        Gaussian low-pass (px) before the spline; 0 disables it. About 0.5-0.8 px removes most
        interpolation bias on fine speckles.

    Returns
    -------
    SplineImage
    """
    if order not in ORDERS:
        raise ValueError(f"spline order must be one of {ORDERS}, got {order}")
    img = prepare_image(image, prefilter_sigma=prefilter_sigma)
    padded = np.pad(img, PAD, mode="symmetric")
    coef = ndimage.spline_filter(padded, order=order, mode="mirror", output=np.float64)
    return SplineImage(coefficients=np.ascontiguousarray(coef), order=order,
                       shape=(img.shape[0], img.shape[1]), prefilter_sigma=float(prefilter_sigma))


# --- compiled samplers ------------------------------------------------------------------------


@numba.njit(inline="always", cache=True)
def _cubic_weights(t, w):
    s = 1.0 - t
    t2 = t * t
    t3 = t2 * t
    w[0] = s * s * s / 6.0
    w[1] = (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0
    w[2] = (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0
    w[3] = t3 / 6.0


@numba.njit(inline="always", cache=True)
def _cubic_dweights(t, w):
    s = 1.0 - t
    w[0] = -0.5 * s * s
    w[1] = 1.5 * t * t - 2.0 * t
    w[2] = -1.5 * t * t + t + 0.5
    w[3] = 0.5 * t * t


@numba.njit(inline="always", cache=True)
def _quintic_weights(t, w):
    # Explicit piecewise quintic B-spline for the six nodes floor-2 .. floor+3 (distance d = t - k).
    for k in range(6):
        d = abs(t - (k - 2))
        if d < 1.0:
            d2 = d * d
            w[k] = (66.0 - 60.0 * d2 + 30.0 * d2 * d2 - 10.0 * d2 * d2 * d) / 120.0
        elif d < 2.0:
            e = 2.0 - d
            f = 3.0 - d
            w[k] = (f ** 5 - 6.0 * e ** 5) / 120.0
        elif d < 3.0:
            f = 3.0 - d
            w[k] = f ** 5 / 120.0
        else:
            w[k] = 0.0


@numba.njit(inline="always", cache=True)
def _quintic_dweights(t, w):
    for k in range(6):
        x = t - (k - 2)
        d = abs(x)
        sg = 1.0 if x >= 0 else -1.0
        if d < 1.0:
            d2 = d * d
            w[k] = sg * (-120.0 * d + 120.0 * d2 * d - 50.0 * d2 * d2) / 120.0
        elif d < 2.0:
            e = 2.0 - d
            f = 3.0 - d
            w[k] = sg * (-5.0 * f ** 4 + 30.0 * e ** 4) / 120.0
        elif d < 3.0:
            f = 3.0 - d
            w[k] = sg * (-5.0 * f ** 4) / 120.0
        else:
            w[k] = 0.0


@numba.njit(cache=True, inline="always")
def cubic_value(c, x, y):
    """Cubic spline value at image position (x, y) from padded coefficients ``c`` (no checks)."""
    fx = np.floor(x)
    fy = np.floor(y)
    tx = x - fx
    ty = y - fy
    ix = int(fx) + PAD - 1
    iy = int(fy) + PAD - 1
    sx = 1.0 - tx
    tx2 = tx * tx
    tx3 = tx2 * tx
    wx0 = sx * sx * sx
    wx1 = 3.0 * tx3 - 6.0 * tx2 + 4.0
    wx2 = -3.0 * tx3 + 3.0 * tx2 + 3.0 * tx + 1.0
    wx3 = tx3
    sy = 1.0 - ty
    ty2 = ty * ty
    ty3 = ty2 * ty
    wy0 = sy * sy * sy
    wy1 = 3.0 * ty3 - 6.0 * ty2 + 4.0
    wy2 = -3.0 * ty3 + 3.0 * ty2 + 3.0 * ty + 1.0
    wy3 = ty3
    r0 = wx0 * c[iy, ix] + wx1 * c[iy, ix + 1] + wx2 * c[iy, ix + 2] + wx3 * c[iy, ix + 3]
    r1 = (wx0 * c[iy + 1, ix] + wx1 * c[iy + 1, ix + 1] + wx2 * c[iy + 1, ix + 2]
          + wx3 * c[iy + 1, ix + 3])
    r2 = (wx0 * c[iy + 2, ix] + wx1 * c[iy + 2, ix + 1] + wx2 * c[iy + 2, ix + 2]
          + wx3 * c[iy + 2, ix + 3])
    r3 = (wx0 * c[iy + 3, ix] + wx1 * c[iy + 3, ix + 1] + wx2 * c[iy + 3, ix + 2]
          + wx3 * c[iy + 3, ix + 3])
    return (wy0 * r0 + wy1 * r1 + wy2 * r2 + wy3 * r3) / 36.0


@numba.njit(cache=True, inline="always")
def quintic_value(c, x, y):
    """Quintic spline value at image position (x, y) from padded coefficients ``c``."""
    fx = np.floor(x)
    fy = np.floor(y)
    ix = int(fx) + PAD - 2
    iy = int(fy) + PAD - 2
    # Branch-free weights of the six nodes floor-2 .. floor+3 for the fraction t in [0, 1).
    t = x - fx
    s = 1.0 - t
    t2 = t * t
    s2 = s * s
    t5 = t2 * t2 * t
    s5 = s2 * s2 * s
    u = 2.0 - t
    v = 1.0 + t
    u2 = u * u
    v2 = v * v
    wx0 = s5
    wx1 = u2 * u2 * u - 6.0 * s5
    wx2 = 66.0 - 60.0 * t2 + 30.0 * t2 * t2 - 10.0 * t5
    wx3 = 66.0 - 60.0 * s2 + 30.0 * s2 * s2 - 10.0 * s5
    wx4 = v2 * v2 * v - 6.0 * t5
    wx5 = t5
    t = y - fy
    s = 1.0 - t
    t2 = t * t
    s2 = s * s
    t5 = t2 * t2 * t
    s5 = s2 * s2 * s
    u = 2.0 - t
    v = 1.0 + t
    u2 = u * u
    v2 = v * v
    wy0 = s5
    wy1 = u2 * u2 * u - 6.0 * s5
    wy2 = 66.0 - 60.0 * t2 + 30.0 * t2 * t2 - 10.0 * t5
    wy3 = 66.0 - 60.0 * s2 + 30.0 * s2 * s2 - 10.0 * s5
    wy4 = v2 * v2 * v - 6.0 * t5
    wy5 = t5
    r0 = (wx0 * c[iy + 0, ix] + wx1 * c[iy + 0, ix + 1] + wx2 * c[iy + 0, ix + 2]
          + wx3 * c[iy + 0, ix + 3] + wx4 * c[iy + 0, ix + 4] + wx5 * c[iy + 0, ix + 5])
    r1 = (wx0 * c[iy + 1, ix] + wx1 * c[iy + 1, ix + 1] + wx2 * c[iy + 1, ix + 2]
          + wx3 * c[iy + 1, ix + 3] + wx4 * c[iy + 1, ix + 4] + wx5 * c[iy + 1, ix + 5])
    r2 = (wx0 * c[iy + 2, ix] + wx1 * c[iy + 2, ix + 1] + wx2 * c[iy + 2, ix + 2]
          + wx3 * c[iy + 2, ix + 3] + wx4 * c[iy + 2, ix + 4] + wx5 * c[iy + 2, ix + 5])
    r3 = (wx0 * c[iy + 3, ix] + wx1 * c[iy + 3, ix + 1] + wx2 * c[iy + 3, ix + 2]
          + wx3 * c[iy + 3, ix + 3] + wx4 * c[iy + 3, ix + 4] + wx5 * c[iy + 3, ix + 5])
    r4 = (wx0 * c[iy + 4, ix] + wx1 * c[iy + 4, ix + 1] + wx2 * c[iy + 4, ix + 2]
          + wx3 * c[iy + 4, ix + 3] + wx4 * c[iy + 4, ix + 4] + wx5 * c[iy + 4, ix + 5])
    r5 = (wx0 * c[iy + 5, ix] + wx1 * c[iy + 5, ix + 1] + wx2 * c[iy + 5, ix + 2]
          + wx3 * c[iy + 5, ix + 3] + wx4 * c[iy + 5, ix + 4] + wx5 * c[iy + 5, ix + 5])
    acc = wy0 * r0 + wy1 * r1 + wy2 * r2 + wy3 * r3 + wy4 * r4 + wy5 * r5
    return acc / 14400.0


@numba.njit(cache=True)
def spline_value(c, order, x, y):
    """Spline value at (x, y) for ``order`` 3 or 5."""
    if order == 3:
        return cubic_value(c, x, y)
    return quintic_value(c, x, y)


@numba.njit(cache=True)
def _spline_grad(c, order, x, y):
    n = order + 1
    wx = np.empty(n)
    wy = np.empty(n)
    dx = np.empty(n)
    dy = np.empty(n)
    fx = np.floor(x)
    fy = np.floor(y)
    if order == 3:
        _cubic_weights(x - fx, wx)
        _cubic_weights(y - fy, wy)
        _cubic_dweights(x - fx, dx)
        _cubic_dweights(y - fy, dy)
        off = 1
    else:
        _quintic_weights(x - fx, wx)
        _quintic_weights(y - fy, wy)
        _quintic_dweights(x - fx, dx)
        _quintic_dweights(y - fy, dy)
        off = 2
    ix = int(fx) + PAD - off
    iy = int(fy) + PAD - off
    v = 0.0
    gx = 0.0
    gy = 0.0
    for j in range(n):
        r = 0.0
        rd = 0.0
        for i in range(n):
            cc = c[iy + j, ix + i]
            r += wx[i] * cc
            rd += dx[i] * cc
        v += wy[j] * r
        gx += wy[j] * rd
        gy += dy[j] * r
    return v, gx, gy


@numba.njit(parallel=True, cache=True)
def _sample_many(c, order, xs, ys, out_v, out_gx, out_gy, rows, cols):
    for k in numba.prange(xs.size):
        x = xs[k]
        y = ys[k]
        if not (x >= 0.0 and x <= cols - 1 and y >= 0.0 and y <= rows - 1):
            out_v[k] = np.nan
            out_gx[k] = np.nan
            out_gy[k] = np.nan
            continue
        v, gx, gy = _spline_grad(c, order, x, y)
        out_v[k] = v
        out_gx[k] = gx
        out_gy[k] = gy


def sample(spline: SplineImage, x: np.ndarray, y: np.ndarray, *, gradient: bool = False):
    """Sample the spline at positions ``(x, y)`` (image px; NaN outside the image).

    Returns the values, or ``(values, d/dx, d/dy)`` with ``gradient=True``.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError(f"x and y must have one shape, got {x.shape} and {y.shape}")
    v = np.empty(x.size)
    gx = np.empty(x.size)
    gy = np.empty(x.size)
    _sample_many(spline.coefficients, spline.order, x.ravel(), y.ravel(), v, gx, gy,
                 spline.shape[0], spline.shape[1])
    if gradient:
        return v.reshape(x.shape), gx.reshape(x.shape), gy.reshape(x.shape)
    return v.reshape(x.shape)


def node_gradients(spline: SplineImage) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Value and exact spline derivatives at every pixel (node) of the image.

    Used for the reference image: IC-GN needs the reference gradients only at the subset's pixels,
    once per reference.
    """
    c = spline.coefficients
    rows, cols = spline.shape
    if spline.order == 3:
        # At a node the cubic B-spline weights are (1, 4, 1)/6, the derivative's (-1, 0, 1)/2.
        sm = (c[:-2] + 4.0 * c[1:-1] + c[2:]) / 6.0
        df = (c[2:] - c[:-2]) / 2.0
        v = (sm[:, :-2] + 4.0 * sm[:, 1:-1] + sm[:, 2:]) / 6.0
        gx = (sm[:, 2:] - sm[:, :-2]) / 2.0
        gy = (df[:, :-2] + 4.0 * df[:, 1:-1] + df[:, 2:]) / 6.0
        s = slice(PAD - 1, PAD - 1 + rows), slice(PAD - 1, PAD - 1 + cols)
        return (np.ascontiguousarray(v[s]), np.ascontiguousarray(gx[s]),
                np.ascontiguousarray(gy[s]))
    yy, xx = np.mgrid[0:rows, 0:cols].astype(np.float64)
    v, gx, gy = sample(spline, xx, yy, gradient=True)
    return v, gx, gy


# --- row samplers for affine warps ------------------------------------------------------------
# Under an affine warp one subset row maps to equally spaced positions x0 + q*sx, y0 + q*sy.
# Splitting the work into a loop that computes the fractions and weights (no memory gathers, so
# the compiler vectorises it) and a loop that gathers the coefficients is faster than sampling
# point by point. ``buf`` is scratch space of at least (14, n) doubles.


@numba.njit(cache=True, inline="always")
def cubic_row(c, x0, sx, y0, sy, n, out, buf, ibuf):
    """Cubic spline at (x0 + q*sx, y0 + q*sy), q = 0..n-1, into ``out[:n]``."""
    for q in range(n):
        x = x0 + q * sx
        y = y0 + q * sy
        fx = np.floor(x)
        fy = np.floor(y)
        tx = x - fx
        ty = y - fy
        ibuf[0, q] = int(fx) + PAD - 1
        ibuf[1, q] = int(fy) + PAD - 1
        s = 1.0 - tx
        t2 = tx * tx
        t3 = t2 * tx
        buf[0, q] = s * s * s
        buf[1, q] = 3.0 * t3 - 6.0 * t2 + 4.0
        buf[2, q] = -3.0 * t3 + 3.0 * t2 + 3.0 * tx + 1.0
        buf[3, q] = t3
        s = 1.0 - ty
        t2 = ty * ty
        t3 = t2 * ty
        buf[4, q] = s * s * s
        buf[5, q] = 3.0 * t3 - 6.0 * t2 + 4.0
        buf[6, q] = -3.0 * t3 + 3.0 * t2 + 3.0 * ty + 1.0
        buf[7, q] = t3
    for q in range(n):
        ix = ibuf[0, q]
        iy = ibuf[1, q]
        a0 = buf[0, q]
        a1 = buf[1, q]
        a2 = buf[2, q]
        a3 = buf[3, q]
        r0 = a0 * c[iy, ix] + a1 * c[iy, ix + 1] + a2 * c[iy, ix + 2] + a3 * c[iy, ix + 3]
        r1 = (a0 * c[iy + 1, ix] + a1 * c[iy + 1, ix + 1] + a2 * c[iy + 1, ix + 2]
              + a3 * c[iy + 1, ix + 3])
        r2 = (a0 * c[iy + 2, ix] + a1 * c[iy + 2, ix + 1] + a2 * c[iy + 2, ix + 2]
              + a3 * c[iy + 2, ix + 3])
        r3 = (a0 * c[iy + 3, ix] + a1 * c[iy + 3, ix + 1] + a2 * c[iy + 3, ix + 2]
              + a3 * c[iy + 3, ix + 3])
        out[q] = (buf[4, q] * r0 + buf[5, q] * r1 + buf[6, q] * r2 + buf[7, q] * r3) / 36.0


@numba.njit(cache=True, inline="always")
def _quintic_w(t, buf, k0, q):
    s = 1.0 - t
    t2 = t * t
    s2 = s * s
    t5 = t2 * t2 * t
    s5 = s2 * s2 * s
    u = 2.0 - t
    v = 1.0 + t
    u2 = u * u
    v2 = v * v
    buf[k0, q] = s5
    buf[k0 + 1, q] = u2 * u2 * u - 6.0 * s5
    buf[k0 + 2, q] = 66.0 - 60.0 * t2 + 30.0 * t2 * t2 - 10.0 * t5
    buf[k0 + 3, q] = 66.0 - 60.0 * s2 + 30.0 * s2 * s2 - 10.0 * s5
    buf[k0 + 4, q] = v2 * v2 * v - 6.0 * t5
    buf[k0 + 5, q] = t5


@numba.njit(cache=True, inline="always")
def quintic_row(c, x0, sx, y0, sy, n, out, buf, ibuf):
    """Quintic spline at (x0 + q*sx, y0 + q*sy), q = 0..n-1, into ``out[:n]``."""
    for q in range(n):
        x = x0 + q * sx
        y = y0 + q * sy
        fx = np.floor(x)
        fy = np.floor(y)
        ibuf[0, q] = int(fx) + PAD - 2
        ibuf[1, q] = int(fy) + PAD - 2
        _quintic_w(x - fx, buf, 0, q)
        _quintic_w(y - fy, buf, 6, q)
    for q in range(n):
        ix = ibuf[0, q]
        iy = ibuf[1, q]
        a0 = buf[0, q]
        a1 = buf[1, q]
        a2 = buf[2, q]
        a3 = buf[3, q]
        a4 = buf[4, q]
        a5 = buf[5, q]
        acc = 0.0
        for j in range(6):
            r = (a0 * c[iy + j, ix] + a1 * c[iy + j, ix + 1] + a2 * c[iy + j, ix + 2]
                 + a3 * c[iy + j, ix + 3] + a4 * c[iy + j, ix + 4] + a5 * c[iy + j, ix + 5])
            acc += buf[6 + j, q] * r
        out[q] = acc / 14400.0
