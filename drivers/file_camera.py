"""A camera that replays a recorded test: a folder of images, a glob pattern, or a video file.

Frames are delivered as grey 2-D arrays (colour is converted, 16-bit is kept) with ``index`` the
position in the sequence and ``device_time`` the recorded time: media time for a video; for
images ``index / fps`` when ``fps`` is given, else the moment of exposure the files' EXIF tags
hold (a camera's JPEGs and TIFFs), else each file's modification time relative to the first
file's when those rise from file to file, else the file-name order at one frame a second, said as
an assumption. :attr:`FileCamera.time_source` says which was used, in words.
``pace="recorded"`` delivers frames at their recorded intervals (from the first ``read``),
``pace="fast"`` as fast as they are asked for.
"""
from __future__ import annotations

import glob as globmod
import os
import re
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from drivers.base import Camera, DeviceConfigError, EndOfStream, Frame
from drivers.exif_time import exif_capture_time

__all__ = ["FileCamera", "natural_key", "IMAGE_SUFFIXES", "VIDEO_SUFFIXES"]

IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".jpg", ".jpeg", ".bmp")
VIDEO_SUFFIXES = (".avi", ".mp4", ".mkv", ".mov", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv")
_ENCODED_FORMATS = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg"}
_EXPECTED = "a folder or glob of TIFF/PNG/JPEG/BMP images (8 or 16 bit) or a video file"
PACES = ("fast", "recorded")


def natural_key(name: str) -> list:
    """Sort key that orders ``img_2`` before ``img_10``."""
    # re.split with a group alternates text, number, text...: types line up position by position
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def _to_grey(image: np.ndarray, source: str) -> np.ndarray:
    if image.ndim == 2:
        grey = image
    elif image.ndim == 3 and image.shape[2] == 1:
        grey = image[:, :, 0]
    elif image.ndim == 3 and image.shape[2] == 3:
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    elif image.ndim == 3 and image.shape[2] == 4:
        grey = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    else:
        raise DeviceConfigError(
            f"{source}: image of shape {image.shape} is not a grey or colour picture; "
            f"expected {_EXPECTED}"
        )
    if grey.dtype not in (np.uint8, np.uint16):
        raise DeviceConfigError(
            f"{source}: pixel type {grey.dtype} is not supported; expected 8 or 16 bit images "
            f"(convert the recording to 8/16-bit TIFF or PNG)"
        )
    return np.ascontiguousarray(grey)


def image_times(files: list[str], *, fps: float | None) -> tuple[list[float], str]:
    """Each image's recorded time (s, from the first) and where it came from, in words.

    ``fps`` given: ``index / fps``. Else the EXIF capture times, if every file has one and they
    rise in file-name order; else the modification times, if they rise; else the name order at
    one frame a second. A time source that does not rise would give frames the same time (a copy
    sets every modification time to the moment of copying), so it is not used.
    """
    n = len(files)
    if fps is not None:
        return [i / fps for i in range(n)], f"file-name order at the stated {fps:g} frames/s"
    exif = []
    for f in files:
        t = exif_capture_time(f)
        if t is None:
            break
        exif.append(t)
    if len(exif) == n and _rising(exif):
        return [t - exif[0] for t in exif], "EXIF capture times (DateTimeOriginal + SubSecTimeOriginal)"
    why = ("the EXIF capture times do not rise in file-name order" if len(exif) == n and n > 1
           else f"{os.path.basename(files[len(exif)])} has no EXIF capture time" if len(exif) < n
           else "")
    mtimes = [os.stat(f).st_mtime for f in files]
    if _rising(mtimes):
        return ([m - mtimes[0] for m in mtimes],
                "file modification times" + (f" ({why}; if the files were copied these are "
                                             "copy times: give ?fps=N)" if why else ""))
    return ([float(i) for i in range(n)],
            f"ASSUMED 1 frame/s in file-name order ({why or 'no capture time'}, and the "
            "modification times do not rise): give the frame rate, e.g. file://...?fps=2")


def _rising(times: list[float]) -> bool:
    return len(times) < 2 or bool(np.all(np.diff(times) > 0))


class FileCamera(Camera):
    """Replay a recording as a camera.

    Parameters
    ----------
    path : str or Path
        A folder of images, a glob pattern (``/data/run1/*.tif``), a single image, or a video file;
        a ``file://`` prefix is accepted.
    pace : {"fast", "recorded"}
        Deliver frames as fast as asked, or at their recorded intervals.
    fps : float or None
        Frame rate of an image sequence (sets ``device_time = index / fps``); for a video it
        overrides the media time. None: file modification times (images) or media time (video).
    loop : bool
        Start again at the end instead of raising EndOfStream; ``index`` keeps counting and
        ``device_time`` continues one frame interval after the last frame.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        pace: str = "fast",
        fps: float | None = None,
        loop: bool = False,
    ) -> None:
        super().__init__()
        if pace not in PACES:
            raise DeviceConfigError(f"pace must be one of {PACES}, got {pace!r}")
        if fps is not None and not fps > 0:
            raise DeviceConfigError(f"fps must be > 0 frames per second or None, got {fps!r}")
        text = os.fspath(path)
        if text.startswith("file://"):
            text = text[len("file://"):]
        self.path = text
        self.pace = pace
        self.fps = fps
        self.loop = loop
        self.kind: str | None = None  # "images" or "video"
        self._files: list[str] = []
        self._times: list[float] = []
        self._video: cv2.VideoCapture | None = None
        self._frame_count: int | None = None
        self._shape: tuple[int, ...] | None = None
        self._dtype: np.dtype | None = None
        self._position = 0       # position in the sequence of the next frame
        self._lap = 0
        self._lap_span = 0.0     # recorded time of one lap, for looping
        self._delivered = 0
        self._pace_origin: tuple[float, float] | None = None  # (host time, device time) of 1st read
        self._pending: Frame | None = None
        self._media_fps: float | None = None
        self._last_encoded: tuple[bytes, str] | None = None
        #: where the frames' times come from, in words (set on open)
        self.time_source: str | None = None

    # --- opening -----------------------------------------------------------------------------
    def _do_open(self) -> None:
        self._position = self._lap = self._delivered = 0
        self._pace_origin = None
        self._pending = None
        p = Path(self.path)
        if p.is_dir():
            files = [str(f) for f in p.iterdir()
                     if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES]
            if not files:
                raise DeviceConfigError(
                    f"folder {self.path!r} holds no images; expected {_EXPECTED} "
                    f"(suffixes {', '.join(IMAGE_SUFFIXES)})"
                )
            self._open_images(sorted(files, key=lambda f: natural_key(os.path.basename(f))))
        elif any(ch in self.path for ch in "*?["):
            files = [f for f in globmod.glob(self.path)
                     if os.path.isfile(f) and Path(f).suffix.lower() in IMAGE_SUFFIXES]
            if not files:
                raise DeviceConfigError(
                    f"pattern {self.path!r} matches no image files; expected {_EXPECTED}"
                )
            self._open_images(sorted(files, key=natural_key))
        elif p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES:
            self._open_images([str(p)])
        elif p.is_file():
            self._open_video(str(p))
        else:
            raise DeviceConfigError(
                f"{self.path!r} does not exist; expected {_EXPECTED}, e.g. file:///data/run1/ "
                f"or file:///data/run1/*.tif"
            )

    def _open_images(self, files: list[str]) -> None:
        self.kind = "images"
        self._files = files
        self._times, self.time_source = image_times(files, fps=self.fps)
        steps = np.diff(self._times)
        interval = float(np.median(steps)) if steps.size else 1.0
        interval = interval if interval > 0 else 1.0
        self._lap_span = self._times[-1] + interval
        first = self._load_image(0)  # fail early on an unreadable first file
        self._shape, self._dtype = first.shape, first.dtype

    def _open_video(self, path: str) -> None:
        cap = cv2.VideoCapture(path)
        if not cap.isOpened():
            cap.release()
            raise DeviceConfigError(
                f"cannot open {path!r} as a video (OpenCV/FFmpeg could not read it); "
                f"expected {_EXPECTED}"
            )
        self.kind = "video"
        self._video = cap
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self._frame_count = count if count > 0 else None
        media_fps = cap.get(cv2.CAP_PROP_FPS)
        self._media_fps = media_fps if media_fps and media_fps > 0 else None

    def _do_close(self) -> None:
        if self._video is not None:
            self._video.release()
            self._video = None

    # --- frames ------------------------------------------------------------------------------
    def _load_image(self, position: int) -> np.ndarray:
        path = self._files[position]
        try:
            data = np.fromfile(path, dtype=np.uint8)
        except OSError as exc:
            raise DeviceConfigError(f"cannot read {path!r}: {exc}; expected {_EXPECTED}") from None
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if image is None:
            raise DeviceConfigError(
                f"{path!r} is not a readable image; expected {_EXPECTED}"
            )
        grey = _to_grey(image, repr(path))
        if self._shape is not None and (grey.shape != self._shape or grey.dtype != self._dtype):
            raise DeviceConfigError(
                f"{path!r} is {grey.shape} {grey.dtype} but the first frame is {self._shape} "
                f"{self._dtype}; one recording must have one image size and bit depth"
            )
        self._last_encoded = None
        suffix = Path(path).suffix.lower()
        if image.ndim == 2 and suffix in _ENCODED_FORMATS:
            self._last_encoded = (data.tobytes(), _ENCODED_FORMATS[suffix])
        return grey

    def _next_recorded(self) -> tuple[np.ndarray, float, dict[str, Any], tuple | None] | None:
        """The next frame of the recording (image, recorded time, meta, encoded) or None at end."""
        if self.kind == "images":
            if self._position >= len(self._files):
                return None
            pos = self._position
            image = self._load_image(pos)
            self._position += 1
            meta = {"path": self._files[pos], "position": pos}
            return image, self._times[pos], meta, self._last_encoded
        ok, image = self._video.read()
        if not ok or image is None:
            if self._frame_count is None:  # unknown length: a lap lasts what it lasted
                fps = self.fps or self._media_fps or 1.0
                self._lap_span = self._position / fps
            return None
        pos = self._position
        self._position += 1
        if self.fps is not None:
            t = pos / self.fps
        else:
            t = self._video.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
        if self._frame_count is not None:
            fps = self.fps or self._media_fps or 1.0
            self._lap_span = self._frame_count / fps
        grey = _to_grey(image, f"{self.path!r} frame {pos}")
        if self._shape is None:
            self._shape, self._dtype = grey.shape, grey.dtype
        return grey, t, {"path": self.path, "position": pos}, None

    def _rewind(self) -> None:
        self._position = 0
        self._lap += 1
        if self.kind == "video":
            self._video.release()
            self._video = cv2.VideoCapture(self.path)
            if not self._video.isOpened():
                raise DeviceConfigError(f"cannot reopen {self.path!r} to loop it")

    def _prepare(self) -> Frame:
        item = self._next_recorded()
        if item is None:
            if not self.loop or self._position == 0:
                raise EndOfStream(
                    f"{self.path!r}: all {self._delivered} frames delivered"
                )
            self._rewind()
            item = self._next_recorded()
            if item is None:
                raise EndOfStream(f"{self.path!r}: the recording is empty on rewind")
        image, t, meta, encoded = item
        meta["lap"] = self._lap
        return Frame(
            index=self._delivered,
            host_time=0.0,  # stamped at delivery
            image=image,
            device_time=t + self._lap * self._lap_span,
            encoded=None if encoded is None else encoded[0],
            encoded_format=None if encoded is None else encoded[1],
            meta=meta,
        )

    @property
    def label(self) -> str:
        return f"file camera {self.path!r}"

    @property
    def waits_for_reader(self) -> bool:
        return self.pace == "fast"

    def _do_read(self, timeout: float) -> Frame | None:
        """The next frame; None when ``pace="recorded"`` and it is not due within ``timeout`` s.

        Raises
        ------
        EndOfStream
            After the last frame (unless ``loop``).
        DeviceConfigError
            When a file of the recording cannot be read (the message names it).
        """
        if self._pending is None:
            self._pending = self._prepare()  # decode before waiting, so delivery is on time
        frame = self._pending
        if self.pace == "recorded":
            now = time.monotonic()
            if self._pace_origin is None:
                self._pace_origin = (now, frame.device_time)
            due = self._pace_origin[0] + (frame.device_time - self._pace_origin[1])
            if due - now > timeout:
                time.sleep(timeout)
                return None
            while (remaining := due - time.monotonic()) > 0:
                time.sleep(remaining)
        self._pending = None
        self._delivered += 1
        return Frame(
            index=frame.index,
            host_time=time.monotonic(),
            image=frame.image,
            device_time=frame.device_time,
            encoded=frame.encoded,
            encoded_format=frame.encoded_format,
            meta=frame.meta,
        )

    def __len__(self) -> int:
        """Frames in one pass of the recording (0 when a video does not say)."""
        if self.kind == "images":
            return len(self._files)
        return self._frame_count or 0

    def describe(self) -> dict[str, Any]:
        return {
            "driver": type(self).__name__,
            "path": self.path,
            "kind": self.kind,
            "frames": len(self) if self.kind else None,
            "pace": self.pace,
            "fps": self.fps,
            "time_source": (self.time_source if self.kind == "images" else
                            "fps" if self.fps is not None else "media-time"),
            "loop": self.loop,
            "shape": None if self._shape is None else list(self._shape),
            "dtype": None if self._dtype is None else str(self._dtype),
        }
