"""Open a device from its URL, as pyserial's ``serial_for_url`` does for ports.

Cameras
    ``sim://tensile?fps=10&mode=fast&noise=2&width=1280&height=800`` the simulated rig's camera
        (fault knobs: ``drop_rate``, ``jitter`` s, ``unplug_at`` / ``unplug_for`` s)
    ``file:///path/to/folder_or_video?pace=recorded&fps=2&loop=0``  a recorded test
    ``v4l2:///dev/video0?width=1920&height=1080&fps=30&fourcc=MJPG&exposure=100&focus=0``  a V4L2
        camera (also ``wb_temperature``, ``lock_focus=0``, ``lock_white_balance=0``, ``queue``)
    ``gphoto2://`` or ``gphoto2://usb:001,005?model=...&every_s=30``  a USB-triggered DSLR
        (trigger ``every_s`` / ``every_n`` / ``every_microstrain`` / ``trigger=external``,
        ``min_interval``, ``keep=1``, ``download_timeout``)
    ``folder:///path?pattern=*.jpg&settle=0.2&existing=include``  a tethering hot folder
    both fired by a cable with ``trigger_port=/dev/ttyUSB0&trigger_mode=rts|dtr|command&pulse=0.1``
        (``trigger_command=SHOOT%0A``, ``trigger_baud``) under a trigger policy (``every_s=30``...)
Load sources
    ``sim://utm``                      the simulated UTM, over a real pseudo-terminal
    ``/dev/ttyUSB0``, ``socket://host:port``, ``loop://``, any pyserial URL   a serial device
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from urllib.parse import parse_qsl, unquote, urlsplit

from dic_core.frame_shaping import parse_region
from drivers.base import Camera, DeviceConfigError, LoadSource

CAMERA_SCHEMES = ("sim", "file", "v4l2", "gphoto2", "folder")
#: The simulated camera renders on a texture supersampled twice (about 64 bytes per pixel): at
#: most 4096 px a side and 4K UHD's area (3840 x 2160), about 600 MB.
SIM_MAX_SIDE = 4096
SIM_MAX_PIXELS = 4096 * 2304
_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


@dataclass(frozen=True)
class _Opt:
    """A URL option: its type, its range (``lo`` exclusive when ``above``), or its choices."""

    kind: type
    lo: float | None = None
    hi: float | None = None
    above: bool = False
    choices: tuple[str, ...] = ()

    def parse(self, url: str, key: str, value: str):
        if self.kind is bool:
            if value.lower() in _TRUE:
                return True
            if value.lower() in _FALSE:
                return False
            raise DeviceConfigError(f"{url}: option {key}={value!r} must be true or false (1 or 0)")
        try:
            v = self.kind(value)
        except ValueError:
            raise DeviceConfigError(f"{url}: option {key}={value!r} must be "
                                    f"{'an integer' if self.kind is int else 'a ' + self.kind.__name__}"
                                    ) from None
        if self.choices and v not in self.choices:
            raise DeviceConfigError(f"{url}: option {key}={value!r} must be one of "
                                    f"{', '.join(self.choices)}")
        if self.kind in (int, float):
            if not math.isfinite(v):
                raise DeviceConfigError(f"{url}: option {key}={value!r} must be a finite number")
            low_bad = self.lo is not None and (v <= self.lo if self.above else v < self.lo)
            if low_bad or (self.hi is not None and v > self.hi):
                lo = "" if self.lo is None else f"{'>' if self.above else '>='} {self.lo:g}"
                hi = "" if self.hi is None else f"<= {self.hi:g}"
                raise DeviceConfigError(f"{url}: option {key}={value} is out of range: it must be "
                                        + " and ".join(x for x in (lo, hi) if x))
        return v


def _f(lo=None, hi=None, *, above=False) -> _Opt:
    return _Opt(float, lo, hi, above)


def _i(lo=None, hi=None) -> _Opt:
    return _Opt(int, lo, hi)


_B = _Opt(bool)
_FPS = _f(0, 1000, above=True)


def _query(url: str, allowed: dict[str, _Opt]) -> dict:
    parts = urlsplit(url)
    out = {}
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key not in allowed:
            raise DeviceConfigError(
                f"{url}: unknown option {key!r}; allowed: {', '.join(sorted(allowed))}")
        if key in out:
            raise DeviceConfigError(f"{url}: option {key!r} is given twice; keep one")
        out[key] = allowed[key].parse(url, key, value)
    return out


def camera_model_overrides(url: str) -> dict:
    """Fields of the simulated test model that a sim:// camera URL sets (image size)."""
    if not url.startswith("sim://"):
        return {}
    q = _query(url, _SIM_CAMERA_OPTIONS)
    return {k2: q[k] for k, k2 in (("width", "image_width"), ("height", "image_height")) if k in q}


_SIM_CAMERA_OPTIONS = {"fps": _FPS, "mode": _Opt(str, choices=("fast", "exact")),
                       "noise": _f(0, 255), "seed": _i(0, 2**32 - 1),
                       "width": _i(16, SIM_MAX_SIDE), "height": _i(16, SIM_MAX_SIDE),
                       "drop_rate": _f(0, 0.99), "jitter": _f(0, 10), "unplug_at": _f(0),
                       "unplug_for": _f(0)}
_V4L2_OPTIONS = {"width": _i(1, 16384), "height": _i(1, 16384), "fps": _FPS,
                 "fourcc": _Opt(str), "exposure": _f(0, 1e7, above=True), "focus": _f(0, 1e5),
                 "wb_temperature": _f(1000, 20000), "lock_focus": _B,
                 "lock_white_balance": _B, "queue": _i(1, 64)}
_TRIGGER_OPTIONS = {"every_s": _f(0, 1e6, above=True), "every_n": _f(1, 1e9),
                    "every_microstrain": _f(0, 1e6, above=True), "trigger": _Opt(str),
                    "min_interval": _f(0, 1e6)}
_TRIGGER_OUTPUT_OPTIONS = {"trigger_port": _Opt(str),
                           "trigger_mode": _Opt(str, choices=("rts", "dtr", "command")),
                           "trigger_command": _Opt(str), "pulse": _f(0, 10, above=True),
                           "trigger_baud": _i(50, 4_000_000)}
_GPHOTO2_OPTIONS = {"model": _Opt(str), "port": _Opt(str), "keep": _B,
                    "download_timeout": _f(0, 3600, above=True),
                    **_TRIGGER_OPTIONS, **_TRIGGER_OUTPUT_OPTIONS}
_FOLDER_OPTIONS = {"pattern": _Opt(str), "settle": _f(0, 3600), "poll": _f(0, 60, above=True),
                   "existing": _Opt(str, choices=("include", "skip")),
                   **_TRIGGER_OPTIONS, **_TRIGGER_OUTPUT_OPTIONS}
#: a region of interest and binning, for the big frames of DSLRs and machine-vision cameras
_SHAPE_OPTIONS = {"roi": _Opt(str), "bin": _i(1, 16)}
_GPHOTO2_OPTIONS.update(_SHAPE_OPTIONS)
_FOLDER_OPTIONS.update(_SHAPE_OPTIONS)
_FILE_OPTIONS = {"pace": _Opt(str, choices=("fast", "recorded")), "fps": _FPS, "loop": _B,
                 **_SHAPE_OPTIONS}
_OPTIONS = {"sim": _SIM_CAMERA_OPTIONS, "file": _FILE_OPTIONS, "v4l2": _V4L2_OPTIONS,
            "gphoto2": _GPHOTO2_OPTIONS, "folder": _FOLDER_OPTIONS}


def check_camera_url(url: str) -> dict:
    """The options of a camera URL, checked (scheme, names, types, ranges) without opening it.

    Raises
    ------
    DeviceConfigError
        Naming the URL, the option and what it must be.
    """
    parts = urlsplit(url)
    if parts.scheme not in _OPTIONS:
        raise DeviceConfigError(
            f"camera URL {url!r}: unknown scheme {parts.scheme!r}; use one of sim://tensile, "
            "file:///path/to/images, v4l2:///dev/video0, gphoto2://, folder:///path/to/hot/folder")
    if parts.scheme == "sim" and parts.netloc != "tensile":
        raise DeviceConfigError(f"{url}: the simulated camera is sim://tensile")
    q = _query(url, _OPTIONS[parts.scheme])
    if parts.scheme == "v4l2":
        device = unquote(parts.netloc + parts.path) if parts.netloc else unquote(parts.path)
        if not device.startswith("/dev/"):
            raise DeviceConfigError(f"{url}: name the device node, e.g. v4l2:///dev/video0 or "
                                    "v4l2:///dev/v4l/by-id/usb-...-video-index0 (three slashes)")
        if ("width" in q) != ("height" in q):
            raise DeviceConfigError(f"{url}: give width and height together (or neither)")
        if "fourcc" in q and (len(q["fourcc"]) != 4 or not q["fourcc"].isascii()):
            raise DeviceConfigError(f"{url}: fourcc={q['fourcc']!r} must be four ASCII "
                                    "characters, e.g. MJPG or YUYV")
    if "roi" in q:
        try:
            q["roi"] = parse_region(q["roi"])
        except ValueError as err:
            raise DeviceConfigError(f"{url}: roi={q['roi']!r}: {err}") from None
    if parts.scheme == "sim":
        w, h = q.get("width"), q.get("height")
        if w is not None and h is not None and w * h > SIM_MAX_PIXELS:
            raise DeviceConfigError(f"{url}: a simulated {w} x {h} px camera is more than "
                                    f"{SIM_MAX_PIXELS / 1e6:.1f} Mpx (it would need "
                                    f"{64 * w * h / 2**30:.0f} GiB); make it smaller")
    return q


def camera_image_size(url: str) -> tuple[int, int] | None:
    """(width, height) px of the frames a camera URL asks for, when the URL says (a V4L2 URL with
    width and height); None otherwise (sim:// sizes come from the simulated model)."""
    if not url.startswith("v4l2:"):
        return None
    q = check_camera_url(url)
    return (q["width"], q["height"]) if "width" in q and "height" in q else None


def check_load_url(url: str) -> None:
    """Check a sim:// load URL's device and fault knobs without starting it (a serial port or
    pyserial URL is checked when it is opened)."""
    if not url.startswith("sim://"):
        return
    parts = urlsplit(url)
    if parts.netloc == "utm":
        if parts.path.strip("/") or parts.query:
            raise DeviceConfigError(f"{url}: sim://utm takes no options (its knobs are the load: "
                                    "section's rate_hz, garbage_rate, unplug_after_s)")
        return
    from drivers.simulated.load_devices import DEVICES

    if parts.netloc not in DEVICES:
        raise DeviceConfigError(f"{url}: the simulated load sources are sim://utm and "
                                f"{', '.join('sim://' + d for d in sorted(DEVICES))}")
    _query(url, _load_knobs())


def _load_knobs() -> dict[str, _Opt]:
    from drivers.simulated.load_devices import KNOBS

    knobs = {k: _Opt(kind) for k, (_, kind) in KNOBS.items()}
    knobs.update(garbage_rate=_f(0, 1), rate_hz=_f(0, 2000, above=True),
                 partial_first_line=_B, banner=_B)
    return knobs


def _fired_by_output(url: str, q: dict, camera: Camera, policy) -> Camera:
    """``camera`` with its shutter fired through ``trigger_port`` (when given) under ``policy``."""
    from drivers.triggers import SerialTrigger, TriggeredCamera

    if "trigger_port" not in q:
        if policy is not None and not hasattr(camera, "trigger"):
            raise DeviceConfigError(f"{url}: a trigger policy needs something to fire the shutter: "
                                    "add trigger_port=/dev/ttyUSB0 (and trigger_mode=rts|dtr|command)")
        return camera
    output = SerialTrigger(q["trigger_port"], mode=q.get("trigger_mode", "rts"),
                           pulse_s=q.get("pulse", 0.1),
                           command=q.get("trigger_command", "T\n").encode("latin-1"),
                           baudrate=q.get("trigger_baud", 9600))
    return TriggeredCamera(camera, output, policy=policy)


def _trigger_policy(url: str, q: dict):
    from drivers.triggers import policy_from_options

    if q.get("trigger", "external") != "external":
        raise DeviceConfigError(f"{url}: trigger={q['trigger']!r}: the only named trigger is "
                                "trigger=external; use every_s=, every_n= or every_microstrain=")
    return policy_from_options(every_s=q.get("every_s"), every_n=q.get("every_n"),
                               every_microstrain=q.get("every_microstrain"),
                               external="trigger" in q, min_interval_s=q.get("min_interval", 0.0))


def open_camera(url: str, *, rig=None) -> Camera:
    """A camera for ``url`` (not yet opened). ``rig`` is the SimulatedRig for sim:// URLs.

    ``roi=x,y,w,h`` and ``bin=N`` (file, folder and gphoto2 URLs) cut every frame to the region
    and bin it (:class:`drivers.shaped_camera.ShapedCamera`).
    """
    q = check_camera_url(url)
    camera = _camera(url, q, rig)
    if q.get("roi") is not None or q.get("bin", 1) > 1:
        from drivers.shaped_camera import ShapedCamera

        camera = ShapedCamera(camera, region=q.get("roi"), factor=q.get("bin", 1))
    return camera


def _camera(url: str, q: dict, rig) -> Camera:
    parts = urlsplit(url)
    if parts.scheme == "sim":
        if rig is None:
            raise DeviceConfigError(f"{url}: a sim:// camera needs the simulated rig (simulation: section)")
        from drivers.simulated.camera import SimulatedCamera

        camera = SimulatedCamera(rig.model, rig.clock, fps=q.get("fps", 10.0),
                                 mode=q.get("mode", "fast"), noise_sigma=q.get("noise", 2.0),
                                 seed=q.get("seed", rig.model.seed),
                                 drop_rate=q.get("drop_rate", 0.0), jitter_s=q.get("jitter", 0.0),
                                 lockstep=rig.lockstep)
        if "unplug_at" in q:  # fault knob: the cable pulled, and plugged back after unplug_for s
            from drivers.simulated.faults import UnpluggedCamera

            camera = UnpluggedCamera(camera, unplug_at_s=q["unplug_at"],
                                     unplug_for_s=q.get("unplug_for", 2.0))
        return camera
    if parts.scheme == "file":
        from drivers.file_camera import FileCamera

        path = unquote(parts.netloc + parts.path) if parts.netloc not in ("", "localhost") else unquote(parts.path)
        return FileCamera(path, pace=q.get("pace", "fast"), fps=q.get("fps"), loop=q.get("loop", False))
    if parts.scheme == "v4l2":
        from drivers.v4l2_camera import V4L2Camera

        device = unquote(parts.netloc + parts.path) if parts.netloc else unquote(parts.path)
        return V4L2Camera(device, width=q.get("width"), height=q.get("height"), fps=q.get("fps"),
                          fourcc=q.get("fourcc"), exposure=q.get("exposure"), focus=q.get("focus"),
                          wb_temperature=q.get("wb_temperature"),
                          lock_focus=q.get("lock_focus", True),
                          lock_white_balance=q.get("lock_white_balance", True),
                          queue_frames=q.get("queue", 4))
    if parts.scheme == "gphoto2":
        from drivers.gphoto2_camera import GPhoto2Camera

        port = q.get("port") or (unquote(parts.netloc) if parts.netloc not in ("", "auto") else None)
        policy = _trigger_policy(url, q)
        wired = "trigger_port" in q  # fired by a cable: USB only downloads
        camera = GPhoto2Camera(port=port, model=q.get("model"), trigger=None if wired else policy,
                               keep_on_camera=q.get("keep", False),
                               download_timeout_s=q.get("download_timeout", 15.0))
        return _fired_by_output(url, q, camera, policy) if wired else camera
    if parts.scheme == "folder":
        from drivers.folder_camera import HotFolderCamera

        path = unquote(parts.netloc + parts.path) if parts.netloc not in ("", "localhost") else unquote(parts.path)
        camera = HotFolderCamera(path, pattern=q.get("pattern", "*.jpg"), settle_s=q.get("settle", 0.2),
                                 poll_s=q.get("poll", 0.05), existing=q.get("existing", "include"))
        return _fired_by_output(url, q, camera, _trigger_policy(url, q))
    raise AssertionError(f"check_camera_url let an unknown scheme through: {url}")


def open_load_source(url: str, *, baudrate: int | None = None, profile: str = "strainwatch-sim",
                     rig=None, rate_hz: float = 50.0, garbage_rate: float = 0.0,
                     unplug_after_s: float | None = None, unplug_for_s: float | None = None,
                     paced: bool = True, give_up_after_s: float | None = None,
                     capacity_n: float | None = None) -> LoadSource:
    """A load source for ``url`` (not yet opened).

    ``sim://utm`` is the simulated UTM; ``sim://mark10``, ``sim://imada``, ``sim://omega-dp41``,
    ``sim://weighing-indicator``, ``sim://hx711`` are device twins (fault knobs in the query:
    ``sim://hx711?garbage_rate=0.05&boot_s=1.5&overlong_every=50``). Anything else is a serial
    port read with ``profile`` (a name or a YAML file); a profile with a query is polled at
    ``rate_hz``. ``baudrate`` None takes the profile's. ``paced``: see
    :class:`drivers.serial_load.SerialLoadSource` (the twins always pace their bytes).
    ``give_up_after_s``: a serial port that went away is reopened for this long (None: for
    ever); the simulated sources are reopened by the daemon's supervisor, under the same time.
    ``capacity_n``: the simulated UTM's load cell reports overload beyond it.
    """
    if url.startswith("sim://"):
        parts = urlsplit(url)
        if parts.netloc == "utm" and parts.path.strip("/") == "" and not parts.query:
            if rig is None:
                raise DeviceConfigError(f"{url}: sim://utm needs the simulated rig (simulation: section)")
            from drivers.simulated.utm import SimulatedUTM

            return SimulatedUTM(rig.model, rig.clock, rate_hz=rate_hz, baudrate=baudrate or 115200,
                                garbage_rate=garbage_rate, seed=rig.model.seed, wait_ready=True,
                                unplug_after_s=unplug_after_s, unplug_for_s=unplug_for_s,
                                overload_n=capacity_n)
        from drivers.simulated.load_devices import SimulatedLoadDevice

        check_load_url(url)
        knobs = _query(url, _load_knobs())
        knobs.setdefault("garbage_rate", garbage_rate)
        if "rate_hz" not in knobs:
            knobs["rate_hz"] = rate_hz
        t0 = rig.clock.epoch if rig is not None else None
        return SimulatedLoadDevice(parts.netloc, t0=t0, baudrate=baudrate, poll_rate_hz=rate_hz,
                                   unplug_after_s=unplug_after_s, unplug_for_s=unplug_for_s,
                                   **knobs)
    from drivers.serial_load import SerialLoadSource

    return SerialLoadSource(url, baudrate=baudrate, profile=profile, poll_rate_hz=rate_hz,
                            paced=paced, reconnect_give_up_s=give_up_after_s)
