"""What the extensometer's marks go through in a run, said as it happens and counted: a mark
measured from part of its band (a grip, a marker line or glare took some subsets), a mark lost,
and its return. On a real test this is what decides whether a strain curve can be trusted;
before, a mark lost for 99 of 103 frames left nothing in the events or the summary.

Only changes are said (whole -> partial -> lost and back), not every frame's count: a band that
flickers between 17 and 18 of 21 subsets is one event, not hundreds.

A jump of the specimen between two analysed frames (a grip slipping: tens of pixels at once) is
said too, with the strain's change across it: the tracker re-acquires the marks, and a strain
that jumps with them is not to be trusted without a look at those frames.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from daemon.events import EventKind
from dic_core.extensometer_reading import ExtensometerReading, ExtensometerStatus as S

__all__ = ["ExtensometerWatch", "MarkState"]


class MarkState(enum.Enum):
    WHOLE = "whole"
    PARTIAL = "partial"
    LOST = "lost"


@dataclass
class ExtensometerWatch:
    """Feed it every analysed frame's reading (:meth:`see`); it returns the events to log.

    ``band_sizes``: the subsets of mark A's and mark B's bands (None: single subsets).
    """

    band_sizes: tuple[int, int] | None = None
    #: the marks moving together by more than this between two analysed frames is a jump, px
    jump_px: float = 10.0
    frames: int = 0
    jumps: int = 0
    _last: tuple[int, np.ndarray, float | None] | None = field(default=None, repr=False)
    frames_with_strain: int = 0
    #: frames in which each mark (A, B) was measured from part of its band / was lost
    frames_partial: list[int] = field(default_factory=lambda: [0, 0])
    frames_lost: list[int] = field(default_factory=lambda: [0, 0])
    _state: list[MarkState] = field(default_factory=lambda: [MarkState.WHOLE, MarkState.WHOLE])

    def see(self, frame: int, reading: ExtensometerReading | None) -> list[tuple[EventKind, str]]:
        if reading is None:
            return []
        self.frames += 1
        self.frames_with_strain += reading.strain is not None
        jump = self._jump(frame, reading)
        used = reading.band_points_used
        lost = (reading.status in (S.MARK_A_LOST, S.BOTH_MARKS_LOST),
                reading.status in (S.MARK_B_LOST, S.BOTH_MARKS_LOST))
        events = []
        for i, name in enumerate("AB"):
            total = used_n = None
            if used is not None and self.band_sizes is not None:
                used_n, total = used[i], self.band_sizes[i]
            state = (MarkState.LOST if lost[i] else
                     MarkState.PARTIAL if total is not None and used_n < total else MarkState.WHOLE)
            if state is MarkState.PARTIAL:
                self.frames_partial[i] += 1
            if state is MarkState.LOST:
                self.frames_lost[i] += 1
            if state is self._state[i]:
                continue
            before, self._state[i] = self._state[i], state
            of = f"{used_n} of {total} subsets" if total is not None else "its subset"
            if state is MarkState.LOST:
                events.append((EventKind.WARNING, f"extensometer: mark {name} lost at frame "
                               f"{frame} ({of} converged): no strain until it is back"))
            elif state is MarkState.PARTIAL:
                events.append((EventKind.WARNING, f"extensometer: mark {name} measured from {of} "
                               f"of its band from frame {frame} (the rest did not converge); the "
                               "strain goes on, with the larger uncertainty it states"))
            elif before is MarkState.LOST:
                events.append((EventKind.REFERENCE, f"extensometer: mark {name} back at frame "
                               f"{frame}"))
            else:
                events.append((EventKind.REFERENCE, f"extensometer: mark {name}'s whole band "
                               f"converges again from frame {frame}"))
        return ([jump] if jump else []) + events

    def _jump(self, frame: int, reading: ExtensometerReading) -> tuple[EventKind, str] | None:
        """The specimen's jump since the last frame with both marks, if it moved more than
        ``jump_px`` as a whole."""
        if reading.strain is None:
            return None
        centre = 0.5 * (np.asarray(reading.current_a) + np.asarray(reading.current_b))
        last, self._last = self._last, (frame, centre, reading.strain)
        if last is None:
            return None
        moved = float(np.hypot(*(centre - last[1])))
        if moved <= self.jump_px:
            return None
        self.jumps += 1
        change = "" if last[2] is None else \
            f"; the strain changed by {100 * (reading.strain - last[2]):+.3f} % across it"
        return (EventKind.WARNING, f"extensometer: the specimen jumped {moved:.1f} px between "
                f"frames {last[0]} and {frame} (a grip slipping?) and was found again{change}: "
                "check those frames before trusting the strain across the jump")

    def summary(self) -> str | None:
        """One line for the run's summary; None when every frame had both marks whole."""
        if self.frames == 0 or (self.frames_with_strain == self.frames
                                and not any(self.frames_partial) and not self.jumps):
            return None
        parts = [f"a strain in {self.frames_with_strain} of {self.frames} analysed frames"]
        if self.jumps:
            parts.append(f"{self.jumps} jump(s) of the specimen (see the events)")
        for i, name in enumerate("AB"):
            if self.frames_lost[i]:
                parts.append(f"mark {name} lost in {self.frames_lost[i]}")
            if self.frames_partial[i]:
                parts.append(f"mark {name} on part of its band in {self.frames_partial[i]}")
        return ", ".join(parts)
