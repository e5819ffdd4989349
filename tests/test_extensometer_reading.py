"""The extensometer's science in dic_core, on tracking results of exactly known displacement:
its layout, the marks' fits and their rules, the strain in mm, the width strain, the status and
the uncertainty, and the reading's log JSON (key for key the schema's)."""
from __future__ import annotations

import numpy as np
import pytest

from daemon.log_schemas import RESULT_SCHEMA
from dic_core.extensometer import gauge_band_points, mark_displacement_sigma
from dic_core.extensometer_reading import (ExtensometerReading, ExtensometerStatus,
                                           extensometer_layout, fit_mark, read_extensometer,
                                           strain_on_plane, width_strain)
from dic_core.plane_mapping import fixed_scale_mapping
from dic_core.point_status import PointStatus
from dic_core.tracking import TrackResult, typical_motion

A, B = (120.0, 100.0), (520.0, 100.0)  # a 400 px horizontal gauge
EXX, EYY, CX, CY = 2e-3, -6e-4, 320.0, 100.0
BAND = dict(band_half_length=20, band_half_width=60, band_step=20)


def _result(points, *, sigma=0.01, status=None, zncc=None) -> TrackResult:
    """A tracking result of ``points`` in the uniform strain (EXX, EYY) about (CX, CY)."""
    p = np.asarray(points, float)
    n = len(p)
    return TrackResult(points=p, u=EXX * (p[:, 0] - CX), v=EYY * (p[:, 1] - CY),
                       zncc=np.full(n, 0.99) if zncc is None else np.asarray(zncc, float),
                       iterations=np.full(n, 3),
                       status=np.full(n, PointStatus.CONVERGED, np.int8) if status is None
                       else np.asarray(status, np.int8),
                       sigma_u=np.full(n, sigma), sigma_v=np.full(n, sigma))


def test_layout_single_subsets_bands_and_rows():
    single = extensometer_layout(A, B)
    np.testing.assert_array_equal(single.points, [A, B])
    assert single.angle_deg == 0.0 and not single.measures_width
    band = extensometer_layout(A, B, **BAND)
    np.testing.assert_array_equal(band.band_a, gauge_band_points(A, half_length=20, half_width=60,
                                                                 step=20))
    assert len(band.band_a) == len(band.band_b) == 21 and band.measures_width
    rows = extensometer_layout(A, B, transverse_half_width=50, transverse_step=40)
    # default rows' half-length: 0.4 of the 400 px gauge, about the middle (320, 100)
    np.testing.assert_array_equal(np.unique(rows.transverse[:, 0]), 320 + 40 * np.arange(-4, 5))
    np.testing.assert_array_equal(np.unique(rows.transverse[:, 1]), [50.0, 150.0])
    np.testing.assert_array_equal(rows.points[2:], rows.transverse)  # marks first, then rows
    turned = extensometer_layout((100.0, 100.0), (100.0, 300.0))
    assert turned.angle_deg == 90.0
    with pytest.raises(ValueError, match="together"):
        extensometer_layout(A, B, band_half_width=10)
    with pytest.raises(ValueError, match="coincide"):
        extensometer_layout(A, A)


def test_reading_of_a_known_uniform_strain_with_bands():
    layout = extensometer_layout(A, B, **BAND)
    r = read_extensometer(layout, _result(layout.points, sigma=0.01))
    assert r.status is ExtensometerStatus.CONVERGED and r.converged
    # exact for a linear field: the marks move by EXX * (x - CX), the gauge stretches by EXX
    assert r.strain == pytest.approx(EXX, abs=1e-14)
    assert r.length_px == pytest.approx(400 * (1 + EXX), abs=1e-10) and r.l0_px == 400.0
    np.testing.assert_allclose(r.current_a, [A[0] + EXX * (A[0] - CX), A[1]], atol=1e-12)
    # the width strain from the bands' gradient across: exactly EYY
    assert r.transverse_strain == pytest.approx(EYY, abs=1e-13)
    assert r.band_points_used == (21, 21) and r.zncc == (0.99, 0.99)
    # equal sigma, equal weights over a symmetric band: each mark sigma / sqrt(21), two marks
    assert r.strain_sigma == pytest.approx(np.sqrt(2 * 0.01 ** 2 / 21) / 400, rel=1e-9)


def test_reading_with_transverse_rows_and_on_the_specimen_plane():
    layout = extensometer_layout(A, B, transverse_half_width=50, transverse_step=40)
    plane = fixed_scale_mapping(0.08)
    r = read_extensometer(layout, _result(layout.points), mapping=plane, reference_frames=8)
    # a uniform scale: the strain on the plane is the image's; the lengths in mm
    assert r.strain == pytest.approx(EXX, abs=1e-13)
    assert r.l0_mm == pytest.approx(400 * 0.08, abs=1e-12)
    assert r.length_mm == pytest.approx(400 * 0.08 * (1 + EXX), abs=1e-12)
    assert r.transverse_strain == pytest.approx(EYY, abs=1e-13)
    assert r.band_points_used is None and r.reference_frames == 8
    # a single subset states its own sigma: the strain's is sqrt(2) sigma / L0
    assert r.strain_sigma == pytest.approx(np.sqrt(2) * 0.01 / 400, rel=1e-12)


def test_strain_and_width_on_a_plane_match_the_image_for_a_uniform_scale():
    plane = fixed_scale_mapping(0.05)
    e, l0, length = strain_on_plane(plane, A, B, (-0.4, 0.0), (0.4, 0.0))
    assert e == pytest.approx(0.8 / 400, abs=1e-14)
    assert (l0, length) == (pytest.approx(20.0), pytest.approx(20.04))
    gauges = [(np.array(A), np.zeros(2), np.array([0.0, EYY]))]
    assert width_strain(gauges, half_width=60, angle_deg=0.0, mapping=plane) == \
        pytest.approx(EYY, abs=1e-13)
    assert width_strain(gauges, half_width=60, angle_deg=0.0) == pytest.approx(EYY, abs=1e-15)
    assert width_strain([(np.array(A), np.zeros(2), np.full(2, np.nan))], half_width=60,
                        angle_deg=0.0) is None


def test_a_mark_keeps_the_subsets_it_has_left_and_is_lost_only_below_three():
    """A band that lost most of its subsets still measures its mark from the rest, exactly for a
    uniform strain, with the larger uncertainty they give; below 3 the mark is lost, by name."""
    layout = extensometer_layout(A, B, **BAND)
    full = read_extensometer(layout, _result(layout.points))
    status = np.full(42, PointStatus.CONVERGED, np.int8)
    status[21:21 + 16] = PointStatus.LOST  # 5 of mark B's 21 subsets left, at one end of the band
    r = read_extensometer(layout, _result(layout.points, status=status))
    assert r.status is ExtensometerStatus.CONVERGED and r.band_points_used == (21, 5)
    assert r.strain == pytest.approx(EXX, abs=1e-13)
    assert r.strain_sigma > full.strain_sigma  # fewer subsets, one-sided: a larger uncertainty
    status[21:21 + 19] = PointStatus.LOST  # 2 left: too few for a fit
    r = read_extensometer(layout, _result(layout.points, status=status))
    assert r.status is ExtensometerStatus.MARK_B_LOST and not r.converged
    assert r.strain is None and r.length_px is None and r.transverse_strain is None
    assert r.strain_sigma is None and r.band_points_used == (21, 2)
    assert np.all(np.isnan(r.current_b)) and np.all(np.isfinite(r.current_a))
    # a single subset must converge itself: low correlation loses its mark
    single = extensometer_layout(A, B)
    for lost, want in (([1, 0], ExtensometerStatus.MARK_A_LOST),
                       ([1, 1], ExtensometerStatus.BOTH_MARKS_LOST)):
        st = np.where(lost, PointStatus.LOW_CORRELATION, PointStatus.CONVERGED)
        r = read_extensometer(single, _result(single.points, status=st))
        assert r.status is want and r.strain is None and r.to_json()["status"] == "lost"


def test_mark_fit_weights_by_each_subsets_sigma():
    p = gauge_band_points((0.0, 0.0), half_length=0, half_width=20, step=10)  # 5 across
    status = np.zeros(5, np.int8)
    sigma = np.array([0.01, 0.02, 0.01, 0.02, 0.01])
    # a constant displacement: any weights fit it exactly
    f = fit_mark(p, np.full(5, 0.3), np.full(5, -0.2), status, sigma, sigma, (0.0, 0.0))
    np.testing.assert_allclose(f.displacement, [0.3, -0.2], atol=1e-14)
    w = 1 / (2 * sigma ** 2)
    np.testing.assert_allclose(mark_displacement_sigma(p, sigma, sigma, (0, 0), weights=w),
                               f.sigma, rtol=1e-12)
    # by hand: intercept of a weighted line fit through symmetric points with symmetric
    # weights is the weighted mean, variance sum(w^2 s^2) / sum(w)^2
    want = np.sqrt(np.sum(w ** 2 * sigma ** 2)) / np.sum(w)
    np.testing.assert_allclose(f.sigma, [want, want], rtol=1e-12)
    # a single subset states its own sigma, unweighted
    np.testing.assert_allclose(mark_displacement_sigma(p[2:3], [0.03], [0.04], (0, 0)),
                               [0.03, 0.04])


def test_typical_motion_is_the_median_of_the_converged_points():
    p = np.zeros((4, 2))
    r = TrackResult(points=p, u=np.array([3.0, 4.0, 0.0, 100.0]), v=np.array([4.0, 3.0, 1.0, 0.0]),
                    zncc=np.ones(4), iterations=np.ones(4),
                    status=np.array([0, 0, 0, PointStatus.LOST], np.int8))
    assert typical_motion(r) == 5.0  # |(3, 4)|, |(4, 3)|, |(0, 1)|: the lost one left out
    none = TrackResult(points=p[:0], u=np.empty(0), v=np.empty(0), zncc=np.empty(0),
                       iterations=np.empty(0), status=np.empty(0, np.int8))
    assert typical_motion(none) == 0.0
    lost = TrackResult(points=p, u=np.zeros(4), v=np.zeros(4), zncc=np.ones(4),
                       iterations=np.ones(4), status=np.full(4, PointStatus.DIVERGED, np.int8))
    assert typical_motion(lost) == float("inf")


def _schema_keys():
    ext = RESULT_SCHEMA["properties"]["extensometer"]
    return set(ext["properties"]), set(ext["required"])


@pytest.mark.parametrize("options, extra", [
    ({}, set()),
    (BAND, {"band_points_used", "transverse_strain"}),
    ({"transverse_half_width": 50, "transverse_step": 40}, {"transverse_strain"}),
])
def test_the_log_json_has_the_schema_keys_and_reads_back(options, extra):
    import jsonschema

    layout = extensometer_layout(A, B, **options)
    for mapping, more in ((None, set()), (fixed_scale_mapping(0.08), {"l0_mm", "length_mm"})):
        r = read_extensometer(layout, _result(layout.points), mapping=mapping)
        js = r.to_json()
        declared, required = _schema_keys()
        assert set(js) == required | extra | more and set(js) <= declared
        assert list(js)[:9] == ["point_a", "point_b", "current_a", "current_b", "l0_px",
                                "length_px", "strain", "status", "zncc"]
        jsonschema.validate(js, RESULT_SCHEMA["properties"]["extensometer"])
        assert ExtensometerReading.from_json(js).to_json() == js
    lost = read_extensometer(layout, _result(layout.points,
                                             status=np.full(len(layout.points), 2, np.int8)))
    js = lost.to_json()
    assert js["current_a"] == [None, None] and js["strain"] is None and js["status"] == "lost"
    jsonschema.validate(js, RESULT_SCHEMA["properties"]["extensometer"])
    with pytest.raises(ValueError, match="lacks strain"):
        ExtensometerReading.from_json({"current_a": [1, 2], "current_b": [3, 4]})
