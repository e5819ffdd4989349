"""The full field's grid chosen from the pattern: known answers against pattern_quality's own
prediction (an independent computation: uniform filters, not integral images), a background
that must not decide, and a point budget that holds."""
from __future__ import annotations

import numpy as np
import pytest

from daemon.config import ConfigError, parse_config
from daemon.field_worker import FieldEngine, FieldSettings, field_settings
from dic_core import synthetic
from dic_core.field import field_points
from dic_core.field_grid import SUBSET_SIZES, choose_field_grid
from dic_core.pattern_quality import pattern_quality

SHAPE = (240, 360)


def speckle(noise: float, *, radius: float = 2.5, seed: int = 4) -> np.ndarray:
    pattern = synthetic.make_speckle(SHAPE[1], SHAPE[0], mean_radius=radius, seed=seed)
    return synthetic.render(pattern, SHAPE, noise_sigma=noise, rng=np.random.default_rng(seed))


def expected_subset(image: np.ndarray, noise: float, target: float) -> int:
    """The rule, evaluated with pattern_quality on an all-speckle image at the true noise."""
    q = pattern_quality(image, noise_sigma=noise, target_noise=target, subset_sizes=SUBSET_SIZES)
    for s, predicted in zip(q.subset_sizes, q.predicted_noise):
        if predicted <= target and s >= 2 * q.speckle_size:
            return int(s)
    return int(q.subset_sizes[-1])


@pytest.mark.parametrize("noise, target", [(2.0, 0.02), (2.0, 0.01), (6.0, 0.02)])
def test_the_subset_is_the_smallest_that_meets_the_noise_and_spans_two_speckles(noise, target):
    image = speckle(noise)
    grid = choose_field_grid(image, target_noise=target)
    want = expected_subset(image, noise, target)
    # the noise is estimated from the image here (pattern_quality was told it): one candidate apart
    i, j = SUBSET_SIZES.index(grid.subset_size), SUBSET_SIZES.index(want)
    assert abs(i - j) <= 1, (grid.chosen, want)
    assert grid.predicted_noise == pytest.approx(
        pattern_quality(image, noise_sigma=noise, subset_sizes=(grid.subset_size,)).predicted_noise[0],
        rel=0.35)
    assert grid.subset_size >= 2 * grid.speckle_size
    assert f"subset {grid.subset_size} px for {target:g} px" in grid.chosen


def test_more_noise_or_a_tighter_target_asks_a_larger_subset():
    quiet = choose_field_grid(speckle(1.0), target_noise=0.02).subset_size
    noisy = choose_field_grid(speckle(8.0), target_noise=0.02).subset_size
    tight = choose_field_grid(speckle(1.0), target_noise=0.004).subset_size
    assert noisy > quiet and tight > quiet


def test_coarser_speckle_asks_a_larger_subset():
    fine = choose_field_grid(speckle(1.0, radius=1.5), target_noise=0.05)
    coarse = choose_field_grid(speckle(1.0, radius=5.0), target_noise=0.05)
    assert coarse.speckle_size > 2 * fine.speckle_size
    assert coarse.subset_size > fine.subset_size >= 2 * fine.speckle_size


def test_a_blank_background_does_not_decide_the_subset_and_gets_no_points():
    """A specimen over two thirds of the frame's width of blank background: pattern_quality over
    the whole frame asks for the largest subset; the field's choice is that of the specimen alone."""
    spec = speckle(2.0)
    frame = np.full((SHAPE[0], 3 * SHAPE[1]), 200, np.uint8)
    frame[:, SHAPE[1]:2 * SHAPE[1]] = spec
    assert pattern_quality(frame, target_noise=0.02).min_subset_size in (None, 81, 101)
    alone = choose_field_grid(spec, target_noise=0.02)
    framed = choose_field_grid(frame, target_noise=0.02)
    assert framed.subset_size == alone.subset_size
    assert framed.speckle_size == pytest.approx(alone.speckle_size, rel=0.15)
    x = framed.points[:, 0]
    half = framed.subset_size // 2
    assert x.min() >= SHAPE[1] - half and x.max() < 2 * SHAPE[1] + half


def test_the_step_is_the_smallest_within_the_point_budget():
    image = speckle(2.0)
    for budget in (150, 600, 2000):
        grid = choose_field_grid(image, subset_size=21, max_points=budget)
        assert len(grid.points) <= budget
        if grid.step > 7:  # the least step is a third of the subset
            finer = field_points(image, subset_size=21, step=grid.step - 1)
            assert len(finer) > budget
    roomy = choose_field_grid(image, subset_size=21, max_points=10**6)
    assert roomy.step == 7 and "step 7 px for at most" in roomy.chosen


def test_given_sizes_are_kept_and_a_blank_frame_gives_no_points():
    grid = choose_field_grid(speckle(2.0), subset_size=31, step=9)
    assert (grid.subset_size, grid.step) == (31, 9)
    assert np.isnan(grid.predicted_noise) and "configured" in grid.chosen
    assert np.array_equal(grid.points, field_points(speckle(2.0), subset_size=31, step=9))
    assert len(choose_field_grid(np.full(SHAPE, 90, np.uint8)).points) == 0


def test_the_field_config_defaults_to_on_and_auto():
    cfg = parse_config({"camera": {"url": "sim://tensile"}})
    f = cfg.field
    assert f.enabled and f.subset_size == "auto" and f.step == "auto" and f.roi is None
    assert f.target_noise_px == 0.02 and f.max_points == 10_000
    s = field_settings(cfg)
    assert s.subset_size is None and s.step is None and s.region is None
    given = field_settings(parse_config({"camera": {"url": "sim://tensile"},
                                         "field": {"subset_size": 25, "step": 9}}))
    assert (given.subset_size, given.step) == (25, 9)
    for bad, words in (({"subset_size": 5}, "outside 11..301"), ({"step": 500}, "outside 2..200"),
                       ({"target_noise_px": 0}, "greater than 0"), ({"max_points": 1}, "max_points")):
        with pytest.raises(ConfigError, match=words):
            parse_config({"camera": {"url": "sim://tensile"}, "field": bad})


def test_the_engine_measures_on_the_grid_it_chose():
    image = speckle(2.0)
    engine = FieldEngine(FieldSettings(subset_size=None, step=None, strain_window=7, region=None,
                                       shape_function="affine", search_radius=20,
                                       max_points=800))
    result = engine.update(image)
    grid = choose_field_grid(image, max_points=800)
    assert (engine.grid.subset_size, engine.grid.step) == (grid.subset_size, grid.step)
    assert np.array_equal(result.points, grid.points) and len(result.points) <= 800
    assert result.converged.all()
    assert result.vsg_size == pytest.approx(6 * grid.step + grid.subset_size)
