"""The report's words, shared by the HTML and the PDF: the header, the notes on the results, the
devices, the calibration and the events, as plain rows of text."""
from __future__ import annotations

import json
from datetime import datetime

import numpy as np

from daemon.report.analysis import ReportData
from daemon.report.files import report_version

def _date(iso: str | None) -> str:
    if not iso:
        return "not recorded"
    try:
        return datetime.fromisoformat(iso).strftime("%Y-%m-%d %H:%M:%S %Z").strip()
    except ValueError:
        return iso


def _dimensions(sp) -> str:
    if sp.area_mm2 is not None:
        return "cross-section given as an area"
    if sp.diameter_mm is not None:
        return f"round, diameter {sp.diameter_mm:g} mm"
    return f"flat, {sp.width_mm:g} mm × {sp.thickness_mm:g} mm"


def subtitle(data: ReportData) -> str:
    """One line under the title: the specimen and the kind of test."""
    sp = data.specimen
    parts = [p for p in (sp.id, sp.material) if p]
    parts.append(f"{_dimensions(sp)}, S0 = {sp.cross_section_mm2:.4g} mm²"
                 + (f", L0 = {sp.gauge_length_mm:g} mm" if sp.gauge_length_mm else ""))
    return (" · ".join(parts) + " — uniaxial tensile test, non-contact extensometer (digital "
            "image correlation)")


def header_fields(data: ReportData) -> list[tuple[str, str]]:
    """The report's header: what was tested, when, with what."""
    sp = data.specimen
    info = data.record.info
    dims = _dimensions(sp)
    files = ", ".join(f.name for f in info.files)
    return [
        ("Specimen", sp.id or "(no id given)"),
        ("Material", sp.material or "(not given)"),
        ("Dimensions", dims),
        ("Original cross-section S0", f"{sp.cross_section_mm2:.4g} mm²"),
        ("Original gauge length L0", f"{sp.gauge_length_mm:g} mm" if sp.gauge_length_mm
         else "(not given: elongations after fracture not computed)"),
        ("Specimen data from", data.specimen_source),
        ("Date of the test", _date(info.started)),
        ("Run", f"{info.path}" + (f" ({files})" if info.path.is_dir() else "")),
        ("Recorded with", f"strainwatch {info.software_version or '(version not recorded)'}"),
        *_reanalysis_fields(info.reanalysis),
        ("Report by", f"strainwatch {report_version()}, "
                      f"{datetime.now().astimezone().strftime('%Y-%m-%d %H:%M')}"),
        ("Frames analysed", f"{data.record.results_total} ({len(data.record.curve)} with strain "
                            f"and load)"),
    ]


def _reanalysis_fields(re_: dict[str, str] | None) -> list[tuple[str, str]]:
    """The header rows of a re-analysed run: which run its frames came from, analysed how."""
    if not re_:
        return []
    return [("Re-analysis of", re_.get("source", "(source not recorded)")),
            ("Re-analysed", f"{_date(re_.get('analysed'))} with strainwatch "
                            f"{re_.get('software_version', '(version not recorded)')}, settings: "
                            f"{re_.get('settings', '(not recorded)')}")]


def notes(data: ReportData) -> list[str]:
    """Sentences under the results table: how E was fitted, slips, the results' warnings."""
    res = data.results
    out = []
    s = data.stress_mpa
    top = float(np.nanmax(s)) if np.isfinite(s).any() else 0.0
    if len(s) and np.isfinite(s[0]) and top > 0 and s[0] > 0.02 * top:
        first = int(data.record.curve.frame[0])
        why = (f" (frames 0 to {first - 1} were recorded but not analysed live)" if first > 0
               else "; start strainwatch before the machine loads the specimen")
        out.append(f"The record starts under load: {s[0]:.4g} MPa at frame {first}, the first "
                   "analysed frame with strain and load (the strain's reference), so the elastic "
                   f"range before it is missing{why}.")
    fit = res.modulus_fit
    if fit is not None:
        lo, hi = fit.window_mpa
        out.append(f"E is the slope of a straight line fitted to {fit.n_points} points between "
                   f"{lo:.4g} and {hi:.4g} MPa (R² = {fit.r_squared:.5f}"
                   + (", window chosen automatically" if fit.automatic else "") + "); strains of "
                   "the results are measured from where that line crosses zero stress.")
    out.extend(str(w) for w in res.warnings)  # grip slips among them
    for problem in data.record.problems:  # damage in the log: what was skipped, and what it lost
        out.append(f"The log is damaged: {problem}.")
    armed = [e for e in data.record.events if e.kind == "warning" and "under way" in e.text]
    for e in armed:  # the daemon saw loading under way at the reference
        out.append(f"At the reference, {e.text[0].lower()}{e.text[1:]}")
    out.append("Uncertainties are expanded uncertainties U with a coverage factor k = 2 "
               "(about 95 % coverage).")
    return out


def _compact(v) -> str:
    if isinstance(v, (dict, list)):
        s = json.dumps(v, separators=(", ", ": "), default=str)
        return s if len(s) <= 160 else s[:157] + "..."
    return str(v)


def device_rows(data: ReportData) -> list[tuple[str, str, str]]:
    """(device, property, value) of each device in the run's metadata."""
    rows = []
    for dev, desc in data.record.info.devices.items():
        if isinstance(desc, dict):
            for k, v in desc.items():
                if k in ("model", "clock"):  # the simulated rig's internals: in the simulation row
                    continue
                rows.append((dev, k, _compact(v)))
        else:
            rows.append((dev, "", str(desc)))
    sim = data.record.info.simulation
    if isinstance(sim, dict) and "model" in sim:
        rows.append(("simulation", "tensile test model", _compact(sim["model"])))
    return rows


def calibration_lines(data: ReportData) -> list[tuple[str, str]]:
    cal = data.record.info.calibration
    if not cal:
        return [("Calibration", "none: strain from image pixels (a ratio of lengths, so no "
                                "scale is needed; lens distortion and perspective not corrected)")]
    return [("Calibration id", cal.get("id", "(no id)")), ("Calibration file", cal.get("path", "(no path)"))]


def event_rows(data: ReportData) -> list[tuple[str, str, str, str]]:
    """(test time, kind, source, text) of every event of the run."""
    return [(f"{e.test_time_s:.2f}", e.kind, e.source, e.text) for e in data.record.events]
