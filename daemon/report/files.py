"""The report's data files: ``results.json``, ``curve.csv`` and a batch's ``summary.csv``."""
from __future__ import annotations

import csv
import json
import math
import re
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from daemon.measurement import json_safe
from daemon.report.analysis import ReportData


def report_version() -> str:
    """The installed strainwatch's version (the one writing the report)."""
    try:
        return version("strainwatch")
    except PackageNotFoundError:
        return "unknown (not installed)"


def results_document(data: ReportData) -> dict:
    """``results.json``: the keys of ``strainwatch results --json`` (the results' ``to_json()``),
    plus ``specimen`` and ``run``."""
    doc = dict(data.results.to_json())
    sp = data.specimen
    info = data.record.info
    doc["specimen"] = {**sp.model_dump(mode="json"), "cross_section_mm2": sp.cross_section_mm2,
                       "description": sp.describe(), "source": data.specimen_source}
    doc["run"] = {"name": info.name, "path": str(info.path), "files": [str(f) for f in info.files],
                  "started": info.started, "recorded_with": info.software_version,
                  "reanalysis": info.reanalysis,
                  "report_version": report_version(),
                  "frames_analysed": data.record.results_total,
                  "curve_points": len(data.record.curve),
                  "contour_instants": [{"label": i.label, "curve_index": i.curve_index,
                                        "frame": int(data.record.curve.frame[i.curve_index])}
                                       for i in data.instants]}
    return json_safe(doc)


def write_results_json(data: ReportData, path: Path) -> None:
    path.write_text(json.dumps(results_document(data), indent=2, allow_nan=False) + "\n",
                    encoding="utf-8")


def write_curve_csv(data: ReportData, path: Path) -> None:
    """One row per analysed frame of the curve; the unit is in each column's name (true_strain
    is a ratio, ln(1 + e)); true stress and strain are empty after the maximum force, where the
    neck makes the strain non-uniform."""
    c = data.record.curve
    # true stress and strain assume a uniform gauge length: up to the maximum force only
    im = data.results.max_force_index
    valid = np.arange(len(c)) <= (im if im is not None else len(c) - 1)
    cols = {"frame": c.frame, "test_time_s": c.test_time_s, "strain_pct": c.strain * 100.0,
            "load_n": c.load_n, "stress_mpa": data.stress_mpa,
            "true_strain": np.where(valid, data.true_strain, np.nan),
            "true_stress_mpa": np.where(valid, data.true_stress_mpa, np.nan)}
    if c.has_transverse:
        cols["transverse_strain_pct"] = c.transverse_strain * 100.0
    fmt = {"frame": "{:d}", "test_time_s": "{:.4f}", "strain_pct": "{:.6f}", "load_n": "{:.4f}",
           "stress_mpa": "{:.5f}", "true_strain": "{:.8f}", "true_stress_mpa": "{:.5f}",
           "transverse_strain_pct": "{:.6f}"}
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(list(cols))
        for k in range(len(c)):
            row = []
            for name, arr in cols.items():
                v = arr[k]
                if name == "frame":
                    row.append(str(int(v)))
                else:
                    row.append(fmt[name].format(float(v)) if math.isfinite(float(v)) else "")
            w.writerow(row)


#: the descriptive columns of summary.csv, before the results'
SUMMARY_LEAD = ["run", "specimen_id", "material", "S0_mm2", "L0_mm"]


def summary_row(doc: dict) -> dict:
    """One specimen's row of ``summary.csv`` from its ``results.json`` document: the run and
    specimen, then each result and its expanded uncertainty (``<key>_u``)."""
    from dic_core.tensile import JSON_KEYS

    sp, run = doc["specimen"], doc["run"]
    row = {"run": run["name"], "specimen_id": sp.get("id") or "", "material": sp.get("material") or "",
           "S0_mm2": sp["cross_section_mm2"], "L0_mm": sp.get("gauge_length_mm")}
    # the results' keys, and any further proof strengths (rp01_mpa, rp1_mpa, ...)
    keys = list(JSON_KEYS) + [k for k in doc if re.fullmatch(r"rp\d+_mpa", k) and k not in JSON_KEYS]
    for k in keys:
        row[k] = doc.get(k)
        row[k + "_u"] = doc.get(k + "_u")
    return row


def write_summary_csv(rows: list[dict], path: Path) -> None:
    """One row per specimen, then the mean and the (sample) standard deviation of each numeric
    column over the specimens that have it."""
    keys: list[str] = list(SUMMARY_LEAD)
    for r in rows:
        keys += [k for k in r if k not in keys]
    numeric = [k for k in keys[len(SUMMARY_LEAD) - 2:]
               if any(isinstance(r.get(k), (int, float)) for r in rows)]

    def stat(fn, k, need):
        vals = [float(r[k]) for r in rows if isinstance(r.get(k), (int, float))
                and math.isfinite(float(r[k]))]
        return fn(vals) if len(vals) >= need else None

    mean = {"run": "mean", **{k: stat(lambda v: float(np.mean(v)), k, 1) for k in numeric}}
    std = {"run": "std", **{k: stat(lambda v: float(np.std(v, ddof=1)), k, 2) for k in numeric}}
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, keys, restval="")
        w.writeheader()
        for r in [*rows, mean, std]:
            w.writerow({k: ("" if v is None else (f"{v:.6g}" if isinstance(v, float) else v))
                        for k, v in r.items()})
