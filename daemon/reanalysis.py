"""Re-analysis of a recorded run: its logged frames through the tracker again, into a new run.

A run's log keeps every frame (lossless by default), every load sample and every event, so a
test can be measured again later with other settings — another grid, subset, shape function,
extensometer or calibration — without the machine. :func:`reanalyze` writes a **new run folder**
that replay, export, report and results read like any other:

- the frames, copied as they were logged (no re-encoding; raw frames stay raw, PNG or JPEG
  frames keep their bytes), each analysed in order: a recording has no deadline, so none is
  skipped;
- the load samples and the test's events, copied (the events the live analysis derived — the
  tracker's and the extensometer's — are replaced by the new analysis's own);
- at each frame the load the live run found (the same samples, the same tare), or for a frame the
  live run did not analyse, the load interpolated from the logged samples the same way
  (:func:`daemon.load_history.interpolate_load`);
- ``strainwatch ctl reference`` given during the test is honoured at the same frame;
- the metadata of the source (the test's date, devices, simulation, timeline, clock: the log
  times are the source's), the settings it is analysed with (``strainwatch.run``'s config), and
  ``strainwatch.reanalysis``: the source run, where the settings came from, when and with which
  version it was analysed (the report's header says so).

The same settings as a live run that analysed every frame give the live run's results exactly
(the frames are the pixels it measured); run twice, the same output. The live full-field map
(``/field``) is not re-computed. :func:`reanalyze` is a function of files only (no terminal), so
a process pool or a Dask worker runs it as it is (``daemon.commands.reanalyze``).
"""
from __future__ import annotations

import json
import queue
import re
import tempfile
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import yaml

from daemon.config import ConfigError, RunConfig, load_config, parse_config
from daemon.events import Event, EventKind
from daemon.extensometer_watch import ExtensometerWatch
from daemon.load_history import HOLD_PERIODS, LoadAtFrame, LoadMethod, interpolate_load, sample_period
from daemon.mcap_log import (EVENTS_TOPIC, IMAGE_TOPIC, LOAD_TOPIC, RESULTS_TOPIC, McapFileError,
                             McapRecorder, ReadProblem, message_counts, metadata_records,
                             read_messages, run_files)
from daemon.log_images import ImageSchema, LoggedImage
from daemon.measurement import Measurement
from drivers.base import Frame
from drivers.image_files import ImageFileError

__all__ = ["ReanalysisError", "ReanalysisReport", "Settings", "SourceRun", "open_source",
           "reanalyze", "settings_for"]

#: metadata records the re-analysis writes itself rather than copying
_OWN_METADATA = {"strainwatch.run", "strainwatch.clock", "strainwatch.calibration",
                 "strainwatch.reanalysis", "strainwatch.segment"}
#: event sources whose events the live analysis (or an earlier re-analysis) derived: the
#: re-analysis says its own; an earlier re-analysis's "config" event (where it came from) is kept
_ANALYSIS_SOURCES = {"tracker", "extensometer", "reanalysis"}
_NEW_REFERENCE = re.compile(r"^frame (\d+) is the new reference$")
#: frames in a row that fail before the re-analysis gives up (as the live tracker does)
_MAX_FAILURES = 10


class ReanalysisError(ValueError):
    """A run cannot be re-analysed (or not into that folder); the message says why and the fix."""


@dataclass(frozen=True)
class SourceRun:
    """A recorded run to re-analyse: its files and what their metadata says."""

    path: Path
    files: tuple[Path, ...]
    metadata: dict[str, dict[str, str]]
    #: each file's monotonic-to-Unix offset (``strainwatch.clock``): log time -> host time
    clock_offsets: tuple[float, ...]
    #: frames in the log, from the files' summaries (None when a file has none: cut off)
    frames: int | None

    @property
    def name(self) -> str:
        return self.path.name if self.path.is_dir() else self.path.stem

    @property
    def config_yaml(self) -> str | None:
        return self.metadata.get("strainwatch.run", {}).get("config_yaml")


@dataclass(frozen=True)
class Settings:
    """What the frames are analysed with: a run config (its tracking, specimen and calibration)."""

    config: RunConfig
    config_yaml: str
    #: where the settings came from, in words ("the source run's own config", a path)
    origin: str
    mapping: Any = None  # dic_core.plane_mapping.PlaneMapping, or None
    calibration_meta: dict[str, str] | None = None


@dataclass
class ReanalysisReport:
    """What one re-analysis did, in figures."""

    source: Path
    output: Path
    frames: int = 0
    frames_analysed: int = 0
    frames_failed: int = 0
    frames_with_strain: int = 0
    load_samples: int = 0
    events_copied: int = 0
    seconds: float = 0.0
    problems: list[str] = field(default_factory=list)

    @property
    def frames_per_s(self) -> float:
        return self.frames_analysed / self.seconds if self.seconds > 0 else 0.0

    def text(self) -> str:
        lines = [f"re-analysed {self.source} -> {self.output}",
                 f"  frames: {self.frames} in the log, {self.frames_analysed} analysed"
                 + (f", {self.frames_failed} failed (see the events)" if self.frames_failed else "")
                 + f", {self.frames_with_strain} with an extensometer strain",
                 f"  load samples copied: {self.load_samples}; events copied: {self.events_copied}",
                 f"  {self.seconds:.1f} s, {self.frames_per_s:.1f} frames/s"]
        lines += [f"  the log was damaged: {p}" for p in self.problems]
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        return {"source": str(self.source), "output": str(self.output), "frames": self.frames,
                "frames_analysed": self.frames_analysed, "frames_failed": self.frames_failed,
                "frames_with_strain": self.frames_with_strain, "load_samples": self.load_samples,
                "events_copied": self.events_copied, "seconds": round(self.seconds, 3),
                "frames_per_s": round(self.frames_per_s, 3), "problems": self.problems}


def open_source(path: str | Path) -> SourceRun:
    """The run at ``path`` (a run.mcap or a run's folder of segments), checked to be re-analysable.

    Raises
    ------
    ReanalysisError
        Not a run, or a run whose files lack what a re-analysis needs (each case says which).
    """
    path = Path(path)
    try:
        files = tuple(run_files(path))
    except FileNotFoundError as err:
        raise ReanalysisError(f"{path}: {err}") from None
    problems: list[ReadProblem] = []
    offsets = []
    metadata: dict[str, dict[str, str]] = {}
    for i, file in enumerate(files):
        try:
            records = metadata_records(file, on_problem=problems.append)
        except McapFileError as err:
            raise ReanalysisError(f"{file}: {err}") from None
        if i == 0:
            metadata = records
        clock = records.get("strainwatch.clock", {}).get("monotonic_to_unix_offset_s")
        if clock is None:
            raise ReanalysisError(f"{file} has no strainwatch.clock metadata: it was not written "
                                  "by strainwatch run (or was cut off before it; try "
                                  "`strainwatch recover` on it first)")
        offsets.append(float(clock))
    try:
        frames: int | None = message_counts(path).get(IMAGE_TOPIC, 0)
    except ValueError:  # a file without a summary: counted as it is read
        frames = None
    return SourceRun(path, files, metadata, tuple(offsets), frames)


def _calibration_from_text(text: str, where: str):
    from daemon.calibration_file import CalibrationFileError, load_plane_mapping

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "calibration.yaml"
        p.write_text(text, encoding="utf-8")
        try:
            return load_plane_mapping(p)
        except CalibrationFileError as err:
            raise ReanalysisError(f"{where}: {err}") from None


def settings_for(source: SourceRun, config_path: str | Path | None = None) -> Settings:
    """The settings to re-analyse ``source`` with: the config at ``config_path`` (its tracking,
    specimen and calibration; its camera and load sections are not used), else the source run's
    own logged config and calibration."""
    if config_path is not None:
        config_path = Path(config_path)
        try:
            config = load_config(config_path)
        except ConfigError as err:
            raise ReanalysisError(str(err)) from None
        text = config_path.read_text(encoding="utf-8")
        mapping = meta = None
        if config.calibration:
            cal = Path(config.calibration)
            cal = cal if cal.is_absolute() else config_path.parent / cal
            try:
                cal_text = cal.read_text(encoding="utf-8")
            except OSError as err:
                raise ReanalysisError(f"{config_path}: calibration {cal} cannot be read "
                                      f"({err.strerror})") from None
            mapping = _calibration_from_text(cal_text, str(cal))
            meta = {"path": str(cal.resolve()), "id": mapping.calibration_id, "yaml": cal_text}
        return Settings(config, text, str(config_path.resolve()), mapping, meta)
    text = source.config_yaml
    if not text:
        raise ReanalysisError(f"{source.path} does not hold the config it was run with; give the "
                              "settings with -c CONFIG.yaml")
    where = f"the config logged in {source.path}"
    try:
        config = parse_config(yaml.safe_load(text), source=where)
    except (ConfigError, yaml.YAMLError) as err:
        raise ReanalysisError(f"{err}\n(a run recorded by another version of strainwatch: give "
                              "the settings with -c CONFIG.yaml)") from None
    mapping = meta = None
    logged = source.metadata.get("strainwatch.calibration")
    if logged and logged.get("yaml"):
        mapping = _calibration_from_text(logged["yaml"], f"the calibration logged in {source.path}")
        meta = dict(logged)
    elif config.calibration:
        raise ReanalysisError(f"{source.path} was run with calibration {config.calibration} but "
                              "its log does not hold it; give -c CONFIG.yaml with the calibration")
    return Settings(config, text, "the source run's own config", mapping, meta)


@dataclass(frozen=True)
class _LiveResult:
    """What the live run's result for a frame says that does not depend on the analysis."""

    frame: int
    host_time: float
    test_time: float
    device_time: float | None
    load: LoadAtFrame
    tare_n: float


class _LoggedRun:
    """The source's loads, live results and reference changes, read before the frames."""

    def __init__(self, source: SourceRun, problem: Callable[[ReadProblem], None]) -> None:
        ts, fs, xs = [], [], []
        self.live: dict[tuple[int, int], _LiveResult] = {}  # (file, log time ns) -> result
        self.tares: list[tuple[float, float]] = []  # (host time, tare) of the live results
        self.new_reference: set[int] = set()  # frames `ctl reference` made the reference
        for i, file in enumerate(source.files):
            for topic, log_ns, msg in read_messages(file, [LOAD_TOPIC, RESULTS_TOPIC, EVENTS_TOPIC],
                                                    on_problem=problem):
                if not isinstance(msg, dict):
                    continue
                if topic == LOAD_TOPIC and isinstance(msg.get("load_n"), (int, float)):
                    t = msg.get("sync_time", msg.get("host_time"))
                    if isinstance(t, (int, float)):
                        ts.append(float(t))
                        fs.append(float(msg["load_n"]))
                        x = msg.get("position_mm")
                        xs.append(float(x) if isinstance(x, (int, float)) else np.nan)
                elif topic == RESULTS_TOPIC:
                    live = _live_result(msg)
                    if live is not None:
                        self.live[(i, log_ns)] = live
                        self.tares.append((live.host_time, live.tare_n))
                elif topic == EVENTS_TOPIC and msg.get("kind") == EventKind.REFERENCE:
                    m = _NEW_REFERENCE.match(str(msg.get("text", "")))
                    if m and msg.get("source") == "daemon":
                        self.new_reference.add(int(m.group(1)))
        order = np.argsort(np.asarray(ts), kind="stable")
        self.ts = np.asarray(ts, float)[order]
        self.fs = np.asarray(fs, float)[order]
        self.xs = np.asarray(xs, float)[order]
        self.tares.sort()
        self._tare_t = np.array([h for h, _ in self.tares], float)

    def tare_at(self, t: float) -> float:
        """The tare of the latest live result at or before ``t`` (0 before any)."""
        k = int(np.searchsorted(self._tare_t, t, "right"))
        return self.tares[k - 1][1] if k else 0.0

    def load_at(self, t: float) -> LoadAtFrame:
        """The load at host time ``t`` from the logged samples, as the live run finds it."""
        if not len(self.ts):
            return LoadAtFrame(None, None, LoadMethod.NONE, None)
        a, b = np.searchsorted(self.ts, t - 2.0), np.searchsorted(self.ts, t + 3.0)
        ts, fs, xs = self.ts[a:b], self.fs[a:b], self.xs[a:b]
        period = sample_period(ts) if len(ts) >= 3 else sample_period(self.ts[-64:])
        return interpolate_load(ts, fs, xs, t,
                                max_hold_s=None if period is None else HOLD_PERIODS * period)


def _live_result(msg: dict) -> _LiveResult | None:
    try:
        load = msg.get("load_n")
        tare = float(msg.get("tare_n") or 0.0)
        method = LoadMethod(msg.get("load_method", LoadMethod.NONE.value))
        position = msg.get("position_mm")
        device = msg.get("device_time")
        return _LiveResult(int(msg["frame"]), float(msg["host_time"]), float(msg["test_time"]),
                           None if device is None else float(device),
                           LoadAtFrame(None if load is None else float(load) + tare,
                                       None if position is None else float(position), method, None),
                           tare)
    except (KeyError, TypeError, ValueError):
        return None  # a damaged result: the frame's load is found from the samples


@dataclass(frozen=True)
class _LoggedFrame:
    file: int
    log_ns: int
    image: LoggedImage


def _read_ahead(source: SourceRun, problem: Callable[[ReadProblem], None],
                out: queue.Queue, stop: threading.Event) -> None:
    """The reader thread: every message to copy or analyse, frames decoded, in log order (the
    decoding of the next frames runs on the other core while one is measured)."""
    try:
        for i, file in enumerate(source.files):
            for topic, log_ns, msg in read_messages(file, [IMAGE_TOPIC, LOAD_TOPIC, EVENTS_TOPIC],
                                                    on_problem=problem):
                if stop.is_set():
                    return
                if topic == IMAGE_TOPIC:
                    item: Any = _LoggedFrame(i, log_ns, msg)
                    try:
                        image = msg.pixels(name=f"frame at log time {log_ns}")
                    except ImageFileError as err:
                        image = err
                    out.put((item, image))
                else:
                    out.put((topic, log_ns, i, msg))
        out.put(None)
    except BaseException as err:  # said by the consumer, which stops the re-analysis with it
        out.put(err)


def _items(source: SourceRun, problem: Callable[[ReadProblem], None]) -> Iterator[tuple]:
    q: queue.Queue = queue.Queue(maxsize=8)
    stop = threading.Event()
    reader = threading.Thread(target=_read_ahead, args=(source, problem, q, stop),
                              name="reanalysis-reader", daemon=True)
    reader.start()
    try:
        while True:
            item = q.get()
            if item is None:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while reader.is_alive():  # let it see the stop, then let it go
            try:
                q.get(timeout=0.1)
            except queue.Empty:
                pass


def _metadata(source: SourceRun, settings: Settings) -> dict[str, dict[str, str]]:
    """The new run's metadata: the source's (the test's date and devices stay the test's), the
    settings it is analysed with, and where it came from."""
    from daemon.runner import software_version

    meta = {k: v for k, v in source.metadata.items() if k not in _OWN_METADATA}
    src = source.metadata.get("strainwatch.run", {})
    meta["strainwatch.run"] = {**src, "config_yaml": settings.config_yaml}
    if settings.calibration_meta is not None:
        meta["strainwatch.calibration"] = settings.calibration_meta
    meta["strainwatch.reanalysis"] = {
        "source": str(source.path.resolve()),
        "source_files": json.dumps([f.name for f in source.files]),
        "settings": settings.origin,
        "analysed": datetime.now().astimezone().isoformat(),
        "software_version": software_version(),
    }
    return meta


def _output_folder(out_dir: Path):
    from daemon.run_lock import RunFolderError, lock_run_folder

    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise ReanalysisError(f"{out_dir} exists and is not an empty folder: give -o a new folder "
                              "(a re-analysis never writes over a run)")
    try:
        return lock_run_folder(out_dir)
    except RunFolderError as err:
        raise ReanalysisError(str(err)) from None


def reanalyze(source: SourceRun, settings: Settings, out_dir: str | Path, *,
              progress: Callable[[int, int | None], None] | None = None) -> ReanalysisReport:
    """Analyse every frame of ``source`` with ``settings`` into the new run folder ``out_dir``.

    ``progress(frames_done, frames_in_log)`` is called after every frame (the count of the log's
    frames is None for a file without a summary).

    Raises
    ------
    ReanalysisError
        ``out_dir`` is not a new (or empty) folder, or ten frames in a row could not be analysed.
    """
    out_dir = Path(out_dir)
    report = ReanalysisReport(source.path, out_dir)
    problems: list[ReadProblem] = []
    t0 = time.monotonic()
    logged = _LoggedRun(source, problems.append)
    run_start = _float(source.metadata.get("strainwatch.timeline", {}).get("run_start_host_time"))
    lock = _output_folder(out_dir)
    try:
        recorder = McapRecorder(out_dir / "run.mcap", chunk_size=settings.config.recording.chunk_size,
                                image_schema=_frame_schema(source),
                                clock_offset_s=source.clock_offsets[0])
        try:
            for name, data in _metadata(source, settings).items():
                recorder.add_metadata(name, data)
            _Pass(source, settings, logged, recorder, report, run_start, progress).run(
                _items(source, problems.append))
        finally:
            recorder.close()
    finally:
        lock.release()
    report.seconds = time.monotonic() - t0
    report.problems = [str(p) for p in problems]
    return report


def _frame_schema(source: SourceRun) -> ImageSchema:
    """The image schema of the source's first frame, that its frames are copied in (raw when
    none can be read)."""
    frames = read_messages(source.path, [IMAGE_TOPIC], on_problem=lambda p: None)  # told later
    try:
        for _topic, _log_ns, image in frames:
            return image.schema
    except McapFileError:  # a later segment that is not a log: the pass says so
        pass
    finally:
        frames.close()
    return ImageSchema.RAW


def _float(text: str | None) -> float | None:
    try:
        return None if text is None else float(text)
    except ValueError:
        return None


class _Pass:
    """One pass over the source's messages: frames measured, the rest copied, all in log order."""

    def __init__(self, source: SourceRun, settings: Settings, logged: _LoggedRun,
                 recorder: McapRecorder, report: ReanalysisReport, run_start: float | None,
                 progress: Callable[[int, int | None], None] | None) -> None:
        self.source, self.settings, self.logged = source, settings, logged
        self.recorder, self.report, self.progress = recorder, report, progress
        self.run_start = run_start
        self.measurement = Measurement(settings.config.tracking, mapping=settings.mapping)
        self.watch = ExtensometerWatch()
        self.failures = 0
        self.next_index = 0

    def event(self, kind: EventKind, source: str, text: str, host_time: float) -> None:
        self.recorder.write_json(EVENTS_TOPIC, host_time, Event(kind, source, text, host_time).to_json())

    def run(self, items: Iterator[tuple]) -> None:
        said = False
        for item in items:
            if isinstance(item[0], _LoggedFrame):
                frame, image = item
                if not said:  # at the first frame: the run's events before it are copied
                    host = self._host_time(frame)
                    self.event(EventKind.CONFIG, "reanalysis",
                               f"re-analysis of {self.source.path} with {self.settings.origin}", host)
                    said = True
                self._frame(frame, image)
            else:
                self._copy(*item)

    def _host_time(self, f: _LoggedFrame) -> float:
        live = self.logged.live.get((f.file, f.log_ns))
        return live.host_time if live is not None else f.log_ns / 1e9 - self.source.clock_offsets[f.file]

    def _copy(self, topic: str, log_ns: int, file: int, msg: Any) -> None:
        if not isinstance(msg, dict):
            return
        host = msg.get("host_time")
        host = float(host) if isinstance(host, (int, float)) else (
            log_ns / 1e9 - self.source.clock_offsets[file])
        if topic == LOAD_TOPIC:
            self.recorder.write_json(LOAD_TOPIC, host, msg)
            self.report.load_samples += 1
        elif msg.get("source") not in _ANALYSIS_SOURCES or (
                msg.get("source") == "reanalysis" and msg.get("kind") == EventKind.CONFIG):
            self.recorder.write_json(EVENTS_TOPIC, host, msg)
            self.report.events_copied += 1

    def _frame(self, f: _LoggedFrame, image) -> None:
        r = self.report
        r.frames += 1
        live = self.logged.live.get((f.file, f.log_ns))
        index = live.frame if live is not None else self.next_index
        self.next_index = index + 1
        host = self._host_time(f)
        decoded = not isinstance(image, ImageFileError)
        if f.image.schema is self.recorder.image_schema:
            self.recorder.write_image(host, f.image)
        elif decoded:  # a log whose segments were recorded in other formats: its pixels, lossless
            self.recorder.write_image(host, f.image.in_schema(self.recorder.image_schema, image))
        if not decoded:
            self._failed(index, host, f"cannot be decoded: {image}")
        else:
            self._measure(Frame(index, host, image, device_time=None if live is None else
                                live.device_time), live)
        if self.progress is not None:
            self.progress(r.frames, self.source.frames)

    def _measure(self, frame: Frame, live: _LiveResult | None) -> None:
        if frame.index in self.logged.new_reference and frame.index != 0:
            self.measurement.reset()
            self.event(EventKind.REFERENCE, "reanalysis", f"frame {frame.index} is the new "
                       "reference (as in the live run: strainwatch ctl reference)", frame.host_time)
        if live is not None:
            load, tare, test_time = live.load, live.tare_n, live.test_time
        else:
            load, tare = self.logged.load_at(frame.host_time), self.logged.tare_at(frame.host_time)
            test_time = frame.host_time - (self.run_start if self.run_start is not None else 0.0)
        try:
            result = self.measurement.measure(frame, load, test_time=test_time, tare_n=tare)
        except Exception as err:  # one bad frame does not end a re-analysis; ten in a row do
            self._failed(frame.index, frame.host_time, f"{type(err).__name__}: {err}")
            return
        self.failures = 0
        self.report.frames_analysed += 1
        while self.measurement.notes:
            self.event(EventKind.REFERENCE, "tracker", self.measurement.notes.pop(0), frame.host_time)
        if result.extensometer is not None:
            self.report.frames_with_strain += result.extensometer.strain is not None
            self.watch.band_sizes = self.measurement.band_sizes
            for kind, text in self.watch.see(frame.index, result.extensometer):
                self.event(kind, "extensometer", text, frame.host_time)
        self.recorder.write_json(RESULTS_TOPIC, frame.host_time, result.to_json())

    def _failed(self, index: int, host: float, why: str) -> None:
        self.report.frames_failed += 1
        self.failures += 1
        self.event(EventKind.ERROR, "reanalysis", f"frame {index} not analysed: {why}", host)
        if self.failures >= _MAX_FAILURES:
            raise ReanalysisError(f"{self.source.path}: {self.failures} frames in a row could not "
                                  f"be analysed (the last, frame {index}: {why}); the partial "
                                  f"re-analysis is in {self.report.output}")
