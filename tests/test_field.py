"""The full field: known strains through the field worker, its config, and its /field messages."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from daemon.config import ConfigError, parse_config
from daemon.field_messages import FieldUpdate, field_map, field_message, read_field_message
from daemon.field_worker import FieldEngine, FieldSettings, FieldWorker
from dic_core import synthetic
from dic_core.field import FieldComponent, field_points, strain_component
from drivers.base import Frame

SHAPE = (200, 320)
#: engineering strains of the synthetic stretches (x, y); the field reports Green-Lagrange
STEPS = [(0.004, -0.0012), (0.008, -0.0024), (0.012, -0.0036)]
#: the field's strain may differ from the truth by this much at any point (subset 21, step 8,
#: 7 x 7 strain window, noise 1 grey level; the worst are at the edges, where the window is cut),
#: by 3.5e-4 at 95 % of the points (3.03e-4 measured with the quintic, prefiltered spline the
#: tracker defaults to), and its median by 5e-5
POINT_TOLERANCE = 1e-3
MEDIAN_TOLERANCE = 5e-5


def green_lagrange(e: float) -> float:
    return e + 0.5 * e * e


@pytest.fixture(scope="module")
def sequence():
    """A reference and three frames of an exactly known homogeneous stretch about the centre."""
    pattern = synthetic.make_speckle(SHAPE[1], SHAPE[0], seed=3)
    centre = (0.5 * (SHAPE[1] - 1), 0.5 * (SHAPE[0] - 1))
    rng = np.random.default_rng(5)
    frames = [synthetic.render(pattern, SHAPE, noise_sigma=1.0, rng=rng)]
    for exx, eyy in STEPS:
        frames.append(synthetic.render(pattern, SHAPE, synthetic.UniformStrain(
            exx=exx, eyy=eyy, centre=centre), noise_sigma=1.0, rng=rng))
    return frames


SETTINGS = FieldSettings(subset_size=21, step=8, strain_window=7, region=None,
                         shape_function="affine", search_radius=20)


def check_known_strain(result, exx: float, eyy: float) -> None:
    ok = result.converged & np.isfinite(result.exx)
    assert ok.mean() > 0.9, f"only {ok.mean():.0%} of the points have a strain"
    for measured, truth in ((result.exx[ok], green_lagrange(exx)),
                            (result.eyy[ok], green_lagrange(eyy))):
        assert abs(np.median(measured) - truth) < MEDIAN_TOLERANCE
        assert np.abs(measured - truth).max() < POINT_TOLERANCE
        assert np.percentile(np.abs(measured - truth), 95) < 3.5e-4
    assert np.abs(result.exy[ok]).max() < POINT_TOLERANCE


def test_field_worker_measures_a_known_homogeneous_strain(sequence):
    """Through the real worker (its own process): the reference, then three stretches."""
    updates: list[FieldUpdate] = []
    events: list[tuple[str, str]] = []
    done = threading.Event()

    def deliver(update):
        updates.append(update)
        done.set()

    worker = FieldWorker(SETTINGS, deliver=deliver, event=lambda k, t: events.append((k, t)))
    worker.start()
    try:
        for i, image in enumerate(sequence):
            done.clear()
            worker.offer(Frame(index=i, host_time=float(i), image=image), test_time=float(i))
            # each frame is waited for: the worker may skip frames offered while it is busy
            assert done.wait(timeout=240), f"no field update for frame {i}: events {events}"
    finally:
        worker.close()
    assert [u.frame for u in updates] == [0, 1, 2, 3]
    assert all(u.reference_frame == 0 for u in updates)
    assert ("error" not in {k for k, _ in events}), events
    for update, (exx, eyy) in zip(updates[1:], STEPS):
        check_known_strain(update.result, exx, eyy)
        # displacements too: u = exx (x - cx) about the centre
        r = update.result
        ok = r.converged
        cx = 0.5 * (SHAPE[1] - 1)
        error = r.u[ok] - exx * (r.points[ok, 0] - cx)
        assert np.sqrt(np.mean(error ** 2)) < 0.01 and np.abs(error).max() < 0.06  # px


def test_principal_and_von_mises_of_a_known_strain(sequence):
    engine = FieldEngine(SETTINGS)
    engine.update(sequence[0])
    r = engine.update(sequence[3])
    ok = r.converged & np.isfinite(r.exx)
    gx, gy = green_lagrange(STEPS[2][0]), green_lagrange(STEPS[2][1])
    assert abs(np.median(r.e1[ok]) - gx) < MEDIAN_TOLERANCE
    assert abs(np.median(r.e2[ok]) - gy) < MEDIAN_TOLERANCE
    ezz = -(gx + gy)
    vm = np.sqrt(2 / 9 * ((gx - gy) ** 2 + (gy - ezz) ** 2 + (ezz - gx) ** 2))
    assert abs(np.median(r.von_mises[ok]) - vm) < MEDIAN_TOLERANCE
    # the same components from exx, eyy, exy alone (what a log holds)
    for c in FieldComponent:
        np.testing.assert_allclose(strain_component(c, r.exx, r.eyy, r.exy), r.component(c),
                                   atol=1e-12)


def test_field_message_round_trip(sequence):
    engine = FieldEngine(SETTINGS)
    engine.update(sequence[0])
    r = engine.update(sequence[1])
    update = FieldUpdate(frame=7, host_time=1.0, test_time=2.5, reference_frame=0,
                         subset_size=21, step=8, result=r, compute_s=0.1)
    data = field_message(update).SerializeToString()
    # packed float32 arrays: about 4 bytes a value, 8 values and a status per point
    assert len(data) < 40 * len(r.points) + 200
    back = read_field_message(data)
    live = field_map(update)
    assert back.frame == 7 and back.step == 8 and back.test_time == 2.5
    np.testing.assert_array_equal(back.status, live.status)
    for name in ("u", "v", "exx", "eyy", "exy", "zncc"):
        np.testing.assert_allclose(getattr(back, name), getattr(live, name), rtol=1e-6,
                                   atol=1e-6, equal_nan=True)


def test_field_points_leave_out_blank_subsets():
    image = np.full((120, 200), 128, np.uint8)
    image[:, 100:] = synthetic.render(synthetic.make_speckle(100, 120, seed=1), (120, 100))
    pts = field_points(image, subset_size=21, step=10)
    assert len(pts) and (pts[:, 0] >= 100 - 10).all()  # only where there is a pattern
    region = field_points(image, subset_size=21, step=10, region=(120, 20, 180, 80))
    assert region[:, 0].min() >= 120 and region[:, 0].max() <= 180


def _config(**field):
    return {"camera": {"url": "sim://tensile"}, "field": field}


def test_field_config_defaults_and_strictness():
    cfg = parse_config(_config())
    assert cfg.field.enabled and cfg.field.subset_size == "auto" and cfg.field.component == "exx"
    assert parse_config(_config(range_percent=[0, 2])).field.range_percent == (0, 2)
    for bad, words in (({"subset": 21}, "unknown key"), ({"strain_window": 8}, "odd"),
                       ({"range_percent": [2, 1]}, "high > low"),
                       ({"component": "exz"}, "component"), ({"step": 1}, "step")):
        with pytest.raises(ConfigError, match=words):
            parse_config(_config(**bad))


def test_a_sighup_may_change_what_the_map_shows_not_what_is_measured():
    from daemon.field_hook import FieldHook

    old = parse_config(_config()).field
    shown = parse_config(_config(component="von_mises", range_percent=[0, 5], opacity=0.8)).field
    measured = parse_config(_config(step=12)).field
    assert FieldHook.reloadable(old, shown)
    assert not FieldHook.reloadable(old, measured)


def test_a_frame_without_pattern_gives_no_field_and_says_why():
    events: list[tuple[str, str]] = []
    said = threading.Event()

    def event(kind, text):
        events.append((kind, text))
        said.set()

    worker = FieldWorker(SETTINGS, deliver=lambda u: None, event=event)
    worker.start()
    try:
        worker.offer(Frame(index=0, host_time=0.0, image=np.full(SHAPE, 90, np.uint8)), 0.0)
        assert said.wait(timeout=240)
    finally:
        worker.close()
    assert events[0][0] == "warning" and "no full field" in events[0][1], events
    assert "field.roi" in events[0][1] and worker.updates == 0


def test_the_field_process_speaks_in_types_over_a_real_pipe(sequence):
    """What crosses the pipe: a FieldFrame is answered by a FieldComputed holding the known
    strain, a blank frame by FieldNotPossible, anything else by FieldFailed naming it; FieldReset
    takes a new reference; FieldEnd ends the process."""
    import multiprocessing

    from daemon.field_worker import (
        FieldComputed,
        FieldEnd,
        FieldFailed,
        FieldFrame,
        FieldNotPossible,
        FieldReset,
        _serve,
    )
    ours, theirs = multiprocessing.Pipe()
    settings = FieldSettings(subset_size=21, step=8, strain_window=7, region=None,
                             shape_function="affine", search_radius=20, nice=0)
    server = threading.Thread(target=_serve, args=(theirs, settings), daemon=True)
    server.start()
    ours.send(("frame", sequence[0]))  # yesterday's tuple: refused by name, not unpacked
    reply = ours.recv()
    assert isinstance(reply, FieldFailed) and "got a tuple, not a FieldFrame" in reply.text
    ours.send(FieldFrame(np.full(SHAPE, 90, np.uint8)))
    reply = ours.recv()
    assert isinstance(reply, FieldNotPossible) and "field.roi" in reply.why
    ours.send(FieldFrame(sequence[0]))
    assert isinstance(ours.recv(), FieldComputed)  # the reference
    ours.send(FieldFrame(sequence[2]))
    reply = ours.recv()
    assert isinstance(reply, FieldComputed) and reply.compute_s > 0
    check_known_strain(reply.result, *STEPS[1])
    ours.send(FieldReset())
    ours.send(FieldFrame(sequence[2]))  # the new reference: no strain against itself
    reply = ours.recv()
    ok = reply.result.converged & np.isfinite(reply.result.exx)
    assert np.abs(reply.result.exx[ok]).max() < 1e-6
    ours.send(FieldEnd())
    server.join(timeout=30)
    assert not server.is_alive()
