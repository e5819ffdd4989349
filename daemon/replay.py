"""Stream a recorded run (run.mcap) back into Rerun, with the same layout as live.

A damaged or hostile log is replayed as far as it can be read: each problem (damaged chunk,
undecodable message, a result without its keys, a frame too large to decode) is reported as one
:class:`~daemon.mcap_read.ReadProblem` and skipped.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from daemon.config import ConfigError, RunConfig, SpecimenConfig, parse_config
from daemon.field_replay import FieldReplay
from daemon.live_view import LiveView
from daemon.log_images import LoggedImage, encode_image
from daemon.mcap_log import (
    EVENTS_TOPIC,
    FIELD_TOPIC,
    IMAGE_TOPIC,
    LOAD_TOPIC,
    RESULTS_TOPIC,
    STATUS_TOPIC,
    McapFileError,
    ProblemKind,
    ReadProblem,
    log_time_text,
    read_messages,
    read_metadata,
    run_files,
    warn_problem,
)
from dic_core.extensometer_reading import ExtensometerReading
from dic_core.tracking import PointStatus
from drivers.image_files import ImageFileError

#: Frames waiting for their result (or never analysed), and results waiting for their frame:
#: bounded, so a log whose results and frames never match cannot fill the memory.
_HELD_FRAMES = 32
_HELD_FRAME_BYTES = 128 << 20
_HELD_RESULTS = 256


class ReplayError(ValueError):
    """The file is not a strainwatch MCAP that can be replayed; the message says why."""


def _run_start(path: Path, report) -> float | None:
    md = read_metadata(path, on_problem=report).get("strainwatch.timeline", {})
    try:
        t = float(md["run_start_host_time"])
    except (KeyError, ValueError):
        return None
    return t if math.isfinite(t) else None


def run_config(path: Path, report=None) -> RunConfig | None:
    """The run's own config, from its metadata (None without one, or when it no longer reads)."""
    text = read_metadata(path, on_problem=report or warn_problem).get(
        "strainwatch.run", {}).get("config_yaml")
    if not text:
        return None
    try:
        return parse_config(yaml.safe_load(text), source="the run's config")
    except (ConfigError, yaml.YAMLError):
        return None


def run_specimen(path: Path, report=None) -> SpecimenConfig | None:
    """The specimen of the run's own config: its stress-strain view (None without one, or when
    the config no longer reads: load and strain only)."""
    config = run_config(path, report)
    return None if config is None else config.specimen


def _num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _floats(values, n: int | None = None) -> np.ndarray | None:
    if not isinstance(values, list) or (n is not None and len(values) != n):
        return None
    if not all(v is None or _num(v) for v in values):
        return None
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def _points(p) -> tuple | None:
    """(points, u, v, status) of a result's ``points``, or None if they are malformed."""
    if not isinstance(p, dict) or not isinstance(p.get("status"), list):
        return None
    n = len(p["status"])
    cols = [_floats(p.get(k), n) for k in ("x", "y", "u", "v")]
    names = {s.name.lower(): s for s in PointStatus}
    if any(c is None for c in cols) or not all(s in names for s in p["status"]):
        return None
    status = np.array([names[s] for s in p["status"]], dtype=np.int8)
    return np.column_stack(cols[:2]).reshape(-1, 2), cols[2], cols[3], status


def _extensometer(ext) -> ExtensometerReading | None | bool:
    """The extensometer as the live view needs it; False if it is malformed."""
    if ext is None:
        return None
    if not isinstance(ext, dict):
        return False
    ends = [_floats(ext.get(k), 2) for k in ("current_a", "current_b")]
    strain = ext.get("strain")
    if any(e is None or not np.isfinite(e).all() for e in ends) or not (strain is None or _num(strain)):
        return False
    try:
        return ExtensometerReading.from_json(ext)
    except ValueError:
        return False


def _dots(dots, pairs) -> tuple | bool:
    if dots is None:
        return None, None
    ok = isinstance(dots, list) and all(
        isinstance(d, dict) and _num(d.get("x")) and _num(d.get("y")) and "id" in d
        and isinstance(d.get("status"), str) for d in dots)
    ok = ok and (pairs is None or isinstance(pairs, list) and all(
        isinstance(q, dict) and "a" in q and "b" in q and (q.get("strain") is None or _num(q["strain"]))
        for q in pairs))
    return (dots, pairs) if ok else False


def replay(path: Path, rec, *, jpeg_quality: int = 75, progress=None,
           on_problem: Callable[[ReadProblem], None] | None = None) -> dict[str, int]:
    """Log every frame, load, result and event of ``path`` (a run.mcap, or a run's folder of
    segments) to ``rec``; return message counts. Problems go to ``on_problem`` (default: a
    :class:`~daemon.mcap_log.LogReadWarning` each) and are skipped.

    Raises
    ------
    ReplayError
        If ``path`` is missing or is not an MCAP log at all.
    """
    path = Path(path)
    told: set[tuple] = set()

    def report(problem: ReadProblem) -> None:  # the metadata scan and the message scan both see
        key = (problem.file, problem.offset, problem.detail)  # the same damaged records: once
        if key not in told:
            told.add(key)
            (on_problem or warn_problem)(problem)
    try:
        run_files(path)
        t_start = _run_start(path, report)
    except (FileNotFoundError, McapFileError) as err:
        raise ReplayError(str(err)) from None
    view = LiveView(rec, specimen=run_specimen(path, report))
    field = FieldReplay(rec, run_config(path, report))
    counts = {IMAGE_TOPIC: 0, LOAD_TOPIC: 0, RESULTS_TOPIC: 0, EVENTS_TOPIC: 0}
    images: dict[int, LoggedImage] = {}
    pending: dict[int, dict] = {}

    def bad(log_ns: int, what: str, lost: str) -> None:
        report(ReadProblem(path, None, ProblemKind.BAD_MESSAGE,
                           f"the message at log time {log_time_text(log_ns)} {what}", lost))

    def show(log_ns: int, result: dict, image: LoggedImage | None) -> None:
        frame, test_time = result.get("frame"), result.get("test_time")
        if isinstance(frame, bool) or not isinstance(frame, int) or not _num(test_time):
            bad(log_ns, "is a /results message without a usable frame or test_time",
                "that frame is not shown")
            return
        jpeg = None
        if image is not None:
            try:
                # grey, as recorded: a colour or alpha frame would decode to 4 x the memory
                img = image.pixels(name=f"frame {frame}")
                jpeg = encode_image(img, "jpeg", jpeg_quality=jpeg_quality)
            except ImageFileError as err:
                bad(log_ns, f"has an image that is not shown: {err}", "the frame is shown without it")
        pts = _points(result.get("points"))
        ext = _extensometer(result.get("extensometer"))
        dots = _dots(result.get("dots"), result.get("dot_pairs"))
        garbled = (["points"] if pts is None else []) + [
            k for k, v in (("extensometer", ext), ("dots", dots)) if v is False]
        if garbled:
            bad(log_ns, f"is a /results message with malformed {', '.join(garbled)}",
                "those parts are not shown")
        pts = pts or (np.empty((0, 2)), np.empty(0), np.empty(0), np.empty(0, np.int8))
        load_n = result.get("load_n")
        view.frame(frame=frame, test_time=float(test_time), jpeg=jpeg, points=pts[0],
                   u=pts[1], v=pts[2], status=pts[3], extensometer=ext or None,
                   load_n=load_n if _num(load_n) else None,
                   dots=dots[0] if dots else None, dot_pairs=dots[1] if dots else None)

    def one(topic: str, log_ns: int, msg) -> None:
        nonlocal t_start
        counts[topic] = counts.get(topic, 0) + 1
        if topic == IMAGE_TOPIC:
            if log_ns in pending:
                show(log_ns, pending.pop(log_ns), msg)
            else:
                images[log_ns] = msg
                while len(images) > _HELD_FRAMES or (len(images) > 1 and sum(
                        i.nbytes for i in images.values()) > _HELD_FRAME_BYTES):
                    images.pop(next(iter(images)))  # frames that were never analysed
        elif topic == RESULTS_TOPIC:
            if t_start is None and _num(msg.get("host_time")) and _num(msg.get("test_time")):
                t_start = msg["host_time"] - msg["test_time"]
            if log_ns in images:
                show(log_ns, msg, images.pop(log_ns))
            else:
                pending[log_ns] = msg
                while len(pending) > _HELD_RESULTS:  # its frame never came: show it without
                    first = next(iter(pending))
                    show(first, pending.pop(first), None)
        elif topic == LOAD_TOPIC and t_start is not None:
            t = msg.get("sync_time", msg.get("host_time"))
            position = msg.get("position_mm")
            if _num(t) and _num(msg.get("load_n")):
                view.load(t - t_start, msg["load_n"], position if _num(position) else None)
            else:
                bad(log_ns, "is a /load sample without a usable time or load_n", "it is skipped")
        elif topic == FIELD_TOPIC:
            if not field.show(msg):
                bad(log_ns, "is a /field message that does not decode", "it is skipped")
        elif topic == STATUS_TOPIC and t_start is not None:
            if _num(msg.get("host_time")):
                view.status(msg["host_time"] - t_start, msg)
            else:
                bad(log_ns, "is a /status message without host_time", "it is skipped")
        elif topic == EVENTS_TOPIC and t_start is not None:
            if _num(msg.get("host_time")) and isinstance(msg.get("kind"), str):
                view.event(msg["host_time"] - t_start, msg["kind"], str(msg.get("text", "")))
            else:
                bad(log_ns, "is an /events message without host_time or kind", "it is skipped")
        if progress is not None and counts[IMAGE_TOPIC] and topic == IMAGE_TOPIC \
                and counts[IMAGE_TOPIC] % 50 == 0:
            progress(f"replayed {counts[IMAGE_TOPIC]} frames")

    try:
        for topic, log_ns, msg in read_messages(path, on_problem=report):
            one(topic, log_ns, msg)
    except McapFileError as err:  # a later segment of the run that is not an MCAP file
        raise ReplayError(f"{err}; the segments before it were replayed") from None
    for log_ns, result in pending.items():
        show(log_ns, result, None)
    view.draw_curve()  # the final curve and results, as live at the end of the run
    return counts
