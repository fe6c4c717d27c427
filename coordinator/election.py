"""Leader election among the robots that can reach each other."""

from __future__ import annotations


def elect(reachable: list[int], state_steps: dict[int, int]) -> int:
    """The lowest id among the reachable robots whose group state is the freshest.

    As in Raft, only an up-to-date member may lead: a robot coming back from local mode
    holds a stale group state, so it serves one step as a member (its estimate merged by
    CI), receives the current state, and only then takes over if its id is the lowest.
    """
    freshest = max(state_steps[i] for i in reachable)
    return min(i for i in reachable if state_steps[i] == freshest)


def deputy_of(coordinator: int, members) -> int | None:
    """The member that stands in for `coordinator` (wall clock): the lowest other id of the
    plan the team follows, None when the coordinator is alone."""
    others = [m for m in members if m != coordinator]
    return min(others) if others else None
