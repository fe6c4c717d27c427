"""The in-memory reference run, end to end, and the `rtt run` command line around it."""

import json
import subprocess
import sys

import numpy as np
import pytest

from rtt.memory_run import run_memory
from tracking.scenario import load_scenario


@pytest.fixture(scope="module")
def sensing_runs():
    sc = load_scenario("sensing")
    return {seed: run_memory(sc, "resilient", seed).to_dict() for seed in range(5)}


def test_sensing_completes_300_steps_for_five_seeds(sensing_runs):
    for seed, m in sensing_runs.items():
        assert m["steps_completed"] == 300, seed
        assert len(m["trace"]) == len(m["mse"]) == 300
        assert all(np.isfinite(m["trace"])) and all(np.isfinite(m["mse"]))


def test_some_run_is_attacked_and_learns_the_zone(sensing_runs):
    kinds = [{e["kind"] for e in m["events"]} for m in sensing_runs.values()]
    assert any({"sensing_attack", "zone_known"} <= k for k in kinds)


def test_same_seed_same_trace(sensing_runs):
    again = run_memory(load_scenario("sensing"), "resilient", 2).to_dict()
    assert again["trace"] == sensing_runs[2]["trace"]
    assert again["events"] == sensing_runs[2]["events"]


def test_resilient_keeps_tracking(sensing_runs):
    # The trace starts at 2 × 2 × P0 = 0.8; the team must keep it far below that.
    for m in sensing_runs.values():
        assert np.mean(m["trace"][50:]) < 0.4


def test_rtt_run_memory_writes_metrics(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "rtt.cli", "run", "comm", "--transport",
                           "memory", "--seed", "1", "--steps", "40", "--out", str(out),
                           "--quiet"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    m = json.loads((out / "metrics.json").read_text())
    for key in ("scenario", "method", "seed", "dt", "steps", "steps_completed", "trace", "mse",
                "per_robot", "events", "solve_ms", "plan_age_max_steps", "leader_changes",
                "time_in_zones_steps", "messages_rejected"):
        assert key in m, key
    assert m["scenario"] == "comm" and m["seed"] == 1 and m["steps_completed"] == 40
    assert set(m["per_robot"]) == {"0", "1"}
    assert len(m["per_robot"]["0"]["mode"]) == 40


def test_jammed_robot_escapes_far_enough_to_recover():
    """comm2's lone-robot risk (ε = 0.1) puts the margin inside the no-recovery region;
    the lone plan tightens it, so every jammed robot gets its radio back, and soon."""
    from tracking.plan_inputs import _lone_risk
    from tracking.methods import ZoneKnowledge
    from tracking.zones import margin_coefficient, recovery_coefficient

    sc = load_scenario("comm2")
    known = {0: ZoneKnowledge(comm=frozenset({0, 1}))}
    kappa = margin_coefficient(_lone_risk(sc, [0], known))
    assert margin_coefficient(sc.planner.eps_comm_single) < max(
        recovery_coefficient(z.cov, sc.attack.recover_eps) for z in sc.comm_zones) <= kappa
    for seed in range(3):
        m = run_memory(sc, "resilient", seed).to_dict()
        for r, per in m["per_robot"].items():
            modes = per["mode"]
            longest = run = 0
            for x in modes:
                run = run + 1 if x in ("jammed", "escaping") else 0
                longest = max(longest, run)
            assert longest < 60, (seed, r, longest)  # under 6 s without a radio
