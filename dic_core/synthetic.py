"""Analytic speckle patterns and exactly known deformations, for known-answer tests.

A speckle pattern here is a set of Gaussian dark spots on a bright ground. Its intensity is a
closed-form function of the reference (material) coordinates ``(X, Y)``::

    I(X, Y) = lo + (hi - lo) * exp(-sum_k a_k * exp(-|(X, Y) - c_k|^2 / (2 s_k^2)))

which is smooth (no interpolation needed anywhere) and saturates gracefully where spots overlap.
A deformed image is rendered *exactly* by mapping every deformed pixel centre ``(x, y)`` back to
``(X, Y)`` with the deformation's inverse and evaluating ``I`` there, so the only error in a
synthetic image is the sensor noise that is added on purpose. This is the "exact mode" of the
simulated camera; correlation results on such images carry no interpolation bias from the rendering.

Deformations are small frozen classes with ``displacement(X, Y) -> (u, v)`` (Lagrangian, reference
coordinates) and ``inverse(x, y) -> (X, Y)``.

References
----------
.. [1] Reu, P. "All about speckles: speckle size measurement." Exp. Tech. 38 (2014).
.. [2] Bornert, M. et al. "Assessment of digital image correlation measurement errors:
       methodology and results." Exp. Mech. 49 (2009) 353-370.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

#: Spots are evaluated out to this many standard deviations; exp(-18) ~ 1.5e-8 of a spot's depth.
_CUTOFF_SIGMAS = 6.0


@dataclass(frozen=True)
class SpecklePattern:
    """Gaussian spots with centres ``(x, y)``, standard deviations ``sigma`` and depths ``depth``.

    Coordinates are reference-image pixels, (0, 0) the centre of the upper-left pixel.
    """

    x: np.ndarray
    y: np.ndarray
    sigma: np.ndarray
    depth: np.ndarray
    lo: float
    hi: float
    # Spatial hash for fast evaluation: spots sorted by cell, cell_start[c]..cell_start[c+1].
    cell_size: float
    origin: tuple[float, float]
    n_cells: tuple[int, int]
    cell_start: np.ndarray


def make_speckle(
    width: float,
    height: float,
    *,
    mean_radius: float = 2.5,
    radius_spread: float = 0.25,
    coverage: float = 0.35,
    lo: float = 30.0,
    hi: float = 225.0,
    margin: float = 40.0,
    seed: int = 0,
) -> SpecklePattern:
    """Make a random speckle pattern covering ``[-margin, width+margin] x [-margin, height+margin]``.

    Parameters
    ----------
    width, height : float
        Extent of the reference image in pixels.
    mean_radius : float
        Mean spot standard deviation in pixels (a speckle "size" of about 2.4 x this at half depth).
        Good DIC practice asks for speckles of 3-5 px; the default gives about 6 px spots.
    radius_spread : float
        Relative spread (std / mean) of spot sizes.
    coverage : float
        Spots per pixel times the area of a spot's half-depth disc; 0.3-0.4 gives about half
        dark, half bright.
    lo, hi : float
        Grey levels of a fully dark spot and of the bright ground.
    margin : float
        Pattern beyond the image edge, so that material moving into view is patterned too.
    seed : int
        Seed of the random generator; the same seed always gives the same pattern.
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"image extent must be positive, got {width} x {height}")
    if mean_radius < 0.8:
        raise ValueError(
            f"mean_radius={mean_radius} px is below the sampling limit; use 0.8 px or more"
        )
    if not 0 < coverage <= 2:
        raise ValueError(f"coverage must be in (0, 2], got {coverage}")
    rng = np.random.default_rng(seed)
    x0, y0 = -margin, -margin
    w, h = width + 2 * margin, height + 2 * margin
    spot_area = np.pi * (1.18 * mean_radius) ** 2  # half-depth disc of a Gaussian
    n = int(round(coverage * w * h / spot_area))
    x = rng.uniform(x0, x0 + w, n)
    y = rng.uniform(y0, y0 + h, n)
    sigma = np.clip(mean_radius * (1 + radius_spread * rng.standard_normal(n)), 0.6 * mean_radius,
                    1.6 * mean_radius)
    depth = rng.uniform(1.0, 2.0, n)
    cell = _CUTOFF_SIGMAS * float(sigma.max())
    ncx, ncy = int(np.ceil(w / cell)) + 1, int(np.ceil(h / cell)) + 1
    cid = (np.floor((y - y0) / cell).astype(np.int64) * ncx
           + np.floor((x - x0) / cell).astype(np.int64))
    order = np.argsort(cid, kind="stable")
    counts = np.bincount(cid, minlength=ncx * ncy)
    cell_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return SpecklePattern(x=x[order], y=y[order], sigma=sigma[order], depth=depth[order],
                          lo=float(lo), hi=float(hi), cell_size=cell, origin=(x0, y0),
                          n_cells=(ncx, ncy), cell_start=cell_start)


@numba.njit(parallel=True, cache=True, fastmath=False)
def _speckle_kernel(X, Y, sx, sy, ss, sd, cell_start, x0, y0, cell, ncx, ncy, lo, hi, out):
    n = X.size
    cut2 = _CUTOFF_SIGMAS * _CUTOFF_SIGMAS
    for i in numba.prange(n):
        xi = X[i]
        yi = Y[i]
        cx = int(np.floor((xi - x0) / cell))
        cy = int(np.floor((yi - y0) / cell))
        acc = 0.0
        for gy in range(cy - 1, cy + 2):
            if gy < 0 or gy >= ncy:
                continue
            for gx in range(cx - 1, cx + 2):
                if gx < 0 or gx >= ncx:
                    continue
                c = gy * ncx + gx
                for k in range(cell_start[c], cell_start[c + 1]):
                    dx = xi - sx[k]
                    dy = yi - sy[k]
                    r2 = (dx * dx + dy * dy) / (ss[k] * ss[k])
                    if r2 < cut2:
                        acc += sd[k] * np.exp(-0.5 * r2)
        out[i] = lo + (hi - lo) * np.exp(-acc)


def speckle_intensity(pattern: SpecklePattern, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Evaluate the analytic intensity at reference coordinates ``X, Y`` (same shape)."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    Y = np.ascontiguousarray(Y, dtype=np.float64)
    if X.shape != Y.shape:
        raise ValueError(f"X and Y must have one shape, got {X.shape} and {Y.shape}")
    out = np.empty(X.size, dtype=np.float64)
    _speckle_kernel(X.ravel(), Y.ravel(), pattern.x, pattern.y, pattern.sigma, pattern.depth,
                    pattern.cell_start, pattern.origin[0], pattern.origin[1], pattern.cell_size,
                    pattern.n_cells[0], pattern.n_cells[1], pattern.lo, pattern.hi, out)
    return out.reshape(X.shape)


def pixel_grid(shape: tuple[int, int], *, supersample: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Sample positions of an image of ``shape`` (rows, cols), ``supersample**2`` per pixel.

    With ``supersample = s`` the result has shape ``(rows * s, cols * s)``; averaging each s x s
    block integrates the intensity over the pixel's area, as a real sensor does.
    """
    if supersample < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    rows, cols = shape
    off = (np.arange(supersample) + 0.5) / supersample - 0.5
    xs = (np.arange(cols)[:, None] + off[None, :]).ravel()
    ys = (np.arange(rows)[:, None] + off[None, :]).ravel()
    return np.meshgrid(xs, ys)


def block_mean(a: np.ndarray, s: int) -> np.ndarray:
    """Mean over non-overlapping ``s x s`` blocks (the inverse of :func:`pixel_grid` supersampling)."""
    if s == 1:
        return a
    r, c = a.shape[0] // s, a.shape[1] // s
    return a[: r * s, : c * s].reshape(r, s, c, s).mean(axis=(1, 3))


def quantise(intensity: np.ndarray, *, noise_sigma: float = 0.0, rng: np.random.Generator | None = None,
             bit_depth: int = 8) -> np.ndarray:
    """Add Gaussian sensor noise (grey levels, on the 8-bit scale) and quantise to an integer image."""
    if bit_depth not in (8, 16):
        raise ValueError(f"bit_depth must be 8 or 16, got {bit_depth}")
    img = np.asarray(intensity, dtype=np.float64)
    if noise_sigma > 0:
        if rng is None:
            raise ValueError("noise_sigma > 0 needs an explicit rng (np.random.default_rng(seed))")
        img = img + rng.normal(0.0, noise_sigma, img.shape)
    if bit_depth == 16:
        return np.clip(np.rint(img * 257.0), 0, 65535).astype(np.uint16)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render(pattern: SpecklePattern, shape: tuple[int, int], deformation=None, *,
           supersample: int = 1, noise_sigma: float = 0.0, rng: np.random.Generator | None = None,
           bit_depth: int | None = 8) -> np.ndarray:
    """Render the pattern, deformed by ``deformation`` (None: the reference), exactly.

    Every sample position of the deformed image is mapped back through ``deformation.inverse``
    and the analytic intensity is evaluated there. ``bit_depth=None`` returns the noiseless float
    intensity (for tests that need the exact signal).
    """
    x, y = pixel_grid(shape, supersample=supersample)
    if deformation is not None:
        x, y = deformation.inverse(x, y)
    img = block_mean(speckle_intensity(pattern, x, y), supersample)
    if bit_depth is None:
        return img
    return quantise(img, noise_sigma=noise_sigma, rng=rng, bit_depth=bit_depth)


# --- deformations with exactly known displacement ---------------------------------------------


@dataclass(frozen=True)
class Translation:
    """Rigid translation by ``(u, v)`` pixels."""

    u: float
    v: float

    def displacement(self, X, Y):
        X = np.asarray(X, dtype=float)
        return np.full_like(X, self.u), np.full_like(X, self.v)

    def inverse(self, x, y):
        return np.asarray(x, dtype=float) - self.u, np.asarray(y, dtype=float) - self.v


@dataclass(frozen=True)
class UniformStrain:
    """Homogeneous stretch about ``centre``: engineering strain ``exx`` along x and
    ``eyy`` along y (``eyy = -poisson * exx`` when ``eyy`` is None), plus a translation."""

    exx: float
    eyy: float | None = None
    poisson: float = 0.3
    centre: tuple[float, float] = (0.0, 0.0)
    translation: tuple[float, float] = (0.0, 0.0)

    @property
    def stretch(self) -> tuple[float, float]:
        eyy = -self.poisson * self.exx if self.eyy is None else self.eyy
        return 1.0 + self.exx, 1.0 + eyy

    def displacement(self, X, Y):
        lx, ly = self.stretch
        cx, cy = self.centre
        X, Y = np.asarray(X, dtype=float), np.asarray(Y, dtype=float)
        return ((lx - 1) * (X - cx) + self.translation[0],
                (ly - 1) * (Y - cy) + self.translation[1])

    def inverse(self, x, y):
        lx, ly = self.stretch
        cx, cy = self.centre
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        return (cx + (x - self.translation[0] - cx) / lx,
                cy + (y - self.translation[1] - cy) / ly)


@dataclass(frozen=True)
class Rotation:
    """Rigid rotation by ``degrees`` (counter-clockwise on screen, y down) about ``centre``."""

    degrees: float
    centre: tuple[float, float] = (0.0, 0.0)

    def _rot(self, X, Y, sign):
        t = np.deg2rad(self.degrees) * sign
        c, s = np.cos(t), np.sin(t)
        cx, cy = self.centre
        X, Y = np.asarray(X, dtype=float) - cx, np.asarray(Y, dtype=float) - cy
        # y points down, so a counter-clockwise turn on screen is clockwise in (x, y).
        return cx + c * X + s * Y, cy - s * X + c * Y

    def displacement(self, X, Y):
        x, y = self._rot(X, Y, 1.0)
        return x - np.asarray(X, dtype=float), y - np.asarray(Y, dtype=float)

    def inverse(self, x, y):
        return self._rot(x, y, -1.0)


@dataclass(frozen=True)
class SweptSinusoid:
    """A vertical sinusoidal displacement whose period falls along x: the idea of the DIC
    Challenge 2.0 "star" (Reu et al., Exp. Mech. 58, 2018), along one axis.

    ``v = amplitude * sin(phase(X))``, ``u = 0``, with the local period
    ``P(X) = period_start * (period_end / period_start) ** (X / length)`` (geometric: as many
    periods per octave everywhere) and ``phase(X) = 2 pi * integral_0^X dx / P(x)``. Where an
    engine's measured amplitude falls to 90 % and 50 % of the true one is its spatial
    resolution for displacement.
    """

    amplitude: float = 0.5
    period_start: float = 300.0
    period_end: float = 10.0
    length: float = 3000.0

    def period(self, X):
        """The local period at reference abscissa X, px."""
        X = np.asarray(X, dtype=float)
        return self.period_start * (self.period_end / self.period_start) ** (X / self.length)

    def phase(self, X):
        k = np.log(self.period_end / self.period_start) / self.length
        X = np.asarray(X, dtype=float)
        return 2 * np.pi * (1.0 - np.exp(-k * X)) / (k * self.period_start)

    def displacement(self, X, Y):
        X = np.asarray(X, dtype=float)
        return np.zeros_like(X), self.amplitude * np.sin(self.phase(X))

    def inverse(self, x, y):
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        return x, y - self.amplitude * np.sin(self.phase(x))


@dataclass(frozen=True)
class NeckingBand:
    """A necking band across x: axial engineering strain
    ``exx(X) = base_strain + (peak_strain - base_strain) * exp(-(X - xc)^2 / (2 width^2))``
    with transverse contraction ``v = -poisson * exx(X) * (Y - yc)`` (so the band also shears).

    ``u(xc) = 0``; the inverse map is found by Newton iteration on x (monotonic while exx > -1).
    """

    peak_strain: float = 0.3
    width: float = 30.0
    centre: tuple[float, float] = (0.0, 0.0)
    base_strain: float = 0.0
    poisson: float = 0.3

    def strain(self, X):
        """Axial engineering strain du/dX at reference abscissa X."""
        X = np.asarray(X, dtype=float)
        a = self.peak_strain - self.base_strain
        return self.base_strain + a * np.exp(-0.5 * ((X - self.centre[0]) / self.width) ** 2)

    def _u(self, X):
        from scipy.special import erf

        a = self.peak_strain - self.base_strain
        d = np.asarray(X, dtype=float) - self.centre[0]
        return self.base_strain * d + a * self.width * np.sqrt(np.pi / 2) * erf(
            d / (np.sqrt(2) * self.width))

    def displacement(self, X, Y):
        X, Y = np.asarray(X, dtype=float), np.asarray(Y, dtype=float)
        return self._u(X), -self.poisson * self.strain(X) * (Y - self.centre[1])

    def inverse(self, x, y):
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        X = x - self._u(x)
        for _ in range(50):
            r = X + self._u(X) - x
            X = X - r / (1.0 + self.strain(X))
            if np.max(np.abs(r)) < 1e-12:
                break
        Y = self.centre[1] + (y - self.centre[1]) / (1.0 - self.poisson * self.strain(X))
        return X, Y
