"""What the log keeps of a frame (``recording.image_format``, daemon/log_images.py), through the
real recorder thread's ``write`` and a real MCAP file read back: files of a folder replayed by the
file camera (8- and 16-bit PNG, grey JPEG, a JPEG with an EXIF orientation), as they are and cut
to a region and binned, recorded ``raw``, ``png`` and ``jpeg``."""
from __future__ import annotations

import queue
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from daemon.config import RecordingConfig
from daemon.log_images import ImageSchema
from daemon.mcap_log import IMAGE_TOPIC, read_messages
from daemon.queue_items import RecordFrame
from daemon.run_recorder import RunRecorder
from daemon.run_summary import RunSummary
from daemon.segments import SegmentedRecorder
from dic_core import synthetic
from dic_core.frame_shaping import bin_image
from drivers.base import EndOfStream
from drivers.registry import open_camera

SHAPE = (60, 80)


def _speckle(k: int, bits: int = 8) -> np.ndarray:
    pattern = synthetic.make_speckle(SHAPE[1], SHAPE[0], seed=4)
    return synthetic.render(pattern, SHAPE, synthetic.UniformStrain(exx=1e-3 * k),
                            noise_sigma=1.0, rng=np.random.default_rng(k), bit_depth=bits)


def _folder(root: Path, kind: str) -> Path:
    """Three frames of one kind: ``png8``, ``png16``, ``jpeg`` (grey, quality 95), ``exif``
    (grey JPEGs tagged to be shown turned 180 degrees, as a camera held upside down writes)."""
    folder = root / kind
    folder.mkdir()
    for k in range(3):
        img = _speckle(k, 16 if kind == "png16" else 8)
        if kind.startswith("png"):
            cv2.imwrite(str(folder / f"f{k}.png"), img)
        else:
            exif = Image.Exif()
            if kind == "exif":
                exif[0x0112] = 3  # Orientation: rotate 180
            Image.fromarray(img).save(folder / f"f{k}.jpg", quality=95, exif=exif)
    return folder


def _record(url: str, out: Path, image_format: str) -> tuple[list, list]:
    """Every frame of ``url`` written by the recorder thread's ``write`` in ``image_format``;
    the frames as delivered (analysed) and the /camera/image messages read back."""
    config = RecordingConfig(image_format=image_format)
    out.mkdir()
    segments = SegmentedRecorder(out, chunk_size=config.chunk_size,
                                 image_schema=ImageSchema.for_format(image_format))
    recorder = RunRecorder(segments, record_q=queue.Queue(), view_q=queue.Queue(), config=config,
                           summary=RunSummary(mcap_path=segments.path),
                           event=lambda *a: None, unexpected=lambda err: pytest.fail(str(err)),
                           out_dir=out, view_file=None, has_view=False)
    frames = []
    with open_camera(url) as cam:
        while True:
            try:
                frame = cam.read(timeout=5.0)
            except EndOfStream:
                break
            frames.append(frame)
            recorder.write(RecordFrame(frame))
    segments.close()
    logged = [m for _, _, m in read_messages(out, [IMAGE_TOPIC])]
    assert len(logged) == len(frames) == 3
    return frames, logged


@pytest.mark.parametrize("kind", ["png8", "png16", "jpeg", "exif"])
def test_frames_that_arrived_as_files_keep_their_bytes_with_png_and_their_pixels_with_raw(
        tmp_path, kind):
    folder = _folder(tmp_path, kind)
    files = sorted(folder.iterdir())
    frames, logged = _record(f"file://{folder}", tmp_path / "png", "png")
    for path, frame, image in zip(files, frames, logged):
        assert frame.encoded == path.read_bytes()  # the driver delivers the file's bytes
        assert image.data == path.read_bytes() and image.format == frame.encoded_format
        # which decode to exactly what was analysed (an EXIF orientation is not applied: the
        # camera driver does not apply it either)
        assert np.array_equal(image.pixels(), frame.image)
    frames, logged = _record(f"file://{folder}", tmp_path / "raw", "raw")
    for frame, image in zip(frames, logged):
        assert (image.schema, image.encoding) == (
            ImageSchema.RAW, "mono16" if kind == "png16" else "mono8")
        back = image.pixels()
        assert back.dtype == frame.image.dtype and np.array_equal(back, frame.image)
    if kind == "exif":  # the file as a viewer shows it is turned; the frame is the stored pixels
        shown = np.asarray(Image.open(files[0]).rotate(180))
        assert not np.array_equal(frames[0].image, shown)


def test_a_cropped_and_binned_frame_is_recorded_as_what_was_analysed_not_as_the_file(tmp_path):
    folder = _folder(tmp_path, "png8")
    url = f"file://{folder}?roi=10,6,60,40&bin=2"
    for image_format in ("png", "raw"):
        frames, logged = _record(url, tmp_path / image_format, image_format)
        for path, frame, image in zip(sorted(folder.iterdir()), frames, logged):
            full = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            expected = bin_image(full[6:46, 10:70], 2)
            assert frame.encoded is None and np.array_equal(frame.image, expected)
            assert image.data != path.read_bytes() and image.size == (30, 20)
            assert np.array_equal(image.pixels(), expected)


def test_jpeg_keeps_a_jpeg_that_arrived_and_encodes_anything_else(tmp_path):
    frames, logged = _record(f"file://{_folder(tmp_path, 'jpeg')}", tmp_path / "j", "jpeg")
    assert [m.data for m in logged] == [f.encoded for f in frames]
    frames, logged = _record(f"file://{_folder(tmp_path, 'png8')}", tmp_path / "p", "jpeg")
    for frame, image in zip(frames, logged):
        assert image.format == "jpeg" and image.data[:3] == b"\xff\xd8\xff"
        err = np.abs(image.pixels().astype(int) - frame.image.astype(int))
        assert 0 < err.mean() < 3  # lossy, near
