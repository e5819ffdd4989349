"""Frames cut to a region of interest and binned as they leave the camera (``?roi=x,y,w,h&bin=2``).

A DSLR's 18-24 Mpx frame is mostly background; the daemon, the recorder and the live view all
work on what this wrapper delivers, so the region and the binning decide the cost of everything
after the camera. The original file's bytes (``Frame.encoded``) no longer match the delivered
image, so they are dropped: the recorder encodes what is analysed. Each frame's ``meta`` keeps the
region and the factor, so a point in the delivered frame can be found in the camera's frame
(:func:`dic_core.frame_shaping.to_full_frame`); a calibration is made on the shaped frames.
"""
from __future__ import annotations

import dataclasses
from typing import Any

from dic_core.frame_shaping import Region, shape_frame
from drivers.base import Camera, DeviceConfigError, Frame
from drivers.camera_wrapper import WrappedCamera

__all__ = ["ShapedCamera"]


class ShapedCamera(WrappedCamera):
    """``camera``'s frames cropped to ``region`` (pixels of its full frame), then binned by
    ``factor`` (the mean of each ``factor x factor`` block).

    Raises
    ------
    DeviceConfigError
        On the first frame, when the region reaches past the camera's frame (naming both sizes).
    """

    def __init__(self, camera: Camera, *, region: Region | None = None, factor: int = 1) -> None:
        super().__init__(camera)
        if factor < 1:
            raise DeviceConfigError(f"bin={factor}: the binning factor is a whole number >= 1")
        self.region = region
        self.factor = int(factor)

    def _do_read(self, timeout: float) -> Frame | None:
        frame = self.camera.read(timeout)
        if frame is None:
            return None
        try:
            image = shape_frame(frame.image, region=self.region, factor=self.factor)
        except ValueError as err:
            raise DeviceConfigError(f"{self.camera.label}: {err}; give a roi inside the frame "
                                    "(x,y,width,height in its pixels) or a smaller bin") from None
        shaping = {"roi": None if self.region is None else dataclasses.astuple(self.region),
                   "bin": self.factor}
        return dataclasses.replace(frame, image=image, encoded=None, encoded_format=None,
                                   meta={**frame.meta, "shaping": shaping})

    def describe(self) -> dict[str, Any]:
        return {**self.camera.describe(),
                "roi": None if self.region is None else dataclasses.astuple(self.region),
                "bin": self.factor}
