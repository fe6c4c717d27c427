"""The weights of the planner's objective: one type for the scenario file and the solver."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Weights:
    """w2 (control effort), w1 (trace), w3 and w4 (slack of sensing and comm margins)."""

    control: float = 0.05
    trace: float = 10.0
    sensing_slack: float = 100.0
    comm_slack: float = 100.0
