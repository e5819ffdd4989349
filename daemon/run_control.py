"""What ``strainwatch ctl`` asks of a running test (:class:`RunControl`): its status, a tare, a new
reference, a mark, the recording switched, a snapshot of the last analysed frame.

The requests come from the control socket's thread; the tare and the reference request are read
by the tracker, so each is one attribute written whole or an :class:`threading.Event`.
"""
from __future__ import annotations

import json
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from daemon.control_messages import ControlCommand, ControlReply, ControlRequest
from daemon.events import EventKind
from daemon.log_images import encode_image
from daemon.measurement import FrameMeasurement
from daemon.tare_guard import StrainHistory, loading_under_way
from drivers.base import Frame

__all__ = ["RunControl"]


class RunControl:
    """Answers the control requests of one run and holds what they change.

    Parameters
    ----------
    capacity_n : float or None
        The load cell's capacity (a tare above a small part of it while straining is refused).
    last : dict
        The run's last ``"load"`` (N) and ``"strain"``, kept by its threads.
    event : callable
        ``event(kind, source, text)``: logs an event of the run.
    status : callable
        ``status()``: the run's status now.
    recording_error : callable
        ``recording_error()``: why the recording stopped, None while it records.
    set_recording : callable
        ``set_recording(on)``: asks the recorder to open or close a segment.
    out_dir : Path
        The run's folder (snapshots go to its ``snapshots`` folder).
    """

    def __init__(self, *, capacity_n: float | None, last: dict[str, float | None],
                 event: Callable[[EventKind, str, str], None],
                 status: Callable[[], dict[str, Any]],
                 recording_error: Callable[[], str | None],
                 set_recording: Callable[[bool], None], out_dir: Path) -> None:
        self.capacity_n = capacity_n
        self.last = last
        self.event = event
        self.status = status
        self.recording_error = recording_error
        self.set_recording = set_recording
        self.out_dir = out_dir
        #: the load the user tared (N), subtracted from every load measured after it
        self.tare_n = 0.0
        #: is the specimen being strained? (ctl tare)
        self.strains = StrainHistory()
        #: the next analysed frame becomes the reference (ctl reference)
        self.reference_requested = threading.Event()
        #: the last analysed frame and its measurement (ctl snapshot)
        self.last_frame: tuple[Frame, FrameMeasurement] | None = None

    def answer(self, request: ControlRequest) -> ControlReply:
        """Answer one control request (called from the control socket's thread)."""
        cmd = request.command
        if cmd is ControlCommand.STATUS:
            return ControlReply(ok=True, status=self.status())
        if cmd is ControlCommand.TARE:
            if self.last["load"] is None:
                return ControlReply.refused("no load sample yet: nothing to tare")
            busy = loading_under_way(self.last["load"], capacity_n=self.capacity_n,
                                     strain_rate_per_s=self.strains.rate_per_s())
            if busy is not None and not request.force:
                return ControlReply.refused(busy.refusal())
            self.tare_n = float(self.last["load"])
            self.event(EventKind.TARE, "control", f"load tared at {self.tare_n:.3f} N"
                       + ("" if busy is None else f" (forced: {busy.summary()})"))
            return ControlReply(ok=True, tare_n=self.tare_n)
        if cmd is ControlCommand.REFERENCE:
            self.reference_requested.set()
            return ControlReply(ok=True, text="the next analysed frame becomes the reference")
        if cmd is ControlCommand.MARK:
            text = (request.text or "").strip()
            if not text:
                return ControlReply.refused('mark needs a text: strainwatch ctl mark "yield seen"')
            self.event(EventKind.MARK, "control", text)
            return ControlReply(ok=True)
        if cmd in (ControlCommand.START, ControlCommand.STOP):
            failed = self.recording_error()
            if failed is not None:
                return ControlReply.refused(f"recording failed earlier: {failed}")
            on = cmd is ControlCommand.START
            self.set_recording(on)
            return ControlReply(ok=True, text=f"recording {'starts' if on else 'stops'}")
        if cmd is ControlCommand.SNAPSHOT:
            last = self.last_frame
            if last is None:
                return ControlReply.refused("no frame analysed yet")
            frame, result = last
            folder = self.out_dir / "snapshots"
            folder.mkdir(exist_ok=True)
            stem = folder / f"frame-{frame.index:06d}"
            stem.with_suffix(".png").write_bytes(encode_image(frame.image, "png"))
            stem.with_suffix(".json").write_text(json.dumps(result.to_json(), indent=1))
            self.event(EventKind.SNAPSHOT, "control", f"saved {stem}.png")
            return ControlReply(ok=True, files=(f"{stem}.png", f"{stem}.json"))
        raise AssertionError(f"a control command without an answer: {cmd}")  # ControlCommand grew
