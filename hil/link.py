"""The vehicle interface the autonomy drives: one control period at a time.

``minefish run`` drives :class:`InProcessLink` (the simulator in the same process);
the MAVLink bridge and log replay provide the same interface, so the autonomy cannot
tell them apart. Each :meth:`VehicleLink.step` sends one :class:`ThrusterCommand` and
returns every message the vehicle produced during that control period, in time order
(ground truth included, for logging and scoring only).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from hil.messages import Message, ThrusterCommand
from hil.simulator import Simulator

FloatArray = NDArray[np.float64]


class VehicleLink(Protocol):
    """What the autonomy needs from a vehicle, real, simulated or replayed."""

    @property
    def now_ns(self) -> int:
        """Sim time of the end of the last control period."""
        ...

    def step(self, command: ThrusterCommand) -> list[Message]:
        """Apply ``command`` for one control period; the messages of that period."""
        ...

    def close(self) -> None:
        """Release the link (sockets, files); idempotent."""
        ...


class InProcessLink:
    """The simulator in this process: exact, float64 all the way."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim

    @property
    def now_ns(self) -> int:
        return self.sim.clock.now_ns

    def step(self, command: ThrusterCommand) -> list[Message]:
        return self.sim.step(command)

    def close(self) -> None:
        return None
