"""The simulated world: target truth, hidden danger zones and seeded attacks.

Pure: it is fed robot positions and returns each robot's attack status for the step. The
Zenoh world process and the in-memory run both drive this one object, so the two transports
see the same attacks for the same seed.

Random streams (each its own generator, so one never shifts another): attacks
`default_rng([seed, 1])`, target motion `default_rng([seed, 2])`. Every step draws one
uniform per (robot, zone) in robot-then-zone order, attacked or not, dead or alive, so the
sequence of draws never depends on what happened.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tracking.dynamics import step_target
from tracking.events import Event
from tracking.scenario import Scenario
from tracking.zones import attack_field, attack_probability, jammed_by_ratio, recovered

ATTACK_STREAM = 1
TARGET_STREAM = 2


@dataclass(frozen=True)
class AttackVerdict:
    """What the world did to one robot at one step (the wire message
    `transport.messages.RobotStatus` is made from it)."""

    robot: int
    sensing_attacked: bool
    comm_jammed: bool
    new_sensing: tuple[int, ...] = ()  # zones whose sensing attack hit it this step
    new_comm: tuple[int, ...] = ()  # zones that comm-attacked (or ratio-jammed) it this step
    sensing_recovered: bool = False
    comm_recovered: bool = False


@dataclass
class _Condition:
    sensing_attacked: bool = False
    comm_jammed: bool = False


@dataclass
class World:
    scenario: Scenario
    seed: int
    targets: np.ndarray = field(init=False)
    _attack_rng: np.random.Generator = field(init=False, repr=False)
    _target_rng: np.random.Generator = field(init=False, repr=False)
    _cond: list[_Condition] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.targets = np.array([t.start for t in self.scenario.targets], float)
        self._attack_rng = np.random.default_rng([self.seed, ATTACK_STREAM])
        self._target_rng = np.random.default_rng([self.seed, TARGET_STREAM])
        self._cond = [_Condition() for _ in self.scenario.robots]

    def attack(self, positions: np.ndarray, alive: np.ndarray | None = None) -> list[AttackVerdict]:
        """Draw this step's attacks at `positions` (M×2) and apply the recovery rule."""
        sc = self.scenario
        m = len(sc.robots)
        alive = np.ones(m, bool) if alive is None else np.asarray(alive, bool)
        draws = self._attack_rng.random((m, len(sc.sensing_zones) + len(sc.comm_zones)))
        # c*_i uses the group as it stood before this step's attacks: robots alive and not
        # jammed, the teammates i could still be talking to.
        connected = [i for i in range(m) if alive[i] and not self._cond[i].comm_jammed]
        out = []
        for i in range(m):
            x = positions[i]
            if not alive[i]:
                out.append(AttackVerdict(i, False, False))
                continue
            new_s = tuple(
                l for l, z in enumerate(sc.sensing_zones)
                if draws[i, l] < attack_probability(x, z, sc.dt, sc.attack.period))
            c_star = max((math.dist(x, positions[o]) for o in connected if o != i), default=0.0)
            ns = len(sc.sensing_zones)
            new_c = tuple(
                k for k, z in enumerate(sc.comm_zones)
                if draws[i, ns + k] < attack_probability(x, z, sc.dt, sc.attack.period)
                or jammed_by_ratio(x, z, c_star))
            cond = self._cond[i]
            eps = sc.attack.recover_eps
            s_rec = (cond.sensing_attacked and not new_s
                     and recovered(x, sc.sensing_zones, eps))
            c_rec = (cond.comm_jammed and not new_c
                     and recovered(x, sc.comm_zones, eps))
            cond.sensing_attacked = bool(new_s) or (cond.sensing_attacked and not s_rec)
            cond.comm_jammed = bool(new_c) or (cond.comm_jammed and not c_rec)
            out.append(AttackVerdict(i, cond.sensing_attacked, cond.comm_jammed, new_s, new_c,
                                   s_rec, c_rec))
        return out

    def advance_targets(self) -> None:
        sc = self.scenario
        self.targets = np.array([
            step_target(p, t.velocity, sc.dt, t.motion, t.sigma, self._target_rng)
            for p, t in zip(self.targets, sc.targets)])

    def inside_any_zone(self, x: np.ndarray) -> bool:
        """Inside = where the attack field is at or above the recovery threshold, the region
        a robot cannot recover in."""
        eps = self.scenario.attack.recover_eps
        zones = (*self.scenario.sensing_zones, *self.scenario.comm_zones)
        return any(attack_field(x, z.mean, z.cov) >= eps for z in zones)


def recovery_events(step: int, statuses: list[AttackVerdict]) -> list[Event]:
    """The world's own events: recoveries (attacks are reported by the robots they hit)."""
    out = []
    for s in statuses:
        if s.sensing_recovered:
            out.append(Event(step, s.robot, "sensing_recover"))
        if s.comm_recovered:
            out.append(Event(step, s.robot, "comm_recover"))
    return out
