"""The daemon's grid with the default settings measures a necking band as `strainwatch analyze`
does (issue 13 §2: one default right everywhere): unset, ``tracking.shape_function`` is ``auto``
for the grid and the field (quadratic where a subset is not affine) and ``affine`` for the
extensometer's gauge marks."""
from __future__ import annotations

import numpy as np

from daemon.config import TrackingConfig, parse_config
from daemon.field_worker import field_settings
from daemon.load_history import LoadAtFrame, LoadMethod
from daemon.measurement import Measurement
from dic_core import synthetic as S
from drivers.base import Frame

SHAPE = (240, 400)
CENTRE = ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)
NO_LOAD = LoadAtFrame(None, None, LoadMethod.NONE, None)


def _grid_error(**tracking) -> float:
    """RMS displacement error of the daemon's grid (subset 31, every 10 px) over a 30 % necking
    band, 30 px wide, with noise of 2 grey levels in both frames."""
    pat = S.make_speckle(SHAPE[1], SHAPE[0], seed=4, mean_radius=1.5, coverage=0.35)
    rng = np.random.default_rng(1)
    neck = S.NeckingBand(peak_strain=0.3, width=30.0, centre=CENTRE)
    frames = [S.render(pat, SHAPE, d, supersample=4, noise_sigma=2.0, rng=rng)
              for d in (None, neck)]
    config = TrackingConfig.model_validate({"grid": {"roi": [60, 40, 340, 200], "step": 10,
                                                     "subset_size": 31}, **tracking})
    m = Measurement(config)
    for k, image in enumerate(frames):
        r = m.measure(Frame(k, float(k), image), NO_LOAD, test_time=float(k))
    ok = r.status == 0
    assert ok.mean() > 0.95
    ut, vt = neck.displacement(r.points[:, 0], r.points[:, 1])
    return float(np.sqrt(np.mean(np.r_[(r.u - ut)[ok], (r.v - vt)[ok]] ** 2)))


def test_the_default_grid_follows_a_necking_band_to_the_engines_target():
    default = _grid_error()
    affine = _grid_error(shape_function="affine")
    assert default <= 0.01  # the engine's target for the necking band (analyze meets it too)
    assert affine > 3 * default  # what the old live default (affine) measured


def test_unset_the_grid_is_auto_and_the_marks_affine_set_it_applies_to_all():
    unset = TrackingConfig()
    assert (unset.grid_shape_function, unset.extensometer_shape_function) == ("auto", "affine")
    chosen = TrackingConfig(shape_function="quadratic")
    assert (chosen.grid_shape_function, chosen.extensometer_shape_function) == ("quadratic",
                                                                                "quadratic")
    config = parse_config({"camera": {"url": "sim://tensile"}, "field": {"enabled": True}})
    assert field_settings(config).shape_function == "auto"
