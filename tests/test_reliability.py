"""A daemon you can trust for hours: unplugged devices, a slow analysis, an accelerated soak."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from daemon.mcap_log import EVENTS_TOPIC, IMAGE_TOPIC, LOAD_TOPIC, RESULTS_TOPIC, STATUS_TOPIC
from rundata import close_pipes, RunLog, demo_config, printed_count, strainwatch


def _proc_stats(pid: int) -> dict[str, int]:
    status = Path(f"/proc/{pid}/status").read_text()
    rss = int(next(l for l in status.splitlines() if l.startswith("VmRSS:")).split()[1])
    return {"rss_kb": rss, "threads": len(os.listdir(f"/proc/{pid}/task")),
            "fds": len(os.listdir(f"/proc/{pid}/fd"))}


def _run_sampled(args: list[str], every_s: float = 0.5, timeout: float = 300):
    """Run the CLI, sampling its RSS, threads and open files while it runs."""
    proc = subprocess.Popen([sys.executable, "-m", "daemon.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    samples: list[tuple[float, dict]] = []
    out: list[str] = []
    reader = threading.Thread(target=lambda: out.extend(proc.stdout), daemon=True)
    reader.start()
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < timeout:
        try:
            samples.append((time.monotonic() - t0, _proc_stats(proc.pid)))
        except (FileNotFoundError, ProcessLookupError, StopIteration):
            pass
        time.sleep(every_s)
    if proc.poll() is None:
        proc.kill()
    proc.wait()
    reader.join(timeout=5)
    close_pipes(proc)
    return proc.returncode, "".join(out), samples


def test_camera_and_serial_unplugged_mid_run_reconnect_with_data_on_both_sides(tmp_path):
    # on the wall clock: the cable is pulled at a wall time, and the camera must keep its frame
    # rate while the analysis loads its kernels (lock-step would hold the camera for it)
    cfg = demo_config(tmp_path, camera="sim://tensile?fps=10&mode=fast&noise=2&unplug_at=5&unplug_for=2",
                      grid=False, pacing="wall", load={"unplug_after_s": 3.0})
    out = tmp_path / "out"
    r = strainwatch("run", "-c", str(cfg), "--headless", "--frames", "90", "--out", str(out),
                    "--socket", str(tmp_path / "c.sock"))
    text = r.stdout + r.stderr
    assert r.returncode == 0, text
    log = RunLog(out / "run.mcap")
    events = log.messages[EVENTS_TOPIC]
    kinds = [(e["kind"], e["source"]) for e in events]
    assert ("fault", "camera") in kinds and ("reconnected", "camera") in kinds
    assert ("fault", "load") in kinds and ("reconnected", "load") in kinds
    # frames on both sides of the camera gap, the gap itself about the 2 s unplug
    t = np.array(log.log_times[IMAGE_TOPIC]) / 1e9
    gaps = np.diff(t)
    assert 1.5 < gaps.max() < 6.0, gaps.max()
    k = int(np.argmax(gaps))
    assert k >= 5 and len(t) - k >= 10
    # loads on both sides of the serial gap; the re-plugged port streams again
    h = np.array([s["host_time"] for s in log.messages[LOAD_TOPIC]])
    load_gap = np.diff(h).max()
    j = int(np.argmax(np.diff(h)))
    assert j > 50 and len(h) - j > 50
    # The gap is the reconnect and no more: the load flowed until the fault and again right after
    # the port reopened (the re-plug is a new simulator process, whose start-up takes seconds on
    # a busy machine: that is inside fault -> reconnected, and the reconnect says how long).
    fault_t = next(e["host_time"] for e in events if (e["kind"], e["source"]) == ("fault", "load"))
    back_t = next(e["host_time"] for e in events
                  if (e["kind"], e["source"]) == ("reconnected", "load"))
    assert h[j] <= fault_t + 0.5 and h[j + 1] >= fault_t, (h[j], fault_t)
    assert back_t - 0.5 <= h[j + 1] <= back_t + 2.0, (h[j + 1], back_t)
    assert 0.1 < load_gap <= back_t - fault_t + 2.5, (load_gap, back_t - fault_t)
    # the extensometer kept measuring after the camera came back
    after = [r for r, lt in zip(log.messages[RESULTS_TOPIC], log.log_times[RESULTS_TOPIC])
             if lt / 1e9 >= t[k + 1]]
    assert len(after) >= 5 and all(r["extensometer"]["strain"] is not None for r in after)
    # back within a second of the camera being plugged in again (unplugged for 2 s)
    gap = float(next(e["text"] for e in events if e["kind"] == "reconnected"
                     and e["source"] == "camera").split("gap of ")[1].split()[0])
    assert gap < 2.0 + 1.2, gap
    assert "reconnected after a gap of" in text


def test_an_analysis_slower_than_the_camera_skips_frames_but_logs_every_one(tmp_path):
    # A dense grid of large subsets: far more than 10 frames/s of work on two cores.
    cfg = demo_config(tmp_path, tracking={"grid": {"roi": [260, 330, 940, 470], "step": 8,
                                                   "subset_size": 41}}, pacing="wall")
    out = tmp_path / "out"
    code, text, samples = _run_sampled(["run", "-c", str(cfg), "--headless", "--frames", "80",
                                        "--out", str(out), "--socket", str(tmp_path / "c.sock")])
    assert code == 0, text
    log = RunLog(out / "run.mcap")
    assert log.counts[IMAGE_TOPIC] == 80 == printed_count(text, "frames: ")  # none missing
    skipped = int(text.split("analysed (")[1].split()[0])
    assert skipped > 0 and log.counts[RESULTS_TOPIC] + skipped == 80
    # The recorder may fall behind on a starved machine (292 items deep beside 6 CPU hogs, 0-4
    # on a quiet one): what matters is that every frame reached the log (above) and that
    # nothing piles up in memory behind the slow analysis.
    assert log.messages[STATUS_TOPIC], "no status was logged"
    rss = [s["rss_kb"] for _, s in samples]
    assert max(rss) < 2_500_000  # kB


def test_accelerated_soak_has_flat_memory_and_no_leaks(tmp_path):
    # Two hours of test time in about 40 s of wall time (speed 180), JPEG frames to spare the disk.
    cfg = demo_config(tmp_path, speed=180.0, simulation={"model": {"duration_s": 7200.0}},
                      recording={"image_format": "jpeg", "jpeg_quality": 80}, pacing="wall")
    out = tmp_path / "out"
    code, text, samples = _run_sampled(["run", "-c", str(cfg), "--headless", "--out", str(out),
                                        "--socket", str(tmp_path / "c.sock")], every_s=1.0)
    assert code == 0, text
    assert "stopped: end of the recorded or simulated test" in text
    # warm once every thread is up (the viewer's stream starts after the kernels are loaded and
    # the reference is taken: seconds later on a busy machine), and 5 s more
    most = max(s["threads"] for _, s in samples)
    up = next(t for t, s in samples if s["threads"] == most)
    warm = [s for t, s in samples if t > max(up + 5.0, 12.0)]
    assert len(warm) >= 15, samples
    rss = np.array([s["rss_kb"] for s in warm], dtype=float)
    growth = (rss[-3:].mean() - rss[:3].mean()) / rss[:3].mean()
    print(f"soak: RSS {rss[0] / 1e3:.0f} -> {rss[-1] / 1e3:.0f} MB ({100 * growth:+.2f} %), "
          f"threads {warm[0]['threads']} -> {warm[-1]['threads']}, fds {warm[0]['fds']} -> {warm[-1]['fds']}")
    assert growth < 0.05
    assert warm[-1]["threads"] <= warm[0]["threads"]
    assert warm[-1]["fds"] <= warm[0]["fds"]
    log = RunLog(out / "run.mcap")
    queues = [s["queue_record"] for s in log.messages[STATUS_TOPIC]]
    assert max(queues[len(queues) // 2:]) < 500  # no growing queue
