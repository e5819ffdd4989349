"""The simulated UTM: a separate process on a real pty, read with pyserial through SerialLoadSource."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from drivers.base import DeviceDisconnected, DeviceError, EndOfStream
from drivers.simulated.clock import MachineClock, TestClock
from drivers.simulated.tensile import TensileTestModel
from drivers.simulated.utm import BITS_PER_BYTE, SimulatedUTM, format_line


def _read_to_end(utm, limit_s=20.0):
    samples, deadline = [], time.monotonic() + limit_s
    while time.monotonic() < deadline:
        try:
            s = utm.read(1.0)
        except EndOfStream:
            return samples
        if s is not None:
            samples.append(s)
    raise AssertionError("the simulated test did not end")


def test_stream_with_faults_matches_model_exactly():
    model = TensileTestModel(duration_s=4.0)
    speed, rate = 4.0, 50.0
    # the machine rests until the simulator is up (its start-up may take seconds on a busy PC)
    clock = MachineClock(speed, rest_time=0.0)
    peak = max(model.load_n(x) for x in np.linspace(0.0, model.duration_s, 401))
    load_cell = 0.97 * peak  # the top of the test is beyond the load cell's range
    utm = SimulatedUTM(model, clock, rate_hz=rate, garbage_rate=0.2, banner=True,
                       partial_first_line=True, seed=7, wait_ready=True, overload_n=load_cell)
    with utm:
        clock.release(None)
        info = utm.describe()
        assert info["pty"].startswith("/dev/pts/") and info["pid"] > 0
        everything = _read_to_end(utm)
        report = utm.simulator_report()
        c = utm.counters
        kinds = [e[1] for e in utm.events()]
    # overload readings are kept, flagged, at the ticks they were sent at (the peak stays in /load)
    over = [s for s in everything if s.overload]
    samples = [s for s in everything if not s.overload]
    assert len(over) == report["overload_lines"] and all(s.load_n >= load_cell for s in over)
    assert len(samples) >= 20, "the simulator started too late to stream"
    assert kinds.count("end-of-test") == 1 and "disconnected" not in kinds
    assert kinds.count("garbage") == report["garbage_lines"]
    # every overload line counted; a run of them is one event (the console is not flooded)
    assert c.overload == report["overload_lines"] > 0
    assert 1 <= kinds.count("overload") <= c.overload
    assert report["end"] == "test-finished" and report["dropped_lines"] == 0
    assert report["garbage_lines"] > 0
    # every good line after the partial line, the banner and the garbage arrived
    assert len(samples) == report["lines"] and c.samples in (len(samples), len(everything))
    assert (c.partial, c.banner, c.garbage) == (1, 2, report["garbage_lines"])
    assert c.lines == c.samples + 1 + 2 + report["garbage_lines"] + report["overload_lines"]
    # device time is the controller's clock: wall seconds since the clock's epoch
    t = np.array([s.device_time for s in samples])
    assert t[0] == report["first_t"] and t[-1] == report["last_t"]
    test_t = clock.test_time(clock.epoch + t[-1])
    assert test_t <= model.end_s < test_t + 2 * speed / rate
    # one line per tick: the only gaps are the ticks that reported overload, and those a
    # simulator starved of CPU skipped (it says how many; 2 beside 6 CPU hogs)
    ticks = np.diff(t) * rate
    np.testing.assert_allclose(ticks, np.round(ticks), atol=3e-3)
    assert np.round(ticks).sum() - len(ticks) == report["overload_lines"] + report["skipped_ticks"]
    assert max(s.load_n for s in samples) <= load_cell
    for s in samples:  # exact to the printed precision
        test_time = clock.test_time(clock.epoch + s.device_time)
        assert s.raw == format_line(model, s.device_time, test_time).decode().strip()
        assert f"{s.load_n:.3f}" == f"{model.load_n(test_time):.3f}"
        assert f"{s.position_mm:.5f}" == f"{model.crosshead_mm(test_time):.5f}"
    assert max(s.load_n for s in samples) > 0.9 * peak  # the test really loaded the specimen
    host = np.array([s.host_time for s in samples])
    assert np.all(np.diff(host) >= 0)
    latency = host - (clock.epoch + t)
    wire = len(samples[0].raw.encode() + b"\r\n") * BITS_PER_BYTE / 115200
    rounding = 0.5e-4  # the controller's clock is printed to 0.1 ms
    # stamped when the line started on the wire (its wire time taken off the receipt): never
    # before the simulated machine measured
    assert latency.min() >= -rounding - 1e-4
    assert np.median(latency) < 0.5  # stamps are on the shared clock, not off by a start-up offset
    print(f"\nsim UTM stamp latency: median {1e3 * np.median(latency):.2f} ms, "
          f"p95 {1e3 * np.percentile(latency, 95):.2f} ms, max {1e3 * latency.max():.2f} ms "
          f"(wire time of one line {1e3 * wire:.2f} ms, taken off)")
    assert not utm.is_open and utm._proc.poll() is not None


def test_slow_baud_paces_bytes_and_skips_ticks():
    model = TensileTestModel(duration_s=2.0)
    clock = MachineClock(2.0, rest_time=0.0)
    with SimulatedUTM(model, clock, rate_hz=50.0, baudrate=9600, partial_first_line=False,
                      wait_ready=True) as utm:
        clock.release(None)
        samples = _read_to_end(utm)
        report = utm.simulator_report()
    # a 33-byte line takes 34 ms at 9600 baud: 50 lines/s do not fit, ticks are skipped
    assert len(samples) >= 3, "the simulator started too late to stream"
    wire = min(len(s.raw) + 2 for s in samples) * BITS_PER_BYTE / 9600
    assert report["skipped_ticks"] > 0 and len(samples) == report["lines"]
    # the controller's clock runs at wall time: consecutive samples are a wire time apart or more
    assert np.diff([s.device_time for s in samples]).min() >= wire - 1e-4
    print(f"\n9600 baud: {len(samples)} lines in 1 s of wall time, "
          f"{report['skipped_ticks']} ticks skipped")


def test_killed_simulator_is_a_disconnect_not_a_hang():
    model = TensileTestModel(duration_s=60.0)
    clock = TestClock.start_now(1.0, lead_s=0.3)
    with SimulatedUTM(model, clock, partial_first_line=False, wait_ready=True) as utm:
        got = []
        while len(got) < 5:
            s = utm.read(5.0)
            assert s is not None, "no line from the simulator"
            got.append(s)
        os.kill(utm.pid, signal.SIGKILL)
        with pytest.raises(DeviceDisconnected, match="exited with code -9"):
            for _ in range(40):
                utm.read(0.5)
        assert "disconnected" in [e[1] for e in utm.events()]
    assert utm.describe()["pid"] is not None


def test_close_stops_the_process_and_is_idempotent():
    model = TensileTestModel(duration_s=60.0)
    utm = SimulatedUTM(model, TestClock.start_now(1.0))
    utm.open()
    utm.open()
    proc = utm._proc
    assert proc.poll() is None
    utm.close()
    utm.close()
    assert proc.poll() is not None


_ORPHAN_SCRIPT = r"""
import os, subprocess, sys, time
master, slave = os.openpty()
proc = subprocess.Popen([sys.executable, "-m", "drivers.simulated.utm", "--fd", str(master),
    "--model-json", '{"duration_s": 600.0}', "--t0", repr(time.monotonic()), "--speed", "1",
    "--parent-pid", str(os.getpid())],
    pass_fds=(master,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
print(proc.pid, flush=True)
time.sleep(0.2)
os._exit(0)  # the parent dies without stopping its simulator
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_simulator_exits_when_its_parent_dies():
    out = subprocess.run([sys.executable, "-c", _ORPHAN_SCRIPT], capture_output=True, text=True,
                         timeout=30, check=True)
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    still_running = _alive(pid)
    if still_running:
        os.kill(pid, signal.SIGKILL)  # do not leave it behind when the test fails
    assert not still_running, f"orphaned simulator {pid} still running"


def test_simulator_that_cannot_start_is_reported_at_open():
    class NotAModel:
        def to_dict(self):
            return {"duration_s": -1.0}  # the model refuses it in the simulator process

    utm = SimulatedUTM(NotAModel(), TestClock.start_now(1.0), wait_ready=True)
    with pytest.raises(DeviceError, match="did not start.*duration_s"):
        utm.open()
    assert not utm.is_open
    # without waiting, the same failure reaches read() as a disconnect naming the cause
    with SimulatedUTM(NotAModel(), TestClock.start_now(1.0)) as utm:
        with pytest.raises(DeviceDisconnected, match="exited with code 1.*duration_s"):
            for _ in range(40):
                utm.read(0.5)


def test_a_holding_machine_is_reported_at_its_hold_and_every_load_is_exact():
    """The UTM asks the rig's machine clock for the test time of every sample: while the machine
    holds (before it starts, at each set point) the load stands still, and the controller sends a
    sample at the instant the machine stopped, so a frame exposed in the hold has its exact load
    on both sides."""
    model = TensileTestModel(duration_s=30.0, knee_time_fraction=0.5)
    machine = MachineClock(20.0, rest_time=-1.0)
    with SimulatedUTM(model, machine, rate_hz=50.0, partial_first_line=False, wait_ready=True) as utm:
        got = []

        def drain(until: float, *, held_at: float | None = None) -> None:
            """Read until ``until``, and past it (up to 30 s, a busy machine) until a sample at
            the hold ``held_at`` (test s) has come."""
            deadline = until + 30.0
            while time.monotonic() < until or (
                    held_at is not None and time.monotonic() < deadline
                    and not any(machine.test_time(machine.epoch + s.device_time) == held_at
                                for s in got[-5:])):
                s = utm.read(0.05)
                if s is not None:
                    got.append(s)

        drain(time.monotonic() + 0.3)  # at rest
        targets = [-0.5, 1.0, 6.0, 12.0]  # set points, test seconds (the elastic and plastic range)
        for target in targets:
            machine.release(target)
            # it gets there, then holds for 0.2 s at least: until the controller has said so
            drain(machine.reaches(target) + 0.2, held_at=target)
    assert len(got) > 40
    t = np.array([machine.test_time(machine.epoch + s.device_time) for s in got])
    load = np.array([s.load_n for s in got])
    np.testing.assert_allclose(load, model.load_n(t), atol=5e-4)  # the printed 0.001 N
    assert np.all(np.diff([s.device_time for s in got]) > 0)
    assert load[t < 0].max() == 0.0  # at rest before loading: no load
    for target in targets:
        at_hold = [s for s, ti in zip(got, t) if ti == target]
        # the first sample of each hold is at the instant the machine stopped (rounded up to
        # the printed 0.1 ms), not at the next tick
        stop = machine.reaches(target)
        assert at_hold and 0 <= machine.epoch + at_hold[0].device_time - stop <= 1.1e-4
