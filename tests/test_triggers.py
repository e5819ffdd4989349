"""The trigger behaviour suite: when each policy fires over known histories, and the serial trigger
output on pyserial's ``loop://`` (RTS mirrored onto CTS) and on a real pseudo-terminal."""
from __future__ import annotations

import os
import select
import tty

import numpy as np
import pytest
import serial

from drivers.base import DeviceConfigError, DeviceError
from drivers.registry import open_camera
from drivers.triggers import (EveryInterval, EveryLoadStep, EveryStrainStep, ExternalTrigger,
                              Observation, SerialTrigger, TriggeredCamera, TriggerMode, TriggerReason,
                              decisions, policy_from_options)


def ramp(t_end: float, dt: float, *, load_rate: float = 0.0, strain_rate: float = 0.0):
    t = np.arange(0.0, t_end + dt / 2, dt)
    return [Observation(float(x), load_n=load_rate * x, strain=strain_rate * x) for x in t]


# --- decisions -----------------------------------------------------------------------------------
def test_every_30_s_over_a_300_s_test_fires_11_shots_on_schedule():
    shots = decisions(EveryInterval(30.0), ramp(300.0, 0.1))
    times = np.array([d.time_s for d in shots])
    np.testing.assert_allclose(times, np.arange(0, 301, 30), atol=1e-9)
    assert shots[0].reason is TriggerReason.FIRST
    assert {d.reason for d in shots[1:]} == {TriggerReason.INTERVAL}


def test_interval_schedule_does_not_drift_with_coarse_observations():
    # observations every 7 s: each shot is at the first observation after its slot, and the
    # slots stay at multiples of 10 s (a late shot does not push the next one back)
    policy = EveryInterval(10.0)
    shots = decisions(policy, [Observation(float(t)) for t in range(0, 71, 7)])
    assert [d.time_s for d in shots] == [0, 14, 21, 35, 42, 56, 63, 70]
    # slots 10..70: 7 of them; 14 covered 10, 21 covered 20, 35 covered 30 (not 40: 40 > 35) ...
    assert policy.missed == 0
    policy = EveryInterval(1.0)
    shots = decisions(policy, [Observation(0.0), Observation(5.5)])
    assert [d.time_s for d in shots] == [0.0, 5.5] and policy.missed == 4


def test_every_100_n_of_load_fires_at_each_step_up_and_down_and_ignores_noise():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 200.0, 0.05)
    load = np.where(t < 100, 10.0 * t, 10.0 * (200 - t))  # up to 1000 N and back
    noisy = load + rng.uniform(-20, 20, t.size)           # +-20 N of noise: no extra shots
    shots = decisions(EveryLoadStep(100.0), [Observation(a, load_n=b) for a, b in zip(t, noisy)])
    assert shots[0].reason is TriggerReason.FIRST
    steps = np.diff([noisy[0]] + [d.value for d in shots[1:]])
    assert np.all(np.abs(steps) >= 100.0)
    # 1000 N up and 1000 N down in steps of >= 100 N: at most 10 each way, and noise of +-20 N
    # can shorten the count by at most one step each way
    assert 18 <= len(shots) - 1 <= 20, len(shots)
    assert all(d.reason is TriggerReason.LOAD_STEP for d in shots[1:])


def test_every_500_microstrain_fires_every_half_per_mille():
    # 1e-4 strain per s: one shot every 5 s, 0.5 % strain in 50 s -> 10 steps
    shots = decisions(EveryStrainStep(500.0), ramp(50.0, 0.01, strain_rate=1e-4))
    assert len(shots) == 11
    np.testing.assert_allclose([d.time_s for d in shots], np.arange(0, 51, 5), atol=0.011)


def test_a_step_reached_too_soon_is_fired_when_the_camera_is_ready():
    policy = EveryLoadStep(100.0, min_interval_s=1.0)
    history = [Observation(0.0, load_n=0.0), Observation(0.2, load_n=300.0),
               Observation(0.6, load_n=300.0), Observation(1.1, load_n=300.0),
               Observation(1.5, load_n=310.0)]
    shots = decisions(policy, history)
    assert [(d.time_s, d.reason) for d in shots] == [(0.0, TriggerReason.FIRST),
                                                     (1.1, TriggerReason.LATE)]


def test_external_trigger_never_fires_and_options_pick_one_policy():
    assert decisions(ExternalTrigger(), ramp(100.0, 1.0, load_rate=100.0)) == []
    assert isinstance(policy_from_options(every_s=30), EveryInterval)
    assert isinstance(policy_from_options(every_n=50), EveryLoadStep)
    assert isinstance(policy_from_options(every_microstrain=200), EveryStrainStep)
    assert isinstance(policy_from_options(external=True), ExternalTrigger)
    assert policy_from_options() is None
    with pytest.raises(DeviceConfigError, match="one trigger policy"):
        policy_from_options(every_s=30, every_n=50)
    with pytest.raises(DeviceConfigError, match="> 0"):
        policy_from_options(every_s=0)


def test_observations_out_of_time_order_are_refused():
    policy = EveryInterval(1.0)
    policy.update(Observation(5.0))
    with pytest.raises(ValueError, match="time order"):
        policy.update(Observation(4.0))


def test_camera_url_carries_the_trigger_policy():
    pytest.importorskip("gphoto2")
    cam = open_camera("gphoto2://?every_n=250&min_interval=2")
    assert isinstance(cam.policy, EveryLoadStep) and cam.policy.step == 250
    assert cam.policy.min_interval_s == 2.0
    with pytest.raises(DeviceConfigError, match="trigger=external"):
        open_camera("gphoto2://?trigger=sometimes")


# --- serial trigger output -----------------------------------------------------------------------
def test_rts_pulse_on_loop_is_seen_on_cts():
    with SerialTrigger("loop://", mode="rts", pulse_s=0.02) as trig:
        port = trig.port
        assert port.cts is False, "the line must be idle (released) from the moment the port opens"
        trig.assert_line()
        assert port.cts is True
        trig.release_line()
        assert port.cts is False
        edge = trig.fire()
        assert port.cts is False and edge.count == 1 and edge.mode is TriggerMode.RTS
        assert trig.describe()["fired"] == 1


def test_active_low_dtr_trigger_idles_high():
    with SerialTrigger("loop://", mode="dtr", active_high=False, pulse_s=0.01) as trig:
        assert trig.port.dsr is True
        trig.assert_line()
        assert trig.port.dsr is False
        trig.release_line()
        assert trig.port.dsr is True


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    yield master, name
    os.close(master)
    os.close(slave)


def test_command_trigger_writes_the_command_to_a_microcontroller_pty(pty_pair):
    master, name = pty_pair
    with SerialTrigger(name, mode="command", command=b"SHOOT\n", baudrate=115200) as trig:
        for _ in range(3):
            trig.fire()
        got = b""
        while len(got) < 18 and select.select([master], [], [], 2.0)[0]:
            got += os.read(master, 64)
    assert got == b"SHOOT\n" * 3


def test_rts_on_a_pty_says_to_use_command_mode(pty_pair):
    _, name = pty_pair
    with pytest.raises(DeviceConfigError, match="mode=command"):
        SerialTrigger(name, mode="rts").open()


def test_trigger_output_errors_are_plain():
    with pytest.raises(DeviceConfigError, match="rts, dtr, command"):
        SerialTrigger("loop://", mode="shutter")
    with pytest.raises(DeviceError, match="not open"):
        SerialTrigger("loop://").fire()
    with pytest.raises(DeviceError, match="cannot open trigger port"):
        SerialTrigger("/dev/does-not-exist-ttyUSB9").open()


def test_policy_drives_the_output_shot_for_shot():
    policy = EveryLoadStep(200.0)
    with SerialTrigger("loop://", mode="command", command=b"T\n") as trig:
        shots = [trig.fire() for obs in ramp(10.0, 0.1, load_rate=100.0) if policy.update(obs)]
        echoed = trig.port.read(12)
    assert len(shots) == 6  # 0, 200, 400, 600, 800, 1000 N
    assert echoed == b"T\n" * 6  # loop:// echoes what was written
    assert serial.__version__  # pyserial present (the loop:// URL handler is part of it)


# --- a camera fired by the output ----------------------------------------------------------------
def test_a_cable_fired_dslr_into_a_hot_folder_is_stamped_at_each_edge(shutter_twin):
    from drivers.folder_camera import HotFolderCamera

    folder = HotFolderCamera(str(shutter_twin.folder), pattern="*.png", settle_s=0.02, poll_s=0.01)
    output = SerialTrigger(shutter_twin.port, mode="command", command=b"T\n", baudrate=115200)
    with TriggeredCamera(folder, output, policy=EveryLoadStep(100.0)) as cam:
        history = [Observation(0.1 * i, load_n=30.0 * i) for i in range(13)]  # 0 .. 360 N
        edges = [t for obs in history if (t := cam.observe(obs)) is not None]
        frames = [cam.read(timeout=5.0) for _ in edges]
        assert cam.read(timeout=0.2) is None
        desc = cam.describe()
    assert len(edges) == 4 and shutter_twin.fired == 4  # at 0, 120, 240, 360 N
    assert [f.host_time for f in frames] == edges
    assert all(f.meta["time_source"] == "trigger" and f.meta["arrival_time"] >= f.host_time for f in frames)
    assert [f.meta["path"].rsplit("/", 1)[1] for f in frames] == [f"DSC_{n:04d}.png" for n in range(4)]
    assert desc["driver"] == "HotFolderCamera" and desc["trigger_output"]["fired"] == 4


def test_a_policy_without_a_way_to_fire_is_refused(tmp_path):
    with pytest.raises(DeviceConfigError, match="trigger_port"):
        open_camera(f"folder://{tmp_path}?every_s=30")
