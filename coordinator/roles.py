"""Wall clock: which part one robot plays in its team this step, without I/O.

In lockstep and in memory every member sees every member's claim, and
`coordinator.election.choose` decides alone. In wall clock a robot hears only some of its
team, late or not at all, so it judges from what it did itself: the plan it last followed
(whose, naming whom) and whom it heard lately (`HeardView`). The agent process feeds this
object what arrived and asks it:

- whether to listen to measurements at all (`candidate`): every robot listening is M²
  deliveries a step, most of the CPU at 16 robots;
- who coordinates (`coordinator`): the lowest id heard lately, except that a coordinator
  whose plans still come stays (a busy one is not taken over);
- whether it is the deputy that stands in for a silent coordinator (`stands_in_for`);
- whether a step without a plan in time is a late plan to coast through or a team lost,
  to plan alone (`still_led`).
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass

from coordinator.election import deputy_of
from coordinator.terms import owner_of
from coordinator.view import HeardView


@dataclass(frozen=True)
class Followed:
    """The last plan this robot applied (or saw name it, late): its step, the coordinator
    whose term it was, and the members it named."""

    step: int
    coordinator: int
    members: tuple[int, ...]


class WallRoles:
    def __init__(self, robot: int, ids: Collection[int], window: int):
        """`window`: the liveliness lease in steps; teammates heard within it stay in the
        view, and a robot stays a candidate that long after its last reason to be one."""
        self.robot = robot
        self.window = window
        self.heard = HeardView(robot, window)
        for i in ids:  # all passed the start-up barrier together: heard "before step 0"
            self.heard.heard(i, -1)
        # At the start: robot 0's team, so only the lowest ids listen to measurements
        # (every robot listening at once is M² deliveries a step, while the planners warm up).
        self.followed = Followed(0, min(ids), tuple(sorted(ids)))
        self._candidate_until = -1  # last step it has a reason to listen to measurements

    def follow(self, step: int, coordinator: int, members: Collection[int]) -> None:
        """It applied (or planned) a plan of `coordinator`'s term naming `members`."""
        self.followed = Followed(step, coordinator, tuple(members))

    def saw_late(self, step: int, term: int, members: Collection[int]) -> None:
        """A plan naming it came too late to apply: its coordinator is still there."""
        self.followed = Followed(max(self.followed.step, step), owner_of(term), tuple(members))

    def deputy(self) -> int | None:
        """The deputy of the plan it follows: the lowest other member."""
        return deputy_of(self.followed.coordinator, self.followed.members)

    def candidate(self, step: int) -> bool:
        """Whether it listens to measurements (it may have to coordinate): while it
        coordinates; as the deputy; and while no plan has reached it for two leases (the
        other side of a partition elects its own). It stays one for a lease after its last
        reason, so a late plan or one missed step does not make it drop and re-subscribe."""
        f = self.followed
        reason = step - f.step > 2 * self.window or self.robot in (f.coordinator, self.deputy())
        if reason:
            self._candidate_until = step + self.window
        return step <= self._candidate_until

    def coordinator(self, step: int, alive: Collection[int],
                    plans_from: Callable[[int], bool]) -> int:
        """Who coordinates: the lowest id heard at this step or the one before
        (HeardView), unless the coordinator it follows is alive and its plans still come
        (`plans_from(c)`: in time or late, within TAKEOVER_STEPS). A deputy that took over
        whenever the coordinator's measurement was a step late opened a second coordinator
        on a busy machine, and the two split the team."""
        leader = self.heard.coordinator(step, alive)
        current = self.followed.coordinator
        if leader != current != self.robot and current in alive and plans_from(current):
            return current
        return leader

    def stands_in_for(self, coordinator: int | None, term: int) -> bool:
        """Whether it is the one to stand in for `coordinator` should it be silent: the
        coordinator of the plan it follows, it is that plan's deputy, and it acts under
        that coordinator's `term`."""
        return (coordinator is not None and self.followed.coordinator == coordinator
                and self.deputy() == self.robot and owner_of(term) == coordinator)

    def still_led(self, step: int, late_plan: bool) -> bool:
        """No plan came in time: whether its coordinator is still there (a late plan came,
        or one named it within the lease), so it coasts; otherwise it plans alone."""
        return late_plan or step - self.followed.step <= self.window
