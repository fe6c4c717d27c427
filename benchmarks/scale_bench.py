"""Real time at team scale: `rtt run --clock wall` for growing teams, one process per robot.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/scale_bench.py \
        [--sizes 2,4,8,16,24,32] [--steps 300] [--seed 0] [--busy 0] [--out runs/scale]

For each team size M (targets = robots, `rtt scenarios make --robots M --targets M`) it runs
the team in wall clock at dt 0.1 and prints, from metrics.json and from sampling every
child process with psutil:
  on-time   fraction of robot-steps where the robot applied a plan made for that step
            (its coordinator's, or its own while jammed); `local` (plan late) and `dead`
            (no report) are not on time
  changes   leader changes; dead: robots ever `dead`; age: plan_age_max_steps
  step p95  the world's per-step wall time, ms; missed: wall-clock deadlines missed (sum)
  cpu       CPU seconds per second of the step loop (start-up left out) of one agent
            process (median over robots), the coordinator (robot 0), the world, and all
            of them; rss (MB) median per agent; threads: most threads of an agent
  trace     mean trace against the in-memory run of the same scenario and seed
  start     seconds from `rtt run` to the first step (the shape already compiled)
`--busy N` runs N CPU-bound processes beside the team. It writes DIR/scale.json and
DIR/scale.png (on-time fraction and CPU against team size). Figures are measured, never
asserted; tests assert behaviour.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1")
ON_TIME_MODES = ("nominal", "sensing_attacked", "jammed", "escaping")


def rtt(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rtt.cli", *args], env=ENV, text=True,
                          capture_output=True, check=True, **kw)


def _spin(stop) -> None:
    while not stop.is_set():
        sum(i * i for i in range(10_000))


def _sample(pids: dict[str, int], cpu: dict[str, float], rss: dict[str, float],
            threads: dict[str, int]) -> None:
    for name, pid in pids.items():
        try:
            p = psutil.Process(pid)
            t = p.cpu_times()
            cpu[name] = t.user + t.system
            rss[name] = max(rss.get(name, 0.0), p.memory_info().rss / 2**20)
            threads[name] = max(threads.get(name, 0), p.num_threads())
        except psutil.Error:
            pass


def run_team(size: int, steps: int, seed: int, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    scen = out / f"m{size}.yaml"
    scen.write_text(rtt("scenarios", "make", "--robots", str(size), "--targets", str(size),
                        "--seed", str(seed)).stdout)
    # The shape is compiled (once per machine) before anything is timed.
    rtt("plan-build", str(scen))
    mem = out / f"mem{size}"
    rtt("run", str(scen), "--transport", "memory", "--steps", str(steps), "--out", str(mem),
        "--quiet", "--no-report", "--seed", str(seed), "--force")
    run_dir = out / f"wall{size}"
    # A repeat of a size reuses the directory: an old pids.json would be sampled instead.
    shutil.rmtree(run_dir, ignore_errors=True)
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "rtt.cli", "run", str(scen), "--clock",
                             "wall", "--steps", str(steps), "--out", str(run_dir), "--quiet",
                             "--no-report", "--no-rerun", "--seed", str(seed)],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    pids_file = run_dir / "pids.json"
    pids: dict[str, int] = {}
    cpu: dict[str, float] = {}
    rss: dict[str, float] = {}
    threads: dict[str, int] = {}
    first_sample = None
    history: list[tuple[float, dict[str, float]]] = []
    while proc.poll() is None:
        if not pids and pids_file.exists():
            try:
                data = json.loads(pids_file.read_text())
                pids = {"world": data["world"],
                        **{f"robot{i}": p for i, p in data["robots"].items()}}
            except (json.JSONDecodeError, KeyError):
                pids = {}
        if pids:
            _sample(pids, cpu, rss, threads)
            history.append((time.monotonic(), dict(cpu)))
            first_sample = first_sample or time.monotonic()
        time.sleep(0.25)
    log = proc.stdout.read()
    if proc.returncode != 0:
        raise RuntimeError(f"team of {size} failed:\n{log}")
    wall = time.monotonic() - t0
    m = json.loads((run_dir / "metrics.json").read_text())
    mm = json.loads((mem / "metrics.json").read_text())
    modes = [x for r in m["per_robot"].values() for x in r["mode"]]
    on_time = sum(x in ON_TIME_MODES for x in modes) / max(1, len(modes))
    # CPU over the steps only (start-up, imports and planner loading, left out): between
    # the samples 1 s after the first step and 1 s before the last.
    first = t0 + (m.get("startup_s") or 0.0) + 1.0
    last = first + m["steps"] * m["dt"] - 2.0
    window = [h for h in history if first <= h[0] <= last]
    if len(window) >= 2:
        (ta, ca), (tb, cb) = window[0], window[-1]
        run_s = tb - ta
        cpu = {k: cb.get(k, 0.0) - ca.get(k, 0.0) for k in cb}
    else:
        run_s = max(1e-9, m["steps"] * m["dt"])
    agents = [cpu[k] / run_s for k in cpu if k.startswith("robot")]
    mean = lambda xs: float(np.mean([x for x in xs if x is not None]))  # noqa: E731
    return {
        "size": size, "steps": steps, "on_time": on_time,
        "leader_changes": m["leader_changes"],
        "dead_robots": sum("dead" in r["mode"] for r in m["per_robot"].values()),
        "plan_age_max": m["plan_age_max_steps"],
        "step_p95_ms": m["step_ms"]["p95"],
        "deadlines_missed": sum(m.get("deadlines_missed", {}).values()),
        "cpu_agent_median": statistics.median(agents) if agents else None,
        "cpu_coordinator": cpu.get("robot0", 0.0) / run_s,
        "cpu_world": cpu.get("world", 0.0) / run_s,
        "cpu_total": sum(cpu.values()) / run_s,
        "rss_agent_median_mb": statistics.median([rss[k] for k in rss if k.startswith("robot")])
        if rss else None,
        "trace_wall": mean(m["trace"]), "trace_memory": mean(mm["trace"]),
        "solve_p95_ms": m["solve_ms"]["p95"], "whole_run_s": wall,
        "startup_s": m.get("startup_s"),
        "threads_agent_max": max((v for k, v in threads.items() if k.startswith("robot")),
                                 default=None),
    }


def row_line(r: dict) -> str:
    def f(key, spec):
        v = r.get(key)
        return format(v, spec) if v is not None else format("-", ">" + spec.lstrip(">").split(".")[0].rstrip("fd%"))
    return (f"{r['size']:>3} {100 * r['on_time']:>7.2f}% {r['leader_changes']:>7} "
            f"{r['dead_robots']:>4} {r['plan_age_max']:>3} {f('step_p95_ms', '>8.1f')} "
            f"{r['deadlines_missed']:>6} {f('cpu_agent_median', '>9.3f')} "
            f"{f('cpu_coordinator', '>9.3f')} {f('cpu_world', '>9.3f')} {f('cpu_total', '>7.2f')} "
            f"{f('rss_agent_median_mb', '>6.0f')} {f('trace_wall', '>10.3f')} "
            f"{f('trace_memory', '>7.3f')} {f('startup_s', '>6.1f')} {f('threads_agent_max', '>4d')}")


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = [r["size"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(sizes, [100 * r["on_time"] for r in rows], "o-")
    a.axhline(99, ls="--", c="grey", lw=0.8)
    a.set(xlabel="robots (= targets)", ylabel="robot-steps with an on-time plan (%)",
          title="on time, wall clock dt 0.1 s")
    b.plot(sizes, [r["cpu_total"] for r in rows], "o-", label="all processes")
    b.plot(sizes, [r["cpu_coordinator"] for r in rows], "s-", label="coordinator (robot 0)")
    b.plot(sizes, [r["cpu_agent_median"] for r in rows], "^-", label="agent, median")
    b.axhline(os.cpu_count() or 2, ls="--", c="grey", lw=0.8, label="cores")
    b.set(xlabel="robots (= targets)", ylabel="CPU s per run s", title="CPU")
    b.legend()
    for ax in (a, b):  # team sizes, not a continuum (two sizes drew ticks at 2.25, 2.5, …)
        ax.set_xticks(sizes)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="2,4,8,16,24,32")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--busy", type=int, default=0, help="CPU-bound processes beside the team")
    ap.add_argument("--out", default="runs/scale")
    a = ap.parse_args()
    out = Path(a.out)
    stop = mp.Event()
    spinners = [mp.Process(target=_spin, args=(stop,), daemon=True) for _ in range(a.busy)]
    for s in spinners:
        s.start()
    rows = []
    try:
        print(f"{'M':>3} {'on-time':>8} {'changes':>7} {'dead':>4} {'age':>3} {'step p95':>8} "
              f"{'missed':>6} {'cpu/agent':>9} {'cpu coord':>9} {'cpu world':>9} "
              f"{'cpu all':>7} {'rss MB':>6} {'trace wall':>10} {'memory':>7} {'start':>6} "
              f"{'thr':>4}", flush=True)
        for size in [int(x) for x in a.sizes.split(",")]:
            r = run_team(size, a.steps, a.seed, out / f"m{size}")
            rows.append(r)
            print(row_line(r), flush=True)
    finally:
        stop.set()
        for s in spinners:
            s.join(5)
    print(f"load average {os.getloadavg()[0]:.2f}; busy processes beside the team: {a.busy}")
    (out / "scale.json").write_text(json.dumps(rows, indent=1))
    if rows:
        figure(rows, out / "scale.png")
        print(f"wrote {out / 'scale.json'} and {out / 'scale.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
