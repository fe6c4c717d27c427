"""What Rerun recording costs a step: per call (median, p95) and CPU per step, for a
robot-sized and a world-sized step, logging to a spool file; optionally the whole runtime.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/rerun_overhead.py [--steps 600]
        [--gap-ms 5] [--runtime [--scenario mixed --repeats 3]]

`--gap-ms` sleeps between steps, as a process does while it waits on its peers: caches go
cold and the per-call cost is the one a run sees (a tight loop is 2-5x cheaper).
`--runtime` runs `rtt run SCENARIO` with --no-rerun and with recording (alternating) and
compares the lockstep loop time (sum of metrics' step_ms) and the wall time. Figures are
printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import viz  # noqa: E402
from tracking.events import Event  # noqa: E402
from tracking.scenario import load_scenario  # noqa: E402


def robot_step(rec, k, sc, n):
    covs = np.repeat(np.diag([0.04, 0.01])[None], n, 0)
    means = np.array([t.start for t in sc.targets], float) + 0.01 * k
    rec.robot_step(k, k * sc.dt, 0, (0.01 * k, 0.0), "nominal" if k % 50 < 40 else "jammed",
                   means, covs, solve_ms=2.0, plan_age=k % 3, known_zones=["sensing0"],
                   is_coordinator=True)
    if k % 50 == 0:
        rec.events(k, k * sc.dt, [Event(k, 0, "sensing_attack", "sensing0")])


def world_step(rec, k, sc, n):
    truth = np.array([t.start for t in sc.targets], float) + 0.01 * k
    covs = np.repeat(np.diag([0.04, 0.01])[None], n, 0)
    pos = {r.id: np.array(r.start) + 0.01 * k for r in sc.robots}
    rec.world_step(k, k * sc.dt, truth, [[r.id for r in sc.robots]],
                   {"trace": 1.0, "mse": 0.1, "nees": 2.0}, positions=pos,
                   team_means=truth + 0.02, team_covs=covs)


def micro(kind: str, mode: str, steps: int, gap_s: float, sc) -> dict:
    n = len(sc.targets)
    with tempfile.TemporaryDirectory() as d:
        rec = viz.Recorder("world" if kind == "world" else "robot0", mode,
                           spool_dir=Path(d) / "spool", zones=viz.zone_table(sc),
                           primary=kind == "world")
        if kind == "world":
            rec.static_scene(sc.bounds)
        step = world_step if kind == "world" else robot_step
        calls = []
        c0 = time.process_time()
        for k in range(steps):
            t0 = time.perf_counter()
            step(rec, k, sc, n)
            calls.append(time.perf_counter() - t0)
            if gap_s:
                time.sleep(gap_s)
        cpu = time.process_time() - c0
        t0 = time.perf_counter()
        rec.close()
        close_s = time.perf_counter() - t0
    us = np.asarray(calls[10:]) * 1e6
    return {"median_us": float(np.median(us)), "p95_us": float(np.percentile(us, 95)),
            "mean_us": float(us.mean()), "cpu_per_step_us": cpu / steps * 1e6,
            "close_ms": close_s * 1e3}


def runtime(scenario: str, repeats: int) -> None:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    rows: dict[str, list] = {"off": [], "on": []}
    for _ in range(repeats):
        for label, extra in (("off", ["--no-rerun"]), ("on", [])):
            with tempfile.TemporaryDirectory() as d:
                r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "rtt.cli", "run", scenario, "--out", d,
                                "--quiet", "--no-report", *extra], cwd=ROOT, env=env,
                               check=True, capture_output=True)
                wall = time.perf_counter() - t0
                r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                m = json.loads((Path(d) / "metrics.json").read_text())
                loop = sum(m["step_ms"]["series"]) / 1e3
                cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
                rows[label].append((wall, loop, cpu))
                print(f"  {label:3s} wall {wall:6.1f} s  loop {loop:6.2f} s  cpu {cpu:6.2f} s",
                      flush=True)
    med = {k: np.median(np.asarray(v), axis=0) for k, v in rows.items()}
    print(f"{scenario}: median over {repeats} pairs — wall on/off {med['on'][0] / med['off'][0]:.3f}x,"
          f" lockstep loop on/off {med['on'][1] / med['off'][1]:.3f}x,"
          f" CPU +{med['on'][2] - med['off'][2]:.2f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--gap-ms", type=float, default=5.0)
    ap.add_argument("--runtime", action="store_true")
    ap.add_argument("--scenario", default="mixed")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    sc = load_scenario(a.scenario)
    print(f"per step, {a.steps} steps, {a.gap_ms} ms between steps, scenario {a.scenario} "
          f"({len(sc.robots)} robots, {len(sc.targets)} targets)")
    for kind in ("robot", "world"):
        for mode in ("off", "file"):
            r = micro(kind, mode, a.steps, a.gap_ms / 1e3, sc)
            print(f"  {kind:5s} {mode:4s} call median {r['median_us']:7.1f} us  p95 "
                  f"{r['p95_us']:7.1f} us  mean {r['mean_us']:7.1f} us  CPU/step "
                  f"{r['cpu_per_step_us']:7.1f} us  close {r['close_ms']:6.1f} ms", flush=True)
    if a.runtime:
        runtime(a.scenario, a.repeats)


if __name__ == "__main__":
    main()
