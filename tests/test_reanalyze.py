"""`strainwatch reanalyze` (issue 11 §3): a recorded run's frames through the tracker again, into
a new run folder that export and report read like any other.

The source is a real run of the simulated test in lock-step (every frame analysed live, frames
logged lossless), so a re-analysis with the run's own settings must give the live results
exactly; other settings give other results, still those of the test; a log copied with its
results removed (frames the live run did not analyse) gets its loads from the logged samples.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from daemon.log_images import ImageSchema, LoggedImage
from daemon.mcap_log import (EVENTS_TOPIC, IMAGE_TOPIC, LOAD_TOPIC, RESULTS_TOPIC, McapRecorder,
                             read_messages)
from daemon.report.content import _reanalysis_fields
from daemon.report.run_log import read_info
from rundata import RunLog, csv_rows, demo_config, strainwatch

FRAMES = 36


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("reanalyze-src")
    config = demo_config(tmp)
    cfg = yaml.safe_load(config.read_text())
    cfg["max_frames"] = FRAMES
    config.write_text(yaml.safe_dump(cfg))
    out = tmp / "run"
    done = strainwatch("run", "-c", str(config), "--headless", "--out", str(out),
                       "--socket", str(tmp / "c.sock"))
    assert done.returncode == 0, done.stderr
    assert f"{FRAMES} captured, {FRAMES} recorded, {FRAMES} analysed" in done.stdout
    return out


def _reanalyze(*args: str):
    return strainwatch("reanalyze", *args)


def _strains(log: RunLog) -> list[float | None]:
    return [(r["extensometer"] or {}).get("strain") for r in log.messages[RESULTS_TOPIC]]


def test_the_runs_own_settings_give_the_live_results_exactly(source, tmp_path):
    done = _reanalyze(str(source), "-o", str(tmp_path / "new"))
    assert done.returncode == 0, done.stderr
    assert f"frames: {FRAMES} in the log, {FRAMES} analysed, {FRAMES} with an extensometer " \
           "strain" in done.stdout
    assert "frames/s" in done.stderr  # the progress line
    live, new = RunLog(source / "run.mcap"), RunLog(tmp_path / "new" / "run.mcap")
    # every frame copied as it was logged (raw, the default: the pixels), at the same log time
    assert {m.schema for m in live.messages[IMAGE_TOPIC]} == {ImageSchema.RAW}
    assert new.messages[IMAGE_TOPIC] == live.messages[IMAGE_TOPIC]
    assert new.log_times[IMAGE_TOPIC] == live.log_times[IMAGE_TOPIC]
    assert new.messages[LOAD_TOPIC] == live.messages[LOAD_TOPIC]
    # the results: the same numbers, to the last digit the log holds
    assert len(new.messages[RESULTS_TOPIC]) == FRAMES
    for a, b in zip(live.messages[RESULTS_TOPIC], new.messages[RESULTS_TOPIC]):
        assert a == b
    assert new.log_times[RESULTS_TOPIC] == live.log_times[RESULTS_TOPIC]
    # the test's events are kept; the live analysis's own are said again by the re-analysis
    kinds = [(e["kind"], e["source"]) for e in new.messages[EVENTS_TOPIC]]
    assert ("config", "reanalysis") in kinds and ("armed", "daemon") in kinds
    assert kinds.count(("reference", "tracker")) == 1  # the mean of 8 frames at rest, said once
    meta = new.metadata["strainwatch.reanalysis"]
    assert meta["source"] == str(source.resolve())
    assert meta["settings"] == "the source run's own config"
    # the test's date stays the test's, not the re-analysis's
    assert new.metadata["strainwatch.run"]["started"] == live.metadata["strainwatch.run"]["started"]


def test_other_settings_give_other_results_of_the_same_test(source, tmp_path):
    cfg = yaml.safe_load(RunLog(source / "run.mcap").metadata["strainwatch.run"]["config_yaml"])
    cfg["tracking"]["shape_function"] = "quadratic"
    cfg["tracking"]["reference_frames"] = 1
    cfg["tracking"]["grid"]["step"] = 30
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(cfg))
    done = _reanalyze(str(source / "run.mcap"), "-c", str(other), "-o", str(tmp_path / "new"),
                      "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["frames_analysed"] == FRAMES and report["frames_failed"] == 0
    live, new = RunLog(source / "run.mcap"), RunLog(tmp_path / "new" / "run.mcap")
    a, b = np.array(_strains(live), float), np.array(_strains(new), float)
    assert not np.array_equal(a, b)  # other settings: other numbers ...
    np.testing.assert_allclose(b, a, atol=3e-5)  # ... of the same test (30 µstrain)
    grid_live = len(live.messages[RESULTS_TOPIC][0]["points"]["x"])
    grid_new = len(new.messages[RESULTS_TOPIC][0]["points"]["x"])
    assert grid_new > 2 * grid_live  # every 30 px instead of every 60 px
    assert new.metadata["strainwatch.reanalysis"]["settings"] == str(other.resolve())
    assert "quadratic" in new.metadata["strainwatch.run"]["config_yaml"]
    # export and report take it like any other run, and the report says what it is
    assert strainwatch("export", str(tmp_path / "new"), "--csv", str(tmp_path / "n.csv")).returncode == 0
    assert len(csv_rows(tmp_path / "n.csv")) == FRAMES
    info = read_info(tmp_path / "new")
    assert dict(_reanalysis_fields(info.reanalysis))["Re-analysis of"] == str(
        (source / "run.mcap").resolve())
    assert str(other.resolve()) in dict(_reanalysis_fields(info.reanalysis))["Re-analysed"]
    assert _reanalysis_fields(read_info(source).reanalysis) == []  # a live run says nothing


def test_twice_the_same_output(source, tmp_path):
    for name in ("a", "b"):
        assert _reanalyze(str(source), "-o", str(tmp_path / name)).returncode == 0
    a, b = RunLog(tmp_path / "a" / "run.mcap"), RunLog(tmp_path / "b" / "run.mcap")
    assert a.messages[RESULTS_TOPIC] == b.messages[RESULTS_TOPIC]
    assert a.messages[EVENTS_TOPIC] == b.messages[EVENTS_TOPIC]


def _copy_log(src: Path, dst: Path, *, results: bool = True, damage_frame: int | None = None) -> None:
    """A copy of a run's log written with strainwatch's recorder: without its results (frames
    the live run did not analyse), or as PNG frames with one frame's PNG bytes damaged (a raw
    frame's pixels have no structure to damage: a wrong size is not read at all)."""
    offset = float(RunLog(src).metadata["strainwatch.clock"]["monotonic_to_unix_offset_s"])
    meta = RunLog(src).metadata
    schema = ImageSchema.RAW if damage_frame is None else ImageSchema.COMPRESSED
    rec = McapRecorder(dst, clock_offset_s=offset, viewer_layout=False, image_schema=schema)
    for name in ("strainwatch.run", "strainwatch.timeline"):
        rec.add_metadata(name, meta[name])
    k = 0
    for topic, log_ns, msg in read_messages(src, [IMAGE_TOPIC, LOAD_TOPIC, RESULTS_TOPIC,
                                                  EVENTS_TOPIC]):
        host = log_ns / 1e9 - offset
        if topic == IMAGE_TOPIC:
            assert msg.schema is ImageSchema.RAW  # the live run's: raw, the default
            image = msg.in_schema(schema, msg.pixels())
            if k == damage_frame:
                image = LoggedImage.compressed(image.data[:40] + bytes(len(image.data) - 40), "png")
            rec.write_image(host, image)
            k += 1
        elif topic != RESULTS_TOPIC or results:
            rec.write_json(topic, msg.get("host_time", host), msg)
    rec.close()


def test_frames_the_live_run_did_not_analyse_get_their_load_from_the_logged_samples(source, tmp_path):
    bare = tmp_path / "bare.mcap"
    _copy_log(source / "run.mcap", bare, results=False)
    assert _reanalyze(str(bare), "-o", str(tmp_path / "new")).returncode == 0
    live, new = RunLog(source / "run.mcap"), RunLog(tmp_path / "new" / "run.mcap")
    a, b = live.messages[RESULTS_TOPIC], new.messages[RESULTS_TOPIC]
    assert [r["frame"] for r in b] == list(range(FRAMES))
    span = max(r["load_n"] for r in a) - min(r["load_n"] for r in a)
    assert span > 50.0  # the machine was loading
    for x, y in zip(a, b):
        assert y["load_method"] == x["load_method"]
        assert y["load_n"] == pytest.approx(x["load_n"], abs=1e-3 * span)
        assert y["test_time"] == pytest.approx(x["test_time"], abs=1e-6)


def test_a_damaged_frame_is_said_and_the_rest_analysed(source, tmp_path):
    damaged = tmp_path / "damaged.mcap"
    _copy_log(source / "run.mcap", damaged, damage_frame=20)
    done = _reanalyze(str(damaged), "-o", str(tmp_path / "new"))
    assert done.returncode == 0, done.stderr
    assert f"{FRAMES - 1} analysed, 1 failed" in done.stdout
    new = RunLog(tmp_path / "new" / "run.mcap")
    errors = [e["text"] for e in new.messages[EVENTS_TOPIC] if e["kind"] == "error"]
    assert len(errors) == 1 and errors[0].startswith("frame 20 not analysed: cannot be decoded")
    assert 20 not in [r["frame"] for r in new.messages[RESULTS_TOPIC]]
    assert new.counts[IMAGE_TOPIC] == FRAMES  # the frame is kept as it was logged
    # a PNG-recorded run is copied as PNG, byte for byte; its results are the raw run's
    frames = RunLog(damaged).messages[IMAGE_TOPIC]
    assert {m.schema for m in new.messages[IMAGE_TOPIC]} == {ImageSchema.COMPRESSED}
    assert [m.data for m in new.messages[IMAGE_TOPIC]] == [m.data for m in frames]
    live = {r["frame"]: r for r in RunLog(source / "run.mcap").messages[RESULTS_TOPIC]}
    assert all(r == live[r["frame"]] for r in new.messages[RESULTS_TOPIC] if r["frame"] < 20)


def test_mistakes_are_refused_with_the_fix(source, tmp_path):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    done = _reanalyze(str(source), "-o", str(out))
    assert done.returncode == 1
    assert "exists and is not an empty folder: give -o a new folder" in done.stdout + done.stderr
    assert (out / "notes.txt").read_text() == "mine" and len(list(out.iterdir())) == 1
    done = _reanalyze(str(tmp_path / "nothing"), "-o", str(tmp_path / "x"))
    assert done.returncode == 1 and "does not exist; give a run.mcap or the folder of a run" \
        in done.stdout + done.stderr
    assert not (tmp_path / "x").exists()
    done = _reanalyze(str(source), str(source))
    assert done.returncode == 2 and "with several runs, give -o DIR" in done.stderr
    done = _reanalyze(str(source), "-c", str(tmp_path / "missing.yaml"), "-o", str(tmp_path / "y"))
    assert done.returncode == 2 and "is not a file" in done.stderr


def test_a_batch_runs_in_parallel_with_one_progress_and_a_summary(source, tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    shutil.copytree(source, runs / "specimen-1")
    shutil.copytree(source, runs / "specimen-2")
    (runs / "specimen-3").mkdir()  # no log in it: fails, the others go on
    done = _reanalyze(*(str(runs / f"specimen-{i}") for i in (1, 2, 3)), "-o",
                      str(tmp_path / "again"), "--jobs", "2")
    assert done.returncode == 1
    assert "re-analysed 2 of 3 runs" in done.stderr and "FAILED" in done.stderr
    for i in (1, 2):
        log = RunLog(tmp_path / "again" / f"specimen-{i}" / "run.mcap")
        assert _strains(log) == _strains(RunLog(source / "run.mcap"))


def test_on_a_local_dask_cluster_of_two_workers_the_results_are_a_single_process_s(source, tmp_path):
    pytest.importorskip("dask.distributed", reason="Dask is the [cluster] extra (and in [test])")
    runs = [tmp_path / "specimen-1", tmp_path / "specimen-2"]
    for r in runs:
        shutil.copytree(source, r)
    done = _reanalyze(*map(str, runs), "-o", str(tmp_path / "again"), "--cluster", "local:2")
    assert done.returncode == 0, done.stderr
    assert "re-analysed 2 of 2 runs" in done.stderr
    alone = _reanalyze(str(source), "-o", str(tmp_path / "alone"))
    assert alone.returncode == 0, alone.stderr
    expected = RunLog(tmp_path / "alone" / "run.mcap").messages[RESULTS_TOPIC]
    for r in runs:
        assert RunLog(tmp_path / "again" / r.name / "run.mcap").messages[RESULTS_TOPIC] == expected
    bad = _reanalyze(str(source), "-o", str(tmp_path / "x"), "--cluster", "local:zero")
    assert bad.returncode == 2 and "give local:N with N >= 1 workers" in bad.stderr
