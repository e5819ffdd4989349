"""Speckle pattern quality: is the paint job good enough, before the test starts?

From one image of the patterned specimen this module measures the speckle size (from the
autocorrelation), the mean intensity gradient (MIG), the image noise, and the sum of squared
subset intensity gradients (SSSIG) of every subset on a grid; from those it predicts the
displacement noise of each subset size, ``sqrt(2) * sigma / sqrt(SSSIG)`` (noise in both images),
and the smallest subset size that reaches a target noise level.

References
----------
.. [1] Pan, B., Xie, H., Wang, Z., Qian, K., Wang, Z. "Study on subset size selection in digital
       image correlation for speckle patterns." Opt. Express 16 (2008) 7037-7048.
.. [2] Pan, B., Lu, Z., Xie, H. "Mean intensity gradient: an effective global parameter for
       quality assessment of the speckle patterns used in DIC." Opt. Lasers Eng. 48 (2010) 469-477.
.. [3] Immerkaer, J. "Fast noise variance estimation." Comput. Vis. Image Underst. 64 (1996)
       300-302.
.. [4] Reu, P. "All about speckles: speckle size measurement." Exp. Tech. 38 (2014) 1-2.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage, signal

from .interpolation import as_float_image, node_gradients, spline_image


@dataclass(frozen=True)
class PatternQuality:
    """Pattern quality figures of one image.

    Attributes
    ----------
    speckle_size : float
        Speckle size, px: full width of the autocorrelation peak at half height (a Gaussian spot
        of standard deviation s gives 3.3 s alone, about 4 s in a dense pattern). Good practice
        asks for speckles of 3-5 px.
    mean_intensity_gradient : float
        Mean |grad I| over the image, grey levels per px (8-bit scale); > 15-20 is good.
    noise_sigma : float
        Image noise std, grey levels (given, or estimated by Immerkaer's method).
    contrast : float
        (p99 - p1) of the intensities, grey levels.
    saturated_fraction : float
        Fraction of pixels at the extreme values of the data type.
    subset_sizes : (K,) int
        Subset sizes evaluated.
    predicted_noise : (K,) float
        90th percentile over the image of the predicted displacement noise per subset size, px.
    min_subset_size : int or None
        Smallest evaluated subset size whose predicted noise is <= the target (None: none).
    target_noise : float
        The target, px.
    """

    speckle_size: float
    mean_intensity_gradient: float
    noise_sigma: float
    contrast: float
    saturated_fraction: float
    subset_sizes: np.ndarray
    predicted_noise: np.ndarray
    min_subset_size: int | None
    target_noise: float


def estimate_noise(image: np.ndarray) -> float:
    """Image noise standard deviation (grey levels), Immerkaer's fast estimator."""
    img = as_float_image(image)
    if min(img.shape) < 3:
        raise ValueError("the image is too small to estimate noise (needs at least 3x3 px)")
    k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], dtype=np.float64)
    r = signal.convolve2d(img, k, mode="valid")
    h, w = img.shape
    return float(np.sqrt(np.pi / 2.0) * np.abs(r).sum() / (6.0 * (w - 2) * (h - 2)))


def speckle_size(image: np.ndarray) -> float:
    """Full width at half maximum (px) of the image's autocorrelation peak, mean of x and y."""
    img = as_float_image(image)
    img = img - img.mean()
    f = np.fft.rfft2(img)
    ac = np.fft.irfft2(np.abs(f) ** 2, s=img.shape)
    ac = np.fft.fftshift(ac)
    ac /= ac.max()
    cy, cx = np.array(ac.shape) // 2
    widths = []
    for prof in (ac[cy, cx:], ac[cy:, cx]):
        below = np.flatnonzero(prof < 0.5)
        if below.size == 0:
            return float("nan")
        i = below[0]
        # Linear interpolation of the half-height crossing.
        x = (i - 1) + (prof[i - 1] - 0.5) / (prof[i - 1] - prof[i])
        widths.append(2.0 * x)
    return float(np.mean(widths))


def subset_gradient_energy(image: np.ndarray, *, subset_size: int, step: int | None = None):
    """Sum of squared x- and y-gradients over each subset on a grid (SSSIG).

    Returns ``(points (N, 2), sssig_x (N,), sssig_y (N,))``.
    """
    img = as_float_image(image)
    _, gx, gy = node_gradients(spline_image(img))
    h = int(subset_size) // 2
    step = step or max(1, h)
    size = 2 * h + 1
    sx = ndimage.uniform_filter(gx * gx, size=size, mode="constant") * size * size
    sy = ndimage.uniform_filter(gy * gy, size=size, mode="constant") * size * size
    ys = np.arange(h, img.shape[0] - h, step)
    xs = np.arange(h, img.shape[1] - h, step)
    if xs.size == 0 or ys.size == 0:
        raise ValueError(f"image {img.shape[1]}x{img.shape[0]} is smaller than subset {size}")
    X, Y = np.meshgrid(xs, ys)
    return (np.c_[X.ravel(), Y.ravel()].astype(float), sx[Y, X].ravel(), sy[Y, X].ravel())


def pattern_quality(image: np.ndarray, *, noise_sigma: float | None = None,
                    target_noise: float = 0.01,
                    subset_sizes=(11, 15, 21, 25, 31, 41, 51, 61, 81, 101)) -> PatternQuality:
    """Assess a speckle pattern (see the module docstring).

    Parameters
    ----------
    image : ndarray
        An image of the patterned specimen (8 or 16 bit, or float on the 8-bit scale).
    noise_sigma : float, optional
        Known image noise, grey levels; estimated from the image when omitted (the estimate
        includes fine pattern texture, so it errs high on very fine speckle).
    target_noise : float
        Displacement noise target, px.
    subset_sizes : sequence of int
        Candidate subset sizes.
    """
    if target_noise <= 0:
        raise ValueError(f"target_noise must be > 0 px, got {target_noise}")
    a = np.asarray(image)
    img = as_float_image(a)
    sigma = estimate_noise(img) if noise_sigma is None else float(noise_sigma)
    _, gx, gy = node_gradients(spline_image(img))
    mig = float(np.mean(np.hypot(gx, gy)))
    p1, p99 = np.percentile(img, [1, 99])
    if a.dtype == np.uint8 or a.dtype == np.uint16:
        info = np.iinfo(a.dtype)
        sat = float(np.mean((a == info.min) | (a == info.max)))
    else:
        sat = 0.0
    sizes = np.array([s for s in subset_sizes if s < min(img.shape)], dtype=int)
    pred_list = []
    for s in sizes:
        _, ex, ey = subset_gradient_energy(img, subset_size=int(s))
        # a blank subset's box sums can come out a rounding error below zero
        e = np.maximum(np.minimum(ex, ey), 0.0)
        with np.errstate(divide="ignore"):
            noise = np.sqrt(2.0) * sigma / np.sqrt(e)
        pred_list.append(float(np.percentile(noise, 90, method="higher")))  # no lerp of inf
    pred = np.array(pred_list)
    meets = np.flatnonzero(pred <= target_noise)
    return PatternQuality(speckle_size=speckle_size(img), mean_intensity_gradient=mig,
                          noise_sigma=sigma, contrast=float(p99 - p1), saturated_fraction=sat,
                          subset_sizes=sizes, predicted_noise=pred,
                          min_subset_size=int(sizes[meets[0]]) if meets.size else None,
                          target_noise=float(target_noise))
