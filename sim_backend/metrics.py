"""Ground-truth metrics of a run, in the shape of DESIGN.md's metrics.json.

The referee sees the truth (from the world) and each robot's per-step report; it computes
everything else. Both transports feed it the same reports, so their metrics agree.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tracking.events import Event, canonical

if TYPE_CHECKING:
    from agents.robot_core import StepReport


def team_report(reports: dict[int, "StepReport"]) -> "StepReport":
    """The report holding the estimate of the largest communication group (the paper's
    R^c): its coordinator's, or a member's when the coordinator itself was outside its
    group this step (wall clock: jammed while its deputy stood in for it, or its report
    late). A jammed robot planning alone is outside every group, as in the paper; its own
    estimate is in per_robot. Ties between groups (a partition) go to the best-informed
    estimate (lowest trace), then the lowest id; with no group at all, the best-informed
    lone robot stands for the team.

    (Counting only groups whose coordinator reported leading itself took the jammed
    coordinator's lone estimate for its 15 members' at 16 × 16: a trace of 2.28 for 1.08.)"""
    groups: dict[int, list[int]] = {}
    for i, r in reports.items():
        if r.leader >= 0:
            groups.setdefault(r.leader, []).append(i)

    def trace(i: int) -> float:
        return reports[i].estimate.total_trace()

    def holder(h: int) -> int:
        """Who speaks for group h: its coordinator, else its best-informed member."""
        if h in reports and reports[h].leader == h:
            return h
        return min(groups[h], key=lambda i: (trace(i), i))

    if not groups:
        return reports[min(reports, key=lambda i: (trace(i), i))]
    best = min(groups, key=lambda h: (-len(groups[h]), trace(holder(h)), h))
    return reports[holder(best)]


def _stats(values) -> dict:
    a = np.asarray(values, float)
    if not a.size:
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max())}


@dataclass
class MetricsRecorder:
    scenario: str
    method: str
    seed: int
    dt: float
    steps: int
    robots: list[int]
    trace: list[float] = field(default_factory=list)
    mse: list[float] = field(default_factory=list)
    nees: list[float] = field(default_factory=list)
    team_leader: list[int] = field(default_factory=list)
    # The simulated radio's groups at each step (live robots that can reach each other),
    # what a fault campaign checks the team's coordinators against.
    radio_groups: list[list[list[int]]] = field(default_factory=list)
    per_robot_trace: dict[int, list[float]] = field(default_factory=dict)
    per_robot_mode: dict[int, list[str]] = field(default_factory=dict)
    per_robot_leader: dict[int, list[int]] = field(default_factory=dict)
    per_robot_term: dict[int, list[int]] = field(default_factory=dict)
    # its own solve per step, ms (0: it did not plan; None: no report): which solve was slow when
    per_robot_solve: dict[int, list] = field(default_factory=dict)
    positions: dict[int, list[list[float]]] = field(default_factory=dict)
    targets: list[list[list[float]]] = field(default_factory=list)
    estimates: list[list[list[float]]] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    solve_ms: list[float] = field(default_factory=list)
    plan_age_max_steps: int = 0
    time_in_zones_steps: int = 0
    messages_rejected: int = 0
    messages_rejected_by_reason: dict[str, int] = field(default_factory=dict)
    # Why the world ended before its last step ("" when it did not), in one line.
    ended_early: str = ""
    # Lockstep: reports whose position differed from where the world moved the robot by its
    # plan (sim_backend/moves.py); 0 unless a member ignored its plan.
    moves_corrected: int = 0
    source: str = ""  # the scenario file, for reports that need its zones
    step_ms: list[float] = field(default_factory=list)  # wall time of each step (timing only)
    # Wall clock: reports of live robots that came after the next tick, or never.
    late_reports: dict[int, int] = field(default_factory=dict)
    startup_s: float | None = None  # `rtt run` to the first step (launched runs)
    # Wall clock: how far the world's ticks were behind real time at the end and at most.
    clock_slip_s: float = 0.0
    clock_slip_max_s: float = 0.0
    # Every fault of the run when it fired: {spec, step, t, robot} (robot: whom it hit, the
    # coordinator of the largest group for `leader`; None for a partition).
    faults_fired: list[dict] = field(default_factory=list)

    def record_step(self, truth: np.ndarray, reports: dict[int, "StepReport"],
                    positions: dict[int, np.ndarray], inside_zones: int,
                    world_events: list[Event] = (), groups=None) -> None:
        self.targets.append(np.asarray(truth, float).tolist())
        self.radio_groups.append([[int(i) for i in g] for g in (groups or [])])
        if reports:
            team = team_report(reports)
            est = team.estimate
            self.trace.append(est.total_trace())
            self.mse.append(est.mse(truth))
            self.nees.append(est.nees(truth))
            self.team_leader.append(team.leader)
            self.estimates.append(est.means.tolist())
        else:  # nobody left to report: the step happened, tracking did not
            for series in (self.trace, self.mse, self.nees, self.estimates):
                series.append(None)
            self.team_leader.append(-1)
        self.time_in_zones_steps += inside_zones
        self.events.extend(world_events)
        for i in self.robots:
            r = reports.get(i)
            self.per_robot_trace.setdefault(i, []).append(
                r.estimate.total_trace() if r else None)
            self.per_robot_mode.setdefault(i, []).append(r.mode if r else "dead")
            self.per_robot_leader.setdefault(i, []).append(r.leader if r else -1)
            self.per_robot_term.setdefault(i, []).append(r.term if r else -1)
            self.per_robot_solve.setdefault(i, []).append(round(r.solve_ms, 2) if r else None)
            if i in positions:
                self.positions.setdefault(i, []).append(np.asarray(positions[i]).tolist())
            if r:
                self.events.extend(r.events)
                self.plan_age_max_steps = max(self.plan_age_max_steps, r.plan_age_steps)
                if r.solve_ms > 0:
                    self.solve_ms.append(r.solve_ms)

    @property
    def steps_completed(self) -> int:
        return sum(x is not None for x in self.trace)

    @property
    def leader_changes(self) -> int:
        """Times the coordinator of the largest group changed hands (steps where that
        group is a lone robot, −1, do not count as a coordinator)."""
        led = [l for l in self.team_leader if l >= 0]
        return sum(a != b for a, b in zip(led, led[1:]))

    def to_dict(self) -> dict:
        stats = _stats(self.solve_ms)
        return {
            "scenario": self.scenario,
            "scenario_source": self.source,
            "method": self.method,
            "seed": self.seed,
            "dt": self.dt,
            "steps": self.steps,
            "steps_completed": self.steps_completed,
            "trace": self.trace,
            "mse": self.mse,
            "nees": self.nees,
            "per_robot": {str(i): {"trace": self.per_robot_trace.get(i, []),
                                   "mode": self.per_robot_mode.get(i, []),
                                   "leader": self.per_robot_leader.get(i, []),
                                   "term": self.per_robot_term.get(i, []),
                                   "solve_ms": self.per_robot_solve.get(i, []),
                                   "position": self.positions.get(i, [])}
                          for i in self.robots},
            "team_leader": self.team_leader,
            "radio_groups": self.radio_groups,
            "targets": self.targets,
            "estimates": self.estimates,
            "events": [e.to_dict() for e in canonical(self.events)],
            "solve_ms": stats,
            "plan_age_max_steps": self.plan_age_max_steps,
            "leader_changes": self.leader_changes,
            "time_in_zones_steps": self.time_in_zones_steps,
            "messages_rejected": self.messages_rejected,
            "messages_rejected_by_reason": dict(sorted(self.messages_rejected_by_reason.items())),
            "ended_early": self.ended_early,
            "moves_corrected": self.moves_corrected,
            "step_ms": dict(_stats(self.step_ms), series=self.step_ms),
            "deadlines_missed": self.deadlines_missed(),
            "clock_slip_s": {"end": round(self.clock_slip_s, 4),
                             "max": round(self.clock_slip_max_s, 4)},
            "faults_fired": self.faults_fired,
            **({"startup_s": self.startup_s} if self.startup_s is not None else {}),
        }

    def deadlines_missed(self) -> dict[str, int]:
        """Per robot: steps it planned alone because its coordinator's plan was not there in
        time (`local`), plus steps whose report came after the next tick or never came
        while the robot was alive (a robot that fell behind skips steps)."""
        return {str(i): self.per_robot_mode.get(i, []).count("local")
                + self.late_reports.get(i, 0) for i in self.robots}

    def write(self, out_dir: str | Path) -> Path:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        path = out / "metrics.json"
        path.write_text(json.dumps(self.to_dict()))
        return path
