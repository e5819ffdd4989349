"""The shared test clock of the simulated rig: host CLOCK_MONOTONIC seconds <-> test seconds.

Every simulated device (camera, UTM) is driven by the same :class:`TestClock`, so the load a
simulated UTM sends and the frame a simulated camera renders at one host instant describe the
same moment of the test. ``time.monotonic()`` is CLOCK_MONOTONIC on Linux, shared by all
processes, so a clock made in one process and sent to another as JSON (``to_dict``) means the
same there.

Test time may run faster than wall time (``speed`` test seconds per wall second): the demo runs
a five-minute test in about a minute.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class TestClock:
    """Linear map between host monotonic time and simulated test time.

    Parameters
    ----------
    t0 : float
        ``time.monotonic()`` at test time 0, s.
    speed : float
        Test seconds per wall second (1.0: real time; the demo runs about 5).
    """

    __test__ = False  # not a pytest test class, whatever its name says

    t0: float
    speed: float = 1.0

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise ValueError(f"TestClock speed must be > 0 test s per wall s, got {self.speed}")

    def test_time(self, host_time: float) -> float:
        """Test time, s, at host monotonic time ``host_time`` (negative before the test starts)."""
        return (host_time - self.t0) * self.speed

    def host_time(self, test_time: float) -> float:
        """Host monotonic time at which the test reaches ``test_time``."""
        return self.t0 + test_time / self.speed

    def now(self) -> float:
        """Test time now."""
        return self.test_time(time.monotonic())

    def to_dict(self) -> dict:
        """Plain JSON-able fields; ``TestClock(**d)`` rebuilds the clock exactly."""
        return asdict(self)

    @classmethod
    def start_now(cls, speed: float = 1.0, *, lead_s: float = 0.0) -> "TestClock":
        """A clock whose test time 0 is ``lead_s`` wall seconds from now.

        A positive ``lead_s`` gives the other processes of the rig time to start before the
        specimen begins to load.
        """
        if lead_s < 0:
            raise ValueError(f"lead_s must be >= 0 wall seconds, got {lead_s}")
        return cls(t0=time.monotonic() + lead_s, speed=speed)
