"""One reading of a virtual extensometer per frame: its points, its rules, its typed result.

A virtual extensometer follows two gauge marks A and B on the specimen. Each mark is tracked by
one subset, or by a band of subsets across the specimen (:func:`.extensometer.gauge_band_points`)
whose affine fit gives the mark's displacement with the noise averaged down
(:func:`.extensometer.mark_displacement`). A transverse extensometer adds two rows of subsets
along the gauge line (:func:`.extensometer.transverse_gauge_points`); a band alone measures the
width strain too, from the displacement gradient across it.

:func:`extensometer_layout` lays out the points to track (one array, the marks' bands first,
then the transverse rows); :func:`read_extensometer` turns one frame's tracking result of those
points into an :class:`ExtensometerReading`: the strain (on the specimen plane in mm with a
plane mapping, which removes perspective and lens distortion; else in the image), the gauge
length, the marks' positions, the strain's one-sigma uncertainty and an
:class:`ExtensometerStatus` that says which mark was lost.

References
----------
.. [1] ISO 9513:2012 "Metallic materials — Calibration of extensometer systems used in uniaxial
       testing."
.. [2] Pan, B., Xie, H., Wang, Z., Qian, K., Wang, Z. "Study on subset size selection in digital
       image correlation for speckle patterns." Opt. Express 16 (2008) 7037-7048 (the noise of
       a subset's displacement, which the bands average down).
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from .extensometer import (
    band_across_gradient,
    extensometer_strain,
    gauge_band_points,
    mark_displacement,
    mark_displacement_sigma,
    transverse_gauge_points,
    transverse_strain,
)
from .point_status import PointStatus

#: Default half-length of a transverse extensometer's rows, as a fraction of the gauge length.
TRANSVERSE_HALF_LENGTH_FRACTION = 0.4


class ExtensometerStatus(enum.Enum):
    """What one frame's reading could measure."""

    CONVERGED = "converged"  #: both marks tracked: strain and length measured
    MARK_A_LOST = "mark_a_lost"  #: too few of mark A's subsets converged: no strain this frame
    MARK_B_LOST = "mark_b_lost"  #: too few of mark B's subsets converged
    BOTH_MARKS_LOST = "both_marks_lost"  #: neither mark tracked

    @property
    def log_status(self) -> str:
        """The status as the run log writes it: ``converged`` or ``lost`` (either mark)."""
        return "converged" if self is ExtensometerStatus.CONVERGED else "lost"


@dataclass(frozen=True)
class ExtensometerLayout:
    """The points an extensometer tracks: ``points`` = band A, band B, transverse rows.

    Attributes
    ----------
    point_a, point_b : (2,) float arrays
        The gauge marks on the reference image, px.
    band_a, band_b : (N, 2) arrays
        The points tracked for each mark: the mark alone, or its band.
    transverse : (M, 2) array
        The transverse extensometer's two rows (empty without one).
    band_half_width : float or None
        The bands' half-width across the gauge line, px (None: single subsets, no band).
    transverse_half_width : float or None
        The transverse rows' distance from the gauge line, px (None: no transverse rows).
    """

    point_a: np.ndarray
    point_b: np.ndarray
    band_a: np.ndarray
    band_b: np.ndarray
    transverse: np.ndarray
    band_half_width: float | None = None
    transverse_half_width: float | None = None

    @property
    def points(self) -> np.ndarray:
        """(N, 2) every point to track, in the order :func:`read_extensometer` expects."""
        return np.vstack([self.band_a, self.band_b, self.transverse])

    @property
    def angle_deg(self) -> float:
        """Direction of the gauge line A -> B from +x, degrees (y down)."""
        return gauge_angle(self.point_a, self.point_b)

    @property
    def measures_width(self) -> bool:
        """Whether the width (transverse) strain is measured: by rows or by bands."""
        return self.transverse_half_width is not None or self.band_half_width is not None


@dataclass(frozen=True)
class ExtensometerReading:
    """One frame's reading of a virtual extensometer.

    Attributes
    ----------
    status : ExtensometerStatus
    point_a, point_b : (x, y)
        The gauge marks on the reference image, px.
    current_a, current_b : (x, y)
        The marks in this frame, px (NaN for a lost mark).
    l0_px : float
        Gauge length on the reference image, px.
    length_px : float or None
        Gauge length in this frame, px (None unless CONVERGED).
    strain : float or None
        Engineering strain ``(L - L0) / L0`` (on the specimen plane in mm with a plane mapping,
        else in the image); None unless CONVERGED.
    strain_sigma : float or None
        One-sigma uncertainty of ``strain`` from the marks' displacement uncertainties along
        the gauge line (each subset's stated sigma through the mark's fit); None when lost or
        when no subset states one (a single subset on the reference frame itself).
    zncc : (float, float)
        Each mark's subset correlation, the median over its band (NaN where none converged).
    band_points_used : (int, int) or None
        Converged subsets used per mark (None without bands).
    transverse_strain : float or None
        Width strain (None when lost, or when the extensometer does not measure it).
    measures_width : bool
        Whether the extensometer measures the width strain (rows or bands).
    reference_frames : int or None
        Frames averaged into the reference this frame was measured against (None: not stated).
    l0_mm, length_mm : float or None
        Gauge lengths on the specimen plane (with a plane mapping and CONVERGED only).
    """

    status: ExtensometerStatus
    point_a: tuple[float, float]
    point_b: tuple[float, float]
    current_a: tuple[float, float]
    current_b: tuple[float, float]
    l0_px: float
    length_px: float | None
    strain: float | None
    zncc: tuple[float, float]
    strain_sigma: float | None = None
    band_points_used: tuple[int, int] | None = None
    transverse_strain: float | None = None
    measures_width: bool = False
    reference_frames: int | None = None
    l0_mm: float | None = None
    length_mm: float | None = None

    @property
    def converged(self) -> bool:
        return self.status is ExtensometerStatus.CONVERGED

    def to_json(self) -> dict:
        """The reading as the run log's ``extensometer`` object (``daemon/log_schemas.py``):
        NaN written as null; optional keys only where the extensometer has them."""
        out = {"point_a": _finite(self.point_a), "point_b": _finite(self.point_b),
               "current_a": _finite(self.current_a), "current_b": _finite(self.current_b),
               "l0_px": _finite(self.l0_px), "length_px": _finite(self.length_px),
               "strain": _finite(self.strain), "status": self.status.log_status,
               "zncc": _finite(self.zncc)}
        if self.band_points_used is not None:
            out["band_points_used"] = [int(n) for n in self.band_points_used]
        if self.measures_width:
            out["transverse_strain"] = _finite(self.transverse_strain)
        if self.reference_frames is not None:
            out["reference_frames"] = int(self.reference_frames)
        if self.l0_mm is not None and self.length_mm is not None:
            out["l0_mm"], out["length_mm"] = float(self.l0_mm), float(self.length_mm)
        return out

    @classmethod
    def from_json(cls, obj: dict) -> ExtensometerReading:
        """A reading from a logged ``extensometer`` object (as :meth:`to_json` writes it).

        Only ``current_a``, ``current_b`` and ``strain`` are required (what a viewer draws);
        other keys missing from an older or partial log read as NaN / None. A logged ``lost``
        does not say which mark: it reads as BOTH_MARKS_LOST.

        Raises
        ------
        ValueError
            If a required key is missing or a value is not a number (or null).
        """
        if not isinstance(obj, dict):
            raise ValueError(f"an extensometer reading is a JSON object, got {type(obj).__name__}")
        missing = [k for k in ("current_a", "current_b", "strain") if k not in obj]
        if missing:
            raise ValueError(f"the extensometer reading lacks {', '.join(missing)}")
        strain = _number_or_none(obj["strain"], "strain")
        status = obj.get("status", "converged" if strain is not None else "lost")
        if status not in ("converged", "lost"):
            raise ValueError(f"extensometer status {status!r}: expected converged or lost")
        used = obj.get("band_points_used")
        frames = obj.get("reference_frames")
        return cls(
            status=ExtensometerStatus.CONVERGED if status == "converged"
            else ExtensometerStatus.BOTH_MARKS_LOST,
            point_a=_pair_or_nan(obj.get("point_a"), "point_a"),
            point_b=_pair_or_nan(obj.get("point_b"), "point_b"),
            current_a=_pair_or_nan(obj["current_a"], "current_a", required=True),
            current_b=_pair_or_nan(obj["current_b"], "current_b", required=True),
            l0_px=_nan_if_none(_number_or_none(obj.get("l0_px"), "l0_px")),
            length_px=_number_or_none(obj.get("length_px"), "length_px"),
            strain=strain, zncc=_pair_or_nan(obj.get("zncc"), "zncc"),
            band_points_used=None if used is None else _count_pair(used),
            transverse_strain=_number_or_none(obj.get("transverse_strain"), "transverse_strain"),
            measures_width="transverse_strain" in obj,
            reference_frames=None if frames is None else int(frames),
            l0_mm=_number_or_none(obj.get("l0_mm"), "l0_mm"),
            length_mm=_number_or_none(obj.get("length_mm"), "length_mm"))


def gauge_angle(point_a, point_b) -> float:
    """Direction of the gauge line from ``point_a`` to ``point_b``, degrees from +x (y down)."""
    d = np.subtract(np.asarray(point_b, dtype=np.float64), np.asarray(point_a, dtype=np.float64))
    return float(np.degrees(np.arctan2(d[1], d[0])))


def extensometer_layout(point_a, point_b, *, band_half_length: float | None = None,
                        band_half_width: float | None = None, band_step: float | None = None,
                        transverse_half_width: float | None = None,
                        transverse_half_length: float | None = None,
                        transverse_step: float | None = None) -> ExtensometerLayout:
    """The points to track for an extensometer between gauge marks ``point_a`` and ``point_b``.

    Parameters
    ----------
    point_a, point_b : (x, y)
        The gauge marks on the reference image, px.
    band_half_length, band_half_width, band_step : float, optional
        A band of subsets across the specimen at each mark (all three, or none: one subset per
        mark), as :func:`.extensometer.gauge_band_points`, along the gauge line.
    transverse_half_width, transverse_step : float, optional
        A transverse extensometer: two rows ``transverse_half_width`` either side of the gauge
        line, points every ``transverse_step`` (both, or neither).
    transverse_half_length : float, optional
        Half-length of the rows about the gauge's middle, px; default
        :data:`TRANSVERSE_HALF_LENGTH_FRACTION` of the gauge length.

    Returns
    -------
    ExtensometerLayout
    """
    a = np.asarray(point_a, dtype=np.float64)
    b = np.asarray(point_b, dtype=np.float64)
    if a.shape != (2,) or b.shape != (2,):
        raise ValueError("point_a and point_b must each be a pair (x, y) in px")
    l0 = float(np.hypot(*(b - a)))
    if l0 == 0.0:
        raise ValueError("the two gauge marks coincide: place them a gauge length apart")
    band = (band_half_length, band_half_width, band_step)
    if any(v is None for v in band) and not all(v is None for v in band):
        raise ValueError("a gauge band needs band_half_length, band_half_width and band_step "
                         "together (or none of them for one subset per mark)")
    rows = (transverse_half_width, transverse_step)
    if (rows[0] is None) != (rows[1] is None):
        raise ValueError("a transverse extensometer needs transverse_half_width and "
                         "transverse_step together")
    angle = gauge_angle(a, b)
    band_half_width_px = None
    if band_half_length is None or band_half_width is None or band_step is None:
        band_a, band_b = a[None, :], b[None, :]
    else:
        band_a, band_b = (gauge_band_points(m, half_length=band_half_length,
                                            half_width=band_half_width, step=band_step,
                                            angle_deg=angle) for m in (a, b))
        band_half_width_px = float(band_half_width)
    trans = np.empty((0, 2))
    rows_half_width_px = None
    if transverse_half_width is not None and transverse_step is not None:
        half_length = (TRANSVERSE_HALF_LENGTH_FRACTION * l0 if transverse_half_length is None
                       else transverse_half_length)
        trans = transverse_gauge_points(0.5 * (a + b), half_width=transverse_half_width,
                                        half_length=half_length, step=transverse_step,
                                        angle_deg=angle)
        rows_half_width_px = float(transverse_half_width)
    return ExtensometerLayout(point_a=a, point_b=b, band_a=band_a, band_b=band_b, transverse=trans,
                              band_half_width=band_half_width_px,
                              transverse_half_width=rows_half_width_px)


@dataclass(frozen=True)
class MarkFit:
    """One gauge mark's displacement from its subsets (see :func:`fit_mark`)."""

    displacement: np.ndarray  #: (u, v) at the mark, px; NaN when the mark is lost
    used: int  #: converged subsets used
    across_gradient: np.ndarray  #: d(u, v)/dn across the gauge line (NaN without a band)
    sigma: np.ndarray  #: one-sigma (u, v) uncertainty, px; NaN where no subset states one

    @property
    def lost(self) -> bool:
        return not bool(np.all(np.isfinite(self.displacement)))


#: Converged subsets a band needs to measure its mark (fewer: the mark is lost this frame).
MIN_BAND_POINTS = 3


def fit_mark(points, u, v, status, sigma_u, sigma_v, mark, *, angle_deg: float = 0.0) -> MarkFit:
    """A gauge mark's displacement from the tracked subsets of its band (or its one subset).

    The mark is lost unless its one subset converged, or at least :data:`MIN_BAND_POINTS` of its
    band's did (and they span the band: an affine fit needs three points off one line). A band
    that lost subsets is measured from the rest (with the larger uncertainty they give, and
    their number in the reading's ``band_points_used``), not dropped: on real frames a grip, a
    marker line or glare takes part of a band for many frames. Band points are weighted by
    ``1 / (sigma_u^2 + sigma_v^2)``, each subset's own stated uncertainty; equal weights where any
    converged subset states none (zero: a single subset, or the reference frame against itself,
    whose residual is zero).

    Parameters
    ----------
    points : (N, 2)
        The mark's tracked points on the reference image, px.
    u, v, sigma_u, sigma_v : (N,)
        Their displacements and one-sigma uncertainties, px.
    status : (N,)
        Their :class:`.point_status.PointStatus` codes; only CONVERGED points are used.
    mark : (x, y)
        The gauge mark, px.
    angle_deg : float
        Direction of the gauge line (for the gradient across it).

    Returns
    -------
    MarkFit
    """
    p = np.asarray(points, dtype=np.float64)
    conv = np.asarray(status) == PointStatus.CONVERGED
    nan2 = np.array([np.nan, np.nan])
    if len(conv) == 0 or conv.sum() < min(len(conv), MIN_BAND_POINTS):
        return MarkFit(nan2, int(conv.sum()), nan2, nan2)
    uu = np.where(conv, np.asarray(u, dtype=np.float64), np.nan)
    vv = np.where(conv, np.asarray(v, dtype=np.float64), np.nan)
    su, sv = np.asarray(sigma_u, dtype=np.float64), np.asarray(sigma_v, dtype=np.float64)
    s2 = su ** 2 + sv ** 2
    w = None
    if len(conv) > 1 and np.all(s2[conv] > 0):
        w = np.zeros(len(conv))
        w[conv] = 1.0 / s2[conv]
    d, n = mark_displacement(p, uu, vv, mark, weights=w)
    across, _ = band_across_gradient(p, uu, vv, mark, angle_deg=angle_deg, weights=w)
    sigma = mark_displacement_sigma(p, np.where(conv, su, np.nan), np.where(conv, sv, np.nan),
                                    mark, weights=w)
    return MarkFit(d, n, across, sigma)


def strain_on_plane(mapping, point_a, point_b, disp_a, disp_b) -> tuple[float, float, float]:
    """Engineering strain of the gauge A-B on the specimen plane, and its lengths there.

    The marks and their displaced positions are mapped to mm by ``mapping`` (a
    :class:`.plane_mapping.PlaneMapping`) and the gauge lengths measured there: perspective and
    lens distortion cancel, which a strain in image px keeps.

    Returns
    -------
    (strain, l0_mm, length_mm)
    """
    a, b = np.asarray(point_a, dtype=np.float64), np.asarray(point_b, dtype=np.float64)
    da, db = np.asarray(disp_a, dtype=np.float64), np.asarray(disp_b, dtype=np.float64)
    a_mm, b_mm, ca_mm, cb_mm = mapping.px_to_mm(np.array([a, b, a + da, b + db]))
    l0_mm = float(np.hypot(*(b_mm - a_mm)))
    length_mm = float(np.hypot(*(cb_mm - ca_mm)))
    return (length_mm - l0_mm) / l0_mm, l0_mm, length_mm


def width_strain(gauges, *, half_width: float, angle_deg: float, mapping=None) -> float | None:
    """Engineering strain across the specimen from one or more width gauges.

    Each gauge is ``(mark, displacement at the mark, d(u, v)/dn across the gauge line)``: the
    specimen's width at the mark, ``2 * half_width`` across the gauge line, stretches to
    ``|n + d(u, v)/dn|`` of itself. With a ``mapping`` the gauge's ends at ``+-half_width`` are
    mapped to mm before and after (perspective and distortion cancel), else measured in the
    image (:func:`.extensometer.transverse_strain`).

    Returns
    -------
    The mean strain over the gauges, or None if any gauge is not finite.
    """
    across = [g for _, _, g in gauges]
    if mapping is None:
        e = transverse_strain(across, angle_deg=angle_deg)
        return e if np.isfinite(e) else None
    t = np.deg2rad(angle_deg)
    nrm = np.array([-np.sin(t), np.cos(t)])
    h = half_width
    widths = []
    for mark, d, g in gauges:
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(d))):
            return None
        mark = np.asarray(mark, dtype=np.float64)
        ref = np.array([mark - h * nrm, mark + h * nrm])
        cur = np.array([mark + d - h * (nrm + g), mark + d + h * (nrm + g)])
        r_mm, c_mm = mapping.px_to_mm(ref), mapping.px_to_mm(cur)
        widths.append(np.hypot(*(c_mm[1] - c_mm[0])) / np.hypot(*(r_mm[1] - r_mm[0])))
    return float(np.mean(widths) - 1.0)


def _rows_width_strain(layout: ExtensometerLayout, result, sl: slice, mapping) -> float | None:
    """The transverse rows' width strain (None unless half their points converged)."""
    if layout.transverse_half_width is None:
        return None
    conv = np.asarray(result.status[sl]) == PointStatus.CONVERGED
    if len(conv) == 0 or conv.mean() < 0.5:
        return None
    u, v = np.where(conv, result.u[sl], np.nan), np.where(conv, result.v[sl], np.nan)
    pts = result.points[sl]
    centre = 0.5 * (layout.point_a + layout.point_b)
    g, _ = band_across_gradient(pts, u, v, centre, angle_deg=layout.angle_deg)
    d, _ = mark_displacement(pts, u, v, centre)
    return width_strain([(centre, d, g)], half_width=layout.transverse_half_width,
                        angle_deg=layout.angle_deg, mapping=mapping)


def read_extensometer(layout: ExtensometerLayout, result, *, mapping=None,
                      reference_frames: int | None = None) -> ExtensometerReading:
    """One frame's extensometer reading from the tracking result of ``layout.points``.

    Parameters
    ----------
    layout : ExtensometerLayout
        From :func:`extensometer_layout`.
    result : :class:`.tracking.TrackResult`
        The tracker's result for ``layout.points`` (in that order) in this frame.
    mapping : :class:`.plane_mapping.PlaneMapping`, optional
        Pixels -> mm on the specimen plane: the strain is then measured in mm there.
    reference_frames : int, optional
        Frames averaged into the reference, stated in the reading as given.

    Returns
    -------
    ExtensometerReading
    """
    n_a, n_b, n_t = len(layout.band_a), len(layout.band_b), len(layout.transverse)
    if len(result.points) != n_a + n_b + n_t:
        raise ValueError(f"the result has {len(result.points)} points, the layout "
                         f"{n_a + n_b + n_t}: track layout.points")
    a, b, angle = layout.point_a, layout.point_b, layout.angle_deg
    sigma_u = result.sigma_u if len(result.sigma_u) == len(result.points) else np.zeros(len(result.points))
    sigma_v = result.sigma_v if len(result.sigma_v) == len(result.points) else np.zeros(len(result.points))
    fits = [fit_mark(result.points[sl], result.u[sl], result.v[sl], result.status[sl],
                     sigma_u[sl], sigma_v[sl], mark, angle_deg=angle)
            for mark, sl in ((a, slice(0, n_a)), (b, slice(n_a, n_a + n_b)))]
    lost_a, lost_b = fits[0].lost, fits[1].lost
    status = {(False, False): ExtensometerStatus.CONVERGED,
              (True, False): ExtensometerStatus.MARK_A_LOST,
              (False, True): ExtensometerStatus.MARK_B_LOST,
              (True, True): ExtensometerStatus.BOTH_MARKS_LOST}[(lost_a, lost_b)]
    ok = status is ExtensometerStatus.CONVERGED
    da, db = fits[0].displacement, fits[1].displacement
    l0_px = float(np.hypot(*(b - a)))
    strain = length_px = l0_mm = length_mm = sigma = None
    if ok:
        length_px = float(np.hypot(*((b + db) - (a + da))))
        strain = extensometer_strain(a, b, da, db)
        if mapping is not None:
            strain, l0_mm, length_mm = strain_on_plane(mapping, a, b, da, db)
        sigma = _strain_sigma(fits, angle, l0_px)
    za, zb = (float(np.nanmedian(z)) if np.isfinite(z).any() else float("nan")
              for z in (result.zncc[:n_a], result.zncc[n_a:n_a + n_b]))
    width = None
    if layout.transverse_half_width is not None:
        width = _rows_width_strain(layout, result, slice(n_a + n_b, n_a + n_b + n_t), mapping)
    elif layout.band_half_width is not None and ok:
        width = width_strain([(a, da, fits[0].across_gradient), (b, db, fits[1].across_gradient)],
                             half_width=layout.band_half_width, angle_deg=angle, mapping=mapping)
    return ExtensometerReading(
        status=status, point_a=_pair(a), point_b=_pair(b),
        current_a=_pair(a + da), current_b=_pair(b + db), l0_px=l0_px, length_px=length_px,
        strain=None if strain is None else float(strain), strain_sigma=sigma, zncc=(za, zb),
        band_points_used=(fits[0].used, fits[1].used) if layout.band_half_width is not None else None,
        transverse_strain=width, measures_width=layout.measures_width,
        reference_frames=reference_frames, l0_mm=l0_mm, length_mm=length_mm)


def _strain_sigma(fits: list[MarkFit], angle_deg: float, l0_px: float) -> float | None:
    """One-sigma strain uncertainty: the marks' uncertainties along the gauge line over L0
    (first order; the two marks' fits are independent)."""
    t = np.deg2rad(angle_deg)
    c2, s2 = math.cos(t) ** 2, math.sin(t) ** 2
    var = sum(c2 * f.sigma[0] ** 2 + s2 * f.sigma[1] ** 2 for f in fits)
    if not np.isfinite(var) or var <= 0:
        return None
    return float(np.sqrt(var) / l0_px)


def _pair(p) -> tuple[float, float]:
    return float(p[0]), float(p[1])


def _finite(x):
    """``x`` (a number or a sequence of them) with NaN as None, numpy scalars as floats."""
    if x is None:
        return None
    if isinstance(x, (tuple, list, np.ndarray)):
        return [_finite(v) for v in x]
    x = float(x)
    return x if math.isfinite(x) else None


def _number_or_none(x, name: str) -> float | None:
    if x is None:
        return None
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ValueError(f"the extensometer's {name} is {x!r}, not a number")
    return float(x)


def _nan_if_none(x: float | None) -> float:
    return float("nan") if x is None else x


def _count_pair(x) -> tuple[int, int]:
    if not isinstance(x, (list, tuple)) or len(x) != 2 or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in x):
        raise ValueError(f"the extensometer's band_points_used is {x!r}, not two counts")
    return int(x[0]), int(x[1])


def _pair_or_nan(x, name: str, *, required: bool = False) -> tuple[float, float]:
    if x is None and not required:
        return float("nan"), float("nan")
    if not isinstance(x, (list, tuple)) or len(x) != 2:
        raise ValueError(f"the extensometer's {name} is {x!r}, not a pair of numbers")
    a, b = (_nan_if_none(_number_or_none(v, name)) for v in x)
    return a, b
