"""Events of a run, as recorded in metrics.json `events[]`."""

from __future__ import annotations

from dataclasses import dataclass, field

KINDS = ("sensing_attack", "comm_attack", "sensing_recover", "comm_recover", "zone_known",
         "leader", "merge", "fault")


@dataclass(frozen=True)
class Event:
    step: int
    robot: int
    kind: str
    detail: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"step": self.step, "robot": self.robot, "kind": self.kind, **self.detail}
