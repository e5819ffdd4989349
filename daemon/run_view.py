"""The live-view side of a run: its queue, the bound on the pictures in it, and the ``view`` thread
that draws them (:class:`ViewFeed`).

The view's queue holds small items (loads at 50 Hz, events, status) for minutes of a stalled view,
and at most :attr:`ViewFeed.PICTURES_QUEUED` pictures: the memory stays bounded, and no load is
lost to the live plot because pictures filled the queue.
"""
from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from daemon.config import DisplayConfig
from daemon.events import Event
from daemon.field_messages import FieldUpdate
from daemon.log_images import encode_image
from daemon.measurement import FrameMeasurement
from daemon.queue_items import EndOfRun, StatusReport, UnexpectedItem, ViewDrop, ViewLoad, ViewResult
from daemon.run_summary import RunSummary
from daemon.workers import put_or_count
from drivers.base import Frame

if TYPE_CHECKING:
    from daemon.field_hook import FieldHook
    from daemon.live_view import LiveView

__all__ = ["ViewFeed"]


class ViewFeed:
    """The run's live-view queue and the ``view`` thread that empties it into a :class:`LiveView`.

    Parameters
    ----------
    view : LiveView or None
        Where it draws (None: the run has no live view; the queue still takes items).
    summary : RunSummary
        Where the pictures it skipped and the items it could not queue are counted.
    display : callable
        The run's display settings now (they may change on SIGHUP).
    test_time : callable
        ``test_time(host_time)``: seconds on the viewer's timeline.
    unexpected : callable
        ``unexpected(err)``: reports a queue item it does not handle (a defect).
    """

    #: the live view's queue: ~80 s of 50-Hz loads with their events and status
    QUEUE_ITEMS = 4096
    #: pictures waiting for the live view (each holds a whole frame): beyond, numbers only
    PICTURES_QUEUED = 16

    def __init__(self, view: LiveView | None, *, summary: RunSummary,
                 display: Callable[[], DisplayConfig], test_time: Callable[[float], float],
                 unexpected: Callable[[UnexpectedItem], None]) -> None:
        self.view = view
        self.summary = summary
        self.display = display
        self.test_time = test_time
        self.unexpected = unexpected
        self.queue: queue.Queue = queue.Queue(maxsize=self.QUEUE_ITEMS)
        self._pictures = threading.BoundedSemaphore(self.PICTURES_QUEUED)
        #: the time of the last frame queued with its picture (the picture rate's clock)
        self._last_picture_time: float | None = None
        #: the full field, whose updates it shows (set once the run has made it)
        self.field: FieldHook | None = None

    def offer(self, frame: Frame, result: FrameMeasurement) -> None:
        """Queue an analysed frame: with its picture while fewer than PICTURES_QUEUED wait, else
        its numbers only (counted as ``view_images_behind``). Pictures come about
        ``display.picture_rate_hz`` a second at most (by the frames' times); the frames between
        give their numbers only, by design: counted apart, not as dropped."""
        rate = self.display().picture_rate_hz
        # 0.8 of the period: frames a camera stamps with a few ms of jitter keep an even rhythm
        # (every other one of 30 frames/s at 15 a second), not one that slips
        if (rate is not None and self._last_picture_time is not None
                and 0.0 <= frame.host_time - self._last_picture_time < 0.8 / rate):
            self.summary.view_pictures_thinned += 1
            put_or_count(self.queue, ViewResult(None, result), self.summary.dropped, "view")
            return
        picture = self._pictures.acquire(blocking=False)
        if not picture:
            self.summary.dropped.add("view_images_behind")
        else:
            self._last_picture_time = frame.host_time
        if not put_or_count(self.queue, ViewResult(frame if picture else None, result),
                            self.summary.dropped, "view") and picture:
            self._pictures.release()

    def show(self) -> None:
        """The ``view`` thread: draws every item until the end of the run."""
        view = self.view
        dropped = False  # its file's disk is full: the queue is drained, nothing drawn
        while True:
            item = self.queue.get()
            if isinstance(item, EndOfRun):
                if not dropped:
                    view.draw_curve()  # the final curve and results
                return
            if dropped or isinstance(item, ViewDrop):
                dropped = True
                continue
            try:
                self.draw(item)
            except UnexpectedItem as err:
                self.unexpected(err)

    def draw(self, item) -> None:
        """Show one item of the view queue."""
        view = self.view
        match item:
            case ViewLoad(sample=s):
                view.load(self.test_time(s.host_time), s.load_n, s.position_mm)
            case Event():
                view.event(self.test_time(item.host_time), item.kind, item.text)
            case StatusReport(status=status):
                view.status(self.test_time(item.host_time), status)
            case FieldUpdate():
                self.field.show(item)
            case ViewResult(frame=frame, result=r):
                display = self.display()  # may change on SIGHUP
                # the numbers first: the strain is in the stream before the picture is encoded
                view.frame(frame=r.frame, test_time=r.test_time, jpeg=None,
                           points=r.points, u=r.u, v=r.v, status=r.status,
                           extensometer=r.extensometer, load_n=r.load_n, dots=r.dots,
                           dot_pairs=r.dot_pairs,
                           image_width=None if frame is None else frame.image.shape[1])
                if frame is not None:
                    self._pictures.release()
                    # Behind by more than the bound: show the numbers, skip the picture, catch up.
                    if time.monotonic() - frame.host_time > display.max_lag_s:
                        self.summary.dropped.add("view_images_late")
                    else:
                        view.picture(frame=r.frame, test_time=r.test_time,
                                     jpeg=encode_image(frame.image, "jpeg",
                                                       jpeg_quality=display.jpeg_quality))
            case _:
                raise UnexpectedItem("live view", item)
