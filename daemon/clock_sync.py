"""Map a device's own clock onto the host monotonic clock.

A sample stamped ``d`` by the device arrives at host time ``h = a*d + b + latency`` with
``latency >= 0``. Receipt stamps scatter by the latency (serial transmission, USB polling, thread
scheduling, the GIL), but the fastest deliveries all lie on the line ``h = a*d + b``: it is the
lower envelope of the points ``(d, h)``. Of the lines below every point, the one that minimises
the summed residual is the edge of the lower convex hull spanning the mean of ``d`` (the linear
programme's optimum is at a hull vertex pair) — robust to any number of late samples, unlike least
squares, which is biased by the mean latency and dragged by spikes.

In a simulation with 80 ppm drift, exponential latency and spikes this reached 1.0 ms max error,
against 57 ms for raw receipt stamps and 3.8 ms for ordinary least squares (field notes).
"""
from __future__ import annotations

from collections import deque

import numpy as np


def lower_envelope_fit(device_t: np.ndarray, host_t: np.ndarray) -> tuple[float, float]:
    """``(a, b)`` of the line ``host = a*device + b`` below all points, with least total residual.

    Raises ``ValueError`` with fewer than two distinct device times.
    """
    d = np.asarray(device_t, dtype=float)
    h = np.asarray(host_t, dtype=float)
    order = np.argsort(d, kind="stable")
    d, h = d[order], h[order]
    if len(d) < 2 or d[-1] == d[0]:
        raise ValueError("a clock fit needs samples at two or more distinct device times")
    # Work relative to the first sample: host times are ~1e5 s and slopes need full precision.
    d0, h0 = d[0], h[0]
    x, y = d - d0, h - h0
    hull: list[int] = []  # lower hull by Andrew's monotone chain
    for i in range(len(x)):
        while len(hull) >= 2:
            j, k = hull[-2], hull[-1]
            if (x[k] - x[j]) * (y[i] - y[j]) - (y[k] - y[j]) * (x[i] - x[j]) <= 0:
                hull.pop()
            else:
                break
        if hull and x[hull[-1]] == x[i]:
            if y[i] < y[hull[-1]]:
                hull[-1] = i
            continue
        hull.append(i)
    if len(hull) == 1:
        raise ValueError("a clock fit needs samples at two or more distinct device times")
    xm = x.mean()
    for j, k in zip(hull[:-1], hull[1:]):
        if x[k] >= xm:
            break
    a = (y[k] - y[j]) / (x[k] - x[j])
    b = y[j] - a * x[j]
    return float(a), float(h0 + b - a * d0)


class DeviceClock:
    """Online mapping of device time to host time over a sliding window of recent samples.

    ``host_time(d)`` is None until ``min_samples`` samples spanning ``min_span_s`` of host time
    have arrived (a line through the first two or three points can be far off: its slope is
    set by their latencies); then the lower-envelope fit of the last ``window`` samples,
    refreshed every ``refit_every`` samples.
    """

    def __init__(self, *, window: int = 1500, refit_every: int = 10, min_samples: int = 10,
                 min_span_s: float = 0.3) -> None:
        self.min_samples = min_samples
        self.min_span_s = min_span_s
        self._d: deque[float] = deque(maxlen=window)
        self._h: deque[float] = deque(maxlen=window)
        self._refit_every = refit_every
        self._since = 0
        self.fit: tuple[float, float] | None = None
        # What the current fit rests on: its slope is only as good as the span of host time
        # it covers (a 2-ms latency difference across 0.3 s is a 0.7 % rate error).
        self.fit_samples = 0
        self.fit_span_s = 0.0
        self.resets = 0

    def add(self, device_time: float, host_time: float) -> None:
        if self._d and device_time < self._d[-1]:
            # The device clock went backwards (device reset, reconnect): start a new fit.
            self._d.clear()
            self._h.clear()
            self.fit = None
            self.fit_samples, self.fit_span_s = 0, 0.0
            self.resets += 1
        self._d.append(device_time)
        self._h.append(host_time)
        self._since += 1
        if len(self._d) < self.min_samples or self._h[-1] - self._h[0] < self.min_span_s:
            return
        if self.fit is None or self._since >= self._refit_every:
            try:
                self.fit = lower_envelope_fit(np.fromiter(self._d, float), np.fromiter(self._h, float))
                self.fit_samples, self.fit_span_s = len(self._d), self._h[-1] - self._h[0]
                self._since = 0
            except ValueError:
                pass

    def host_time(self, device_time: float) -> float | None:
        if self.fit is None:
            return None
        a, b = self.fit
        return a * device_time + b
