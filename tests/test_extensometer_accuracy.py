"""The live extensometer against the simulated specimen's true strain, over a whole test.

The camera renders in exact mode (the analytic speckle at the inverse-mapped coordinates, so the
images carry no interpolation error of their own) with sensor noise of 2 grey levels.
"""
from __future__ import annotations

import numpy as np
import pytest

from rundata import RunLog, demo_config, strainwatch

#: ISO 9513 class 0.5: relative error 0.5 % of reading, or 1.5 um, whichever is larger.
RELATIVE_LIMIT = 0.005
ABSOLUTE_LIMIT_MM = 1.5e-3


@pytest.fixture(scope="module")
def exact_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exact")
    cfg = demo_config(tmp, camera="sim://tensile?fps=10&mode=exact&noise=2", speed=30.0, grid=False)
    r = strainwatch("run", "-c", str(cfg), "--headless", "--out", str(tmp / "out"))
    assert r.returncode == 0, r.stdout + r.stderr
    log = RunLog(tmp / "out" / "run.mcap")
    model = log.model
    res = [m for m in log.messages["/results"] if m["extensometer"]["strain"] is not None]
    ext = res[0]["extensometer"]
    xa, xb = ext["point_a"][0], ext["point_b"][0]
    # The reference is the first frame, which may already be slightly strained.
    ref = model.extensometer_strain(xa, xb, res[0]["device_time"])
    t = np.array([m["device_time"] for m in res])
    true = np.array([(1 + model.extensometer_strain(xa, xb, ti)) / (1 + ref) - 1 for ti in t])
    measured = np.array([m["extensometer"]["strain"] for m in res])
    gauge_mm = ext["l0_px"] * model.mm_per_px
    return model, t, true, measured, gauge_mm, len(log.messages["/results"])


def test_the_extensometer_never_lost_the_specimen(exact_run):
    model, t, true, measured, gauge_mm, n_results = exact_run
    assert len(measured) == n_results >= 15
    assert true.max() > 0.30  # the test ran through necking to at least 30 % strain


def test_plastic_range_within_half_a_percent_of_reading(exact_run):
    model, t, true, measured, _, _ = exact_run
    plastic = (true > 0.01) & (true <= model.uts_strain)
    assert plastic.sum() >= 5
    rel = np.abs(measured[plastic] - true[plastic]) / true[plastic]
    assert rel.max() <= RELATIVE_LIMIT, rel


def test_elastic_and_plastic_range_meet_iso_9513_class_half(exact_run):
    model, t, true, measured, gauge_mm, _ = exact_run
    loading = (true > 0) & (true <= model.uts_strain)
    assert loading.sum() >= 8
    limit = np.maximum(RELATIVE_LIMIT * true[loading], ABSOLUTE_LIMIT_MM / gauge_mm)
    err = np.abs(measured[loading] - true[loading])
    assert np.all(err <= limit), np.column_stack([true[loading], err, limit])
