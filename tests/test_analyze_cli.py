"""`strainwatch analyze`: real image files in, CSV (and JSON summary) out."""
from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest

from daemon.cli import main
from dic_core import synthetic as S

from dicdata import CENTRE, render


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    d = tmp_path_factory.mktemp("analyze")
    ref = d / "ref.png"
    cv2.imwrite(str(ref), render(seed=80))
    # Deformed images: an 8-bit TIFF and a 16-bit PNG.
    a = d / "def1.tif"
    cv2.imwrite(str(a), render(S.UniformStrain(0.01, centre=CENTRE), seed=81))
    b = d / "def2.png"
    cv2.imwrite(str(b), render(S.UniformStrain(0.02, centre=CENTRE), seed=82).astype(np.uint16) * 257)
    return d, ref, a, b


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_analyze_writes_one_row_per_point_and_image(images, capsys):
    d, ref, a, b = images
    out = d / "out.csv"
    rc = main(["analyze", str(ref), str(a), str(b), "--subset", "21", "--step", "10",
               "--strain-window", "7", "--out", str(out), "--json"])
    assert rc == 0
    said = capsys.readouterr()
    summary = json.loads(said.out)  # stdout holds the JSON alone
    # progress goes to stderr with --json too: the kernels, then each frame
    assert "DIC kernels ready, first frame done in" in said.err
    assert "frame 1/2: 100.0 % converged" in said.err and "frame 2/2: 100.0 % converged" in said.err
    rows = _rows(out)
    assert list(rows[0]) == ["frame", "x", "y", "u", "v", "exx", "eyy", "exy", "zncc", "status"]
    assert {r["frame"] for r in rows} == {"1", "2"}
    assert len(rows) == 2 * summary["points"] and summary["converged_fraction"] == 1.0
    assert summary["time_per_point_s"] > 0 and summary["vsg_size_px"] == 6 * 10 + 21
    for frame, e in (("1", 0.01), ("2", 0.02)):
        fr = [r for r in rows if r["frame"] == frame]
        x = np.array([float(r["x"]) for r in fr])
        u = np.array([float(r["u"]) for r in fr])
        # Subset 21, noise 2 grey levels: RMS 0.006 px; the worst of ~200 points, at the
        # border, 0.0200 px (0.0199 iterated to 1e-6 px: noise, not convergence).
        err = u - e * (x - CENTRE[0])
        assert np.sqrt(np.mean(err ** 2)) < 0.008 and np.abs(err).max() < 0.025
        exx = np.array([float(r["exx"]) for r in fr])
        assert np.nanmedian(exx) == pytest.approx(e + 0.5 * e * e, abs=2e-4)  # Green-Lagrange
        assert {r["status"] for r in fr} == {"converged"}


def test_analyze_with_an_roi_file_and_incremental_reference(images):
    d, ref, a, b = images
    roi = d / "roi.yaml"
    roi.write_text("include:\n  - rectangle: [40, 40, 200, 160]\nexclude:\n  - circle: [120, 100, 20]\n")
    out = d / "roi.csv"
    rc = main(["analyze", str(ref), str(a), str(b), "--roi", str(roi), "--subset", "21",
               "--reference", "incremental", "--shape", "quadratic", "--out", str(out)])
    assert rc == 0
    rows = _rows(out)
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    assert xy[:, 0].min() >= 40 and xy[:, 0].max() <= 200
    assert not np.any(np.hypot(xy[:, 0] - 120, xy[:, 1] - 100) <= 20)


def test_analyze_reports_a_missing_image(images, capsys):
    d, ref, a, b = images
    rc = main(["analyze", str(ref), str(d / "nope.tif"), "--out", str(d / "x.csv")])
    assert rc == 2
    assert "not found" in capsys.readouterr().err


def test_analyze_lays_the_live_daemons_grid_for_the_same_roi_step_and_subset(images):
    """One grid: `strainwatch analyze` and a live run's ``tracking.grid`` track the same points
    (a blank strip on the reference, where no subset holds a pattern, left out by both)."""
    from daemon.config import GridConfig
    from daemon.measurement import grid_of

    d, _, a, _ = images
    reference = render(seed=80)
    reference[:, 150:] = 128  # blank on the right: patternless subsets there
    ref = d / "ref_blank.png"
    cv2.imwrite(str(ref), reference)
    roi = d / "grid_roi.yaml"
    roi.write_text("include:\n  - rectangle: [30, 25, 205, 180]\n")
    out = d / "grid.csv"
    assert main(["analyze", str(ref), str(a), "--roi", str(roi), "--subset", "21", "--step", "15",
                 "--out", str(out)]) == 0
    analysed = np.array([[float(r["x"]), float(r["y"])] for r in _rows(out)])
    live = grid_of(GridConfig(roi=(30, 25, 205, 180), step=15, subset_size=21),
                   cv2.imread(str(ref), cv2.IMREAD_GRAYSCALE))
    np.testing.assert_array_equal(analysed, live)
    # inside the ROI; no subset wholly on the blank strip (columns >= 150), and those left out
    assert live[:, 0].min() >= 30 and live[:, 0].max() <= 205 and live[:, 1].max() <= 180
    assert np.all(live[:, 0] - 10 < 150) and len(live) > 50
    everywhere = grid_of(GridConfig(roi=(30, 25, 205, 180), step=15, subset_size=21),
                         np.asarray(render(seed=80)))
    assert len(everywhere) > len(live)


def test_analyze_with_crop_and_bin_reports_in_pixels_of_the_whole_image(images, capsys):
    """A known uniform strain, cut and binned by 2: the CSV's points and displacements are in
    the whole image's pixels, so they match the truth as an unshaped run's do."""
    d, ref, a, _ = images
    out = d / "binned.csv"
    h, w = cv2.imread(str(ref), cv2.IMREAD_UNCHANGED).shape
    crop = (20, 16, w - 40, h - 32)
    rc = main(["analyze", str(ref), str(a), "--crop", ",".join(map(str, crop)), "--bin", "2",
               "--subset", "15", "--step", "6", "--strain-window", "5", "--out", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["crop"] == list(crop) and summary["bin"] == 2
    rows = _rows(out)
    x = np.array([float(r["x"]) for r in rows])
    y = np.array([float(r["y"]) for r in rows])
    assert x.min() >= crop[0] and x.max() <= crop[0] + crop[2]
    assert y.min() >= crop[1] and y.max() <= crop[1] + crop[3]
    # a grid point of binned pixel (c, r) is at crop + 2 * (c, r) + 0.5 in the whole image
    assert np.allclose((x - crop[0] - 0.5) / 2, np.round((x - crop[0] - 0.5) / 2))
    ok = np.array([r["status"] == "converged" for r in rows])
    # lost: only the left column, whose subsets touch the image's edge and move out of it
    assert set(x[~ok]) <= {x.min()} and ok.mean() >= 0.9, summary
    u = np.array([float(r["u"]) for r in rows])
    err = (u - 0.01 * (x - CENTRE[0]))[ok]
    assert np.sqrt(np.mean(err ** 2)) < 0.02, np.sqrt(np.mean(err ** 2))
    exx = np.array([float(r["exx"]) for r in rows])
    assert np.nanmedian(exx) == pytest.approx(0.01 + 0.5e-4, abs=3e-4)


@pytest.mark.parametrize("extra, why", [
    (["--bin", "0"], "--bin 0: give a binning factor from 1"),
    (["--crop", "1,2,3"], "a region is four whole numbers"),
    (["--crop", "0,0,5000,20"], "reaches past the"),
    (["--bin", "16"], "smaller than one 21 px subset"),
])
def test_analyze_refuses_a_bad_crop_or_bin_with_the_reason(images, capsys, extra, why):
    d, ref, a, _ = images
    try:
        rc = main(["analyze", str(ref), str(a), *extra, "--out", str(d / "bad.csv")])
    except SystemExit as exit_:  # argparse refuses a malformed --crop itself
        rc = exit_.code
    assert rc == 2
    assert why in capsys.readouterr().err


def test_the_acceptance_threshold_is_a_setting(tmp_path, capsys):
    """Noisy frames (35 grey levels) correlate at about 0.87: refused as low correlation at the
    speckle default of 0.9, accepted, and right, at --min-zncc 0.7."""
    ref, cur = tmp_path / "ref.png", tmp_path / "cur.png"
    cv2.imwrite(str(ref), render(seed=1, noise=35))
    cv2.imwrite(str(cur), render(S.Translation(0.3, 0.0), seed=2, noise=35))
    fractions = {}
    for threshold in ("0.9", "0.7"):
        out = tmp_path / f"t{threshold}.csv"
        assert main(["analyze", str(ref), str(cur), "--min-zncc", threshold, "--out", str(out),
                     "--json"]) == 0
        fractions[threshold] = json.loads(capsys.readouterr().out)["converged_fraction"]
        rows = _rows(out)
        if threshold == "0.7":
            u = np.array([float(r["u"]) for r in rows if r["status"] == "converged"])
            assert abs(np.median(u) - 0.3) < 0.03  # 0.08 px per point at this noise
        else:
            assert {r["status"] for r in rows} >= {"low_correlation"}
    assert fractions["0.9"] < 0.5 and fractions["0.7"] > 0.98, fractions
    assert main(["analyze", str(ref), str(cur), "--min-zncc", "1.2", "--out", str(tmp_path / "x.csv")]) == 2
    assert "--min-zncc 1.2: give a correlation from 0.3 to below 1" in capsys.readouterr().err
