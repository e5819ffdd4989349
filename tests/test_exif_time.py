"""Frame times of a replayed recording from the files' EXIF capture times (issue 13 §3): JPEGs
written with EXIF by Pillow (an independent writer), TIFFs laid out by hand and read back by
Pillow (an independent reader), copied files whose modification times are all the same, and
hostile bytes that must give no time rather than an exception."""
from __future__ import annotations

import datetime as dt
import io
import os
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from drivers.base import EndOfStream
from drivers.exif_time import exif_capture_time, exif_capture_time_of_bytes
from drivers.file_camera import FileCamera

#: a burst at 3 frames/s across a minute boundary, as a DSLR writes it (SubSec in hundredths)
SHOTS = ["2026:12:17 14:03:59", "2026:12:17 14:03:59", "2026:12:17 14:03:59",
         "2026:12:17 14:04:00", "2026:12:17 14:04:00"]
SUBSEC = ["10", "43", "77", "10", "43"]
TRUE_S = [0.0, 0.33, 0.67, 1.0, 1.33]


def _exif(when: str, subsec: str | None) -> Image.Exif:
    exif = Image.Exif()
    exif[0x010F] = "TestMaker"
    ifd = exif.get_ifd(0x8769)
    ifd[0x9003] = when
    if subsec is not None:
        ifd[0x9291] = subsec
    return exif


def _pattern(i: int) -> np.ndarray:
    rng = np.random.default_rng(i)
    return cv2.GaussianBlur(rng.integers(0, 256, (48, 64)).astype(np.uint8), (0, 0), 1.5)


def _jpeg_with_exif(path: Path, i: int, when: str, subsec: str | None) -> None:
    Image.fromarray(_pattern(i)).save(path, format="JPEG", quality=95, exif=_exif(when, subsec))


def _tiff_with_exif(when: str, subsec: str, *, order: str = "<") -> bytes:
    """An uncompressed 8-bit TIFF with an Exif IFD, laid out as TIFF 6.0 and Exif 2.3 say."""
    height, width = 8, 10
    pixels = _pattern(0)[:height, :width].tobytes()
    date = when.encode() + b"\0"           # 20 bytes: stored past the IFDs
    sub = subsec.encode() + b"\0"          # <= 4 bytes: stored in the entry itself
    ifd0_at = 8
    ifd0 = [(256, 3, 1, width), (257, 3, 1, height), (258, 3, 1, 8), (259, 3, 1, 1),
            (262, 3, 1, 1), (273, 4, 1, 0), (277, 3, 1, 1), (278, 3, 1, height),
            (279, 4, 1, len(pixels)), (0x8769, 4, 1, 0)]
    exif_at = ifd0_at + 2 + 12 * len(ifd0) + 4
    date_at = exif_at + 2 + 12 * 2 + 4
    pixels_at = date_at + len(date)
    ifd0[5] = (273, 4, 1, pixels_at)
    ifd0[9] = (0x8769, 4, 1, exif_at)

    def entry(tag, typ, count, value) -> bytes:
        if typ == 3:
            return struct.pack(order + "HHIHH", tag, typ, count, value, 0)
        if isinstance(value, bytes):
            return struct.pack(order + "HHI", tag, typ, count) + value.ljust(4, b"\0")
        return struct.pack(order + "HHII", tag, typ, count, value)

    out = (b"II" if order == "<" else b"MM") + struct.pack(order + "HI", 42, ifd0_at)
    out += struct.pack(order + "H", len(ifd0)) + b"".join(entry(*e) for e in ifd0)
    out += struct.pack(order + "I", 0)
    out += struct.pack(order + "H", 2) + entry(0x9003, 2, len(date), date_at) \
        + entry(0x9291, 2, len(sub), sub) + struct.pack(order + "I", 0)
    assert len(out) == date_at
    return out + date + pixels


def _seconds(when: str, subsec: str) -> float:
    t = dt.datetime.strptime(when, "%Y:%m:%d %H:%M:%S").replace(tzinfo=dt.timezone.utc)
    return t.timestamp() + int(subsec) / 10 ** len(subsec)


def _read_all(cam: FileCamera) -> list:
    frames = []
    while True:
        try:
            frames.append(cam.read(timeout=5.0))
        except EndOfStream:
            return frames


def test_a_jpeg_s_capture_time_with_its_fraction_of_a_second(tmp_path):
    path = tmp_path / "IMG_0001.JPG"
    _jpeg_with_exif(path, 0, "2026:12:17 14:03:07", "05")
    assert exif_capture_time(path) == pytest.approx(_seconds("2026:12:17 14:03:07", "05"), abs=1e-6)
    _jpeg_with_exif(path, 0, "2026:12:17 14:03:07", None)  # no SubSec: whole seconds
    assert exif_capture_time(path) == _seconds("2026:12:17 14:03:07", "0")


@pytest.mark.parametrize("order", ["<", ">"])
def test_a_tiff_s_capture_time_in_either_byte_order(tmp_path, order):
    data = _tiff_with_exif("2026:12:17 09:30:01", "250", order=order)
    path = tmp_path / "frame.tif"
    path.write_bytes(data)
    # the hand-made file is a real TIFF: OpenCV decodes it, Pillow reads the same tags
    assert cv2.imread(str(path), cv2.IMREAD_UNCHANGED).shape == (8, 10)
    with Image.open(path) as im:
        tags = im.getexif().get_ifd(0x8769)
    assert tags[0x9003] == "2026:12:17 09:30:01" and tags[0x9291] == "250"
    assert exif_capture_time(path) == pytest.approx(_seconds("2026:12:17 09:30:01", "250"), abs=1e-6)
    assert exif_capture_time_of_bytes(data) == exif_capture_time(path)


def test_copied_jpegs_are_timed_by_exif_not_by_the_copy(tmp_path):
    """Copied files all have one modification time; their EXIF says when each was exposed."""
    for i, (when, sub) in enumerate(zip(SHOTS, SUBSEC)):
        _jpeg_with_exif(tmp_path / f"DSC_{i + 1:04d}.JPG", i, when, sub)
        os.utime(tmp_path / f"DSC_{i + 1:04d}.JPG", (1_700_000_000, 1_700_000_000))
    with FileCamera(tmp_path) as cam:
        frames = _read_all(cam)
        assert cam.time_source.startswith("EXIF capture times")
        assert cam.describe()["time_source"] == cam.time_source
    np.testing.assert_allclose([f.device_time for f in frames], TRUE_S, atol=1e-6)


def test_without_exif_copied_files_get_an_assumed_rate_that_is_said_not_all_zero(tmp_path):
    for i in range(4):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), _pattern(i))
        os.utime(tmp_path / f"f{i}.png", (1_700_000_000, 1_700_000_000))
    with FileCamera(tmp_path) as cam:
        frames = _read_all(cam)
        said = cam.time_source
    assert [f.device_time for f in frames] == [0.0, 1.0, 2.0, 3.0]
    assert said.startswith("ASSUMED 1 frame/s") and "f0.png has no EXIF capture time" in said
    assert "?fps=" in said
    with FileCamera(tmp_path, fps=4.0) as cam:  # a stated rate wins, and is said
        assert [f.device_time for f in _read_all(cam)] == [0.0, 0.25, 0.5, 0.75]
        assert cam.time_source == "file-name order at the stated 4 frames/s"


def test_exif_times_that_do_not_rise_fall_back_to_rising_modification_times(tmp_path):
    whens = ["2026:12:17 14:00:05", "2026:12:17 14:00:01", "2026:12:17 14:00:09"]  # clock reset
    for i, when in enumerate(whens):
        _jpeg_with_exif(tmp_path / f"a{i}.jpg", i, when, "00")
        os.utime(tmp_path / f"a{i}.jpg", (1_000 + 2 * i, 1_000 + 2 * i))
    with FileCamera(tmp_path) as cam:
        frames = _read_all(cam)
        assert cam.time_source.startswith("file modification times (the EXIF capture times do "
                                           "not rise in file-name order")
    assert [f.device_time for f in frames] == [0.0, 2.0, 4.0]


def _hostile_variants() -> list[bytes]:
    good = io.BytesIO()
    Image.fromarray(_pattern(0)).save(good, format="JPEG", exif=_exif("2026:12:17 14:03:07", "5"))
    data = good.getvalue()
    app1 = data.index(b"Exif\0\0")
    tiff = _tiff_with_exif("2026:12:17 09:30:01", "25")
    out = [data[:n] for n in range(0, app1 + 40, 7)]                   # cut anywhere in the header
    out += [tiff[:n] for n in range(0, 200, 5)]
    out.append(tiff[:10] + b"\xff\xff" + tiff[12:])                      # 65535 IFD0 entries
    out.append(tiff[:4] + struct.pack("<I", 2**32 - 1) + tiff[8:])      # IFD0 past any file
    out.append(tiff.replace(b"2026:12:17 09:30:01", b"    :  :     :  :  "))  # unset clock
    out.append(tiff.replace(b"2026:12:17 09:30:01", b"2026:13:45 99:99:99"))
    rng = np.random.default_rng(7)
    for _ in range(200):                                                 # flipped bytes
        bad = bytearray(tiff if rng.random() < 0.5 else data[:app1 + 400])
        for at in rng.integers(0, len(bad), 4):
            bad[at] = rng.integers(0, 256)
        out.append(bytes(bad))
    return out


def test_hostile_and_damaged_headers_give_no_time_never_an_exception(tmp_path):
    path = tmp_path / "bad.tif"
    for data in _hostile_variants():
        t = exif_capture_time_of_bytes(data)
        assert t is None or isinstance(t, float)
        path.write_bytes(data)
        t = exif_capture_time(path)
        assert t is None or isinstance(t, float)
    assert exif_capture_time(tmp_path / "absent.jpg") is None
    assert exif_capture_time(tmp_path) is None  # a folder
