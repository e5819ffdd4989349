"""Per-frame measurement in the daemon: the virtual extensometer and a coarse grid of points.

The first frame of a run is the reference. Every later frame is correlated against it (Lagrangian),
each point starting from its previous solution, by ``dic_core.tracking.SubsetTracker``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daemon.config import TrackingConfig
from daemon.load_history import LoadAtFrame
from dic_core.extensometer import extensometer_strain
from dic_core.tracking import PointStatus, SubsetTracker
from drivers.base import Frame

#: Subsets whose reference grey levels vary less than this (std) hold no pattern to track.
_MIN_SUBSET_CONTRAST = 6.0


@dataclass(frozen=True)
class FrameMeasurement:
    frame: int
    host_time: float
    test_time: float
    device_time: float | None
    load_n: float | None
    position_mm: float | None
    load_method: str
    tare_n: float
    points: np.ndarray
    u: np.ndarray
    v: np.ndarray
    zncc: np.ndarray
    status: np.ndarray
    extensometer: dict | None

    def to_json(self) -> dict:
        def clean(a):
            return [None if not np.isfinite(x) else round(float(x), 6) for x in a]

        return json_safe({
            "frame": self.frame, "host_time": self.host_time, "test_time": self.test_time,
            "device_time": self.device_time, "load_n": self.load_n,
            "position_mm": self.position_mm, "load_method": self.load_method,
            "tare_n": self.tare_n,
            "extensometer": self.extensometer,
            "points": {"x": clean(self.points[:, 0]), "y": clean(self.points[:, 1]),
                       "u": clean(self.u), "v": clean(self.v), "zncc": clean(self.zncc),
                       "status": [PointStatus(int(s)).name.lower() for s in self.status]},
        })


def json_safe(obj):
    """``obj`` with every non-finite float (a lost point's NaN) replaced by None, numpy scalars
    made Python numbers: JSON has no NaN, and the log must never refuse a result."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def grid_points(reference: np.ndarray, roi, step: int, subset_size: int) -> np.ndarray:
    """Points every ``step`` px inside ``roi`` whose subset lies in the image and holds a pattern."""
    x0, y0, x1, y1 = roi
    h = subset_size // 2
    xs = np.arange(np.ceil(x0), np.floor(x1) + 1, step)
    ys = np.arange(np.ceil(y0), np.floor(y1) + 1, step)
    pts = []
    for y in ys:
        for x in xs:
            xi, yi = int(x), int(y)
            if xi - h < 0 or yi - h < 0 or xi + h >= reference.shape[1] or yi + h >= reference.shape[0]:
                continue
            if reference[yi - h:yi + h + 1, xi - h:xi + h + 1].std() >= _MIN_SUBSET_CONTRAST:
                pts.append((float(xi), float(yi)))
    return np.array(pts, dtype=np.float64).reshape(-1, 2)


class Measurement:
    """Holds the reference and trackers of one run; ``measure`` is called once per analysed frame."""

    def __init__(self, config: TrackingConfig) -> None:
        self.config = config
        self._ext: SubsetTracker | None = None
        self._grid: SubsetTracker | None = None
        self._grid_points = np.empty((0, 2))
        self._started = False

    def _start(self, reference: np.ndarray) -> None:
        cfg = self.config
        if cfg.extensometer is not None:
            pts = np.array([cfg.extensometer.point_a, cfg.extensometer.point_b], dtype=np.float64)
            self._ext = SubsetTracker(reference, pts, subset_size=cfg.extensometer.subset_size,
                                      shape_function=cfg.shape_function,
                                      search_radius=cfg.search_radius)
        if cfg.grid is not None:
            self._grid_points = grid_points(reference, cfg.grid.roi, cfg.grid.step,
                                            cfg.grid.subset_size)
            if len(self._grid_points):
                self._grid = SubsetTracker(reference, self._grid_points,
                                           subset_size=cfg.grid.subset_size,
                                           shape_function=cfg.shape_function,
                                           search_radius=cfg.search_radius)
        self._started = True

    def reset(self) -> None:
        """Make the next measured frame the new reference (``strainwatch ctl reference``)."""
        self._ext = self._grid = None
        self._started = False

    def measure(self, frame: Frame, load: LoadAtFrame, *, test_time: float,
                tare_n: float = 0.0) -> FrameMeasurement:
        """Measure one frame; ``load_n`` in the result is net of ``tare_n``."""
        if not self._started:
            self._start(frame.image)
        ext = None
        if self._ext is not None:
            r = self._ext.track(frame.image)
            ok = bool(np.all(r.status == PointStatus.CONVERGED))
            a, b = r.points
            da, db = np.array([r.u[0], r.v[0]]), np.array([r.u[1], r.v[1]])
            strain = extensometer_strain(a, b, da, db) if ok else None
            ext = {"point_a": a.tolist(), "point_b": b.tolist(),
                   "current_a": (a + da).tolist(), "current_b": (b + db).tolist(),
                   "l0_px": float(np.hypot(*(b - a))),
                   "length_px": float(np.hypot(*((b + db) - (a + da)))) if ok else None,
                   "strain": strain, "zncc": [float(z) for z in r.zncc],
                   "status": "converged" if ok else "lost"}
        if self._grid is not None:
            g = self._grid.track(frame.image)
            pts, u, v, zncc, status = g.points, g.u, g.v, g.zncc, g.status
        else:
            pts = self._grid_points
            u = v = zncc = np.empty(0)
            status = np.empty(0, dtype=np.int8)
        return FrameMeasurement(frame=frame.index, host_time=frame.host_time, test_time=test_time,
                                device_time=frame.device_time,
                                load_n=None if load.load_n is None else load.load_n - tare_n,
                                position_mm=load.position_mm, load_method=load.method, tare_n=tare_n,
                                points=pts, u=u, v=v, zncc=zncc, status=status, extensometer=ext)
