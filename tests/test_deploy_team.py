"""The team file, the configs `rtt launch` derives from it, its one-line errors, and
`rtt router`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
import zenoh

from rtt.team import TeamError, check_robots, load_team, parse_team
from rtt import cpu_latency
from runtime_util import ENV, free_port_pair, holders, rtt, two_host_ports, wait_for_pids
from transport.config import free_tcp_ports

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"


def base(**over) -> dict:
    team = {"run": "r1", "scenario": "sensing", "clock": "sim", "security": "none",
            "hosts": {"w": {"address": "10.0.0.1", "world": True, "robots": [0]},
                      "b": {"address": "10.0.0.2", "port": 9000, "robots": [1],
                            "world_address": "10.1.0.2"}}}
    team.update(over)
    return team


def test_shipped_team_file_and_configs_are_valid():
    team = load_team(DEPLOY / "team.yaml")
    check_robots(team, [0, 1])
    assert team.world_host.name == "laptop-a"
    for f in sorted((DEPLOY / "configs").glob("*.json5")):
        zenoh.Config.from_file(str(f))  # zenoh's own parser accepts every shipped config


def test_ports_endpoints_and_links():
    t = parse_team(base())
    assert [(p.name, p.port) for p in t.host("w").processes()] == [("world", 7447), ("robot0", 7448)]
    robot1 = t.process("robot1")
    assert t.listen(robot1) == ["tcp/10.0.0.2:9000", "tcp/10.1.0.2:9000"]
    # The world's links use the world network; robot links the team's.
    assert sorted(t.connect(t.process("world"))) == ["tcp/10.0.0.1:7448", "tcp/10.1.0.2:9000"]
    assert sorted(t.connect(robot1)) == ["tcp/10.0.0.1:7447", "tcp/10.0.0.1:7448"]
    cfg = t.zenoh_config(robot1)
    assert cfg["mode"] == "peer" and cfg["scouting"]["gossip"]["enabled"] is False
    assert cfg["transport"]["link"]["tx"]["lease"] == 500
    assert "tls" not in cfg["transport"]["link"] and "access_control" not in cfg
    mon = t.zenoh_config(None, monitor_of="b")
    assert mon["listen"]["endpoints"] == [] and mon["connect"]["endpoints"] == ["tcp/10.0.0.1:7447"]


def test_a_team_on_several_machines_is_secured_unless_it_says_none(tmp_path):
    """Plain TCP across machines was what a team file got by default: anyone on the lab's
    network could forge a plan."""
    data = base()
    del data["security"]
    t = parse_team(data, tmp_path)
    assert t.security.by_default and t.security.certs == tmp_path / "certs"
    cfg = t.zenoh_config(t.process("robot1"))
    assert cfg["transport"]["link"]["tls"]["enable_mtls"] and "access_control" in cfg
    assert parse_team(base(), tmp_path).security is None  # `security: none`
    one = base()
    del one["security"]
    for h in one["hosts"].values():
        h.update(address="127.0.0.1", world_address=None)
    one["hosts"]["b"]["port"] = 9000
    assert parse_team(one, tmp_path).security is None  # one machine: nothing crosses a network


def test_launch_without_the_default_certificates_says_how_to_make_them(tmp_path):
    data = base()
    del data["security"]
    p = tmp_path / "team.yaml"
    p.write_text(yaml.safe_dump(data))
    proc = rtt("launch", str(p), "--host", "w", "--out", str(tmp_path / "out"), "--configs-only")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "make-certs.sh" in lines[0] and "security: none" in lines[0], lines


def test_router_topology_and_security(tmp_path):
    data = base(topology="router", security={"ca": "c/ca.pem", "certs": "c"})
    data["hosts"]["hub"] = {"address": "10.0.0.9", "router": True}
    t = parse_team(data, tmp_path)
    # The router first, then every teammate as in mesh: gossip's single dial can lose a
    # race and leave two peers unlinked for good, and the router does not relay for them.
    assert t.connect(t.process("robot1")) == ["tls/10.0.0.9:7447", "tls/10.0.0.1:7447",
                                              "tls/10.0.0.1:7448"]
    assert t.connect(t.process("world"))[1:] == ["tls/10.0.0.1:7448", "tls/10.1.0.2:9000"]
    assert t.connect(t.process("router")) == []  # routers dial routers only
    cfg = t.zenoh_config(t.process("robot1"))
    assert cfg["scouting"]["gossip"]["enabled"] is True  # the router introduces monitors and gateways
    tls = cfg["transport"]["link"]["tls"]
    assert tls["enable_mtls"] and tls["connect_certificate"] == str(tmp_path / "c" / "robot1.pem")
    acl = cfg["access_control"]
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    # one identity per certificate: robot N publishes only its own keys
    assert subjects == {"world": ["world"], "robot0": ["robot0"], "robot1": ["robot1"],
                        "routers": ["router"]}
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["world-pub"]["key_exprs"] == ["rtt/r1/world/**"]
    assert set(rules["robot1-pub"]["key_exprs"]) == {"rtt/r1/robot/1/**", "rtt/r1/group/1/**",
                                                     "rtt/r1/report/1", "rtt/r1/hw/1/cmd"}
    assert rules["estop"]["key_exprs"] == ["rtt/*/hw/estop"]  # every policy has it
    assert all("estop" in p["rules"] for p in acl["policies"] if p["id"] != "routers")
    assert rules["robot1-alive"]["key_exprs"] == ["rtt/r1/alive/robot/1"]
    assert acl["default_permission"] == "deny"


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.pop("run"), "run: missing"),
    (lambda d: d.update(run="a/b"), "run: 'a/b' must match"),
    (lambda d: d.update(clock="fast"), "clock: must be one of sim, wall"),
    (lambda d: d.update(colour="red"), "unknown field 'colour'"),
    (lambda d: d["hosts"]["b"].update(robots=[0]), "robot 0 is on both w and b"),
    (lambda d: d["hosts"]["b"].update(world=True), "exactly one host runs the world, found 2"),
    (lambda d: d["hosts"]["b"].update(robots=["one"]), "hosts.b.robots: robot ids are integers"),
    (lambda d: d["hosts"]["b"].update(gateways=[300]), "hosts.b.gateways: radio numbers are"),
    (lambda d: (d["hosts"]["b"].update(gateways=[0]), d["hosts"]["w"].update(gateways=[0])),
     "gateway 0 is on both w and b"),
    (lambda d: d["hosts"]["b"].update(gateways=[0]), "hosts.b.gateways: a gateway needs topology"),
    (lambda d: d["hosts"]["b"].pop("address"), "hosts.b.address: missing"),
    (lambda d: d["hosts"]["b"].update(robots=[], world_address=None), "hosts.b: runs nothing"),
    (lambda d: d["hosts"]["w"].update(router=True), "a router needs topology: router"),
    (lambda d: d.update(topology="router"), "topology: router needs a host with router: true"),
    (lambda d: d["hosts"].update(c={"address": "10.0.0.1", "port": 7448, "robots": [2]}),
     "would both listen on 10.0.0.1:7448"),
    # Nobody owns a deployed team's processes: a kill there would silently never happen.
    (lambda d: d.update(faults=["kill:leader@5"]), "kill and freeze need `rtt run`"),
    (lambda d: d.update(faults=["cut:robot9"]), "faults: bad fault spec"),
])
def test_malformed_team_files_name_the_field(mutate, message):
    data = base()
    mutate(data)
    with pytest.raises(TeamError, match=".*".join(map(__import__("re").escape, [message]))):
        parse_team(data)


def test_scenario_robots_must_all_run_somewhere():
    t = parse_team(base())
    with pytest.raises(TeamError, match=r"robot\(s\) \[2\] run on no host"):
        check_robots(t, [0, 1, 2])


def write(tmp_path: Path, data) -> Path:
    p = tmp_path / "team.yaml"
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return p


def one_line_exit_2(proc: subprocess.CompletedProcess, *fragments: str) -> None:
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtt launch: "), proc.stderr
    for f in fragments:
        assert f in lines[0], lines[0]


def test_launch_errors_are_one_line_exit_2(tmp_path):
    team = write(tmp_path, base())
    one_line_exit_2(rtt("launch", str(team), "--host", "nope", "--out", str(tmp_path / "o")),
                    "no host 'nope'", "hosts: w, b")
    one_line_exit_2(rtt("launch", str(write(tmp_path, "run: [unclosed\n")), "--host", "w"),
                    "not valid YAML")
    bad = base()
    bad["hosts"]["b"]["robots"] = [0]
    one_line_exit_2(rtt("launch", str(write(tmp_path, bad)), "--host", "w"), "robot 0 is on both")
    one_line_exit_2(rtt("launch", str(tmp_path / "missing.yaml"), "--host", "w"), "cannot read")


def test_a_host_that_is_not_this_machine_is_one_line_exit_2(tmp_path):
    """It started its processes, which died in zenoh tracebacks ("Cannot assign requested
    address"), and `rtt launch` exited 1."""
    data = base()
    data["hosts"]["w"]["address"] = "192.0.2.1"  # TEST-NET-1: never this machine's
    proc = rtt("launch", str(write(tmp_path, data)), "--host", "w", "--out", str(tmp_path / "o"))
    one_line_exit_2(proc, "host w: cannot listen on tcp/192.0.2.1", "team-local.yaml")
    assert not (tmp_path / "o" / "logs").exists()  # nothing was started


def test_the_one_machine_team_file_runs_a_team_of_two_hosts(tmp_path):
    """deploy/team-local.yaml as its comment says to run it, in two terminals (on free
    ports, a few steps)."""
    data = yaml.safe_load((DEPLOY / "team-local.yaml").read_text())
    data["hosts"]["laptop-a"]["port"], data["hosts"]["laptop-b"]["port"] = two_host_ports()
    data["steps"] = 20
    team = write(tmp_path, data)
    procs = {h: subprocess.Popen([sys.executable, "-m", "rtt.cli", "launch", str(team), "--host",
                                  h, "--out", str(tmp_path / h)], env=ENV, text=True,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for h in ("laptop-a", "laptop-b")}
    if os.access(cpu_latency.DEVICE, os.W_OK):
        # Each launcher holds the CPU latency request while its processes run: it writes
        # pids.json once they are started, and they take a second to start up.
        for h, p in procs.items():
            wait_for_pids(tmp_path / h, p)
            assert p.pid in holders(cpu_latency.DEVICE), h
    for h, p in procs.items():
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, (h, err)
    m = json.loads((tmp_path / "laptop-a" / "metrics.json").read_text())
    assert m["steps_completed"] == 20
    assert all("dead" not in r["mode"] for r in m["per_robot"].values())


def test_launch_refuses_an_unreachable_router(tmp_path):
    port = free_port_pair()  # nobody listens there, nor on port + 1 (the world's)
    data = base(topology="router")
    data["hosts"] = {"w": {"address": "127.0.0.1", "port": port + 1, "world": True, "robots": [0, 1]},
                     "hub": {"address": "127.0.0.1", "port": port, "router": True}}
    t0 = time.monotonic()
    proc = rtt("launch", str(write(tmp_path, data)), "--host", "w", "--out", str(tmp_path / "o"),
               "--probe-timeout", "0.5")
    one_line_exit_2(proc, f"router hub at tcp/127.0.0.1:{port} is unreachable")
    assert time.monotonic() - t0 < 15
    assert not (tmp_path / "o" / "logs").exists()  # nothing was started


def test_configs_only_writes_loadable_configs(tmp_path):
    data = base()
    data["hosts"]["w"]["address"] = data["hosts"]["b"]["address"] = "127.0.0.1"
    data["hosts"]["b"].pop("world_address")
    proc = rtt("launch", str(write(tmp_path, data)), "--host", "b", "--configs-only",
               "--out", str(tmp_path / "o"))
    assert proc.returncode == 0, proc.stderr
    files = sorted((tmp_path / "o" / "zenoh").iterdir())
    assert [f.name for f in files] == ["monitor.json5", "robot1.json5"]
    from transport.config import load_settings
    s = load_settings(files[1])
    assert s.listen == ["tcp/127.0.0.1:9000"] and s.lease_ms == 500
    assert not s.multicast_scouting and not s.gossip_scouting


def test_router_relays_for_clients_and_stops_on_sigterm(tmp_path):
    (port,) = free_tcp_ports(1)
    cfg = tmp_path / "router.json5"
    cfg.write_text(json.dumps({"mode": "router", "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                               "scouting": {"multicast": {"enabled": False}}}))
    router = subprocess.Popen([sys.executable, "-m", "rtt.cli", "router", "--zenoh", str(cfg),
                               "--run", "rt1", "--name", "hub"], env=ENV,
                              stderr=subprocess.PIPE, text=True)
    try:
        assert "listening on" in router.stderr.readline()  # up: the session is open

        def client() -> zenoh.Session:
            c = zenoh.Config()
            c.insert_json5("mode", '"client"')
            c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
            return zenoh.open(c)

        a, b = client(), client()
        got, token = threading.Event(), threading.Event()
        b.declare_subscriber("rtt/rt1/**", lambda s: got.set())
        b.liveliness().declare_subscriber("rtt/rt1/alive/router/hub", lambda s: token.set(),
                                          history=True)
        assert token.wait(10), "the router's liveliness token"
        deadline = time.monotonic() + 10
        while not got.is_set():  # until b's subscription has reached the router
            assert time.monotonic() < deadline
            a.put("rtt/rt1/robot/0/pose", b"x")
            got.wait(0.1)
        a.close(), b.close()
        router.send_signal(signal.SIGTERM)
        assert router.wait(10) == 0
    finally:
        if router.poll() is None:
            router.kill()
            router.wait()


def test_router_rejects_a_bad_config(tmp_path):
    cfg = tmp_path / "bad.json5"
    cfg.write_text("{ mode: ")
    proc = rtt("router", "--zenoh", str(cfg))
    assert proc.returncode == 2 and proc.stderr.startswith("rtt router: "), proc.stderr
