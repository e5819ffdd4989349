"""Reading a recorded run for its report: the metadata, the per-frame curve, the events, frames.

A run is a ``run.mcap`` or a folder of segments (``daemon.mcap_log.run_files``). The curve is the
per-frame pairs of extensometer strain and load of ``/results`` where both are present; frames
(``/camera/image``) are matched to results by log time, which the daemon writes equal (a
result's ``host_time`` is its frame's exposure stamp).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import yaml

from daemon.config import ConfigError, RunConfig, parse_config
from daemon.mcap_log import (EVENTS_TOPIC, IMAGE_TOPIC, RESULTS_TOPIC, McapFileError, ReadProblem,
                             read_messages, read_metadata, run_files)
from daemon.log_images import LoggedImage
from drivers.image_files import ImageFileError


class ReportError(ValueError):
    """A run cannot be reported on; the message names the problem and what to do."""


@dataclass(frozen=True)
class RunInfo:
    """What the run's metadata says about it (``strainwatch.*`` records of the first segment)."""

    path: Path
    files: tuple[Path, ...]
    software_version: str | None
    started: str | None
    config_yaml: str | None
    config: RunConfig | None
    #: why ``config`` is None although ``config_yaml`` is there (an older or edited config)
    config_problem: str | None
    devices: dict[str, dict | str]
    calibration: dict[str, str] | None
    simulation: dict | None
    #: ``strainwatch.reanalysis`` of a run made by ``strainwatch reanalyze``: its source run,
    #: where its settings came from, when and with what it was analysed (None: a live run)
    reanalysis: dict[str, str] | None = None

    @property
    def name(self) -> str:
        """The run's name: its folder's name, or the file's stem for a lone .mcap."""
        return self.path.name if self.path.is_dir() else self.path.stem


@dataclass(frozen=True)
class RunEvent:
    """One ``/events`` record, with its test time (s from the run's start)."""

    test_time_s: float
    kind: str
    source: str
    text: str


@dataclass(frozen=True)
class Curve:
    """The analysed frames that have both strain and load, in frame order.

    ``strain`` and ``transverse_strain`` are ratios (NaN where the latter is absent); ``log_ns``
    is the log time of the frame's result, equal to its image's.
    """

    frame: np.ndarray
    test_time_s: np.ndarray
    log_ns: np.ndarray
    strain: np.ndarray
    load_n: np.ndarray
    transverse_strain: np.ndarray

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def has_transverse(self) -> bool:
        return bool(np.isfinite(self.transverse_strain).any())


@dataclass(frozen=True)
class RunRecord:
    """A run, read for its report."""

    info: RunInfo
    curve: Curve
    events: tuple[RunEvent, ...]
    #: log time of the first analysed frame (the DIC reference), whether or not it is on the curve
    reference_log_ns: int | None
    results_total: int
    results_without_strain: int
    results_without_load: int
    #: damage found while reading (each skipped, with what it lost): the report says so
    problems: tuple[str, ...] = ()


def _json_or_text(s: str):
    try:
        return json.loads(s)
    except (TypeError, ValueError):
        return s


def read_info(path: str | Path) -> RunInfo:
    """The run's metadata; :class:`ReportError` if it is not a readable run."""
    path = Path(path)
    try:
        files = run_files(path)
    except FileNotFoundError as err:
        raise ReportError(str(err)) from None
    try:
        md = read_metadata(files[0], on_problem=lambda p: None)  # damage: read_run reports it
    except McapFileError as err:
        raise ReportError(f"{err}; if the run was cut off, try `strainwatch recover {files[0]}` "
                          "first") from None
    run = md.get("strainwatch.run", {})
    config_yaml = run.get("config_yaml")
    config = problem = None
    if config_yaml:
        try:
            config = parse_config(yaml.safe_load(config_yaml), source="the run's config")
        except (ConfigError, yaml.YAMLError) as err:
            problem = str(err)
    devices = {k: _json_or_text(v) for k, v in md.get("strainwatch.devices", {}).items()}
    sim = md.get("strainwatch.simulation")
    return RunInfo(path=path, files=tuple(files), software_version=run.get("software_version"),
                   started=run.get("started"), config_yaml=config_yaml, config=config,
                   config_problem=problem, devices=devices,
                   calibration=md.get("strainwatch.calibration"),
                   simulation=_json_or_text(sim["rig"]) if sim and "rig" in sim else None,
                   reanalysis=md.get("strainwatch.reanalysis"))


def _num(x) -> float:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else float("nan")


def read_run(path: str | Path) -> RunRecord:
    """Read the metadata, the curve and the events of a run (frames are read later, on demand)."""
    info = read_info(path)
    rows: list[tuple] = []
    events: list[tuple[float, dict]] = []
    t_start = start_event = None
    reference_ns = None
    total = no_strain = no_load = 0
    problems: list[ReadProblem] = []
    try:
        for topic, log_ns, msg in read_messages(info.path, [RESULTS_TOPIC, EVENTS_TOPIC],
                                                on_problem=problems.append):
            if topic == EVENTS_TOPIC:
                events.append((float(msg.get("host_time", log_ns * 1e-9)), msg))
                if msg.get("kind") == "start" and start_event is None:
                    start_event = float(msg["host_time"])
                continue
            total += 1
            if reference_ns is None:
                reference_ns = log_ns
            ext = msg.get("extensometer") or {}
            strain = _num(ext.get("strain"))
            load = _num(msg.get("load_n"))
            no_strain += not np.isfinite(strain)
            no_load += not np.isfinite(load)
            if t_start is None:  # the daemon's test time is host time less the run's start
                t_start = float(msg["host_time"]) - float(msg["test_time"])
            if np.isfinite(strain) and np.isfinite(load):
                rows.append((int(msg["frame"]), float(msg["test_time"]), log_ns, strain, load,
                             _num(ext.get("transverse_strain"))))
    except McapFileError as err:  # a later segment that is not an MCAP file at all
        raise ReportError(f"{info.path}: {err}") from None
    except (KeyError, TypeError, ValueError) as err:  # a result without its frame or times
        raise ReportError(f"{info.path}: a /results message lacks {err}: not a strainwatch run "
                          "this version can read") from None
    if total == 0 and problems:
        raise ReportError(f"{info.path}: no analysed frame could be read ({problems[0]}); if the "
                          f"run was cut off, try `strainwatch recover {info.files[0]}` first")
    if total == 0:
        raise ReportError(f"{info.path} holds no analysed frames (/results): a report needs the "
                          "extensometer's strain; re-run with tracking.extensometer in the config")
    rows.sort(key=lambda r: r[2])
    cols = list(zip(*rows)) if rows else [()] * 6
    curve = Curve(frame=np.array(cols[0], dtype=np.int64),
                  test_time_s=np.array(cols[1], dtype=float),
                  log_ns=np.array(cols[2], dtype=np.int64), strain=np.array(cols[3], dtype=float),
                  load_n=np.array(cols[4], dtype=float),
                  transverse_strain=np.array(cols[5], dtype=float))
    t0 = t_start if t_start is not None else (start_event or 0.0)
    evs = tuple(RunEvent(test_time_s=t - t0, kind=str(m.get("kind", "")),
                         source=str(m.get("source", "")), text=str(m.get("text", "")))
                for t, m in sorted(events, key=lambda e: e[0]))
    return RunRecord(info=info, curve=curve, events=evs, reference_log_ns=reference_ns,
                     results_total=total, results_without_strain=no_strain,
                     results_without_load=no_load, problems=tuple(str(p) for p in problems))


def frame_pixels(image: LoggedImage, *, name: str = "a frame in the log") -> np.ndarray:
    """A logged frame (raw, PNG or JPEG) as the 2-D grey image it was analysed as (8 or 16 bit);
    a compressed one's size is checked from its header before it is decoded."""
    try:
        return image.pixels(name=name)
    except ImageFileError as err:
        raise ReportError(str(err)) from None


def iter_frames(path: str | Path, wanted: set[int]) -> Iterator[tuple[int, np.ndarray]]:
    """Yield ``(log_ns, grey image)`` of the frames whose log time is in ``wanted``, in log-time
    order; only those frames are decoded."""
    for _topic, log_ns, msg in read_messages(path, [IMAGE_TOPIC], on_problem=lambda p: None):
        if log_ns in wanted:  # (damage was reported once already, by read_run)
            yield log_ns, frame_pixels(msg, name=f"the frame at log time {log_ns}")
