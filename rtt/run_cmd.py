"""`rtt run`: one whole scenario, written to DIR/metrics.json."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from tracking.methods import Method


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a scenario and write its metrics",
                       description="Run SCENARIO (a shipped name or a YAML path) and write "
                       "DIR/metrics.json.")
    p.add_argument("scenario", help="shipped scenario name or path to a scenario file")
    p.add_argument("--method", choices=[m.value for m in Method], default=Method.RESILIENT.value)
    p.add_argument("--seed", type=int, default=None, help="default: the scenario's seed")
    p.add_argument("--steps", type=int, default=None, help="default: the scenario's steps")
    p.add_argument("--out", default=None, help="output directory (default runs/NAME-METHOD-sSEED)")
    p.add_argument("--transport", choices=["zenoh", "memory"], default="zenoh",
                   help="zenoh: the world and one OS process per robot on loopback Zenoh; "
                   "memory: the reference run, everything in this one process")
    p.add_argument("--clock", choices=["sim", "wall"], default="sim",
                   help="sim: lockstep, as fast as the processes allow; wall: real time at dt")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="kill:leader@T, kill:robotN@T, cut:robotN@T+D, drop:robotN=F@T+D, "
                   "delay:robotN=200ms@T+D (T, D in seconds of run time); repeatable")
    p.add_argument("--backend", choices=["sim", "crazyflie-sim"], default="sim",
                   help="sim: the simulated physics loop; crazyflie-sim: agents → gateway → "
                   "cflib → simulated Crazyflies (the code path of a flight)")
    p.add_argument("--no-report", action="store_true", help="do not draw DIR/report.png")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="also connect every process to this Zenoh endpoint, e.g. "
                   "tcp/127.0.0.1:7447 (an observer); repeatable")
    p.add_argument("--rrd", default=None, metavar="FILE",
                   help="write the Rerun recording here (default DIR/run.rrd)")
    p.add_argument("--viewer", action="store_true",
                   help="also stream live to a Rerun viewer (see --rerun-connect); the run "
                   "never waits for it")
    p.add_argument("--rerun-connect", default=None, metavar="URL",
                   help="viewer address for --viewer (default rerun+http://127.0.0.1:9876/proxy)")
    p.add_argument("--no-rerun", action="store_true",
                   help="record nothing for Rerun (also: RERUN=off)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rtt.scenarios_cmd import load_or_exit
    from transport.gate import parse_fault

    scenario = load_or_exit(args.scenario)
    seed = scenario.seed if args.seed is None else args.seed
    if args.steps is not None and args.steps <= 0:
        print(f"rtt run: --steps: must be positive, got {args.steps}", file=sys.stderr)
        return 2
    try:
        faults = [parse_fault(f) for f in [*scenario.faults, *args.fault]]
    except ValueError as exc:
        print(f"rtt run: --fault: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out or f"runs/{scenario.name}-{args.method}-s{seed}")
    from rtt.plan_build_cmd import prebuild

    prebuild(scenario)  # once per machine, with progress, before any process needs it
    progress = None if args.quiet else _progress_line
    t0 = time.perf_counter()
    if args.transport == "memory":
        if args.backend != "sim":
            print("rtt run: --backend needs --transport zenoh", file=sys.stderr)
            return 2
        if faults:
            print("rtt run: --fault needs --transport zenoh (faults act on processes and "
                  "links)", file=sys.stderr)
            return 2
        from rtt.memory_run import run_memory

        run_memory(scenario, args.method, seed, args.steps, progress).write(out)
    else:
        import viz
        from rtt.launcher import LaunchSpec, launch

        spec = LaunchSpec(args.scenario, len(scenario.robots), args.method, seed, out,
                          args.clock, args.steps or scenario.steps, faults, list(args.fault),
                          extra_connect=list(args.zenoh_connect), backend=args.backend)
        mode = "off" if args.no_rerun else ("live" if args.viewer else "file")
        spec.env = viz.launch_env(out, mode, args.rerun_connect)
        code = launch(spec, progress)
        try:
            viz.finish(out, args.rrd)  # a failed run's recording is the one most worth seeing
        except viz.MergeError as exc:
            print(f"rtt run: {exc}", file=sys.stderr)
        if code != 0:
            return code
    wall = time.perf_counter() - t0
    if not args.no_report:
        _write_report(out)
    if not args.quiet:
        sys.stderr.write("\n")
    metrics = json.loads((out / "metrics.json").read_text())
    print(summary_line(metrics, wall, out))
    behind = behind_line(metrics, args.clock if args.transport == "zenoh" else "memory")
    if behind:
        print(behind)
    return 0


def behind_line(m: dict, clock: str) -> str | None:
    """One line when a wall-clock run fell behind real time (metrics' deadlines_missed)."""
    missed = {int(i): n for i, n in m.get("deadlines_missed", {}).items() if n}
    if clock != "wall" or not missed:
        return None
    total, steps = sum(missed.values()), m["steps"] * len(m.get("per_robot", {})) or 1
    worst = ", ".join(f"robot {i}: {n}" for i, n in sorted(missed.items(),
                                                            key=lambda x: -x[1])[:4])
    return (f"rtt run: fell behind real time: {total} of {steps} robot-steps missed their "
            f"deadline ({worst}); see deadlines_missed in metrics.json")


def _write_report(out: Path) -> None:
    """DIR/report.png, when the reporting module is installed (it needs matplotlib)."""
    try:
        from rtt.report import write_report
    except ModuleNotFoundError:
        return
    write_report(out)


def summary_line(m: dict, wall: float, out: Path) -> str:
    trace = [x for x in m["trace"] if x is not None]
    mse = [x for x in m["mse"] if x is not None]
    solve = m["solve_ms"]["median"]
    return (f"{m['scenario']} {m['method']} seed {m['seed']}: {m['steps_completed']}/"
            f"{m['steps']} steps in {wall:.1f} s, mean trace {sum(trace) / max(1, len(trace)):.3f}, "
            f"mean mse {sum(mse) / max(1, len(mse)):.4f}, solve median "
            f"{solve if solve is None else round(solve, 2)} ms, leader changes "
            f"{m['leader_changes']} -> {out / 'metrics.json'}")


def _progress_line(done: int, total: int) -> None:
    if done == total or done % 10 == 0:
        sys.stderr.write(f"\rstep {done}/{total}")
        sys.stderr.flush()
