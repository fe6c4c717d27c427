"""Process-level settings of a control loop (shared by the agent and the world)."""

from __future__ import annotations

import gc
import math
import time

# Generous: 16 robot processes building their planners on 2 cores take over a minute.
BARRIER_TIMEOUT_S = 300.0
BARRIER_WARN_S = 15.0  # a start-up still waiting this long says for whom, and its links


class StartupWait:
    """A start-up barrier's clock: its deadline, and the one moment it says whom it still
    waits for (a missing link and a missing process look alike from inside a barrier)."""

    def __init__(self) -> None:
        now = time.monotonic()
        self._deadline = now + BARRIER_TIMEOUT_S
        self._warn_at = now + BARRIER_WARN_S

    def expired(self) -> bool:
        return time.monotonic() >= self._deadline

    def warn_now(self) -> bool:
        """True once, the first time it is asked after BARRIER_WARN_S."""
        if time.monotonic() <= self._warn_at:
            return False
        self._warn_at = math.inf
        return True


def quiet_gc() -> None:
    """Once a process has started: everything it built so far (modules, the planner,
    the scenario) moves out of the collector's sight, and collections come less often.
    Python's cyclic collector scanned all of it again and again: 9 % of an agent's samples
    were gc_collect_main (py-spy, 8 robots, wall clock)."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(20_000, 20, 20)
