"""Noise floor of a static set-up and speckle pattern quality."""
from __future__ import annotations

import numpy as np
import pytest

from dic_core import synthetic as S
from dic_core.noise_floor import noise_floor
from dic_core.pattern_quality import estimate_noise, pattern_quality, speckle_size

from dicdata import SHAPE, pattern, render


def test_noise_floor_of_static_frames_with_vibration():
    frames = [render(seed=60)] + [render(S.Translation(0.05 * k, -0.03 * k), seed=60 + k)
                                  for k in range(1, 4)]
    nf = noise_floor(frames, subset_size=31, step=10, strain_window=7)
    assert nf.n_frames == 4 and nf.converged_fraction == 1.0
    assert 0.002 < nf.displacement < 0.007  # the floor of this pattern at 2 grey levels
    assert np.allclose(nf.rigid_motion[:, 0], [0.05, 0.10, 0.15], atol=0.002)  # vibration
    assert 1e-5 < nf.strain_exx < 3e-4 and nf.vsg_size == 6 * 10 + 31
    with pytest.raises(ValueError, match="at least 2"):
        noise_floor(frames[:1])


def test_noise_estimate():
    clean = render(noise=0, bit_depth=None, pat=pattern(mean_radius=3.0))
    rng = np.random.default_rng(0)
    noisy = clean + rng.normal(0, 3.0, clean.shape)
    assert estimate_noise(noisy) == pytest.approx(3.0, rel=0.25)


def test_speckle_size_grows_with_the_spots():
    small = speckle_size(render(noise=0, pat=pattern(seed=2, mean_radius=1.5)))
    large = speckle_size(render(noise=0, pat=pattern(seed=2, mean_radius=3.0)))
    assert 2.0 < small < large < 16.0
    assert large / small == pytest.approx(2.0, rel=0.3)


def test_pattern_quality_predicts_the_subset_size():
    img = render(seed=70, pat=pattern(mean_radius=1.5))
    q = pattern_quality(img, noise_sigma=2.0, target_noise=0.01)
    assert np.all(np.diff(q.predicted_noise) < 0)  # bigger subsets, less noise
    assert q.min_subset_size is not None and q.min_subset_size <= 25
    # The prediction matches the correlation noise measured at subset 31 (~0.004 px).
    k = list(q.subset_sizes).index(31)
    assert 0.003 < q.predicted_noise[k] < 0.008
    dull = pattern_quality((img // 8 + 100).astype(np.uint8), noise_sigma=2.0, target_noise=0.01)
    assert dull.mean_intensity_gradient < q.mean_intensity_gradient / 4
    assert dull.min_subset_size is None or dull.min_subset_size > q.min_subset_size
