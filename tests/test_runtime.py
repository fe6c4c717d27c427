"""The distributed runtime: real processes on real Zenoh sessions over loopback.

Each test starts `rtt run` (world + one OS process per robot) as a user would and reads
what it wrote. Lockstep runs are compared with the in-memory reference run; wall-clock runs
exercise the real deadlines of failover.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from coordinator.election import TAKEOVER_STEPS

from rtt.memory_run import run_memory
from tracking.scenario import load_scenario, shipped_scenarios

from runtime_util import ENV, ctrl_c_as_in_a_terminal, logs, rtt, rtt_run

SHIPPED = [name for name, _ in shipped_scenarios()]
SEEDS = (0, 1, 2)
LEASE_S = 0.5


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    """Every shipped scenario × seeds 0–2 over Zenoh in lockstep (run once per module)."""
    base = tmp_path_factory.mktemp("lockstep")
    return {(sc, seed): rtt_run(sc, base / f"{sc}-{seed}", "--seed", str(seed))
            for sc in SHIPPED for seed in SEEDS}


@pytest.mark.parametrize("scenario", SHIPPED)
def test_zenoh_lockstep_equals_memory(lockstep_runs, scenario):
    for seed in SEEDS:
        z = lockstep_runs[(scenario, seed)]
        m = run_memory(load_scenario(scenario), "resilient", seed).to_dict()
        assert z["steps_completed"] == m["steps_completed"] == 300
        assert max(abs(a - b) for a, b in zip(z["trace"], m["trace"])) <= 1e-9
        assert max(abs(a - b) for a, b in zip(z["mse"], m["mse"])) <= 1e-9
        assert z["events"] == m["events"], (scenario, seed)
        assert z["messages_rejected"] == 0
        # The world moves each member by the plan it follows, before its report comes:
        # every report agreed, and every robot was where the memory run had it.
        assert z["moves_corrected"] == 0
        for i, r in m["per_robot"].items():
            assert z["per_robot"][i]["position"] == r["position"], (scenario, seed, i)


def test_comm_attack_local_mode_recovery_merge_and_shared_zone(lockstep_runs):
    """In `comm`, a jammed robot plans alone, recovers, its estimate is merged, and the
    group then knows the zone it learned."""
    chains = 0
    for seed in SEEDS:
        m = lockstep_runs[("comm", seed)]
        ev = m["events"]
        for a in (e for e in ev if e["kind"] == "comm_attack"):
            r, zone = a["robot"], a["zone"]
            assert m["per_robot"][str(r)]["mode"][a["step"]] in ("jammed", "escaping")
            rec = next((e for e in ev if e["kind"] == "comm_recover" and e["robot"] == r
                        and e["step"] > a["step"]), None)
            if rec is None:
                continue
            merge = next((e for e in ev if e["kind"] == "merge" and e["robot"] == r
                          and e["step"] >= rec["step"]), None)
            assert merge is not None, (seed, rec)
            shared = [e for e in ev if e["kind"] == "zone_known" and e["robot"] == r
                      and e.get("zone") == zone and e["step"] == merge["step"]]
            assert shared, (seed, merge)
            assert m["per_robot"][str(r)]["mode"][merge["step"]] == "nominal"
            chains += 1
            break
    assert chains >= 1


def wait_for(path: Path, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, "rtt run ended before writing " + str(path)
        assert time.monotonic() < deadline
        time.sleep(0.05)  # polling a file another process writes; no event to await


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def cmdline(pid: int) -> str:
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        return f.read().replace(b"\0", b" ").decode()


def start_run(out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "rtt.cli", "run", *args, "--out", str(out),
                             "--quiet"], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=ctrl_c_as_in_a_terminal)


def test_processes_are_real_and_gone_after(tmp_path):
    out = tmp_path / "run"
    proc = start_run(out, "sensing", "--clock", "wall", "--steps", "30")
    wait_for(out / "pids.json", proc)
    pids = json.loads((out / "pids.json").read_text())
    robots = {int(i): p for i, p in pids["robots"].items()}
    assert set(robots) == {0, 1}
    assert alive(pids["world"]) and " world " in cmdline(pids["world"])
    for i, pid in robots.items():
        assert alive(pid) and " agent " in cmdline(pid) and f"--id {i}" in cmdline(pid)
    assert len({pids["world"], *robots.values(), proc.pid}) == 4  # separate processes
    assert proc.wait(120) == 0, proc.stderr.read() + logs(out)
    for pid in [pids["world"], *robots.values()]:
        assert not alive(pid)


def test_sigint_stops_every_child(tmp_path):
    out = tmp_path / "run"
    proc = start_run(out, "sensing", "--clock", "wall")
    wait_for(out / "pids.json", proc)
    pids = json.loads((out / "pids.json").read_text())
    children = [pids["world"], *pids["robots"].values()]
    proc.send_signal(signal.SIGINT)
    assert proc.wait(15) == 130
    for pid in children:
        assert not alive(pid)


def test_failover_after_killing_the_leader_wall_clock(tmp_path):
    m = rtt_run("sensing", tmp_path / "run", "--clock", "wall", "--steps", "100",
                "--fault", "kill:leader@5")
    kill = next(e for e in m["events"] if e["kind"] == "fault")
    victim, k = kill["robot"], kill["step"]
    # The fault is listed with when it fired and whom it hit.
    (fired,) = m["faults_fired"]
    assert fired == {"spec": "kill:leader@5", "step": k, "t": pytest.approx(k * 0.1),
                     "robot": victim}
    assert m["run"]["faults"] == ["kill:leader@5"] and m["run"]["clock"] == "wall"
    assert m["steps_completed"] == 100
    assert m["leader_changes"] >= 1
    assert all(x == "dead" for x in m["per_robot"][str(victim)]["mode"][k + 1:])
    survivor = 1 - victim
    # No survivor goes more than one step without a plan across the failover. (Judged on
    # the failover's steps: elsewhere a loaded 2-core machine can miss a wall-clock plan
    # deadline for reasons that have nothing to do with the kill.)
    around = m["per_robot"][str(survivor)]["mode"][k:k + 4]
    assert around.count("local") <= 1 and around[-1] != "local", around
    assert all(l == survivor for l in m["team_leader"][k + 2:])
    assert any(e["kind"] == "leader" and e["robot"] == survivor and e["step"] >= k
               for e in m["events"])


def test_a_killed_leaders_targets_are_tracked_again_by_the_survivor(tmp_path):
    """Lockstep `comm` (one target per robot): killing the leader left its target measured
    by no one, and the trace 5 s later was ~50× the fault-free run's. The survivor is now
    handed the target in its plans and measures it: back within 2×."""
    m = rtt_run("comm", tmp_path / "run", "--seed", "1", "--steps", "100",
                "--fault", "kill:leader@1.8")
    ref = run_memory(load_scenario("comm"), "resilient", 1, 100).to_dict()
    k = m["faults_fired"][0]["step"]
    later = range(k + 50, k + 60)  # 5 s after the kill, for 1 s
    ratio = (sum(m["trace"][s] for s in later) / sum(ref["trace"][s] for s in later))
    assert ratio <= 2.0, ratio


def test_frozen_coordinator_is_replaced_within_lease_and_a_step(tmp_path):
    m = rtt_run("sensing", tmp_path / "run", "--clock", "wall", "--steps", "80",
                "--fault", "freeze:leader@3+2")
    freeze = next(e for e in m["events"] if e["kind"] == "fault")
    frozen, k = freeze["robot"], freeze["step"]
    bound = k + math.ceil(LEASE_S / m["dt"]) + 1
    replaced = next(s for s in range(k, len(m["team_leader"]))
                    if m["team_leader"][s] not in (frozen, -1))
    assert replaced <= bound, (replaced, bound)
    assert m["steps_completed"] >= 75  # the survivor's steps; the frozen one reports late


@pytest.fixture(scope="module")
def four_robots(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scn") / "four.yaml"
    proc = rtt("scenarios", "make", "--robots", "4", "--targets", "4", "--seed", "3",
               "--sensing-zones", "0", "--comm-zones", "0")
    assert proc.returncode == 0, proc.stderr
    path.write_text(proc.stdout)
    return path


def test_partition_gives_two_coordinators_then_one_after_heal(tmp_path, four_robots):
    m = rtt_run(str(four_robots), tmp_path / "run", "--steps", "70",
                "--fault", "partition:0,1|2,3@2+3")
    pr = m["per_robot"]
    lead = lambda s: [pr[str(i)]["leader"][s] for i in range(4)]
    term = lambda s: [pr[str(i)]["term"][s] for i in range(4)]
    # Partitioned (t in [2, 5) s, dt 0.1): for TAKEOVER_STEPS steps robot 2 stands in for
    # its unreachable coordinator (robot 0's term, robot 0 its leader), then leads its side.
    for s in range(20, 50):
        far = [0, 0] if s < 20 + TAKEOVER_STEPS else [2, 2]
        assert lead(s)[:2] == [0, 0] and lead(s)[2:] == far, (s, lead(s))
        assert term(s)[0] == term(s)[1] != term(s)[2] == term(s)[3]
    assert all(pr["2"]["solve_ms"][s] > 0 for s in range(20, 50))
    assert lead(15) == [0, 0, 0, 0]
    for s in range(51, 70):  # healed: one coordinator, one estimate
        assert lead(s) == [0, 0, 0, 0] and len(set(term(s))) == 1
    merges = [e for e in m["events"] if e["kind"] == "merge" and e["step"] >= 50]
    assert merges and {e["robot"] for e in merges} <= {2, 3}
    # After the merge every robot holds the same estimate: the group's.
    s = merges[0]["step"] + 1
    traces = {round(pr[str(i)]["trace"][s], 12) for i in range(4)}
    assert len(traces) == 1


def test_a_coordinator_late_for_a_step_is_neither_dead_nor_taken_over(tmp_path):
    """Wall clock: the coordinator stalls for less than a step (a busy ground laptop). Its
    member loses at most that step: it coasts (`local`), or, when the stall came before the
    coordinator's measurement, it stands in as the deputy (plans that step under the
    coordinator's term, `test_healing` checks that one). Nobody is declared dead, nobody
    takes over, and the run says a deadline was missed."""
    m = rtt_run("sensing", tmp_path / "run", "--clock", "wall", "--steps", "60",
                "--fault", "freeze:leader@3+0.08")
    freeze = next(e for e in m["events"] if e["kind"] == "fault")
    stalled, k = freeze["robot"], freeze["step"]
    member = m["per_robot"][str(1 - stalled)]
    modes = member["mode"]
    assert "dead" not in modes[k - 5:k + 10], modes[k - 5:k + 10]
    felt = [s for s in range(k, k + 3) if modes[s] == "local"
            or (member["solve_ms"][s] > 0 and member["leader"][s] == stalled)]
    assert felt, (modes[k:k + 3], member["solve_ms"][k:k + 3], member["leader"][k:k + 3])
    assert all(x != "local" for x in modes[k + 4:k + 10]), modes[k:k + 10]
    assert all(l == stalled for l in m["team_leader"][k + 4:k + 10])
    assert sum(m["deadlines_missed"].values()) >= 1
