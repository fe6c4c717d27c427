"""Process-level settings of a control loop (shared by the agent and the world)."""

from __future__ import annotations

import gc


def quiet_gc() -> None:
    """Once a process has started: everything it built so far (modules, the planner,
    the scenario) moves out of the collector's sight, and collections come less often.
    Python's cyclic collector scanned all of it again and again: 9 % of an agent's samples
    were gc_collect_main (py-spy, 8 robots, wall clock)."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(20_000, 20, 20)
