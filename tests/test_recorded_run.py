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


def _run(tmp_path: Path, url: str, **tracking) -> tuple:
    config = tmp_path / "replay.yaml"
    # a dense grid: the analysis of a frame takes longer than reading the next one
    config.write_text(yaml.safe_dump({"camera": {"url": url}, "tracking": {
        "grid": {"roi": [60, 60, 520, 360], "step": 16, "subset_size": 31}, **tracking}}))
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


def test_a_mark_that_loses_part_of_its_band_keeps_the_rest_and_the_run_says_so(tmp_path, recording):
    """Glare over the top of mark B's band from frame 8 on (a third of its subsets see a blank):
    the strain goes on from the rest, exactly enough, and the events and summary say so."""
    folder = tmp_path / "glare"
    folder.mkdir()
    for i, path in enumerate(sorted(recording.glob("*.JPG"))):
        with Image.open(path) as im:
            image = np.array(im)
            exif = im.getexif()
        if i >= 8:
            image[150:222, 420:500] = 250  # over mark B's top subsets
        Image.fromarray(image).save(folder / path.name, quality=95, exif=exif)
    done, log = _run(tmp_path, f"file://{folder}?pace=fast", extensometer={
        "point_a": [160.0, 240.0], "point_b": [460.0, 240.0], "subset_size": 31,
        "band": {"half_length_px": 0, "half_width_px": 60, "step_px": 15}})
    assert done.returncode == 0, done.stderr
    events = [e["text"] for e in log.messages["/events"] if e["text"].startswith("extensometer:")]
    assert events[0].startswith("extensometer: mark B measured from ") and "of 9 subsets of its " \
        "band from frame 8" in events[0], events
    assert "EXTENSOMETER: a strain in 24 of 24 analysed frames, mark B on part of its band in 16" \
        in done.stdout
    assert "extensometer: mark B measured from" in done.stderr  # on the console as it happened
    strains = [r["extensometer"]["strain"] for r in log.messages["/results"]]
    truth = 0.0005 * np.arange(FRAMES)
    np.testing.assert_allclose(strains, truth, atol=1e-4)
