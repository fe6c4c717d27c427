"""Who plans a communication group's step, without I/O.

One rule for every clock (lockstep, in memory, and — from what it heard — wall clock):

- **The freshest lead.** The lowest id among the members whose group state is the newest
  plans (and opens a term when its view changed). As in Raft, only an up-to-date member may
  lead: a robot back from local mode holds a stale group state, so it serves one step as a
  member (its estimate merged by CI), receives the current state, and only then takes over.
- **A short absence is stood in for, not replaced.** When the coordinator that owns the
  freshest state's term is alive but not in the group or not fresh (jammed, cut, frozen,
  or back with a stale state), and it planned within the last `TAKEOVER_STEPS` steps, the
  lowest other fresh member (its deputy) plans the group under that coordinator's term.
  No term opens and nobody's leader changes. After `TAKEOVER_STEPS` steps without a plan of
  its own, or at once when it is dead, the freshest-lead rule elects a successor.

Why the second rule: a coordinator jammed for one step used to cost its team two elections
(a successor, then itself back), each handing the plan to a planner with another warm
start, and in wall clock (where a one-step silence is not yet a departure) a deputy stood
in instead; the two runs parted at the first such step and never met again.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass

from coordinator.terms import owner_of

# A coordinator that has not planned for this many steps is replaced (a jammed or frozen
# one; a dead one at once). In wall clock this also keeps a merely busy coordinator, whose
# plans come late, from being taken over.
TAKEOVER_STEPS = 3


@dataclass(frozen=True)
class StateClaim:
    """What a member says about the group state it holds (in its measurement)."""

    step: int  # the state's step (−1: the initial one)
    term: int  # the term it was planned under (0: none yet)
    owner_step: int  # the last step that term's coordinator itself planned (−1: never)


@dataclass(frozen=True)
class Choice:
    planner: int  # who solves the group's plan this step
    owner: int  # whose term it is planned under: the planner, or the coordinator stood in for

    @property
    def stand_in(self) -> bool:
        return self.planner != self.owner


def choose(step: int, claims: Mapping[int, StateClaim], lost: Collection[int] = (),
           takeover_steps: int = TAKEOVER_STEPS) -> Choice:
    """Who plans the group of `claims` (member id → its claim) at `step`; see the module."""
    freshest = max(c.step for c in claims.values())
    fresh = sorted(i for i, c in claims.items() if c.step == freshest)
    term = max(claims[i].term for i in fresh)
    owner = owner_of(term)
    owner_step = max(claims[i].owner_step for i in fresh if claims[i].term == term)
    deputies = [i for i in fresh if i != owner]
    if (term > 0 and owner not in fresh and owner not in lost and deputies
            and step - owner_step <= takeover_steps):
        return Choice(deputies[0], owner)
    leader = fresh[0]
    return Choice(leader, leader)


def deputy_of(coordinator: int, members) -> int | None:
    """The member that stands in for `coordinator` (wall clock): the lowest other id of the
    plan the team follows, None when the coordinator is alone."""
    others = [m for m in members if m != coordinator]
    return min(others) if others else None
