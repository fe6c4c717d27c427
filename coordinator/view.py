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
    # The newest three steps this robot took part in with its own radio up: a robot that
    # was jammed, frozen or skipped steps has heard nobody since, through no fault of theirs.
    listened: list[int] = field(default_factory=list)

    def heard(self, robot: int, step: int) -> None:
        if robot != self.robot and step >= self.last.get(robot, -1):
            self.last[robot] = step

    def own_radio(self, step: int, up: bool) -> None:
        """This robot took part in `step`, its radio up or not (jammed, cut)."""
        if up and (not self.listened or step > self.listened[-1]):
            self.listened = (self.listened + [step])[-3:]

    def view(self, step: int, alive: Collection[int]) -> tuple[int, ...]:
        """This robot and every live teammate heard within the window."""
        return tuple(sorted({self.robot} | {r for r, s in self.last.items()
                                            if step - s <= self.window and r in alive}))

    def coordinator(self, step: int, alive: Collection[int]) -> int:
        """The lowest id among itself and the live teammates heard at this step or the one
        before: a coordinator that fell silent (jammed) is passed over after one step,
        where staying in the view keeps it a member for the whole window."""
        return min({self.robot} | self.expected(step, alive))

    def expected(self, step: int, alive: Collection[int], missed: int = 0) -> set[int]:
        """Teammates a coordinator waits for at `step`: alive and heard at the step before
        (one that missed a step is taken if it comes in time, not waited for). "Before" is
        the last step this robot listened: a coordinator back from a jam (or a freeze, or
        a skipped step) had heard nobody at step − 1, waited for nobody and planned alone,
        which left every member without a plan for that step too. `missed`: also those
        last heard that many listened steps earlier (see `awaited`)."""
        before = [s for s in self.listened if s < step]
        if before:
            since = before[max(0, len(before) - 1 - missed)]
        else:
            since = step - 1 - missed
        return {r for r, s in self.last.items() if s >= since and r in alive}

    def awaited(self, step: int, alive: Collection[int]) -> set[int]:
        """Whom a coordinator (or a deputy standing in) waits for: `expected`, and those
        silent for just one step. A member back from a one-step jam sends its rejoin with
        its measurement, so it came a little after the others, after the plan had gone
        out: it coasted for that step where the memory run merged it at once, and the
        16 × 16 runs parted there. Waiting costs a plan up to 0.35·dt once more per jam."""
        return self.expected(step, alive, missed=1)
