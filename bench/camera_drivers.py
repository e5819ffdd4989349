"""Benchmark of the camera drivers and the set-up check: latency and overhead, each beside its target.

Run: ``python bench/camera_drivers.py`` (about 30 s). Figures are medians of several repeats.

- hot folder: from the rename of a finished file into the folder to the frame in hand
  (target: settle + one poll + 50 ms, i.e. <= 0.30 s at the defaults);
- gphoto2 virtual camera: trigger to downloaded frame (no real DSLR here: the virtual camera has
  no shutter or USB transfer; a real one takes 0.5-3 s, so the target is for the driver's own
  overhead: < 50 ms);
- V4L2 driver overhead per 1920x1080 colour frame (grab thread, hand-over, grey conversion),
  measured with a stand-in capture that returns frames instantly (target: < 10 ms, a third of the
  33 ms a 30 fps camera allows);
- trigger policy decision per observation (target: < 20 us: a 1 kHz load stream costs < 2 %);
- ``strainwatch check`` of configs/demo.yaml, 5 frames + 20 loads (target: < 15 s).
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parents[1]


def row(name: str, value: str, target: str) -> None:
    print(f"{name:58s} {value:>14s}   target {target}")


def hot_folder(repeats: int = 15) -> float:
    from drivers.folder_camera import HotFolderCamera

    img = (np.random.default_rng(0).random((480, 640)) * 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img)
    lat = []
    with tempfile.TemporaryDirectory() as d, HotFolderCamera(d, settle_s=0.2, poll_s=0.05) as cam:
        for i in range(repeats):
            part = Path(d) / f".shot_{i}.jpg.part"
            part.write_bytes(buf.tobytes())
            t0 = time.monotonic()
            os.rename(part, Path(d) / f"shot_{i:03d}.jpg")
            frame = cam.read(timeout=5.0)
            assert frame is not None
            lat.append(time.monotonic() - t0)
    return statistics.median(lat)


def gphoto2_virtual(repeats: int = 15) -> float | None:
    if "VCAMERADIR" not in os.environ:
        folder = tempfile.mkdtemp(prefix="bench-vcamera-")
        cv2.imwrite(os.path.join(folder, "a.jpg"), (np.random.default_rng(1).random((480, 640)) * 255).astype(np.uint8))
        os.environ["VCAMERADIR"] = folder
    try:
        from drivers.gphoto2_camera import GPhoto2Camera
        import gphoto2  # noqa: F401
    except ImportError:
        return None
    lat = []
    with GPhoto2Camera() as cam:
        for _ in range(repeats):
            t = cam.trigger()
            frame = cam.read(timeout=5.0)
            lat.append(time.monotonic() - t if frame is not None else float("nan"))
    return statistics.median(lat)


class _InstantCapture:
    """Frames as fast as asked, with buffer stamps: the driver's own cost only."""

    def __init__(self, path):
        self.image = (np.random.default_rng(2).random((1080, 1920, 3)) * 255).astype(np.uint8)
        self.t = time.monotonic()

    def isOpened(self):
        return True

    def set(self, prop, value):
        return True

    def get(self, prop):
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.t * 1000.0
        return 30.0 if prop == cv2.CAP_PROP_FPS else 0.0

    def read(self):
        self.t = time.monotonic()
        return True, self.image

    def release(self):
        pass


def v4l2_overhead(frames: int = 120) -> float:
    from drivers.v4l2_camera import V4L2Camera

    with tempfile.TemporaryDirectory() as d:
        node = Path(d) / "video0"
        node.touch()
        per = []
        for _ in range(3):
            with V4L2Camera(str(node), capture_factory=_InstantCapture, by_id_dir=d) as cam:
                cam.read(timeout=2.0)
                t0 = time.perf_counter()
                for _ in range(frames):
                    cam.read(timeout=2.0)
                per.append((time.perf_counter() - t0) / frames)
    return statistics.median(per)


def trigger_decision(n: int = 100_000) -> float:
    from drivers.triggers import EveryLoadStep, Observation

    obs = [Observation(i * 1e-3, load_n=i * 0.05) for i in range(n)]
    runs = []
    for _ in range(3):
        p = EveryLoadStep(100.0)
        t0 = time.perf_counter()
        for o in obs:
            p.update(o)
        runs.append((time.perf_counter() - t0) / n)
    return statistics.median(runs)


def check_demo(repeats: int = 3) -> float:
    runs = []
    for _ in range(repeats):
        t0 = time.monotonic()
        subprocess.run([sys.executable, "-m", "daemon.cli", "check", "-c", str(HERE / "configs" / "demo.yaml")],
                       check=False, capture_output=True)
        runs.append(time.monotonic() - t0)
    return statistics.median(runs)


def main() -> None:
    row("hot folder: rename -> frame (median of 15)", f"{1e3 * hot_folder():.0f} ms", "<= 300 ms")
    g = gphoto2_virtual()
    row("gphoto2 virtual camera: trigger -> frame (median of 15)",
        "not installed" if g is None else f"{1e3 * g:.1f} ms", "< 50 ms driver overhead")
    row("V4L2 driver overhead per 1920x1080 colour frame", f"{1e3 * v4l2_overhead():.2f} ms", "< 10 ms")
    row("trigger policy decision per observation", f"{1e6 * trigger_decision():.2f} us", "< 20 us")
    row("strainwatch check configs/demo.yaml (median of 3)", f"{check_demo():.1f} s", "< 15 s")


if __name__ == "__main__":
    main()
