"""The events of a run: what kind of thing happened (:class:`EventKind`), and the event itself.

Every event the daemon logs (the ``/events`` channel, the ``/log`` view of it, the live view's
log) has one of these kinds: the daemon's own and those its drivers report from ``events()``. A
kind that is not here cannot be logged (:func:`device_event_kind` refuses it with the fix), so
the channel's schema can list them all (``daemon.log_schemas.EVENT_SCHEMA``) and a reader can
rely on them.

``EventKind`` is a ``str`` enum: its members are the very strings the log held before it, so the
MCAP's JSON and the console text are byte for byte what they were.
"""
from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from typing import Any

__all__ = ["ERROR_KINDS", "WARNING_KINDS", "Event", "EventKind", "UnknownEventKind",
           "device_event_kind"]


class UnknownEventKind(ValueError):
    """A driver reported an event of a kind the daemon does not know."""


class EventKind(enum.StrEnum):
    """What happened. The value is the kind as logged; ``description`` says it in words."""

    # --- the run (the daemon's own) -------------------------------------------------------
    START = "start"
    ARMED = "armed"
    STOP = "stop"
    END = "end"
    REFERENCE = "reference"
    RECORDING = "recording"
    TARE = "tare"
    MARK = "mark"
    SNAPSHOT = "snapshot"
    CONFIG = "config"
    FRAME_TIMES = "frame-times"
    FIELD = "field"
    WARNING = "warning"
    ERROR = "error"
    NO_LOAD = "no-load"
    LOAD_BACK = "load-back"
    RATE = "rate"
    UTM_IMPORT = "utm-import"
    # --- devices (a supervisor's, or a driver's own from events()) ------------------------
    FAULT = "fault"
    RECONNECTED = "reconnected"
    DISCONNECTED = "disconnected"
    FAILED = "failed"
    END_OF_TEST = "end-of-test"
    DROPPED = "dropped"
    LOST = "lost"
    DISCONTINUITY = "discontinuity"
    CONTROL = "control"
    INCOMPLETE = "incomplete"
    IMAGE_SIZE = "image-size"
    PARTIAL = "partial"
    BANNER = "banner"
    GARBAGE = "garbage"
    OVERLONG = "overlong"
    OVERLOAD = "overload"
    DEVICE_ERROR = "device-error"
    UNIT_CHANGE = "unit-change"
    NO_REPLY = "no-reply"
    UNSOLICITED = "unsolicited"
    LATE_REPLY = "late-reply"
    DTR_UNSUPPORTED = "dtr-unsupported"
    QUEUE_OVERFLOW = "queue-overflow"
    PROFILE_MISMATCH = "profile-mismatch"

    @property
    def description(self) -> str:
        """The kind in words (the ``/events`` schema lists them)."""
        return _DESCRIPTIONS[self]


_DESCRIPTIONS: dict[EventKind, str] = {
    EventKind.START: "the run started",
    EventKind.ARMED: "reference settled and load arriving: the test may start",
    EventKind.STOP: "the run stopped, with the reason",
    EventKind.END: "a finite source (a recorded or simulated test) said all",
    EventKind.REFERENCE: "a new reference frame, or the reference frames averaged",
    EventKind.RECORDING: "recording started or stopped (strainwatch ctl start/stop)",
    EventKind.TARE: "the load was tared",
    EventKind.MARK: "a mark set by the operator (strainwatch ctl mark)",
    EventKind.SNAPSHOT: "a frame saved (strainwatch ctl snapshot)",
    EventKind.CONFIG: "the config was reloaded, or a reload refused",
    EventKind.FRAME_TIMES: "where the frames' times come from (EXIF capture times, a stated "
                           "rate, the driver's stamps)",
    EventKind.FIELD: "what the full-field strain map did in the run",
    EventKind.WARNING: "something the operator must look at",
    EventKind.ERROR: "a thread, a frame's analysis or the recording failed",
    EventKind.NO_LOAD: "no load sample for a while: frames carry no load",
    EventKind.LOAD_BACK: "the load arrives again",
    EventKind.RATE: "the load arrives below its configured rate, or is back at it",
    EventKind.UTM_IMPORT: "a testing machine's export aligned to the run (strainwatch import-utm)",
    EventKind.FAULT: "a device failed, or a frame was dropped",
    EventKind.RECONNECTED: "a device came back",
    EventKind.DISCONNECTED: "the load device's port was lost",
    EventKind.FAILED: "a device could not be reopened, or its reader thread failed",
    EventKind.END_OF_TEST: "the simulated testing machine finished its test and hung up",
    EventKind.DROPPED: "camera frames exposed but never delivered",
    EventKind.LOST: "triggered shots that gave no picture",
    EventKind.DISCONTINUITY: "a camera reopened: its frame counter starts again",
    EventKind.CONTROL: "a camera control the camera refused or changed",
    EventKind.INCOMPLETE: "an image file not yet complete (a folder camera waits for it)",
    EventKind.IMAGE_SIZE: "an image of a size other than the earlier frames'",
    EventKind.PARTIAL: "a load line that did not parse (cut by the open or a disconnect)",
    EventKind.BANNER: "lines before the first readable one (the device's boot text)",
    EventKind.GARBAGE: "a load line that did not parse, after readable ones",
    EventKind.OVERLONG: "a load line longer than the profile allows, cut",
    EventKind.OVERLOAD: "the load device reported readings beyond its range",
    EventKind.DEVICE_ERROR: "the load device reported an error",
    EventKind.UNIT_CHANGE: "the load device changed its unit (converted to N)",
    EventKind.NO_REPLY: "a polled load device did not answer, or answers again",
    EventKind.UNSOLICITED: "a reading before the first query (not used)",
    EventKind.LATE_REPLY: "a poll reply after the wait for it (kept, flagged late)",
    EventKind.DTR_UNSUPPORTED: "the serial port cannot set DTR (opened without)",
    EventKind.QUEUE_OVERFLOW: "load samples dropped: nobody read the load queue",
    EventKind.PROFILE_MISMATCH: ("load lines in a row that the profile cannot read, and what they "
                                 "look like"),
}

K = EventKind
#: Kinds a log viewer shows as errors (``/log``, the live view's events panel).
ERROR_KINDS = frozenset({K.ERROR, K.FAILED, K.FAULT})
#: Kinds ``/log`` shows as warnings (any other kind is information).
WARNING_KINDS = frozenset({
    K.WARNING, K.DISCONNECTED, K.NO_REPLY, K.PARTIAL, K.DROPPED, K.LOST, K.DISCONTINUITY,
    K.INCOMPLETE, K.IMAGE_SIZE, K.LATE_REPLY, K.UNSOLICITED, K.UNIT_CHANGE, K.OVERLONG,
    K.DTR_UNSUPPORTED, K.NO_LOAD, K.RATE, K.OVERLOAD, K.PROFILE_MISMATCH, K.GARBAGE, K.BANNER,
    K.DEVICE_ERROR, K.QUEUE_OVERFLOW})
del K


def device_event_kind(kind: str, source: str) -> EventKind:
    """The :class:`EventKind` of a kind a driver reported; :class:`UnknownEventKind` if none is."""
    try:
        return EventKind(kind)
    except ValueError:
        raise UnknownEventKind(
            f"the {source} reported an event of kind {kind!r}, which the daemon does not know; "
            "add it to daemon.events.EventKind (and its description) or have the driver use a "
            "known kind") from None


@dataclass(frozen=True)
class Event:
    """One event, as logged on ``/events``; also a record and view queue item."""

    kind: EventKind
    source: str
    text: str
    host_time: float

    def __post_init__(self) -> None:
        if not isinstance(self.kind, EventKind):
            raise TypeError(f"an event's kind must be an EventKind, not {self.kind!r} "
                            f"({type(self.kind).__name__}); use daemon.events.EventKind")

    @classmethod
    def now(cls, kind: EventKind, source: str, text: str,
            host_time: float | None = None) -> Event:
        """An event stamped ``host_time`` (None: now, on the host's monotonic clock)."""
        return cls(kind, source, text, time.monotonic() if host_time is None else host_time)

    def to_json(self) -> dict[str, Any]:
        """The ``/events`` payload, its keys in the order the log has always had."""
        return {"host_time": self.host_time, "kind": self.kind, "source": self.source,
                "text": self.text}
