"""A region of interest and pixel binning, as a camera's frames are cut down before correlation.

An 18-24 Mpx DSLR frame holds a specimen that fills a tenth of it; correlating the whole frame at
full resolution costs minutes and gigabytes. Cropping to the specimen and averaging ``factor x
factor`` blocks of pixels (binning) cuts both by ``factor**2`` times the crop, and averaging
lowers the image noise by ``factor`` (the sensor's noise is independent from pixel to pixel), so
a sub-pixel displacement in binned pixels is measured about as well, in millimetres, as in the
full frame — as long as the pattern's speckles stay at least 3 binned pixels across
(:mod:`dic_core.pattern_quality`).

A point at ``(x, y)`` in the shaped frame is at ``(roi.x + factor * x + (factor - 1) / 2,
roi.y + factor * y + (factor - 1) / 2)`` in the full frame (pixel centres: the centre of a block
is the mean of its pixels' centres); :func:`to_full_frame` maps them back.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Region", "bin_image", "parse_region", "shape_frame", "shaped_size", "to_full_frame"]


@dataclass(frozen=True)
class Region:
    """A rectangle of the full frame, in pixels: left column, top row, width, height."""

    x: int
    y: int
    width: int
    height: int

    def __post_init__(self) -> None:
        if min(self.x, self.y) < 0 or min(self.width, self.height) < 1:
            raise ValueError(f"a region is x,y,width,height with x, y >= 0 and a width and height "
                             f"of at least 1 px; got {self.x},{self.y},{self.width},{self.height}")

    def check_inside(self, shape: tuple[int, ...]) -> None:
        """Raise ``ValueError`` unless the region lies inside a frame of ``shape`` (rows, cols)."""
        rows, cols = shape[:2]
        if self.x + self.width > cols or self.y + self.height > rows:
            raise ValueError(f"the region {self.x},{self.y},{self.width},{self.height} (x,y,w,h) "
                             f"reaches past the {cols} x {rows} px frame: it ends at column "
                             f"{self.x + self.width} and row {self.y + self.height}")


def parse_region(text: str) -> Region:
    """``"x,y,width,height"`` (integers, pixels of the full frame) as a :class:`Region`."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 4:
        raise ValueError(f"a region is four whole numbers x,y,width,height (pixels), e.g. "
                         f"400,1200,3000,900; got {text!r}")
    return Region(*values)


def shaped_size(shape: tuple[int, int], *, region: Region | None = None, factor: int = 1) -> tuple[int, int]:
    """(rows, cols) of a frame of ``shape`` after :func:`shape_frame`."""
    rows, cols = (shape[0], shape[1]) if region is None else (region.height, region.width)
    return rows // factor, cols // factor


def bin_image(image: np.ndarray, factor: int) -> np.ndarray:
    """The mean of each ``factor x factor`` block of a grey image, in its own pixel type.

    Rows and columns past the last whole block are left out. Integer images are rounded to the
    nearest grey level (a mean of 4 8-bit pixels keeps 8 bits; the quantisation it adds, 1/sqrt(12)
    grey level, is below the averaged noise).

    Parameters
    ----------
    image : (rows, cols) array of uint8, uint16 or float
    factor : int
        Block side, >= 1 (1 returns ``image`` itself).
    """
    factor = int(factor)
    if factor < 1:
        raise ValueError(f"the binning factor is a whole number >= 1, got {factor}")
    if image.ndim != 2:
        raise ValueError(f"binning takes a grey (2-D) image, got shape {image.shape}")
    if factor == 1:
        return image
    rows, cols = image.shape[0] // factor, image.shape[1] // factor
    if rows < 1 or cols < 1:
        raise ValueError(f"a {image.shape[1]} x {image.shape[0]} px image is smaller than one "
                         f"{factor} x {factor} block")
    blocks = image[:rows * factor, :cols * factor].reshape(rows, factor, cols, factor)
    mean = blocks.mean(axis=(1, 3), dtype=np.float64)
    if np.issubdtype(image.dtype, np.integer):
        info = np.iinfo(image.dtype)
        return np.clip(np.rint(mean), info.min, info.max).astype(image.dtype)
    return mean.astype(image.dtype)


def shape_frame(image: np.ndarray, *, region: Region | None = None, factor: int = 1) -> np.ndarray:
    """Crop ``image`` to ``region`` (when given), then bin it by ``factor``; a contiguous copy
    (a view of a crop would keep the whole full frame alive)."""
    if region is not None:
        region.check_inside(image.shape)
        image = image[region.y:region.y + region.height, region.x:region.x + region.width]
    return np.ascontiguousarray(bin_image(image, factor))


def to_full_frame(points: np.ndarray, *, region: Region | None = None, factor: int = 1) -> np.ndarray:
    """Points ``(n, 2)`` (x, y) of a shaped frame, in pixels of the full frame."""
    p = np.asarray(points, dtype=np.float64) * factor + 0.5 * (factor - 1)
    if region is not None:
        p = p + np.array([region.x, region.y], dtype=np.float64)
    return p
