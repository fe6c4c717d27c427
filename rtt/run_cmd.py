"""`rtt run`: one whole scenario, written to DIR/metrics.json."""

from __future__ import annotations

import argparse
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
    p.add_argument("--transport", choices=["memory"], default="memory",
                   help="memory: world and every robot in this one process")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rtt.memory_run import run_memory
    from rtt.scenarios_cmd import load_or_exit

    scenario = load_or_exit(args.scenario)
    seed = scenario.seed if args.seed is None else args.seed
    if args.steps is not None and args.steps <= 0:
        print(f"rtt run: --steps: must be positive, got {args.steps}", file=sys.stderr)
        return 2
    out = Path(args.out or f"runs/{scenario.name}-{args.method}-s{seed}")
    progress = None if args.quiet else _progress_line
    t0 = time.perf_counter()
    rec = run_memory(scenario, args.method, seed, args.steps, progress)
    wall = time.perf_counter() - t0
    path = rec.write(out)
    if not args.quiet:
        sys.stderr.write("\n")
    m = rec.to_dict()
    print(f"{scenario.name} {args.method} seed {seed}: {rec.steps_completed}/{rec.steps} steps "
          f"in {wall:.1f} s, mean trace {sum(rec.trace) / len(rec.trace):.3f}, "
          f"mean mse {sum(rec.mse) / len(rec.mse):.4f}, "
          f"solve median {m['solve_ms']['median']:.2f} ms -> {path}")
    return 0


def _progress_line(done: int, total: int) -> None:
    if done == total or done % 10 == 0:
        sys.stderr.write(f"\rstep {done}/{total}")
        sys.stderr.flush()
