"""Transport over real zenoh sessions on 127.0.0.1 (no multicast, no gossip): in-process
pairs, a second OS process, the gate over the wire, liveliness after SIGKILL/SIGSTOP."""

from __future__ import annotations

import contextlib
import json
import math
import os
import selectors
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import msgpack

from transport import Bus, Health, LinkGate, Tick, codec, keys
from transport.config import free_tcp_ports, loopback_settings, mesh_settings, settings_as_dict

PEER = Path(__file__).parent / "transport_peers" / "peer.py"
LEASE_MS = 500
WAIT = 10.0  # generous ceiling for anything that should take milliseconds


def new_run() -> str:
    return f"t{uuid.uuid4().hex[:10]}"


def health(robot: int, step: int) -> Health:
    return Health(robot, step, "nominal", 0, [robot], 0, t=0.1 * step)


@contextlib.contextmanager
def pair(run: str, gate_a: LinkGate | None = None, gate_b: LinkGate | None = None):
    """robot/0 and robot/1 on one link; b dials a so neither open waits on a dead endpoint."""
    pa, pb = free_tcp_ports(2)
    with Bus(loopback_settings(pa, [], LEASE_MS), run, "robot/0", gate=gate_a) as a, \
            Bus(loopback_settings(pb, [pa], LEASE_MS), run, "robot/1", gate=gate_b) as b:
        a.subscribe(keys.team_exprs(run))
        b.subscribe(keys.team_exprs(run))
        assert a.wait_matching(keys.robot_health(run, 0), WAIT)
        assert b.wait_matching(keys.robot_health(run, 1), WAIT)
        yield a, b


@contextlib.contextmanager
def peer_process(run: str, settings, mode: str, robot: int = 1, count: int = 1, period: float = 0.01):
    cmd = [sys.executable, str(PEER), "--run", run, "--settings", json.dumps(settings_as_dict(settings)),
           "--robot", str(robot), "--mode", mode, "--count", str(count), "--period", str(period)]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGCONT)  # so a SIGSTOPped child can close its pipes
                proc.kill()
        proc.wait(timeout=10)
        for pipe in (proc.stdin, proc.stdout):
            with contextlib.suppress(Exception):
                pipe.close()


def read_line(proc: subprocess.Popen, timeout: float) -> str | None:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    try:
        if not sel.select(timeout):
            return None
        return proc.stdout.readline().strip()
    finally:
        sel.close()


def recv_until(bus: Bus, predicate, timeout: float = WAIT, pump=()):
    """Receive until a message satisfies predicate; returns (all received, the match or None).
    `pump`: other buses whose gates need polling meanwhile (delayed sends)."""
    got = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for other in pump:
            other.poll()
        msg = bus.recv(timeout=0.01 if pump else max(0.0, deadline - time.monotonic()))
        if msg is None:
            continue
        got.append(msg)
        if predicate(msg):
            return got, msg
    return got, None


# ---------------------------------------------------------------- exchange

def test_two_sessions_exchange_through_bus():
    run = new_run()
    with pair(run) as (a, b):
        assert a.publish(keys.robot_health(run, 0), health(0, 1)) == "pass"
        msg = b.recv(timeout=WAIT)
        assert isinstance(msg, Health) and msg.src == "robot/0" and msg.step == 1
        assert msg.view == [0] and abs(msg.t - 0.1) < 1e-12
        b.publish(keys.robot_health(run, 1), health(1, 7))
        back = a.recv(timeout=WAIT)
        assert back.src == "robot/1" and back.step == 7
        # Own publications are not echoed back to the publisher's own subscription.
        assert a.drain() == [] and b.drain() == []
        assert a.rejected == b.rejected == 0


def test_three_peer_full_mesh_without_scouting():
    run = new_run()
    mesh = mesh_settings(free_tcp_ports(3), LEASE_MS)
    with contextlib.ExitStack() as stack:
        buses = [stack.enter_context(Bus(s, run, f"robot/{i}")) for i, s in enumerate(mesh)]
        for bus in buses:
            bus.subscribe(keys.team_exprs(run))
        # Links come up pairwise and at different times, so a one-shot publish could miss a
        # peer whose subscription has not arrived yet: re-send until everyone heard everyone.
        heard = [set() for _ in buses]
        step = 0
        deadline = time.monotonic() + WAIT
        while any(len(h) < 2 for h in heard) and time.monotonic() < deadline:
            step += 1
            for i, bus in enumerate(buses):
                bus.publish(keys.robot_health(run, i), health(i, step))
            for i, bus in enumerate(buses):
                msg = bus.recv(timeout=0.02)
                while msg is not None:
                    heard[i].add(msg.robot)
                    msg = bus.recv(timeout=0)
        assert heard == [{1, 2}, {0, 2}, {0, 1}]
        assert all(bus.rejected == 0 for bus in buses)


def test_second_process_publishes_and_we_receive():
    run = new_run()
    (port,) = free_tcp_ports(1)
    with Bus(loopback_settings(port, [], LEASE_MS), run, "robot/0") as bus:
        bus.subscribe(keys.team_exprs(run))
        (peer_port,) = free_tcp_ports(1)
        with peer_process(run, loopback_settings(peer_port, [port], LEASE_MS), "publish", robot=3, count=5):
            got, last = recv_until(bus, lambda m: m.step == 5)
            assert last is not None, f"received {got}"
            assert [m.step for m in got] == [1, 2, 3, 4, 5]
            assert all(m.src == "robot/3" and isinstance(m, Health) for m in got)


# ---------------------------------------------------------------- the gate on the wire

def test_gate_cut_stops_traffic_both_ways_and_restore_resumes():
    run = new_run()
    gate = LinkGate(time.monotonic)
    with pair(run, gate_a=gate) as (a, b):
        ka, kb = keys.robot_health(run, 0), keys.robot_health(run, 1)
        gate.cut()
        assert a.publish(ka, health(0, 1)) == "drop"  # outgoing: never leaves robot 0
        b.publish(kb, health(1, 1))  # incoming: arrives at robot 0's radio and dies there
        deadline = time.monotonic() + WAIT
        while gate.stats["in_drop"] < 1 and time.monotonic() < deadline:
            assert a.recv(timeout=0.05) is None
        assert gate.stats["in_drop"] == 1
        gate.restore()
        a.publish(ka, health(0, 2))
        b.publish(kb, health(1, 2))
        # Per-key order is kept, so if step 1 had got through it would come first.
        assert b.recv(timeout=WAIT).step == 2
        assert a.recv(timeout=WAIT).step == 2
        assert a.rejected == b.rejected == 0


def test_gate_jamming_passes_world_keys():
    run = new_run()
    pa, pb = free_tcp_ports(2)
    gate = LinkGate(time.monotonic)
    gate.set_jammed(True)
    with Bus(loopback_settings(pa, [], LEASE_MS), run, "robot/0", gate=gate) as robot, \
            Bus(loopback_settings(pb, [pa], LEASE_MS), run, "world") as world:
        robot.subscribe([keys.world_expr(run), *keys.team_exprs(run)])
        assert world.wait_matching(keys.world_tick(run), WAIT)

        world.publish(keys.world_tick(run), Tick(3, t=0.3))
        msg = robot.recv(timeout=WAIT)
        assert isinstance(msg, Tick) and msg.step == 3


def test_gate_drop_fraction_over_the_wire():
    run = new_run()
    n, p = 400, 0.3
    gate = LinkGate(time.monotonic, seed=11)
    with pair(run, gate_a=gate) as (a, b):
        key = keys.robot_health(run, 0)
        gate.drop(p)
        verdicts = [a.publish(key, health(0, s)) for s in range(1, n + 1)]
        gate.clear()
        a.publish(key, health(0, n + 1))  # marker: everything before it has arrived when it does
        got, marker = recv_until(b, lambda m: m.step == n + 1)
        assert marker is not None
        received = len(got) - 1
        assert received == verdicts.count("pass") == n - gate.stats["out_drop"]
        sigma = math.sqrt(n * p * (1 - p))
        assert abs((n - received) - n * p) < 4 * sigma, (n - received)


def test_gate_delay_over_the_wire():
    run = new_run()
    gate = LinkGate(time.monotonic)
    with pair(run, gate_a=gate) as (a, b):
        gate.delay(0.15)
        t0 = time.monotonic()
        assert a.publish(keys.robot_health(run, 0), health(0, 1)) == "hold"
        _, msg = recv_until(b, lambda m: m.step == 1, pump=[a])
        elapsed = time.monotonic() - t0
        assert msg is not None
        assert 0.15 <= elapsed < 0.15 + 2.0


# ---------------------------------------------------------------- robustness

def test_bad_bytes_are_counted_and_receiver_keeps_working():
    run = new_run()
    with pair(run) as (a, b):
        key = keys.robot_health(run, 0)
        bad = [b"", b"\xc1", b"not msgpack at all", msgpack.packb({"type": "health", "v": 9}),
               codec.encode(Health(0, 1, "nominal", 0, [0], 0, src="robot/0", seq=1, t=math.nan)),
               codec.encode(Health(0, 1, "nominal", 0, [0], 0, src="robot/2", seq=2))]
        for payload in bad:
            a.session.put(key, payload)  # raw, bypassing the codec entirely
        a.publish(key, health(0, 42))
        got, msg = recv_until(b, lambda m: m.step == 42)
        assert msg is not None and got == [msg]
        assert b.rejected == len(bad)
        counts = b.counter.snapshot()
        assert counts[codec.UNDECODABLE] == 3 and counts[codec.VERSION] == 1
        assert counts[codec.NON_FINITE] == 1 and counts[codec.SPOOFED] == 1
        # Replaying a message already seen is rejected too.
        first = codec.encode(a.stamp(key, health(0, 43)))
        a.session.put(key, first)
        a.session.put(key, first)
        a.publish(key, health(0, 44))
        got, msg = recv_until(b, lambda m: m.step == 44)
        assert [m.step for m in got] == [43, 44]
        assert b.counter.snapshot()[codec.REPLAY] == 1


# ---------------------------------------------------------------- liveliness

def _watch_peer_die(sig: int) -> tuple[float, float]:
    """Start a peer with a token, wait for its join, send `sig`, wait for its leave.
    Returns (seconds to leave, lease in seconds)."""
    run = new_run()
    (port,) = free_tcp_ports(1)
    with Bus(loopback_settings(port, [], LEASE_MS), run, "robot/0", alive=("robot", 0)) as bus:
        watcher = bus.watcher()
        (peer_port,) = free_tcp_ports(1)
        with peer_process(run, loopback_settings(peer_port, [port], LEASE_MS), "alive", robot=5) as proc:
            assert read_line(proc, WAIT) == "ready"
            assert watcher.wait_for(lambda s: ("robot", "5") in s, WAIT)
            assert ("robot", "0") in watcher.alive()  # our own token, through history
            t0 = time.monotonic()
            os.kill(proc.pid, sig)
            gone = None
            deadline = t0 + WAIT
            while gone is None and time.monotonic() < deadline:
                ev = watcher.wait_event(deadline - time.monotonic())
                if ev is not None and ev.kind == "leave" and ev.ident == "5":
                    gone = ev.at
            assert gone is not None, "peer never reported gone"
            assert ("robot", "5") not in watcher.alive()
            return gone - t0, LEASE_MS / 1000.0


def test_killed_peer_token_disappears_within_lease():
    elapsed, lease = _watch_peer_die(signal.SIGKILL)
    # The kernel closes a killed process's sockets, so this is usually far below the lease.
    assert elapsed < 3 * lease, elapsed


def test_frozen_peer_token_disappears_after_lease():
    # SIGSTOP keeps the TCP link open but silent: only the lease can notice.
    elapsed, lease = _watch_peer_die(signal.SIGSTOP)
    assert 0.5 * lease <= elapsed < 3 * lease, elapsed


def test_late_joiner_sees_existing_tokens():
    run = new_run()
    pa, pb = free_tcp_ports(2)
    with Bus(loopback_settings(pa, [], LEASE_MS), run, "robot/0", alive=("robot", 0)), \
            Bus(loopback_settings(pb, [pa], LEASE_MS), run, "robot/1", alive=("robot", 1)) as late:
        assert late.watcher().wait_for(lambda s: {("robot", "0"), ("robot", "1")} <= s, WAIT)
        assert late.watcher().alive_ids("robot") == {0, 1}
