"""The simulated camera against the exact renderer and against its own clock."""
from __future__ import annotations

import time

import numpy as np
import pytest

from dic_core.synthetic import render
from dic_core.tracking import SubsetTracker
from drivers.base import DeviceConfigError, DeviceError, EndOfStream
from drivers.simulated.camera import SimulatedCamera
from drivers.simulated.clock import TestClock
from drivers.simulated.tensile import TensileTestModel

# A small rig (320 x 200 px) for the streaming tests: renders in a millisecond or two.
SMALL = dict(image_width=320, image_height=200, mm_per_px=0.32, centre_offset_x_px=-10.0)


def interior(model, t, shape, *, inset=2.0):
    """Pixels whose whole area is on the specimen, at least ``inset`` px inside the outline."""
    d = model.deformation(t)
    x, y = np.meshgrid(np.arange(shape[1], dtype=float), np.arange(shape[0], dtype=float))
    X, Y = d.inverse(x, y)
    return np.abs(Y - model.axis_y) < model.half_width_px(X) - inset


def test_clock_maps_host_to_test_time_both_ways():
    clock = TestClock(t0=100.0, speed=5.0)
    assert clock.test_time(102.0) == 10.0 and clock.host_time(10.0) == 102.0
    assert TestClock(**clock.to_dict()) == clock
    c = TestClock.start_now(2.0, lead_s=1.0)
    assert c.t0 > time.monotonic() and c.now() < 0
    with pytest.raises(ValueError):
        TestClock(t0=0.0, speed=0.0)


@pytest.mark.parametrize("t", [0.0, 250.0])
def test_exact_mode_frame_is_the_analytic_render_of_the_model(t):
    model = TensileTestModel(**SMALL, seed=5)
    cam = SimulatedCamera(model, TestClock(0.0), mode="exact", noise_sigma=2.0, supersample=2)
    shape = cam.shape
    inside = interior(model, t, shape, inset=1.0)
    assert inside.mean() > 0.15
    expected = render(model.speckle, shape, model.deformation(t), supersample=2, bit_depth=None)
    got = cam.render(t, noise_sigma=-1)
    np.testing.assert_allclose(got[inside], expected[inside], rtol=0, atol=1e-9)
    # With noise, the same generator gives the same 8-bit frame, pixel for pixel.
    noisy = cam.render(t, rng=cam.frame_rng(3))
    ref = render(model.speckle, shape, model.deformation(t), supersample=2, noise_sigma=2.0,
                 rng=cam.frame_rng(3))
    np.testing.assert_array_equal(noisy[inside], ref[inside])
    assert noisy.dtype == np.uint8
    # Off the specimen: the dark background.
    assert np.all(got[:5] == model.background_level)


@pytest.fixture(scope="module")
def full_size():
    """The default 1280 x 800 rig rendered noiselessly in both modes at three instants."""
    model = TensileTestModel()
    fast = SimulatedCamera(model, TestClock(0.0), mode="fast")
    exact = SimulatedCamera(model, TestClock(0.0), mode="exact")
    times = (0.0, model.time_at_strain(0.0025), 250.0)  # reference, elastic, necking
    frames = {t: (fast.render(t, noise_sigma=-1), exact.render(t, noise_sigma=-1)) for t in times}
    return model, times, frames


def test_undeformed_fast_frame_is_the_exact_frame(full_size):
    # Texture nodes sit on the frame's sample positions and the spline interpolates its nodes,
    # so the reference frame of a test is exact, outline included.
    _, times, frames = full_size
    fast, exact = frames[times[0]]
    np.testing.assert_allclose(fast, exact, rtol=0, atol=1e-4)


@pytest.mark.parametrize("which", [1, 2])
def test_fast_mode_agrees_with_exact_mode_at_full_size(full_size, which):
    model, times, frames = full_size
    t = times[which]
    fast, exact = frames[t]
    inside = interior(model, t, fast.shape)
    err = (fast - exact)[inside]
    rms = float(np.sqrt(np.mean(err ** 2)))
    print(f"fast vs exact at t={t:.1f} s on the specimen interior: RMS {rms:.4f} grey, "
          f"bias {err.mean():+.5f}")
    assert rms < 0.05          # measured 0.004 (elastic) and 0.017 (necking); cv2.remap: 0.3
    assert abs(err.mean()) < 0.005
    np.testing.assert_allclose(fast[:20], model.background_level, atol=1e-4)


def test_subsets_track_the_same_displacement_on_fast_and_exact_frames(full_size):
    # The bias that matters: DIC on fast frames must read what it reads on exact frames.
    # With cv2.remap's 1/32-px tables this differed by up to 0.023 px at this instant.
    model, times, frames = full_size
    t = times[1]
    a, b = model.gauge_section
    pts = np.array([(x, model.axis_y + dy) for dy in (-20.0, 0.0, 20.0)
                    for x in np.linspace(a + 40, b - 40, 8)])
    u = {}
    for k, mode in enumerate(("fast", "exact")):
        tracker = SubsetTracker(frames[times[0]][k], pts, subset_size=51, tolerance=1e-6,
                                max_iterations=100)
        r = tracker.track(frames[t][k])
        assert r.converged.all()
        u[mode] = (r.u, r.v)
    # Both agree with the model (the tracker's own error) and with each other (the renderer's).
    true_u = model.deformation(t).axial_displacement(pts[:, 0])
    np.testing.assert_allclose(u["exact"][0], true_u, atol=2e-3)
    np.testing.assert_allclose(u["fast"][0], u["exact"][0], atol=2e-3)  # measured 1e-5
    np.testing.assert_allclose(u["fast"][1], u["exact"][1], atol=2e-3)


@pytest.mark.parametrize("supersample, texture_supersample", [(1, 1), (2, 4), (3, 2)])
def test_fast_mode_agrees_with_exact_mode_for_other_sampling(supersample, texture_supersample):
    model = TensileTestModel(**SMALL, seed=3)
    t = model.time_at_strain(0.1)
    kw = dict(supersample=supersample, texture_supersample=texture_supersample)
    fast = SimulatedCamera(model, TestClock(0.0), mode="fast", **kw).render(t, noise_sigma=-1)
    exact = SimulatedCamera(model, TestClock(0.0), mode="exact", **kw).render(t, noise_sigma=-1)
    inside = interior(model, t, fast.shape)
    rms = float(np.sqrt(np.mean((fast - exact)[inside] ** 2)))
    print(f"supersample {supersample}, texture {texture_supersample}: RMS {rms:.4f} grey")
    # Measured 0.16 (1x texture: one node per pixel is coarse for 2.5 px speckles), 0.0001 and
    # 0.009 grey.
    assert rms < (0.5 if texture_supersample == 1 else 0.05)


def test_camera_paces_frames_at_fps_and_ends_with_end_of_stream():
    model = TensileTestModel(**SMALL, duration_s=2.0)
    SimulatedCamera(model, TestClock(0.0)).prepare()  # the texture, before the clock starts
    clock = TestClock.start_now(4.0, lead_s=0.1)  # 2 s of test in 0.5 s of wall time
    fps = 20.0
    frames = []
    with SimulatedCamera(model, clock, fps=fps, mode="fast") as cam:
        with pytest.raises(EndOfStream):
            while True:
                f = cam.read(timeout=1.0)
                assert f is not None
                assert time.monotonic() >= f.host_time  # never delivered before its exposure
                frames.append(f)
        info = cam.describe()
    idx = np.array([f.index for f in frames])
    host = np.array([f.host_time for f in frames])
    assert np.all(np.diff(idx) >= 1)
    # Stamps sit on the frame grid (1/fps apart); any gap in the counter is a counted drop.
    np.testing.assert_allclose(np.diff(host), np.diff(idx) / fps, atol=1e-9)
    assert info["frames_dropped_behind"] == idx[-1] + 1 - len(frames)
    assert info["frames_exposed"] == idx[-1] + 1
    assert info["frames_delivered"] == len(frames) >= 5
    for f in frames:
        assert f.device_time == pytest.approx(clock.test_time(f.host_time), abs=1e-12)
        assert f.meta["test_time"] == f.device_time and f.meta["mode"] == "fast"
        assert f.image.shape == (200, 320) and f.image.dtype == np.uint8
    assert frames[-1].device_time <= model.end_s < clock.test_time(host[-1] + 1 / fps)


def test_read_times_out_with_none_and_needs_an_open_camera():
    model = TensileTestModel(**SMALL)
    cam = SimulatedCamera(model, TestClock.start_now(), fps=1.0)
    with pytest.raises(DeviceError):
        cam.read(timeout=0.01)
    with cam:
        assert cam.read(timeout=0.5) is not None  # frame 0 is due on open
        assert cam.read(timeout=0.05) is None     # frame 1 is a second away
        cam.open()  # idempotent
    assert not cam.is_open


def test_a_camera_opened_after_the_test_ended_raises_end_of_stream():
    model = TensileTestModel(**SMALL, duration_s=10.0)
    with SimulatedCamera(model, TestClock(t0=time.monotonic() - 20.0)) as cam:
        with pytest.raises(EndOfStream):
            cam.read(timeout=0.1)


def test_fault_knobs_drop_frames_and_jitter_stamps_truthfully():
    model = TensileTestModel(**SMALL, duration_s=0.4)
    SimulatedCamera(model, TestClock(0.0)).prepare()
    clock = TestClock.start_now(1.0, lead_s=0.1)
    fps = 50.0
    frames = []
    with SimulatedCamera(model, clock, fps=fps, drop_rate=0.3, jitter_s=0.002, seed=1) as cam:
        try:
            while True:
                frames.append(cam.read(timeout=1.0))
        except EndOfStream:
            pass
        info = cam.describe()
    assert info["frames_dropped_fault"] > 0
    idx = np.array([f.index for f in frames])
    dropped = info["frames_dropped_fault"] + info["frames_dropped_behind"]
    assert info["frames_exposed"] == len(frames) + dropped
    assert idx[-1] + 1 - len(frames) <= dropped  # (drops after the last frame leave no gap)
    off = np.array([f.host_time for f in frames]) - (cam._anchor + idx / fps)
    assert 0 < np.abs(off).max() <= 1 / (3 * fps) + 1e-12  # jittered, but never out of order
    for f in frames:
        assert f.device_time == pytest.approx(clock.test_time(f.host_time), abs=1e-12)


@pytest.mark.parametrize("kw", [{"mode": "slow"}, {"fps": 0}, {"drop_rate": 1.0},
                                {"noise_sigma": -1}])
def test_bad_camera_options_are_config_errors(kw):
    with pytest.raises(DeviceConfigError):
        SimulatedCamera(TensileTestModel(**SMALL), TestClock(0.0), **kw)


def test_frames_overwritten_before_the_end_count_as_exposed():
    # A reader starved across the end of the test (as beside CPU hogs): the frames it missed
    # were exposed and lost behind, and the counts still add up when EndOfStream comes.
    model = TensileTestModel(**SMALL, duration_s=0.4)
    SimulatedCamera(model, TestClock(0.0)).prepare()
    clock = TestClock.start_now(1.0, lead_s=0.1)
    delivered = 0
    with SimulatedCamera(model, clock, fps=50.0) as cam:
        with pytest.raises(EndOfStream):
            while True:
                assert cam.read(timeout=1.0) is not None
                delivered += 1
                if delivered == 5:
                    time.sleep(model.end_s + 0.5)  # the test ends while the reader sleeps
        info = cam.describe()
    assert info["frames_dropped_behind"] > 0
    assert info["frames_exposed"] == delivered + info["frames_dropped_behind"] + info["frames_dropped_fault"]
