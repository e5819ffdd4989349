"""Merge a UTM controller's own CSV export into a recorded run, on the run's clock.

Many controllers keep their data internally and export a CSV after the test. Its time axis starts
wherever the controller started; strainwatch's run is on the host monotonic clock. The offset
between the two (``host_time = export_time + offset_s``) is found by

- ``load``: matching the export's load against the run's recorded ``/load`` (least squares over the
  overlap, both in newtons: a ramp pins the offset by its values, not only by its shape);
- ``strain``: the offset at which the export's load is best explained as a rising function (of
  any shape) of the run's extensometer strain in ``/results``, for runs recorded without load;
- ``event``: a shared event — a mark in the run's ``/events`` (``strainwatch ctl mark``) and the
  export time at which the same thing happened;
- ``given``: an offset the user knows.

The result goes into a **new file beside the run** (``run.utm.mcap`` for ``run.mcap``): the original
is never touched. It holds the channel ``/utm_export`` (one JSON message per export row, logged at
its host time on the run's clock, so viewers show both files on one timeline), one ``/events``
message describing the import, and the metadata ``strainwatch.clock`` (copied from the run) and
``strainwatch.utm_import`` (method, offset, residual).
"""
from __future__ import annotations

import csv
import enum
import io
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from daemon.events import EventKind
from daemon.mcap_log import EVENTS_TOPIC, LOAD_TOPIC, RESULTS_TOPIC, read_messages, run_files

UTM_EXPORT_TOPIC = "/utm_export"

_FORCE_N = {"n": 1.0, "kn": 1e3, "mn": 1e6, "lbf": 4.4482216152605, "lb": 4.4482216152605,
            "lbs": 4.4482216152605, "kgf": 9.80665, "kip": 4448.2216152605}
_LENGTH_MM = {"mm": 1.0, "m": 1e3, "cm": 10.0, "um": 1e-3, "µm": 1e-3, "in": 25.4,
              "inch": 25.4, "inches": 25.4}
_TIME_S = {"s": 1.0, "sec": 1.0, "ms": 1e-3, "min": 60.0, "h": 3600.0}
_STRAIN = {"": 1.0, "mm/mm": 1.0, "in/in": 1.0, "%": 0.01, "ue": 1e-6, "µε": 1e-6,
           "microstrain": 1e-6}
# the unit tables by column kind, with the option that overrides each
_UNITS = {"time": (_TIME_S, "--time-unit"), "load": (_FORCE_N, "--load-unit"),
          "position": (_LENGTH_MM, "--extension-unit"), "strain": (_STRAIN, None)}

# which header names mean what (lower case, units removed): Bluehill, testXpert (English and
# German) and plain CSV spellings
_NAMES = {
    "time": ("time", "test time", "zeit", "prüfzeit", "elapsed time", "t"),
    "load": ("load", "force", "standard force", "kraft", "standardkraft", "f", "tensile load"),
    "position": ("extension", "position", "crosshead", "displacement", "stroke", "traverse",
                 "standardweg", "deformation", "standard travel", "tensile extension",
                 "grip to grip separation", "traversenweg"),
    "strain": ("strain", "tensile strain", "dehnung"),
}


class AlignMethod(enum.Enum):
    LOAD = "load"
    STRAIN = "strain"
    EVENT = "event"
    GIVEN = "given"


@dataclass(frozen=True)
class UtmExport:
    """The rows of a UTM export in SI-ish lab units: s, N, mm, strain as a ratio."""

    time_s: np.ndarray
    load_n: np.ndarray
    position_mm: np.ndarray | None
    strain: np.ndarray | None
    columns: dict[str, str]
    source: str
    load_unit: str = "n"  # the unit the export's load was read in (lower case), before conversion

    @property
    def sample_period_s(self) -> float:
        return float(np.median(np.diff(self.time_s)))


@dataclass(frozen=True)
class Alignment:
    """``host_time = export_time + offset_s``. ``residual`` is the RMS load mismatch in N (load:
    against the recorded load; strain: about the fitted stress-strain curve), or 0 (event, given); ``overlap_s`` the time both cover;
    (strain: the relative misfit, dimensionless); ``uncertainty_s`` how far the offset can move before the match gets clearly worse (twice the
    mismatch): when it exceeds the sample period, the curves have no feature that pins the
    offset (a straight ramp) and another method is needed."""

    method: AlignMethod
    offset_s: float
    residual: float
    overlap_s: float
    uncertainty_s: float
    detail: str

    def is_ambiguous(self, sample_period_s: float) -> bool:
        return self.uncertainty_s > sample_period_s


def _split_unit(header: str) -> tuple[str, str]:
    """``"Load (kN)"`` -> ``("load", "kn")``; ``"Force [N]"``, ``"Zeit in s"``, ``"load_kN"``."""
    text = header.strip().strip('"').strip()
    m = re.match(r"^(.*?)\s*[\(\[]\s*([^\)\]]*)\s*[\)\]]\s*$", text)
    if m:
        return m.group(1).strip().lower(), m.group(2).strip().lower()
    m = re.match(r"^(.*?)\s+in\s+(\S+)$", text, re.IGNORECASE)
    if m:
        return m.group(1).strip().lower(), m.group(2).strip().lower()
    m = re.match(r"^(.*?)[_ ]([A-Za-z%/µ]+)$", text)
    if m and (m.group(2).lower() in _FORCE_N or m.group(2).lower() in _LENGTH_MM
              or m.group(2).lower() in _TIME_S or m.group(2) == "%"):
        return m.group(1).strip().lower(), m.group(2).lower()
    return text.lower(), ""


def _number(text: str, decimal_comma: bool) -> float:
    text = text.strip().strip('"')
    if decimal_comma:
        text = text.replace(".", "").replace(",", ".") if text.count(",") == 1 and \
            text.count(".") >= 1 else text.replace(",", ".")
    return float(text)


def _unit_cell(cell: str) -> str:
    """A unit row's cell: ``"(kN)"``, ``"[mm]"``, ``"N"`` -> ``"kn"``, ``"mm"``, ``"n"``."""
    return cell.strip().strip('"').strip().strip("()[]").strip().lower()


def _is_number(text: str, decimal_comma: bool) -> bool:
    try:
        _number(text, decimal_comma)
    except ValueError:
        return False
    return True


def _find_header(rows: list[list[str]], wanted: dict[str, str | None]):
    for i, row in enumerate(rows):
        found: dict[str, tuple[int, str, str]] = {}
        for j, cell in enumerate(row):
            name, unit = _split_unit(cell)
            for kind, names in _NAMES.items():
                given = wanted.get(kind)
                hit = (cell.strip().strip('"') == given) if given else name in names
                if hit and kind not in found:
                    found[kind] = (j, unit, cell.strip().strip('"'))
        if "time" in found and "load" in found:
            return i, found
    return None, {}


def read_utm_export(path: str | Path, *, load_unit: str | None = None,
                    extension_unit: str | None = None, time_unit: str | None = None,
                    time_column: str | None = None, load_column: str | None = None) -> UtmExport:
    """Read a controller's CSV export: skip its preamble, find the header, convert the units.

    The header row is the first that names a time and a load column (``Time (s)``, ``Load (kN)``,
    ``Force [N]``, ``Standard force in kN``...); an extension/position and a strain column are
    used when present. A column's unit is in its header or in a unit row right under the header
    (Bluehill: ``"(kN)"``, testXpert: ``"N"``); ``load_unit``, ``extension_unit`` and ``time_unit``
    override it. Loads are converted to N (N, kN, MN, lbf, kgf, kip), lengths to mm (mm, cm, m,
    in), times to s (ms, s, min, h). Comma, semicolon and tab separators and decimal commas are
    recognised.

    Raises
    ------
    ValueError
        Naming the file and what is missing (with the header it did find, if any); a column
        without a unit or with an unknown one, naming the column and the option that gives it.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8-sig", errors="replace")
    lines = [ln for ln in text.splitlines() if ln.strip()]
    wanted = {"time": time_column, "load": load_column}
    # the separator is the one under which a header row appears (decimal commas defeat counting)
    for delimiter in (";", "\t", ","):
        rows = list(csv.reader(io.StringIO("\n".join(lines)), delimiter=delimiter))
        header_at, cols = _find_header(rows, wanted)
        if header_at is not None:
            break
    else:
        raise ValueError(f"{path}: no header row naming a time and a load column (such as "
                         f"'Time (s)' and 'Load (kN)'); give --time-column and --load-column")
    decimal_comma = delimiter != "," and any(
        re.fullmatch(r"\s*-?\d+,\d+\s*", cell) for row in rows[header_at + 1:header_at + 20]
        for cell in row)
    units = {kind: unit for kind, (_, unit, _) in cols.items()}
    # Bluehill and testXpert put the units in a row of their own under the names: "(kN)", "N"
    below = rows[header_at + 1] if header_at + 1 < len(rows) else []
    if below and not any(_is_number(c, decimal_comma) for c in below if c.strip()):
        for kind, (j, _, _) in cols.items():
            if j < len(below) and below[j].strip():
                units[kind] = units[kind] or _unit_cell(below[j])
    data: dict[str, list[float]] = {k: [] for k in cols}
    for row in rows[header_at + 1:]:
        try:
            values = {k: _number(row[j], decimal_comma) for k, (j, _, _) in cols.items()}
        except (ValueError, IndexError):
            continue  # a units row, a blank or a footer line
        for k, v in values.items():
            data[k].append(v)
    if len(data["time"]) < 3:
        raise ValueError(f"{path}: fewer than 3 numeric rows under the header "
                         f"{[c[2] for c in cols.values()]}")
    given = {"time": time_unit, "load": load_unit, "position": extension_unit}

    def factor(kind: str) -> float:
        table, option = _UNITS[kind]
        unit = (given.get(kind) or units[kind]).strip().lower()
        column = cols[kind][2]
        if unit in table:
            return table[unit]
        choices = ", ".join(u for u in table if u)
        if not unit:
            raise ValueError(f"{path}: the {kind} column {column!r} has no unit (none in its "
                             f"header or in a unit row under it); give {option} (one of "
                             f"{choices})")
        raise ValueError(f"{path}: unknown {kind} unit {unit!r} in column {column!r}; "
                         f"use one of {choices}" + (f" (give {option})" if option else ""))

    t = np.asarray(data["time"]) * factor("time")
    load = np.asarray(data["load"]) * factor("load")
    pos = np.asarray(data["position"]) * factor("position") if "position" in cols else None
    strain = np.asarray(data["strain"]) * factor("strain") if "strain" in cols else None
    order = np.argsort(t, kind="stable")
    if np.any(np.diff(t[order]) <= 0):
        keep = np.concatenate([[True], np.diff(t[order]) > 0])
        order = order[keep]
    return UtmExport(t[order], load[order], None if pos is None else pos[order],
                     None if strain is None else strain[order],
                     {k: c[2] for k, c in cols.items()}, str(path),
                     (load_unit or units["load"]).strip().lower())


# a unit is suspected only when the export's peak load is off the run's by more than this factor
# (either way): an export that covers more or less of the test than the run differs by less,
# while kN read as N (1000), lbf as N (4.45) or kgf as N (9.8) differ by more
_PLAUSIBLE_PEAK_RATIO = 2.5


def check_load_scale(export: UtmExport, run_load_n: np.ndarray) -> None:
    """Refuse an export whose load, converted to N, cannot be the load the run recorded.

    The peak loads (99th percentile of the magnitude, so that a spike does not count) are
    compared. Off by more than a factor 2.5, the export's load unit was most probably wrong (its
    header said N where the values are kN, or it had none and the wrong ``--load-unit`` was
    given); the unit that brings the two peaks closest together is named.

    Raises
    ------
    ValueError
        Naming the peaks, the unit the load was most probably in and the option that gives it.
    """
    run_peak = float(np.percentile(np.abs(run_load_n), 99)) if len(run_load_n) else 0.0
    export_peak = float(np.percentile(np.abs(export.load_n), 99))
    if run_peak <= 0.0 or export_peak <= 0.0:
        return  # nothing loaded: no scale to compare
    ratio = export_peak / run_peak
    if 1.0 / _PLAUSIBLE_PEAK_RATIO <= ratio <= _PLAUSIBLE_PEAK_RATIO:
        return
    read_as = export.load_unit if export.load_unit in _FORCE_N else "n"
    # the export's numbers in unit u are export_load / factor(read_as) * factor(u)
    distance = {u: abs(np.log(ratio * f / _FORCE_N[read_as])) for u, f in _FORCE_N.items()
                if u not in ("lb", "lbs")}
    best = min(distance, key=distance.get)
    column = export.columns.get("load", "load")
    told = (f"the export's peak load, {export_peak:.4g} N, is {ratio:.4g} times the run's "
            f"recorded peak, {run_peak:.4g} N (column {column!r} read in {_spelt(read_as)})")
    if distance[best] <= np.log(_PLAUSIBLE_PEAK_RATIO):
        raise ValueError(f"{export.source}: {told}: the export's load looks like "
                         f"{_spelt(best)} read as {_spelt(read_as)}; give --load-unit "
                         f"{_spelt(best)}")
    raise ValueError(f"{export.source}: {told}, and no load unit brings the two together: check "
                     f"that the export is of this run, and give its load unit with --load-unit")


def _spelt(unit: str) -> str:
    """The lab's spelling of a lower-case unit key."""
    return {"n": "N", "kn": "kN", "mn": "MN"}.get(unit, unit)


# --- what the run recorded ------------------------------------------------------------------
@dataclass(frozen=True)
class RunSignals:
    load_t: np.ndarray
    load_n: np.ndarray
    strain_t: np.ndarray
    strain: np.ndarray
    marks: list[tuple[float, str]]
    start_time: float | None
    clock_offset_s: float | None


def read_run_signals(run: str | Path) -> RunSignals:
    """The run's load (on the synchronised clock), extensometer strain, marks and clock offset."""
    load_t, load_n, strain_t, strain, marks, start = [], [], [], [], [], None
    for topic, _, msg in read_messages(run, topics=[LOAD_TOPIC, RESULTS_TOPIC, EVENTS_TOPIC]):
        if topic == LOAD_TOPIC:
            load_t.append(msg.get("sync_time", msg["host_time"]))
            load_n.append(msg["load_n"])
        elif topic == RESULTS_TOPIC:
            ext = msg.get("extensometer") or {}
            if ext.get("strain") is not None and ext.get("status", "converged") == "converged":
                strain_t.append(msg["host_time"])
                strain.append(ext["strain"])
        elif msg.get("kind") == "mark":
            marks.append((msg["host_time"], msg.get("text", "")))
        elif msg.get("kind") == "start" and start is None:
            start = msg["host_time"]
    offset = None
    from mcap.reader import make_reader

    with open(run_files(run)[0], "rb") as f:
        for m in make_reader(f).iter_metadata():
            if m.name == "strainwatch.clock":
                offset = float(m.metadata["monotonic_to_unix_offset_s"])
    lt = np.asarray(load_t, float)
    order = np.argsort(lt, kind="stable")
    st = np.asarray(strain_t, float)
    sorder = np.argsort(st, kind="stable")
    return RunSignals(lt[order], np.asarray(load_n, float)[order], st[sorder],
                      np.asarray(strain, float)[sorder], marks, start, offset)


# --- alignment ------------------------------------------------------------------------------
def _scan(score, lo: float, hi: float, step: float, worse) -> tuple[float, float]:
    """Offset in [lo, hi] minimising ``score`` (a grid at ``step``, then two finer grids), and its
    uncertainty: the farthest offset, near or far, whose score is still better than
    ``worse(best score)`` — wide when the curves have nothing that pins the offset."""
    best = best_value = None
    a, b, h = lo, hi, step
    coarse = None
    for _ in range(3):
        grid = np.arange(a, b + 0.5 * h, h)
        values = np.array([score(o) for o in grid])
        if not np.any(np.isfinite(values)):
            raise ValueError("the export and the run do not overlap enough at any offset; check "
                             "that the export is of this test")
        if coarse is None:
            coarse = (grid, values)
        k = int(np.nanargmin(values))
        best, best_value = float(grid[k]), float(values[k])
        a, b, h = best - h, best + h, h / 20.0
    limit = worse(best_value)
    d = step / 400.0
    while d < step:  # the width of the valley at the optimum, below one coarse step
        sides = [score(best - d), score(best + d)]
        if all(not np.isfinite(v) or v > limit for v in sides):
            break
        d *= 1.25
    grid, values = coarse
    finite = np.isfinite(values)
    as_good = finite & (values <= limit)
    spread = float(np.abs(grid[as_good] - best).max()) if as_good.any() else 0.0
    if as_good.sum() == finite.sum() > 1:
        # every offset that could be scored fits as well: nothing pins the offset, and those
        # that could not be scored (too little overlap) are not excluded either
        spread = max(spread, best - lo, hi - best)
    return best, max(d, spread)


def align_by_load(export: UtmExport, run_t: np.ndarray, run_load_n: np.ndarray, *,
                  min_overlap: float = 0.5) -> Alignment:
    """Offset that best matches the export's load to the run's load (RMS over the overlap).

    Offsets are tried over every position at which at least ``min_overlap`` of the shorter of the
    two records overlap, at the export's sample period, then refined to 1/400 of it.
    """
    if len(run_t) < 3:
        raise ValueError("the run has no recorded load: align by strain, by an event or give "
                         "the offset")
    te, le = export.time_s, export.load_n
    need = min_overlap * min(te[-1] - te[0], run_t[-1] - run_t[0])

    def rms(offset: float) -> float:
        h = te + offset
        inside = (h >= run_t[0]) & (h <= run_t[-1])
        if not inside.any() or h[inside][-1] - h[inside][0] < need:
            return np.nan
        d = le[inside] - np.interp(h[inside], run_t, run_load_n)
        return float(np.sqrt(np.mean(d * d)))

    lo = run_t[0] - te[-1]
    hi = run_t[-1] - te[0]
    # uncertain where the mismatch power is within twice the best (noise included)
    offset, plus_minus = _scan(rms, lo, hi, export.sample_period_s, lambda b: b * np.sqrt(2.0))
    h = te + offset
    inside = (h >= run_t[0]) & (h <= run_t[-1])
    return Alignment(AlignMethod.LOAD, offset, rms(offset), float(np.ptp(h[inside])), plus_minus,
                     f"least-squares match of {int(inside.sum())} export rows to "
                     f"{len(run_t)} recorded load samples")


def _isotonic_residual(x: np.ndarray, y: np.ndarray) -> float:
    """RMS of ``y`` about the best nondecreasing function of ``x`` (pool adjacent violators)."""
    ys = y[np.argsort(x, kind="stable")]
    means: list[float] = []
    sizes: list[int] = []
    for v in ys:
        means.append(float(v))
        sizes.append(1)
        while len(means) > 1 and means[-2] > means[-1]:
            n = sizes[-2] + sizes[-1]
            m = (means[-2] * sizes[-2] + means[-1] * sizes[-1]) / n
            means[-2:], sizes[-2:] = [m], [n]
    fit = np.repeat(means, sizes)
    return float(np.sqrt(np.mean((ys - fit) ** 2)))


def align_by_strain(export: UtmExport, run_t: np.ndarray, run_strain: np.ndarray, *,
                    min_overlap: float = 0.95) -> Alignment:
    """Offset at which the export's load and the run's extensometer strain are best explained as
    rising functions of each other (a stress-strain curve of any shape: isotonic regression both
    ways round, each misfit relative to its signal's spread).

    While the specimen is loaded, load rises with strain; at a wrong offset, load changes while the
    strain stands still (a hold, the slack before the grips bite, a pause) or the reverse, and no
    rising curve fits. Two straight ramps fit at every offset: the result's ``uncertainty_s``
    then spans the whole search and says so. The shorter record must lie inside the longer
    (``min_overlap`` of it), so that a short piece cannot fit by being short. Prefer
    ``load`` or a shared event.
    """
    if len(run_t) < 5:
        raise ValueError("the run has fewer than 5 extensometer results: align by load or event")
    te, le = export.time_s, export.load_n
    need = min_overlap * min(te[-1] - te[0], run_t[-1] - run_t[0])

    def misfit(offset: float) -> float:
        h = run_t - offset  # the run's strain samples on the export clock
        inside = (h >= te[0]) & (h <= te[-1])
        if inside.sum() < 5 or h[inside][-1] - h[inside][0] < need:
            return np.nan
        e, f = run_strain[inside], np.interp(h[inside], te, le)
        # both ways round: load rising at a standing strain, and strain rising at a standing load,
        # are both what a misaligned pair looks like (each relative to its own spread)
        return (_isotonic_residual(e, f) / (f.std() or 1.0)
                + _isotonic_residual(f, e) / (e.std() or 1.0))

    lo, hi = run_t[0] - te[-1], run_t[-1] - te[0]
    offset, plus_minus = _scan(misfit, lo, hi, export.sample_period_s,
                               lambda b: b * np.sqrt(2.0) + 1e-9)
    best = misfit(offset)
    if best == 0.0:
        # a perfect fit: strain and load both rise strictly over the overlap, which any offset
        # with enough overlap shares -- the shape says nothing of the offset
        plus_minus = max(plus_minus, offset - lo, hi - offset)
    # Between two strain samples the load may do anything a rising curve allows: the offset is
    # not pinned closer than half the widest gap between them (a busy machine analyses few
    # frames: beside 6 CPU hogs, 14 strains with gaps up to 1.5 s put the offset 0.28 s off
    # while the score's valley alone said +-0.07 s).
    plus_minus = max(plus_minus, 0.5 * float(np.max(np.diff(run_t))))
    return Alignment(AlignMethod.STRAIN, offset, best,
                     float(min(te[-1] + offset, run_t[-1]) - max(te[0] + offset, run_t[0])),
                     plus_minus,
                     f"load as a rising function of {len(run_t)} extensometer strains")


def align_by_event(export_time_s: float, run_host_time: float, what: str) -> Alignment:
    return Alignment(AlignMethod.EVENT, run_host_time - export_time_s, 0.0, 0.0, 0.0,
                     f"shared event: {what}")


# --- writing --------------------------------------------------------------------------------
def companion_path(run: str | Path) -> Path:
    """``run.mcap`` -> ``run.utm.mcap``; a run folder -> ``FOLDER/run.utm.mcap``."""
    first = run_files(run)[0]
    return first.with_name(first.stem + ".utm.mcap")


def write_companion(out: str | Path, export: UtmExport, alignment: Alignment, *,
                    clock_offset_s: float, run: str | Path) -> int:
    """Write the aligned export to a new MCAP file; returns the number of rows written."""
    from mcap.writer import CompressionType, Writer

    schema = {"type": "object", "title": "strainwatch.UtmExportRow",
              "properties": {"export_time": {"type": "number"}, "host_time": {"type": "number"},
                             "load_n": {"type": "number"},
                             "position_mm": {"type": ["number", "null"]},
                             "strain": {"type": ["number", "null"]}}}
    event_schema = {"type": "object", "title": "strainwatch.Event",
                    "properties": {"host_time": {"type": "number"}, "kind": {"type": "string"},
                                   "source": {"type": "string"}, "text": {"type": "string"}}}
    out = Path(out)
    tmp = out.with_name(out.name + ".part")
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="strainwatch import-utm")
        w.add_metadata("strainwatch.clock", {
            "monotonic_to_unix_offset_s": repr(clock_offset_s),
            "note": "log_time = (host CLOCK_MONOTONIC + offset) * 1e9 (the run's clock)"})
        info = {"source_csv": export.source, "run": str(run), "method": alignment.method.value,
                "offset_s": repr(alignment.offset_s), "residual": repr(alignment.residual),
                "overlap_s": repr(alignment.overlap_s),
                "uncertainty_s": repr(alignment.uncertainty_s), "detail": alignment.detail,
                "columns": json.dumps(export.columns), "rows": str(len(export.time_s))}
        w.add_metadata("strainwatch.utm_import", info)
        sid = w.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
        ch = w.register_channel(UTM_EXPORT_TOPIC, "json", sid)
        eid = w.register_schema(event_schema["title"], "jsonschema",
                                json.dumps(event_schema).encode())
        ech = w.register_channel(EVENTS_TOPIC, "json", eid)

        def log_ns(host: float) -> int:
            return int(round((host + clock_offset_s) * 1e9))

        host = export.time_s + alignment.offset_s
        event: dict[str, Any] = {
            "host_time": float(host[0]), "kind": EventKind.UTM_IMPORT, "source": "import-utm",
            "text": (f"{Path(export.source).name}: {len(host)} rows aligned by "
                     f"{alignment.method.value}, offset {alignment.offset_s:.4f} s")}
        w.add_message(ech, log_time=log_ns(host[0]), publish_time=log_ns(host[0]),
                      data=json.dumps(event).encode(), sequence=0)
        for i in range(len(host)):
            row = {"export_time": float(export.time_s[i]), "host_time": float(host[i]),
                   "load_n": float(export.load_n[i]),
                   "position_mm": None if export.position_mm is None else float(export.position_mm[i]),
                   "strain": None if export.strain is None else float(export.strain[i])}
            t = log_ns(host[i])
            w.add_message(ch, log_time=t, publish_time=t, sequence=i,
                          data=json.dumps(row, separators=(",", ":")).encode())
        w.finish()
    tmp.replace(out)  # the file appears whole or not at all
    return len(host)
