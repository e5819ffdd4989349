"""A simulated camera watching the specimen of a :class:`~drivers.simulated.tensile.TensileTestModel`.

Frames are due at ``fps`` in wall time (host CLOCK_MONOTONIC), starting when the camera opens;
each frame shows the specimen at the test time of its capture instant on the rig's clock (a
:class:`~drivers.simulated.clock.MachineClock`, which holds the specimen at rest until the
machine is started, or a linear :class:`~drivers.simulated.clock.TestClock`). ``read(timeout)``
blocks until the next frame is due and returns it, returns None when no frame is due within
``timeout``, and raises :class:`~drivers.base.EndOfStream` once the test time of the next frame
passes the end of the test (fracture plus ``after_fracture_s``). When the reader (or the renderer)
falls behind, the camera skips to the frame due now, as a real camera drops frames, instead of
queueing old ones; ``Frame.index`` is the sensor's frame counter, so a gap in it is a dropped
frame, and :attr:`~drivers.base.Camera.frames_lost` counts them (``describe()`` too). ``Frame.host_time`` is the exposure instant (as V4L2 stamps
a buffer), a little before ``read`` returns the rendered frame. One camera is read from one thread.

Lock-step
---------
With a :class:`~drivers.simulated.clock.LockStep`, the camera keeps pace with the pipeline instead
of the wall clock: frame k+1 is exposed only once the pipeline has measured frame k, so no frame
is ever skipped and what a test sees does not depend on how fast the machine is. Before the
machine is armed the frames show the specimen at rest, at most ``fps`` per wall second; once it is
armed, frame k+1 is at test time ``t_k + speed / fps``: the camera releases the machine up to that
instant, and exposes the frame just after the machine has come to a hold there (``settle_s``), so
the load the UTM reports around the exposure is the load at that test time exactly.

Render modes
------------
``"exact"``
    Every sample position of the frame (``supersample**2`` per pixel, area-averaged as a sensor
    integrates light) is mapped back to the reference configuration with the model's exact
    inverse deformation and the analytic speckle is evaluated there
    (``dic_core.synthetic.speckle_intensity``). No interpolation is involved, so the only error in
    the image is the sensor noise added on purpose: use it for accuracy tests. On the specimen its
    pixels equal ``dic_core.synthetic.render(model.speckle, shape, model.deformation(t),
    supersample=...)`` (tested). About 0.4 s per 1280x800 frame on one core, so live it drops
    frames; it is meant for tests and offline sequences.
``"fast"``
    The reference specimen (speckle, dots and background) is rendered once per model, analytically,
    on a texture supersampled ``texture_supersample`` times (``TensileTestModel.reference_texture``),
    and turned into the coefficients of its interpolating cubic B-spline (about 2 s in all at
    1280x800, shared by every camera of the model; ``prepare()`` does it ahead of the clock).
    Each frame evaluates that spline at the same inverse-mapped sample positions as exact mode
    and area-averages them. The tensile map is separable -- the reference ``X`` of a sample
    depends on its ``x`` only, and ``Y`` is linear in ``y`` with a per-column scale
    ``1 / lambda_t(X)`` -- so the tensor-product spline is evaluated exactly in two 1-D passes
    (along the texture rows at the columns' ``X``, then down each column), with float64 weights at
    the exact positions: no 1/32-px position table as in ``cv2.remap``, so no position-dependent
    displacement error. The texture's nodes sit on the frame's sample positions (for the default
    2x2 samples and 2x texture), so an undeformed frame -- a test's reference image -- equals the
    exact one (to 1e-5 grey, outline included). Measured on the 1280x800 rig
    (``bench/sim_camera.py``, one core): 25-27 ms CPU per frame, noise included (about 30 ms
    wall when the machine is quiet, up to 60 ms on a busy shared one); 10 fps live drops no
    frames. Against exact mode, on the specimen interior: 0.003-0.02 grey RMS (max 0.1-0.7,
    within a few px of the outline), bias under 0.001 grey; subsets (31 and 51 px) tracked on
    fast and on exact frames of the same instants read the same displacement to 2e-5 px (max
    over the gauge section, elastic range to 30 % strain; median 3e-6 px). The residual is the
    spline's interpolation error on the 2x texture (``texture_supersample=4`` takes it to 4e-7 px,
    at 4x the memory and texture time). The live demo's two-point extensometer (51 px subsets,
    625 px gauge) reads the same strain on fast and exact frames to 0.01 microstrain noiseless
    and 0.3 microstrain under the same 2-grey noise (whose own scatter is 5 microstrain std over
    0.05-1 % strain); with ``cv2.remap`` it was off by up to 0.023 px. What remains different is
    the outline: both modes point-sample the specimen's edge, but the spline of the texture's
    step rings for a few pixels where exact mode has a clean step (about 8-10 grey RMS on the
    pixels straddling the outline); keep subsets a few px inside it.

Both modes render only the band of rows the specimen can cover (fast mode: per pixel column, the
rows within 8 px of its outline, where the spline has decayed to the background within 1e-6 grey);
the rest of the frame is the background level (plus noise).

Sensor noise is Gaussian with ``noise_sigma`` grey levels, seeded per frame from ``(seed, index)``
so a frame's noise does not depend on which frames were dropped before it. (Fast mode draws
float32 normals (about 10 of its 25 ms), exact mode float64 ones: the same generator gives the
two modes different realisations.)

References
----------
.. [1] Unser, M. "Splines: a perfect fit for signal and image processing." IEEE Signal Processing
       Magazine 16 (1999) 22-38 (interpolating B-splines: the recursive pre-filter, the basis).
.. [2] Schreier, H. W., Braasch, J. R., Sutton, M. A. "Systematic errors in digital image
       correlation caused by intensity interpolation." Opt. Eng. 39 (2000) 2915-2921.
"""
from __future__ import annotations

import enum
import math
import time
import weakref
from typing import Any

import numba
import numpy as np
from scipy import ndimage

from dic_core.synthetic import block_mean, quantise
from drivers.base import Camera, DeviceConfigError, EndOfStream, Frame, FrameLoss
from drivers.simulated.clock import LockStep, MachineClock, TestClock
from drivers.simulated.tensile import TensileTestModel


class RenderMode(str, enum.Enum):
    """How the simulated camera renders a frame (see the module docstring)."""

    FAST = "fast"
    EXACT = "exact"


# --- fast-mode resampling kernels (cubic B-spline, float64 weights, no position tables) ---


@numba.njit(cache=True, nogil=True, inline="always")
def _bspline3_weights(t):
    """Cubic B-spline weights of the nodes floor-1 .. floor+2 at fractional position ``t``."""
    s = 1.0 - t
    t2 = t * t
    t3 = t2 * t
    return s * s * s / 6.0, (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0, \
        (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0, t3 / 6.0


@numba.njit(cache=True, nogil=True)
def _resample_columns(coef, row0, col_pos, out):
    """Pass 1: ``out[i, c]`` = the spline of coefficient row ``row0 + i`` at column ``col_pos[c]``.

    Every output row shares the same source columns (the tensile map's X depends on x only), so
    the taps and weights are computed once per column.
    """
    n = col_pos.size
    last = coef.shape[1] - 1
    idx = np.empty((n, 4), dtype=np.int64)
    w = np.empty((n, 4))
    for c in range(n):
        f = np.floor(col_pos[c])
        w[c, 0], w[c, 1], w[c, 2], w[c, 3] = _bspline3_weights(col_pos[c] - f)
        for k in range(4):
            idx[c, k] = min(max(int(f) - 1 + k, 0), last)
    for i in range(out.shape[0]):
        r = coef[row0 + i]
        o = out[i]
        for c in range(n):
            o[c] = (w[c, 0] * r[idx[c, 0]] + w[c, 1] * r[idx[c, 1]] + w[c, 2] * r[idx[c, 2]]
                    + w[c, 3] * r[idx[c, 3]])


@numba.njit(cache=True, nogil=True, fastmath=True)
def _resample_rows_area(cols_img, base, rel_y, scale, ss, row_lo, row_hi, out):
    """Pass 2: sample column ``c`` of ``cols_img`` at rows ``base + rel_y[r] * scale[c]`` and
    area-average ``ss x ss`` samples into each pixel of ``out``, for the pixel rows
    ``[row_lo[j], row_hi[j])`` of each pixel column ``j`` (the others keep their value).

    Row-major traversal: along a row of samples the source row changes slowly with the scale.
    (fastmath only lets the compiler reorder the float64 sums: differences of 1e-11 grey.)
    """
    hi = cols_img.shape[0] - 3.0
    norm = 1.0 / (ss * ss)
    for rr in range(out.shape[0]):
        o = out[rr]
        for oc in range(o.size):
            if rr < row_lo[oc] or rr >= row_hi[oc]:
                continue
            acc = 0.0
            for r in range(rr * ss, rr * ss + ss):
                y = rel_y[r]
                for c in range(oc * ss, oc * ss + ss):
                    # Clamp the position, not four indices: only samples off the texture move.
                    p = min(max(base + y * scale[c], 1.0), hi)
                    f = np.floor(p)
                    w0, w1, w2, w3 = _bspline3_weights(p - f)
                    i = int(f) - 1
                    acc += (w0 * cols_img[i, c] + w1 * cols_img[i + 1, c]
                            + w2 * cols_img[i + 2, c] + w3 * cols_img[i + 3, c])
            o[oc] = norm * acc


@numba.njit(cache=True, nogil=True)
def _add_noise_quantise(img, noise, sigma, out):
    """``out = clip(rint(img + sigma * noise), 0, 255)`` as uint8, in one pass."""
    a = img.ravel()
    n = noise.ravel()
    o = out.ravel()
    for k in range(a.size):
        v = np.rint(a[k] + sigma * n[k])
        o[k] = 0 if v < 0 else (255 if v > 255 else np.uint8(v))


# Spline coefficients of each model's texture, shared by its cameras and freed with the model.
_COEFFICIENTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _texture_coefficients(model: TensileTestModel, supersample: int, margin: float) -> np.ndarray:
    """Cubic B-spline coefficients of ``model.reference_texture(supersample, margin_px=margin)``."""
    per_model = _COEFFICIENTS.setdefault(model, {})
    key = (int(supersample), float(margin))
    if key not in per_model:
        tex = model.reference_texture(supersample, margin_px=margin)
        # Interpolating spline: exact recursive pre-filter, mirror boundaries (the texture edge
        # is 40 px beyond the image, so its boundary error never reaches a frame).
        coef = ndimage.spline_filter(tex, order=3, mode="mirror", output=np.float64)
        coef.flags.writeable = False
        per_model[key] = coef
    return per_model[key]


def _texture_margin(supersample: int, texture_supersample: int) -> float:
    """Texture margin (reference px beyond the image, for material moving in) that puts texture
    nodes on the frame's sample positions when ``texture_supersample`` is a multiple of
    ``supersample``: then an undeformed frame (the reference image of a test) is sampled at the
    nodes, where the spline is exact."""
    if texture_supersample % supersample == 0 and supersample % 2 == 0:
        return 40.0 + 0.5 / supersample  # even supersampling: samples sit half a step off the grid
    return 40.0


class SimulatedCamera(Camera):
    """A camera twin for the simulated tensile rig.

    Parameters
    ----------
    model : TensileTestModel
        The specimen and its test.
    clock : TestClock
        Maps the capture instant of each frame to test time.
    fps : float
        Frame rate in wall time.
    mode : {"fast", "exact"}
        Render mode (module docstring).
    noise_sigma : float
        Gaussian sensor noise, grey levels.
    seed : int
        Seeds the noise, the drop faults and the timing jitter.
    drop_rate : float
        Fault knob: probability that a due frame is lost (counted in ``describe()``).
    jitter_s : float
        Fault knob: standard deviation of the capture instant around its due time, s (clipped
        to a third of the frame interval; stamps and test time follow the actual instant).
    supersample : int
        Sample positions per pixel along each axis, area-averaged (both modes).
    texture_supersample : int
        Fast mode: texture samples per reference pixel along each axis.
    lockstep : LockStep, optional
        Keep pace with the pipeline (module docstring); ``clock`` must then be a MachineClock.
    settle_s : float
        Lock-step: wall seconds between the machine coming to a hold and the exposure.
    """

    def __init__(self, model: TensileTestModel, clock: TestClock | MachineClock, *,
                 fps: float = 10.0, mode: str = "fast", noise_sigma: float = 2.0, seed: int = 0,
                 drop_rate: float = 0.0, jitter_s: float = 0.0, supersample: int = 2,
                 texture_supersample: int = 2, lockstep: LockStep | None = None,
                 settle_s: float = 0.005) -> None:
        super().__init__()
        try:
            self.mode = RenderMode(mode)
        except ValueError:
            raise DeviceConfigError(f"unknown render mode {mode!r}; use 'fast' or 'exact'") from None
        if not (fps > 0 and math.isfinite(fps)):
            raise DeviceConfigError(f"fps must be a positive number, got {fps}")
        if noise_sigma < 0:
            raise DeviceConfigError(f"noise_sigma must be >= 0 grey levels, got {noise_sigma}")
        if not 0 <= drop_rate < 1:
            raise DeviceConfigError(f"drop_rate must be in [0, 1), got {drop_rate}")
        if jitter_s < 0:
            raise DeviceConfigError(f"jitter_s must be >= 0 s, got {jitter_s}")
        if supersample < 1 or texture_supersample < 1:
            raise DeviceConfigError("supersample and texture_supersample must be >= 1")
        if lockstep is not None and not isinstance(clock, MachineClock):
            raise DeviceConfigError("a lock-step simulated camera needs the rig's MachineClock")
        self.model, self.clock = model, clock
        self.lockstep, self.settle_s = lockstep, float(settle_s)
        self.fps, self.noise_sigma, self.seed = float(fps), float(noise_sigma), int(seed)
        self.drop_rate, self.jitter_s = float(drop_rate), float(jitter_s)
        self.supersample, self.texture_supersample = int(supersample), int(texture_supersample)
        self.shape = (model.image_height, model.image_width)
        self._coefficients: np.ndarray | None = None
        self._prepared = False
        self._texture_margin = _texture_margin(self.supersample, self.texture_supersample)
        self._reset_counters()

    def _reset_counters(self) -> None:
        self._anchor = 0.0
        self._next_index = 0
        self.frames_delivered = 0
        self.frames_dropped_behind = 0
        self.frames_dropped_fault = 0
        self.frames_exposed = 0
        self._planned: tuple[float, float] | None = None  # lock-step: (capture, test time) of the next frame
        self._last_capture = -math.inf
        self._last_test_time: float | None = None
        self._last_delivered = -1

    # --- Device ---

    def _do_open(self) -> None:
        self.prepare()
        self._reset_counters()
        self._anchor = time.monotonic()

    def _do_close(self) -> None:
        pass

    def describe(self) -> dict[str, Any]:
        return {
            "driver": type(self).__name__, "url": "sim://tensile", "mode": self.mode.value,
            "fps": self.fps, "width": self.shape[1], "height": self.shape[0],
            "noise_sigma": self.noise_sigma, "seed": self.seed, "drop_rate": self.drop_rate,
            "jitter_s": self.jitter_s, "supersample": self.supersample,
            "pacing": "lock-step" if self.lockstep is not None else "wall",
            "frames_exposed": self.frames_exposed, "frames_delivered": self.frames_delivered,
            "frames_dropped_behind": self.frames_dropped_behind,
            "frames_dropped_fault": self.frames_dropped_fault,
            "clock": self.clock.to_dict(), "model": self.model.to_dict(),
        }

    # --- rendering ---

    def _build_texture(self) -> None:
        """Fast mode: the reference texture and its cubic B-spline coefficients (once)."""
        if self._coefficients is None:
            self._coefficients = _texture_coefficients(self.model, self.texture_supersample,
                                                       self._texture_margin)

    def prepare(self) -> None:
        """Do the fast mode's set-up now instead of on open: the texture and its spline (about
        2 s at 1280x800, once per model, shared with every camera of an equal model), and one
        throw-away frame so that the compiled kernels are loaded before frame 0 is due."""
        if self.mode is RenderMode.FAST and not self._prepared:
            self._build_texture()
            self.render(0.0, rng=np.random.default_rng(0), noise_sigma=1.0)
            self._prepared = True

    def _sample_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """The 1-D sample positions along x and y (those of ``dic_core.synthetic.pixel_grid``)."""
        s = self.supersample
        off = (np.arange(s) + 0.5) / s - 0.5
        rows, cols = self.shape
        return ((np.arange(cols)[:, None] + off).ravel(), (np.arange(rows)[:, None] + off).ravel())

    def render(self, test_time: float, *, rng: np.random.Generator | None = None,
               noise_sigma: float | None = None) -> np.ndarray:
        """Render the specimen at ``test_time`` (uint8, or float with ``noise_sigma=-1``).

        ``noise_sigma`` overrides the camera's; ``-1`` returns the noiseless float image.
        """
        sigma = self.noise_sigma if noise_sigma is None else noise_sigma
        d = self.model.deformation(test_time)
        if self.mode is RenderMode.EXACT:
            img = self._render_exact(d)
            if sigma < 0:
                return img
            return quantise(img, noise_sigma=sigma, rng=rng)
        img = self._render_fast(d)
        if sigma < 0:
            return img
        if sigma > 0 and rng is None:
            raise ValueError("noise needs an explicit rng (np.random.default_rng(seed))")
        # float32 normals: a little cheaper than float64, and the frame is 8-bit anyway.
        noise = (rng.standard_normal(img.shape, dtype=np.float32) if sigma > 0
                 else np.zeros(img.shape, dtype=np.float32))
        out = np.empty(img.shape, dtype=np.uint8)
        _add_noise_quantise(img, noise, float(sigma), out)
        return out

    def _band(self, d, X1, lam) -> tuple[int, int]:
        """Rows ``[r0, r1)`` the specimen can cover; every other pixel is plain background."""
        reach = float(np.max(self.model.half_width_px(X1) * lam)) + 2.0
        r0 = max(int(np.floor(d.axis_y - reach)), 0)
        return r0, max(min(int(np.ceil(d.axis_y + reach)) + 1, self.shape[0]), r0)

    def _render_exact(self, d) -> np.ndarray:
        """Noiseless float64 frame: the analytic specimen at the inverse-mapped sample positions."""
        ss = self.supersample
        x1, y1 = self._sample_positions()
        X1 = d.reference_x(x1)
        r0, r1 = self._band(d, X1, d.transverse_stretch(X1))
        out = np.full(self.shape, float(self.model.background_level))
        if r1 > r0:
            x, y = np.meshgrid(x1, y1[r0 * ss: r1 * ss])
            X, Y = d.inverse(x, y)
            out[r0:r1] = block_mean(self.model.reference_intensity(X, Y), ss)
        return out

    def _render_fast(self, d) -> np.ndarray:
        """Noiseless float64 frame: the reference texture's spline resampled to deformation ``d``.

        The tensile map is separable: a sample at deformed ``(x, y)`` comes from reference
        ``X(x)`` (the same for every row) and ``Y = axis + (y - axis) / lambda_t(X(x))`` (linear
        in y for each column). So the tensor-product spline is evaluated exactly in two 1-D
        passes -- along texture rows at the columns' ``X``, then down each column with its own
        scale -- with float64 weights at the exact positions (no 1/32-px look-up table).
        """
        self._build_texture()
        coef = self._coefficients
        ss, s, m = self.supersample, self.texture_supersample, self._texture_margin
        x1, y1 = self._sample_positions()
        X1 = d.reference_x(x1)
        lam = d.transverse_stretch(X1)
        r0, r1 = self._band(d, X1, lam)
        out = np.full(self.shape, float(self.model.background_level))
        if r1 <= r0:
            return out
        # Texture node (i, j) sits at reference (-m + j/s, -m + i/s).
        rel_y = y1[r0 * ss: r1 * ss] - d.axis_y
        scale = s / lam
        centre = (d.axis_y + m) * s
        lo = centre + min(rel_y[0] * scale.max(), rel_y[0] * scale.min())
        hi = centre + max(rel_y[-1] * scale.max(), rel_y[-1] * scale.min())
        row0 = min(max(int(np.floor(lo)) - 1, 0), coef.shape[0] - 1)
        row1 = min(max(int(np.floor(hi)) + 3, row0 + 4), coef.shape[0])
        cols_img = np.empty((row1 - row0, x1.size))
        _resample_columns(coef, row0, (X1 + m) * s, cols_img)
        # Per pixel column, only the rows the specimen covers plus 8 px: beyond that the spline
        # of the outline's step has decayed (as 0.268 per texture node) to under 1e-6 grey of
        # the background level, so those pixels are left at the background, as exact mode has.
        reach = (self.model.half_width_px(X1) * lam).reshape(-1, ss).max(axis=1) + 8.0
        row_lo = np.clip(np.floor(d.axis_y - reach - 0.5), r0, r1).astype(np.int64) - r0
        row_hi = np.clip(np.ceil(d.axis_y + reach + 0.5) + 1, r0, r1).astype(np.int64) - r0
        _resample_rows_area(cols_img, centre - row0, rel_y, scale, ss, row_lo, row_hi,
                            out[r0:r1])
        return out

    def frame_rng(self, index: int) -> np.random.Generator:
        """The noise generator of frame ``index`` (so tests can reproduce a frame exactly)."""
        return np.random.default_rng([self.seed, 0, int(index)])

    # --- streaming ---

    def _due(self, index: int) -> float:
        return self._anchor + index / self.fps

    def _frame(self, k: int, capture: float, test_time: float) -> Frame:
        image = self.render(test_time, rng=self.frame_rng(k) if self.noise_sigma > 0 else None)
        self.frames_delivered += 1
        self._last_capture, self._last_test_time = capture, test_time
        self._last_delivered = k
        return Frame(index=k, host_time=capture, image=image, device_time=test_time,
                     meta={"test_time": test_time, "mode": self.mode.value,
                           "phase": self.model.phase(test_time).value})

    def _plan_lockstep(self) -> tuple[float, float]:
        """(capture instant, test time) of the next lock-step frame; releases the machine."""
        clock: MachineClock = self.clock  # type: ignore[assignment]
        if not self.lockstep.armed:
            capture = max(time.monotonic(), self._last_capture + 1.0 / self.fps)
            return capture, clock.test_time(capture)
        if self._last_test_time is None:  # the first frame: where the machine stands
            capture = time.monotonic()
            return capture, clock.test_time(capture)
        target = self._last_test_time + clock.speed / self.fps
        if target > self.model.end_s:
            clock.release(None)  # the test is over: let the machine (and the UTM) run out
            raise EndOfStream(f"simulated test ended at {self.model.end_s:g} s of test time")
        if clock.allowance < target:
            clock.release(target)
        reached = clock.reaches(target)
        return max(reached + self.settle_s, self._last_capture), target

    def _read_lockstep(self, deadline: float) -> Frame | None:
        k = self._next_index
        if self._last_delivered >= 0 and self._planned is None:
            if not self.lockstep.wait(self._last_delivered, deadline - time.monotonic()):
                return None
        while True:
            if self._planned is None:
                self._planned = self._plan_lockstep()
            capture, test_time = self._planned
            now = time.monotonic()
            if capture > deadline:
                time.sleep(max(deadline - now, 0.0))
                return None
            if capture > now:
                time.sleep(capture - now)
            if not self.is_open:
                return None
            self._planned = None
            self._next_index = k + 1
            self.frames_exposed = k + 1
            if self.drop_rate > 0 and np.random.default_rng([self.seed, 3, k]).random() < self.drop_rate:
                self.frames_dropped_fault += 1
                self._count_lost(FrameLoss.DROPPED)
                self._last_capture, self._last_test_time = capture, test_time
                k += 1
                continue
            return self._frame(k, capture, test_time)

    def _do_read(self, timeout: float) -> Frame | None:
        """The next frame, None if none is due within ``timeout`` s; EndOfStream after the test."""
        deadline = time.monotonic() + timeout
        if self.lockstep is not None:
            return self._read_lockstep(deadline)
        while True:
            now = time.monotonic()
            k = self._next_index
            latest = math.floor((now - self._anchor) * self.fps + 1e-9)
            if latest > k:  # behind: frames between were exposed and overwritten, never delivered
                self.frames_dropped_behind += latest - k
                self._count_lost(FrameLoss.BEHIND, latest - k)
                # they count as exposed now, even if the test ends before the next one (a
                # starved reader's last read): exposed = delivered + dropped, always
                self.frames_exposed = max(self.frames_exposed, latest)
                k = latest
            capture = self._due(k)
            if self.jitter_s > 0:
                j = np.random.default_rng([self.seed, 2, k]).normal(0.0, self.jitter_s)
                capture += float(np.clip(j, -1 / (3 * self.fps), 1 / (3 * self.fps)))
            test_time = self.clock.test_time(capture)
            if test_time > self.model.end_s:
                raise EndOfStream(f"simulated test ended at {self.model.end_s:g} s of test time")
            if capture > deadline:
                time.sleep(max(deadline - now, 0.0))
                self._next_index = k  # the same frame is still the next one
                return None
            if capture > now:
                time.sleep(capture - now)
            if not self.is_open:  # closed by another thread while we waited
                return None
            self._next_index = k + 1
            self.frames_exposed = k + 1
            if self.drop_rate > 0 and np.random.default_rng([self.seed, 3, k]).random() < self.drop_rate:
                self.frames_dropped_fault += 1
                self._count_lost(FrameLoss.DROPPED)
                continue
            return self._frame(k, capture, test_time)
