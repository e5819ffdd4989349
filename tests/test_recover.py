"""Logs that survive anything: files cut at many offsets, kill -9 mid-write, a full disk."""
from __future__ import annotations

import json
import os
import random
import resource
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from daemon.log_images import ImageSchema, LoggedImage
from daemon.mcap_log import LOAD_TOPIC, McapRecorder, read_messages
from daemon.recover import RecoverError, recover
from daemon.workers import SyncPolicy
from rundata import close_pipes, RunLog, demo_config, printed_count, strainwatch


def _write_log(path, n_loads=400, sync_every=50):
    rec = McapRecorder(path, chunk_size=1 << 20, image_schema=ImageSchema.COMPRESSED)
    t0 = time.monotonic()
    for k in range(n_loads):
        rec.write_json(LOAD_TOPIC, t0 + k * 0.01, {"host_time": t0 + k * 0.01, "load_n": float(k),
                                                    "raw": "x" * 40})
        if k % 20 == 0:
            rec.write_image(t0 + k * 0.01, LoggedImage.compressed(os.urandom(3000), "png"))
        if (k + 1) % sync_every == 0:
            rec.sync()
    rec.close()


def test_a_file_cut_at_any_offset_recovers_to_a_readable_prefix(tmp_path):
    full = tmp_path / "full.mcap"
    _write_log(full)
    original = [(t, m) for topic, t, m in read_messages(full, [LOAD_TOPIC])]
    data = full.read_bytes()
    rng = random.Random(7)
    offsets = sorted({rng.randrange(8, len(data)) for _ in range(60)} | {len(data) - 1, 9})
    recovered_counts = []
    for off in offsets:
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(data[:off])
        report = recover(cut, tmp_path / "fixed.mcap")
        with open(tmp_path / "fixed.mcap", "rb") as f:
            assert make_reader(f).get_summary() is not None  # a normal, indexed file
        got = [(t, m) for topic, t, m in read_messages(tmp_path / "fixed.mcap", [LOAD_TOPIC])]
        assert got == original[:len(got)]  # exactly the first messages, nothing invented
        assert report.messages.get(LOAD_TOPIC, 0) == len(got)
        recovered_counts.append(len(got))
    assert recovered_counts == sorted(recovered_counts)
    assert recovered_counts[-1] >= 350  # only the unsynced tail can be lost
    whole = recover(full, tmp_path / "whole.mcap")
    assert whole.stopped_at == "complete file" and whole.messages[LOAD_TOPIC] == 400


def test_recover_refuses_what_is_not_mcap(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap at all")
    with pytest.raises(RecoverError, match="not an MCAP file"):
        recover(bad)
    with pytest.raises(RecoverError, match="does not exist"):
        recover(tmp_path / "missing.mcap")
    r = strainwatch("recover", str(bad))
    assert r.returncode == 2 and "not an MCAP file" in r.stderr and "Traceback" not in r.stderr


_WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from daemon.log_images import LoggedImage
    from daemon.mcap_log import LOAD_TOPIC, IMAGE_TOPIC, McapRecorder
    rec = McapRecorder(sys.argv[1])
    print(rec.clock_offset_s, flush=True)
    last_sync = time.monotonic()
    while True:   # like the daemon's recorder: 200 load samples and 10 frames a second, sync each 1 s
        t = time.monotonic()
        rec.write_json(LOAD_TOPIC, t, {"host_time": t, "load_n": 1.0, "raw": "t=1 F=1N"})
        if int(t * 200) % 20 == 0:
            rec.write_image(t, LoggedImage.from_pixels(np.zeros((40, 50), np.uint8)))
        if t - last_sync >= 1.0:
            rec.sync()
            last_sync = t
        time.sleep(0.005)
""")


def test_kill_9_at_random_moments_loses_at_most_the_last_flush_interval(tmp_path):
    rng = random.Random(2026)
    trials = []
    for k in range(20):
        path = tmp_path / f"k{k}.mcap"
        p = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE,
                             text=True)
        trials.append((p, path, rng.uniform(0.3, 3.0)))
    offsets, started = {}, {}
    for p, path, _ in trials:
        offsets[path] = float(p.stdout.readline())
        started[path] = time.monotonic()
    start = time.monotonic()
    killed_at = {}
    for p, path, delay in sorted(trials, key=lambda x: x[2]):
        time.sleep(max(0.0, start + delay - time.monotonic()))
        killed_at[path] = time.monotonic()
        p.send_signal(signal.SIGKILL)
        p.wait()
        close_pipes(p)
    losses = []
    for p, path, delay in trials:
        with open(path, "rb") as f:  # the seeking reader refuses a file without summary
            with pytest.raises(Exception):
                list(make_reader(f).iter_messages())
        report = recover(path, tmp_path / "fixed.mcap")
        if report.total_messages:
            last_s = report.last_log_time_ns / 1e9 - offsets[path]
        else:  # killed before the first sync: only that first second is lost
            last_s = started[path]
        lost_s = killed_at[path] - last_s
        losses.append(lost_s)
        # the last fsynced chunk is at most 1 s (+ one writer step and scheduling) before the kill
        assert lost_s <= 1.3, (path.name, delay, lost_s, report.stopped_at)
    print(f"kill -9 x{len(losses)}: log time lost median {np.median(losses):.3f} s, "
          f"max {max(losses):.3f} s (flush interval 1 s)")


def test_disk_full_stops_recording_cleanly_and_keeps_the_file_valid(tmp_path):
    cfg = demo_config(tmp_path, grid=False)
    limit = 6 * 1024 * 1024  # the MCAP fills this after about ten frames

    def small_disk():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "daemon.cli", "run", "-c", str(cfg), "--headless",
                        "--frames", "40", "--out", str(out)], capture_output=True, text=True,
                       timeout=240, preexec_fn=small_disk)
    text = r.stdout + r.stderr
    assert r.returncode == 1, text
    assert "RECORDING STOPPED: OSError" in text and "File too large" in text
    assert "stopped: 40 frames captured" in text  # the run (and live view) went on to the end
    assert "RECORDING FAILED" in text
    assert "Traceback" not in text and "valid and indexed" in text
    frames = [m for topic, _, m in read_messages(out / "run.mcap", ["/camera/image"])]
    assert 5 <= len(frames) < 40  # everything up to the last whole chunk
    assert (out / "run.mcap").stat().st_size <= limit
    # an indexed reader opens the sealed file as it is (its summary, statistics and chunk
    # indexes), without `recover`; what they count is what the file holds
    log = RunLog(out / "run.mcap")  # (mcap's seeking reader: get_summary, indexed messages)
    for topic in ("/camera/image", LOAD_TOPIC, "/events"):
        assert log.counts[topic] == len(log.messages[topic]), topic
    with open(out / "run.mcap", "rb") as f:
        indexed = sum(1 for _ in make_reader(f).iter_messages(topics=["/camera/image"]))
    assert indexed == len(frames) == log.counts["/camera/image"]
    # the counts the daemon gives are those of the file
    assert printed_count(text, "captured, ") == len(frames)  # "N recorded"
    loads = text.split("load samples: ", 1)[1].splitlines()[0]
    recorded = int(loads.split("(")[1].split()[0]) if "(" in loads else int(loads.split()[0])
    assert recorded == log.counts[LOAD_TOPIC]


def test_kill_9_of_the_daemon_itself_recovers_all_but_the_last_second(tmp_path):
    cfg = demo_config(tmp_path, grid=False)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "daemon.cli", "run", "-c", str(cfg), "--headless",
                             "--out", str(out), "--socket", str(tmp_path / "c.sock")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # the first status line: frames are being recorded
            if "recorded" in proc.stdout.readline():
                break
        time.sleep(random.Random(9).uniform(1.0, 3.0))
        killed_at = time.monotonic()
        proc.kill()
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
        close_pipes(proc)
    report = recover(out / "run.mcap", tmp_path / "fixed.mcap")
    assert report.stopped_at != "complete file"  # it really was cut off
    with open(tmp_path / "fixed.mcap", "rb") as f:
        reader = make_reader(f)
        offset = float({m.name: m.metadata for m in reader.iter_metadata()}
                       ["strainwatch.clock"]["monotonic_to_unix_offset_s"])
    frames = [t for topic, t, _ in read_messages(tmp_path / "fixed.mcap", ["/camera/image"])]
    assert len(frames) >= 5
    lost_s = killed_at - (frames[-1] / 1e9 - offset)
    print(f"kill -9 of the daemon: {lost_s:.3f} s of frames lost (target <= 1 s)")
    # flushed to the OS once its oldest data is 0.5 s old: ~0.5 s lost; the bound leaves room
    # for a machine so busy that the capture itself falls behind (then nothing newer was taken)
    assert lost_s <= 1.5, lost_s


def test_the_sync_is_sized_to_the_data_not_a_timer_behind_a_queue():
    """The recorder's loop under SyncPolicy, on a simulated clock: items stamped at capture
    reach the writer after a queue delay that grows to 0.8 s (a busy machine); whatever the
    delay, nothing written stays unflushed for longer than max_age_s after its own stamp, and
    a burst of items is one flush, not one each."""
    policy = SyncPolicy(max_age_s=0.5, min_interval_s=0.1, fsync_every_s=1.0)
    rng = np.random.default_rng(5)
    pending: list[float] = []      # stamps written since the last flush
    seen = {"worst": 0.0, "flushes": 0, "fsyncs": 0}

    def sync_if_due(now: float) -> None:
        if policy.flush_due(now) or policy.fsync_due(now):
            fsync = policy.fsync_due(now)
            seen["worst"] = max([seen["worst"]] + [now - s for s in pending])
            pending.clear()
            policy.synced(now, fsync=fsync)
            seen["flushes"] += 1
            seen["fsyncs"] += fsync

    now = 0.0
    for k in range(4000):          # 200 items/s for 20 s
        stamp = k * 0.005
        arrival = stamp + min(0.8, 0.0002 * k) * rng.random()  # the queue, ever longer behind
        while now + policy.wait_s(now) < arrival:  # wait for the item, or until a sync is due
            now += policy.wait_s(now)
            sync_if_due(now)
        now = max(now, arrival)
        policy.written(stamp, now)
        pending.append(stamp)
        sync_if_due(now)
    worst, flushes, fsyncs = seen["worst"], seen["flushes"], seen["fsyncs"]
    # an item that arrived already older than max_age_s is flushed as it is written (or
    # min_interval_s after the last flush): its own delay, not a timer's second on top of it
    assert 0.5 < worst <= 0.8 + 0.1 + 1e-9, worst
    assert 20 <= flushes <= 20 / 0.1 + 1 and 19 <= fsyncs <= 21  # not one per item
    with pytest.raises(ValueError, match="min_interval_s <= max_age_s"):
        SyncPolicy(max_age_s=2.0, fsync_every_s=1.0)


def test_unflushed_data_is_never_older_than_max_age_while_the_queue_keeps_up():
    policy = SyncPolicy(max_age_s=0.5, min_interval_s=0.1, fsync_every_s=1.0)
    now, oldest_unflushed, worst = 0.0, None, 0.0
    for k in range(2000):  # 100 items/s, each written 0-50 ms after its stamp
        stamp = k * 0.01
        arrival = stamp + 0.05 * ((k * 7919) % 11) / 10
        while now + policy.wait_s(now) < arrival:
            now += policy.wait_s(now)
            if policy.flush_due(now) or policy.fsync_due(now):
                worst = max(worst, now - oldest_unflushed) if oldest_unflushed is not None else worst
                oldest_unflushed = None
                policy.synced(now, fsync=policy.fsync_due(now))
        now = max(now, arrival)
        policy.written(stamp, now)
        oldest_unflushed = stamp if oldest_unflushed is None else oldest_unflushed
    assert 0.4 < worst <= 0.5 + 0.06, worst  # max_age_s, plus one wake-up step at most
