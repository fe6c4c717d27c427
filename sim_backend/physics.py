"""The simulated robot: first-order dynamics and a range/bearing sensor with its own noise."""

from __future__ import annotations

import numpy as np

from tracking.dynamics import step_robot
from tracking.ekf import Reading
from tracking.scenario import Scenario
from tracking.sensor import measure

SENSOR_STREAM = 3


class SimRobot:
    """Implements agents.backend.Backend for one robot of a scenario.

    Sensor noise comes from `default_rng([seed, 3, robot_id])`: one stream per robot, so a
    robot's readings do not depend on which process (or transport) simulates the others.
    """

    def __init__(self, scenario: Scenario, robot_id: int, seed: int):
        self.sc = scenario
        self.id = robot_id
        spec = scenario.robots[robot_id]
        self.u_max = spec.u_max
        self._x = np.array(spec.start, float)
        self._assigned = [j for j, a in enumerate(scenario.assignment[robot_id]) if a]
        self._rng = np.random.default_rng([seed, SENSOR_STREAM, robot_id])

    def pose(self) -> np.ndarray:
        return self._x.copy()

    def measurements(self, targets: np.ndarray, sensing_ok: bool,
                     extra: tuple[int, ...] = ()) -> list[Reading]:
        if not sensing_ok:
            return []
        pos = (float(self._x[0]), float(self._x[1]))
        out = []
        for j in sorted(set(self._assigned).union(extra)):
            z = measure(self._x, targets[j], self.sc.sensor, self._rng)
            out.append(Reading(self.id, j, pos, (float(z[0]), float(z[1]))))
        return out

    def apply(self, command: np.ndarray) -> None:
        self._x = step_robot(self._x, command, self.sc.dt, self.u_max, self.sc.bounds.as_tuple())

    def close(self) -> None:
        pass
