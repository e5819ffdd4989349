"""`strainwatch export`: a real log written by the recorder, with frames the analysis skipped and
frames before the recording started, exported to a CSV (units in its header, stress, dot-pair
strains, marks) and to images named by the same frame numbers as the CSV's rows."""
from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest
import yaml

from daemon.cli import main
from daemon.config import bundled_config_path
from daemon.log_images import ImageSchema, LoggedImage
from daemon.mcap_log import EVENTS_TOPIC, RESULTS_TOPIC, McapRecorder
from hostile_files import result_payload
from rundata import csv_rows

AREA_MM2 = 12.5 * 3.0  # the demo specimen's cross-section
FIRST, LAST = 3, 22  # frames 0-2 were not recorded (the recording started at frame 3)
ANALYSED = [k for k in range(FIRST, LAST + 1) if k % 3 != 1]  # the analysis skipped the others


def _frame_png(k: int) -> bytes:
    ok, enc = cv2.imencode(".png", np.full((24, 32), 10 * k, np.uint8))  # its grey is its number
    return enc.tobytes()


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "run.mcap"
    rec = McapRecorder(path, image_schema=ImageSchema.COMPRESSED)
    rec.add_metadata("strainwatch.run", {"config_yaml": bundled_config_path("demo").read_text()})
    for k in range(FIRST, LAST + 1):
        t = 100.0 + 0.1 * k
        rec.write_image(t, LoggedImage.compressed(_frame_png(k), "png"))
        if k in ANALYSED:
            r = result_payload(k, t)
            r["dot_pairs"] = [{"a": 0, "b": 3, "distance_mm": 50.0 + 0.01 * k, "strain": 2e-4 * k}]
            rec.write_json(RESULTS_TOPIC, t, r)
    # two marks between frames 7 (skipped by the analysis) and 8, one after the last frame
    for host, text in ((100.705, "first crack heard"), (100.706, "photo taken"),
                       (140.0, "specimen broke")):
        rec.write_json(EVENTS_TOPIC, host, {"host_time": host, "kind": "mark", "source": "control",
                                            "text": text})
    rec.close()
    return path


def test_csv_has_units_stress_dot_pairs_and_marks(run_log, tmp_path, capsys):
    out = tmp_path / "run.csv"
    assert main(["export", str(run_log), "--csv", str(out)]) == 0
    with open(out) as f:
        header = next(csv.reader(f))
    assert header == ["frame", "test_time_s", "host_time_s", "device_time_s", "load_n",
                      "stress_mpa", "load_method", "crosshead_mm", "extensometer_strain_pct",
                      "extensometer_length_px", "points_converged", "points_total",
                      "dots_0_3_strain_pct", "marks"]
    rows = csv_rows(out)
    assert [int(r["frame"]) for r in rows] == ANALYSED
    for r in rows:
        k = int(r["frame"])
        assert float(r["load_n"]) == pytest.approx(10.0 * k)
        assert float(r["stress_mpa"]) == pytest.approx(10.0 * k / AREA_MM2, rel=1e-9)
        assert float(r["extensometer_strain_pct"]) == pytest.approx(0.1 * k, rel=1e-9)  # 0.001 k
        assert float(r["dots_0_3_strain_pct"]) == pytest.approx(0.02 * k, rel=1e-9)
    marked = {int(r["frame"]): r["marks"] for r in rows if r["marks"]}
    # a mark goes to the first analysed frame after it (frame 7 was skipped: frame 8); one made
    # after the last frame goes to the last row
    assert marked == {8: "first crack heard | photo taken", ANALYSED[-1]: "specimen broke"}
    assert f"wrote {len(ANALYSED)} rows" in capsys.readouterr().out


def test_frame_files_carry_the_frame_number_of_the_csv(run_log, tmp_path):
    frames = tmp_path / "frames"
    assert main(["export", str(run_log), "--frames", str(frames), "--csv",
                 str(tmp_path / "t.csv")]) == 0
    names = sorted(p.name for p in frames.iterdir())
    assert names == [f"frame_{k:06d}.png" for k in range(FIRST, LAST + 1)]
    for k in range(FIRST, LAST + 1):  # the skipped frames too, numbered between the analysed
        img = cv2.imread(str(frames / f"frame_{k:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert int(img[0, 0]) == 10 * k
    rows = csv_rows(tmp_path / "t.csv")
    assert all((frames / f"frame_{int(r['frame']):06d}.png").exists() for r in rows)


def test_raw_frames_are_exported_as_lossless_pngs_of_their_pixels(tmp_path):
    """A run recorded raw (the default), 8 and 16 bit: each frame file decodes to exactly the
    recorded pixels, named by its frame number as PNG frames are."""
    rng = np.random.default_rng(5)
    frames = [rng.integers(0, 256, (30, 41), dtype=np.uint8) for _ in range(3)] + \
        [rng.integers(0, 65536, (30, 41), dtype=np.uint16) for _ in range(2)]
    path = tmp_path / "run.mcap"
    rec = McapRecorder(path)
    for k, img in enumerate(frames):
        rec.write_image(100.0 + 0.1 * k, LoggedImage.from_pixels(img))
        rec.write_json(RESULTS_TOPIC, 100.0 + 0.1 * k, result_payload(k, 100.0 + 0.1 * k))
    rec.close()
    assert main(["export", str(path), "--frames", str(tmp_path / "frames")]) == 0
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [
        f"frame_{k:06d}.png" for k in range(len(frames))]
    for k, img in enumerate(frames):
        back = cv2.imread(str(tmp_path / "frames" / f"frame_{k:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert back.dtype == img.dtype and np.array_equal(back, img)


def test_without_a_specimen_there_is_no_stress_and_no_pair_columns(tmp_path):
    cfg = yaml.safe_load(bundled_config_path("demo").read_text())
    del cfg["specimen"]
    del cfg["tracking"]["dots"]
    path = tmp_path / "run.mcap"
    rec = McapRecorder(path)
    rec.add_metadata("strainwatch.run", {"config_yaml": yaml.safe_dump(cfg)})
    rec.write_json(RESULTS_TOPIC, 100.0, result_payload(0, 100.0))
    rec.close()
    assert main(["export", str(path), "--csv", str(tmp_path / "n.csv")]) == 0
    rows = csv_rows(tmp_path / "n.csv")
    assert rows[0]["stress_mpa"] == "" and "dots_0_3_strain_pct" not in rows[0]
    assert rows[0]["load_n"] == "0.0" and rows[0]["marks"] == ""
