"""The run says what its extensometer's marks go through (issue 13 §3): a band measured from part
of its subsets, a mark lost and back, each said once when it changes, and counted for the
summary — on readings made by dic_core from tracking results with known statuses."""
from __future__ import annotations

import numpy as np

from daemon.events import EventKind
from daemon.extensometer_watch import ExtensometerWatch
from dic_core.extensometer_reading import extensometer_layout, read_extensometer
from dic_core.point_status import PointStatus
from dic_core.tracking import TrackResult

A, B = (120.0, 100.0), (520.0, 100.0)
LAYOUT = extensometer_layout(A, B, band_half_length=20, band_half_width=60, band_step=20)


def _reading(lost_in_b: int):
    p = LAYOUT.points
    n = len(p)
    status = np.full(n, PointStatus.CONVERGED, np.int8)
    status[21:21 + lost_in_b] = PointStatus.LOW_CORRELATION
    r = TrackResult(points=p, u=2e-3 * (p[:, 0] - 320), v=np.zeros(n), zncc=np.full(n, 0.99),
                    iterations=np.full(n, 3), status=status, sigma_u=np.full(n, 0.01),
                    sigma_v=np.full(n, 0.01))
    return read_extensometer(LAYOUT, r)


def test_changes_are_said_once_and_every_frame_is_counted():
    watch = ExtensometerWatch(band_sizes=(21, 21))
    lost_b = [0, 0, 4, 5, 4, 19, 19, 19, 6, 0, 0]  # whole, partial x3, lost x3, partial, whole
    said = {i: watch.see(i, _reading(n)) for i, n in enumerate(lost_b)}
    texts = {i: [t for _, t in ev] for i, ev in said.items() if ev}
    assert list(texts) == [2, 5, 8, 9]
    assert texts[2] == ["extensometer: mark B measured from 17 of 21 subsets of its band from "
                        "frame 2 (the rest did not converge); the strain goes on, with the larger "
                        "uncertainty it states"]
    assert said[5] == [(EventKind.WARNING, "extensometer: mark B lost at frame 5 (2 of 21 subsets "
                                           "converged): no strain until it is back")]
    assert texts[8] == ["extensometer: mark B measured from 15 of 21 subsets of its band from "
                        "frame 8 (the rest did not converge); the strain goes on, with the larger "
                        "uncertainty it states"]
    assert texts[9] == ["extensometer: mark B's whole band converges again from frame 9"]
    assert watch.frames == 11 and watch.frames_with_strain == 8
    assert watch.frames_lost == [0, 3] and watch.frames_partial == [0, 4]
    assert watch.summary() == ("a strain in 8 of 11 analysed frames, mark B lost in 3, mark B on "
                               "part of its band in 4")


def test_a_run_whose_marks_stay_whole_says_nothing():
    watch = ExtensometerWatch(band_sizes=(21, 21))
    assert all(watch.see(i, _reading(0)) == [] for i in range(5))
    assert watch.see(5, None) == [] and watch.summary() is None


def _shifted(shift_x: float, exx: float):
    p = LAYOUT.points
    n = len(p)
    r = TrackResult(points=p, u=shift_x + exx * (p[:, 0] - 320), v=np.zeros(n),
                    zncc=np.full(n, 0.99), iterations=np.full(n, 3),
                    status=np.full(n, PointStatus.CONVERGED, np.int8), sigma_u=np.full(n, 0.01),
                    sigma_v=np.full(n, 0.01))
    return read_extensometer(LAYOUT, r)


def test_a_jump_of_the_specimen_is_said_with_the_strain_change_across_it():
    """A grip slip: 25 px at once between frames 2 and 3, the strain jumping 0.3 % with it."""
    watch = ExtensometerWatch(band_sizes=(21, 21))
    steps = [(0.0, 1e-3), (0.5, 1.1e-3), (1.0, 1.2e-3), (26.0, 4.2e-3), (26.5, 4.3e-3)]
    said = [watch.see(i, _shifted(x, e)) for i, (x, e) in enumerate(steps)]
    assert [len(s) for s in said] == [0, 0, 0, 1, 0]
    kind, text = said[3][0]
    assert kind is EventKind.WARNING
    assert text == ("extensometer: the specimen jumped 25.0 px between frames 2 and 3 (a grip "
                    "slipping?) and was found again; the strain changed by +0.300 % across it: "
                    "check those frames before trusting the strain across the jump")
    assert watch.jumps == 1 and "1 jump(s) of the specimen" in watch.summary()
