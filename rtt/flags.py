"""Command-line flags that `rtt run` and the processes it starts (`rtt agent`, `rtt world`)
share, declared once so that the two can never drift apart."""

from __future__ import annotations

import argparse

from rtt.cpu_latency import MODES
from tracking.methods import Method
from tracking.scenario_spec import FILTERS, MAX_HORIZON

FAULT_SPECS = ("kill:leader@T, kill:robotN@T, freeze:leader@T+D, cut:robotN@T+D, "
               "drop:robotN=F@T+D, delay:robotN=200ms@T+D, partition:0,1|2,3@T+D (T, D in "
               "seconds of run time)")


def add_horizon_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--horizon", type=int, default=None, metavar="N",
                   help="control steps every plan looks ahead: 1 is the paper's one-step "
                   f"planner, 2..{MAX_HORIZON} the receding-horizon one (docs/results.md); "
                   "default: the scenario's planner.horizon")


def horizon_error(value: int | None) -> str | None:
    """What is wrong with a --horizon value, or None."""
    if value is not None and not 1 <= value <= MAX_HORIZON:
        return f"--horizon: must be 1 .. {MAX_HORIZON}, got {value}"
    return None


def option_argv(filter: str | None, horizon: int | None) -> list[str]:
    """The --filter and --horizon a run was given, as the flags of a process it starts
    (nothing for an option left to the scenario)."""
    argv = [] if filter is None else ["--filter", filter]
    return argv if horizon is None else argv + ["--horizon", str(horizon)]


def add_cpu_latency_flag(p: argparse.ArgumentParser) -> None:
    """--cpu-latency, for the commands that run a team on this machine (`rtt.cpu_latency`)."""
    p.add_argument("--cpu-latency", choices=MODES, default="auto",
                   help="keep this machine's CPUs out of deep idle while a team of processes "
                   "runs (not a memory run) "
                   "(/dev/cpu_dma_latency held at 0): auto holds it when it can (root or a "
                   "udev rule, deploy/flight-test.md), on holds it or refuses to start, off "
                   "never (default auto)")


def add_team_flags(p: argparse.ArgumentParser, *, process: bool = False) -> None:
    """--method, --filter, --seed, --clock and --fault. `process`: the help of a process that
    `rtt run` (or `rtt launch`) starts, which carries out no process fault itself."""
    p.add_argument("--method", choices=[m.value for m in Method], default=Method.RESILIENT.value,
                   help="resilient: the paper's method (default); the others are its "
                   "baselines (see README)")
    p.add_argument("--filter", choices=FILTERS, default=None,
                   help="the measurement update: iekf (the default), iplf (consistent per "
                   "update, docs/results.md) or ekf (the paper's); default: the scenario's "
                   "estimator.filter")
    add_horizon_flag(p)
    p.add_argument("--seed", type=int, default=None, help="default: the scenario's seed")
    p.add_argument("--clock", choices=["sim", "wall"], default="sim",
                   help="sim: lockstep on the world's tick, as fast as the processes allow; "
                   "wall: real time at dt")
    where = ("; kill and freeze are carried out by the launcher (`rtt run`, `rtt launch`)"
             if process else "; repeatable; one that could never fire is refused")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help=FAULT_SPECS + where)
