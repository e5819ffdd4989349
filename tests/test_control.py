"""Control of a running daemon: ctl over the Unix socket, recording segments, SIGHUP reload."""
from __future__ import annotations

import os
import signal
import socket
import stat
import subprocess
import sys
import threading
import time

import pytest
import yaml

from daemon.control import ControlError, send_command
from daemon.mcap_log import EVENTS_TOPIC, IMAGE_TOPIC, RESULTS_TOPIC, run_files
from procs import wait_for
from rundata import close_pipes, csv_rows, RunLog, demo_config, strainwatch



def _status(sock):
    return send_command({"cmd": "status"}, path=sock)["status"]


@pytest.fixture(scope="module")
def controlled_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ctl")
    cfg = demo_config(tmp, grid=False, speed=5.0)
    sock, out = tmp / "ctl.sock", tmp / "out"
    proc = subprocess.Popen([sys.executable, "-m", "daemon.cli", "run", "-c", str(cfg), "--headless",
                             "--out", str(out), "--socket", str(sock)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []  # the daemon's console, read as it comes (to wait on what it says)
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    try:
        wait_for(lambda: sock.exists() and _status(sock)["frames_analysed"] >= 3, 120, "frames")
        steps = {"socket_mode": stat.S_IMODE(os.stat(sock).st_mode)}
        idle = [socket.socket(socket.AF_UNIX) for _ in range(5)]
        try:  # five clients that connect and say nothing do not keep `ctl` out
            for s in idle:
                s.connect(str(sock))
            steps["ctl_beside_idle_clients"] = strainwatch("ctl", "status", "--socket", str(sock),
                                                           timeout=60)
        finally:
            for s in idle:
                s.close()
        # the device-clock fit exists after a few tenths of a second of samples; its rate is
        # good to a few 0.1 % once it spans seconds (a CI run caught it at 0.7 % over 0.3 s)
        steps["status"] = wait_for(lambda: (st := _status(sock))["clock_fit"]
                                   and st["clock_fit"]["span_s"] >= 3.0 and st, 60, "clock fit")
        assert send_command({"cmd": "mark", "text": "first crack heard"}, path=sock)["ok"]
        # over 1 % of the demo's 50 kN load cell, and straining: a tare now needs --force
        wait_for(lambda: (_status(sock)["load_n"] or 0) > 600, 120, "the machine to load")
        steps["tare_refused"] = strainwatch("ctl", "tare", "--socket", str(sock), timeout=60)
        steps["tare_forced"] = strainwatch("ctl", "tare", "--force", "--socket", str(sock),
                                           timeout=60)
        steps["tare"] = send_command({"cmd": "status"}, path=sock)["status"]
        frames_at_tare = _status(sock)["frames_analysed"]
        wait_for(lambda: _status(sock)["frames_analysed"] >= frames_at_tare + 3, 60, "frames")
        steps["stop"] = send_command({"cmd": "stop"}, path=sock)
        wait_for(lambda: not _status(sock)["recording"], 10, "recording to stop")
        time.sleep(1.0)
        steps["start"] = send_command({"cmd": "start"}, path=sock)
        wait_for(lambda: _status(sock)["recording"], 10, "recording to start")
        steps["snapshot"] = send_command({"cmd": "snapshot"}, path=sock)
        steps["reference"] = send_command({"cmd": "reference"}, path=sock)
        analysed = _status(sock)["frames_analysed"]
        wait_for(lambda: _status(sock)["frames_analysed"] >= analysed + 3, 60, "frames")
        steps["bad"] = send_command({"cmd": "mark"}, path=sock)
        # SIGHUP: a display change is applied, a tracking change refused
        changed = yaml.safe_load(cfg.read_text())
        changed["display"]["jpeg_quality"] = 50
        changed["tracking"]["search_radius"] = 12
        cfg.write_text(yaml.safe_dump(changed))
        proc.send_signal(signal.SIGHUP)
        wait_for(lambda: any("config reloaded" in line for line in lines), 60, "the reload")
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
        reader.join(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
            reader.join(timeout=10)
        close_pipes(proc)
    text = "".join(lines)
    assert proc.returncode == 0, text
    return out, sock, steps, text


def test_socket_is_owner_only_and_removed_at_exit(controlled_run):
    out, sock, steps, _ = controlled_run
    assert steps["socket_mode"] == 0o600
    assert not sock.exists()
    with pytest.raises(ControlError, match="no strainwatch daemon is running"):
        send_command({"cmd": "status"}, path=sock)


def test_ctl_is_answered_beside_idle_clients_in_words(controlled_run):
    r = controlled_run[2]["ctl_beside_idle_clients"]
    assert r.returncode == 0, r.stderr
    status = {k.strip(): v.strip() for k, v in (line.split(":", 1) for line in r.stdout.splitlines())}
    assert set(status) >= {"running for", "recording", "disk", "frames", "load", "strain",
                           "queues", "restarts", "dropped", "last error"}
    assert status["recording"].startswith("yes, into ") and status["recording"].endswith("run.mcap")
    captured = int(status["frames"].split(" captured")[0])
    assert captured >= 3 and " /s)" in status["frames"]
    assert status["disk"].endswith(" free") and status["last error"] == "none"
    assert status["load"].endswith("/s)") and " N (tare 0.0 N)" in status["load"]
    assert "{" not in r.stdout and "': " not in r.stdout  # words, not a Python dict


def test_tare_during_the_test_needs_force_and_says_why(controlled_run):
    steps = controlled_run[2]
    refused, forced = steps["tare_refused"], steps["tare_forced"]
    assert refused.returncode == 1, refused.stdout + refused.stderr
    assert "a test seems to be under way" in refused.stderr and "--force" in refused.stderr
    assert "over 1 % of the load cell's 50000 N" in refused.stderr
    assert forced.returncode == 0, forced.stderr
    tared = float(forced.stdout.split("tared: the load of ")[1].split(" N")[0])
    assert tared > 600 and "is now zero" in forced.stdout
    assert steps["tare"]["tare_n"] == pytest.approx(tared, abs=0.05)


def test_status_reports_rates_queues_and_disk(controlled_run):
    st = controlled_run[2]["status"]
    assert st["recording"] and st["frames_captured"] >= st["frames_analysed"] >= 3
    assert 25 < st["load_rate_hz"] < 75  # the simulated UTM streams at 50 Hz
    assert st["disk_free_mb"] > 0 and st["queue_record"] >= 0
    # device time is the controller's own clock (wall seconds); three seconds of samples at
    # 50 Hz pin the slope to a few 0.1 %
    fit = st["clock_fit"]
    assert fit["span_s"] >= 3.0 and fit["samples"] >= 50
    assert fit["a"] == pytest.approx(1.0, rel=3e-3)


def test_stop_and_start_make_a_new_segment_and_replay_takes_the_folder(controlled_run, tmp_path):
    out, _, steps, _ = controlled_run
    assert steps["stop"]["ok"] and steps["start"]["ok"]
    files = run_files(out)
    assert [f.name for f in files] == ["run.mcap", "run-0001.mcap"]
    first, second = RunLog(files[0]), RunLog(files[1])
    assert first.metadata["strainwatch.segment"]["index"] == "0"
    assert second.metadata["strainwatch.segment"]["index"] == "1"
    assert "config_yaml" in second.metadata["strainwatch.run"]  # each segment explains itself
    gap_s = (second.log_times[IMAGE_TOPIC][0] - first.log_times[IMAGE_TOPIC][-1]) / 1e9
    assert gap_s >= 0.9  # nothing recorded while stopped
    r = strainwatch("export", str(out), "--csv", str(tmp_path / "all.csv"))
    assert r.returncode == 0, r.stderr
    rows = csv_rows(tmp_path / "all.csv")
    assert len(rows) == first.counts[RESULTS_TOPIC] + second.counts[RESULTS_TOPIC]
    r = strainwatch("replay", str(out), "--save", str(tmp_path / "all.rrd"))
    assert r.returncode == 0, r.stderr


def test_mark_tare_reference_and_snapshot_are_recorded(controlled_run):
    out, _, steps, _ = controlled_run
    events = [e for f in run_files(out) for e in RunLog(f).messages[EVENTS_TOPIC]]
    texts = [(e["kind"], e["text"]) for e in events]
    assert ("mark", "first crack heard") in texts
    tare_n = steps["tare"]["tare_n"]
    assert tare_n > 600  # the specimen was already loaded
    tare_text = next(t for k, t in texts if k == "tare")
    assert tare_text.startswith(f"load tared at {tare_n:.3f} N (forced: a test seems to be under way")
    assert any(k == "reference" for k, _ in texts)
    results = [r for f in run_files(out) for r in RunLog(f).messages[RESULTS_TOPIC]]
    tared = [r for r in results if r["tare_n"] == tare_n]
    assert tared and all(r["load_n"] < 1000 for r in tared[:2])  # net of the tare just after it
    # (the first "reference" events are the reference frames at rest, averaged at the start)
    ref_frame = next(int(t.split()[1]) for k, t in texts
                     if k == "reference" and t.endswith("is the new reference"))
    after = [r for r in results if r["frame"] >= ref_frame]
    assert abs(after[0]["extensometer"]["strain"]) < 1e-4  # a new reference: strain restarts at 0
    png, js = steps["snapshot"]["files"]
    assert os.path.getsize(png) > 10000 and os.path.exists(js)
    assert steps["bad"] == {"ok": False, "error": 'mark needs a text: strainwatch ctl mark "yield seen"'}


def test_sighup_applies_display_changes_and_refuses_the_rest(controlled_run):
    out, _, _, text = controlled_run
    events = [e for f in run_files(out) for e in RunLog(f).messages[EVENTS_TOPIC]]
    reload = [e["text"] for e in events if e["kind"] == "config"]
    assert reload and "applied display" in reload[0] and "refused tracking" in reload[0]
    assert "config reloaded" in text


def test_ctl_without_a_daemon_says_so(tmp_path):
    r = strainwatch("ctl", "status", "--socket", str(tmp_path / "none.sock"))
    assert r.returncode == 2 and "no strainwatch daemon is running" in r.stderr
