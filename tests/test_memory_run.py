"""The in-memory reference run, end to end, and the `rtt run` command line around it."""

import json
import subprocess
import sys

import numpy as np
import pytest

from rtt.memory_run import run_memory
from tracking.scenario import SCENARIO_DIR, load_scenario


@pytest.fixture(scope="module")
def sensing_runs():
    sc = load_scenario("sensing")
    return {seed: run_memory(sc, "resilient", seed).to_dict() for seed in range(5)}


def test_sensing_completes_300_steps_for_five_seeds(sensing_runs):
    for seed, m in sensing_runs.items():
        assert m["steps_completed"] == 300, seed
        assert len(m["trace"]) == len(m["mse"]) == 300
        assert all(np.isfinite(m["trace"])) and all(np.isfinite(m["mse"]))


def test_every_run_is_attacked_and_learns_the_zone_when_first_attacked(sensing_runs):
    """Each seed's team meets `sensing`'s hidden zone, and the zone becomes known at the
    step of the first attack, by the robot attacked, never before. (This used to pass if
    any one of the five seeds had both kinds of event anywhere.)"""
    def of(m, kind):
        return [(e["step"], e["robot"], e.get("zone")) for e in m["events"] if e["kind"] == kind]

    for seed, m in sensing_runs.items():
        attacks, learnt = of(m, "sensing_attack"), of(m, "zone_known")
        assert attacks, seed
        assert attacks[0] in learnt, (seed, attacks[0], learnt)
        assert min(learnt)[0] == attacks[0][0], (seed, learnt)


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
            longest = _longest(per["mode"], ("jammed", "escaping"))
            assert longest < 60, (seed, r, longest)  # under 6 s without a radio


def _longest(modes, kinds) -> int:
    longest = run = 0
    for x in modes:
        run = run + 1 if x in kinds else 0
        longest = max(longest, run)
    return longest


CONVOY = SCENARIO_DIR.parents[1] / "benchmarks" / "convoys" / "convoy3-cov0.1-1s.yaml"


def test_a_blind_robot_escapes_far_enough_to_recover():
    """A narrow sensing zone (cov 0.1) on a convoy's lane (docs/results.md's convoy): its
    ε1 = 0.05 margin (0.62 m) ends inside the 0.69 m where the field stays above
    recover_eps, and a blind robot, which adds nothing to the trace, rested there blind for
    the rest of the run (trace 20 m²). While a robot is blind its plan's margin clears the
    recovery region, so every robot sees again."""
    sc = load_scenario(str(CONVOY))
    for seed in range(2):
        m = run_memory(sc, "resilient", seed).to_dict()
        assert max(m["trace"]) < 2.0, seed
        for r, per in m["per_robot"].items():
            assert _longest(per["mode"], ("sensing_attacked",)) < 100, (seed, r)  # 10 s


def test_a_coordinator_jammed_briefly_keeps_its_team_and_its_term():
    """`comm`: robot 0 coordinates and is jammed for a few steps at a time. Each short jam
    used to cost two leader changes; its deputy now plans those steps under robot 0's term,
    and robot 0 leads again in its own name once it holds the team's state."""
    from coordinator.election import TAKEOVER_STEPS
    m = run_memory(load_scenario("comm"), "resilient", 0).to_dict()
    mode, lead, term = ({r: m["per_robot"][r][f] for r in ("0", "1")}
                        for f in ("mode", "leader", "term"))
    jams = []
    t = 1
    while t < len(mode["0"]):
        if mode["0"][t] in ("jammed", "escaping") and lead["0"][t - 1] == 0:
            end = t
            while end < len(mode["0"]) and mode["0"][end] in ("jammed", "escaping"):
                end += 1
            jams.append((t, end))
            t = end
        t += 1
    # (jams that cut robot 1 off too leave it nobody to stand in for)
    short = [(a, b) for a, b in jams if b - a < TAKEOVER_STEPS
             and all(mode["1"][s] not in ("jammed", "escaping") for s in range(a, b + 1))]
    assert short, jams
    for a, b in short:
        # the deputy follows robot 0's term through the jam and the step after it
        assert all(lead["1"][s] == 0 and term["1"][s] == term["1"][a - 1]
                   for s in range(a, b + 1)), (a, b)
        assert lead["0"][b] == 0 and lead["0"][b + 1] == 0  # back as a member, then leads
    leads = [e for e in m["events"] if e["kind"] == "leader" and e["robot"] == 1]
    assert not any(a <= e["step"] <= b + 1 for e in leads for a, b in short)
