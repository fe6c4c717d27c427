"""Messages kept by (kind, sender, step) until the process's loop asks for them.

Lockstep and wall-clock loops both wait for "the Measurement of robot 2 for step 17" or
"every Report for step 17"; the mailbox answers from what has arrived, and `wait` blocks on
the bus (no polling sleep) until a condition holds, a deadline passes, or the run stops.
"""

from __future__ import annotations

import time
from typing import Callable

from . import keys
from .bus import Bus
from .codec import Rejected
from .freshness import WorldPin
from .messages import Control, Header


class Stopped(Exception):
    """The world said stop."""


# Messages further ahead of the owner's step than this are not kept: a valid-looking
# message from step 10⁹ must not evict the real ones or fill memory.
AHEAD_STEPS = 64


def _latest(new: Header, held: Header) -> bool:
    return True


class Mailbox:
    def __init__(self, bus: Bus, keep_steps: int = 8,
                 displaces: Callable[[Header, Header], bool] = _latest,
                 admit: Callable[[str, Header], tuple[str, str] | None] | None = None):
        """`displaces(new, held)`: whether a message replaces the one held for its (kind,
        sender, step); by default the latest copy wins. The team's loops pass
        `coordinator.terms.displaces`, the rule of terms, which transport does not know.
        `admit(key, msg)`: (reason, detail) to drop a decoded message before it is kept
        (counted with the bus's rejections), or None; by default a robot's `WorldPin`."""
        self.bus = bus
        self.keep = keep_steps
        self._displaces = displaces
        if admit is None:
            pin = WorldPin()
            admit = lambda key, msg: pin.verdict(msg)  # noqa: E731
        self._admit = admit
        self._box: dict[tuple[str, int | None, int], Header] = {}
        self.stopped = False
        self.controls: list[Control] = []
        self.current = 0  # the owner's step; set with `advance`
        self.latest_step = -1  # newest step kept
        # When each world status arrived (monotonic s): wall-clock deadlines count from
        # there, not from when a busy robot got round to the step.
        self.arrived: dict[int, float] = {}

    def advance(self, step: int) -> None:
        """The owner is at `step`: forget what is older than the kept window."""
        self.current = step
        for k in [k for k in self._box if 0 <= k[2] < step - self.keep]:
            del self._box[k]
        for k in [k for k in self.arrived if k < step - self.keep]:
            del self.arrived[k]

    def store(self, key: str, msg: Header) -> None:
        refused = self._admit(key, msg)
        if refused is not None:
            if self.bus is not None:
                self.bus.counter.add(Rejected(*refused, key))
            return
        if isinstance(msg, Control):
            self.controls.append(msg)
            if msg.command == "stop":
                self.stopped = True
            return
        info = keys.parse(key)
        step = getattr(msg, "step", -1)
        if step >= 0 and not self.current - self.keep <= step <= self.current + AHEAD_STEPS:
            return
        slot = (info.kind, info.subject, step)
        held = self._box.get(slot)
        if held is not None and not self._displaces(msg, held):
            return
        self._box[slot] = msg
        self.latest_step = max(self.latest_step, step)
        if info.kind == "status":
            self.arrived.setdefault(step, time.monotonic())

    def pump(self, timeout: float) -> None:
        if self.bus is None:  # a box filled by hand (unit tests) has nothing to read
            return
        item = self.bus.recv_keyed(timeout)
        while item is not None:
            self.store(*item)
            item = self.bus.recv_keyed(0)

    def get(self, kind: str, sender: int | None, step: int) -> Header | None:
        return self._box.get((kind, sender, step))

    def take(self, kind: str, sender: int | None, step: int) -> Header | None:
        return self._box.pop((kind, sender, step), None)

    def wait(self, ready: Callable[[], bool], deadline: float,
             give_up: Callable[[], bool] = lambda: False) -> bool:
        """Until `ready()` (True), `deadline` (monotonic s) or `give_up()` (False).
        Raises Stopped when the world ends the run meanwhile. What has arrived is read before
        any answer: a wait that gave up at once (the robots had left) used to return with a
        forged stop they obeyed still unread, and so did one whose condition held at once
        (nobody left to wait for). The world's lockstep `_collect` loop keeps the same rule."""
        self.pump(0)
        while True:
            if self.stopped:
                raise Stopped()
            if ready():
                return True
            left = deadline - time.monotonic()
            if left <= 0 or give_up():
                self.pump(0)
                if self.stopped:
                    raise Stopped()
                return ready()
            self.pump(min(left, 0.05))
