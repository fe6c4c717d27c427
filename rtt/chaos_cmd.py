"""`rtt chaos`: a seeded fault-injection campaign, every run checked for recovery."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from dataclasses import asdict
from pathlib import Path

from rtt.bench_cmd import EXIT_INTERRUPTED


def register(sub: argparse._SubParsersAction) -> None:
    # No import of rtt.chaos here: every rtt process (each robot too) builds this parser.
    p = sub.add_parser(
        "chaos", help="fault-injection campaign: seeded nemesis schedules, every run checked",
        description="Run a seeded campaign of fault schedules (kill, freeze, cut, drop, delay, "
        "partition; on the leader or a robot; shorter and longer than the lease; several at "
        "once) as real processes, and check each run: it completes and leaves no process; "
        "after every fault window (+ lease + 3 steps) each connected set of live robots "
        "follows one leader under one term; no live robot goes two steps without a report; "
        "5 s after the last fault the trace is within 2x the fault-free run's (of the "
        "survivors, after a kill) and the NEES is consistent. Writes "
        "DIR/runs/ID/{metrics,verdict}.json, DIR/summary.{json,md}, a figure per scenario "
        "and DIR/recovery_times.png. A rerun with the same flags skips the runs already "
        "judged. Exit 0: no violation; 1: violations (each with the `rtt run` that "
        "reproduces it); 2: bad input; 130: interrupted.")
    p.add_argument("scenario", nargs="*",
                   help="shipped names or scenario files (default: generated teams, "
                   "`rtt scenarios make --robots M --targets M`, M from --robots)")
    p.add_argument("--lockstep", type=int, default=30, metavar="N",
                   help="lockstep runs (default 30)")
    p.add_argument("--wall", type=int, default=10, metavar="N",
                   help="wall-clock runs, one at a time after the lockstep ones (default 10)")
    p.add_argument("--robots", default="2-6", metavar="LO-HI",
                   help="team sizes of the generated teams (default 2-6)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    p.add_argument("--steps", type=int, default=None,
                   help="steps per run (default 150, the least that leaves room for the trace "
                   "check after the latest fault)")
    p.add_argument("--out", default="runs/chaos", help="output directory (default runs/chaos)")
    p.add_argument("--jobs", type=int, default=1,
                   help="lockstep runs at a time (default 1; wall-clock runs go one by one)")
    p.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="hand every run to this Dask distributed scheduler (e.g. "
                   "tcp://10.0.0.5:8786) instead of running here; workers need rtt and "
                   "`pip install 'rtt[cluster]'`, one task at a time (--nthreads 1)")
    p.add_argument("--rejudge", action="store_true",
                   help="run nothing: judge every run on disk again (after a change of the "
                   "rules) and rewrite the summary and figures")
    p.add_argument("--force", action="store_true",
                   help="use --out even if it holds another campaign (its runs are replaced)")
    p.set_defaults(func=run)


def _fail(text: str) -> int:
    print(f"rtt chaos: {text}", file=sys.stderr)
    return 2


def _sizes(text: str) -> tuple[int, int] | None:
    lo, _, hi = text.partition("-")
    try:
        a, b = int(lo), int(hi or lo)
    except ValueError:
        return None
    return (a, b) if 2 <= a <= b <= 32 else None


def _teams(args, out: Path) -> list[tuple[str, int]] | str:
    """(scenario, robots) to draw from; generated ones are written into DIR/scenarios/."""
    from rtt.scenarios_cmd import load_or_exit
    from tracking.scenario import dump_yaml, make_scenario

    if args.scenario:
        teams = [(s, len(load_or_exit(s).robots)) for s in dict.fromkeys(args.scenario)]
        lone = [s for s, m in teams if m < 2]
        if lone:  # nobody to fail over to, nothing to partition
            return f"{lone[0]}: a campaign needs teams of 2 robots or more"
        return teams
    sizes = _sizes(args.robots)
    if sizes is None:
        return f"--robots: expected LO-HI with 2 <= LO <= HI <= 32, got {args.robots!r}"
    teams = []
    for m in range(sizes[0], sizes[1] + 1):
        path = out / "scenarios" / f"team-{m}.yaml"
        path.parent.mkdir(parents=True, exist_ok=True)
        text = dump_yaml(make_scenario(m, m, 0))
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
        teams.append((str(path), m))
    return teams


def run(args: argparse.Namespace) -> int:
    from rtt import chaos, chaos_report
    from rtt.bench import write_atomic
    from rtt.bench_cmd import ProgressBar
    from rtt.plan_build_cmd import prebuild
    from rtt.scenarios_cmd import load_or_exit

    for name, value in (("--lockstep", args.lockstep), ("--wall", args.wall)):
        if value < 0:
            return _fail(f"{name}: must be 0 or more, got {value}")
    if args.lockstep + args.wall == 0:
        return _fail("nothing to run: --lockstep and --wall are both 0")
    if args.jobs < 1:
        return _fail(f"--jobs: must be 1 or more, got {args.jobs}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return _fail(f"--out {out}: is a file, not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return _fail(f"--out {out}: cannot write there ({exc.strerror or exc})")
    teams = _teams(args, out)
    if isinstance(teams, str):
        return _fail(teams)
    dts = {load_or_exit(s).dt for s, _ in teams}
    need = max(chaos.min_steps(dt) for dt in dts)
    steps = args.steps if args.steps is not None else max(chaos.DEFAULT_STEPS, need)
    if steps < need:
        return _fail(f"--steps: at least {need} (faults may end at "
                     f"{chaos.LAST_START_S + chaos.LONG_S[1]:g} s and the trace is checked "
                     f"{chaos.TRACE_AFTER_S + chaos.TRACE_WINDOW_S:g} s later), got {steps}")
    runs = chaos.draw_campaign(args.seed, args.lockstep, args.wall, teams, steps)
    plan_path = out / "campaign.json"
    plan = {"seed": args.seed, "runs": [asdict(r) for r in runs]}
    try:
        held = json.loads(plan_path.read_text())
    except (OSError, ValueError):
        held = None
    if held is not None and json.loads(json.dumps(plan)) != held and not args.force:
        return _fail(f"--out {out}: holds another campaign (campaign.json); pass --force to "
                     "replace it, or choose another --out")
    write_atomic(plan_path, json.dumps(plan, indent=1))
    t0 = time.perf_counter()
    if args.rejudge:
        res = chaos.CampaignResult(chaos.rejudge(runs, out))
        res.skipped = len(res.verdicts)
    elif args.cluster:
        try:
            from rtt.chaos_cluster import run_on_cluster
        except ModuleNotFoundError as exc:
            return _fail(f"--cluster needs Dask's distributed ({exc.name} is missing): "
                         "pip install 'rtt[cluster]'")
        bar = ProgressBar()
        try:
            res = run_on_cluster(runs, out, args.cluster, bar)
        except OSError as exc:  # no scheduler there (distributed raises OSError on timeout)
            bar.finish()
            return _fail(f"--cluster {args.cluster}: {exc}")
        bar.finish()
    else:
        for s in dict.fromkeys(s for s, _ in teams):
            prebuild(load_or_exit(s))  # once per machine, before any run needs it
        bar = ProgressBar()
        res = chaos.run_campaign(runs, out, args.jobs, bar)
        bar.finish()
    wall = time.perf_counter() - t0
    command = shlex.join(["rtt", "chaos", *sys.argv[2:]]) if len(sys.argv) > 2 else "rtt chaos"
    s = chaos_report.summary(res.verdicts)
    write_atomic(out / "summary.json", json.dumps(s, indent=1))
    write_atomic(out / "summary.md", chaos_report.markdown(s, res.verdicts, command))
    figures = chaos_report.trace_figures(
        out, res.verdicts, lambda r, m: chaos.reference(out, r, m))
    figures.append(chaos_report.distribution_figure(out, s))
    for v in res.verdicts:
        for x in v.violations:
            at = f" at step {x['step']}" if "step" in x else ""
            print(f"rtt chaos: {v.run['id']} {x['invariant']}{at}: {x['detail']}\n"
                  f"  reproduce: {v.command}", file=sys.stderr)
    counts = (f"judged {len(res.verdicts)} runs again" if args.rejudge else
              f"ran {res.ran}, skipped {res.skipped} (already judged)")
    if res.interrupted:
        print(f"rtt chaos: interrupted after {wall:.1f} s: {counts}; rerun the same command "
              "to finish")
        return EXIT_INTERRUPTED
    print(f"rtt chaos: {counts} in {wall:.1f} s: {s['violations']} violations in "
          f"{len(s['runs_violating'])} of {s['runs']} runs -> {out / 'summary.md'}, "
          + ", ".join(str(p) for p in figures))
    return 1 if s["violations"] else 0
