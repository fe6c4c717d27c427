"""Events of a run, as recorded in metrics.json `events[]`."""

from __future__ import annotations

from dataclasses import dataclass

KINDS = ("sensing_attack", "comm_attack", "sensing_recover", "comm_recover", "zone_known",
         "leader", "merge", "fault")

# What `value` means for the kinds that carry one.
_VALUE_NAME = {"leader": "term", "merge": "leader"}


@dataclass(frozen=True, order=True)
class Event:
    step: int
    robot: int
    kind: str
    # What the event is about: the zone ("sensing0", "comm1", …) of a zone event, the
    # fault's kind ("kill", "freeze", …) of a fault, else "".
    detail: str = ""
    value: int = -1  # leader: the term; merge: the coordinator that merged; else −1

    def to_dict(self) -> dict:
        d = {"step": self.step, "robot": self.robot, "kind": self.kind}
        if self.detail:
            d["fault" if self.kind == "fault" else "zone"] = self.detail
        if self.value >= 0:
            d[_VALUE_NAME.get(self.kind, "value")] = self.value
        return d


def canonical(events) -> list[Event]:
    """One order for a run's events, whichever process or transport produced them."""
    return sorted(set(events), key=lambda e: (e.step, e.robot, KINDS.index(e.kind), e.detail,
                                              e.value))


def sensing_zone(l: int) -> str:
    return f"sensing{l}"


def comm_zone(k: int) -> str:
    return f"comm{k}"


def zone_names(knowledge) -> list[str]:
    """A `ZoneKnowledge` (indices) as zone names."""
    return ([sensing_zone(l) for l in sorted(knowledge.sensing)]
            + [comm_zone(k) for k in sorted(knowledge.comm)])
