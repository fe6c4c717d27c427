"""`rtt bench`: the Monte Carlo comparison of methods, its summary, figures and table."""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

from rtt.flags import add_horizon_flag, horizon_error
from tracking.methods import Method
from tracking.scenario_spec import FILTERS

EXIT_INTERRUPTED = 130
BAR_WIDTH = 30


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench", help="Monte Carlo: every scenario × method × seed, summary and figures",
        description="Run every SCENARIO × method × seed in parallel worker processes. Each "
        "run goes to DIR/runs/SCENARIO/METHOD/seed-K/metrics.json; a rerun with the same "
        "--out skips runs already complete. Then writes DIR/summary.json (mean ± std over "
        "seeds), DIR/SCENARIO_trace_mse.png (the paper's figure pair) and DIR/results.md.")
    p.add_argument("scenario", nargs="+", help="shipped scenario names or scenario file paths")
    p.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10)")
    p.add_argument("--methods", default=",".join(m.value for m in Method),
                   help="comma-separated, from: " + ", ".join(m.value for m in Method))
    p.add_argument("--out", default="runs/bench", help="output directory (default runs/bench)")
    p.add_argument("--jobs", type=int, default=0, help="worker processes (default: one per core)")
    p.add_argument("--transport", choices=["memory", "zenoh"], default="memory",
                   help="memory (default): the in-process reference run; zenoh: each run is "
                   "an `rtt run` with one OS process per robot")
    p.add_argument("--steps", type=int, default=None, help="default: each scenario's steps")
    p.add_argument("--reports", action="store_true", help="also draw report.png for every run")
    p.add_argument("--filter", choices=FILTERS, default=None,
                   help="the measurement update of every run (default: each scenario's "
                   "estimator.filter)")
    add_horizon_flag(p)
    p.add_argument("--doc", default=None, metavar="FILE",
                   help="also put the results table into FILE (between its bench markers, "
                   "the rest of the file is kept) and the figures into FILE's figures/ folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rtt.bench import BenchSpec, options_conflict, run_bench
    from rtt.scenarios_cmd import load_or_exit

    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    bad = [m for m in methods if m not in {x.value for x in Method}]
    if bad or not methods:
        print(f"rtt bench: --methods: unknown {', '.join(bad) or '(none given)'}; choose from "
              + ", ".join(m.value for m in Method), file=sys.stderr)
        return 2
    for name, value in (("--seeds", args.seeds), ("--steps", args.steps), ("--jobs", args.jobs)):
        if value is not None and (value < 0 or (value == 0 and name != "--jobs")):
            print(f"rtt bench: {name}: must be positive, got {value}", file=sys.stderr)
            return 2
    if (bad := horizon_error(args.horizon)) is not None:
        print(f"rtt bench: {bad}", file=sys.stderr)
        return 2
    for s in args.scenario:
        load_or_exit(s)  # a bad scenario is a one-line error before any worker starts
    spec = BenchSpec(tuple(dict.fromkeys(args.scenario)), methods, args.seeds, Path(args.out),
                     args.jobs, args.transport, args.steps, args.reports, args.filter,
                     args.horizon)
    if (bad := options_conflict(spec)) is not None:
        print(f"rtt bench: {bad}", file=sys.stderr)
        return 2
    bar = ProgressBar()
    t0 = time.perf_counter()
    result = run_bench(spec, bar)
    bar.finish()
    wall = time.perf_counter() - t0
    counts = (f"ran {result.ran}, skipped {result.skipped} (already complete), failed "
              f"{len(result.failed)}")
    for f in result.failed:
        print(f"rtt bench: failed: {f}", file=sys.stderr)
    if result.interrupted:
        print(f"rtt bench: interrupted after {wall:.1f} s: {counts}; rerun the same command "
              "to finish")
        return EXIT_INTERRUPTED
    outputs = finish(spec, Path(args.doc) if args.doc else None)
    print(f"rtt bench: {counts} in {wall:.1f} s -> " + ", ".join(str(p) for p in outputs))
    return 1 if result.failed else 0


def finish(spec, doc: Path | None) -> list[Path]:
    """summary.json, the figure pair per scenario, results.md (and the doc, if asked)."""
    from rtt.bench import (load_cells, names_of, results_markdown, update_doc, write_atomic,
                           write_summary)
    from rtt.figures import trace_mse_figure

    cells = load_cells(spec, names_of(spec.scenarios))
    outputs = [write_summary(spec, cells)]
    figures = {name: trace_mse_figure(name, by_method, spec.out / f"{name}_trace_mse.png")
               for name, by_method in cells.items()}
    outputs += figures.values()
    table = results_markdown(spec, cells, {n: p.name for n, p in figures.items()})
    results = spec.out / "results.md"
    write_atomic(results, table)
    outputs.append(results)
    if doc is not None:
        fig_dir = doc.parent / "figures"
        fig_dir.mkdir(parents=True, exist_ok=True)
        for p in figures.values():
            shutil.copyfile(p, fig_dir / p.name)
        update_doc(doc, results_markdown(spec, cells, {n: f"figures/{p.name}"
                                                       for n, p in figures.items()}))
        outputs.append(doc)
    return outputs


class ProgressBar:
    """A one-line text bar on stderr, redrawn in place."""

    def __init__(self, stream=sys.stderr) -> None:
        self.stream = stream
        self.t0 = time.perf_counter()
        self.drawn = False

    def __call__(self, finished: int, total: int, result) -> None:
        frac = finished / total if total else 1.0
        filled = int(round(BAR_WIDTH * frac))
        elapsed = time.perf_counter() - self.t0
        done_now = finished - result.skipped  # run in this session
        left = total - finished
        eta = f", ~{elapsed / done_now * left:.0f} s left" if done_now and left else ""
        fail = f", {len(result.failed)} failed" if result.failed else ""
        self.stream.write(f"\r[{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {finished}/{total} "
                          f"runs ({result.skipped} skipped{fail}){eta}   ")
        self.stream.flush()
        self.drawn = True

    def finish(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
