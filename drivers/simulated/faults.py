"""Fault injection for any camera: the cable pulled at a given moment and plugged back later.

``UnpluggedCamera(camera, unplug_at_s=5, unplug_for_s=2)``: from 5 s after the first frame
(not the first ``open``: a daemon may open its camera seconds before it starts reading),
``read`` raises DeviceDisconnected and ``open`` fails, as a USB camera does when its cable is out;
after 2 s more, ``open`` works again (the frames resume, counting on from where they were).

The pull is never missed: the first ``read`` after the cable went out fails even when the
caller was not reading while it was out (a camera thread held up by a busy machine), as a real
camera's handle is dead after its cable was out, until it is opened again.
"""
from __future__ import annotations

import time

from drivers.base import Camera, DeviceDisconnected, Frame
from drivers.camera_wrapper import WrappedCamera


class UnpluggedCamera(WrappedCamera):
    def __init__(self, camera: Camera, *, unplug_at_s: float, unplug_for_s: float) -> None:
        super().__init__(camera)
        if unplug_at_s < 0 or unplug_for_s < 0:
            raise ValueError("unplug_at_s and unplug_for_s are durations: give values >= 0")
        self.unplug_at_s = unplug_at_s
        self.unplug_for_s = unplug_for_s
        self._first_frame: float | None = None
        self._opened_after_pull = False
        self.unplugs = 0

    def _window(self) -> tuple[float, float]:
        if self._first_frame is None:  # no frame yet: the cable stays in
            return float("inf"), float("inf")
        t0 = self._first_frame
        return t0 + self.unplug_at_s, t0 + self.unplug_at_s + self.unplug_for_s

    def _unplugged(self) -> bool:
        start, end = self._window()
        return start <= time.monotonic() < end

    def _pulled(self) -> bool:
        """The cable went out and the camera was not opened again since."""
        return time.monotonic() >= self._window()[0] and not self._opened_after_pull

    def _do_open(self) -> None:
        if self._unplugged():
            raise DeviceDisconnected("camera not found: its cable is unplugged (simulated)")
        if time.monotonic() >= self._window()[0]:
            self._opened_after_pull = True
        self.camera.open()

    def _do_read(self, timeout: float) -> Frame | None:
        if self._unplugged() or self._pulled():
            self.unplugs += 1
            raise DeviceDisconnected("camera stopped answering: cable unplugged (simulated)")
        frame = self.camera.read(timeout)
        if frame is not None and self._first_frame is None:
            self._first_frame = time.monotonic()
        return frame

    def describe(self) -> dict:
        return {**self.camera.describe(), "fault": {"unplug_at_s": self.unplug_at_s,
                                                    "unplug_for_s": self.unplug_for_s}}
