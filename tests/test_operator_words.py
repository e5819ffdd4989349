"""What the operator reads: `status` in words, the tare guard's judgement of a test under way, the
compiled-kernel cache in the user's cache folder, and `ctl --help`."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from daemon.status_text import status_panel, status_rows, status_text
from daemon.tare_guard import MOVING_STRAIN_RATE_PER_S, StrainHistory, loading_under_way
from rundata import strainwatch

STATUS = {"host_time": 5.0, "uptime_s": 83.25, "frames_captured": 206, "frames_recorded": 205,
          "frames_analysed": 72, "frames_skipped_by_analysis": 132,
          "dropped": {"view_images_late": 17, "view": 0}, "frame_rate_hz": 10.0,
          "load_samples": 3222, "load_rate_hz": 50.0, "load_n": 3643.04, "tare_n": 12.5,
          "strain": 0.0030179, "clock_fit": {"a": 1.0000123, "b": 3.0, "samples": 1500, "span_s": 29.98}, "queue_record": 4,
          "queue_view": 3, "disk_free_mb": 123456.0, "recording": True,
          "segment": "/data/run-7/run-0001.mcap", "restarts": 2, "last_error": "load: port gone"}


def test_status_in_words_with_units():
    rows = dict(status_rows(STATUS))
    assert rows["running for"] == "83.2 s"
    assert rows["recording"] == "yes, into /data/run-7/run-0001.mcap"
    assert rows["disk"] == "123.5 GB free"
    assert rows["frames"] == ("206 captured (10.0 /s), 205 recorded, 72 analysed "
                              "(132 skipped by the analysis)")
    assert rows["load"] == "3630.5 N (tare 12.5 N), 3222 samples (50.0 /s)"  # net of the tare
    assert rows["strain"] == "0.3018 %"
    assert rows["queues"] == "record 4, view 3 items waiting"
    assert rows["load clock"] == ("the device's own, mapped onto the host's "
                                  "(rate 1.000012 over 30.0 s of samples)")
    assert rows["restarts"] == "2 device reconnection(s)"
    assert rows["dropped"] == "17 frames shown without their image (late)"  # zero counts left out
    assert rows["last error"] == "load: port gone"
    text = status_text(STATUS)
    assert text.splitlines()[0] == "running for: 83.2 s" and "{" not in text
    # the live view's panel names the segment by its file only
    assert "recording:   yes, into run-0001.mcap" in status_panel(STATUS)


def test_status_of_an_idle_or_damaged_daemon_still_reads():
    rows = dict(status_rows({"recording": False, "load_n": None, "disk_free_mb": 512.0}))
    assert rows["recording"].startswith("NO") and rows["load"].startswith("no sample yet")
    assert rows["disk"] == "512 MB free" and rows["strain"] == "none yet"
    assert rows["last error"] == "none" and rows["dropped"] == "none"
    garbled = dict(status_rows({"frames_captured": "many", "strain": [1], "clock_fit": 3,
                                "dropped": [1, 2], "frames_lost": {"total": 3, "timeout": 3}}))
    assert garbled["frames"].startswith("? captured") and garbled["strain"] == "none yet"
    assert garbled["dropped"] == "?" and garbled["LOST"].startswith("3 frames exposed")


def _history(rate_per_s: float, *, fps: float, noise: float, seconds: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    h = StrainHistory()
    for t in np.arange(0.0, seconds, 1.0 / fps):
        h.add(100.0 + t, 1e-3 + rate_per_s * t + rng.normal(0.0, noise))
    return h


def test_strain_rate_tells_a_resting_specimen_from_a_test():
    # at rest with 5e-5 of strain noise (a noisy webcam) at 10 frames/s: the rate's noise is
    # ~5e-6 /s, a quarter of the limit
    rest = [_history(0.0, fps=10, noise=5e-5, seconds=5, seed=s).rate_per_s() for s in range(20)]
    assert max(abs(r) for r in rest) < 0.75 * MOVING_STRAIN_RATE_PER_S
    # ISO 6892-1 method A's slowest rate, 0.00007 /s, even with the analysis at 1 frame/s
    slow = _history(7e-5, fps=1, noise=1e-5, seconds=12).rate_per_s()
    assert slow == pytest.approx(7e-5, rel=0.3)
    assert _history(7e-5, fps=10, noise=0.0, seconds=3).rate_per_s() == pytest.approx(7e-5)
    assert StrainHistory().rate_per_s() is None  # nothing yet: no judgement


def test_tare_is_refused_with_the_reasons_while_loaded_or_straining():
    assert loading_under_way(120.0, capacity_n=50_000.0, strain_rate_per_s=1e-7) is None
    loaded = loading_under_way(620.0, capacity_n=50_000.0, strain_rate_per_s=None)
    assert loaded.reasons == ("the load is 620.0 N, over 1 % of the load cell's 50000 N",)
    both = loading_under_way(-900.0, capacity_n=50_000.0, strain_rate_per_s=7e-5)
    assert both.reasons[1] == "the strain is changing at +0.0070 %/s"
    assert both.refusal().startswith("a test seems to be under way: the load is -900.0 N")
    assert both.refusal().endswith("or give --force to tare anyway")
    # without a capacity only the strain tells
    assert loading_under_way(5000.0, capacity_n=None, strain_rate_per_s=0.0) is None


def _python(code: str, env: dict, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=300, env=env, cwd=cwd)


def test_compiled_kernels_go_to_the_users_cache_folder(tmp_path):
    """A numba kernel with cache=True, compiled in a process that imported strainwatch, is cached
    under $XDG_CACHE_HOME/strainwatch/numba, not beside its source."""
    src = tmp_path / "src"
    src.mkdir()
    (src / "tiny_kernel.py").write_text("import numba\n\n@numba.njit(cache=True)\n"
                                        "def twice(x):\n    return 2 * x\n")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    env["PYTHONPATH"] = os.pathsep.join([str(src), *sys.path])
    r = _python("""
        import daemon, numba, tiny_kernel
        from daemon.kernel_cache import preparing_text
        print(numba.config.CACHE_DIR)
        print(tiny_kernel.twice(21))
        print(preparing_text())
        """, env)
    assert r.returncode == 0, r.stderr
    cache_dir, answer, told = r.stdout.splitlines()
    assert cache_dir == str(tmp_path / "cache" / "strainwatch" / "numba") and answer == "42"
    assert list((tmp_path / "cache" / "strainwatch" / "numba").rglob("tiny_kernel.twice-*.nbi"))
    assert not (src / "__pycache__").exists() or not list((src / "__pycache__").glob("*.nbi"))
    # an empty cache: the first run says it compiles, and how long that takes
    assert told.startswith("compiling the DIC kernels: the first run here takes about 20-60 s")
    # a NUMBA_CACHE_DIR the user chose is kept
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    r = _python("import daemon, numba; print(numba.config.CACHE_DIR)", env)
    assert r.stdout.strip() == str(tmp_path / "mine")


def test_the_kernels_compiled_for_this_session_are_found():
    from daemon.kernel_cache import kernel_cache_dir, kernels_compiled, preparing_text

    # conftest compiled them (dic_kernels_compiled) into the user's cache folder
    assert kernels_compiled() is True
    assert preparing_text().startswith(f"loading the DIC kernels cached in {kernel_cache_dir()}")


def test_ctl_help_says_what_each_command_does():
    r = strainwatch("ctl", "--help", timeout=60)
    assert r.returncode == 0
    for command, what in (("tare", "zero the load"), ("reference", "new reference image"),
                          ("mark", "put a mark with TEXT"), ("start", "start recording"),
                          ("stop", "stop recording"), ("snapshot", "save the last analysed"),
                          ("status", "rates, queues, disk space")):
        line = next(ln for ln in r.stdout.splitlines() if ln.strip().startswith(command + " "))
        assert what in line, line
    assert "--force" in r.stdout
    wrong = strainwatch("ctl", "stop", "--force", timeout=60)
    assert wrong.returncode == 2 and "--force is for tare only" in wrong.stderr
