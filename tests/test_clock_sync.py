import numpy as np
import pytest

from daemon.clock_sync import DeviceClock, lower_envelope_fit


def _simulated_link(seed=3, n=3000, drift_ppm=80.0, offset=1234.5678):
    """A device clock with drift and offset, delivered with exponential latency plus spikes."""
    rng = np.random.default_rng(seed)
    device = np.sort(rng.uniform(0, 600, n))
    true_host = (1 + drift_ppm * 1e-6) * device + offset
    latency = 0.003 + rng.exponential(0.008, n)
    spikes = rng.random(n) < 0.03
    latency[spikes] += rng.uniform(0.05, 0.5, spikes.sum())
    return device, true_host, true_host + latency


def test_lower_envelope_recovers_drift_and_offset_to_within_a_millisecond():
    device, true_host, received = _simulated_link()
    a, b = lower_envelope_fit(device, received)
    assert a == pytest.approx(1 + 80e-6, abs=2e-6)
    err = a * device + b - true_host
    # the envelope sits on the fastest deliveries: the 3 ms minimum latency is all that remains
    assert np.abs(err - 0.003).max() < 1e-3
    assert np.all(a * device + b <= received + 1e-9)  # latency is never negative
    # least squares, for contrast, carries the mean latency and is dragged by the spikes
    ls = np.polyfit(device, received, 1)
    assert np.abs(np.polyval(ls, device) - true_host - 0.003).max() > 5e-3


def test_online_clock_follows_a_window_and_restarts_when_the_device_resets():
    device, true_host, received = _simulated_link(n=2000)
    clock = DeviceClock(window=500)
    assert clock.host_time(1.0) is None
    errors = []
    for d, h, t in zip(device, received, true_host):
        clock.add(d, h)
        m = clock.host_time(d)
        if m is not None:
            errors.append(min(m, h) - t)
    errors = np.array(errors[200:])
    assert np.abs(errors - 0.003).max() < 2e-3
    # the fit says what it rests on: the window's samples and the host time they span
    assert clock.fit_samples == 500
    # refits every 10 samples from the 10th: the last at the 2000th, over samples 1501..2000
    assert clock.fit_span_s == pytest.approx(received[1999] - received[1500], abs=1e-9)
    clock.add(0.0, received[-1] + 1.0)  # device clock jumped back: a reset
    assert clock.resets == 1 and clock.host_time(0.0) is None
    assert clock.fit_samples == 0 and clock.fit_span_s == 0.0
    for k in range(1, 30):  # no fit until enough samples span enough time (0.29 s < 0.3 s)
        clock.add(k * 0.01, received[-1] + 1.0 + k * 0.01)
    assert clock.host_time(0.1) is None
    clock.add(2.0, received[-1] + 3.0)
    assert clock.host_time(2.0) == pytest.approx(received[-1] + 3.0, abs=1e-6)


def test_fit_needs_two_device_times():
    with pytest.raises(ValueError, match="two or more distinct device times"):
        lower_envelope_fit([1.0, 1.0], [5.0, 5.1])
