"""`rtt run`: one whole scenario, written to DIR/metrics.json."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from pathlib import Path

import rtt
from rtt import cpu_latency
from rtt.flags import add_cpu_latency_flag, add_team_flags


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a scenario and write its metrics",
                       description="Run SCENARIO (a shipped name or a YAML path) and write "
                       "DIR/metrics.json.")
    p.add_argument("scenario", help="shipped scenario name or path to a scenario file")
    add_team_flags(p)
    p.add_argument("--steps", type=int, default=None, help="default: the scenario's steps")
    p.add_argument("--out", default=None,
                   help="output directory; one that holds a run is refused without --force "
                   "(default runs/NAME-METHOD-sSEED[-memory|-wall][-faulted], numbered when "
                   "taken)")
    p.add_argument("--transport", choices=["zenoh", "memory"], default="zenoh",
                   help="zenoh: the world and one OS process per robot on loopback Zenoh; "
                   "memory: the reference run, everything in this one process")
    p.add_argument("--backend", choices=["sim", "crazyflie-sim"], default="sim",
                   help="sim: the simulated physics loop; crazyflie-sim: agents → gateway → "
                   "cflib → simulated Crazyflies (the code path of a flight)")
    p.add_argument("--mocap-dropout", action="append", default=[], metavar="R:AFTER:DUR",
                   help="crazyflie-sim: robot R's body leaves the motion-capture frames for "
                   "DUR s, AFTER s into its streamed flight (repeatable)")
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
    add_cpu_latency_flag(p)
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--force", action="store_true",
                   help="run into a directory that holds an earlier run (it is cleared first)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rtt.scenarios_cmd import load_or_exit
    from transport.gate import cannot_fire, parse_fault

    os.environ.setdefault("RTT_LAUNCHED_AT", repr(time.time()))  # start-up_s counts from here
    from rtt.flags import horizon_error
    from tracking.scenario import with_options

    if (bad := horizon_error(args.horizon)) is not None:
        print(f"rtt run: {bad}", file=sys.stderr)
        return 2
    scenario = with_options(load_or_exit(args.scenario), args.filter, args.horizon)
    seed = scenario.seed if args.seed is None else args.seed
    if args.steps is not None and args.steps <= 0:
        print(f"rtt run: --steps: must be positive, got {args.steps}", file=sys.stderr)
        return 2
    if not 0 <= seed < 2**32:  # numpy's seed range; -1 failed inside every robot process
        print(f"rtt run: --seed: must be 0 .. 2**32-1, got {seed}", file=sys.stderr)
        return 2
    try:
        faults = [parse_fault(f) for f in [*scenario.faults, *args.fault]]
    except ValueError as exc:
        print(f"rtt run: --fault: {exc}", file=sys.stderr)
        return 2
    run_s = (args.steps or scenario.steps) * scenario.dt
    for f in faults:
        problem = cannot_fire(f, [r.id for r in scenario.robots], run_s)
        if problem:
            print(f"rtt run: --fault {problem}", file=sys.stderr)
            return 2
    if args.mocap_dropout:
        from hardware.sim_mocap import Dropout

        if args.backend != "crazyflie-sim":
            print("rtt run: --mocap-dropout needs --backend crazyflie-sim", file=sys.stderr)
            return 2
        try:
            bad = [d.robot for d in map(Dropout.parse, args.mocap_dropout)
                   if not 0 <= d.robot < len(scenario.robots)]
        except ValueError as exc:
            print(f"rtt run: --mocap-dropout: {exc}", file=sys.stderr)
            return 2
        if bad:
            print(f"rtt run: --mocap-dropout: no robot {bad[0]} in {scenario.name}",
                  file=sys.stderr)
            return 2
    if args.transport == "memory" and args.backend != "sim":
        print("rtt run: --backend needs --transport zenoh", file=sys.stderr)
        return 2
    if args.transport == "memory" and faults:
        print("rtt run: --fault needs --transport zenoh (faults act on processes and links)",
              file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else default_out(scenario.name, args, seed, faults)
    # Held from here to the run's end, so that `on` is refused before an --out is cleared or
    # a planner compiled; a memory run never sleeps between steps and does not take it.
    with contextlib.ExitStack() as stack:
        try:
            cpu = stack.enter_context(cpu_latency.held(
                args.cpu_latency if args.transport == "zenoh" else cpu_latency.OFF))
        except cpu_latency.CpuLatencyError as exc:
            print(f"rtt run: --cpu-latency on: {exc}", file=sys.stderr)
            return 2
        return _execute(args, scenario, seed, faults, out, cpu)


def _execute(args: argparse.Namespace, scenario, seed: int, faults, out: Path,
             cpu: str) -> int:
    """The run itself, its arguments checked: into `out`, with the CPU latency outcome
    `cpu` (`rtt.cpu_latency`)."""
    from rtt.plan_build_cmd import prebuild

    problem = prepare_out(out, args.force)
    if problem:
        print(f"rtt run: --out {out}: {problem}", file=sys.stderr)
        return 2
    prebuild(scenario)  # once per machine, with progress, before any process needs it
    progress = None if args.quiet else _progress_line
    t0 = time.perf_counter()
    if args.transport == "memory":
        from rtt.memory_run import run_memory

        try:
            run_memory(scenario, args.method, seed, args.steps, progress).write(out)
        except KeyboardInterrupt:
            _end_progress_line()
            print("rtt run: interrupted; an in-memory run writes nothing until it ends",
                  file=sys.stderr)
            return rtt.INTERRUPTED
    else:
        import viz
        from rtt.launcher import LaunchSpec, launch

        spec = LaunchSpec(args.scenario, len(scenario.robots), args.method, seed, out,
                          args.clock, args.steps or scenario.steps, faults, list(args.fault),
                          extra_connect=list(args.zenoh_connect), backend=args.backend,
                          filter=args.filter, horizon=args.horizon,
                          mocap_dropouts=list(args.mocap_dropout))
        mode = "off" if args.no_rerun else ("live" if args.viewer else "file")
        spec.env = viz.launch_env(out, mode, args.rerun_connect)
        code = launch(spec, progress)
        try:
            viz.finish(out, args.rrd)  # a failed run's recording is the one most worth seeing
        except viz.MergeError as exc:
            print(f"rtt run: {exc}", file=sys.stderr)
        if code == rtt.INTERRUPTED:
            _say_interrupted(out)
        if code != 0:
            return code
    wall = time.perf_counter() - t0
    if not args.no_report:
        _write_report(out)
    if not args.quiet:
        _end_progress_line()
    metrics = json.loads((out / "metrics.json").read_text())
    metrics["run"] = {"transport": args.transport, "clock": args.clock if args.transport ==
                      "zenoh" else "memory", "backend": args.backend,
                      "faults": [f.spec for f in faults], "rtt_version": rtt.version(),
                      "cpu_latency": cpu}
    (out / "metrics.json").write_text(json.dumps(metrics))
    print(summary_line(metrics, wall, out))
    if "hardware" in metrics:
        from hardware.launch import flight_line

        print(flight_line(metrics["hardware"]))
    behind = behind_line(metrics, args.clock if args.transport == "zenoh" else "memory")
    if behind:
        print(behind)
    if stopped_early(metrics):
        # e.g. a Control stop part-way: the run is not the experiment asked for, and a
        # script must be able to tell. (A wall-clock step nobody reported in time is not
        # this: the run went on.)
        why = f" ({metrics['ended_early']})" if metrics.get("ended_early") else ""
        print(f"rtt run: the run stopped early{why}: the last report is of step "
              f"{last_reported(metrics)} of {metrics['steps']} (partial results in {out})",
              file=sys.stderr)
        return 1
    return 0


def last_reported(m: dict) -> int:
    return max((k for k, x in enumerate(m["trace"]) if x is not None), default=-1)


# A run whose last few steps have no report (say, its last robot killed near the end) ran.
END_SLACK_STEPS = 3


def stopped_early(m: dict) -> bool:
    """The world ran fewer steps than asked, or no robot reported the last ones."""
    return (len(m["trace"]) < m["steps"]
            or last_reported(m) < m["steps"] - 1 - END_SLACK_STEPS)


def default_out(name: str, args: argparse.Namespace, seed: int, faults) -> Path:
    """runs/NAME-METHOD-sSEED[-memory][-wall][-faulted], with -2, -3, … when that holds a
    run already: a plain second `rtt run` never overwrites the first (or refuses)."""
    parts = [name, args.method, f"s{seed}"]
    if args.transport == "memory":
        parts.append("memory")
    elif args.clock == "wall":
        parts.append("wall")
    if faults:
        parts.append("faulted")
    base = Path("runs") / "-".join(parts)
    out, n = base, 1
    while any((out / f).exists() for f in RUN_FILES):
        n += 1
        out = base.with_name(f"{base.name}-{n}")
    return out


# What a run writes into its directory: a directory holding any of these holds a run.
RUN_FILES = ("metrics.json", "report.png", "run.rrd", "pids.json", "logs", ".rerun-spool")


def prepare_out(out: Path, force: bool) -> str | None:
    """Make `out` ready for one run; the reason it cannot be, or None. A directory holding
    an earlier run is refused unless `force`, which clears that run's files (a second run
    into one directory left the first run's report.png and run.rrd beside the new
    metrics.json)."""
    import shutil

    if out.exists() and not out.is_dir():
        return "is a file, not a directory"
    held = [n for n in RUN_FILES if (out / n).exists()]
    if held and not force:
        return f"holds an earlier run ({', '.join(held)}); pass --force to replace it"
    try:
        out.mkdir(parents=True, exist_ok=True)
        for n in held:
            p = out / n
            shutil.rmtree(p) if p.is_dir() else p.unlink()
        probe = out / ".rtt-write-probe"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        return f"cannot write there ({exc.strerror or exc})"
    return None


def behind_line(m: dict, clock: str) -> str | None:
    """One line when a wall-clock run fell behind real time (metrics' deadlines_missed)."""
    missed = {int(i): n for i, n in m.get("deadlines_missed", {}).items() if n}
    if clock != "wall" or not missed:
        return None
    total, steps = sum(missed.values()), m["steps"] * len(m.get("per_robot", {})) or 1
    worst = ", ".join(f"robot {i}: {n}" for i, n in sorted(missed.items(),
                                                            key=lambda x: -x[1])[:4])
    slip = m.get("clock_slip_s", {}).get("max", 0.0)
    slipped = f"; the world's clock slipped up to {slip:.1f} s" if slip >= 0.05 else ""
    cpu = m.get("run", {}).get("cpu_latency", cpu_latency.HELD)
    idle = (f"; the CPUs were free to sleep deeply between steps ({cpu}; --cpu-latency, "
            "deploy/flight-test.md)" if cpu != cpu_latency.HELD else "")
    return (f"rtt run: fell behind real time: {total} of {steps} robot-steps missed their "
            f"deadline ({worst}){slipped}{idle}; see deadlines_missed in metrics.json")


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


def _end_progress_line() -> None:
    if sys.stderr.isatty():
        sys.stderr.write("\n")


def _say_interrupted(out: Path) -> None:
    """Ctrl-C: the processes were stopped and the world wrote what it had; say so, and how
    much (the progress line used to be left dangling, with no word of partial results)."""
    try:
        m = json.loads((out / "metrics.json").read_text())
        done = f"{m['steps_completed']} of {m['steps']} steps"
    except (OSError, ValueError, KeyError):
        done = "no metrics.json"
    _end_progress_line()
    print(f"rtt run: interrupted; partial results in {out} ({done})", file=sys.stderr)


def _progress_line(done: int, total: int) -> None:
    """`step K/N` over itself on a terminal; into a log or a pipe (CI, `2> run.log`), a
    line a tenth of the way, since carriage returns there ran every update into one line
    ("step 10/50step 20/50")."""
    if sys.stderr.isatty():
        if done == total or done % 10 == 0:
            sys.stderr.write(f"\rstep {done}/{total}")
            sys.stderr.flush()
    elif done == total or done % max(1, total // 10) == 0:
        sys.stderr.write(f"step {done}/{total}\n")
        sys.stderr.flush()
