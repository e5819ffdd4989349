"""The whole path, run as a user runs it: the demo headless, read back from MCAP and .rrd."""
from __future__ import annotations

import ast
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from daemon.mcap_log import (ANNOTATIONS_TOPIC, EVENTS_TOPIC, IMAGE_TOPIC,
                             LOAD_TOPIC, LOG_TOPIC, OVERLAY_TOPIC, PLOT_LOAD_TOPIC,
                             PLOT_STRAIN_TOPIC, RESULTS_TOPIC, STATUS_TOPIC)
from rundata import RunLog, demo_config, printed_count, rrd_columns, strainwatch

DEMO_FRAMES = 60


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """The demo's config in lock-step (2 s of test between frames): rest, arming, the elastic
    range, the yield and the plastic range in 60 frames, each one analysed."""
    out = tmp_path_factory.mktemp("demo")
    cfg = demo_config(out, speed=20.0)
    r = strainwatch("run", "-c", str(cfg), "--headless", "--frames", str(DEMO_FRAMES),
                    "--out", str(out / "run"))
    assert r.returncode == 0, r.stdout + r.stderr
    return out / "run", r.stdout + r.stderr


def test_demo_prints_where_the_files_are(tmp_path):
    out = tmp_path / "demo"
    r = strainwatch("demo", "--headless", "--frames", "12", "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    text = r.stdout + r.stderr
    assert f"MCAP log: {out / 'run.mcap'}" in text
    assert f"Rerun recording: {out / 'run.rrd'}" in text
    assert "stopped: 12 frames captured" in text


def test_the_run_arms_once_the_reference_is_taken_and_the_machine_then_loads(demo_run):
    out, text = demo_run
    log = RunLog(out / "run.mcap")
    events = log.messages[EVENTS_TOPIC]
    armed = [e for e in events if e["kind"] == "armed"]
    assert len(armed) == 1 and "ARMED" in text
    assert "reference the mean of 8 frames at rest" in armed[0]["text"]
    assert not [e for e in events if e["kind"] == "warning"], events  # at rest: no warning
    results = log.messages[RESULTS_TOPIC]
    before = [r for r in results if r["host_time"] <= armed[0]["host_time"]]
    assert len(before) == 8 and all(r["device_time"] == -5.0 for r in before)  # at rest
    assert all(r["load_n"] == pytest.approx(0.0, abs=1e-3) for r in before)
    # lock-step: every frame analysed, 2 s of test apart once the machine runs
    t = np.array([r["device_time"] for r in results])
    assert len(results) == DEMO_FRAMES
    np.testing.assert_allclose(np.diff(t[len(before):]), 2.0, atol=1e-9)


def test_mcap_has_every_channel_with_consistent_counts(demo_run):
    out, text = demo_run
    log = RunLog(out / "run.mcap")
    assert set(log.counts) == {IMAGE_TOPIC, LOAD_TOPIC, RESULTS_TOPIC, EVENTS_TOPIC, STATUS_TOPIC,
                               LOG_TOPIC, ANNOTATIONS_TOPIC, OVERLAY_TOPIC, PLOT_LOAD_TOPIC,
                               PLOT_STRAIN_TOPIC}  # /field: off by default (tests/test_field_log.py)
    # the viewers' channels, one message per message they are made from
    assert log.counts[LOG_TOPIC] == log.counts[EVENTS_TOPIC]
    assert log.counts[PLOT_LOAD_TOPIC] == log.counts[LOAD_TOPIC]
    assert log.counts[ANNOTATIONS_TOPIC] == log.counts[OVERLAY_TOPIC] == log.counts[RESULTS_TOPIC]
    for topic, n in log.counts.items():  # the index agrees with what is actually in the file
        assert len(log.messages[topic]) == n, topic
    assert log.counts[IMAGE_TOPIC] == DEMO_FRAMES == printed_count(text, "frames: ")
    assert log.counts[LOAD_TOPIC] == printed_count(text, "load samples: ")
    assert log.counts[RESULTS_TOPIC] == printed_count(text, "recorded, ")
    kinds = [e["kind"] for e in log.messages[EVENTS_TOPIC]]
    assert kinds[0] == "start" and kinds[-1] == "stop"
    # 50 Hz of load over the run, but for start-up and the ticks a simulator starved of CPU
    # skips (as a real controller's full buffer would: 34 Hz beside busy test runs); that no
    # line that arrived is lost is counted exactly in tests/test_load_behaviour.py
    run_s = (log.log_times[IMAGE_TOPIC][-1] - log.log_times[IMAGE_TOPIC][0]) / 1e9
    assert log.counts[LOAD_TOPIC] >= 0.5 * 50 * run_s
    assert "config_yaml" in log.metadata["strainwatch.run"]
    status = log.messages[STATUS_TOPIC]
    assert status and all(s["recording"] for s in status)
    captured = [s["frames_captured"] for s in status]
    assert captured == sorted(captured) and captured[-1] <= DEMO_FRAMES
    assert "SimulatedCamera" in log.metadata["strainwatch.devices"]["camera"]
    assert "strainwatch.machine" in log.metadata  # the machine's whole schedule


def test_timestamps_are_monotonic(demo_run):
    log = RunLog(demo_run[0] / "run.mcap")
    for topic in (IMAGE_TOPIC, LOAD_TOPIC, RESULTS_TOPIC, EVENTS_TOPIC, STATUS_TOPIC):
        t = np.array(log.log_times[topic])
        assert np.all(np.diff(t) >= 0), topic
    host = np.array([s["host_time"] for s in log.messages[LOAD_TOPIC]])
    assert np.all(np.diff(host) >= 0)  # lines read in one chunk share a receipt stamp
    frames = [r["frame"] for r in log.messages[RESULTS_TOPIC]]
    assert frames == sorted(frames) and len(set(frames)) == len(frames)


def test_load_at_each_frame_matches_the_simulated_truth(demo_run):
    log = RunLog(demo_run[0] / "run.mcap")
    model = log.model
    first_load = log.messages[LOAD_TOPIC][0]["sync_time"]
    sync = np.array([s["sync_time"] for s in log.messages[LOAD_TOPIC]])
    checked, held, none = 0, 0, 0
    for r in log.messages[RESULTS_TOPIC]:
        # a frame before the first load sample can only be extrapolated, and says so
        if r["host_time"] <= first_load:
            assert r["load_method"] == "extrapolated"
            continue
        # between two samples, interpolated; a starved simulator skips the ticks it missed (as a
        # real controller's full buffer would): across such a gap the nearest sample is held for
        # 3 sample periods (60 ms), and further from any sample the frame has no load
        assert r["load_method"] in ("interpolated", "extrapolated", "no_load"), r
        if r["load_method"] == "no_load":
            assert r["load_n"] is None and np.min(np.abs(sync - r["host_time"])) > 0.05, r
            none += 1
            continue
        held += r["load_method"] == "extrapolated"
        # In lock-step each frame is exposed while the machine holds, so the load around it
        # stands still: the load at the frame is exact but for the printed 0.001 N (and a
        # timing error of the clock fit, which a standing load does not feel).
        assert r["load_n"] == pytest.approx(float(model.load_n(r["device_time"])), abs=2e-3), r
        checked += 1
    assert checked + none >= len(log.messages[RESULTS_TOPIC]) - 1 >= 2
    assert held + none <= 0.25 * (checked + none), (held, none, checked)
    assert max(r["load_n"] for r in log.messages[RESULTS_TOPIC]) > 2000  # past the yield
    # and the raw samples are the model's load at their test time, to the printed precision
    test_times = log.load_test_times()
    for s, t in list(zip(log.messages[LOAD_TOPIC], test_times))[::25]:
        assert abs(s["load_n"] - float(model.load_n(t))) < 1e-3


def test_frames_decode_to_the_simulated_image_size(demo_run):
    log = RunLog(demo_run[0] / "run.mcap")
    img = log.messages[IMAGE_TOPIC][-1]
    assert (img.format, img.encoding, img.width, img.height) == ("raw", "mono8", 1280, 800)
    a = img.pixels()
    assert a.shape == (800, 1280) and a.dtype == np.uint8
    assert 60 < a[350:450, 300:900].mean() < 200  # the speckled gauge section, not the background


def test_rrd_holds_the_values_that_were_measured(demo_run):
    out, _ = demo_run
    log = RunLog(out / "run.mcap")
    rrd = rrd_columns(out / "run.rrd")
    results = log.messages[RESULTS_TOPIC]
    strain_mcap = {r["frame"]: 100 * r["extensometer"]["strain"] for r in results
                   if r["extensometer"]["strain"] is not None}
    strain = rrd["/plots/strain"]
    strain_rrd = {f: s[0] for f, s in zip(strain["frame"], strain["Scalars:scalars"]) if f is not None}
    assert strain_rrd.keys() == strain_mcap.keys()
    for f, value in strain_mcap.items():
        assert strain_rrd[f] == pytest.approx(value, abs=1e-9)
    loads = [v[0] for v in rrd["/plots/load"]["Scalars:scalars"]]
    assert len(loads) == log.counts[LOAD_TOPIC]
    np.testing.assert_allclose(loads, [s["load_n"] for s in log.messages[LOAD_TOPIC]])
    # every analysed frame's picture, but for those the run says the view skipped (behind or late)
    assert len(rrd["/camera/image"]["EncodedImage:blob"]) + _pictures_skipped(demo_run[1]) == len(results)
    points = rrd["/camera/points"]["Points2D:positions"]
    assert len(points) == len(results) and len(points[0]) == len(results[0]["points"]["x"])


def test_replay_gives_the_same_recording(demo_run, tmp_path):
    out, _ = demo_run
    r = strainwatch("replay", str(out / "run.mcap"), "--save", str(tmp_path / "replay.rrd"))
    assert r.returncode == 0, r.stdout + r.stderr
    live, again = rrd_columns(out / "run.rrd"), rrd_columns(tmp_path / "replay.rrd")
    for entity in ("/plots/strain", "/plots/load", "/camera/points"):
        key = next(k for k in live[entity] if k.startswith(("Scalars", "Points2D:positions")))
        a, b = again[entity][key], live[entity][key]
        assert len(a) == len(b), entity
        for x, y in zip(a, b):  # the MCAP keeps results to 1e-6 px
            np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), atol=2e-5,
                                       rtol=1e-6, err_msg=entity)
    # the replay draws every frame's picture; the live view, all but those it says it skipped
    shown = live["/camera/image"]["frame"]
    assert again["/camera/image"]["frame"] == [r["frame"] for r in RunLog(out / "run.mcap").messages[RESULTS_TOPIC]]
    assert set(shown) <= set(again["/camera/image"]["frame"])
    assert len(shown) + _pictures_skipped(demo_run[1]) == len(again["/camera/image"]["frame"])


def _pictures_skipped(text: str) -> int:
    """Frames the live view drew without their picture, from the run's closing summary."""
    m = re.search(r"^DROPPED: (\{.*\})$", text, re.M)
    dropped = ast.literal_eval(m.group(1)) if m else {}
    thinned = re.search(r"^live view: (\d+) frames drawn without their picture", text, re.M)
    return (dropped.get("view_images_late", 0) + dropped.get("view_images_behind", 0)
            + (int(thinned.group(1)) if thinned else 0))


def test_replay_refuses_a_file_that_is_not_mcap(tmp_path):
    bad = tmp_path / "garbage.mcap"
    bad.write_bytes(os.urandom(5000))
    r = strainwatch("replay", str(bad), "--save", str(tmp_path / "x.rrd"))
    assert r.returncode == 2
    assert "is not an MCAP file" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "x.rrd").exists()  # refused before the recording is opened


def test_sigterm_stops_cleanly_with_every_sample_recorded(tmp_path):
    cfg = demo_config(tmp_path, grid=False)
    proc = subprocess.Popen([sys.executable, "-m", "daemon.cli", "run", "-c", str(cfg),
                             "--headless", "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    # wait for the first status line (a frame analysed), then stop it as a user would
    lines = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        lines.append(line)
        if "analysed" in line and "strain" in line:
            break
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    rest, _ = proc.communicate(timeout=60)
    text = "".join(lines) + rest
    assert proc.returncode == 0, text
    assert "stopped: signal SIGTERM" in text
    log = RunLog(tmp_path / "out" / "run.mcap")
    assert log.counts[IMAGE_TOPIC] == printed_count(text, "frames: ") >= 3
    assert log.counts[LOAD_TOPIC] == printed_count(text, "load samples: ") > 20
    assert log.messages[EVENTS_TOPIC][-1]["text"] == "run stopped: signal SIGTERM"


def test_a_bad_config_is_one_clear_error(tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("camera:\n  url: sim://tensile\n  colour: red\ntracking:\n  grid: {step: 2}\n")
    r = strainwatch("run", "-c", str(cfg), "--headless", "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert "camera.colour: unknown key" in r.stderr
    assert "tracking.grid.roi: Field required" in r.stderr
    assert "tracking.grid.step: Input should be greater than or equal to 5" in r.stderr
    assert "Traceback" not in r.stderr


def test_dot_targets_keep_their_ids_and_measure_the_true_strain(demo_run):
    out, _ = demo_run
    log = RunLog(out / "run.mcap")
    model = log.model
    results = log.messages[RESULTS_TOPIC]
    ref = results[0]
    xs = sorted(model.dot_centres[:, 0])
    u, v = model.deformation(ref["device_time"]).displacement(np.array(xs), np.full(4, model.axis_y))
    found = np.array([[d["x"], d["y"]] for d in ref["dots"]])  # in reading order
    np.testing.assert_allclose(found, np.column_stack([np.array(xs) + u, model.axis_y + v]), atol=0.05)
    ref_strain = model.extensometer_strain(xs[0], xs[3], ref["device_time"])
    for r in results:
        assert [d["id"] for d in r["dots"]] == [0, 1, 2, 3]
        assert all(d["status"] in ("reference", "tracked") for d in r["dots"])
        pair = r["dot_pairs"][0]
        true = (1 + model.extensometer_strain(xs[0], xs[3], r["device_time"])) / (1 + ref_strain) - 1
        # ISO 9513 class 0.5 on the 50 mm pair: 0.5 % of reading or 1.5 um (30 microstrain)
        assert abs(pair["strain"] - true) <= max(0.005 * abs(true), 30e-6), (r["frame"], pair, true)
    labels = rrd_columns(out / "run.rrd")["/camera/dots"]["Points2D:labels"]
    assert labels[0] == ["0", "1", "2", "3"]


def test_replay_of_a_hostile_mcap_is_a_clear_error_with_bounded_memory(demo_run, tmp_path):
    """A chunk that claims to be 3 GiB long: refused, not allocated; one line says where and what
    was lost, the rest is replayed (exit 1: problems found). More in test_hostile_logs.py."""
    import resource
    import struct

    data = bytearray((demo_run[0] / "run.mcap").read_bytes())
    chunk = 8  # walk the records (opcode, u64 length, body) to the first chunk (opcode 0x06)
    while data[chunk] != 0x06:
        chunk += 9 + struct.unpack_from("<Q", data, chunk + 1)[0]
    struct.pack_into("<Q", data, chunk + 1, 3 * 1024 ** 3)
    bad = tmp_path / "hostile.mcap"
    bad.write_bytes(bytes(data[: chunk + 64]))  # and cut: no summary to lean on

    def three_gib():
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))

    r = subprocess.run([sys.executable, "-m", "daemon.cli", "replay", str(bad), "--save",
                        str(tmp_path / "x.rrd")], capture_output=True, text=True, timeout=120,
                       preexec_fn=three_gib)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and "MemoryError" not in r.stderr
    assert r.stderr.count(f"{bad} byte {chunk}: a record (type 0x06) declares 3221225472 bytes") == 1


def test_results_in_mm_carry_the_calibration_that_produced_them(tmp_path):
    r = strainwatch("calibrate", "--mm-per-px", "0.08", "--out", str(tmp_path / "cal.yaml"))
    assert r.returncode == 0, r.stderr
    cfg = demo_config(tmp_path, grid=False)
    text = cfg.read_text() + "calibration: cal.yaml\n"  # relative to the config's folder
    cfg.write_text(text)
    out = tmp_path / "out"
    r = strainwatch("run", "-c", str(cfg), "--headless", "--frames", "12", "--out", str(out),
                    "--socket", str(tmp_path / "c.sock"))
    assert r.returncode == 0, r.stdout + r.stderr
    log = RunLog(out / "run.mcap")
    assert log.metadata["strainwatch.calibration"]["id"] == "fixed-0.08mm/px"
    for res in log.messages[RESULTS_TOPIC]:
        assert res["calibration"] == "fixed-0.08mm/px"
        ext = res["extensometer"]
        assert ext["l0_mm"] == pytest.approx(50.0, abs=1e-9)  # 625 px at 0.08 mm/px
        assert ext["strain"] == pytest.approx(ext["length_mm"] / ext["l0_mm"] - 1, abs=1e-12)
        dots = {d["id"]: d for d in res["dots"]}
        assert dots[0]["x_mm"] == pytest.approx(0.08 * dots[0]["x"])
        assert res["dot_pairs"][0]["reference_mm"] == pytest.approx(0.08 * res["dot_pairs"][0]["reference_px"])
    # a broken calibration file is one clear error before anything opens
    (tmp_path / "cal.yaml").write_text("strainwatch_calibration: 1\nid: x\n")
    r = strainwatch("run", "-c", str(cfg), "--headless", "--frames", "3", "--out", str(tmp_path / "o2"))
    assert r.returncode == 2 and "cal.yaml" in r.stderr and "Traceback" not in r.stderr


def test_a_wrong_device_url_is_a_clear_error_before_anything_is_written(tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text('camera: {url: "sim://tensile?fsp=10"}\n')
    r = strainwatch("run", "-c", str(cfg), "--headless", "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert "unknown option 'fsp'; allowed: drop_rate, fps" in r.stderr and "Traceback" not in r.stderr
    cfg.write_text('camera: {url: "webcam0"}\n')
    r = strainwatch("run", "-c", str(cfg), "--headless", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "unknown scheme" in r.stderr and "v4l2:///dev/video0" in r.stderr
    assert not (tmp_path / "o").exists()


def test_an_absent_camera_is_a_clear_error_and_leaves_no_output_folder(tmp_path):
    cfg = tmp_path / "lab.yaml"
    cfg.write_text('camera: {url: "v4l2:///dev/v4l/by-id/no-such-camera"}\n'
                   'tracking: {extensometer: {point_a: [10, 10], point_b: [100, 10]}}\n')
    r = strainwatch("run", "-c", str(cfg), "--headless", "--out", str(tmp_path / "o"),
                    "--socket", str(tmp_path / "c.sock"))
    assert r.returncode == 2, r.stdout + r.stderr
    assert "no-such-camera" in r.stderr and "strainwatch devices" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


def test_rrd_holds_the_stress_strain_plot_and_the_results(demo_run):
    """The live view's stress-strain curve (real axes, MPa and %) and results panel: the curve
    drawn is the measured one, and the last results agree with the log's own curve."""
    out, _ = demo_run
    log = RunLog(out / "run.mcap")
    rrd = rrd_columns(out / "run.rrd")
    assert {"/stress_strain/curve", "/stress_strain/axes", "/stress_strain/ticks",
            "/elastic/curve", "/results"} <= set(rrd)
    res = [r for r in log.messages[RESULTS_TOPIC] if r["extensometer"]["strain"] is not None
           and r["load_n"] is not None]
    strain_pct = np.array([100 * r["extensometer"]["strain"] for r in res])
    stress = np.array([r["load_n"] for r in res]) / 37.5  # the demo specimen: 12.5 x 3 mm
    ticks = rrd["/stress_strain/ticks"]["Points2D:labels"][-1]
    assert "strain (%)" in ticks and "stress (MPa)" in ticks
    # the last curve drawn is the whole measured curve, mapped into the plot's box
    from daemon.live_plot import BOX_H, BOX_W
    last = np.asarray(rrd["/stress_strain/curve"]["LineStrips2D:strips"][-1][0], float)
    assert len(last) == len(res)
    scale_x = last[-1, 0] / strain_pct[-1]
    np.testing.assert_allclose(last[:, 0], scale_x * strain_pct, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(BOX_H - last[:, 1], (BOX_H - last[-1, 1]) / stress[-1] * stress,
                               rtol=1e-5, atol=1e-3)
    assert 0.7 * BOX_W < last[:, 0].max() <= BOX_W
    text = rrd["/results"]["TextDocument:text"][-1][0]
    assert "| E |" in text and "GPa" in text and "Rp0.2" in text and "demo-1" in text
