"""Wall clock: whom a robot counts as reachable, without I/O.

Lockstep takes a robot's group from the world's simulated radio. In wall clock the group is
whoever the robot hears, and judging that per step ("whose measurement came before the
deadline") made every late message a change of view: on a busy 2-core machine with 16
robots every robot saw a different group each step, terms climbed and coordinators changed
hands dozens of times a run. Here a teammate belongs to the view while it is alive and was
heard within the last `window` steps (the liveliness lease, in steps), so a measurement
that is late, or lost once, changes nothing; a robot that falls silent (jammed, cut,
frozen) leaves the view after `window` steps, and a dead one at once (its liveliness).
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field


@dataclass
class HeardView:
    robot: int
    window: int
    last: dict[int, int] = field(default_factory=dict)  # teammate → newest step heard

    def heard(self, robot: int, step: int) -> None:
        if robot != self.robot and step >= self.last.get(robot, -1):
            self.last[robot] = step

    def view(self, step: int, alive: Collection[int]) -> tuple[int, ...]:
        """This robot and every live teammate heard within the window."""
        return tuple(sorted({self.robot} | {r for r, s in self.last.items()
                                            if step - s <= self.window and r in alive}))

    def coordinator(self, step: int, alive: Collection[int]) -> int:
        """The lowest id among itself and the live teammates heard at this step or the one
        before: a coordinator that fell silent (jammed) is passed over after one step,
        where staying in the view keeps it a member for the whole window."""
        return min({self.robot} | self.expected(step, alive))

    def expected(self, step: int, alive: Collection[int]) -> set[int]:
        """Teammates a coordinator waits for at `step`: alive and heard at the step before
        (one that missed a step is taken if it comes in time, not waited for)."""
        return {r for r, s in self.last.items() if s >= step - 1 and r in alive}
