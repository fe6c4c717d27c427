"""What reached one robot from its team this step, through its radio: lookups and waits on
the Mailbox, no decisions (those are coordinator/'s and the agent's).

Lockstep sends every team message and judges the radio at the receiver (`LockstepRadio`):
a message counts only if the radio passed it, judged once per message at the step it
belongs to, so a drop fault draws once, not at whatever moment the message arrived. Wall
clock gates both ways at the Bus, as a radio would, so what came is what was heard.
"""

from __future__ import annotations

from collections.abc import Callable, Collection

from coordinator.election import TAKEOVER_STEPS
from coordinator.group_step import MemberInput
from coordinator.view import HeardView
from transport.gate import LockstepRadio
from transport.mailbox import Mailbox
from transport.messages import Measurement, Plan, Rejoin

from . import wire


class TeamInbox:
    def __init__(self, robot: int, ids: Collection[int], box: Mailbox, watcher,
                 radio: LockstepRadio | None):
        """`radio`: the lockstep radio to judge deliveries by; None in wall clock."""
        self.robot = robot
        self.ids = list(ids)
        self.box = box
        self.watcher = watcher
        self.radio = radio
        self._t = 0.0
        self._verdicts: dict[tuple[str, int, int], bool] = {}

    def new_step(self, step: int, t: float) -> None:
        self._t = t
        self._verdicts = {key: v for key, v in self._verdicts.items() if key[2] >= step}

    def heard(self, kind: str, sender: int, k: int):
        """A team message of step k from `sender`, if it came through this robot's radio."""
        m = self.box.get(kind, sender, k)
        if m is None or self.radio is None:
            return m
        return m if self._verdict(kind, sender, k) else None

    def _verdict(self, kind: str, sender: int, k: int) -> bool:
        key = (kind, sender, k)
        if key not in self._verdicts:
            self._verdicts[key] = self.radio.passes(sender, self.robot, kind, k, self._t)
        return self._verdicts[key]

    def dropped(self, kind: str, sender: int, k: int) -> bool:
        """Lockstep: a message of step k from `sender` came, and the radio lost it."""
        return (self.radio is not None and self.box.get(kind, sender, k) is not None
                and not self._verdict(kind, sender, k))

    def left_out(self, planner: int, k: int, accepts: Callable[[int], bool]) -> bool:
        """Lockstep: the planner's plan of step k came, and either the radio lost it (or its
        estimate), or it leaves this robot out (its measurement was lost on the way). A plan
        of a fenced-off term (`accepts` false: a stale or forged one) is no answer."""
        p = self.heard("plan", planner, k)
        return (self.dropped("plan", planner, k) or self.dropped("estimate", planner, k)
                or (p is not None and self.robot not in p.commands and accepts(p.term)))

    def gather(self, k: int, expected: set[int], deadline: float,
               among: set[int] | None = None) -> list[MemberInput]:
        """The other members' inputs for step k: every expected one (or its sender gone, or
        the deadline); in wall clock also whoever else of `among` came in time."""

        def complete(i: int) -> bool:
            m = self.heard("meas", i, k)
            return m is not None and (not m.has_rejoin or self.heard("rejoin", i, k) is not None)

        def lost_to_radio(i: int) -> bool:
            return self.dropped("meas", i, k) or self.dropped("rejoin", i, k)

        def gone() -> bool:
            alive = self.watcher.alive_ids("robot")
            return all(complete(i) or i not in alive or lost_to_radio(i) for i in expected)

        self.box.wait(lambda: all(complete(i) for i in expected), deadline, gone)
        pool = expected if among is None else (expected | among) - {self.robot}
        out = []
        for i in sorted(pool):
            if complete(i):
                m: Measurement = self.heard("meas", i, k)
                rj: Rejoin | None = self.heard("rejoin", i, k) if m.has_rejoin else None
                out.append(wire.member_input(m, rj))
        return out

    # -- wall clock ---------------------------------------------------------------------
    def plans_from(self, coordinator: int, k: int) -> bool:
        """Whether a plan of `coordinator` naming this robot came for one of the last
        TAKEOVER_STEPS steps, in time or not."""
        return any((p := self.box.get("plan", coordinator, s)) is not None
                   and self.robot in p.commands for s in range(k, k - TAKEOVER_STEPS - 1, -1))

    def note_heard(self, k: int, view: HeardView, window: int) -> None:
        """Tell `view` the newest step within `window` each teammate was heard at."""
        for i in self.ids:
            for s in range(k, k - window - 1, -1):
                if self.box.get("meas", i, s) is not None:
                    view.heard(i, s)
                    break

    def late_plan(self, k: int, accepts: Callable[[int], bool]) -> tuple[int, Plan] | None:
        """(step, plan): the newest plan of the last two steps that named this robot but
        came too late to apply, if any."""
        for s in (k, k - 1, k - 2):
            for c in self.ids:
                p = self.box.get("plan", c, s)
                if p is not None and self.robot in p.commands and accepts(p.term):
                    return s, p
        return None
