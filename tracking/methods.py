"""The four methods compared, as knowledge policies: who learns a zone, and who plans with it.

- resilient: a sensing attack reveals the zone to the attacked robot and at once to its whole
  communication group; a comm attack reveals it to the jammed robot only, which tells its
  group when it rejoins. Every robot plans with what it knows.
- individual: a robot learns the zones that attack it and escapes them, but never shares.
  (Estimates are still merged by CI on rejoin: the method withholds zone knowledge only.)
- vanilla: no zone knowledge is ever used; no escape behaviour.
- oracle: every zone known to every robot from step 0 (a bound).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class Method(str, Enum):
    RESILIENT = "resilient"
    INDIVIDUAL = "individual"
    VANILLA = "vanilla"
    ORACLE = "oracle"


@dataclass(frozen=True)
class ZoneKnowledge:
    """Indices of the scenario's zones one robot (or a group) knows."""

    sensing: frozenset[int] = frozenset()
    comm: frozenset[int] = frozenset()

    @classmethod
    def everything(cls, n_sensing: int, n_comm: int) -> "ZoneKnowledge":
        return cls(frozenset(range(n_sensing)), frozenset(range(n_comm)))

    def __or__(self, other: "ZoneKnowledge") -> "ZoneKnowledge":
        return ZoneKnowledge(self.sensing | other.sensing, self.comm | other.comm)

    def with_sensing(self, idx: int) -> "ZoneKnowledge":
        return ZoneKnowledge(self.sensing | {idx}, self.comm)

    def with_comm(self, idx: int) -> "ZoneKnowledge":
        return ZoneKnowledge(self.sensing, self.comm | {idx})

    def __len__(self) -> int:
        return len(self.sensing) + len(self.comm)


@dataclass(frozen=True)
class KnowledgePolicy:
    uses_zones: bool  # plans carry zone constraints at all
    shares: bool  # reveals spread through the group (sensing at once, comm on rejoin)
    all_known: bool  # every zone known from the start

    @classmethod
    def of(cls, method: Method | str) -> "KnowledgePolicy":
        m = Method(method)
        return {
            Method.RESILIENT: cls(uses_zones=True, shares=True, all_known=False),
            Method.INDIVIDUAL: cls(uses_zones=True, shares=False, all_known=False),
            Method.VANILLA: cls(uses_zones=False, shares=False, all_known=False),
            Method.ORACLE: cls(uses_zones=True, shares=True, all_known=True),
        }[m]

    def knows(self, group: ZoneKnowledge, own: ZoneKnowledge) -> ZoneKnowledge:
        """What a member knows after hearing its group's state."""
        return group | own if self.shares else own

    def plans_with(self, known: ZoneKnowledge, n_sensing: int, n_comm: int) -> ZoneKnowledge:
        """The zones a robot's plan carries constraints for."""
        if not self.uses_zones:
            return ZoneKnowledge()
        if self.all_known:
            return ZoneKnowledge.everything(n_sensing, n_comm)
        return known
