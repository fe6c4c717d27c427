"""Runtime benchmarks: Zenoh lockstep vs in-memory, per-step overhead, failover, scale.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/runtime_bench.py [--repeats 3] \
        [--only lockstep|wake|lockstep16|failover|sixteen]

`wake`: the same computation's CPU time back to back and after a sleep (docs/runtime.md,
"Why a lockstep step over Zenoh stays above 2× here").

Prints medians and p95s. Each figure is measured, not asserted: tests assert behaviour.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rtt.memory_run import run_memory  # noqa: E402
from tracking.scenario import load_scenario  # noqa: E402
from transport import keys  # noqa: E402
from transport.config import free_tcp_port, loopback_settings  # noqa: E402

ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1")


def rtt(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rtt.cli", *args], env=ENV, text=True,
                          capture_output=True, check=True)


def pct(values, q):
    return float(np.percentile(np.asarray(values, float), q))


def lockstep_vs_memory(repeats: int) -> None:
    sc = load_scenario("sensing")
    mem_wall, zen_wall, mem_loop, zen_loop, mem_steps, zen_steps = [], [], [], [], [], []
    mem_solve, zen_solve = [], []
    for r in range(repeats):
        t0 = time.perf_counter()
        m = run_memory(sc, "resilient", 0).to_dict()
        mem_wall.append(time.perf_counter() - t0)
        mem_loop.append(sum(m["step_ms"]["series"]) / 1e3)
        mem_steps += m["step_ms"]["series"]
        mem_solve.append(m["solve_ms"]["median"])
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            # run_memory records nothing for Rerun; the world's recording is ~2 ms of a
            # lockstep step's ~12 ms here, so the Zenoh run records nothing either.
            rtt("run", "sensing", "--out", d, "--quiet", "--no-report", "--no-rerun")
            zen_wall.append(time.perf_counter() - t0)
            z = json.loads((Path(d) / "metrics.json").read_text())
            zen_loop.append(sum(z["step_ms"]["series"]) / 1e3)
            zen_steps += z["step_ms"]["series"]
            zen_solve.append(z["solve_ms"]["median"])
    print("sensing, 300 steps, lockstep (median of %d runs)" % repeats)
    print(f"  in memory:   whole run {statistics.median(mem_wall):6.2f} s, step loop "
          f"{statistics.median(mem_loop):6.2f} s")
    print(f"  over Zenoh:  whole run {statistics.median(zen_wall):6.2f} s (processes, start-up "
          f"barrier included), step loop {statistics.median(zen_loop):6.2f} s")
    print(f"  ratio, step loop: {statistics.median(zen_loop) / statistics.median(mem_loop):.2f}x;"
          f" whole run: {statistics.median(zen_wall) / statistics.median(mem_wall):.2f}x")
    over = np.subtract(np.median(np.reshape(zen_steps, (repeats, -1)), axis=0),
                       np.median(np.reshape(mem_steps, (repeats, -1)), axis=0))
    print(f"  per-step: memory median {pct(mem_steps, 50):.2f} ms p95 {pct(mem_steps, 95):.2f};"
          f" zenoh median {pct(zen_steps, 50):.2f} ms p95 {pct(zen_steps, 95):.2f};"
          f" transport overhead median {pct(over, 50):.2f} ms p95 {pct(over, 95):.2f}")
    # Lockstep equals memory, so these are the same solves of the same inputs: what differs
    # is only the process they run in (see `wake`).
    print(f"  the same solves: median {statistics.median(mem_solve):.2f} ms in memory, "
          f"{statistics.median(zen_solve):.2f} ms in the coordinator's process")


def wake(repeats: int, pause_ms: float = 3.0) -> None:
    """The coordinator's group step (`GroupStep.step`, the update and the solve) of a
    `sensing` memory run, called back to back, after a sleep of `pause_ms` (as a robot
    process sleeps between its messages in lockstep), after as long a sleep with the CPU
    latency request held (`rtt.cpu_latency`, where this user may), and after a busy wait.
    CPU time of the calling thread, so no other process's work is counted."""
    from coordinator import group_step
    from rtt import cpu_latency

    sc = load_scenario("sensing")
    real = group_step.GroupStep.step
    cpu: dict[str, list[float]] = {}

    def timed(pause, label):
        def step(self, *args, **kw):
            if pause == "sleep":
                time.sleep(pause_ms / 1e3)
            elif pause == "spin":
                end = time.perf_counter() + pause_ms / 1e3
                while time.perf_counter() < end:
                    pass
            c0 = time.thread_time()
            out = real(self, *args, **kw)
            cpu.setdefault(label, []).append(1e3 * (time.thread_time() - c0))
            return out
        return step

    labels = {"none": "back to back", "sleep": f"after a {pause_ms:g} ms sleep",
              "held": "the same, latency held", "spin": f"after a {pause_ms:g} ms busy wait"}
    try:
        for _ in range(repeats):
            for label in labels:  # alternating, so the VM's drift hits all four
                pause = "sleep" if label == "held" else label
                group_step.GroupStep.step = timed(pause, label)
                with cpu_latency.held("on" if label == "held" else "off"):
                    run_memory(sc, "resilient", 0)
    except cpu_latency.CpuLatencyError as exc:
        print(f"  (the latency request cannot be held here: {exc})")
    finally:
        group_step.GroupStep.step = real
    print(f"sensing, the coordinator's group step, CPU ms (median / p95 of {repeats} runs "
          f"x 300 steps):")
    for label, text in labels.items():
        if label in cpu:
            print(f"  {text:28s} {pct(cpu[label], 50):6.3f} / {pct(cpu[label], 95):6.3f}")
    for label in ("sleep", "held"):
        if label in cpu:
            print(f"  ratio {labels[label]}: {pct(cpu[label], 50) / pct(cpu['none'], 50):.2f}x")


def lockstep16(steps: int) -> None:
    """A generated 16 × 16 team in lockstep over Zenoh (17 processes, a star) against the
    same run in memory: the step loop, and whether the two are still one run."""
    with tempfile.TemporaryDirectory() as d:
        scen = Path(d) / "m16.yaml"
        scen.write_text(rtt("scenarios", "make", "--robots", "16", "--targets", "16", "--seed",
                            "0").stdout)
        m = run_memory(load_scenario(str(scen)), "resilient", 0, steps=steps).to_dict()
        rtt("run", str(scen), "--steps", str(steps), "--out", str(Path(d) / "run"), "--quiet",
            "--no-report", "--no-rerun")
        z = json.loads((Path(d) / "run" / "metrics.json").read_text())
    same = all(z["per_robot"][i]["position"] == r["position"] for i, r in m["per_robot"].items())
    ms, zs = m["step_ms"]["series"], z["step_ms"]["series"]
    print(f"16 robots x 16 targets, lockstep, {steps} steps: step loop memory "
          f"{sum(ms) / 1e3:.2f} s, Zenoh {sum(zs) / 1e3:.2f} s ({sum(zs) / sum(ms):.2f}x); step "
          f"median {pct(ms, 50):.1f} / {pct(zs, 50):.1f} ms, p95 {pct(ms, 95):.1f} / "
          f"{pct(zs, 95):.1f} ms; positions {'identical' if same else 'DIFFER'}, "
          f"moves corrected {z['moves_corrected']}")


def failover(repeats: int) -> None:
    for sig in (signal.SIGKILL, signal.SIGSTOP):
        times = [failover_once(sig) for _ in range(repeats)]
        print(f"failover {sig.name} -> first plan of the new coordinator (dt 100 ms, lease "
              f"500 ms): median {statistics.median(times):.0f} ms, max {max(times):.0f} ms "
              f"over {repeats} runs")


def failover_once(sig: signal.Signals) -> float:
    """`sig` to the coordinator mid-run (wall clock): ms to the first plan of another."""
    port = free_tcp_port()
    with zenoh.open(loopback_settings(port).to_zenoh_config()) as session, \
            tempfile.TemporaryDirectory() as d:
        plans = []
        proc = subprocess.Popen([sys.executable, "-m", "rtt.cli", "run", "sensing",
                                 "--clock", "wall", "--steps", "80", "--out", d, "--quiet",
                                 "--no-report", "--zenoh-connect", f"tcp/127.0.0.1:{port}"],
                                env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        pids_file = Path(d) / "pids.json"
        while not pids_file.exists():
            time.sleep(0.05)
        pids = json.loads(pids_file.read_text())
        sub = session.declare_subscriber(
            f"{keys.prefix(pids['run'])}/group/*/plan",
            lambda s: plans.append((time.monotonic(), str(s.key_expr))))
        try:
            while not any(k.endswith("/group/0/plan") for _, k in plans):
                time.sleep(0.01)
            time.sleep(3.0)  # let the team settle before the fault
            killed = time.monotonic()
            os.kill(int(pids["robots"]["0"]), sig)
            while not any(t > killed and k.endswith("/group/1/plan") for t, k in plans):
                time.sleep(0.001)
            first = min(t for t, k in plans if t > killed and k.endswith("/group/1/plan"))
        finally:
            if sig == signal.SIGSTOP:
                os.kill(int(pids["robots"]["0"]), signal.SIGCONT)
            sub.undeclare()
            proc.wait(60)
    return 1e3 * (first - killed)


def sixteen(steps: int) -> None:
    with tempfile.TemporaryDirectory() as d:
        scen = Path(d) / "m16.yaml"
        scen.write_text(rtt("scenarios", "make", "--robots", "16", "--targets", "16", "--seed",
                            "0").stdout)
        out = Path(d) / "run"
        t0 = time.perf_counter()
        rtt("run", str(scen), "--clock", "wall", "--steps", str(steps), "--out", str(out),
            "--quiet", "--no-report")
        wall = time.perf_counter() - t0
        m = json.loads((out / "metrics.json").read_text())
    modes = [x for r in m["per_robot"].values() for x in r["mode"]]
    late = sum(x in ("local", "dead") for x in modes)
    print(f"16 robots x 16 targets, wall clock dt 0.1, {steps} steps: {m['steps_completed']} "
          f"steps recorded, robot-steps without a plan in time {late} of {len(modes)}, "
          f"plan_age_max {m['plan_age_max_steps']}, step p95 {m['step_ms']['p95']:.1f} ms, "
          f"solve median {m['solve_ms']['median']:.1f} ms p95 {m['solve_ms']['p95']:.1f} ms, "
          f"whole run {wall:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", choices=["lockstep", "wake", "lockstep16", "failover", "sixteen"])
    ap.add_argument("--steps16", type=int, default=200)
    a = ap.parse_args()
    if a.only in (None, "lockstep"):
        lockstep_vs_memory(a.repeats)
    if a.only in (None, "wake"):
        wake(a.repeats)
    if a.only in (None, "lockstep16"):
        lockstep16(a.steps16)
    if a.only in (None, "failover"):
        failover(a.repeats)
    if a.only in (None, "sixteen"):
        sixteen(a.steps16)


if __name__ == "__main__":
    main()
