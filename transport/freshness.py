"""Which sequence numbers a receiver accepts: per key and sender incarnation, strictly
increasing, and never by more than a sane gap.

Every message carries `inc`, its sending process's incarnation (a random id drawn when
its session opens), and `seq`, that process's counter. Judging `seq` per (key, inc)
rather than per key means:
- a restarted process (a new `inc`) is accepted at once, whatever its counter says;
- a forged message with a huge `seq` under an incarnation of its own poisons only that
  incarnation: the real sender's stream goes on being accepted (one forged Tick with
  seq 2⁶³−1 used to make every later real tick a "replay");
- under the real sender's incarnation it is refused as a gap (`SEQ_GAP`), and not adopted.
A sender counts every message on every key, so on one key its `seq` jumps by the number
it sent on the others in between: MAX_GAP (2³²) is ~5 days of 10 000 messages a second.
"""

from __future__ import annotations

import secrets
from collections import OrderedDict

REPLAY = "replay"
SEQ_GAP = "seq_gap"
FOREIGN_WORLD = "foreign_world"

MAX_GAP = 1 << 32
MAX_TRACKED = 8192  # (key, incarnation) pairs remembered, least recently used dropped


class Freshness:
    def __init__(self, max_gap: int = MAX_GAP, max_tracked: int = MAX_TRACKED):
        self.max_gap = max_gap
        self.max_tracked = max_tracked
        self._last: OrderedDict[tuple[str, int], int] = OrderedDict()

    def check(self, key: str, inc: int, seq: int) -> tuple[str, str] | None:
        """(reason, detail) when `seq` is not fresh on `key` for incarnation `inc`; else
        None, and `seq` is its last. Call it last, once every other check has passed: a
        message refused for its content must not advance the counter."""
        slot = (key, inc)
        last = self._last.get(slot)
        if last is not None:
            if seq <= last:
                return REPLAY, f"seq {seq} <= last {last}"
            if seq - last > self.max_gap:
                return SEQ_GAP, f"seq {seq} is {seq - last} past last {last} (> {self.max_gap})"
        self._last[slot] = seq
        self._last.move_to_end(slot)
        if len(self._last) > self.max_tracked:
            self._last.popitem(last=False)
        return None


def new_incarnation() -> int:
    """A process's incarnation: random, 63 bits, never 0 (which means "none sent")."""
    return secrets.randbits(63) or 1


class WorldPin:
    """A robot's world is the incarnation whose status reached it first (the world never
    restarts within a run): a world message of any other incarnation, a forged stop or
    status, is `FOREIGN_WORLD`, 0 (no incarnation: the field left out) included."""

    def __init__(self):
        self.inc: int | None = None

    def verdict(self, msg) -> tuple[str, str] | None:
        if msg.src != "world":
            return None
        if self.inc is None:
            if msg.KIND == "status":
                self.inc = msg.inc
            return None
        if msg.inc != self.inc:
            return FOREIGN_WORLD, f"world incarnation {msg.inc}, the run's is {self.inc}"
        return None
