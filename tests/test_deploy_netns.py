"""Many machines, made of network namespaces: `rtt launch` on each host, real links.

Hosts: the world's, and one per robot. Two switched networks: `radio`, the team's links
between robots, and `ground`, the world's links to every robot (physics and referee in
simulation; motion capture in a lab). A robot whose radio goes down (`ip link set radio
down` in its namespace) hears no teammate but still gets its ticks, so it plans alone, and
the referee still records it. Needs root and iproute2; otherwise every test here is skipped
with the reason.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

import netns_util
from runtime_util import ENV, logs, rtt_run

WHY_NOT = netns_util.unavailable()
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"no network namespaces: {WHY_NOT}")

STEPS = 100
SEED = 3
LEASE_S = 0.5
WORLD_PORT = 7447
RADIO, GROUND = "198.18.1.", "198.18.2."


def team_file(d: Path, run: str, clock: str, steps: int = STEPS) -> Path:
    hosts = {"world": {"address": GROUND + "1", "port": WORLD_PORT, "world": True}}
    for i in (0, 1):
        hosts[f"robot{i}"] = {"address": RADIO + str(10 + i), "world_address": GROUND + str(10 + i),
                              "robots": [i]}
    # Plain TCP, said so (a team on several machines is otherwise secured): these tests are
    # about links and cuts; TLS and the ACL have theirs in test_deploy_secure.
    team = {"run": run, "scenario": "sensing", "clock": clock, "seed": SEED, "steps": steps,
            "security": "none", "hosts": hosts}
    path = d / "team.yaml"
    path.write_text(yaml.safe_dump(team, sort_keys=False))
    return path


@pytest.fixture
def lab():
    stale = netns_util.clean_stale()
    if stale:
        print(f"removed stale namespaces: {stale}")
    lab = netns_util.Lab()
    try:
        lab.add_network("radio")
        lab.add_network("ground")
        lab.add_host("world", {"ground": GROUND + "1"})
        for i in (0, 1):
            lab.add_host(f"robot{i}", {"radio": RADIO + str(10 + i), "ground": GROUND + str(10 + i)})
        yield lab
    finally:
        lab.close()


def launch(lab, team: Path, host: str, out: Path) -> subprocess.Popen:
    argv = [sys.executable, "-m", "rtt.cli", "launch", str(team), "--host", host, "--out", str(out)]
    return subprocess.Popen(lab.cmd(host, argv), env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def launch_all(lab, team: Path, base: Path) -> dict[str, subprocess.Popen]:
    return {h: launch(lab, team, h, base / h) for h in ("world", "robot0", "robot1")}


def finish(procs: dict[str, subprocess.Popen], base: Path, timeout: float = 90) -> dict:
    deadline = time.monotonic() + timeout
    try:
        for h, p in procs.items():
            out, _ = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
            assert p.returncode == 0, f"{h}: exit {p.returncode}\n{out}" + "".join(
                logs(base / x) for x in procs)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()  # the launcher's own cleanup ends its children
                p.wait(10)
    return json.loads((base / "world" / "metrics.json").read_text())


TICKS = r"""
import sys, zenoh
from transport import keys
from transport.codec import decode
run, ep = sys.argv[1], sys.argv[2]
c = zenoh.Config()
for k, v in (("mode", '"peer"'), ("connect/endpoints", f'["{ep}"]'),
             ("scouting/multicast/enabled", "false"), ("scouting/gossip/enabled", "false")):
    c.insert_json5(k, v)
s = zenoh.open(c)
def on_tick(sample):
    print(decode(str(sample.key_expr), sample.payload.to_bytes(), run=run).step, flush=True)
s.declare_subscriber(keys.world_tick(run), on_tick)
sys.stdin.read()  # until the test closes our stdin
s.close()
"""


def test_three_hosts_lockstep_equals_one_host_run(lab, tmp_path):
    ref = rtt_run("sensing", tmp_path / "ref", "--seed", str(SEED), "--steps", str(STEPS),
                  "--no-report")
    team = team_file(tmp_path, f"ns{lab.tag}", "sim")
    m = finish(launch_all(lab, team, tmp_path), tmp_path)
    assert m["steps_completed"] == ref["steps_completed"] == STEPS
    assert max(abs(a - b) for a, b in zip(m["trace"], ref["trace"])) <= 1e-9
    assert max(abs(a - b) for a, b in zip(m["mse"], ref["mse"])) <= 1e-9
    assert m["events"] == ref["events"]
    assert m["messages_rejected"] == 0
    # Each host ran its own processes, nothing else.
    for host, names in (("world", {"world"}), ("robot0", {"robot0", "monitor"}),
                        ("robot1", {"robot1", "monitor"})):
        assert {p.stem for p in (tmp_path / host / "zenoh").iterdir()} == names


def test_coordinator_radio_down_then_back_wall_clock(lab, tmp_path):
    """Robot 0 (the coordinator: lowest id) loses its radio for 3 s: robot 1 coordinates
    itself within lease + 1 step, robot 0 plans alone, and after the link returns the two
    estimates are merged by CI into one group again."""
    steps, cut_at, cut_for = 110, 30, 30
    run = f"ns{lab.tag}"
    team = team_file(tmp_path, run, "wall", steps)
    procs = launch_all(lab, team, tmp_path)
    ticks = subprocess.Popen(lab.cmd("world", [sys.executable, "-c", TICKS, run,
                                               f"tcp/{GROUND}1:{WORLD_PORT}"]),
                             env=ENV, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    down = up = None
    # A world that never ticks must fail the test, not hang it.
    watchdog = threading.Timer(90, ticks.kill)
    watchdog.start()
    try:
        for line in ticks.stdout:  # the world's ticks, as they happen
            step = int(line)
            if down is None and step >= cut_at:
                lab.set_link("robot0", "radio", up=False)
                down = step
            elif down is not None and up is None and step >= down + cut_for:
                lab.set_link("robot0", "radio", up=True)
                up = step
                break
        assert up is not None, "the world stopped ticking before the link came back"
    finally:
        watchdog.cancel()
        ticks.stdin.close()
        ticks.wait(10)
    m = finish(procs, tmp_path)
    pr = m["per_robot"]
    mode0, lead1 = pr["0"]["mode"], pr["1"]["leader"]
    assert all(pr[str(i)]["leader"][down - 5] == 0 for i in (0, 1)), "robot 0 led before the cut"
    bound = down + math.ceil(LEASE_S / m["dt"]) + 1
    took_over = next(s for s in range(down, len(lead1)) if lead1[s] == 1)
    assert took_over <= bound, (took_over, bound, lead1[down - 2:bound + 2])
    assert pr["1"]["term"][took_over] != pr["1"]["term"][down - 5]
    # Cut off, robot 0 plans alone: the coordinator of a group of its own (a new term of
    # its own), never following robot 1; never silent (its world link is up).
    for s in range(took_over, up):
        assert pr["0"]["leader"][s] == 0 and lead1[s] == 1, (s, pr["0"]["leader"][s], lead1[s])
        assert pr["0"]["term"][s] != pr["1"]["term"][s]
        assert mode0[s] != "dead"
    merge = next((e for e in m["events"] if e["kind"] == "merge" and e["step"] >= up), None)
    assert merge is not None, [e for e in m["events"] if e["step"] >= down]
    assert merge["step"] <= up + 2 * math.ceil(LEASE_S / m["dt"]) + 5  # reconnect + lease
    # Together again: one coordinator (robot 0, the lowest id), one term, nobody alone.
    end = len(mode0) - 1
    assert pr["0"]["leader"][end] == pr["1"]["leader"][end] == 0
    assert pr["0"]["term"][end] == pr["1"]["term"][end]
    assert mode0[end] != "local" and m["team_leader"][end] == 0
    assert any(e["kind"] == "leader" and e["robot"] == 1 and down <= e["step"] <= bound
               for e in m["events"])
