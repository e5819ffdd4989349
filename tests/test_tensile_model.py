"""Known-answer tests of the simulated tensile test model (drivers/simulated/tensile.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from drivers.simulated.tensile import TensileTestModel, TestPhase

MODEL = TensileTestModel()
# One instant in each phase, plus the very end.
STARTS = MODEL.phase_start_times
T_ELASTIC = 0.5 * STARTS[TestPhase.PLASTIC]
T_PLASTIC = 0.5 * (STARTS[TestPhase.PLASTIC] + STARTS[TestPhase.NECKING])
T_NECKING = 0.5 * (STARTS[TestPhase.NECKING] + MODEL.duration_s)
TIMES = [T_ELASTIC, T_PLASTIC, T_NECKING, MODEL.duration_s]


def hardening_law(ep, m=MODEL):
    """The documented uniform-branch law, written out independently of the model's code."""
    epu = m.uts_strain - m.uts_mpa / m.youngs_modulus_mpa
    return m.yield_stress_mpa + (m.uts_mpa - m.yield_stress_mpa) * (
        1 - (1 - ep / epu) ** m.hardening_exponent)


def test_json_round_trip_rebuilds_the_model_exactly():
    m = TensileTestModel(seed=7, dots=4, duration_s=60.0)
    again = TensileTestModel(**json.loads(m.to_json()))
    assert again == m
    assert all(isinstance(v, (int, float, str)) for v in m.to_dict().values())
    np.testing.assert_array_equal(again.speckle.x, m.speckle.x)


@pytest.mark.parametrize("bad", [
    {"fracture_strain": 0.1},            # below the uniform strain
    {"gauge_length_mm": 57.0},           # extensometer would reach the fillets
    {"neck_offset_mm": 20.0},            # neck outside the gauge length
    {"yield_stress_mpa": 200.0},         # above the UTS
])
def test_inconsistent_parameters_are_refused_with_a_reason(bad):
    with pytest.raises(ValueError, match="TensileTestModel"):
        TensileTestModel(**bad)


def test_phases_follow_in_order_and_strain_reaches_thirty_percent():
    assert [MODEL.phase(t) for t in (-1.0, *TIMES[:3], MODEL.duration_s + 1)] == [
        TestPhase.BEFORE_TEST, TestPhase.ELASTIC, TestPhase.PLASTIC, TestPhase.NECKING,
        TestPhase.FRACTURED]
    assert MODEL.nominal_strain(MODEL.duration_s) >= 0.30
    t = np.linspace(0, MODEL.duration_s, 301)
    assert np.all(np.diff(MODEL.nominal_strain(t)) > 0)
    for e in (0.001, 0.1, 0.3):
        assert MODEL.nominal_strain(MODEL.time_at_strain(e)) == pytest.approx(e, rel=1e-12)


@pytest.mark.parametrize("t", TIMES)
def test_inverse_undoes_displacement_to_1e_9_px(t):
    d = MODEL.deformation(t)
    rng = np.random.default_rng(3)
    X = rng.uniform(-20, MODEL.image_width + 20, 20000)
    Y = rng.uniform(-20, MODEL.image_height + 20, 20000)
    u, v = d.displacement(X, Y)
    X2, Y2 = d.inverse(X + u, Y + v)
    assert np.abs(X2 - X).max() < 1e-9 and np.abs(Y2 - Y).max() < 1e-9
    # The image-grid shortcut (one row solved, broadcast) gives the same numbers.
    gx, gy = np.meshgrid(np.arange(0, 1280, 7.0), np.arange(0, 800, 11.0))
    Xg, Yg = d.inverse(gx, gy)
    Xr, Yr = d.inverse(gx.ravel(), gy.ravel())
    np.testing.assert_allclose(Xg.ravel(), Xr, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Yg.ravel(), Yr, rtol=0, atol=1e-12)


def test_reference_state_is_undeformed_and_fixed_jaw_stays_put():
    X = np.linspace(0, 1280, 101)
    u, v = MODEL.deformation(0.0).displacement(X, np.full_like(X, 100.0))
    assert np.abs(u).max() == 0 and np.abs(v).max() == 0
    for t in TIMES:
        assert MODEL.deformation(t).axial_displacement(MODEL.jaw_faces[0]) == pytest.approx(0, abs=1e-12)


@pytest.mark.parametrize("t", TIMES)
def test_closed_form_displacement_is_the_integral_of_the_strain_field(t):
    d = MODEL.deformation(t)
    x0 = MODEL.jaw_faces[0]
    for X in (150.0, MODEL.gauge_section[0] + 5, MODEL.neck_x, 900.0, MODEL.jaw_faces[1]):
        num, _ = quad(d.axial_strain, x0, X, points=[MODEL.gauge_section[0], MODEL.neck_x,
                                                     MODEL.gauge_section[1]], limit=200,
                      epsabs=1e-12, epsrel=1e-12)
        assert d.axial_displacement(X) == pytest.approx(num, abs=1e-8)
    # ... and dv/dY is the transverse stretch minus one.
    X = np.array([200.0, 600.0, MODEL.neck_x])
    h = 1e-3
    _, v1 = d.displacement(X, np.full(3, MODEL.axis_y + 50 + h))
    _, v0 = d.displacement(X, np.full(3, MODEL.axis_y + 50 - h))
    np.testing.assert_allclose((v1 - v0) / (2 * h), d.transverse_strain(X), atol=1e-9)


def test_gauge_strain_and_load_follow_the_stress_strain_law():
    m = MODEL
    area = m.cross_section_mm2
    x_far = m.gauge_section[0] + 60.0  # in the gauge, far from the neck (7 band widths away)
    h = 1e-3
    for t in np.linspace(0.2, m.duration_s, 40):
        d = m.deformation(t)
        eps = (d.axial_displacement(x_far + h) - d.axial_displacement(x_far - h)) / (2 * h)
        sigma = m.load_n(t) / area
        e_nom = m.nominal_strain(t)
        phase = m.phase(t)
        if phase is TestPhase.ELASTIC:
            assert eps == pytest.approx(e_nom, rel=1e-8)
            assert sigma == pytest.approx(m.youngs_modulus_mpa * eps, rel=1e-8)
        elif phase is TestPhase.PLASTIC:
            assert eps == pytest.approx(e_nom, rel=1e-8)
            ep = eps - sigma / m.youngs_modulus_mpa
            assert sigma == pytest.approx(hardening_law(ep), rel=1e-8)
        else:  # necking: uniform plastic strain frozen at the peak, elastic part unloads
            epu = m.uts_strain - m.uts_mpa / m.youngs_modulus_mpa
            assert eps == pytest.approx(epu + sigma / m.youngs_modulus_mpa, rel=1e-8)
            assert d.axial_strain(m.neck_x) > eps + 0.01 * (e_nom - m.uts_strain) / 0.15


def test_load_rises_elastically_peaks_at_the_uts_and_drops():
    m = MODEL
    area = m.cross_section_mm2
    t = np.linspace(0, m.duration_s, 3001)
    load = m.load_n(t)
    elastic = t < STARTS[TestPhase.PLASTIC]
    np.testing.assert_allclose(load[elastic],
                               m.youngs_modulus_mpa * area * m.nominal_strain(t[elastic]), rtol=1e-12)
    i_peak = int(np.argmax(load))
    assert load[i_peak] == pytest.approx(m.uts_mpa * area, rel=1e-4)  # ~4.7 kN for 6061-O
    assert abs(t[i_peak] - STARTS[TestPhase.NECKING]) <= 2 * (t[1] - t[0])
    assert np.all(np.diff(load[: i_peak + 1]) >= 0) and np.all(np.diff(load[i_peak:]) <= 0)
    assert load[-1] == pytest.approx(m.fracture_load_ratio * m.peak_load_n, rel=1e-12)
    assert m.load_n(m.duration_s + 0.1) == 0.0 and m.load_n(-1.0) == 0.0


@pytest.mark.parametrize("t", TIMES)
def test_extensometer_strain_matches_the_displacement_field(t):
    d = MODEL.deformation(t)
    for xa, xb in [MODEL.gauge_marks, (300.0, 500.0), (MODEL.neck_x - 40, MODEL.neck_x + 40)]:
        x = [xa, xb]
        u, _ = d.displacement(np.array(x), np.full(2, MODEL.axis_y))
        assert MODEL.extensometer_strain(xa, xb, t) == pytest.approx((u[1] - u[0]) / (xb - xa),
                                                                       abs=1e-12)
    # Over the standard gauge length it is the nominal strain, in every phase.
    ts = np.linspace(0, MODEL.duration_s, 200)
    np.testing.assert_allclose(MODEL.extensometer_strain(*MODEL.gauge_marks, ts),
                               MODEL.nominal_strain(ts), rtol=1e-6, atol=1e-12)


def test_transverse_contraction_is_elastic_then_plastic_poisson():
    m = MODEL
    x = m.gauge_section[0] + 60.0
    d = m.deformation(T_ELASTIC)
    assert d.transverse_strain(x) == pytest.approx(-m.poisson_ratio * d.axial_strain(x), rel=1e-9)
    d = m.deformation(STARTS[TestPhase.NECKING])
    eff = -np.log(d.transverse_stretch(x)) / np.log(1 + d.axial_strain(x))  # true-strain ratio
    assert 0.48 < eff < 0.5


def test_crosshead_is_elongation_plus_machine_deflection():
    m = MODEL
    for t in TIMES:
        d = m.deformation(t)
        expected = (d.axial_displacement(m.jaw_faces[1]) * m.mm_per_px
                    + m.load_n(t) / m.machine_stiffness_n_per_mm)
        assert m.crosshead_mm(t) == pytest.approx(expected, rel=1e-12)
    t = np.linspace(0, m.duration_s, 500)
    assert np.all(np.diff(m.crosshead_mm(t)) > 0)
    assert m.crosshead_mm(m.duration_s + 5) == m.crosshead_mm(m.duration_s)


def test_dog_bone_outline_and_dots():
    m = TensileTestModel(dots=3)
    c, a = m.centre_x, m.axis_y
    assert m.half_width_px(c) == pytest.approx(m.gauge_width_mm / 2 / m.mm_per_px)
    assert m.half_width_px(m.jaw_faces[0]) == pytest.approx(m.grip_width_mm / 2 / m.mm_per_px)
    X = np.linspace(m.gauge_section[0] - 200, m.gauge_section[0], 2001)
    hw = m.half_width_px(X)
    assert np.all(np.diff(hw) <= 0) and np.abs(np.diff(hw)).max() < 0.5  # continuous fillet
    assert m.specimen_mask(c, a + 70) and not m.specimen_mask(c, a + 80)
    centres = m.dot_centres
    np.testing.assert_allclose(centres[[0, -1], 0], m.gauge_marks)
    np.testing.assert_allclose(m.reference_intensity(centres[:, 0], centres[:, 1]), m.dot_level)
    assert m.reference_intensity(c, a + 300) == m.background_level


@settings(max_examples=40, deadline=None)
@given(uts_strain=st.floats(0.08, 0.3), extra=st.floats(0.05, 0.3), neck_offset=st.floats(-8, 8),
       neck_width=st.floats(2.0, 5.5), yield_mpa=st.floats(30, 120), frac=st.floats(0, 1))
# a sharp, strong neck on which plain Newton cycled (found by hypothesis in CI)
@example(uts_strain=0.125, extra=0.28125, neck_offset=0.0, neck_width=2.0, yield_mpa=30.0, frac=1.0)
def test_any_consistent_model_inverts_exactly_and_keeps_its_nominal_strain(
        uts_strain, extra, neck_offset, neck_width, yield_mpa, frac):
    m = TensileTestModel(uts_strain=uts_strain, fracture_strain=uts_strain + extra,
                         neck_offset_mm=neck_offset, neck_width_mm=neck_width,
                         yield_stress_mpa=yield_mpa, uts_mpa=yield_mpa + 60.0)
    t = frac * m.duration_s
    d = m.deformation(t)
    X = np.linspace(-20, m.image_width + 20, 4001)
    Y = np.linspace(m.axis_y - 130, m.axis_y + 130, 4001)
    u, v = d.displacement(X, Y)
    X2, Y2 = d.inverse(X + u, Y + v)
    assert np.abs(X2 - X).max() < 1e-9 and np.abs(Y2 - Y).max() < 1e-9
    assert m.extensometer_strain(*m.gauge_marks, t) == pytest.approx(m.nominal_strain(t), rel=1e-6,
                                                                       abs=1e-12)
    assert m.load_n(t) >= 0
