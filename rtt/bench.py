"""Monte Carlo bench: every scenario × method × seed, in worker processes, resumable.

Pure of the command line: `rtt.bench_cmd` parses flags and draws the progress bar.
Each run lands in `OUT/runs/SCENARIO/METHOD/seed-K/metrics.json`, written by rename so a
killed bench never leaves a half file; a rerun skips every run whose file is complete.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import platform
import re
import signal
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rtt.flags import option_argv

log = logging.getLogger("rtt.bench")

# Workers are spawned, not forked: a fork would copy CasADi/OpenBLAS state mid-use.
_MP_CONTEXT = "spawn"

# The same floating point on every x86-64 machine with AVX2 (2013 on). A run's numbers are
# chaotic in a float's last bit (a rounding difference parts the robots' paths a few steps
# later), and numpy and OpenBLAS pick their kernels by the CPU: the same commit gave another
# docs/results.md table on an AVX-512 machine (mixed vanilla mean trace 1.810 against
# 1.608) than on the one the table was made on; numpy's AVX-512 loops made the difference
# (OpenBLAS chose its Haswell kernels there anyway). So every bench worker runs numpy's
# AVX2 loops and OpenBLAS's Haswell kernels, and the table regenerated to the digit. (The
# compiled planner is portable already: -O1, no -march.) Elsewhere (ARM) the kernels are
# the machine's own.
REPRODUCIBLE_FLOATS = ({"OPENBLAS_CORETYPE": "Haswell",
                        "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}
                       if platform.machine() in ("x86_64", "AMD64") else {})


@dataclass(frozen=True)
class RunKey:
    scenario: str  # as given: shipped name or path; the run directory uses the loaded name
    name: str  # the scenario's `name`
    method: str
    seed: int


@dataclass(frozen=True)
class BenchSpec:
    scenarios: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: int
    out: Path
    jobs: int = 0  # 0: one per core
    transport: str = "memory"  # memory | zenoh
    steps: int | None = None  # None: each scenario's own
    reports: bool = False  # also draw report.png per run (costs ~0.3 s a run)
    filter: str | None = None  # the measurement update of every run; None: each scenario's
    horizon: int | None = None  # the planner look-ahead of every run; None: each scenario's


@dataclass
class BenchResult:
    ran: int = 0
    skipped: int = 0
    failed: list[str] = field(default_factory=list)
    interrupted: bool = False


# What every run in an --out folder was made with beyond its key (scenario, method, seed).
# A run counts as done by its metrics.json alone, so without this a rerun with another
# --horizon, --filter, --steps or --transport skipped every run and tabled the old ones
# under the new options.
OPTIONS_FILE = "bench-options.json"


def run_options(spec: BenchSpec) -> dict:
    return {"transport": spec.transport, "steps": spec.steps, "filter": spec.filter,
            "horizon": spec.horizon}


def options_conflict(spec: BenchSpec) -> str | None:
    """Why `spec` cannot resume the runs in its --out folder, or None."""
    try:
        made = json.loads((spec.out / OPTIONS_FILE).read_text())
    except (OSError, ValueError):
        return None
    differ = [k for k, v in run_options(spec).items() if made.get(k) != v]
    if not differ:
        return None
    was = ", ".join(f"{k} {made.get(k)}" for k in differ)
    now = ", ".join(f"{k} {run_options(spec)[k]}" for k in differ)
    return (f"{spec.out} holds runs made with {was}, not {now} (None: each scenario's "
            f"own); use another --out")


def run_dir(out: Path, key: RunKey) -> Path:
    return out / "runs" / key.name / key.method / f"seed-{key.seed}"


def is_complete(metrics_path: Path) -> bool:
    """A run counts as done when its file parses and every step was recorded."""
    try:
        m = json.loads(metrics_path.read_text())
        return int(m["steps_completed"]) == int(m["steps"]) > 0
    except (OSError, ValueError, KeyError, TypeError):
        return False


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def names_of(scenarios: Iterable[str]) -> dict[str, str]:
    """Scenario argument → its `name`, the directory the runs go to."""
    from tracking.scenario import load_scenario

    return {s: load_scenario(s).name for s in scenarios}


def plan(spec: BenchSpec, names: dict[str, str]) -> tuple[list[RunKey], list[RunKey]]:
    """(to run, already complete), in scenario, method, seed order."""
    todo, done = [], []
    for s in spec.scenarios:
        for m in spec.methods:
            for seed in range(spec.seeds):
                key = RunKey(s, names[s], m, seed)
                (done if is_complete(run_dir(spec.out, key) / "metrics.json") else todo).append(key)
    return todo, done


# ---------------------------------------------------------------------------------------
# Workers
# ---------------------------------------------------------------------------------------


def _worker_init() -> None:
    # Ctrl-C is the parent's to handle: it stops the pool. A Python-level handler (not
    # SIG_IGN) so that `rtt run` children, after exec, get the default SIGINT back.
    signal.signal(signal.SIGINT, lambda *_: None)
    # The parent stops the pool with SIGTERM; raising lets `finally` stop a zenoh child.
    signal.signal(signal.SIGTERM, _raise_exit)
    os.environ["OPENBLAS_NUM_THREADS"] = "1"


def _raise_exit(*_) -> None:
    raise SystemExit(143)


def execute(job: tuple[RunKey, BenchSpec]) -> tuple[RunKey, str | None]:
    """One run into its directory; returns (key, error text or None)."""
    key, spec = job
    target = run_dir(spec.out, key)
    try:
        if spec.transport == "zenoh":
            _run_zenoh(key, spec, target)
        else:
            _run_memory(key, spec, target)
        if spec.reports:
            from rtt.report import write_report

            write_report(target)
    except Exception as exc:  # noqa: BLE001 - one bad run must not sink the bench
        return key, f"{type(exc).__name__}: {exc}"
    return key, None


def _run_memory(key: RunKey, spec: BenchSpec, target: Path) -> None:
    from rtt.memory_run import run_memory
    from tracking.scenario import load_scenario, with_options

    rec = run_memory(with_options(load_scenario(key.scenario), spec.filter, spec.horizon),
                     key.method, key.seed, spec.steps)
    write_atomic(target / "metrics.json", json.dumps(rec.to_dict()))


def _run_zenoh(key: RunKey, spec: BenchSpec, target: Path) -> None:
    target.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target, prefix=".zenoh-") as tmp:
        cmd = [sys.executable, "-m", "rtt.cli", "run", key.scenario, "--method", key.method,
               "--seed", str(key.seed), "--transport", "zenoh", "--out", tmp, "--no-report",
               "--quiet"]
        if spec.steps is not None:
            cmd += ["--steps", str(spec.steps)]
        cmd += option_argv(spec.filter, spec.horizon)
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        try:
            _, err = proc.communicate()
        finally:
            if proc.poll() is None:  # we are being stopped: let the launcher clean up
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
        if proc.returncode != 0:
            raise RuntimeError(f"rtt run exited {proc.returncode}: {err.strip()[-400:]}")
        # Same filesystem, so the rename is atomic.
        os.replace(Path(tmp) / "metrics.json", target / "metrics.json")


# ---------------------------------------------------------------------------------------
# The pool
# ---------------------------------------------------------------------------------------

Progress = Callable[[int, int, BenchResult], None]  # (finished, total, result so far)


def worker_pool(jobs: int):
    """The bench's spawned workers, started with REPRODUCIBLE_FLOATS in their environment
    (numpy reads it at import, before any initializer could set it). This process's own
    environment is left as it was: a test's later `rtt run` children must compute like the
    test process itself, or lockstep would part from memory."""
    saved = {k: os.environ.get(k) for k in REPRODUCIBLE_FLOATS}
    os.environ.update(REPRODUCIBLE_FLOATS)
    try:
        return mp.get_context(_MP_CONTEXT).Pool(jobs, initializer=_worker_init)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_bench(spec: BenchSpec, progress: Progress | None = None) -> BenchResult:
    """Runs what is missing. On Ctrl-C, stops the workers and returns with `interrupted`:
    finished runs are on disk, the one in flight is discarded whole."""
    todo, done = plan(spec, names_of(spec.scenarios))
    result = BenchResult(skipped=len(done))
    total = len(todo) + len(done)
    if progress:
        progress(len(done), total, result)
    if not todo:
        return result
    write_atomic(spec.out / OPTIONS_FILE, json.dumps(run_options(spec)) + "\n")
    pool = worker_pool(max(1, min(spec.jobs or os.cpu_count() or 1, len(todo))))
    try:
        for key, err in pool.imap_unordered(execute, [(k, spec) for k in todo]):
            if err is None:
                result.ran += 1
            else:
                result.failed.append(f"{key.name}/{key.method}/seed-{key.seed}: {err}")
            if progress:
                progress(result.ran + result.skipped + len(result.failed), total, result)
        pool.close()
        pool.join()
    except KeyboardInterrupt:
        result.interrupted = True
        _stop(pool)
    return result


def _stop(pool, grace_s: float = 10.0) -> None:
    """terminate() and join() the pool, but never wait on it for good: once, in a full
    test suite, a Ctrl-C'd bench hung in join() for good, its SIGTERM'd worker back in
    the task queue's get(), waiting for the lock that terminate() holds (its SystemExit
    lost, most likely raised inside a destructor, where Python only prints it). Workers
    still there after `grace_s` are killed; every finished run is already on disk."""
    stopper = threading.Thread(target=lambda: (pool.terminate(), pool.join()), daemon=True)
    stopper.start()
    stopper.join(grace_s)
    if stopper.is_alive():
        log.warning("bench: the worker pool did not stop in %.0f s; killing its workers",
                    grace_s)
        for child in mp.active_children():
            child.kill()


# ---------------------------------------------------------------------------------------
# Summary
# ---------------------------------------------------------------------------------------

STAT_NAMES = ("mean_trace", "mean_mse", "final_trace", "sensing_attacks", "comm_attacks",
              "steps_in_zones", "mean_nees")


@dataclass(frozen=True)
class RunStats:
    """One run reduced to the bench's numbers."""

    mean_trace: float
    mean_mse: float
    final_trace: float
    sensing_attacks: int
    comm_attacks: int
    steps_in_zones: int
    mean_nees: float

    @classmethod
    def of(cls, m: dict) -> "RunStats":
        # None marks a step nobody reported (every robot dead): not a zero, not a number.
        trace = _numbers(m["trace"])
        trace = trace[np.isfinite(trace)]
        kinds = [e["kind"] for e in m["events"]]
        return cls(float(np.mean(trace)) if trace.size else float("nan"),
                   _nanmean(m["mse"]),
                   float(trace[-1]) if trace.size else float("nan"),
                   kinds.count("sensing_attack"), kinds.count("comm_attack"),
                   int(m["time_in_zones_steps"]), _nanmean(m["nees"]))


@dataclass
class Cell:
    """One scenario × method over its seeds: numbers and the per-step series."""

    seeds: list[int]
    stats: list[RunStats]
    trace: np.ndarray  # seeds × steps, NaN where nobody reported
    mse: np.ndarray
    dt: float

    def summary(self) -> dict:
        out: dict = {"seeds": len(self.seeds)}
        for name in STAT_NAMES:
            vals = np.array([getattr(s, name) for s in self.stats], float)
            out[name] = {"mean": _finite(np.nanmean(vals)),
                         "std": _finite(np.nanstd(vals, ddof=1) if len(vals) > 1 else 0.0)}
        return out


def _numbers(xs: Iterable) -> np.ndarray:
    return np.array([np.nan if x is None else x for x in xs], float)


def _nanmean(xs: Iterable) -> float:
    a = _numbers(xs)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


def _finite(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def load_cells(spec: BenchSpec, names: dict[str, str]) -> dict[str, dict[str, Cell]]:
    """Complete runs only, grouped by scenario name then method."""
    cells: dict[str, dict[str, Cell]] = {}
    for s in spec.scenarios:
        for meth in spec.methods:
            seeds, stats, traces, mses, dt = [], [], [], [], 0.0
            for seed in range(spec.seeds):
                path = run_dir(spec.out, RunKey(s, names[s], meth, seed)) / "metrics.json"
                if not is_complete(path):
                    continue
                m = json.loads(path.read_text())
                seeds.append(seed)
                stats.append(RunStats.of(m))
                traces.append(_numbers(m["trace"]))
                mses.append(_numbers(m["mse"]))
                dt = float(m["dt"])
            if seeds:
                cells.setdefault(names[s], {})[meth] = Cell(seeds, stats, np.vstack(traces),
                                                            np.vstack(mses), dt)
    return cells


def write_summary(spec: BenchSpec, cells: dict[str, dict[str, Cell]]) -> Path:
    summary = {
        "seeds": spec.seeds, "methods": list(spec.methods), "transport": spec.transport,
        "steps": spec.steps, "filter": spec.filter, "horizon": spec.horizon,
        "std": "sample standard deviation over seeds (ddof 1)",
        "stats": {"mean_trace": "run mean of trace[]", "mean_mse": "run mean of mse[]",
                  "final_trace": "last trace[]", "sensing_attacks": "sensing_attack events",
                  "comm_attacks": "comm_attack events",
                  "steps_in_zones": "time_in_zones_steps (robot-steps)",
                  "mean_nees": "run mean of nees[] (2 for a consistent filter)"},
        "scenarios": {name: {m: c.summary() for m, c in by_method.items()}
                      for name, by_method in cells.items()},
    }
    path = spec.out / "summary.json"
    write_atomic(path, json.dumps(summary, indent=1))
    return path


# ---------------------------------------------------------------------------------------
# The results table (markdown)
# ---------------------------------------------------------------------------------------

DOC_BEGIN = "<!-- bench:begin (generated by rtt bench --doc; edits here are overwritten) -->"
DOC_END = "<!-- bench:end -->"
_BLOCK = re.compile(r"<!-- bench:begin.*?-->.*?<!-- bench:end -->", re.S)
_COLUMNS = (("mean_trace", "mean trace [m²]", 3), ("mean_mse", "mean MSE [m²]", 4),
            ("final_trace", "final trace [m²]", 3), ("sensing_attacks", "sensing attacks", 1),
            ("comm_attacks", "comm attacks", 1), ("steps_in_zones", "robot-steps in zones", 1),
            ("mean_nees", "mean NEES", 2))


def _pm(stat: dict, digits: int) -> str:
    if stat["mean"] is None:
        return "–"
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def results_markdown(spec: BenchSpec, cells: dict[str, dict[str, Cell]],
                     figures: dict[str, str]) -> str:
    """Per scenario: the table of mean ± std over seeds, then its figure."""
    from rtt.figures import ordered

    steps = "each scenario's steps" if spec.steps is None else f"{spec.steps} steps"
    update = "" if spec.filter is None else f", filter {spec.filter}"
    update += "" if spec.horizon is None else f", planner horizon {spec.horizon}"
    lines = [f"Seeds 0–{spec.seeds - 1}, {steps}, transport {spec.transport}{update}; every "
             "cell is mean ± sample std over seeds of one number per run.", ""]
    for name, by_method in cells.items():
        lines += [f"### {name}", "",
                  "| method | " + " | ".join(c[1] for c in _COLUMNS) + " |",
                  "|---|" + "---:|" * len(_COLUMNS)]
        for m in ordered(by_method):
            s = by_method[m].summary()
            lines.append(f"| {m} | " + " | ".join(_pm(s[k], d) for k, _, d in _COLUMNS) + " |")
        lines.append("")
        if name in figures:
            lines += [f"![{name}: trace and MSE, mean ± 1 std over seeds]({figures[name]})", ""]
    return "\n".join(lines)


def update_doc(path: Path, table: str) -> None:
    """Replaces what lies between the bench markers of `path`, keeping the prose around it.
    Any `<!-- bench:begin ... -->` opens the block, so a hand-written marker works too."""
    block = f"{DOC_BEGIN}\n{table.rstrip()}\n{DOC_END}"
    text = path.read_text() if path.exists() else ""
    found = _BLOCK.search(text)
    if found:
        text = text[:found.start()] + block + text[found.end():]
    else:
        text = (text.rstrip() + "\n\n" if text.strip() else "") + block + "\n"
    write_atomic(path, text)
