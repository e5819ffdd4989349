"""What the Rerun viewer shows, live and on replay. This code never knows which sink is active.

Entities
--------
``camera/image``          the frame (JPEG for the view; the MCAP keeps the lossless frame)
``camera/points``         tracked points, coloured by status; ``camera/displacement`` arrows
``camera/extensometer``   the extensometer line; ``camera/dots`` the dot targets (ids on hover)
``camera/tags``           the extensometer's strain and the dots' ids, on white tags that read
                          over speckle in either theme (:mod:`daemon.live_labels`)
``plots/load``, ``plots/strain``, ``plots/crosshead``   time series (N, %, mm)
``stress_strain``         the stress-strain curve with real axes (MPa and %; load in N without
                          a specimen), the modulus and 0.2 % offset lines once known, Rp0.2 and Rm
``elastic``               the same zoomed on the elastic range and the yield
``results``               the test's results so far (E, Rp0.2, Rm, Ag, ...), as a text panel
``events``                start, armed, stop, faults, marks
``status``                the daemon's status in words (rates, queues, disk, last error,
                          restarts, frames lost, time without load); ``status/*`` the same
                          numbers as time series (frames the camera exposed but never delivered,
                          seconds without load, device reconnections among them)

Timelines: ``frame`` (frame index) and ``test_time`` (seconds since the run started, host clock).
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from daemon.config import SpecimenConfig
from daemon.events import ERROR_KINDS, EventKind
from daemon.live_labels import DOT_TEXT, EXTENSOMETER_TEXT, Tag, log_tags
from daemon.live_plot import XYPlot, plot_view
from daemon.live_results import LiveCurve
from daemon.point_colours import status_colours
from daemon.status_text import status_panel
from dic_core.extensometer_reading import ExtensometerReading


def _jpeg_width(jpeg: bytes) -> float | None:
    """The width (px) of a JPEG image, for sizing the labels' tags (decoded at 1/8 size)."""
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8)
    return None if img is None else 8.0 * img.shape[1]


#: event kinds shown as errors and as warnings in the events panel
_WARN_KINDS = frozenset({EventKind.WARNING, EventKind.DROPPED, EventKind.LOST, EventKind.NO_LOAD,
                         EventKind.RATE, EventKind.OVERLOAD, EventKind.PROFILE_MISMATCH,
                         EventKind.DISCONNECTED, EventKind.NO_REPLY, EventKind.LATE_REPLY})


#: the status numbers drawn in the "Rates" tab; the other ``status/*`` series (queues, counts)
#: go to the "Queues and counts" tab, disk space to the status panel only
_RATES = ("frame_rate_hz", "load_rate_hz")


def blueprint(*, with_specimen: bool = True) -> rrb.Blueprint:
    """The default layout: the specimen, the events and the daemon's status on the left; the
    stress-strain curve, its elastic range, the results and the time series on the right.

    The viewer follows the newest data: a page opened mid-test starts at the live edge, not at
    the start, and a replay opens at its end, with the whole test drawn (the time bar below
    scrubs back through it)."""
    curve = "Stress (MPa) vs strain (%)" if with_specimen else "Load (N) vs strain (%)"
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="Specimen", origin="/camera"),
                rrb.Horizontal(
                    rrb.TextLogView(name="Events", origin="/events"),
                    rrb.TextDocumentView(name="Daemon status", origin="/status"),
                    column_shares=[3, 2],
                ),
                row_shares=[2, 1],
            ),
            rrb.Vertical(
                plot_view(curve, "/stress_strain"),
                rrb.Horizontal(
                    plot_view("Elastic range and yield", "/elastic"),
                    rrb.TextDocumentView(name="Results", origin="/results"),
                ),
                rrb.Tabs(
                    rrb.TimeSeriesView(name="Load (N)", origin="/plots/load"),
                    rrb.TimeSeriesView(name="Extensometer strain (%)", origin="/plots/strain"),
                    rrb.TimeSeriesView(name="Crosshead (mm)", origin="/plots/crosshead"),
                    rrb.TimeSeriesView(name="Rates (/s)", origin="/status",
                                       contents=[f"+ /status/{k}" for k in _RATES]),
                    rrb.TimeSeriesView(name="Queues and counts", origin="/status",
                                       contents=["+ /status/**", "- /status/disk_free_mb",
                                                 *(f"- /status/{k}" for k in _RATES)]),
                ),
                row_shares=[5, 4, 3],
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", play_state="following"),
    )


class LiveView:
    """Logs one run to a Rerun recording stream (viewer, file or web: decided elsewhere)."""

    def __init__(self, rec: rr.RecordingStream, *, arrow_scale: float = 1.0,
                 specimen: SpecimenConfig | None = None) -> None:
        self.rec = rec
        self.arrow_scale = arrow_scale
        self.curve = LiveCurve(specimen)
        self._plots = (XYPlot(rec, "stress_strain"), XYPlot(rec, "elastic"))
        self._results_failed_reported = False
        self._image_width: float | None = None
        self.rec.log("plots/load", rr.SeriesLines(names="load (N)", colors=[[230, 120, 30]]),
                     static=True)
        self.rec.log("plots/strain", rr.SeriesLines(names="extensometer (%)",
                                                    colors=[[40, 140, 230]]), static=True)
        self.rec.log("plots/crosshead", rr.SeriesLines(names="crosshead (mm)",
                                                       colors=[[150, 150, 150]]), static=True)

    def _at(self, *, test_time: float, frame: int | None = None) -> None:
        self.rec.reset_time()
        self.rec.set_time("test_time", duration=test_time)
        if frame is not None:
            self.rec.set_time("frame", sequence=frame)

    def event(self, test_time: float, kind: str, text: str) -> None:
        self._at(test_time=test_time)
        level = ("ERROR" if kind in ERROR_KINDS else
                 "WARN" if kind in _WARN_KINDS else "INFO")
        self.rec.log("events", rr.TextLog(f"{kind}: {text}", level=level))

    def status(self, test_time: float, status: dict) -> None:
        """Daemon health as time series under ``status/`` (rates, queue depths, disk free, frames
        the camera exposed but never delivered, time without load, reconnections), and in words in
        the status panel."""
        self._at(test_time=test_time)
        for key in ("frame_rate_hz", "load_rate_hz", "queue_record", "queue_view", "disk_free_mb",
                    "frames_skipped_by_analysis", "restarts"):
            value = status.get(key)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                self.rec.log(f"status/{key}", rr.Scalars(float(value)))
        lost = status.get("frames_lost")
        if isinstance(lost, dict) and isinstance(lost.get("total"), int):
            self.rec.log("status/frames_lost", rr.Scalars(float(lost["total"])))
        if "no_load_s" in status:  # 0 while the load arrives: the series shows when it was not
            value = status["no_load_s"]
            self.rec.log("status/no_load_s", rr.Scalars(
                float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else 0.0))
        self.rec.log("status", rr.TextDocument(status_panel(status), media_type="text/plain"))

    def load(self, test_time: float, load_n: float, position_mm: float | None) -> None:
        self._at(test_time=test_time)
        self.rec.log("plots/load", rr.Scalars(load_n))
        if position_mm is not None:
            self.rec.log("plots/crosshead", rr.Scalars(position_mm))

    def frame(self, *, frame: int, test_time: float, jpeg: bytes | None, points: np.ndarray,
              u: np.ndarray, v: np.ndarray, status: np.ndarray,
              extensometer: ExtensometerReading | None,
              load_n: float | None, dots: list[dict] | None = None,
              dot_pairs: list[dict] | None = None, image_width: float | None = None) -> None:
        """Log one analysed frame: image, points, arrows, extensometer, strain and load-strain.
        ``jpeg`` None: the numbers only (:meth:`picture` may log the image after them);
        ``image_width``: the frame's width in px, which sizes the labels' tags."""
        if self._image_width is None and image_width is not None:
            self._image_width = float(image_width)
        if jpeg is not None:
            self.picture(frame=frame, test_time=test_time, jpeg=jpeg)
        self._at(test_time=test_time, frame=frame)
        tags: list[Tag] = []
        if len(points):
            current = points + np.column_stack([u, v])
            ok = np.isfinite(current).all(axis=1)
            colours = status_colours(status)
            self.rec.log("camera/points", rr.Points2D(np.where(ok[:, None], current, points),
                                                      colors=colours, radii=3.0))
            disp = np.column_stack([u, v])[ok] * self.arrow_scale
            self.rec.log("camera/displacement", rr.Arrows2D(origins=points[ok], vectors=disp,
                                                            colors=[[255, 220, 0]]))
        if dots is not None:
            ok = [d for d in dots if d["status"] != "lost"]
            self.rec.log("camera/dots", rr.Points2D(
                [[d["x"], d["y"]] for d in ok], labels=[str(d["id"]) for d in ok],
                show_labels=False, colors=[[255, 60, 200]] * len(ok), radii=6.0))
            # the id just below the dot, clear of it
            tags += [Tag(str(d["id"]), d["x"], d["y"] + math.sqrt(max(d.get("area_px") or 0, 0)
                                                                  / math.pi), DOT_TEXT) for d in ok]
            for p in dot_pairs or []:
                if p["strain"] is not None and np.isfinite(p["strain"]):
                    self.rec.log(f"plots/strain/dots_{p['a']}_{p['b']}", rr.Scalars(100.0 * p["strain"]))
        if extensometer is not None:
            a, b = np.asarray(extensometer.current_a), np.asarray(extensometer.current_b)
            strain = extensometer.strain
            label = "extensometer lost" if strain is None else f"ε {100 * strain:.3f} %"
            self.rec.log("camera/extensometer", rr.LineStrips2D([[a, b]], colors=[[40, 140, 230]],
                                                                radii=2.0, labels=[label],
                                                                show_labels=False))
            mid = 0.5 * (a + b)
            tags.append(Tag(label, float(mid[0]), float(mid[1]), EXTENSOMETER_TEXT))
            if strain is not None:
                self.rec.log("plots/strain", rr.Scalars(100.0 * strain))
            self.curve.add(test_time, strain, load_n, extensometer.transverse_strain)
        if dots is not None or extensometer is not None:
            log_tags(self.rec, "camera/tags", tags, image_width=self._image_width or 1280.0)
        if extensometer is not None and self.curve.due():
            self.draw_curve()

    def picture(self, *, frame: int, test_time: float, jpeg: bytes,
                width: float | None = None) -> None:
        """Log an analysed frame's image (JPEG; ``width`` in px, else read from the JPEG) at its
        frame's time: the live run logs it after the frame's numbers, so the strain is in the
        stream before the picture is encoded."""
        self._at(test_time=test_time, frame=frame)
        self.rec.log("camera/image", rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))
        if self._image_width is None:
            self._image_width = float(width) if width is not None else _jpeg_width(jpeg)

    def draw_curve(self) -> None:
        """Recompute the results and redraw the curves and the results panel (at the current
        time); also called once when the run ends, so the final state is drawn."""
        if not len(self.curve):
            return
        self.curve.update()
        plots = self.curve.plots()
        self._plots[0].draw(plots.main)
        self._plots[1].draw(plots.elastic)
        self.rec.log("results", rr.TextDocument(self.curve.text(), media_type="text/markdown"))
