"""A camera that wraps another: opening, closing, names, observations, events and lost frames
are the inner camera's; a wrapper changes only what it is for (its ``_do_read``)."""
from __future__ import annotations

from typing import Any

from drivers.base import Camera, Frame, FramesLost

__all__ = ["WrappedCamera"]


class WrappedCamera(Camera):
    """Delegates everything to ``camera``; subclasses override ``_do_read`` (and ``_do_open``
    where they add a condition to opening)."""

    def __init__(self, camera: Camera) -> None:
        super().__init__()
        self.camera = camera

    def _do_open(self) -> None:
        self.camera.open()

    def _do_close(self) -> None:
        self.camera.close()

    @property
    def label(self) -> str:
        return self.camera.label

    def _do_read(self, timeout: float) -> Frame | None:
        return self.camera.read(timeout)

    @property
    def wants_observations(self) -> bool:  # type: ignore[override]
        return self.camera.wants_observations

    @property
    def waits_for_reader(self) -> bool:
        return self.camera.waits_for_reader

    def observe(self, observation):
        return self.camera.observe(observation)

    def events(self) -> list[tuple[float, str, str]]:
        return self.camera.events()

    @property
    def frames_lost(self) -> FramesLost:
        return self.camera.frames_lost

    def describe(self) -> dict[str, Any]:
        return self.camera.describe()
