"""Known-answer checks on real DIC images (DIC Challenge), skipped when the data is absent."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dic_core.roi import Circle, RegionOfInterest, grid_points, roi_mask
from dic_core.tracking import PointStatus, SubsetTracker

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
S05 = DATA / "dic_challenge" / "sample05"
OHT = DATA / "oht_cfrp"


def _read(p):
    import cv2

    return cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)


@pytest.mark.skipif(not S05.is_dir(), reason=f"DIC Challenge sample05 absent ({S05})")
def test_sample05_tenth_of_a_pixel_translation():
    ref = _read(S05 / "reference.tif")
    truth = np.loadtxt(S05 / "truth.csv", delimiter=",")
    pts = grid_points(ref.shape, subset_size=31, step=8)
    tr = SubsetTracker(ref, pts, subset_size=31, spline_order=5, prefilter_sigma=0.5)
    r = tr.track(_read(S05 / "def_001_x0.10_y0.10_n2_c100_r20.tif"))
    assert np.all(r.status == PointStatus.CONVERGED)
    xs = np.unique(pts[:, 0])
    err = np.array([r.u[pts[:, 0] == x].mean() for x in xs]) - truth[xs.astype(int), 2]
    # The targets are 0.001 / 0.001 px (bench/accuracy.py); this checks looser bounds.
    assert abs(err.mean()) < 0.002 and err.std() < 0.002
    assert abs(r.v.mean() - 0.1) < 0.002


@pytest.mark.skipif(not OHT.is_dir(), reason=f"OHT CFRP images absent ({OHT})")
def test_oht_cfrp_agrees_with_dice_away_from_the_hole():
    rows = [ln for ln in (OHT / "dice_reference" / "DICe_solution_05.txt").read_text().splitlines()
            if ln and ln[0].isdigit()]
    sol = np.array([[float(x) for x in ln.split(",")] for ln in rows])
    ref = _read(OHT / "oht_cfrp_00.tiff")
    mask = roi_mask(RegionOfInterest(exclude=(Circle(194, 543, 51),)), ref.shape)
    tr = SubsetTracker(ref, sol[:, :2], subset_size=27, mask=mask)
    for k in range(1, 6):  # consecutive frames, as in a test (v reaches 5.5 px)
        r = tr.track(_read(OHT / f"oht_cfrp_{k:02d}.tiff"))
    far = np.hypot(sol[:, 0] - 194, sol[:, 1] - 543) > 51 + 40
    ok = (r.status == PointStatus.CONVERGED) & far
    assert ok.sum() >= 0.95 * far.sum()
    d = np.r_[r.u[ok] - sol[ok, 2], r.v[ok] - sol[ok, 3]]
    assert np.sqrt(np.mean(d ** 2)) < 0.02
