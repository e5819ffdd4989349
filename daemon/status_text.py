"""The daemon's status in words: for `strainwatch status` / `ctl status` and the live view's status
panel (the same words in both). ``st`` is :meth:`daemon.pipeline.Run.status`; keys a daemon does
not send are left out, so an older or newer daemon's status still reads."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _num(st: dict, key: str, fmt: str = "{:.1f}") -> str:
    v = st.get(key)
    if not _is_num(v):
        return "?"
    return fmt.format(int(v) if fmt == "{:d}" else v)


def _size(mb) -> str:
    if not _is_num(mb):
        return "unknown"
    return f"{mb / 1000:.1f} GB" if mb >= 1000 else f"{mb:.0f} MB"


#: what the daemon's counters of dropped items mean, in words
_DROPPED = {"view": "live-view updates skipped (the viewer fell behind)",
            "view_images_late": "frames shown without their image (late)",
            "view_images_behind": "frames shown without their image (the viewer was behind)",
            "frames_not_recorded": "FRAMES NOT RECORDED (disk too slow or full)",
            "load_samples": "LOAD SAMPLES NOT RECORDED", "results": "results not recorded",
            "events": "EVENTS NOT RECORDED", "status": "status records skipped"}


def _counts(d, names: dict[str, str] | None = None) -> str:
    if not isinstance(d, dict):
        return "?"
    names = names or {}
    return "; ".join(f"{v} {names.get(k, str(k).replace('_', ' '))}" for k, v in d.items()
                     if v) or "none"


def status_rows(st: dict[str, Any]) -> list[tuple[str, str]]:
    """(topic, what it is now) pairs, in the order a person checks them. Values that are not
    numbers where numbers belong (a damaged log replayed) read as "?"."""
    rows = [("running for", f"{_num(st, 'uptime_s')} s")]
    if st.get("recording"):
        rows.append(("recording", f"yes, into {st.get('segment')}"))
    else:
        rows.append(("recording", "NO (strainwatch ctl start records again)"))
    rows.append(("disk", f"{_size(st.get('disk_free_mb'))} free"))
    rows.append(("frames", f"{_num(st, 'frames_captured', '{:d}')} captured "
                           f"({_num(st, 'frame_rate_hz')} /s), "
                           f"{_num(st, 'frames_recorded', '{:d}')} recorded, "
                           f"{_num(st, 'frames_analysed', '{:d}')} analysed "
                           f"({_num(st, 'frames_skipped_by_analysis', '{:d}')} skipped by the "
                           "analysis)"))
    lost = st.get("frames_lost")
    if isinstance(lost, dict) and _is_num(lost.get("total")) and lost["total"]:
        rows.append(("LOST", f"{lost['total']} frames exposed but never delivered "
                             f"({_counts({k: v for k, v in lost.items() if k != 'total'})})"))
    load, tare = st.get("load_n"), st.get("tare_n") or 0.0
    if not _is_num(load) or not _is_num(tare):
        rows.append(("load", f"no sample yet ({_num(st, 'load_samples', '{:d}')} samples)"))
    else:
        rows.append(("load", f"{load - tare:.1f} N (tare {tare:.1f} N), "
                             f"{_num(st, 'load_samples', '{:d}')} samples "
                             f"({_num(st, 'load_rate_hz')} /s)"))
    if st.get("no_load_s") is not None:
        rows.append(("NO LOAD", f"for {_num(st, 'no_load_s', '{:.0f}')} s"))
    strain = st.get("strain")
    rows.append(("strain", f"{100 * strain:.4f} %" if _is_num(strain) else "none yet"))
    rows.append(("queues", f"record {_num(st, 'queue_record', '{:d}')}, "
                           f"view {_num(st, 'queue_view', '{:d}')} items waiting"))
    if "clock_fit" in st:
        fit = st["clock_fit"]
        a = fit.get("a") if isinstance(fit, dict) else None
        span = fit.get("span_s") if isinstance(fit, dict) else None
        over = f" over {span:.1f} s of samples" if _is_num(span) else ""
        rows.append(("load clock", "time of receipt (no device clock)" if not fit else
                     f"the device's own, mapped onto the host's (rate {a:.6f}{over})"
                     if _is_num(a) else "the device's own"))
    rows.append(("restarts", f"{_num(st, 'restarts', '{:d}')} device reconnection(s)"))
    rows.append(("dropped", _counts(st.get("dropped") or {}, _DROPPED)))
    rows.append(("last error", str(st.get("last_error") or "none")))
    return rows


def status_text(st: dict[str, Any]) -> str:
    """The status as aligned plain-text lines (the terminal)."""
    rows = status_rows(st)
    width = max(len(k) for k, _ in rows) + 2
    return "\n".join(f"{k + ':':<{width}}{v}" for k, v in rows)


def status_panel(st: dict[str, Any]) -> str:
    """The status as short plain-text lines (the live view's status panel: the segment by its
    file name only)."""
    segment = st.get("segment")
    short = {**st, "segment": Path(segment).name} if isinstance(segment, str) else st
    return status_text(short)
