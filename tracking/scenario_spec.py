"""The typed description of one experiment (the contract of SCENARIOS.md): what every other
module trusts without re-checking. `tracking.scenario_parse` builds it from a file,
`tracking.scenario` is where callers get it.

Pure: numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tracking.sensor import SensorModel
from tracking.weights import Weights
from tracking.zones import CommZone, SensingZone

MOTIONS = ("linear", "random_walk")
# The measurement update (tracking.ekf.update): iekf, the default, tracks best in the bench;
# iplf is consistent per update at close range but pessimistic over a run with the paper's
# Q (docs/results.md, "Filters"); ekf is the paper's single linearisation.
FILTERS = ("iekf", "iplf", "ekf")
# The longest planner look-ahead a scenario or --horizon may ask for: the plan's QP grows
# with it (2 × robots × horizon controls, dense), and at 20 a 4 × 4 plan is already 160.
MAX_HORIZON = 20
DEFAULT_TARGET_SIGMA = 0.1


# ---------------------------------------------------------------------------------------
# Types
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Bounds:
    x: tuple[float, float]
    y: tuple[float, float]

    def contains(self, p) -> bool:
        return self.x[0] <= p[0] <= self.x[1] and self.y[0] <= p[1] <= self.y[1]

    def as_tuple(self) -> tuple[tuple[float, float], tuple[float, float]]:
        return (self.x, self.y)


@dataclass(frozen=True)
class RobotSpec:
    id: int
    start: tuple[float, float]
    u_max: float


@dataclass(frozen=True)
class TargetSpec:
    id: int
    start: tuple[float, float]
    velocity: tuple[float, float]
    motion: str  # 'linear' | 'random_walk'
    # Random-walk speed noise (m/s): position += dt*velocity + sqrt(dt)*sigma*N(0, I).
    # Kept for linear targets too, where it is ignored, so a file round-trips unchanged.
    sigma: float = DEFAULT_TARGET_SIGMA


@dataclass(frozen=True)
class EstimatorSpec:
    Q: float = 0.05
    P0: float = 0.2
    filter: str = FILTERS[0]


PlannerWeights = Weights  # the scenario's `planner.weights`, as the planner takes them


@dataclass(frozen=True)
class PlannerSpec:
    weights: PlannerWeights = field(default_factory=PlannerWeights)
    eps_sensing: float = 0.1
    eps_comm: float = 0.2
    eps_comm_single: float = 0.05
    # SQP iterations per control step; None: `iteration_budget` of the problem's size.
    max_iter: int | None = None
    # A coordinator gives a dead robot's targets to its group (tracking.assignment);
    # False keeps the paper's fixed assignment.
    reassign_lost: bool = True
    # Control steps every plan looks ahead: 1 is the paper's one-step planner;
    # more is the receding-horizon planner (tracking.planner_horizon).
    horizon: int = 1


@dataclass(frozen=True)
class AttackSpec:
    period: float
    recover_eps: float


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    dt: float
    steps: int
    seed: int
    bounds: Bounds
    u_max: float
    robots: tuple[RobotSpec, ...]
    targets: tuple[TargetSpec, ...]
    assignment: tuple[tuple[int, ...], ...]  # rows = robots, columns = targets, 0/1
    sensor: SensorModel
    estimator: EstimatorSpec
    planner: PlannerSpec
    sensing_zones: tuple[SensingZone, ...]
    comm_zones: tuple[CommZone, ...]
    attack: AttackSpec
    faults: tuple[str, ...] = ()
    source: str = ""  # the file it came from, or whatever the caller of parse_scenario named

    @property
    def n_robots(self) -> int:
        return len(self.robots)

    @property
    def n_targets(self) -> int:
        return len(self.targets)

    def assignment_array(self) -> np.ndarray:
        return np.array(self.assignment, dtype=int).reshape(self.n_robots, self.n_targets)


class ScenarioError(Exception):
    """One problem with one scenario: `str(e) == f"{file}: {field}: {problem}"`."""

    def __init__(self, file: str, field: str, problem: str):
        self.file = str(file)
        self.field = field
        self.problem = problem
        super().__init__(f"{self.file}: {field}: {problem}")
