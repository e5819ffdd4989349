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
    """Thread-safe ring buffer of recent load samples (host time, load, position)."""

    def __init__(self, capacity: int = 200_000) -> None:
        self._t = np.empty(capacity)
        self._f = np.empty(capacity)
        self._x = np.empty(capacity)
        self._n = 0          # total appended
        self._cap = capacity
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)

    def append(self, sample: LoadSample) -> None:
        with self._cond:
            i = self._n % self._cap
            self._t[i] = sample.host_time
            self._f[i] = sample.load_n
            self._x[i] = np.nan if sample.position_mm is None else sample.position_mm
            self._n += 1
            self._cond.notify_all()

    @property
    def latest_time(self) -> float | None:
        with self._lock:
            return None if self._n == 0 else float(self._t[(self._n - 1) % self._cap])

    def rate_hz(self, now: float, window_s: float = 2.0) -> float:
        """Samples per second that arrived in the last ``window_s`` seconds."""
        with self._lock:
            ts, _, _ = self._ordered()
        return float(np.count_nonzero(ts > now - window_s)) / window_s

    def wait_beyond(self, t: float, timeout: float) -> bool:
        """Wait until a sample later than ``t`` has arrived; False on timeout."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._n > 0 and self._t[(self._n - 1) % self._cap] >= t, timeout=timeout)

    def _ordered(self):
        n = min(self._n, self._cap)
        start = self._n - n
        idx = (np.arange(start, self._n)) % self._cap
        return self._t[idx], self._f[idx], self._x[idx]

    def at(self, t: float) -> LoadAtFrame:
        """Load and position at host time ``t``."""
        with self._lock:
            if self._n == 0:
                return LoadAtFrame(None, None, "none", None)
            ts, fs, xs = self._ordered()
        return interpolate_load(ts, fs, xs, t)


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
