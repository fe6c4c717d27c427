"""Ground-truth metrics of a run, in the shape of DESIGN.md's metrics.json."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tracking.ekf import Estimate
from tracking.events import Event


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
    per_robot_trace: dict[int, list[float]] = field(default_factory=dict)
    per_robot_mode: dict[int, list[str]] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    solve_ms: list[float] = field(default_factory=list)
    plan_age_max_steps: int = 0
    leader_changes: int = 0
    time_in_zones_steps: int = 0
    messages_rejected: int = 0
    positions: dict[int, list[list[float]]] = field(default_factory=dict)
    targets: list[list[list[float]]] = field(default_factory=list)
    estimates: list[list[list[float]]] = field(default_factory=list)

    def record_step(self, team: Estimate, truth: np.ndarray, robot_traces: dict[int, float],
                    modes: dict[int, str], positions: dict[int, np.ndarray]) -> None:
        """One step: `team` is the estimate of the largest group."""
        self.trace.append(team.total_trace())
        self.mse.append(team.mse(truth))
        self.nees.append(team.nees(truth))
        self.targets.append(np.asarray(truth, float).tolist())
        self.estimates.append(team.means.tolist())
        for i in self.robots:
            self.per_robot_trace.setdefault(i, []).append(robot_traces.get(i, float("nan")))
            self.per_robot_mode.setdefault(i, []).append(modes.get(i, "dead"))
            if i in positions:
                self.positions.setdefault(i, []).append(np.asarray(positions[i]).tolist())

    @property
    def steps_completed(self) -> int:
        return len(self.trace)

    def to_dict(self) -> dict:
        solve = np.asarray(self.solve_ms, float)
        stats = ({"median": float(np.median(solve)), "p95": float(np.percentile(solve, 95)),
                  "max": float(solve.max())} if solve.size else
                 {"median": None, "p95": None, "max": None})
        return {
            "scenario": self.scenario,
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
                                   "position": self.positions.get(i, [])}
                          for i in self.robots},
            "targets": self.targets,
            "estimates": self.estimates,
            "events": [e.to_dict() for e in self.events],
            "solve_ms": stats,
            "plan_age_max_steps": self.plan_age_max_steps,
            "leader_changes": self.leader_changes,
            "time_in_zones_steps": self.time_in_zones_steps,
            "messages_rejected": self.messages_rejected,
        }

    def write(self, out_dir: str | Path) -> Path:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        path = out / "metrics.json"
        path.write_text(json.dumps(self.to_dict(), allow_nan=True))
        return path
