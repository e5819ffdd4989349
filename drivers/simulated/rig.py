"""The simulated tensile rig: one seeded test model and one test clock behind every sim:// device.

The camera (``sim://tensile``) and the UTM (``sim://utm``) of one run must describe the same
test at the same instant, so they are made from one :class:`SimulatedRig`.
"""
from __future__ import annotations

from dataclasses import dataclass

from drivers.simulated.clock import TestClock
from drivers.simulated.tensile import TensileTestModel


@dataclass(frozen=True)
class SimulatedRig:
    model: TensileTestModel
    clock: TestClock

    @classmethod
    def start(cls, *, seed: int = 0, speed: float = 5.0, lead_s: float = 2.0,
              overrides: dict | None = None) -> "SimulatedRig":
        """A rig whose test starts ``lead_s`` wall seconds from now (time to open the devices)."""
        fields = dict(overrides or {})
        fields.setdefault("seed", seed)
        try:
            model = TensileTestModel(**fields)
        except TypeError as err:
            raise ValueError(f"simulation.model has an unknown field: {err}; see "
                             "drivers/simulated/tensile.py TensileTestModel for the fields") from None
        return cls(model=model, clock=TestClock.start_now(speed, lead_s=lead_s))

    def describe(self) -> dict:
        return {"model": self.model.to_dict(), "clock": self.clock.to_dict()}
