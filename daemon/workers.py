"""Threads that report their failure, and the small queues that join them."""
from __future__ import annotations

import logging
import queue
import threading
import time
import traceback
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Callable

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class EndOfRun:
    """Nothing more will come on this queue (or slot)."""


#: Put on a queue (or returned by a closed slot) to tell its consumer that nothing more will come.
END = EndOfRun()


class Tally(Mapping[str, int]):
    """Counts by name that several threads add to at once (items dropped, by what).

    ``counts[key] += 1`` on a dict is a read, an add and a write: two threads doing it at once
    can lose one of the two. :meth:`add` holds a lock around the three. Reading is a mapping
    (``dict(tally)``, ``tally.get(key, 0)``); ``str`` and ``repr`` are the dict's, so the console
    lines that show the counts read as they always have.
    """

    def __init__(self, counts: Mapping[str, int] | None = None) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = dict(counts or {})

    def add(self, key: str, n: int = 1) -> int:
        """Add ``n`` to ``key`` (from 0 if new); the new count."""
        with self._lock:
            total = self._counts[key] = self._counts.get(key, 0) + n
            return total

    def snapshot(self) -> dict[str, int]:
        """The counts now, as a plain dict."""
        with self._lock:
            return dict(self._counts)

    def __getitem__(self, key: str) -> int:
        with self._lock:
            return self._counts[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.snapshot())

    def __len__(self) -> int:
        with self._lock:
            return len(self._counts)

    def __repr__(self) -> str:
        return repr(self.snapshot())

    __str__ = __repr__


class Count:
    """One count that several threads add to at once (device reconnections)."""

    def __init__(self, value: int = 0) -> None:
        self._lock = threading.Lock()
        self._value = value

    def add(self, n: int = 1) -> int:
        """Add ``n``; the new count."""
        with self._lock:
            self._value += n
            return self._value

    @property
    def value(self) -> int:
        return self._value


class Worker(threading.Thread):
    """A daemon thread running ``target()``; an exception is kept for the supervisor, never lost."""

    def __init__(self, name: str, target: Callable[[], None], on_failure: Callable[["Worker"], None]):
        super().__init__(name=name, daemon=True)
        self._target_fn = target
        self._on_failure = on_failure
        self.error: BaseException | None = None
        self.error_trace: str = ""

    def run(self) -> None:
        try:
            self._target_fn()
        except BaseException as err:  # noqa: BLE001 — reported to the supervisor, not swallowed
            self.error = err
            self.error_trace = traceback.format_exc()
            logger.debug("thread %s failed", self.name, exc_info=True)
            self._on_failure(self)


class LatestSlot:
    """A one-item mailbox: ``put`` replaces an item not yet taken (counted as skipped).

    The analysis takes the newest frame when it falls behind, so the live view never lags.
    """

    def __init__(self) -> None:
        self._item: Any = None
        self._has = False
        self._closed = False
        self.skipped = 0
        self._cond = threading.Condition()

    def put(self, item: Any) -> None:
        with self._cond:
            if self._has:
                self.skipped += 1
            self._item, self._has = item, True
            self._cond.notify_all()

    def put_when_taken(self, item: Any, *, stop: threading.Event, poll_s: float = 0.25) -> bool:
        """Put ``item`` once the item before it has been taken (nothing skipped): for a recording,
        which has no deadline. False, and not put, when ``stop`` is set first."""
        with self._cond:
            while self._has and not self._closed:
                if stop.is_set():
                    return False
                self._cond.wait(timeout=poll_s)
            self._item, self._has = item, True
            self._cond.notify_all()
            return True

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def get(self, timeout: float) -> Any:
        """The newest item; None on timeout; END once closed and empty."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._has or self._closed, timeout=timeout):
                return None
            if self._has:
                item, self._item, self._has = self._item, None, False
                self._cond.notify_all()  # a put_when_taken may wait for the slot to be free
                return item
            return END


def put_or_count(q: queue.Queue, item: Any, counter: Tally, key: str, *,
                 timeout: float = 0.0) -> bool:
    """Put ``item`` on ``q``; when the queue stays full, count it under ``key`` instead."""
    try:
        q.put(item, timeout=timeout) if timeout else q.put_nowait(item)
        return True
    except queue.Full:
        n = counter.add(key)
        logger.debug("queue full: %s dropped (%d so far)", key, n)
        return False


class ByteBudget:
    """The bytes a queue's items hold, kept to ``limit``: :meth:`take` waits up to ``timeout``
    for room and says whether it got it, :meth:`give_back` returns it when the item is done. An
    item larger than the whole budget goes through alone (an empty budget never refuses)."""

    def __init__(self, limit: int) -> None:
        self.limit = int(limit)
        self.held = 0
        self._cond = threading.Condition()

    def take(self, n: int, *, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.held > 0 and self.held + n > self.limit:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            self.held += n
            return True

    def give_back(self, n: int) -> None:
        with self._cond:
            self.held = max(0, self.held - n)
            self._cond.notify_all()


class SyncPolicy:
    """When the recorder hands what it wrote to the OS (``flush``: what a ``kill -9`` cannot take
    any more) and to the disk (``fsync``: what a power cut cannot).

    Sized to the data, not to a timer: a flush is due once the oldest item written since the last
    one is ``max_age_s`` old, counted from its own stamp (its capture or arrival), so the time
    an item spent in the queue counts too; but not sooner than ``min_interval_s`` after the last
    flush (each flush ends a chunk). An fsync is due ``fsync_every_s`` after the last one while
    anything was written since.
    """

    def __init__(self, *, max_age_s: float = 0.5, min_interval_s: float = 0.1,
                 fsync_every_s: float = 1.0) -> None:
        if not 0 < min_interval_s <= max_age_s <= fsync_every_s:
            raise ValueError("need 0 < min_interval_s <= max_age_s <= fsync_every_s, got "
                             f"{min_interval_s}, {max_age_s}, {fsync_every_s}")
        self.max_age_s = max_age_s
        self.min_interval_s = min_interval_s
        self.fsync_every_s = fsync_every_s
        self._oldest: float | None = None  # stamp of the oldest item not yet flushed
        self._unsynced = False             # flushed but not fsynced
        self._last_flush = self._last_fsync = -float("inf")

    def written(self, stamp: float | None, now: float) -> None:
        """An item stamped ``stamp`` (None: now) was written to the log."""
        t = now if stamp is None else min(stamp, now)
        self._oldest = t if self._oldest is None else min(self._oldest, t)

    def flush_due(self, now: float) -> bool:
        return (self._oldest is not None and now - self._oldest >= self.max_age_s
                and now - self._last_flush >= self.min_interval_s)

    def fsync_due(self, now: float) -> bool:
        return ((self._unsynced or self._oldest is not None)
                and now - self._last_fsync >= self.fsync_every_s)

    def wait_s(self, now: float, *, idle_s: float = 0.25) -> float:
        """How long the recorder may wait for the next item before a flush or fsync is due."""
        due = now + idle_s
        if self._oldest is not None:
            due = min(due, max(self._oldest + self.max_age_s, self._last_flush + self.min_interval_s))
            due = min(due, self._last_fsync + self.fsync_every_s)
        elif self._unsynced:
            due = min(due, self._last_fsync + self.fsync_every_s)
        return max(0.005, due - now)

    def synced(self, now: float, *, fsync: bool) -> None:
        """The recorder flushed (and, with ``fsync``, fsynced) at ``now``."""
        self._oldest = None
        self._last_flush = now
        if fsync:
            self._unsynced = False
            self._last_fsync = now
        else:
            self._unsynced = True
