"""What the run's queues carry: one small frozen class per kind of item.

The record queue feeds the recorder (the MCAP), the view queue the live view (Rerun). Both
consumers dispatch on the item's type; an item of any other type is :class:`UnexpectedItem`,
reported where the user sees it (never skipped in silence). Events (:class:`daemon.events.Event`)
and full-field updates (:class:`daemon.field_messages.FieldUpdate`) go on both queues as they are.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from daemon.events import Event
from daemon.field_messages import FieldUpdate
from daemon.measurement import FrameMeasurement
from daemon.workers import END, EndOfRun
from drivers.base import Frame, LoadSample

__all__ = ["END", "EndOfRun", "RecordFrame", "RecordItem", "RecordLoad", "RecordMetadata",
           "RecordResult", "SetRecording", "StatusReport", "UnexpectedItem", "ViewDrop",
           "ViewItem", "ViewLoad", "ViewResult", "item_name", "item_stamp"]


class UnexpectedItem(TypeError):
    """A queue's consumer was given an item of a type it does not handle (a defect)."""

    def __init__(self, consumer: str, item: object) -> None:
        super().__init__(f"the {consumer} was given a {type(item).__name__}, which it does not "
                         "handle; this is a defect of strainwatch: please report it with this "
                         "message")
        self.item = item


@dataclass(frozen=True, slots=True)
class RecordFrame:
    """A camera frame, to be written to ``/camera/image`` (every frame is)."""

    frame: Frame

    @property
    def nbytes(self) -> int:
        """The memory it holds while queued: its pixels and the bytes it arrived in."""
        return int(self.frame.image.nbytes) + len(self.frame.encoded or b"")


@dataclass(frozen=True, slots=True)
class RecordLoad:
    """A load sample as received, with its time on the synchronised clock."""

    sample: LoadSample
    sync_time: float


@dataclass(frozen=True, slots=True)
class RecordResult:
    """The measurement of one analysed frame."""

    result: FrameMeasurement


@dataclass(frozen=True, slots=True)
class StatusReport:
    """The run's status (:meth:`daemon.pipeline.Run.status`), for the log and the view."""

    status: dict[str, Any]

    @property
    def host_time(self) -> float:
        return self.status["host_time"]


@dataclass(frozen=True, slots=True)
class RecordMetadata:
    """An MCAP metadata record: ``name`` and its string-to-string ``data``."""

    name: str
    data: dict[str, str]


@dataclass(frozen=True, slots=True)
class SetRecording:
    """Open a new segment (``on``) or close the one being written (``strainwatch ctl``)."""

    on: bool


@dataclass(frozen=True, slots=True)
class ViewLoad:
    """A load sample for the live view, stamped on the synchronised clock."""

    sample: LoadSample


@dataclass(frozen=True, slots=True)
class ViewResult:
    """An analysed frame for the live view: its picture (None when the view is already that many
    pictures behind: its numbers are still drawn) and its measurement."""

    frame: Frame | None
    result: FrameMeasurement


@dataclass(frozen=True, slots=True)
class ViewDrop:
    """The live view's file shares the full disk: drain the queue, draw nothing more."""


RecordItem = (RecordFrame | RecordLoad | RecordResult | Event | StatusReport | FieldUpdate
              | RecordMetadata | SetRecording | EndOfRun)
ViewItem = ViewLoad | ViewResult | Event | StatusReport | FieldUpdate | ViewDrop | EndOfRun

#: what the console calls each item ("a frame could not be recorded: ...")
_NAMES: dict[type, str] = {RecordFrame: "frame", RecordLoad: "load", RecordResult: "result",
                           Event: "event", StatusReport: "status", FieldUpdate: "field",
                           RecordMetadata: "metadata", SetRecording: "segment", ViewLoad: "load",
                           ViewResult: "result", ViewDrop: "drop", EndOfRun: "end"}


def item_name(item: object) -> str:
    """The item's kind in words (its class name for an unexpected one)."""
    return _NAMES.get(type(item), type(item).__name__)


def item_stamp(item: object) -> float | None:
    """The stamp (capture, arrival) of an item on the record queue, None if it has none."""
    match item:
        case RecordFrame(frame=f):
            return f.host_time
        case RecordLoad(sample=s):
            return s.host_time
        case RecordResult(result=r):
            return r.host_time
        case Event() | StatusReport():
            return item.host_time
    return None
