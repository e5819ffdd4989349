"""The full-field worker: a dense grid over the specimen, tracked beside the extensometer.

::

    tracker --offer(frame)--> latest-frame slot --field thread--> field process (nice +10)
                                                       <-- FieldResult --/   \\--> deliver()

The extensometer is measured at every frame as before; the field takes the newest frame whenever
it is free and never queues frames behind it (the frames it skips are counted). The correlation
runs in a child process at a lower scheduling priority: numba's kernels hold the interpreter lock,
so in a thread a field update of a few hundred ms would hold the extensometer up; in its own
process at nice +10 it takes only the CPU the extensometer leaves.

The field's reference is the first frame offered to it (after the extensometer's reference is
settled), or the first frame after :meth:`FieldWorker.reset` (``strainwatch ctl reference``).
Each update is Lagrangian (against that reference), every point starting from its solution of
the previous update.
"""
from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from daemon.config import FieldConfig, RunConfig
from daemon.events import EventKind
from daemon.field_messages import FieldUpdate
from daemon.workers import EndOfRun, LatestSlot
from dic_core.field import FieldResult, field_strain
from dic_core.field_grid import FieldGrid, choose_field_grid
from dic_core.tracking import SubsetTracker
from drivers.base import Frame

logger = logging.getLogger(__name__)

#: a child failing this many updates in a row is given up (the run goes on without the field)
_MAX_FAILURES = 5


class FieldUnavailable(ValueError):
    """The specimen region holds too little pattern for a field (a blank or tiny frame)."""


# --- what crosses the pipe to the field process and back (picklable, module-level) ---------
@dataclass(frozen=True)
class FieldFrame:
    """Register this image (the first after a reset: the reference)."""

    image: np.ndarray


@dataclass(frozen=True)
class FieldReset:
    """The next image becomes the field's reference."""


@dataclass(frozen=True)
class FieldEnd:
    """Finish: the field process ends."""


@dataclass(frozen=True)
class FieldComputed:
    """An update, the seconds the field process took for it, and the grid it was measured on
    (chosen from the reference's pattern unless configured)."""

    result: FieldResult
    compute_s: float
    subset_size: int
    step: int
    grid_chosen: str


@dataclass(frozen=True)
class FieldFailed:
    """An update failed; ``text`` is the exception and its traceback."""

    text: str


@dataclass(frozen=True)
class FieldNotPossible:
    """No field can be had from this run's images (:class:`FieldUnavailable`): why."""

    why: str


FieldReply = FieldComputed | FieldFailed | FieldNotPossible


@dataclass(frozen=True)
class _Offer:
    """A frame offered to the field, with its test time."""

    frame: Frame
    test_time: float


@dataclass(frozen=True)
class FieldSettings:
    """What the field process needs (picklable: it crosses to the child)."""

    #: None: chosen from the reference's pattern (:func:`dic_core.field_grid.choose_field_grid`)
    subset_size: int | None
    step: int | None
    strain_window: int
    region: tuple[float, float, float, float] | None
    shape_function: str
    search_radius: int
    interval_s: float = 0.0
    nice: int = 10
    target_noise_px: float = 0.02
    max_points: int = 10_000


def field_settings(config: RunConfig) -> FieldSettings:
    """The field's settings from a run's config: its roi, else the patterned part of the frame
    (the specimen)."""
    f: FieldConfig = config.field
    return FieldSettings(subset_size=None if f.subset_size == "auto" else f.subset_size,
                         step=None if f.step == "auto" else f.step,
                         strain_window=f.strain_window,
                         region=None if f.roi is None else tuple(float(c) for c in f.roi),
                         shape_function=config.tracking.grid_shape_function,
                         search_radius=config.tracking.search_radius, interval_s=f.interval_s,
                         target_noise_px=f.target_noise_px, max_points=f.max_points)


class FieldEngine:
    """The field's computation, frame by frame (no threads; runs in the field process, or
    directly in tests and benchmarks)."""

    def __init__(self, settings: FieldSettings) -> None:
        self.settings = settings
        self._tracker: SubsetTracker | None = None
        #: the grid of the current reference (None before the first image)
        self.grid: FieldGrid | None = None

    @property
    def n_points(self) -> int:
        return 0 if self._tracker is None else len(self._tracker.points)

    def reset(self) -> None:
        """The next image becomes the reference."""
        self._tracker = None

    def update(self, image: np.ndarray) -> FieldResult:
        """Register ``image`` (the first: the reference) and compute the strains."""
        s = self.settings
        if self._tracker is None:
            grid = choose_field_grid(image, region=s.region, subset_size=s.subset_size,
                                     step=s.step, target_noise=s.target_noise_px,
                                     max_points=s.max_points)
            if len(grid.points) < 2:
                raise FieldUnavailable(f"the specimen region {s.region or 'the whole frame'} holds "
                                 f"{len(grid.points)} patterned subset(s) of {grid.subset_size} "
                                 "px: check field.roi, or lower field.step")
            self._tracker = SubsetTracker(image, grid.points, subset_size=grid.subset_size,
                                          shape_function=s.shape_function,
                                          search_radius=s.search_radius, patch_mode=False)
            self.grid = grid
        assert self.grid is not None
        track = self._tracker.track(image)
        return field_strain(track, step=self.grid.step, subset_size=self.grid.subset_size,
                            strain_window=s.strain_window)


def _serve(conn, settings: FieldSettings) -> None:
    """The field process: answers each :class:`FieldFrame` with a :class:`FieldReply`; a
    :class:`FieldReset` takes a new reference; :class:`FieldEnd` or a closed pipe ends it."""
    try:
        os.nice(settings.nice)
    except OSError:
        pass  # not allowed here: the field runs at the daemon's priority
    engine = FieldEngine(settings)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if isinstance(msg, FieldEnd):
            return
        if isinstance(msg, FieldReset):
            engine.reset()
            continue
        if not isinstance(msg, FieldFrame):  # a bug on the daemon's side: say so, go on
            conn.send(FieldFailed(f"the field process got a {type(msg).__name__}, not a FieldFrame"))
            continue
        t0 = time.perf_counter()
        reply: FieldReply
        try:
            result = engine.update(msg.image)
            grid = engine.grid
            assert grid is not None
            reply = FieldComputed(result, time.perf_counter() - t0, grid.subset_size, grid.step,
                                  grid.chosen)
        except FieldUnavailable as err:
            reply = FieldNotPossible(str(err))
        except Exception as err:  # noqa: BLE001 — reported to the daemon, which decides
            reply = FieldFailed(f"{type(err).__name__}: {err}\n{traceback.format_exc()}")
        conn.send(reply)


class FieldWorker:
    """Runs the field process and feeds it the newest frame; ``deliver`` gets every update.

    ``event(kind, text)`` reports what the user must know (the field given up, its reference).
    """

    def __init__(self, settings: FieldSettings, *, deliver: Callable[[FieldUpdate], None],
                 event: Callable[[str, str], None]) -> None:
        self.settings = settings
        self._deliver = deliver
        self._event = event
        self._slot = LatestSlot()
        self._reset = threading.Event()
        self._thread: threading.Thread | None = None
        self._process = None
        self._conn = None
        self.updates = 0
        self.failures = 0
        self.error: str | None = None
        #: seconds of the last update's computation, in the field process
        self.last_compute_s: float | None = None

    @property
    def skipped(self) -> int:
        """Frames offered while the field was busy (replaced by a newer one)."""
        return self._slot.skipped

    def start(self) -> None:
        ctx = multiprocessing.get_context("spawn")  # never fork a process that runs threads
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=_serve, args=(child, self.settings), daemon=True,
                                    name="strainwatch-field")
        self._process.start()
        child.close()
        self._thread = threading.Thread(target=self._loop, name="field", daemon=True)
        self._thread.start()

    def offer(self, frame: Frame, test_time: float) -> None:
        """Hand the field a frame; it replaces one not yet taken."""
        if self.error is None:
            self._slot.put(_Offer(frame, test_time))

    def reset(self) -> None:
        """The next frame offered becomes the field's reference."""
        self._reset.set()

    def close(self, timeout: float = 30.0) -> None:
        """Finish the update under way, then end the field process."""
        self._slot.close()
        if self._thread is not None:
            self._thread.join(timeout=timeout)
        if self._process is not None:
            try:
                self._conn.send(FieldEnd())
            except (OSError, ValueError) as err:  # it has ended already
                logger.debug("field process: end message not sent (%s)", err)
            self._process.join(timeout=5.0)
            if self._process.is_alive():
                logger.info("the field process did not end within 5 s: terminated")
                self._process.terminate()
                self._process.join(timeout=5.0)
            self._conn.close()

    def _loop(self) -> None:
        reference: int | None = None
        last_start = -float("inf")
        while True:
            item = self._slot.get(timeout=0.25)
            if isinstance(item, EndOfRun):
                return
            if item is None or self.error is not None:
                continue
            frame, test_time = item.frame, item.test_time
            if time.monotonic() - last_start < self.settings.interval_s:
                continue  # not due yet: a newer frame will come
            last_start = time.monotonic()
            try:
                if self._reset.is_set():
                    self._reset.clear()
                    self._conn.send(FieldReset())
                    reference = None
                self._conn.send(FieldFrame(frame.image))
                reply = self._conn.recv()
            except (EOFError, OSError) as err:
                self._give_up(f"the field process ended ({type(err).__name__}: {err}; exit code "
                              f"{self._process.exitcode})")
                continue
            if isinstance(reply, FieldNotPossible):
                self.error = reply.why
                self._event(EventKind.WARNING, f"no full field in this run: {reply.why}")
                continue
            if not isinstance(reply, FieldComputed):
                self.failures += 1
                text = reply.text if isinstance(reply, FieldFailed) else \
                    f"the field process answered with a {type(reply).__name__}"
                self._event(EventKind.ERROR, f"field update at frame {frame.index} failed: "
                            f"{text.splitlines()[0]}")
                if self.failures >= _MAX_FAILURES:
                    self._give_up(f"{self.failures} field updates failed in a row")
                continue
            self.failures = 0
            result, compute_s = reply.result, reply.compute_s
            if reference is None:
                reference = frame.index
                self._event(EventKind.REFERENCE, f"full field: {len(result.points)} points, subset "
                            f"{reply.subset_size} px, step {reply.step} px, reference frame "
                            f"{frame.index} ({reply.grid_chosen})")
            self.updates += 1
            self.last_compute_s = compute_s
            self._deliver(FieldUpdate(frame=frame.index, host_time=frame.host_time,
                                      test_time=test_time, reference_frame=reference,
                                      subset_size=reply.subset_size,
                                      step=reply.step, result=result,
                                      compute_s=compute_s))

    def _give_up(self, why: str) -> None:
        self.error = why
        self._event(EventKind.ERROR, f"full field stopped: {why}; the extensometer goes on")
