"""Turn what a coordinator or a lone robot knows into the planner's parameters.

The group plan, the jammed single-robot plan and the escape-only plan are one CasADi
problem family; they differ only in the parameters built here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np

from .ekf import Estimate
from .methods import ZoneKnowledge
from .planner import PlanInput, PlanShape, Weights
from .scenario import Scenario
from .zones import recovery_coefficient, risk_for_coefficient

# Margin over the recovery ellipse, so a lone robot settles clearly outside it.
RECOVERY_CUSHION = 1.05


def shape_for(scenario: Scenario, robots: int) -> PlanShape:
    return PlanShape(robots=robots, targets=len(scenario.targets),
                     sensing_slots=len(scenario.sensing_zones),
                     comm_slots=len(scenario.comm_zones), horizon=scenario.planner.horizon)


def _weights(scenario: Scenario, escape: bool) -> Weights:
    """Escaping drops the trace term: least effort out of the zone."""
    w = scenario.planner.weights
    return replace(w, trace=0.0) if escape else w


def plan_input(scenario: Scenario, robot_ids: Sequence[int], positions: Mapping[int, np.ndarray],
               active: Sequence[int], can_sense: Mapping[int, bool], prior: Estimate,
               knowledge: Mapping[int, ZoneKnowledge], *, single: bool = False,
               escape: bool = False, assignment: np.ndarray | None = None) -> PlanInput:
    """Parameters for planning `robot_ids` (the planner's rows, in order).

    `prior` is the estimate predicted to the next step (P + Q); `knowledge[i]` holds the
    zones robot i plans around. Rows of robots not in `active` are held still.
    `assignment`: rows for `robot_ids` (default the scenario's, see tracking.assignment).
    """
    ids = list(robot_ids)
    act = np.array([i in set(active) for i in ids])
    sens_mask = np.array([[l in knowledge[i].sensing for l in range(len(scenario.sensing_zones))]
                          for i in ids], bool).reshape(len(ids), -1)
    comm_mask = np.array([[k in knowledge[i].comm for k in range(len(scenario.comm_zones))]
                          for i in ids], bool).reshape(len(ids), -1)
    pl = scenario.planner
    return PlanInput(
        positions=np.array([positions[i] for i in ids], float).reshape(len(ids), 2),
        u_max=np.array([scenario.robots[i].u_max for i in ids], float),
        bounds=scenario.bounds.as_tuple(),
        active=act,
        can_sense=np.array([bool(can_sense.get(i, False)) for i in ids]),
        assignment=(np.array([scenario.assignment[i] for i in ids], float)
                    if assignment is None else np.asarray(assignment, float)),
        target_means=prior.means,
        target_prior_covs=prior.covs,
        sensing_zones=list(scenario.sensing_zones),
        comm_zones=list(scenario.comm_zones),
        sensing_mask=sens_mask,
        comm_mask=comm_mask,
        eps_sensing=_blind_risk(scenario, [i for i, a in zip(ids, act)
                                            if a and not can_sense.get(i, False)], knowledge),
        eps_comm=_lone_risk(scenario, ids, knowledge) if single else pl.eps_comm,
        weights=_weights(scenario, escape),
        use_c_star=not single,
        process_noise=scenario.estimator.Q,
    )


def _risk_that_recovers(eps: float, zones, recover_eps: float) -> float:
    """`eps`, or the stricter risk whose chance margin clears every one of `zones`' regions
    where the field stays at or above `recover_eps`.

    An attacked robot recovers only once the field drops below recover_eps, and one that
    gains nothing from moving (jammed and alone, or blind) rests where the margin leaves it:
    a margin short of that region keeps it attacked for good."""
    needed = max((recovery_coefficient(z.cov, recover_eps) for z in zones), default=0.0)
    return min(eps, risk_for_coefficient(RECOVERY_CUSHION * needed)) if needed > 0 else eps


def _blind_risk(scenario: Scenario, blind, knowledge: Mapping[int, ZoneKnowledge]) -> float:
    """ε1 of a plan: `eps_sensing`, made stricter while a robot of it is blind (sensing-
    attacked), for the sensing zones it knows.

    A blind robot adds nothing to the trace term; a zone of cov 0.1 with ε1 = 0.05 and
    recover_eps 0.15 has a 0.62 m margin against a 0.69 m recovery radius, and three escorts
    of a convoy sat blind at it for the rest of the run. ε1 is one number per plan, so the
    group's other robots keep the wider margin too until the blind one recovers.
    """
    zones = [scenario.sensing_zones[l] for i in blind for l in knowledge[i].sensing]
    return _risk_that_recovers(scenario.planner.eps_sensing, zones, scenario.attack.recover_eps)


def _lone_risk(scenario: Scenario, ids, knowledge: Mapping[int, ZoneKnowledge]) -> float:
    """ε2 of the lone robot's plan: `eps_comm_single`, made stricter for the comm zones it
    knows (comm2 with ε = 0.1: κσ = 0.70 m against a 0.77 m recovery radius, the robot sat
    there jammed for the rest of the run)."""
    zones = [scenario.comm_zones[k] for i in ids for k in knowledge[i].comm]
    return _risk_that_recovers(scenario.planner.eps_comm_single, zones,
                               scenario.attack.recover_eps)
