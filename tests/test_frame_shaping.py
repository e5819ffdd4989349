"""A region of interest and binning (issue 13 §3): known block means, the point mapping back to
the full frame, a known displacement measured in binned pixels, and the ``roi``/``bin`` options of
camera URLs on real files."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from dic_core import synthetic
from dic_core.frame_shaping import Region, bin_image, parse_region, shape_frame, to_full_frame
from dic_core.tracking import SubsetTracker
from drivers.base import DeviceConfigError, EndOfStream
from drivers.registry import check_camera_url, open_camera

OHT = Path(__file__).resolve().parents[2] / "shared" / "data" / "oht_cfrp"


def test_bin_image_is_the_mean_of_each_block_rounded_in_its_own_type():
    image = np.arange(6 * 9, dtype=np.uint16).reshape(6, 9) * 1000
    binned = bin_image(image, 2)
    assert binned.shape == (3, 4) and binned.dtype == np.uint16  # the odd last column left out
    expected = np.rint(image[:6, :8].reshape(3, 2, 4, 2).mean(axis=(1, 3)))
    np.testing.assert_array_equal(binned, expected)
    assert bin_image(np.array([[1, 2], [2, 2]], np.uint8), 2)[0, 0] == 2  # 1.75 rounds up
    assert bin_image(np.full((4, 4), 255, np.uint8), 4)[0, 0] == 255       # no overflow
    assert bin_image(image, 1) is image
    with pytest.raises(ValueError, match="smaller than one 4 x 4 block"):
        bin_image(np.zeros((3, 3), np.uint8), 4)
    with pytest.raises(ValueError, match="a whole number >= 1"):
        bin_image(image, 0)


def test_a_region_is_checked_against_the_frame_and_parsed_with_the_reason():
    assert parse_region(" 10, 20,300,40") == Region(10, 20, 300, 40)
    for bad in ("10,20,300", "a,b,c,d", "10,20,0,5", "-1,0,5,5"):
        with pytest.raises(ValueError, match="x,y,width,height"):
            parse_region(bad)
    with pytest.raises(ValueError, match="reaches past the 64 x 48 px frame: it ends at column 70"):
        shape_frame(np.zeros((48, 64), np.uint8), region=Region(10, 0, 60, 10))


def test_points_of_the_shaped_frame_map_back_to_the_full_frame():
    """A bright pixel block found in the shaped frame sits where it was in the full frame."""
    full = np.zeros((120, 160), np.uint8)
    full[58:62, 100:104] = 200  # a 4 x 4 block: its centre at (101.5, 59.5)
    region = Region(20, 10, 128, 96)
    shaped = shape_frame(full, region=region, factor=4)
    assert shaped.shape == (24, 32)
    rows, cols = np.nonzero(shaped)
    assert [(int(r), int(c)) for r, c in zip(rows, cols)] == [(12, 20)]  # (58-10)/4, (100-20)/4
    np.testing.assert_allclose(to_full_frame(np.array([[20.0, 12.0]]), region=region, factor=4),
                               [[101.5, 59.5]])


def test_a_known_shift_is_measured_in_binned_pixels():
    """A 3.4 px shift of a full frame is 1.7 px binned by 2; cropping changes nothing."""
    pattern = synthetic.make_speckle(640, 480, seed=11, mean_radius=3.0)
    ref = synthetic.render(pattern, (480, 640), noise_sigma=1.0, rng=np.random.default_rng(1))
    cur = synthetic.render(pattern, (480, 640), synthetic.Translation(u=3.4, v=-1.2), noise_sigma=1.0,
                           rng=np.random.default_rng(2))
    region = Region(100, 80, 400, 300)
    a, b = (shape_frame(i, region=region, factor=2) for i in (ref, cur))
    points = np.array([[x, y] for x in range(40, 170, 30) for y in range(40, 120, 25)], float)
    result = SubsetTracker(a, points, subset_size=31).track(b)
    assert result.converged.all()
    np.testing.assert_allclose(result.u, 1.7, atol=0.01)
    np.testing.assert_allclose(result.v, -0.6, atol=0.01)


@pytest.fixture
def folder(tmp_path):
    rng = np.random.default_rng(4)
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), rng.integers(0, 256, (90, 120), dtype=np.uint8))
    return tmp_path


def _read_all(cam):
    out = []
    while True:
        try:
            out.append(cam.read(timeout=5.0))
        except EndOfStream:
            return out


def test_a_file_url_with_roi_and_bin_delivers_shaped_frames(folder):
    url = f"file://{folder}?fps=2&roi=10,6,100,80&bin=2"
    assert check_camera_url(url)["roi"] == Region(10, 6, 100, 80)
    with open_camera(url) as cam:
        frames = _read_all(cam)
        described = cam.describe()
    assert described["roi"] == (10, 6, 100, 80) and described["bin"] == 2
    assert described["time_source"] == "file-name order at the stated 2 frames/s"
    full = cv2.imread(str(folder / "f1.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(frames[1].image, bin_image(full[6:86, 10:110], 2))
    assert frames[1].image.shape == (40, 50) and frames[1].encoded is None  # the file is not it
    assert frames[1].meta["shaping"] == {"roi": (10, 6, 100, 80), "bin": 2}
    assert [f.device_time for f in frames] == [0.0, 0.5, 1.0]


@pytest.mark.parametrize("query, why", [
    ("roi=1,2,3", "roi='1,2,3': a region is four whole numbers"),
    ("bin=0", "option bin=0 is out of range"),
    ("bin=2.5", "option bin='2.5' must be an integer"),
])
def test_bad_roi_and_bin_options_name_the_problem(folder, query, why):
    with pytest.raises(DeviceConfigError, match=why.replace("(", r"\(").replace(")", r"\)")):
        check_camera_url(f"file://{folder}?{query}")


def test_a_region_past_the_frame_is_refused_on_the_first_frame(folder):
    with open_camera(f"file://{folder}?roi=50,50,100,100") as cam, \
            pytest.raises(DeviceConfigError, match="reaches past the 120 x 90 px frame.*give a roi"):
        cam.read()


@pytest.mark.skipif(not OHT.is_dir(), reason=f"real images absent: {OHT} (see shared/data/README)")
def test_the_real_open_hole_sequence_through_roi_and_bin():
    """The real CFRP coupon, cropped around the hole and binned by 2, in a file:// URL."""
    url = f"file://{OHT}/oht_cfrp_*.tiff?fps=1&roi=40,380,320,320&bin=2"
    with open_camera(url) as cam:
        frames = _read_all(cam)
    assert len(frames) == 12 and all(f.image.shape == (160, 160) for f in frames)
    with open_camera(f"file://{OHT}/oht_cfrp_*.tiff?fps=1") as cam:  # the same, unshaped
        full = [cam.read(timeout=5.0) for _ in range(6)][5].image
    assert full.shape == (1040, 400)
    np.testing.assert_array_equal(frames[5].image, bin_image(full[380:700, 40:360], 2))
    assert dataclasses.asdict(Region(40, 380, 320, 320)) == {"x": 40, "y": 380, "width": 320,
                                                             "height": 320}
