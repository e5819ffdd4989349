"""A recorded test replayed through the daemon (issue 13 §3): a recording has no deadline, so at
``pace=fast`` every frame is analysed (a live camera's newest-frame rule skipped 85 of 103 DSLR
frames), timed by the files' EXIF capture times, and the run says where its times came from."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from dic_core import synthetic as S

from rundata import RunLog, strainwatch

FRAMES = 24
SHAPE = (480, 640)


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """DSLR-like JPEGs of a known stretch, two a second by their EXIF, all copied at one moment."""
    folder = tmp_path_factory.mktemp("dslr")
    pattern = S.make_speckle(SHAPE[1], SHAPE[0], seed=3, mean_radius=3.0)
    rng = np.random.default_rng(0)
    for i in range(FRAMES):
        image = S.render(pattern, SHAPE, S.UniformStrain(exx=0.0005 * i, centre=(319.5, 239.5)),
                         noise_sigma=1.0, rng=rng)
        exif = Image.Exif()
        ifd = exif.get_ifd(0x8769)
        ifd[0x9003] = f"2026:12:17 10:00:{i // 2:02d}"
        ifd[0x9291] = "50" if i % 2 else "00"
        path = folder / f"IMG_{i:04d}.JPG"
        Image.fromarray(image).save(path, quality=95, exif=exif)
        os.utime(path, (1_700_000_000, 1_700_000_000))
    return folder


def _run(tmp_path: Path, url: str) -> tuple:
    config = tmp_path / "replay.yaml"
    # a dense grid: the analysis of a frame takes longer than reading the next one
    config.write_text(yaml.safe_dump({"camera": {"url": url}, "tracking": {
        "grid": {"roi": [60, 60, 520, 360], "step": 16, "subset_size": 31}}}))
    out = tmp_path / "run"
    done = strainwatch("run", "-c", str(config), "--headless", "--out", str(out), "--rrd",
                       str(tmp_path / "run.rrd"), "--socket", str(tmp_path / "c.sock"))
    return done, RunLog(out / "run.mcap")


def test_every_frame_of_a_recording_is_analysed_and_timed_by_exif(tmp_path, recording):
    done, log = _run(tmp_path, f"file://{recording}?pace=fast")
    assert done.returncode == 0, done.stderr
    assert f"{FRAMES} captured, {FRAMES} recorded, {FRAMES} analysed (0 skipped by the analysis)" \
        in done.stdout
    assert "frame times from EXIF capture times" in done.stdout
    results = log.messages["/results"]
    assert [r["frame"] for r in results] == list(range(FRAMES))
    np.testing.assert_allclose([r["device_time"] for r in results], 0.5 * np.arange(FRAMES),
                               atol=1e-6)
    kinds = {e["kind"]: e["text"] for e in log.messages["/events"]}
    assert kinds["frame-times"] == ("frame times: EXIF capture times (DateTimeOriginal + "
                                    "SubSecTimeOriginal)")


def test_a_recording_without_capture_times_is_timed_by_an_assumption_it_warns_of(tmp_path, recording):
    """The same frames as PNGs with one modification time: never all zero, and said."""
    folder = tmp_path / "png"
    folder.mkdir()
    for path in sorted(recording.glob("*.JPG"))[:6]:
        with Image.open(path) as im:
            im.save(folder / (path.stem + ".png"))
        os.utime(folder / (path.stem + ".png"), (1_700_000_000, 1_700_000_000))
    done, log = _run(tmp_path, f"file://{folder}?pace=fast")
    assert done.returncode == 0, done.stderr
    assert "frame times: ASSUMED 1 frame/s in file-name order" in done.stderr
    assert "give the frame rate, e.g. file://...?fps=2" in done.stderr
    assert [r["device_time"] for r in log.messages["/results"]] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
