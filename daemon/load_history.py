"""The load stream kept in memory so the load at any frame's time can be interpolated.

Every sample is stamped on the host monotonic clock when it arrives; a frame is stamped on the same
clock at exposure. The load at the frame is the linear interpolation of the two samples around it.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from drivers.base import LoadSample


@dataclass(frozen=True)
class LoadAtFrame:
    load_n: float | None
    position_mm: float | None
    #: "interpolated" between two samples, "extrapolated" (nearest sample, frame outside the stream),
    #: or "none" (no load source / no sample yet).
    method: str
    #: Distance in seconds from the frame time to the nearest load sample.
    gap_s: float | None


class LoadHistory:
    """Thread-safe ring buffer of recent load samples.

    Each sample keeps its receipt stamp, the device's own time (if any) and the host time it was
    given on arrival. A query maps device times through the *current* device-clock fit, so a fit
    that improves as samples arrive also improves the loads of frames already waiting.
    """

    def __init__(self, capacity: int = 200_000) -> None:
        self._recv = np.empty(capacity)   # receipt stamps, non-decreasing
        self._sync0 = np.empty(capacity)  # host time assigned on arrival
        self._dev = np.empty(capacity)    # device time, NaN without one
        self._epoch = np.empty(capacity, dtype=np.int64)  # device-clock epoch (a reset starts one)
        self._f = np.empty(capacity)
        self._x = np.empty(capacity)
        self._n = 0          # total appended
        self._cap = capacity
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)

    def append(self, sample: LoadSample, *, receipt_time: float | None = None, epoch: int = 0) -> None:
        """Add a sample; ``sample.host_time`` is its host time on arrival, ``receipt_time`` the raw
        receipt stamp (default: the same)."""
        with self._cond:
            i = self._n % self._cap
            self._recv[i] = sample.host_time if receipt_time is None else receipt_time
            self._sync0[i] = sample.host_time
            self._dev[i] = np.nan if sample.device_time is None else sample.device_time
            self._epoch[i] = epoch
            self._f[i] = sample.load_n
            self._x[i] = np.nan if sample.position_mm is None else sample.position_mm
            self._n += 1
            self._cond.notify_all()

    @property
    def latest_time(self) -> float | None:
        with self._lock:
            return None if self._n == 0 else float(self._sync0[(self._n - 1) % self._cap])

    def _segments(self):
        """The filled part of the ring as up to two contiguous, time-ordered index ranges."""
        if self._n <= self._cap:
            return [(0, self._n)]
        i0 = self._n % self._cap
        return [(i0, self._cap), (0, i0)]

    def _window(self, lo: float, hi: float) -> np.ndarray:
        """Physical indices, in arrival order, of samples received in [lo, hi]."""
        parts = []
        for a, b in self._segments():
            r = self._recv[a:b]
            j0, j1 = np.searchsorted(r, lo, "left"), np.searchsorted(r, hi, "right")
            parts.append(np.arange(a + j0, a + j1))
        return np.concatenate(parts) if parts else np.empty(0, dtype=np.int64)

    def rate_hz(self, now: float, window_s: float = 2.0) -> float:
        """Samples per second received in the last ``window_s`` seconds (or since the first)."""
        with self._lock:
            if self._n < 2:
                return 0.0
            first = self._recv[self._segments()[0][0]]
            span = min(window_s, now - first)
            n = len(self._window(now - span, np.inf))
        return (n - 1) / span if span > 0 and n > 1 else 0.0

    def wait_beyond(self, t: float, timeout: float) -> bool:
        """Wait until a sample later than ``t`` has arrived; False on timeout."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._n > 0 and self._sync0[(self._n - 1) % self._cap] >= t, timeout=timeout)

    def at(self, t: float, *, clock_fit: tuple[float, float] | None = None, epoch: int = 0,
           max_latency_s: float = 2.0) -> LoadAtFrame:
        """Load and position at host time ``t``; device times of ``epoch`` are mapped with
        ``clock_fit`` (host = a*device + b), never later than their receipt."""
        with self._lock:
            if self._n == 0:
                return LoadAtFrame(None, None, "none", None)
            idx = self._window(t - max_latency_s, t + max_latency_s + 1.0)
            if len(idx) < 2:  # far from the stream: fall back to the nearest ends
                first, last = self._segments()[0][0], (self._n - 1) % self._cap
                idx = np.array([first, last]) if first != last else np.array([last])
            ts = self._sync0[idx].copy()
            if clock_fit is not None:
                mine = (self._epoch[idx] == epoch) & np.isfinite(self._dev[idx])
                mapped = clock_fit[0] * self._dev[idx] + clock_fit[1]
                ts[mine] = np.minimum(mapped[mine], self._recv[idx][mine])
            fs, xs = self._f[idx].copy(), self._x[idx].copy()
        order = np.argsort(ts, kind="stable")
        return interpolate_load(ts[order], fs[order], xs[order], t)


def interpolate_load(ts: np.ndarray, fs: np.ndarray, xs: np.ndarray, t: float) -> LoadAtFrame:
    """Linear interpolation of load ``fs`` and position ``xs`` sampled at increasing times ``ts``."""
    j = int(np.searchsorted(ts, t))
    if j == 0 or j == len(ts):
        k = 0 if j == 0 else len(ts) - 1
        x = None if np.isnan(xs[k]) else float(xs[k])
        return LoadAtFrame(float(fs[k]), x, "extrapolated", float(abs(t - ts[k])))
    t0, t1 = ts[j - 1], ts[j]
    w = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
    f = fs[j - 1] + w * (fs[j] - fs[j - 1])
    x = xs[j - 1] + w * (xs[j] - xs[j - 1])
    return LoadAtFrame(float(f), None if np.isnan(x) else float(x), "interpolated",
                       float(min(t - t0, t1 - t)))
