"""Per-frame measurement in the daemon: the virtual extensometer and a coarse grid of points.

The first frame of a run is the reference. Every later frame is correlated against it (Lagrangian),
each point starting from its previous solution, by ``dic_core.tracking.SubsetTracker``.

This module is plumbing: config -> dic_core -> :class:`FrameMeasurement`. The science (the
extensometer's points, the marks' fits, the strain in mm, the width strain, the grid and its
subset-contrast rule, the rest check) lives in ``dic_core.extensometer_reading``,
``dic_core.roi.grid_points`` and ``dic_core.tracking.typical_motion``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daemon.config import DotsConfig, TrackingConfig
from daemon.load_history import LoadAtFrame, LoadMethod
from dic_core.dot_targets import (CentreMethod, Polarity, SegmentationOptions, TargetStatus,
                                  ThresholdMethod, centre_on_plane, pair_distances, segment_dots,
                                  start_tracks, track_dots)
from dic_core.extensometer_reading import (ExtensometerLayout, ExtensometerReading,
                                           extensometer_layout, read_extensometer)
from dic_core.roi import Rectangle, RegionOfInterest, grid_points
from dic_core.tracking import PointStatus, SubsetTracker, typical_motion
from drivers.base import Frame


@dataclass(frozen=True)
class FrameMeasurement:
    frame: int
    host_time: float
    test_time: float
    device_time: float | None
    load_n: float | None
    position_mm: float | None
    #: how the load at the frame was found; NO_LOAD (load_n None) while the load source was gone
    load_method: LoadMethod
    tare_n: float
    points: np.ndarray
    u: np.ndarray
    v: np.ndarray
    zncc: np.ndarray
    status: np.ndarray
    extensometer: ExtensometerReading | None
    #: dot targets: [{"id", "x", "y", "area_px", "status"}], and their pair distances
    dots: list[dict] | None = None
    dot_pairs: list[dict] | None = None
    calibration_id: str | None = None

    def to_json(self) -> dict:
        def clean(a):
            return [None if not np.isfinite(x) else round(float(x), 6) for x in a]

        return json_safe({
            "frame": self.frame, "host_time": self.host_time, "test_time": self.test_time,
            "device_time": self.device_time, "load_n": self.load_n,
            "position_mm": self.position_mm, "load_method": self.load_method.value,
            "tare_n": self.tare_n,
            "extensometer": None if self.extensometer is None else self.extensometer.to_json(),
            "dots": self.dots, "dot_pairs": self.dot_pairs,
            "calibration": self.calibration_id,
            "points": {"x": clean(self.points[:, 0]), "y": clean(self.points[:, 1]),
                       "u": clean(self.u), "v": clean(self.v), "zncc": clean(self.zncc),
                       "status": [PointStatus(int(s)).name.lower() for s in self.status]},
        })


def prepare_kernels(config: TrackingConfig) -> float:
    """Compile (first run) or load (later runs) the tracker's and the dot fit's kernels on small
    synthetic images, so the first frame of a test is analysed at once. Returns the seconds it took."""
    import time

    from dic_core import synthetic

    t0 = time.monotonic()
    shape = (240, 320)
    pattern = synthetic.make_speckle(shape[1], shape[0], seed=0)
    reference = synthetic.render(pattern, shape)
    # a small step (converges from the last solution) and a jump (re-seeding paths)
    frames = [synthetic.render(pattern, shape, synthetic.Translation(dx, dy))
              for dx, dy in ((0.3, 0.2), (9.6, -7.3))]
    grid = np.array([[x, y] for x in range(70, 260, 30) for y in range(70, 180, 30)], float)
    shapes = {config.extensometer_shape_function, config.grid_shape_function}
    for points in (grid[:2], grid):  # few points: splines on patches; many: on the whole frame
        for patches in (True, False):
            for shape_function in sorted(shapes):
                tracker = SubsetTracker(reference, points, subset_size=31, patch_mode=patches,
                                        shape_function=shape_function, search_radius=16)
                for frame in frames:
                    tracker.track(frame)
    # and the dot model fit's kernel (the default centre method of dot targets)
    from dic_core.synthetic_targets import render_dots_image

    segment_dots(render_dots_image((60, 60), np.array([[30.3, 29.6]]), 8.0, noise_sigma=1.0,
                                   rng=np.random.default_rng(0)),
                 options=SegmentationOptions(centre=CentreMethod.MODEL_FIT))
    return time.monotonic() - t0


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


def layout_of(ext) -> ExtensometerLayout:
    """The points an ``ExtensometerConfig`` tracks (its marks, bands and transverse rows)."""
    band, rows = ext.band, ext.transverse
    return extensometer_layout(
        ext.point_a, ext.point_b,
        band_half_length=None if band is None else band.half_length_px,
        band_half_width=None if band is None else band.half_width_px,
        band_step=None if band is None else band.step_px,
        transverse_half_width=None if rows is None else rows.half_width_px,
        transverse_half_length=None if rows is None else rows.half_length_px,
        transverse_step=None if rows is None else rows.step_px)


def grid_of(grid, reference: np.ndarray) -> np.ndarray:
    """The points a ``GridConfig`` tracks on ``reference`` (``dic_core.roi.grid_points``: the
    grid ``strainwatch analyze`` lays for the same ROI, step and subset)."""
    roi = RegionOfInterest(include=(Rectangle(*grid.roi),))
    return grid_points(reference.shape, subset_size=grid.subset_size, step=grid.step, roi=roi,
                       image=reference)


class DotTracker:
    """Dot targets of one run: found by threshold in ``roi``, identities kept across frames."""

    def __init__(self, config: DotsConfig, mapping=None) -> None:
        self.config = config
        self.mapping = mapping
        self.options = SegmentationOptions(
            polarity=Polarity(config.polarity), threshold=ThresholdMethod(config.threshold),
            manual_threshold=config.manual_threshold, min_area_px=config.min_area_px,
            max_area_px=config.max_area_px, min_circularity=config.min_circularity,
            min_contrast=config.min_contrast, centre=CentreMethod(config.centre))
        self._state = None
        self._reference: dict[int, np.ndarray] = {}
        self._reference_mm: dict[int, np.ndarray] = {}

    def _find(self, image: np.ndarray):
        return segment_dots(image, options=self.options, roi=self.config.roi)

    def measure(self, image: np.ndarray) -> tuple[list[dict], list[dict]]:
        found = self._find(image)
        first = self._state is None
        if first:
            self._state, tracked = start_tracks(found)
            self._reference = {t.id: np.array([t.x_px, t.y_px]) for t in tracked}
        else:
            self._state, tracked = track_dots(self._state, found, max_jump_px=self.config.max_jump_px)
        now = {t.id: np.array([t.x_px, t.y_px]) for t in tracked if t.status != TargetStatus.LOST}
        if self.mapping is not None:
            # centres on the specimen plane from each dot's fitted edge: free of perspective
            by_position = {(d.x_px, d.y_px): d for d in found}
            now_mm = {t.id: centre_on_plane(by_position[(t.x_px, t.y_px)], self.mapping)
                      for t in tracked if t.status != TargetStatus.LOST
                      and (t.x_px, t.y_px) in by_position}
            if first:
                self._reference_mm = dict(now_mm)
        # pair_distances works in whatever unit it is given: px here, mm with a calibration
        pairs_px = pair_distances(now, self._reference, self.config.pairs)
        dots = [{"id": t.id, "x": t.x_px, "y": t.y_px, "area_px": t.area_px,
                 "status": t.status.value} for t in tracked]
        out = [{"a": p.a, "b": p.b, "distance_px": p.distance_mm, "reference_px": p.reference_mm,
                "strain": p.strain} for p in pairs_px]
        if self.mapping is not None:
            mm, ref_mm = now_mm, self._reference_mm
            for d in dots:
                if d["id"] in mm:
                    d["x_mm"], d["y_mm"] = (float(c) for c in mm[d["id"]])
            for o, p in zip(out, pair_distances(mm, ref_mm, self.config.pairs)):
                o.update(distance_mm=p.distance_mm, reference_mm=p.reference_mm, strain=p.strain)
        return dots, out


class Measurement:
    """Holds the reference and trackers of one run; ``measure`` is called once per analysed frame."""

    def __init__(self, config: TrackingConfig, *, mapping=None) -> None:
        """``mapping``: a ``dic_core.plane_mapping.PlaneMapping`` (pixels -> mm), or None."""
        self.config = config
        self.mapping = mapping
        self._ext: SubsetTracker | None = None
        self._grid: SubsetTracker | None = None
        self._grid_points = np.empty((0, 2))
        self._layout: ExtensometerLayout | None = None
        self._dots: DotTracker | None = None
        self._started = False
        self._ref_sum: np.ndarray | None = None  # frames at rest, summed while collecting
        self._ref_frames: list[int] = []
        self._ref_in_use = 1  # frames averaged into the trackers' current reference
        self._collecting = False
        #: Messages for the run's event log (the reference frames used); the caller drains it.
        self.notes: list[str] = []
        #: The median displacement of the tracked points in the last measured frame, px.
        self.last_motion_px = 0.0
        #: Frames measured against the present reference (the reference frames included).
        self.frames_since_reference = 0

    @property
    def reference_description(self) -> str:
        """What the present reference is, in words ("frame 3", "the mean of 8 frames at rest")."""
        if self._ref_in_use > 1:
            return f"the mean of {self._ref_in_use} frames at rest"
        return f"frame {self._ref_frames[0]}" if self._ref_frames else "not taken yet"

    @property
    def band_sizes(self) -> tuple[int, int] | None:
        """The subsets of each gauge mark's band (1 each for single subsets); None before the
        reference is taken, or without an extensometer."""
        if self._layout is None:
            return None
        return len(self._layout.band_a), len(self._layout.band_b)

    @property
    def reference_ready(self) -> bool:
        """Whether the reference is settled: taken, and (with ``reference_frames`` > 1) every
        frame at rest averaged in or the collection ended."""
        return self._started and not self._collecting

    def _start(self, reference: np.ndarray) -> None:
        cfg = self.config
        if cfg.extensometer is not None:
            self._layout = layout_of(cfg.extensometer)
            self._ext = SubsetTracker(reference, self._layout.points,
                                      subset_size=cfg.extensometer.subset_size,
                                      shape_function=cfg.extensometer_shape_function,
                                      search_radius=cfg.search_radius, min_zncc=cfg.min_zncc)
        if cfg.grid is not None:
            self._grid_points = grid_of(cfg.grid, reference)
            if len(self._grid_points):
                self._grid = SubsetTracker(reference, self._grid_points,
                                           subset_size=cfg.grid.subset_size,
                                           shape_function=cfg.grid_shape_function,
                                           search_radius=cfg.search_radius, min_zncc=cfg.min_zncc)
        self._dots = DotTracker(cfg.dots, self.mapping) if cfg.dots is not None else None
        self._started = True
        self._ref_sum = np.asarray(reference, dtype=np.float64).copy()
        self._collecting = cfg.reference_frames > 1 and (self._ext is not None or self._grid is not None)

    def _collect_reference(self, frame: Frame, moved_px: float) -> None:
        """Add a frame at rest to the reference mean; switch the trackers to the mean when
        enough frames are in, or when the specimen has started to move."""
        n_wanted = self.config.reference_frames
        at_rest = moved_px <= self.config.reference_rest_px
        if at_rest:
            self._ref_sum += frame.image
            self._ref_frames.append(frame.index)
        if at_rest and len(self._ref_frames) < n_wanted:
            return
        self._collecting = False
        if not at_rest:
            self.notes.append(f"reference: frame {frame.index} has moved {moved_px:.3f} px "
                              f"(limit {self.config.reference_rest_px} px) after "
                              f"{len(self._ref_frames)} of {n_wanted} frames at rest")
        if len(self._ref_frames) < 2:
            return
        mean = self._ref_sum / len(self._ref_frames)
        for tracker in (self._ext, self._grid):
            if tracker is not None:
                tracker.reset_reference(mean)
        self._ref_in_use = len(self._ref_frames)
        self.notes.append(f"reference: the mean of {len(self._ref_frames)} frames at rest "
                          f"(frames {self._ref_frames[0]}..{self._ref_frames[-1]}) from frame "
                          f"{frame.index + 1} on")

    def coverage_warnings(self) -> list[str]:
        """Where the measurement lies outside the calibrated area (extrapolated lens model)."""
        from dic_core.plane_mapping import CoverageStatus, check_coverage

        if self.mapping is None:
            return []
        cfg, pts = self.config, []
        if cfg.extensometer is not None:
            pts += [cfg.extensometer.point_a, cfg.extensometer.point_b]
        for roi in (cfg.grid.roi if cfg.grid else None, cfg.dots.roi if cfg.dots else None):
            if roi is not None:
                pts += [(roi[0], roi[1]), (roi[2], roi[1]), (roi[2], roi[3]), (roi[0], roi[3])]
        return [r.message for r in check_coverage(self.mapping, pts)
                if r.status is CoverageStatus.OUTSIDE]

    def reset(self) -> None:
        """Make the next measured frame the new reference (``strainwatch ctl reference``)."""
        self._ext = self._grid = self._dots = None
        self._started = False
        self._ref_frames = []
        self.frames_since_reference = 0

    def measure(self, frame: Frame, load: LoadAtFrame, *, test_time: float,
                tare_n: float = 0.0) -> FrameMeasurement:
        """Measure one frame; ``load_n`` in the result is net of ``tare_n``."""
        first = not self._started
        if first:
            self._start(frame.image)
            self._ref_frames = [frame.index]
            self._ref_in_use = 1
        n_reference = self._ref_in_use  # frames in the reference this frame is measured against
        ext = None
        moved = 0.0  # the median displacement of the tracked points, px (the rest check)
        if self._ext is not None:
            r = self._ext.track(frame.image)
            moved = max(moved, typical_motion(r))
            ext = read_extensometer(self._layout, r, mapping=self.mapping,
                                    reference_frames=n_reference
                                    if self.config.reference_frames > 1 else None)
        if self._grid is not None:
            g = self._grid.track(frame.image)
            moved = max(moved, typical_motion(g))
            pts, u, v, zncc, status = g.points, g.u, g.v, g.zncc, g.status
        else:
            pts = self._grid_points
            u = v = zncc = np.empty(0)
            status = np.empty(0, dtype=np.int8)
        dots = dot_pairs = None
        if self._dots is not None:
            dots, dot_pairs = self._dots.measure(frame.image)
        if self._collecting and not first:
            self._collect_reference(frame, moved)
        self.last_motion_px = moved
        self.frames_since_reference += 1
        return FrameMeasurement(frame=frame.index, host_time=frame.host_time, test_time=test_time,
                                device_time=frame.device_time,
                                load_n=None if load.load_n is None else load.load_n - tare_n,
                                position_mm=load.position_mm, load_method=load.method, tare_n=tare_n,
                                points=pts, u=u, v=v, zncc=zncc, status=status, extensometer=ext,
                                dots=dots, dot_pairs=dot_pairs,
                                calibration_id=None if self.mapping is None else self.mapping.calibration_id)
