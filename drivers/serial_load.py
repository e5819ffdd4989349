"""A load source on a serial line: any port pyserial's ``serial_for_url`` opens.

A reader thread frames the byte stream into lines, stamps each line on ``time.monotonic()`` when
its terminator arrived, parses it with a :class:`~drivers.line_profiles.LineProfile` and queues a
:class:`~drivers.base.LoadSample`. Nothing the device sends raises into the reader loop: partial
lines at connect, boot banners, garbage, over-long lines, overload tokens and unplugs are counted
and reported as events (:meth:`SerialLoadSource.events`), and the next good line is kept.

pyserial discards what is already waiting in the OS buffer when it opens a port (and so on every
reconnect): bytes a device sent while nobody had the port open are lost, as on any serial line.
"""
from __future__ import annotations

import collections
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any, Iterator

import serial

from drivers.base import DeviceConfigError, DeviceDisconnected, DeviceError, LoadSample, LoadSource
from drivers.line_profiles import LineKind, LineParseError, LineProfile, get_profile

__all__ = ["LineFramer", "ReaderCounters", "SerialLoadSource"]

#: Event kinds reported by the reader.
EVENT_KINDS = (
    "partial", "banner", "garbage", "overlong", "overload", "device-error",
    "disconnected", "reconnected", "queue-overflow", "failed",
)


class LineFramer:
    """Cut a byte stream into lines at ``terminator``; a line longer than ``max_length`` is cut.

    ``feed`` yields ``(line_bytes, overlong)``: an over-long line is yielded once, truncated to
    ``max_length`` bytes with ``overlong=True``, and the rest of it up to the next terminator is
    dropped, so the line after it is framed intact.
    """

    def __init__(self, terminator: bytes, max_length: int) -> None:
        self.terminator = terminator
        self.max_length = max_length
        self._buf = bytearray()
        self._discarding = False

    def reset(self) -> None:
        self._buf.clear()
        self._discarding = False

    @property
    def pending(self) -> bytes:
        return bytes(self._buf)

    def feed(self, data: bytes) -> Iterator[tuple[bytes, bool]]:
        self._buf += data
        term = self.terminator
        while True:
            idx = self._buf.find(term)
            if idx < 0:
                if not self._discarding and len(self._buf) > self.max_length:
                    head = bytes(self._buf[: self.max_length])
                    self._discarding = True
                    yield head, True
                if self._discarding:
                    # keep a possible start of the terminator so it is still found next time
                    keep = len(term) - 1
                    del self._buf[: max(0, len(self._buf) - keep)]
                return
            line = bytes(self._buf[:idx])
            del self._buf[: idx + len(term)]
            if self._discarding:
                self._discarding = False
                continue
            if len(line) > self.max_length:
                yield line[: self.max_length], True
                continue
            yield line, False


@dataclass
class ReaderCounters:
    """What the reader has seen since open (over all reconnects)."""

    lines: int = 0        # framed lines, good or bad
    samples: int = 0      # good readings queued
    partial: int = 0      # first unreadable line after a (re)connect: the port opened mid-line
    banner: int = 0       # further unreadable lines before the first good line after connect
    garbage: int = 0      # unreadable lines after a good line
    overlong: int = 0     # lines cut at max_line_length
    overload: int = 0     # overload lines from the device
    device_errors: int = 0
    disconnects: int = 0
    reconnects: int = 0
    dropped: int = 0      # samples dropped because nobody read the full queue


class _SampleQueue:
    """Bounded FIFO that drops the oldest item when full (and says so), with a wake-up on stop."""

    def __init__(self, maxsize: int) -> None:
        self._items: collections.deque = collections.deque()
        self._maxsize = maxsize
        self._cond = threading.Condition()
        self._closed = False

    def put(self, item: Any) -> bool:
        """Append; returns False when the oldest item had to be dropped."""
        with self._cond:
            dropped = len(self._items) >= self._maxsize
            if dropped:
                self._items.popleft()
            self._items.append(item)
            self._cond.notify()
            return not dropped

    def get(self, timeout: float) -> Any | None:
        deadline = time.monotonic() + max(0.0, timeout)
        with self._cond:
            while not self._items:
                remaining = deadline - time.monotonic()
                if self._closed or remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return self._items.popleft()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def reopen(self) -> None:
        with self._cond:
            self._closed = False
            self._items.clear()


class SerialLoadSource(LoadSource):
    """Load samples from a serial port (a device path, a pty, ``loop://``, ``socket://host:port``).

    Parameters
    ----------
    url : str
        Anything ``serial.serial_for_url`` opens: ``/dev/ttyUSB0``, ``/dev/serial/by-id/...``,
        ``socket://host:port``, ``loop://``.
    baudrate : int
        Line speed (ignored by ptys and sockets).
    profile : LineProfile or str
        How lines are read; a name picks a built-in profile (``strainwatch-sim``, ``generic-csv``).
    queue_size : int
        Samples held for the consumer; when full the oldest is dropped and counted.
    reconnect : bool
        After the port goes away, keep retrying to open it (with backoff) instead of giving up.
    reconnect_give_up_s : float or None
        Stop retrying after this long without a port (None: retry until closed).
    read_chunk_timeout : float
        Serial read timeout inside the reader thread; bounds how fast ``close`` returns.
    """

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = 115200,
        profile: LineProfile | str = "strainwatch-sim",
        queue_size: int = 10000,
        reconnect: bool = True,
        reconnect_give_up_s: float | None = None,
        read_chunk_timeout: float = 0.05,
        max_events: int = 10000,
    ) -> None:
        super().__init__()
        if queue_size < 1:
            raise DeviceConfigError(f"queue_size must be >= 1, got {queue_size}")
        try:
            self.profile = get_profile(profile)
        except ValueError as exc:
            raise DeviceConfigError(str(exc)) from None
        self.url = url
        self.baudrate = int(baudrate)
        self.reconnect = reconnect
        self.reconnect_give_up_s = reconnect_give_up_s
        self._chunk_timeout = read_chunk_timeout
        self._queue = _SampleQueue(queue_size)
        self._events: collections.deque = collections.deque(maxlen=max_events)
        self._events_lock = threading.Lock()
        self.counters = ReaderCounters()
        self._port: serial.SerialBase | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._failure: BaseException | None = None
        self._gave_up = threading.Event()
        self._framer = LineFramer(self.profile.terminator, self.profile.max_line_length)
        self._seen_good = False
        self._bad_since_connect = 0

    # --- Device ---------------------------------------------------------------------------------
    def _open_port(self) -> serial.SerialBase:
        return serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=self._chunk_timeout)

    def _do_open(self) -> None:
        try:
            self._port = self._open_port()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceConfigError(
                f"cannot open serial port {self.url!r}: {exc}. Give an existing port path "
                f"(see /dev/serial/by-id/), check you may use it (group 'dialout'), or a URL such "
                f"as socket://host:port"
            ) from exc
        self.counters = ReaderCounters()
        self._queue.reopen()
        self._stop.clear()
        self._gave_up.clear()
        self._failure = None
        self._new_session()
        self._thread = threading.Thread(
            target=self._run, name=f"load-reader {self.url}", daemon=True
        )
        self._thread.start()

    def _do_close(self) -> None:
        self._stop.set()
        port = self._port
        if port is not None and hasattr(port, "cancel_read"):
            try:
                port.cancel_read()
            except Exception:  # noqa: BLE001 - cancel is best effort; the read timeout bounds it
                pass
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close_port()
        self._queue.close()

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001 - a dead port may fail to close; it is gone anyway
                pass

    # --- consumer side ----------------------------------------------------------------------
    def read(self, timeout: float = 1.0) -> LoadSample | None:
        """The next sample, or None after ``timeout`` s.

        Raises
        ------
        DeviceDisconnected
            Once the reader has given up (port gone and not reconnecting, or the thread failed)
            and every sample that arrived before has been read.
        """
        if not self.is_open:
            raise DeviceError(f"load source {self.url!r} is not open: call open() first")
        if self._gave_up.is_set():
            sample = self._queue.get(0.0)
            if sample is None:
                self._raise_gave_up()
            return sample
        sample = self._queue.get(timeout)
        if sample is None and self._gave_up.is_set():
            sample = self._queue.get(0.0)
            if sample is None:
                self._raise_gave_up()
        return sample

    def _raise_gave_up(self) -> None:
        cause = self._failure
        raise DeviceDisconnected(
            f"load source {self.url!r} stopped: {cause!r}" if cause else
            f"load source {self.url!r} stopped"
        ) from cause

    def events(self) -> list[tuple[float, str, str]]:
        with self._events_lock:
            out = list(self._events)
            self._events.clear()
        return out

    def describe(self) -> dict[str, Any]:
        return {
            "driver": type(self).__name__,
            "port": self.url,
            "baudrate": self.baudrate,
            "profile": self.profile.name,
            "reconnect": self.reconnect,
            "counters": asdict(self.counters),
        }

    # --- reader thread -------------------------------------------------------------------------
    def _event(self, kind: str, text: str, host_time: float | None = None) -> None:
        with self._events_lock:
            self._events.append((time.monotonic() if host_time is None else host_time, kind, text))

    def _new_session(self) -> None:
        self._framer.reset()
        self._seen_good = False
        self._bad_since_connect = 0

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                port = self._port
                if port is None:
                    if not self._reconnect_loop():
                        return
                    continue
                try:
                    data = port.read(1)
                    if data:
                        waiting = port.in_waiting
                        if waiting:
                            data += port.read(waiting)
                except (serial.SerialException, OSError) as exc:
                    if self._stop.is_set():
                        return
                    self._on_port_lost(exc)
                    continue
                if data:
                    self._handle_bytes(data, time.monotonic())
        except BaseException as exc:  # noqa: BLE001 - any failure must reach read(), not vanish
            self._failure = exc
            self._event("failed", f"reader thread failed: {exc!r}")
        finally:
            self._gave_up.set()
            self._queue.close()

    def _on_port_lost(self, exc: BaseException) -> None:
        self.counters.disconnects += 1
        self._event("disconnected", f"{self.url}: {exc}")
        tail = self._framer.pending
        if tail:
            self._event("partial", f"line cut by disconnect: {tail[:80]!r}")
            self.counters.partial += 1
        self._close_port()
        self._new_session()
        if not self.reconnect:
            self._failure = DeviceDisconnected(f"serial port {self.url!r} went away: {exc}")
            self._stop.set()

    def _reconnect_loop(self) -> bool:
        """Retry opening with backoff; True when reopened, False when stopping or giving up."""
        if not self.reconnect:
            return False
        started = time.monotonic()
        delay = 0.05
        last_error: BaseException | None = None
        while not self._stop.wait(delay):
            try:
                self._port = self._open_port()
            except (serial.SerialException, OSError, ValueError) as exc:
                last_error = exc
                give_up = self.reconnect_give_up_s
                if give_up is not None and time.monotonic() - started > give_up:
                    self._failure = DeviceDisconnected(
                        f"serial port {self.url!r} did not come back within {give_up:g} s: "
                        f"{last_error}"
                    )
                    self._event("failed", str(self._failure))
                    return False
                delay = min(delay * 2.0, 1.0)
                continue
            self.counters.reconnects += 1
            self._new_session()
            self._event(
                "reconnected", f"{self.url} after {time.monotonic() - started:.2f} s"
            )
            return True
        return False

    def _handle_bytes(self, data: bytes, host_time: float) -> None:
        for raw, overlong in self._framer.feed(data):
            self.counters.lines += 1
            if overlong:
                self.counters.overlong += 1
                self._event(
                    "overlong",
                    f"line longer than {self.profile.max_line_length} bytes cut: {raw[:80]!r}",
                    host_time,
                )
                continue
            if not raw.strip():
                self.counters.lines -= 1  # blank lines (CRLF split as CR, LF) are not lines
                continue
            self._handle_line(raw, host_time)

    def _handle_line(self, raw: bytes, host_time: float) -> None:
        try:
            parsed = self.profile.parse_bytes(raw)
        except LineParseError as exc:
            if not self._seen_good:
                kind = "partial" if self._bad_since_connect == 0 else "banner"
                self._bad_since_connect += 1
            else:
                kind = "garbage"
            setattr(self.counters, kind, getattr(self.counters, kind) + 1)
            self._event(kind, str(exc), host_time)
            return
        text = parsed.raw
        if parsed.kind is LineKind.OVERLOAD:
            self.counters.overload += 1
            self._event("overload", text, host_time)
            return
        if parsed.kind is LineKind.DEVICE_ERROR:
            self.counters.device_errors += 1
            self._event("device-error", text, host_time)
            return
        self._seen_good = True
        sample = LoadSample(
            host_time=host_time,
            load_n=parsed.load_n,
            position_mm=parsed.position_mm,
            device_time=parsed.device_time,
            raw=text,
        )
        self.counters.samples += 1
        if not self._queue.put(sample):
            self.counters.dropped += 1
            if self.counters.dropped == 1 or self.counters.dropped % 1000 == 0:
                self._event(
                    "queue-overflow",
                    f"{self.counters.dropped} samples dropped: nobody read the load queue",
                    host_time,
                )
