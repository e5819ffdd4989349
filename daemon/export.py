"""Export a recorded run: a per-frame CSV table and the frames as image files.

A damaged or hostile log is exported as far as it can be read: every problem (a damaged chunk, a
message that does not decode, a result without its keys, a frame whose format is not an image
format) is reported as one :class:`~daemon.mcap_read.ReadProblem` and skipped.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from daemon.log_images import LoggedImage
from daemon.mcap_log import (EVENTS_TOPIC, IMAGE_TOPIC, RESULTS_TOPIC, ProblemKind, ReadProblem,
                             log_time_text, read_messages)
from daemon.replay import run_config

#: The per-frame table; the unit is in each column's name (strains in %, as in the report's
#: curve.csv). ``stress_mpa`` needs the run's ``specimen:``; one ``dots_A_B_strain_pct`` column
#: per dot pair of the run's config; ``marks``: the texts of the marks (``ctl mark``) made since
#: the row before (the last row takes those after it), joined by " | ".
CSV_COLUMNS = ["frame", "test_time_s", "host_time_s", "device_time_s", "load_n", "stress_mpa",
               "load_method", "crosshead_mm", "extensometer_strain_pct", "extensometer_length_px",
               "points_converged", "points_total"]


#: Image file formats a frame is written in (a foxglove.CompressedImage frame's own ``format``; a
#: RawImage frame becomes a lossless PNG) -> file extension and the bytes such a file starts
#: with. Anything else is refused: the format names the file.
IMAGE_FORMATS = {"png": ("png", (b"\x89PNG\r\n\x1a\n",)), "jpeg": ("jpg", (b"\xff\xd8\xff",)),
                 "jpg": ("jpg", (b"\xff\xd8\xff",)),
                 "tiff": ("tiff", (b"II*\x00", b"MM\x00*")), "webp": ("webp", (b"RIFF",))}


@dataclass
class ExportCounts:
    """What an export wrote, and the problems met (each skipped, the rest still exported)."""

    rows: int = 0
    images: int = 0
    problems: list[ReadProblem] = field(default_factory=list)
    #: the image files written (names)
    written: set[str] = field(default_factory=set)


def _pct(ratio):
    return None if ratio is None else float(f"{100.0 * ratio:.10g}")


def _number(r: dict, key: str, bad: list[str]):
    v = r.get(key)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        bad.append(key)
        return None
    return v


def pair_column(a, b) -> str:
    return f"dots_{a}_{b}_strain_pct"


def result_row(r: dict, *, area_mm2: float | None = None,
               pairs: list[tuple[int, int]] = ()) -> tuple[dict | None, list[str]]:
    """The CSV row of one ``/results`` message and the keys that were missing or malformed
    (None if it has no usable frame number: such a row cannot be placed). ``area_mm2``: the
    specimen's cross-section (stress); ``pairs``: the dot pairs whose strains get a column."""
    bad: list[str] = []
    frame = r.get("frame")
    if isinstance(frame, bool) or not isinstance(frame, int):
        return None, ["frame"]
    for key in ("test_time", "host_time"):
        if key not in r:
            bad.append(key)
    ext = r.get("extensometer")
    if ext is not None and not isinstance(ext, dict):
        bad.append("extensometer")
    ext = ext if isinstance(ext, dict) else {}
    points = r.get("points")
    status = points.get("status") if isinstance(points, dict) else None
    if not (isinstance(status, list) and all(isinstance(s, str) for s in status)):
        bad.append("points.status")
        status = None
    method = r.get("load_method")
    load = _number(r, "load_n", bad)
    row = {"frame": frame, "test_time_s": _number(r, "test_time", bad),
           "host_time_s": _number(r, "host_time", bad),
           "device_time_s": _number(r, "device_time", bad), "load_n": load,
           "stress_mpa": None if load is None or not area_mm2 else float(f"{load / area_mm2:.10g}"),
           "load_method": method if isinstance(method, str) else None,
           "crosshead_mm": _number(r, "position_mm", bad),
           "extensometer_strain_pct": _pct(_number(ext, "strain", bad)),
           "extensometer_length_px": _number(ext, "length_px", bad),
           "points_converged": None if status is None else sum(s == "converged" for s in status),
           "points_total": None if status is None else len(status)}
    if pairs:
        found = r.get("dot_pairs")
        strains = {}
        if isinstance(found, list):
            for q in found:
                if isinstance(q, dict) and (q.get("a"), q.get("b")) in pairs:
                    strains[(q["a"], q["b"])] = _pct(_number(q, "strain", bad))
        elif found is not None:
            bad.append("dot_pairs")
        for a, b in pairs:
            row[pair_column(a, b)] = strains.get((a, b))
    return row, bad


def frame_file_name(index: int, fmt: str) -> str | None:
    """``frame_000012.png`` (the frame's number, as in the CSV's ``frame`` column) for a known
    image format, None for anything else."""
    known = IMAGE_FORMATS.get(fmt.lower()) if isinstance(fmt, str) else None
    return None if known is None else f"frame_{index:06d}.{known[0]}"


class FrameNumbers:
    """The frame number of each recorded image: the ``frame`` of the result logged at the same
    time (the analysed frames), else one more than the image before it (frames the analysis
    skipped; images before the first result count from 0)."""

    def __init__(self) -> None:
        self._times: list[int] = []
        self._frames: list[int] = []
        self._sorted: tuple[np.ndarray, np.ndarray] | None = None
        self._last: int | None = None

    def add(self, log_ns: int, frame: int) -> None:
        self._times.append(log_ns)
        self._frames.append(frame)

    def next(self, log_ns: int) -> int:
        """The number of the next image (images come in log-time order)."""
        if self._sorted is None:
            order = np.argsort(np.asarray(self._times, dtype=np.int64), kind="stable")
            self._sorted = (np.asarray(self._times, dtype=np.int64)[order],
                            np.asarray(self._frames, dtype=np.int64)[order])
        times, frames = self._sorted
        k = int(np.searchsorted(times, log_ns))
        if k < len(times) and times[k] == log_ns:
            self._last = int(frames[k])
        else:
            self._last = 0 if self._last is None else self._last + 1
        return self._last


def export_run(mcap: Path, *, csv_path: Path | None = None, frames_dir: Path | None = None,
               progress: Callable[[int], None] | None = None,
               on_problem: Callable[[ReadProblem], None] | None = None) -> ExportCounts:
    """Write the CSV and/or frame images of ``mcap``; return what was written and the problems.

    The CSV has a row per analysed frame (:data:`CSV_COLUMNS`, the dot pairs' columns and
    ``marks``); an image is named by its frame's number (:class:`FrameNumbers`), so that
    ``frame_000012.png`` is the CSV's row ``frame`` 12.

    Raises
    ------
    ValueError
        If there is nothing to export, or ``mcap`` is not an MCAP log at all.
    FileNotFoundError
        If ``mcap`` does not exist.
    """
    if csv_path is None and frames_dir is None:
        raise ValueError("nothing to export: give --csv OUT.csv and/or --frames DIR")
    counts = ExportCounts()
    told: set[tuple] = set()

    def problem(p: ReadProblem) -> None:  # the passes read the same damaged records: once
        key = (p.file, p.offset, p.detail)
        if key not in told:
            told.add(key)
            counts.problems.append(p)
            if on_problem is not None:
                on_problem(p)

    config = run_config(mcap, problem)
    area = config.specimen.cross_section_mm2 if config is not None and config.specimen else None
    pairs = [tuple(p) for p in config.tracking.dots.pairs] \
        if config is not None and config.tracking.dots is not None else []
    numbers = FrameNumbers()
    n = 0

    def ticked() -> None:
        nonlocal n
        n += 1
        if progress is not None and n % 100 == 0:
            progress(n)

    # the table (and the frame numbers of the analysed frames), then the images
    csv_file = open(csv_path, "w", newline="", encoding="utf-8") if csv_path else None
    try:
        writer = None
        if csv_file:
            writer = csv.DictWriter(csv_file, [*CSV_COLUMNS, *(pair_column(*p) for p in pairs),
                                               "marks"])
            writer.writeheader()
        held: dict | None = None  # a row waits for the marks made before the next one
        marks: list[str] = []
        for topic, log_ns, msg in read_messages(mcap, [RESULTS_TOPIC, EVENTS_TOPIC],
                                                on_problem=problem):
            ticked()
            if topic == EVENTS_TOPIC:
                if isinstance(msg, dict) and msg.get("kind") == "mark":
                    marks.append(str(msg.get("text", "")))
                continue
            where = f"the {topic} message at log time {log_time_text(log_ns)}"
            row, bad = result_row(msg, area_mm2=area, pairs=pairs)
            if bad:
                problem(ReadProblem(Path(mcap), None, ProblemKind.BAD_MESSAGE,
                                    f"{where} lacks or garbles {', '.join(bad)}",
                                    "its row is skipped" if row is None
                                    else "those cells are left empty"))
            if row is None:
                continue
            numbers.add(log_ns, row["frame"])
            if writer is not None:
                if held is not None:
                    writer.writerow(held)
                held, marks = {**row, "marks": " | ".join(marks) or None}, []
                counts.rows += 1
        if held is not None:
            if marks:  # made after the last analysed frame
                held["marks"] = " | ".join(filter(None, [held["marks"], *marks]))
            writer.writerow(held)
    finally:
        if csv_file:
            csv_file.close()
    if frames_dir is not None:
        frames_dir.mkdir(parents=True, exist_ok=True)
        root = frames_dir.resolve()
        for topic, log_ns, msg in read_messages(mcap, [IMAGE_TOPIC], on_problem=problem):
            ticked()
            _write_frame(msg, numbers.next(log_ns), frames_dir, root, counts,
                         f"the {topic} message at log time {log_time_text(log_ns)}", Path(mcap),
                         problem)
    return counts


def _write_frame(image: LoggedImage, frame: int, frames_dir: Path, root: Path,
                 counts: ExportCounts, where: str, mcap: Path,
                 problem: Callable[[ReadProblem], None]) -> None:
    data, fmt = image.image_file()
    name = frame_file_name(frame, fmt)
    if name is None:  # the format names the file: "../x" or "png/../../x" must go nowhere
        problem(ReadProblem(mcap, None, ProblemKind.BAD_MESSAGE,
                            f"{where} has image format {fmt[:40]!r}, not one of "
                            f"{', '.join(IMAGE_FORMATS)}", "that frame is not written"))
        return
    if not data.startswith(IMAGE_FORMATS[fmt.lower()][1]):
        problem(ReadProblem(mcap, None, ProblemKind.BAD_MESSAGE,
                            f"{where} says {fmt[:10]} but its bytes are not a "
                            f"{fmt[:10]} image", "that frame is not written"))
        return
    target = frames_dir / name
    if target.resolve().parent != root:  # defence in depth: only ever directly in frames_dir
        problem(ReadProblem(mcap, None, ProblemKind.BAD_MESSAGE,
                            f"{where} would be written outside {frames_dir}", "not written"))
        return
    if name in counts.written:  # a damaged log's frame numbers: never overwrite a frame
        problem(ReadProblem(mcap, None, ProblemKind.BAD_MESSAGE,
                            f"{where} is a second image numbered {frame}", "it is not written"))
        return
    target.write_bytes(data)
    counts.written.add(name)
    counts.images += 1
