"""A secured team on loopback: TLS with mutual authentication against the team's CA, and
zenoh access control so each member may publish only on its own keys.

Certificates are made at test time (tests/certs_util.py, openssl). The run goes through a
router (`rtt router`) started by `rtt launch` like every other process.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import ssl
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
import zenoh

import certs_util
from rtt.deploy_cmds import write_configs
from rtt.team import load_team
from runtime_util import ENV, logs
from transport.config import free_tcp_ports

pytestmark = pytest.mark.skipif(not certs_util.have_openssl(), reason="no openssl command")

WAIT = 10.0


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    ca = certs_util.make_ca(d)
    for name in ("world", "robot0", "robot1", "router", "gateway0"):
        certs_util.make_leaf(d, ca, name)
    stranger_ca = certs_util.make_ca(d / "stranger", "stranger-ca")
    # A stranger using a team member's name, signed by the wrong CA.
    stranger = certs_util.make_leaf(d / "stranger", stranger_ca, "robot0")
    return {"dir": d, "ca": ca, "stranger": stranger}


def secure_team(d: Path, pki, steps: int = 40, topology: str = "router") -> Path:
    ports = free_tcp_ports(4)
    hosts = {"hub": {"address": "127.0.0.1", "port": ports[0], "router": True},
             "ground": {"address": "127.0.0.1", "port": ports[1], "world": True},
             "a": {"address": "127.0.0.1", "port": ports[2], "robots": [0], "gateways": [0]},
             "b": {"address": "127.0.0.1", "port": ports[3], "robots": [1]}}
    if topology == "mesh":
        del hosts["hub"]
        del hosts["a"]["gateways"]  # a gateway needs the router
    team = {"run": f"sec{ports[0]}", "scenario": "sensing", "clock": "sim", "seed": 1,
            "steps": steps, "topology": topology,
            "security": {"ca": str(pki["ca"].cert), "certs": str(pki["dir"])}, "hosts": hosts}
    path = d / "team.yaml"
    path.write_text(yaml.safe_dump(team, sort_keys=False))
    return path


def _launch_all(team: Path, tmp: Path, hosts=("hub", "ground", "a", "b")) -> dict:
    """`rtt launch TEAM --host H` for every host, as on four machines."""
    procs = {h: subprocess.Popen([sys.executable, "-m", "rtt.cli", "launch", str(team), "--host",
                                  h, "--out", str(tmp / h)], env=ENV, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True) for h in hosts}
    return procs


def _stacks(procs: dict, tmp: Path) -> str:
    """After a hang: every launcher's output and every process's log, with the Python
    stacks each wrote on SIGUSR1 (rtt.cli registers faulthandler for it)."""
    pids = [p.pid for p in procs.values() if p.poll() is None]
    for h in procs:
        f = tmp / h / "pids.json"
        if f.exists():
            pids += [v for v in json.loads(f.read_text()).values() if isinstance(v, int)]
    for pid in pids:
        try:
            os.kill(pid, signal.SIGUSR1)
        except ProcessLookupError:
            pass
    # Each process's faulthandler writes its dump on its own: wait until every log has one,
    # 5 s at most (a process that had already exited writes none).
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not all(
            "Current thread 0x" in f.read_text() for f in tmp.glob("*/logs/*.log")):
        time.sleep(0.05)
    outs = []
    for h, p in procs.items():
        if p.poll() is None:
            p.kill()
        outs.append(f"\n--- launcher {h} (exit {p.wait()})\n{_trimmed(p.stdout.read())}")
    for log in sorted(tmp.glob("*/logs/*.log")):
        outs.append(f"\n--- {log.parent.parent.name}/{log.name}\n{_trimmed(log.read_text())}")
    return "".join(outs)


def _trimmed(text: str) -> str:
    """A log up to its stack dump, and of the dump the main thread's stack (the thread
    that took the signal); the other threads are zenoh's and the timers'."""
    dump = min((i for i in (text.find("Thread 0x"), text.find("Current thread 0x"))
                if i >= 0), default=len(text))
    current = text.find("Current thread 0x")
    return text[:dump][-4000:] + (text[current:current + 1500] if current >= 0 else "")


def _finish_all(procs: dict, tmp: Path) -> dict:
    """Every host exits 0 (else the logs of all); the world host's metrics.json."""
    try:
        for h in ("ground", "a", "b", "hub"):
            try:
                out, _ = procs[h].communicate(timeout=120)
            except subprocess.TimeoutExpired:
                pytest.fail(f"{h} still running after 120 s" + _stacks(procs, tmp))
            assert procs[h].returncode == 0, f"{h}: {out}" + "".join(
                logs(tmp / x) for x in procs)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
                p.wait(10)
    return json.loads((tmp / "ground" / "metrics.json").read_text())


def test_secured_team_run_through_a_router(tmp_path, pki):
    team = secure_team(tmp_path, pki)
    m = _finish_all(_launch_all(team, tmp_path), tmp_path)
    assert m["steps_completed"] == 40
    assert m["messages_rejected"] == 0
    cfg = json.loads((tmp_path / "a" / "zenoh" / "robot0.json5").read_text())
    assert cfg["transport"]["link"]["tls"]["enable_mtls"] is True
    assert all(e.startswith("tls/") for e in cfg["listen"]["endpoints"] + cfg["connect"]["endpoints"])
    assert cfg["access_control"]["default_permission"] == "deny"


# ------------------------------------------------------------------ who may do what
@pytest.fixture
def world_session(tmp_path, pki):
    """A session with the world's generated config (TLS + ACL) listening on the world's
    endpoint, subscribed to everything of the run."""
    team = load_team(secure_team(tmp_path, pki))
    paths = write_configs(team, "ground", tmp_path / "cfg")
    write_configs(team, "a", tmp_path / "cfg")
    write_configs(team, "b", tmp_path / "cfg")
    cfg = json.loads(paths["world"].read_text())
    cfg["connect"]["endpoints"] = []
    paths["world"].write_text(json.dumps(cfg))
    got: list[str] = []
    arrived = threading.Condition()

    def on_sample(sample):
        with arrived:
            got.append(str(sample.key_expr))
            arrived.notify_all()

    s = zenoh.open(zenoh.Config.from_file(str(paths["world"])))
    sub = s.declare_subscriber(f"rtt/{team.run}/**", on_sample)
    try:
        yield team, cfg["listen"]["endpoints"][0], got, arrived, tmp_path / "cfg"
    finally:
        sub.undeclare()
        s.close()


def member_session(cfg_path: Path, endpoint: str, **tls) -> zenoh.Session:
    cfg = json.loads(cfg_path.read_text())
    cfg["listen"]["endpoints"] = []
    cfg["connect"]["endpoints"] = [endpoint]
    cfg["transport"]["link"]["tls"].update(tls)
    cfg_path.with_suffix(".test.json5").write_text(json.dumps(cfg))
    return zenoh.open(zenoh.Config.from_file(str(cfg_path.with_suffix(".test.json5"))))


def wait_peer(session: zenoh.Session, timeout: float = WAIT) -> bool:
    deadline = time.monotonic() + timeout
    while not session.info.peers_zid():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)  # zenoh has no event for "a transport opened" in Python
    return True


def test_team_member_cannot_publish_on_world_keys(world_session):
    team, endpoint, got, arrived, cfgs = world_session
    robot = member_session(cfgs / "zenoh" / "robot0.json5", endpoint)
    try:
        assert wait_peer(robot)
        run = team.run
        # Re-sent until the allowed one arrives (declarations travel on their own); the
        # forbidden put always goes first on the same link, so it would be there by then.
        deadline = time.monotonic() + WAIT
        with arrived:
            while f"rtt/{run}/robot/0/pose" not in got:
                assert time.monotonic() < deadline, got
                robot.put(f"rtt/{run}/world/tick", b"forged")
                robot.put(f"rtt/{run}/world/control", b"forged")
                robot.put(f"rtt/{run}/robot/0/pose", b"ok")
                arrived.wait(0.2)
        assert not [k for k in got if "/world/" in k], got
    finally:
        robot.close()


def test_a_robots_certificate_publishes_only_its_own_keys(world_session):
    """Robot 1's real certificate forged robot 0's plans and measurements (a member pushed
    3.7 m off its track) and a phantom robot's Health: each identity may now publish only
    on its own keys."""
    team, endpoint, got, arrived, cfgs = world_session
    robot = member_session(cfgs / "zenoh" / "robot1.json5", endpoint)
    forged = [f"rtt/{team.run}/{k}" for k in ("group/0/plan", "group/0/estimate",
                                               "robot/0/meas", "robot/7/health", "report/0",
                                               "world/control")]
    try:
        assert wait_peer(robot)
        deadline = time.monotonic() + WAIT
        with arrived:
            while not {f"rtt/{team.run}/robot/1/pose", f"rtt/{team.run}/group/1/plan"} <= set(got):
                assert time.monotonic() < deadline, got
                for key in forged:
                    robot.put(key, b"forged")
                robot.put(f"rtt/{team.run}/robot/1/pose", b"ok")
                robot.put(f"rtt/{team.run}/group/1/plan", b"ok")
                arrived.wait(0.2)
        assert not set(got) & set(forged), got
    finally:
        robot.close()


def _allowed_and_forged(session, run, got, arrived, allowed, forged) -> None:
    """Re-send until every allowed key arrived; by then a forged put, sent first on the same
    link each round, would have too."""
    allowed = [f"rtt/{run}/{k}" for k in allowed]
    forged = [f"rtt/{run}/{k}" for k in forged]
    assert wait_peer(session)
    deadline = time.monotonic() + WAIT
    with arrived:
        while not set(allowed) <= set(got):
            assert time.monotonic() < deadline, got
            for key in forged + allowed:
                session.put(key, b"x")
            arrived.wait(0.2)
    assert not set(got) & set(forged), got


def test_the_flight_keys_belong_to_their_owners(world_session):
    """Gateways were outside the ACL: any member could publish another robot's flight
    commands or a gateway's drone states. Robot N now commands only drone N, a gateway
    publishes only drone states and its own status, and anyone may send the e-stop."""
    team, endpoint, got, arrived, cfgs = world_session
    assert (cfgs / "zenoh" / "gateway0.json5").is_file()
    robot = member_session(cfgs / "zenoh" / "robot0.json5", endpoint)
    try:
        _allowed_and_forged(robot, team.run, got, arrived, ["hw/0/cmd", "hw/estop"],
                            ["hw/1/cmd", "hw/0/state", "hw/gateway/0"])
    finally:
        robot.close()
    got.clear()
    gateway = member_session(cfgs / "zenoh" / "gateway0.json5", endpoint)
    try:
        _allowed_and_forged(gateway, team.run, got, arrived,
                            ["hw/0/state", "hw/1/state", "hw/gateway/0", "hw/estop"],
                            ["hw/0/cmd", "hw/gateway/1", "robot/0/meas", "group/0/plan",
                             "world/control"])
    finally:
        gateway.close()


def test_stranger_cannot_connect(world_session, pki):
    team, endpoint, got, arrived, cfgs = world_session
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)

    def handshake(cert=None) -> str:
        ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        ctx.load_verify_locations(str(pki["ca"].cert))
        if cert is not None:
            ctx.load_cert_chain(str(cert.cert), str(cert.key))
        with socket.create_connection((host, int(port)), timeout=WAIT) as raw:
            with ctx.wrap_socket(raw, server_hostname=host) as tls:
                tls.settimeout(1.0)
                try:
                    data = tls.recv(1)  # TLS 1.3: the server's verdict on our cert comes now
                except socket.timeout:
                    return "accepted"  # the server waits for zenoh's handshake: we are in
                except (ssl.SSLError, ConnectionError) as exc:
                    return f"refused: {exc}"
                return "accepted" if data else "refused: closed"

    assert handshake(certs_util.Cert("robot1", pki["dir"] / "robot1.pem",
                                     pki["dir"] / "robot1.key")) == "accepted"
    assert handshake(None).startswith("refused"), "no client certificate"
    assert handshake(pki["stranger"]).startswith("refused"), "certificate of another CA"
    # The same through zenoh: neither ever becomes a peer, while a member does at once.
    nocert = member_session(cfgs / "zenoh" / "robot1.json5", endpoint,
                            connect_certificate=None, connect_private_key=None,
                            listen_certificate=None, listen_private_key=None)
    stranger = member_session(cfgs / "zenoh" / "robot1.json5", endpoint,
                              connect_certificate=str(pki["stranger"].cert),
                              connect_private_key=str(pki["stranger"].key))
    member = member_session(cfgs / "zenoh" / "robot1.json5", endpoint)
    try:
        assert wait_peer(member)
        assert not nocert.info.peers_zid() and not stranger.info.peers_zid()
        nocert.put(f"rtt/{team.run}/robot/1/pose", b"x")
        stranger.put(f"rtt/{team.run}/robot/0/pose", b"x")
        assert not got
    finally:
        for s in (nocert, stranger, member):
            s.close()


def test_an_insiders_real_certificate_cannot_steer_stop_or_stall_the_team(tmp_path, pki):
    """Robot 1's certificate, used by a second session on the hub: forged plans and
    estimates for group 0 (a higher term, 50 m/s), robot 0's measurements, a world stop,
    and a ready Health of a robot the scenario lacks, all the run long. The ACL drops every
    one at the router; the run is the undisturbed one."""
    import msgpack
    from coordinator.terms import TERM_ID_BITS
    from transport import keys
    from transport.codec import to_dict
    from transport.messages import Control, Health, Measurement, Plan

    clean_dir, hit_dir = tmp_path / "clean", tmp_path / "attacked"
    clean_dir.mkdir()
    hit_dir.mkdir()
    clean = _finish_all(_launch_all(secure_team(clean_dir, pki, steps=60), clean_dir), clean_dir)
    team_path = secure_team(hit_dir, pki, steps=60)
    team = load_team(team_path)
    write_configs(team, "b", hit_dir / "cfg")
    hub = f"tls/127.0.0.1:{team.host('hub').port}"
    run = team.run
    pack = lambda m: msgpack.packb(to_dict(m), use_bin_type=True)
    forged = []
    for k in range(60):
        forged += [
            (keys.group_plan(run, 0), pack(Plan(1 << TERM_ID_BITS + 8, k, [0, 1],
                                                {0: [50.0, 0.0], 1: [50.0, 0.0]}, 0.1, True,
                                                src="robot/0", seq=(1 << 40) + k, inc=5))),
            (keys.robot_meas(run, 0), pack(Measurement(0, k, [2.0, 2.0], True, [(0, 0.1, 0.0)],
                                                       src="robot/0", seq=(1 << 40) + k, inc=5))),
        ]
    forged += [(keys.world_control(run), pack(Control("stop", "forged", src="world",
                                                      seq=1 << 41, inc=5))),
               (keys.robot_health(run, 7), pack(Health(7, 0, "nominal", 0, [7], 0, True,
                                                       src="robot/7", seq=1, inc=5)))]
    procs = _launch_all(team_path, hit_dir)
    insider = member_session(hit_dir / "cfg" / "zenoh" / "robot1.json5", hub)
    try:
        assert wait_peer(insider)
        while procs["ground"].poll() is None:
            for key, payload in forged:
                insider.put(key, payload)
            time.sleep(0.02)  # a steady stream, not a busy loop
    finally:
        insider.close()
    attacked = _finish_all(procs, hit_dir)
    assert attacked["steps_completed"] == clean["steps_completed"] == 60
    assert attacked["trace"] == clean["trace"]
    assert attacked["events"] == clean["events"]
    assert attacked["messages_rejected"] == 0  # nothing forged ever reached rtt
