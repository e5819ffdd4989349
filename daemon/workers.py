"""Threads that report their failure, and the small queues that join them."""
from __future__ import annotations

import queue
import threading
import traceback
from typing import Any, Callable

#: Put on a queue to tell its consumer that nothing more will come.
END = object()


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
            self._cond.notify()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()

    def get(self, timeout: float) -> Any:
        """The newest item; None on timeout; END once closed and empty."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._has or self._closed, timeout=timeout):
                return None
            if self._has:
                item, self._item, self._has = self._item, None, False
                return item
            return END


def put_or_count(q: queue.Queue, item: Any, counter: dict, key: str, *, timeout: float = 0.0) -> bool:
    """Put ``item`` on ``q``; when the queue stays full, count it under ``counter[key]`` instead."""
    try:
        q.put(item, timeout=timeout) if timeout else q.put_nowait(item)
        return True
    except queue.Full:
        counter[key] = counter.get(key, 0) + 1
        return False
