"""One behaviour suite for load sources: every simulated twin, and a real device when named.

    pytest tests/test_load_behaviour.py                                   # the twins
    pytest tests/test_load_behaviour.py --load-port /dev/ttyUSB0 --profile mark10 [--baud N]

The twins run as separate processes behind real pseudo-terminals and are read with pyserial, so
the same code reads them as reads a device. Their load is a known ramp on the shared monotonic
clock (``load = ramp * (t - t0)``), so each sample says when it was really taken.
"""
from __future__ import annotations

import json
import time

import numpy as np
import pytest

from drivers.base import DeviceDisconnected, EndOfStream, LoadSample
from drivers.serial_load import EVENT_KINDS, SerialLoadSource
from drivers.simulated.load_devices import _LBF_N, DEVICES, SimulatedLoadDevice

TWINS = sorted(DEVICES)
#: Print resolution of each twin's reading, in newtons (sets how well a value says its time).
RESOLUTION_N = {"mark10": 1e-3, "imada": 0.1, "omega-dp41": 0.01,
                "weighing-indicator": 1e-3 * 9.80665, "hx711": 1e-3}
#: ... and after the unit-change fault: 0.001 lbf is 4.4 mN, coarser than the mark10's 0.001 N.
RESOLUTION_CHANGED_N = {"mark10": 1e-3 * _LBF_N, "imada": 0.01 * 9.80665,
                        "weighing-indicator": 1e-3 * _LBF_N}


def _step_n(device: str, sample: LoadSample) -> float:
    """The print step, in newtons, of the unit this reading was printed in."""
    changed = DEVICES[device].unit_change
    if changed is not None and sample.raw.endswith((changed, changed + "TO")):
        return RESOLUTION_CHANGED_N[device]
    return RESOLUTION_N[device]


def _drain(src, *, limit_s: float) -> list[LoadSample]:
    out, deadline = [], time.monotonic() + limit_s
    while time.monotonic() < deadline:
        try:
            s = src.read(0.5)
        except EndOfStream:
            return out
        if s is not None:
            out.append(s)
    raise AssertionError(f"{src!r} did not finish within {limit_s} s")


def _faults_for(device: str) -> dict:
    twin = DEVICES[device]
    knobs = dict(garbage_rate=0.15, partial_first_line=True, banner=True, overlong_every=13,
                 overlong_bytes=300, seed=3, duration_s=1.2, boot_s=0.3, rate_hz=40.0,
                 linger_s=0.15, count_time=True)
    if twin.unit_change is not None:
        knobs["unit_change_after_s"] = 0.15
    if twin.overload is not None:
        knobs["overload_n"] = 9.0  # the ramp passes it 0.9 s after t0, ~0.6 s into the run
    if twin.error is not None:
        knobs["error_every"] = 11
    return knobs


@pytest.fixture(params=TWINS + ["utm", "real"])
def any_source(request):
    """Each twin (no faults), the simulated UTM, or the real device named by --load-port."""
    port = request.config.getoption("--load-port")
    if request.param == "utm":
        from drivers.simulated.clock import TestClock
        from drivers.simulated.tensile import TensileTestModel
        from drivers.simulated.utm import SimulatedUTM

        return SimulatedUTM(TensileTestModel(duration_s=60.0), TestClock.start_now(1.0, lead_s=1.5),
                            wait_ready=True, partial_first_line=False)
    if request.param == "real":
        if not port:
            pytest.skip("no real load device: give --load-port /dev/ttyUSB0 --profile NAME")
        profile = request.config.getoption("--profile")
        if not profile:
            pytest.fail("--load-port needs --profile (mark10, imada, omega-dp41, "
                        "weighing-indicator, hx711-csv, generic-csv or a YAML file)")
        return SerialLoadSource(port, profile=profile, baudrate=request.config.getoption("--baud"),
                                poll_rate_hz=10.0, reconnect=False)
    return SimulatedLoadDevice(request.param, poll_rate_hz=30.0, boot_s=0.3)


# --- behaviours every load source has, twin or real ------------------------------------------
def test_open_read_close_contract(any_source):
    src = any_source
    with pytest.raises(DeviceDisconnected, match="not open; call open") as err:
        src.read(0.1)
    assert src.label in str(err.value)
    opened = time.monotonic()
    src.open()
    src.open()  # idempotent
    try:
        with pytest.raises(ValueError, match="timeout must be a finite number of seconds"):
            src.read(float("nan"))
        samples = []
        deadline = time.monotonic() + 6.0
        while len(samples) < 10 and time.monotonic() < deadline:
            s = src.read(0.5)
            if s is not None:
                samples.append(s)
        events = src.events()
        described = json.dumps(src.describe())  # recorded with every run: must be JSON
        polled = getattr(src, "mode", None) == "poll" or (
            isinstance(src, SimulatedLoadDevice) and src.twin.poll)
        if polled:  # a polled source knows its round trip, hence its stamp error
            assert src.round_trip_s() is not None and 0 < src.round_trip_s() < 1.0
    finally:
        src.close()
        src.close()
    assert described
    assert len(samples) == 10, f"only {len(samples)} readings in 6 s: check port, baud, profile"
    host = np.array([s.host_time for s in samples])
    assert np.all(np.isfinite([s.load_n for s in samples]))
    assert np.all(np.diff(host) >= 0), "stamps must not go backwards"
    assert opened <= host[0] and host[-1] <= time.monotonic()
    assert all(s.raw for s in samples)
    for t, kind, text in events:
        assert isinstance(t, float) and kind in EVENT_KINDS + ("end-of-test",) and text
    assert not src.is_open
    with pytest.raises(DeviceDisconnected, match="not open"):
        src.read(0.1)


# --- twins: faults, stamps and re-plugs against ground truth ---------------------------------
@pytest.mark.parametrize("device", TWINS)
def test_every_fault_is_an_event_and_no_good_line_is_lost(device):
    src = SimulatedLoadDevice(device, poll_rate_hz=40.0, **_faults_for(device))
    with src:
        samples = _drain(src, limit_s=15.0)
        report = src.simulator_report()
        c = src.counters
        kinds = [k for _, k, _ in src.events()]
    twin = DEVICES[device]
    assert report["end"] == "finished" and report["dropped"] == 0
    # every good line the device sent arrived, and nothing else was taken for a reading; an
    # overload line with a value (Imada's judgement E) is kept, flagged
    good = [s for s in samples if not s.overload]
    flagged = [s for s in samples if s.overload]
    assert len(good) == report["good"] == c.samples > 10
    assert len(flagged) == (report["overload"] if device == "imada" else 0)
    assert c.garbage == report["garbage"] == kinds.count("garbage")
    assert c.overlong == report["overlong"] == kinds.count("overlong") > 0
    assert c.partial + c.banner == report["partial"] + report["banner"] >= 2
    assert kinds.count("partial") + kinds.count("banner") == c.partial + c.banner
    # a run of overload lines (the ramp stays beyond the range) is one event, not one a line
    assert c.overload == report["overload"]
    assert kinds.count("overload") == (1 if report["overload"] else 0)
    assert c.device_errors == report["errors"] == kinds.count("device-error")
    if twin.overload is not None:
        assert report["overload"] > 0
    if twin.error is not None:
        assert report["errors"] > 0
    if twin.unit_change is not None:
        assert c.unit_changes == 1 == kinds.count("unit-change")
        assert any(s.raw.endswith((twin.unit_change, twin.unit_change + "TO")) for s in samples)
    assert kinds.count("end-of-test") == 1 and "disconnected" not in kinds
    assert c.unsolicited == 0  # the cut line at connect is the banner's tail, not a reading
    # the readings are the ramp, in order, in newtons whatever unit the device showed
    # Each printed value is within half its print step of the true load; two of them, a step.
    loads = np.array([s.load_n for s in samples])
    steps = np.array([_step_n(device, s) for s in samples])
    assert np.all(np.diff(loads) >= -np.maximum(steps[1:], steps[:-1]))
    assert loads[0] == pytest.approx(report["first_load_n"], abs=0.5 * steps[0] + 1e-9)
    last = good[-1]  # (the twin's last_load_n is of its last good line)
    assert last.load_n == pytest.approx(report["last_load_n"], abs=0.5 * _step_n(device, last) + 1e-9)
    if flagged:  # the peak is not lost: the overload readings go on up the ramp beyond it
        assert min(s.load_n for s in flagged) >= last.load_n


@pytest.mark.parametrize("device", TWINS)
def test_stamps_bracket_the_moment_of_measurement(device):
    """Poll: the midpoint stamp is within half the round trip of the measurement. Stream: the
    stamp (receipt less the line's time on the wire) is after the measurement, by little."""
    ramp = 1000.0 if device != "imada" else 10000.0  # N/s: a printed value resolves ~1 µs..10 µs
    # 2 s of stream: beside 6 CPU hogs a poll device answered 8 polls in 0.7 s, not 35
    src = SimulatedLoadDevice(device, poll_rate_hz=50.0, ramp=ramp, duration_s=2.0,
                              rate_hz=50.0, boot_s=0.2, linger_s=0.15)
    with src:
        samples = _drain(src, limit_s=30.0)
        rtt_median = src.round_trip_s()
        rtt_max = src._reader.round_trips.max_s() if DEVICES[device].poll else None
    assert len(samples) >= 10
    taken = np.array([s.load_n / ramp + src.t0 for s in samples])
    stamp = np.array([s.host_time for s in samples])
    lateness = stamp - taken
    quantum = RESOLUTION_N[device] / ramp
    if DEVICES[device].poll:
        assert np.all(np.abs(lateness) <= 0.5 * rtt_max + quantum)
        print(f"\n{device} poll: round trip median {1e3 * rtt_median:.2f} ms; stamp - measurement "
              f"median {1e3 * np.median(lateness):+.3f} ms, max |.| {1e3 * np.abs(lateness).max():.3f}"
              f" ms (bound: half the round trip)")
    else:
        # stamped when the line started on the wire: never before the measurement, and later
        # only by the reader's own latency (the receipt stamp was late by the wire time too)
        wire = min(len(s.raw) + 2 for s in samples) * 10 / src.baudrate
        assert np.all(lateness >= -quantum - 1e-4), "stamped before the device measured"
        if wire > 5e-3:  # at 9600 baud: the receipt was late by >= 21 ms, the stamp is not
            assert np.median(lateness) < 0.5 * wire, (np.median(lateness), wire)
        print(f"\n{device} stream: stamp late by median {1e3 * np.median(lateness):.3f} ms, "
              f"p95 {1e3 * np.percentile(lateness, 95):.3f} ms (wire time {1e3 * wire:.3f} ms, "
              "taken off)")


@pytest.mark.parametrize("device, boot_s", [("mark10", 0.0), ("hx711", 1.5)])
def test_unplug_and_replug_resumes_within_two_seconds(device, boot_s):
    """Through the daemon's supervisor: the port vanishes, a new one comes, readings resume."""
    import threading

    from daemon.supervision import SupervisedDevice

    src = SimulatedLoadDevice(device, poll_rate_hz=30.0, rate_hz=30.0, boot_s=boot_s,
                              unplug_after_s=0.6)
    events = []
    link = SupervisedDevice(src, device, stop=threading.Event(),
                            event=lambda kind, source, text: events.append((time.monotonic(), kind)))
    with src:
        before, after, replugged = [], [], None
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and len(after) < 5:
            s = link.read(0.2)
            if replugged is None and any(k == "reconnected" for _, k in events):
                replugged = next(t for t, k in events if k == "reconnected")
            if s is not None:
                (after if replugged is not None else before).append(s)
    assert [k for _, k in events][:2] == ["fault", "reconnected"]
    assert len(before) >= 5 and len(after) == 5
    # the port is back at `replugged`; the device needs boot_s before it talks again
    gap = after[0].host_time - replugged
    assert gap < boot_s + 2.0
    if device == "hx711":  # the Arduino reset: millis() started again
        assert after[0].device_time < before[-1].device_time
    print(f"\n{device}: first reading {gap:.2f} s after the port came back "
          f"(device boot {boot_s} s; target < 2 s after the device talks)")
