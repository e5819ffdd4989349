"""Real run logs made quickly without the daemon, for the report's tests (known answers).

:func:`write_sim_run` writes an MCAP with the same writer the daemon uses
(:class:`daemon.mcap_log.McapRecorder`): the frames of the simulated specimen rendered by
:class:`drivers.simulated.camera.SimulatedCamera` at chosen test times, and one ``/results``
message per frame carrying the model's exact extensometer strain, transverse strain and load, as
the daemon's measurement would report them if it were perfect. The report's numbers and contours
are then checked against the model.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from daemon.log_images import LoggedImage
from daemon.mcap_log import EVENTS_TOPIC, RESULTS_TOPIC, McapRecorder, segment_path
from drivers.simulated.camera import SimulatedCamera
from drivers.simulated.clock import TestClock
from drivers.simulated.tensile import TensileTestModel

#: A small specimen image (480 x 300 px at 0.2 mm/px): the whole dog-bone in view, fast to render.
SMALL_MODEL = dict(image_width=480, image_height=300, mm_per_px=0.2, centre_offset_x_px=0.0)


@dataclass(frozen=True)
class SimRun:
    path: Path
    model: TensileTestModel
    test_times: np.ndarray
    strain: np.ndarray  # the extensometer's (exact) strain at each frame, ratio
    load_n: np.ndarray
    config: dict


def sim_config(model: TensileTestModel, *, specimen: bool = True, grid: bool = True) -> dict:
    """A run config for the model: extensometer on the gauge marks, grid over the parallel
    section, the specimen's true dimensions."""
    xa, xb = model.gauge_marks
    y = model.axis_y
    hw = model.gauge_width_mm / model.mm_per_px / 2
    cfg = {"camera": {"url": "sim://tensile?fps=10&mode=fast&noise=1"},
           "load": {"url": "sim://utm"},
           "tracking": {"extensometer": {"point_a": [xa, y], "point_b": [xb, y], "subset_size": 21}}}
    if grid:
        cfg["tracking"]["grid"] = {"roi": [xa - 10, y - 0.8 * hw, xb + 10, y + 0.8 * hw],
                                   "step": 40, "subset_size": 21}
    if specimen:
        cfg["specimen"] = {"id": "sim-1", "material": "Al 6061-O (simulated)",
                           "width_mm": model.gauge_width_mm, "thickness_mm": model.thickness_mm,
                           "gauge_length_mm": model.gauge_length_mm}
    return cfg


def write_sim_run(folder: Path, *, n_frames: int = 60, model: dict | None = None,
                  config: dict | None = None, noise: float = 1.0, segments: int = 1,
                  transverse: bool = True, events: bool = True, metadata: bool = True,
                  load_from: int = 0, after_fracture: int = 2,
                  calibration: dict | None = None) -> SimRun:
    """Write a run folder (``run.mcap``, or ``segments`` files) of ``n_frames`` frames spread over
    the whole test, from rest to just before the fracture, then ``after_fracture`` frames of the
    broken specimen (no load; the model holds its last shape). ``calibration``: the
    ``strainwatch.calibration`` metadata (path, id, yaml) of a calibrated run.

    ``load_from``: frames before this index carry no load (``load_n`` null), as a run whose load
    cell was not connected yet.
    """
    m = TensileTestModel(**{**SMALL_MODEL, **(model or {})})
    cfg = sim_config(m) if config is None else config
    folder.mkdir(parents=True, exist_ok=True)
    cam = SimulatedCamera(m, TestClock(t0=0.0), noise_sigma=noise, seed=3)
    # a third of the frames in the elastic range and the yield (as a slow first ramp gives),
    # a sixth up to the knee of the strain ramp, the rest to the fracture
    slow = m.knee_time_fraction * m.duration_s
    t_yield = m.yield_stress_mpa / m.youngs_modulus_mpa / m.knee_strain * slow
    n1, n2 = n_frames // 3, n_frames // 6
    t = np.r_[np.linspace(0.0, 1.6 * t_yield, n1, endpoint=False),
              np.linspace(1.6 * t_yield, slow, n2, endpoint=False),
              np.linspace(slow, m.duration_s * 0.999, n_frames - n1 - n2),
              m.duration_s + 1.0 + np.arange(after_fracture)]
    n_frames = len(t)
    xa, xb = m.gauge_marks
    strain = np.asarray(m.extensometer_strain(xa, xb, t), float)
    load = np.asarray(m.load_n(t), float)
    host0 = time.monotonic() - 1000.0
    speed = 1.0  # the daemon's test time is host time less the start: one test s per host s
    per_segment = int(np.ceil(n_frames / segments))
    rec = None
    for k, tk in enumerate(t):
        if k % per_segment == 0:
            if rec is not None:
                rec.close()
            rec = McapRecorder(segment_path(folder, k // per_segment))
            if metadata:
                rec.add_metadata("strainwatch.run", {
                    "software_version": "0.1.0", "started": "2026-12-17T10:00:00+01:00",
                    "config_yaml": yaml.safe_dump(cfg)})
                rec.add_metadata("strainwatch.devices", {
                    "camera": json.dumps({"driver": "SimulatedCamera", "url": "sim://tensile",
                                          "width": m.image_width, "height": m.image_height}),
                    "load": json.dumps({"driver": "SimulatedUtm", "url": "sim://utm"})})
                if calibration is not None:
                    rec.add_metadata("strainwatch.calibration", calibration)
                rec.add_metadata("strainwatch.simulation", {"rig": json.dumps(
                    {"model": m.to_dict(), "clock": {"t0": host0, "speed": speed}})})
            if k == 0 and events:
                rec.write_json(EVENTS_TOPIC, host0, {"host_time": host0, "kind": "start",
                                                     "source": "daemon", "text": "run started"})
        host = host0 + tk / speed
        img = cam.render(float(tk), rng=cam.frame_rng(k))
        rec.write_image(host, LoggedImage.from_pixels(img))
        d = m.deformation(float(tk))
        ext = {"point_a": [xa, m.axis_y], "point_b": [xb, m.axis_y], "strain": float(strain[k]),
               "status": "converged"}
        if transverse:
            ext["transverse_strain"] = float(d.transverse_strain(m.centre_x - 0.25 * (xb - xa)))
        rec.write_json(RESULTS_TOPIC, host, {
            "frame": k, "host_time": host, "test_time": float(tk),
            "load_n": float(load[k]) if k >= load_from else None, "extensometer": ext,
            "points": {"x": [], "y": [], "u": [], "v": [], "zncc": [], "status": []}})
        if events and k == n_frames // 3:
            rec.write_json(EVENTS_TOPIC, host, {"host_time": host, "kind": "mark",
                                                "source": "control", "text": "yield seen"})
        if events and k == n_frames // 2:
            rec.write_json(EVENTS_TOPIC, host, {"host_time": host, "kind": "fault",
                                                "source": "load", "text": "load cable unplugged"})
            rec.write_json(EVENTS_TOPIC, host + 0.05, {"host_time": host + 0.05,
                                                       "kind": "reconnected", "source": "load",
                                                       "text": "load source back after 0.05 s"})
    if events:
        rec.write_json(EVENTS_TOPIC, host + 0.1, {"host_time": host + 0.1, "kind": "stop",
                                                  "source": "daemon", "text": "run stopped"})
    rec.close()
    return SimRun(path=folder, model=m, test_times=t, strain=strain, load_n=load, config=cfg)
