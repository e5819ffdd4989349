"""The gphoto2 camera's capture path for real, against libgphoto2's virtual camera (bundled with
the python-gphoto2 wheel; tests/conftest.py points VCAMERADIR at a folder of speckle JPEGs)."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

gp = pytest.importorskip("gphoto2", reason="python-gphoto2 is not installed (pip install 'strainwatch[dslr]')")

from drivers.base import DeviceDisconnected  # noqa: E402
from drivers.gphoto2_camera import GPhoto2Camera, list_gphoto2_cameras  # noqa: E402
from drivers.registry import open_camera  # noqa: E402
from drivers.triggers import EveryInterval, EveryLoadStep, Observation  # noqa: E402


@pytest.fixture(scope="module")
def served(vcamera_dir):
    """The bytes of every JPEG the virtual camera may serve."""
    files = {p.name: p.read_bytes() for p in sorted(vcamera_dir.glob("*.jpg"))}
    if not files:
        pytest.skip(f"VCAMERADIR {vcamera_dir} holds no JPEGs for the virtual camera")
    return files


def test_the_virtual_camera_is_detected_and_its_listed_url_opens_it(served):
    from drivers.discovery import list_cameras

    found = list_gphoto2_cameras()
    assert found and all(port.startswith("usb:") for _, port in found)
    url = next(c.url for c in list_cameras(dev_dir="/nonexistent", probe=False) if c.kind == "gphoto2")
    cam = open_camera(url)  # e.g. gphoto2://usb:001,001?model=Nikon%20DSC%20D750
    assert (cam.port, cam.model) == (found[0][1], found[0][0])
    with cam:
        cam.trigger()
        assert cam.read(timeout=5.0).encoded in served.values()


def test_trigger_download_and_stamp_at_the_trigger(served):
    with GPhoto2Camera() as cam:
        fired = [cam.trigger() for _ in range(2)]
        frames = [cam.read(timeout=5.0) for _ in range(2)]
        assert cam.read(timeout=0.3) is None  # nothing was fired: nothing arrives
        desc = cam.describe()
    assert [f.host_time for f in frames] == fired
    assert [f.index for f in frames] == [0, 1]
    for f in frames:
        assert f.meta["time_source"] == "trigger"
        assert f.encoded in served.values(), "the downloaded file is one the camera holds, byte for byte"
        np.testing.assert_array_equal(f.image, cv2.imdecode(np.frombuffer(f.encoded, np.uint8), 0))
        assert f.meta["trigger_to_file_s"] >= 0 and f.meta["camera_file"].upper().endswith(".JPG")
    assert desc["model"] and desc["lost_shots"] == 0
    json.dumps(desc)


def test_a_time_policy_fires_from_read_on_schedule():
    cam = open_camera("gphoto2://?every_s=0.2")
    assert isinstance(cam.policy, EveryInterval)
    with cam:
        frames = [cam.read(timeout=3.0) for _ in range(3)]
    times = np.array([f.host_time for f in frames])
    # the schedule is kept from the first shot: shot k never before 0.2 k s (the 5 ms allow for
    # the moment between the decision and the trigger command, which stamps the frame)
    since_first = times - times[0]
    assert np.all(since_first >= np.arange(3) * 0.2 - 0.005), since_first
    assert cam.policy.fired == 3


def test_a_load_policy_fires_through_observe():
    with GPhoto2Camera(trigger=EveryLoadStep(100.0)) as cam:
        fired = [t for load in (0.0, 40.0, 99.0, 101.0, 150.0, 205.0)
                 if (t := cam.observe(Observation(load / 100.0, load_n=load))) is not None]
        frames = [cam.read(timeout=5.0) for _ in fired]
    assert len(fired) == 3  # at 0, 101 and 205 N
    assert [f.host_time for f in frames] == fired


def test_no_camera_at_a_port_is_a_disconnect_with_the_fix():
    with pytest.raises(DeviceDisconnected, match="strainwatch devices"):
        GPhoto2Camera(port="usb:999,999").open()
