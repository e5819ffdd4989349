"""The hot-folder camera against real files written the ways tethering programs write them:
in place in pieces, write-then-rename, and left half-written."""
from __future__ import annotations

import os
import threading
import time

import cv2
import numpy as np
import pytest

from drivers.base import DeviceConfigError, DeviceDisconnected
from drivers.folder_camera import HotFolderCamera, is_complete_image
from drivers.registry import open_camera


def speckle_jpeg(seed: int, shape=(90, 120)) -> tuple[bytes, np.ndarray]:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random(shape), (0, 0), 1.2)
    img = np.clip((img - img.mean()) / img.std() * 50 + 128, 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    data = buf.tobytes()
    return data, cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def drain(cam, timeout=0.3):
    out = []
    while (f := cam.read(timeout=timeout)) is not None:
        out.append(f)
    return out


def test_url_options(tmp_path):
    cam = open_camera(f"folder://{tmp_path}?pattern=*.png&settle=0.5&existing=skip")
    assert isinstance(cam, HotFolderCamera)
    assert (cam.path, cam.pattern, cam.settle_s, cam.existing) == (str(tmp_path), "*.png", 0.5, "skip")
    with pytest.raises(DeviceConfigError, match="existing"):
        open_camera(f"folder://{tmp_path}?existing=maybe")
    with pytest.raises(DeviceDisconnected, match="does not exist"):
        open_camera(f"folder://{tmp_path}/absent").open()


def test_a_half_written_file_is_never_a_frame(tmp_path):
    data, decoded = speckle_jpeg(1)
    target = tmp_path / "IMG_0001.jpg"
    with HotFolderCamera(str(tmp_path), settle_s=0.05, poll_s=0.01) as cam:
        target.write_bytes(data[: len(data) // 2])  # the writer paused (or died) half way
        assert cam.read(timeout=0.3) is None          # stable for 0.3 s, but no JPEG end marker
        assert [k for _, k, _ in cam.events()] == ["incomplete"]
        with open(target, "ab") as f:
            f.write(data[len(data) // 2:])
        frame = cam.read(timeout=2.0)
    assert frame is not None and frame.encoded == data and frame.encoded_format == "jpeg"
    np.testing.assert_array_equal(frame.image, decoded)


def test_a_slow_in_place_writer_gives_the_whole_file(tmp_path):
    data, decoded = speckle_jpeg(2)
    target = tmp_path / "slow.jpg"

    def writer():
        with open(target, "wb") as f:
            for i in range(0, len(data), 512):
                f.write(data[i:i + 512])
                f.flush()
                time.sleep(0.005)

    with HotFolderCamera(str(tmp_path), settle_s=0.15, poll_s=0.005) as cam:
        t = threading.Thread(target=writer)
        t.start()
        frame = cam.read(timeout=5.0)
        t.join()
    assert frame.meta["bytes"] == len(data)
    np.testing.assert_array_equal(frame.image, decoded)


def test_write_then_rename_counts_at_the_rename_only(tmp_path):
    data, decoded = speckle_jpeg(3)
    with HotFolderCamera(str(tmp_path), settle_s=0.05, poll_s=0.01) as cam:
        tmp = tmp_path / "IMG_0002.jpg.part"
        tmp.write_bytes(data)
        (tmp_path / ".IMG_0003.jpg").write_bytes(data)  # a hidden temporary name
        assert cam.read(timeout=0.2) is None
        os.rename(tmp, tmp_path / "IMG_0002.jpg")
        frame = cam.read(timeout=2.0)
        assert frame.meta["path"].endswith("IMG_0002.jpg")
        assert cam.read(timeout=0.2) is None  # each file once


def test_frames_come_in_arrival_order_and_existing_files_can_be_skipped(tmp_path):
    now = time.time()
    names = ["c.png", "a.png", "b.png"]  # arrival order c, a, b: not the name order
    for k, name in enumerate(names):
        img = np.full((20, 30), 10 * (k + 1), np.uint8)
        cv2.imwrite(str(tmp_path / name), img)
        os.utime(tmp_path / name, (now - 10 + k, now - 10 + k))
    (tmp_path / "notes.txt").write_text("not an image")
    with HotFolderCamera(str(tmp_path), pattern="*.png", settle_s=0.0) as cam:
        frames = drain(cam, timeout=0.1)
    assert [os.path.basename(f.meta["path"]) for f in frames] == names
    assert [int(f.image[0, 0]) for f in frames] == [10, 20, 30]
    assert [f.index for f in frames] == [0, 1, 2]
    assert frames[0].device_time == pytest.approx(now - 10, abs=1e-3)

    with HotFolderCamera(str(tmp_path), pattern="*.png", settle_s=0.0, existing="skip") as cam:
        assert cam.read(timeout=0.1) is None
        cv2.imwrite(str(tmp_path / "d.png"), np.full((20, 30), 77, np.uint8))
        frame = cam.read(timeout=2.0)
    assert frame.meta["path"].endswith("d.png") and int(frame.image[0, 0]) == 77


def test_end_markers_of_jpeg_and_png():
    jpeg, _ = speckle_jpeg(4)
    ok, png = cv2.imencode(".png", np.zeros((8, 8), np.uint8))
    png = png.tobytes()
    assert is_complete_image(jpeg, ".jpg") and not is_complete_image(jpeg[:-100], ".jpg")
    assert is_complete_image(png, ".png") and not is_complete_image(png[:-1], ".png")
    assert not is_complete_image(b"", ".tif") and is_complete_image(b"II*\x00", ".tif")
