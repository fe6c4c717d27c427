"""What a robot process needs from the machine it drives: the Backend protocol.

The simulated physics loop (sim_backend) and the Crazyflie gateway client (hardware) both
implement it, so the agent is the same code in simulation and in flight.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from tracking.ekf import Reading


class Backend(Protocol):
    def pose(self) -> np.ndarray:
        """Current position (2,), metres, world frame."""

    def measurements(self, targets: np.ndarray, sensing_ok: bool,
                     extra: tuple[int, ...] = ()) -> list[Reading]:
        """Range/bearing readings of the robot's assigned targets and of the `extra` ones
        its coordinator handed it (a dead robot's); none when attacked.

        `targets` is the truth (simulation) or the pose feed (hardware) the readings are
        synthesised from.
        """

    def apply(self, command: np.ndarray) -> None:
        """Drive at velocity `command` (2,) for one control period."""

    def close(self) -> None: ...
