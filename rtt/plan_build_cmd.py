"""`rtt plan-build SCENARIO...`: compile the planners a scenario needs, once per machine.

Every robot process loads the compiled planner of the team's shape and of its own lone
shape from the cache (`RTT_CACHE_DIR`/planner, default ~/.cache/rtt/planner). `rtt run`
and `rtt launch` call `prebuild` before starting any process, so a shape never compiled
before is compiled once, with progress, not once per process; run this ahead of a flight
so nothing compiles on the field.
"""

from __future__ import annotations

import argparse
import sys

from rtt.flags import add_horizon_flag, horizon_error
from tracking.scenario import Scenario


def shapes_of(scenario: Scenario):
    """The planner shapes a team of this scenario builds: the whole team, one robot."""
    from tracking.plan_inputs import shape_for

    return [shape_for(scenario, len(scenario.robots)), shape_for(scenario, 1)]


def prebuild(scenario: Scenario, say=None) -> bool:
    """Compile every shape of `scenario` that is not in the cache; True when all are."""
    from rtt import planner_cache

    say = say or (lambda text: print(f"rtt: {text}", file=sys.stderr, flush=True))
    ok = True
    for shape in shapes_of(scenario):
        ok &= planner_cache.ensure_compiled(shape, scenario.dt, scenario.sensor, progress=say)
    return ok


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan-build", help="compile the planners of scenarios ahead of a run",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("scenario", nargs="+", help="shipped scenario name or path")
    add_horizon_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rtt import planner_cache
    from rtt.scenarios_cmd import load_or_exit
    from tracking.scenario import with_options

    if (bad := horizon_error(args.horizon)) is not None:
        print(f"rtt plan-build: {bad}", file=sys.stderr)
        return 2
    for name in args.scenario:
        sc = with_options(load_or_exit(name), horizon=args.horizon)
        if not prebuild(sc):
            print(f"rtt plan-build: {name}: no C compiler or the compile failed; the planner "
                  "will run uncompiled (slower)", file=sys.stderr)
            return 1
        for shape in shapes_of(sc):
            ahead = f" horizon {shape.horizon}" if shape.horizon > 1 else ""
            print(f"{name}: {shape.robots}x{shape.targets} zones {shape.sensing_slots}+"
                  f"{shape.comm_slots}{ahead} -> "
                  f"{planner_cache.shape_dir(shape, sc.dt, sc.sensor)}")
    return 0
