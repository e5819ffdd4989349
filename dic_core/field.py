"""The full strain field of a specimen: a dense grid of subsets, their displacements and strains.

:func:`field_points` lays a regular grid over the specimen region and keeps the points whose
subset holds a pattern; :func:`field_strain` turns one registration of those points (a
:class:`~dic_core.tracking.TrackResult`) into strains by pointwise least squares
(:func:`~dic_core.strain.strain_at_points`), computed from the converged points only.

The strain method and its references (Pan et al. 2009; the iDICs guide's virtual strain gauge)
are in :mod:`dic_core.strain`.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from .roi import MIN_SUBSET_CONTRAST, Rectangle, RegionOfInterest, grid_points
from .strain import principal_strains, strain_at_points, von_mises_strain
from .tracking import PointStatus, TrackResult


class FieldComponent(str, enum.Enum):
    """The strain component a strain map shows."""

    EXX = "exx"  #: normal strain along x (the image's rows)
    EYY = "eyy"  #: normal strain along y
    EXY = "exy"  #: shear strain (tensor component, half the engineering shear)
    E1 = "e1"  #: major principal strain
    E2 = "e2"  #: minor principal strain
    VON_MISES = "von_mises"  #: von Mises equivalent strain (incompressible)


@dataclass(frozen=True)
class FieldResult:
    """One full-field update: per point of the reference grid, displacement and strain.

    Attributes
    ----------
    points : (N, 2) x, y in the reference image, px.
    u, v : (N,) displacement, px (NaN where the point did not converge).
    zncc : (N,) correlation at the solution (NaN where not computed).
    status : (N,) int8 :class:`~dic_core.tracking.PointStatus` codes.
    exx, eyy, exy, e1, e2, von_mises : (N,) strain (NaN where the strain window held too few
        converged points, and at every point that did not converge itself).
    vsg_size : float
        Virtual strain gauge size, px.
    measure : str
        The strain measure (``green-lagrange``, ...).
    """

    points: np.ndarray
    u: np.ndarray
    v: np.ndarray
    zncc: np.ndarray
    status: np.ndarray
    exx: np.ndarray
    eyy: np.ndarray
    exy: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    von_mises: np.ndarray
    vsg_size: float
    measure: str

    @property
    def converged(self) -> np.ndarray:
        """Boolean mask of the points that converged."""
        return self.status == PointStatus.CONVERGED

    def component(self, which: FieldComponent | str) -> np.ndarray:
        """The (N,) values of one strain component."""
        return getattr(self, FieldComponent(which).value)


def strain_component(which: FieldComponent | str, exx, eyy, exy) -> np.ndarray:
    """One strain component from the tensor's three components (a field read back from a log
    holds exx, eyy, exy only)."""
    c = FieldComponent(which)
    if c is FieldComponent.VON_MISES:
        return von_mises_strain(exx, eyy, exy)
    if c in (FieldComponent.E1, FieldComponent.E2):
        return principal_strains(exx, eyy, exy)[0 if c is FieldComponent.E1 else 1]
    return np.asarray({"exx": exx, "eyy": eyy, "exy": exy}[c.value], dtype=np.float64)


def field_points(reference: np.ndarray, *, subset_size: int = 21, step: int = 10,
                 region: tuple[float, float, float, float] | None = None,
                 min_contrast: float = MIN_SUBSET_CONTRAST, border: int = 2) -> np.ndarray:
    """Points of a regular grid over the specimen whose subsets hold a pattern.

    Parameters
    ----------
    reference : ndarray, 2-D
        The reference image.
    subset_size : int
        Side of the square subset, px.
    step : int
        Grid spacing, px.
    region : (x_min, y_min, x_max, y_max), optional
        The specimen region, px (default: the whole image).
    min_contrast : float
        Subsets whose grey levels vary less than this (standard deviation) hold no pattern and
        are left out (background, a blank grip).
    border : int
        Least margin between every subset and the image's edge, px: a subset that touches the
        edge is lost at the first sub-pixel step outwards (19 of 672 points, on the reference
        image itself, with none). Such points are left out of the grid's lattice, which stays
        that of :func:`~dic_core.roi.grid_points` for the same region, subset and step.

    Returns
    -------
    (N, 2) float64 x, y on a regular grid of ``step`` px (points left out leave holes).
    """
    img = np.asarray(reference, dtype=np.float64)
    if img.ndim != 2:
        raise ValueError(f"reference must be a 2-D grey image, got shape {img.shape}")
    roi = None if region is None else RegionOfInterest(include=(Rectangle(*region),))
    points = grid_points(img.shape, subset_size=subset_size, step=step, roi=roi, image=img,
                         min_contrast=min_contrast)
    # left out, not laid anew with a border: the lattice stays that of the grid and `analyze`
    half = subset_size // 2
    rows, cols = img.shape
    keep = ((points[:, 0] - half >= border) & (points[:, 1] - half >= border)
            & (points[:, 0] + half <= cols - 1 - border) & (points[:, 1] + half <= rows - 1 - border))
    return points[keep]


def field_strain(track: TrackResult, *, step: float, subset_size: int, strain_window: int = 7,
                 measure: str = "green-lagrange") -> FieldResult:
    """Strains at every point of one registration of a :func:`field_points` grid.

    Only converged points enter the fits; a point that did not converge gets no strain.

    Parameters
    ----------
    track : TrackResult
        The registration of the grid's points.
    step : float
        The grid spacing, px.
    subset_size : int
        The subset size, px (for the virtual strain gauge size).
    strain_window : int
        Odd number of grid points on a side of each least-squares window; the virtual strain
        gauge is ``(strain_window - 1) * step + subset_size`` px.
    measure : str
        ``green-lagrange`` (default), ``engineering`` or ``euler-almansi``.
    """
    ok = track.status == PointStatus.CONVERGED
    u = np.where(ok, track.u, np.nan)
    v = np.where(ok, track.v, np.nan)
    n = len(track.points)
    if n == 0:
        empty = np.zeros(0)
        return FieldResult(track.points, empty, empty, empty, track.status, empty, empty, empty,
                           empty, empty, empty, float("nan"), measure)
    if n == 1:
        raise ValueError("a strain field needs more than one grid point: lower the step or "
                         "widen the specimen region")
    s = strain_at_points(track.points, u, v, subset_size=subset_size,
                         strain_window=strain_window, measure=measure, step=float(step))

    def masked(a):
        return np.where(ok, a, np.nan)

    return FieldResult(points=track.points, u=u, v=v, zncc=track.zncc, status=track.status,
                       exx=masked(s.exx), eyy=masked(s.eyy), exy=masked(s.exy), e1=masked(s.e1),
                       e2=masked(s.e2), von_mises=masked(s.von_mises), vsg_size=s.vsg_size,
                       measure=s.measure)
