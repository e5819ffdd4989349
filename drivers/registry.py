"""Open a device from its URL, as pyserial's ``serial_for_url`` does for ports.

Cameras
    ``sim://tensile?fps=10&mode=fast&noise=2&width=1280&height=800`` the simulated rig's camera
        (fault knobs: ``drop_rate``, ``jitter`` s, ``unplug_at`` / ``unplug_for`` s)
    ``file:///path/to/folder_or_video?pace=recorded&fps=2&loop=0``  a recorded test
Load sources
    ``sim://utm``                      the simulated UTM, over a real pseudo-terminal
    ``/dev/ttyUSB0``, ``socket://host:port``, ``loop://``, any pyserial URL   a serial device
"""
from __future__ import annotations

from urllib.parse import parse_qsl, unquote, urlsplit

from drivers.base import Camera, DeviceConfigError, LoadSource

CAMERA_SCHEMES = ("sim", "file")


def _query(url: str, allowed: dict[str, type]) -> dict:
    parts = urlsplit(url)
    out = {}
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key not in allowed:
            raise DeviceConfigError(
                f"{url}: unknown option {key!r}; allowed: {', '.join(sorted(allowed))}")
        kind = allowed[key]
        try:
            out[key] = (value.lower() in ("1", "true", "yes")) if kind is bool else kind(value)
        except ValueError:
            raise DeviceConfigError(f"{url}: option {key}={value!r} must be a {kind.__name__}") from None
    return out


def camera_model_overrides(url: str) -> dict:
    """Fields of the simulated test model that a sim:// camera URL sets (image size)."""
    if not url.startswith("sim://"):
        return {}
    q = _query(url, _SIM_CAMERA_OPTIONS)
    return {k2: q[k] for k, k2 in (("width", "image_width"), ("height", "image_height")) if k in q}


_SIM_CAMERA_OPTIONS = {"fps": float, "mode": str, "noise": float, "seed": int, "width": int,
                       "height": int, "drop_rate": float, "jitter": float, "unplug_at": float,
                       "unplug_for": float}


def open_camera(url: str, *, rig=None) -> Camera:
    """A camera for ``url`` (not yet opened). ``rig`` is the SimulatedRig for sim:// URLs."""
    parts = urlsplit(url)
    if parts.scheme == "sim":
        if parts.netloc != "tensile":
            raise DeviceConfigError(f"{url}: the simulated camera is sim://tensile")
        if rig is None:
            raise DeviceConfigError(f"{url}: a sim:// camera needs the simulated rig (simulation: section)")
        from drivers.simulated.camera import SimulatedCamera

        q = _query(url, _SIM_CAMERA_OPTIONS)
        camera = SimulatedCamera(rig.model, rig.clock, fps=q.get("fps", 10.0),
                                 mode=q.get("mode", "fast"), noise_sigma=q.get("noise", 2.0),
                                 seed=q.get("seed", rig.model.seed),
                                 drop_rate=q.get("drop_rate", 0.0), jitter_s=q.get("jitter", 0.0))
        if "unplug_at" in q:  # fault knob: the cable pulled, and plugged back after unplug_for s
            from drivers.simulated.faults import UnpluggedCamera

            camera = UnpluggedCamera(camera, unplug_at_s=q["unplug_at"],
                                     unplug_for_s=q.get("unplug_for", 2.0))
        return camera
    if parts.scheme == "file":
        from drivers.file_camera import FileCamera

        q = _query(url, {"pace": str, "fps": float, "loop": bool})
        path = unquote(parts.netloc + parts.path) if parts.netloc not in ("", "localhost") else unquote(parts.path)
        return FileCamera(path, pace=q.get("pace", "fast"), fps=q.get("fps"), loop=q.get("loop", False))
    raise DeviceConfigError(
        f"camera URL {url!r}: unknown scheme {parts.scheme!r}; use one of "
        "sim://tensile, file:///path/to/images (more backends: v4l2://, gphoto2://, folder:// to come)")


def open_load_source(url: str, *, baudrate: int = 115200, profile: str = "strainwatch-sim",
                     rig=None, rate_hz: float = 50.0, garbage_rate: float = 0.0,
                     unplug_after_s: float | None = None) -> LoadSource:
    """A load source for ``url`` (not yet opened)."""
    if url.startswith("sim://"):
        if url.rstrip("/") != "sim://utm":
            raise DeviceConfigError(f"{url}: the simulated load source is sim://utm")
        if rig is None:
            raise DeviceConfigError(f"{url}: sim://utm needs the simulated rig (simulation: section)")
        from drivers.simulated.utm import SimulatedUTM

        return SimulatedUTM(rig.model, rig.clock, rate_hz=rate_hz, baudrate=baudrate,
                            garbage_rate=garbage_rate, seed=rig.model.seed, wait_ready=True,
                            unplug_after_s=unplug_after_s)
    from drivers.serial_load import SerialLoadSource

    return SerialLoadSource(url, baudrate=baudrate, profile=profile)
