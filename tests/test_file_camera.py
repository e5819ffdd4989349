"""FileCamera replays real files: the OHT CFRP sequence, PNG folders we write, an MJPG video."""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.base import DeviceConfigError, EndOfStream
from drivers.file_camera import FileCamera, natural_key

OHT = Path(__file__).resolve().parents[2] / "shared" / "data" / "oht_cfrp"


def _read_all(cam: FileCamera) -> list:
    frames = []
    while True:
        try:
            frame = cam.read(timeout=5.0)
        except EndOfStream:
            return frames
        assert frame is not None
        frames.append(frame)


@pytest.fixture
def png_folder(tmp_path: Path) -> tuple[Path, list[np.ndarray]]:
    """12 8-bit PNGs named so that a plain string sort would misorder them."""
    rng = np.random.default_rng(1)
    images = []
    for i in range(12):
        img = rng.integers(0, 256, size=(24, 32), dtype=np.uint8)
        img[0, 0] = i  # marks the frame's place in the sequence
        images.append(img)
        cv2.imwrite(str(tmp_path / f"img_{i}.png"), img)
        # modification times 0.5 s apart, in sequence order
        os.utime(tmp_path / f"img_{i}.png", (1_000_000 + 0.5 * i, 1_000_000 + 0.5 * i))
    (tmp_path / "notes.txt").write_text("not an image")
    return tmp_path, images


def test_natural_sort():
    names = ["img_10.png", "img_2.png", "img_1.png", "IMG_3.png"]
    assert sorted(names, key=natural_key) == ["img_1.png", "img_2.png", "IMG_3.png", "img_10.png"]


def test_png_folder_order_pixels_and_mtime_clock(png_folder):
    folder, images = png_folder
    with FileCamera(folder) as cam:
        assert len(cam) == 12
        frames = _read_all(cam)
    assert [f.index for f in frames] == list(range(12))
    for frame, img in zip(frames, images):
        np.testing.assert_array_equal(frame.image, img)  # PNG is lossless
        assert frame.encoded_format == "png"
        np.testing.assert_array_equal(
            cv2.imdecode(np.frombuffer(frame.encoded, np.uint8), cv2.IMREAD_UNCHANGED), img)
    np.testing.assert_allclose([f.device_time for f in frames], 0.5 * np.arange(12), atol=1e-6)
    hosts = [f.host_time for f in frames]
    assert all(b >= a for a, b in zip(hosts, hosts[1:]))


def test_fps_overrides_mtime_and_loop_continues(png_folder):
    folder, images = png_folder
    with FileCamera(f"file://{folder}", fps=4.0, loop=True) as cam:
        frames = [cam.read() for _ in range(30)]
    assert [f.index for f in frames] == list(range(30))
    assert [f.meta["position"] for f in frames] == [i % 12 for i in range(30)]
    np.testing.assert_allclose([f.device_time for f in frames], np.arange(30) / 4.0, atol=1e-9)
    np.testing.assert_array_equal(frames[12].image, images[0])


def test_recorded_pace_delivers_at_recorded_intervals(png_folder):
    folder, _ = png_folder
    with FileCamera(str(folder / "img_*.png"), fps=50.0, pace="recorded") as cam:
        frames = [cam.read(timeout=1.0) for _ in range(6)]
    # measured, not a speed requirement: the spacing on the host clock follows the recording
    host = np.array([f.host_time for f in frames]) - frames[0].host_time
    device = np.array([f.device_time for f in frames])
    assert np.all(host >= device - 1e-4)  # never early
    print(f"recorded pace: host lag behind recording max {1e3 * np.max(host - device):.2f} ms")


def test_recorded_pace_times_out_with_none(tmp_path: Path):
    for i in range(2):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), np.zeros((8, 8), np.uint8))
    with FileCamera(tmp_path, fps=2.0, pace="recorded") as cam:
        assert cam.read(timeout=0.1).index == 0
        assert cam.read(timeout=0.05) is None  # the next frame is due 0.5 s after the first
        assert cam.read(timeout=3.0).index == 1
        with pytest.raises(EndOfStream):
            cam.read()


def test_16bit_kept_and_colour_converted(tmp_path: Path):
    deep = ((np.arange(20 * 30).reshape(20, 30) * 97) % 65536).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "deep.tif"), deep)
    with FileCamera(tmp_path / "deep.tif") as cam:
        frame = cam.read()
    assert frame.image.dtype == np.uint16
    np.testing.assert_array_equal(frame.image, deep)

    colour = np.zeros((10, 12, 3), np.uint8)
    colour[..., 1] = 200  # pure green: BT.601 grey = 0.587 * 200
    cv2.imwrite(str(tmp_path / "c.bmp"), colour)
    with FileCamera(tmp_path / "c.bmp") as cam:
        frame = cam.read()
    assert frame.image.shape == (10, 12)
    assert frame.image.dtype == np.uint8
    assert np.all(frame.image == round(0.587 * 200))
    assert frame.encoded is None  # the grey frame is not the colour file's bytes


def test_mjpg_video_media_time(tmp_path: Path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48),
                             isColor=False)
    assert writer.isOpened()
    levels = [20 + 40 * i for i in range(6)]
    for level in levels:
        writer.write(np.full((48, 64), level, np.uint8))
    writer.release()
    with FileCamera(path) as cam:
        assert cam.kind == "video" and len(cam) == 6
        frames = _read_all(cam)
    assert len(frames) == 6
    assert all(f.image.shape == (48, 64) and f.image.ndim == 2 for f in frames)
    np.testing.assert_allclose([f.image.mean() for f in frames], levels, atol=2.0)  # JPEG
    np.testing.assert_allclose([f.device_time for f in frames], np.arange(6) * 0.1, atol=1e-6)


def test_bad_paths_name_the_problem(tmp_path: Path):
    with pytest.raises(DeviceConfigError, match="does not exist"):
        FileCamera(tmp_path / "missing").open()
    (tmp_path / "empty").mkdir()
    with pytest.raises(DeviceConfigError, match="holds no images"):
        FileCamera(tmp_path / "empty").open()
    with pytest.raises(DeviceConfigError, match="matches no image"):
        FileCamera(str(tmp_path / "*.tif")).open()
    bad = tmp_path / "broken"
    bad.mkdir()
    cv2.imwrite(str(bad / "a_1.png"), np.zeros((8, 8), np.uint8))
    (bad / "a_2.png").write_bytes(b"this is not a PNG")
    with FileCamera(bad) as cam:
        cam.read()
        with pytest.raises(DeviceConfigError, match=r"a_2\.png.*not a readable image"):
            cam.read()
    (tmp_path / "clip.avi").write_bytes(b"junk")
    with pytest.raises(DeviceConfigError, match="clip.avi"):
        FileCamera(tmp_path / "clip.avi").open()
    with pytest.raises(DeviceConfigError, match="pace"):
        FileCamera(tmp_path, pace="slow")


def test_size_change_mid_recording_is_refused(tmp_path: Path):
    cv2.imwrite(str(tmp_path / "f1.png"), np.zeros((8, 8), np.uint8))
    cv2.imwrite(str(tmp_path / "f2.png"), np.zeros((8, 9), np.uint8))
    with FileCamera(tmp_path) as cam:
        cam.read()
        with pytest.raises(DeviceConfigError, match="one image size"):
            cam.read()


@pytest.mark.skipif(not OHT.is_dir(), reason=f"reference data {OHT} absent")
def test_oht_cfrp_sequence():
    with FileCamera(OHT, fps=1.0) as cam:
        assert cam.describe()["frames"] == 12
        frames = _read_all(cam)
    assert len(frames) == 12
    assert [Path(f.meta["path"]).name for f in frames] == [f"oht_cfrp_{i:02d}.tiff" for i in range(12)]
    for f in frames:
        assert f.image.shape == (1040, 400)  # 400 wide, 1040 high
        assert f.image.dtype == np.uint8
    # the files are stored as RGB with three equal channels: grey is any one of them, exactly
    truth = cv2.imread(str(OHT / "oht_cfrp_05.tiff"), cv2.IMREAD_UNCHANGED)
    assert truth.ndim == 3 and np.array_equal(truth[..., 0], truth[..., 2])
    np.testing.assert_array_equal(frames[5].image, truth[..., 0])
    # a loading sequence: later frames differ from the reference
    assert np.mean(np.abs(frames[11].image.astype(int) - frames[0].image.astype(int))) > 0.5
