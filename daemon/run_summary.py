"""What a run says about itself: the summary at the end, and the status line every two seconds.

Nothing is lost in silence: frames the camera exposed but never delivered, device faults and
reconnections, gaps in the load and a run that recorded nothing all show here, beside the counts.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daemon.workers import Count, Tally
from drivers.base import FramesLost


@dataclass
class RunSummary:
    mcap_path: Path
    frames_captured: int = 0
    #: frames in the MCAP (after a full disk: those in the sealed file, exactly)
    frames_recorded: int = 0
    frames_analysed: int = 0
    frames_skipped_by_analysis: int = 0
    load_samples: int = 0
    #: load samples in the MCAP (after a full disk: those in the sealed file)
    load_samples_recorded: int = 0
    #: items dropped, by what (added to from several threads)
    dropped: Tally = field(default_factory=Tally)
    #: frames the camera exposed (or shots it was fired for) but never delivered, by cause
    frames_lost: FramesLost = field(default_factory=FramesLost)
    wall_s: float = 0.0
    stop_reason: str = ""
    error: str | None = None
    recording_error: str | None = None
    #: device reconnections (the camera's and the load's threads add to it)
    reconnections: Count = field(default_factory=Count)
    frames_not_recorded_while_stopped: int = 0
    last_strain: float | None = None
    #: a load source was configured (a run without any of its samples recorded has failed)
    expects_load: bool = False
    #: the longest stretch without a load sample while the run went on, s
    longest_load_gap_s: float = 0.0
    #: what the extensometer's marks went through (None: both whole in every frame)
    extensometer: str | None = None
    #: analysed frames the live view drew without their picture to keep to
    #: ``display.picture_rate_hz`` (by design: every frame is in the MCAP)
    view_pictures_thinned: int = 0

    @property
    def restarts(self) -> int:
        """Device reconnections so far."""
        return self.reconnections.value

    def failures(self) -> list[str]:
        """Why this run failed (empty: it did not): the exit code is non-zero with any of these."""
        out = []
        if self.error:
            out.append(self.error)
        if self.recording_error:
            out.append(f"recording failed: {self.recording_error}")
        if self.frames_recorded == 0:
            out.append(f"no frame was recorded ({self.frames_captured} captured"
                       + (f", {self.frames_lost.total} exposed but never delivered"
                          if self.frames_lost.total else "")
                       + "): check the camera, the disk and the messages above")
        if self.expects_load and self.load_samples_recorded == 0:
            out.append(f"no load sample was recorded ({self.load_samples} arrived): check the "
                       "load source's port, baud rate and profile (strainwatch check -c CONFIG)")
        return out


def summary_text(s: RunSummary, extra: dict[str, Any] | None = None) -> str:
    lines = [f"stopped: {s.stop_reason or 'stop requested'} after {s.wall_s:.1f} s",
             f"frames: {s.frames_captured} captured, {s.frames_recorded} recorded, "
             f"{s.frames_analysed} analysed ({s.frames_skipped_by_analysis} skipped by the analysis)",
             f"load samples: {s.load_samples}"
             + (f" ({s.load_samples_recorded} recorded)" if s.load_samples_recorded != s.load_samples
                else "")]
    if s.frames_lost.total:
        lines.append(f"FRAMES LOST before delivery (exposed by the camera, never received): "
                     f"{s.frames_lost.text()}")
    if s.longest_load_gap_s >= 1.0:
        lines.append(f"longest time without load: {s.longest_load_gap_s:.1f} s (frames in it "
                     "carry no load: load_method no_load)")
    if s.frames_not_recorded_while_stopped:
        lines.append(f"frames not recorded while recording was stopped (ctl stop): "
                     f"{s.frames_not_recorded_while_stopped}")
    if s.restarts:
        lines.append(f"device reconnections: {s.restarts} (the gaps are events in the log)")
    if any(s.dropped.values()):
        lines.append(f"DROPPED: {s.dropped}")
    if s.view_pictures_thinned:
        lines.append(f"live view: {s.view_pictures_thinned} frames drawn without their picture "
                     "(display.picture_rate_hz; every frame is in the MCAP)")
    if s.extensometer:
        lines.append(f"EXTENSOMETER: {s.extensometer}")
    if s.last_strain is not None:
        lines.append(f"final extensometer strain: {100 * s.last_strain:.3f} %")
    for k, v in (extra or {}).items():
        lines.append(f"{k}: {v}")
    if s.recording_error:
        lines.append(f"RECORDING FAILED: {s.recording_error} (the MCAP holds what came before it)")
    if s.error:
        lines.append(f"ERROR: {s.error}")
    for reason in s.failures():
        if reason not in (s.error, f"recording failed: {s.recording_error}"):
            lines.append(f"FAILED: {reason}")
    return "\n".join(lines)


def status_line(st: dict[str, Any]) -> str:
    """The one-line status printed every two seconds (``st``: :meth:`Run.status`)."""
    parts = [f"t={st['uptime_s']:6.1f}s", f"frames {st['frames_captured']}",
             f"recorded {st['frames_recorded']}", f"analysed {st['frames_analysed']}",
             f"skipped {st['frames_skipped_by_analysis']}", f"loads {st['load_samples']}"]
    if st["load_n"] is not None:
        parts.append(f"load {st['load_n'] - st['tare_n']:9.1f} N")
    if st["strain"] is not None:
        parts.append(f"strain {100 * st['strain']:7.3f} %")
    lost = st.get("frames_lost", {}).get("total", 0)
    if lost:
        parts.append(f"LOST {lost} frames")
    if st.get("no_load_s") is not None:
        parts.append(f"NO LOAD for {st['no_load_s']:.0f} s")
    if not st["recording"]:
        parts.append("NOT RECORDING")
    if st.get("restarts"):
        parts.append(f"restarts {st['restarts']}")
    if any(st["dropped"].values()):
        parts.append(f"dropped {st['dropped']}")
    return "  ".join(parts)
