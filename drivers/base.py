"""What every device driver is: a small class with idempotent open/close, a context manager, and
one ``read(timeout)`` that returns an item, or None when nothing arrived in time.

After python-microscope's ``microscope.abc``: the base owns the contract and the driver fills in
a hook. :meth:`Source.read` checks the device is open (else :class:`DeviceDisconnected`, naming
the device and the fix), turns ``timeout`` into a wait of zero or more seconds, and calls the
driver's ``_do_read(timeout)``, which returns an item or None when nothing came in that time.

Drivers stamp every item on the host's monotonic clock (``time.monotonic()``, CLOCK_MONOTONIC) at
the moment it arrived, and keep the device's own time beside it when the device sends one.
"""
from __future__ import annotations

import abc
import dataclasses
import enum
import math
import numbers
import threading
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np


class DeviceError(Exception):
    """A device could not do what was asked."""


class DeviceTimeout(DeviceError, TimeoutError):
    """A device did not answer in time."""


class DeviceDisconnected(DeviceError, ConnectionError):
    """A device went away (unplugged, port closed, process died)."""


class DeviceBusy(DeviceDisconnected):
    """Another program holds the device (EBUSY): it opens once that program lets it go."""


class DeviceGaveUp(DeviceError, ConnectionError):
    """A device failed and could not be reopened within the run's give-up time: the run stops."""


class EndOfStream(DeviceError, EOFError):
    """A finite source (a recording, the end of a simulated test) has delivered everything."""


class DeviceConfigError(DeviceError, ValueError):
    """A device URL or option is wrong; the message says what to write instead."""


@dataclass(frozen=True)
class Frame:
    """One camera frame.

    ``host_time`` is CLOCK_MONOTONIC seconds at exposure (or at arrival when the device gives no
    better stamp); ``device_time`` is the device's own clock (for the simulated rig: test time, s).
    ``encoded`` optionally carries the original compressed bytes (JPEG/PNG) and their format, so
    sinks need not re-encode an image that arrived compressed.
    """

    index: int
    host_time: float
    image: np.ndarray
    device_time: float | None = None
    encoded: bytes | None = None
    encoded_format: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)


class FrameLoss(str, enum.Enum):
    """Why a frame the camera exposed (or a shot it was fired for) was never delivered."""

    #: exposed, then overwritten before it was read: the reader (capture thread) fell behind
    BEHIND = "behind"
    #: lost by the camera, its driver or the link (a gap in the buffer stamps or frame counter)
    DROPPED = "dropped"
    #: a triggered shot that gave no picture (card full, focus could not lock, camera asleep)
    SHOT = "shots"


@dataclass(frozen=True)
class FramesLost:
    """Frames a camera exposed but never delivered, by cause (see :class:`FrameLoss`)."""

    behind: int = 0
    dropped: int = 0
    shots: int = 0

    @property
    def total(self) -> int:
        return self.behind + self.dropped + self.shots

    def __add__(self, other: "FramesLost") -> "FramesLost":
        return FramesLost(self.behind + other.behind, self.dropped + other.dropped,
                          self.shots + other.shots)

    def __sub__(self, other: "FramesLost") -> "FramesLost":
        return FramesLost(self.behind - other.behind, self.dropped - other.dropped,
                          self.shots - other.shots)

    def text(self) -> str:
        """``"12 (10 not read in time, 2 dropped by the camera)"``."""
        parts = [f"{n} {why}" for n, why in (
            (self.behind, "not read in time (the computer fell behind)"),
            (self.dropped, "dropped by the camera or its link"),
            (self.shots, "triggered shots that gave no picture")) if n]
        return f"{self.total}" + (f" ({', '.join(parts)})" if parts else "")


@dataclass(frozen=True)
class LoadSample:
    """One reading of a load source: load in newtons, crosshead position in millimetres.

    ``round_trip_s`` (poll mode) is the time from the query to the reply's receipt: the stamp is
    within half of it of the moment of measurement. ``late`` marks a reply read after the wait
    for it ended, or with a round trip far above the usual (the reader was starved): its stamp
    is that much less certain. ``overload`` marks a reading the device flagged as over its
    range (kept, so the peak is not lost; its value is the device's, beyond its rating).
    """

    host_time: float
    load_n: float
    position_mm: float | None = None
    device_time: float | None = None
    raw: str = ""
    round_trip_s: float | None = None
    late: bool = False
    overload: bool = False


def wait_s(timeout: float) -> float:
    """``timeout`` as the seconds a read may wait: a number of seconds, 0 or less meaning "do not
    wait" (a poll); NaN, infinity and non-numbers are refused with a ValueError that says so."""
    if isinstance(timeout, bool) or not isinstance(timeout, numbers.Real):
        raise ValueError(f"timeout must be a number of seconds (e.g. timeout=0.5), got {timeout!r}")
    if not math.isfinite(timeout):
        raise ValueError(f"timeout must be a finite number of seconds (e.g. timeout=0.5), got "
                         f"{timeout!r}; to wait for as long as it takes, read in a loop")
    return max(0.0, float(timeout))


class Device(abc.ABC):
    """Base of all drivers: idempotent ``open``/``close`` and a context manager.

    Subclasses implement ``_do_open`` and ``_do_close``; the base guarantees each runs once per
    open/close cycle even when called repeatedly or from several threads.
    """

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._is_open = False

    @property
    def is_open(self) -> bool:
        return self._is_open

    @property
    def label(self) -> str:
        """How messages name this device (``camera /dev/video0``); drivers give their port or path."""
        return type(self).__name__

    def _check_open(self, doing: str = "read") -> None:
        """Raise :class:`DeviceDisconnected` unless the device is open: the one not-open error."""
        if not self._is_open:
            raise DeviceDisconnected(f"cannot {doing}: {self.label} is not open; call open() "
                                     "first, or use the device in a with-block")

    def open(self) -> None:
        with self._lock:
            if not self._is_open:
                self._do_open()
                self._is_open = True

    def close(self) -> None:
        with self._lock:
            if self._is_open:
                self._is_open = False
                self._do_close()

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def describe(self) -> dict[str, Any]:
        """A JSON-able description of the device and its settings (recorded with every run)."""
        return {"driver": type(self).__name__}

    @abc.abstractmethod
    def _do_open(self) -> None: ...

    @abc.abstractmethod
    def _do_close(self) -> None: ...


ItemT = TypeVar("ItemT")


class Source(Device, Generic[ItemT]):
    """A device that delivers items (frames, load samples) through ``read``.

    Subclasses implement ``_do_read(timeout)``: the next item, or None when none came within
    ``timeout`` seconds (>= 0, finite: the base has checked). It may raise :class:`EndOfStream`
    (a finite source is done) and :class:`DeviceError` subclasses (the device failed).
    """

    def read(self, timeout: float = 1.0) -> ItemT | None:
        """The next item, or None when none arrived within ``timeout`` s (0: do not wait).

        Raises
        ------
        DeviceDisconnected
            When the device is not open (or went away: see the driver).
        EndOfStream
            When a finite source has delivered everything.
        ValueError
            When ``timeout`` is not a finite number of seconds.
        """
        self._check_open()
        return self._do_read(wait_s(timeout))

    @abc.abstractmethod
    def _do_read(self, timeout: float) -> ItemT | None: ...


class Camera(Source[Frame]):
    """A source of frames. ``read`` returns a Frame, None on timeout, or raises EndOfStream.

    Frames the camera exposed but never delivered are counted in :attr:`frames_lost`, by cause;
    the capture thread reads it after every ``read``. The count never goes back (not on reopen).
    """

    #: True for a triggered camera whose policy fires on load or strain: the daemon then feeds
    #: it ``observe(drivers.triggers.Observation(...))`` from the capture thread before each read.
    wants_observations: bool = False

    def __init__(self) -> None:
        super().__init__()
        self._frames_lost = FramesLost()

    @property
    def waits_for_reader(self) -> bool:
        """True for a recording read as fast as it is asked for (a file camera at
        ``pace=fast``): it has no deadline, so the daemon analyses every frame, waiting for the
        analysis, instead of skipping to the newest as it must for a live camera."""
        return False

    @property
    def frames_lost(self) -> FramesLost:
        """Frames exposed (or shots fired) and never delivered since the camera was made."""
        return self._frames_lost

    def _count_lost(self, cause: FrameLoss, n: int = 1) -> None:
        """Count ``n`` frames lost for ``cause`` (drivers call this where they see the loss)."""
        if n > 0:
            lost = self._frames_lost
            self._frames_lost = dataclasses.replace(lost, **{cause.value: getattr(lost, cause.value) + n})

    def observe(self, observation) -> float | None:
        """The test's latest state (time, load, strain), for cameras triggered on it."""
        return None

    def events(self) -> list[tuple[float, str, str]]:
        """Drain ``(host_time, kind, text)`` events (refused controls, drops, lost shots)."""
        return []


class LoadSource(Source[LoadSample]):
    """A source of load samples. ``read`` returns a LoadSample, None on timeout, or raises."""

    @property
    def nominal_rate_hz(self) -> float | None:
        """Samples per second the source is set to give (a poll rate; a device's configured
        stream rate), None when it is the device's own and unknown here."""
        return None

    def events(self) -> list[tuple[float, str, str]]:
        """Drain ``(host_time, kind, text)`` events (garbage lines, reconnects) since the last call."""
        return []


class TestMachine(abc.ABC):
    """The testing machine, for a daemon that may start it and pace it: the simulated rig today;
    a UTM with a remote start tomorrow. A real bench without one is started by its operator once
    the daemon says it is armed."""

    __test__ = False

    #: True when the machine waits for the daemon at every frame (a lock-step simulation): the
    #: daemon may then wait as long as it takes for the load beyond a frame.
    paces_frames: bool = False

    @abc.abstractmethod
    def armed(self) -> None:
        """The daemon is armed (kernels ready, reference taken, load arriving): start the test."""

    def frame_measured(self, index: int) -> None:
        """The daemon has what it needs of frame ``index`` (its load at the frame is known)."""

    def stopping(self) -> None:
        """The run is ending: stop waiting on the daemon."""

    def describe(self) -> dict[str, Any]:
        return {"machine": type(self).__name__}
