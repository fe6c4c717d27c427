"""Flights against simulated Crazyflies: real cflib over its UDP link, the real gateway,
the real crazyflie backend, Zenoh on loopback. Timings are measured on the simulated
drones' clocks (what the drone received and when), not on the gateway's own account."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from hardware import messages as hm
from hardware.channel import HwChannel
from hardware.crazyflie_backend import CrazyflieBackend
from hardware.testing import flight_rig, wait_until
from tracking.scenario import load_scenario

SC = load_scenario("sensing")
STARTS = [tuple(r.start) for r in SC.robots]
BOUNDS = SC.bounds.as_tuple()
ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")


def backend(rig, robot: int) -> CrazyflieBackend:
    return CrazyflieBackend(SC, robot, 0, rig.client_settings(), rig.run, start_timeout=10)


class StateLog:
    """Every DroneState a watcher hears, with its arrival time."""

    def __init__(self, rig, robot: int):
        self.ch = HwChannel(rig.client_settings(), rig.run, "watcher").open()
        self.ch.subscribe(hm.state_key(rig.run, robot))
        self.seen: list[tuple[float, hm.DroneState]] = []

    def pump(self, seconds: float = 0.0) -> None:
        end = time.monotonic() + seconds
        while True:
            item = self.ch.recv(max(0.0, end - time.monotonic()))
            if item is None:
                return
            self.seen.append((time.monotonic(), item[1]))

    def first(self, flight: str, after: float) -> float | None:
        return next((t for t, s in self.seen if s.flight == flight and t >= after), None)

    def close(self) -> None:
        self.ch.close()


def test_setpoint_stream_rate_and_geofence():
    with flight_rig(STARTS, bounds=BOUNDS) as rig:
        a, b = backend(rig, 0), backend(rig, 1)
        try:
            for _ in range(25):  # robot 0 flies east; robot 1 pushes west, out of the box
                a.pose(), b.pose()
                a.apply(np.array([1.0, 0.0]))
                b.apply(np.array([-1.0, -1.0]))
            pa, pb = a.pose(), b.pose()
        finally:
            a.close(), b.close()
        assert wait_until(lambda: all(not d.snapshot()["motors"] for d in rig.fleet.drones), 5)
        stats = [d.flight_stats() for d in rig.fleet.drones]
    fence_x, fence_y = BOUNDS[0][0] + 0.1, BOUNDS[1][0] + 0.1
    assert pa[0] == pytest.approx(STARTS[0][0] + 25 * SC.dt * 1.0, abs=0.03)
    # Commanded 2.5 m past the box edge: held at the fence, 0.1 m inside the bounds.
    assert pb[0] == pytest.approx(fence_x, abs=0.02) and pb[1] >= fence_y - 0.02
    assert rig.gateway.drones[1].clamped > 0
    for s in stats:
        print("setpoint stream:", s)
        assert s["windows"] == 1 and s["span_s"] > 2.0
        assert s["rate_hz"] >= 10.0
        assert s["max_gap_s"] < 0.2


PILOT = textwrap.dedent("""
    import sys, numpy as np
    from hardware.crazyflie_backend import CrazyflieBackend
    from tracking.scenario import load_scenario
    from transport.config import loopback_settings
    sc = load_scenario("sensing")
    b = CrazyflieBackend(sc, 0, 0, loopback_settings(None, [int(sys.argv[1])]), sys.argv[2],
                         start_timeout=10)
    print("flying", flush=True)
    while True:
        b.pose()
        b.apply(np.array([0.3, 0.0]))
""")


def test_killed_agent_hovers_then_lands():
    with flight_rig(STARTS, bounds=BOUNDS) as rig:
        watch = StateLog(rig, 0)
        pilot = subprocess.Popen([sys.executable, "-c", PILOT, str(rig.port), rig.run],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 env=ENV)
        try:
            assert pilot.stdout.readline().strip() == "flying", pilot.stderr.read()
            watch.pump(1.0)
            killed = time.monotonic()
            pilot.send_signal(signal.SIGKILL)
            pilot.wait(5)
            watch.pump(4.5)
        finally:
            if pilot.poll() is None:
                pilot.kill()
                pilot.wait()
            watch.close()
        sim = rig.fleet.drones[0]
        hover = watch.first("hover", killed)
        landing = watch.first("landing", killed)
        land_cmd = sim.first_event("land", killed)
        down = sim.first_event("motors_off", killed)
        print(f"after the kill: hover {hover - killed:.3f} s, landing {landing - killed:.3f} s, "
              f"land received {land_cmd - killed:.3f} s, motors off {down - killed:.3f} s")
        # 0.5 s after its last command (sent ≤ 0.2 s before the kill), plus one control
        # tick (50 ms) and the state message's trip to this watcher.
        assert 0.25 <= hover - killed <= 0.75
        assert 2.7 <= land_cmd - killed <= 3.5
        assert down is not None and sim.first_event("watchdog_cut") is None
        assert not sim.crashed


def test_estop_stops_every_drone_of_every_gateway_within_100ms():
    with flight_rig(STARTS[:1], bounds=BOUNDS) as rig_a, \
            flight_rig(STARTS[:1], bounds=BOUNDS) as rig_b:
        flying = [backend(rig_a, 0), backend(rig_b, 0)]
        # One session per gateway, so that "a subscriber matches" means this gateway's.
        chans = [HwChannel(rig.client_settings(), rig.run, "estop").open()
                 for rig in (rig_a, rig_b)]
        try:
            keys = [hm.estop_key(rig.run) for rig in (rig_a, rig_b)]
            assert all(c.wait_matching(k, 5) for c, k in zip(chans, keys))
            for b in flying:
                b.apply(np.array([0.5, 0.0]))
            t0 = time.monotonic()
            for c, k in zip(chans, keys):
                c.publish(k, hm.Estop("test"))
            drones = [rig_a.fleet.drones[0], rig_b.fleet.drones[0]]
            assert wait_until(lambda: all(d.first_event("estop", t0) for d in drones), 1.0)
            latency = max(d.first_event("estop", t0) for d in drones) - t0
            print(f"e-stop → motors off on both gateways' drones: {latency * 1e3:.1f} ms")
            assert latency < 0.1
            assert all(d.snapshot()["locked"] and not d.snapshot()["motors"] for d in drones)
            assert [rig.gateway.drones[0].flight for rig in (rig_a, rig_b)] == ["estop"] * 2
        finally:
            for c in chans:
                c.close()
            for b in flying:
                b.close()


def test_rtt_estop_command():
    with flight_rig(STARTS[:1], bounds=BOUNDS) as rig:
        b = backend(rig, 0)
        try:
            proc = subprocess.run([sys.executable, "-m", "rtt.cli", "estop", "--connect",
                                   rig.endpoint, "--run", "any-run-id"], capture_output=True,
                                  text=True, timeout=30, env=ENV)
            assert proc.returncode == 0, proc.stderr
            assert wait_until(lambda: rig.fleet.drones[0].snapshot()["locked"], 2)
        finally:
            b.close()
    # Nobody listening: the operator is told, loudly.
    proc = subprocess.run([sys.executable, "-m", "rtt.cli", "estop", "--connect",
                           "tcp/127.0.0.1:9"], capture_output=True, text=True, timeout=30,
                          env=ENV)
    assert proc.returncode == 1 and "NO GATEWAY" in proc.stderr


def test_low_battery_lands_and_refuses_takeoff():
    with flight_rig(STARTS[:1], bounds=BOUNDS) as rig:
        b = backend(rig, 0)
        sim = rig.fleet.drones[0]
        try:
            b.apply(np.array([0.2, 0.0]))
            b.pose()
            t0 = time.monotonic()
            sim.set_vbat(3.0)
            assert wait_until(lambda: sim.first_event("land", t0) is not None, 2.0)
            print(f"battery low → land received after {sim.first_event('land', t0) - t0:.3f} s")
            assert wait_until(lambda: not sim.snapshot()["motors"], 3.0)
            assert "battery" in rig.gateway.drones[0].reason
            with pytest.raises(Exception, match="refused"):
                b._take_off(3.0)
        finally:
            b.close()


def test_a_drone_that_never_answers_does_not_hold_up_the_others():
    starts = [(-1.0, 0.0), (0.0, 0.0), (1.0, 0.0)]
    t0 = time.monotonic()
    with flight_rig(starts, silent=(1,), connect_timeout=4.0) as rig:
        ch = HwChannel(rig.client_settings(), rig.run, "robot/0")
        ch2 = HwChannel(rig.client_settings(), rig.run, "robot/2")
        with ch, ch2:
            gw = rig.gateway
            assert wait_until(lambda: gw.drones[0].flight == "idle" and
                              gw.drones[2].flight == "idle", 3.0)
            connected = time.monotonic() - t0
            # Not held up: the two were ready while the silent one was still being waited
            # for (its deadline is 4 s), whatever the machine's load.
            assert gw.drones[1].flight != "failed"
            for robot, c in ((0, ch), (2, ch2)):
                assert c.wait_matching(hm.cmd_key(rig.run, robot), 5)
            for _ in range(30):
                if gw.drones[0].flight == gw.drones[2].flight == "flying":
                    break
                for robot, c in ((0, ch), (2, ch2)):
                    c.publish(hm.cmd_key(rig.run, robot), hm.DroneCommand(robot, "takeoff"))
                time.sleep(0.1)
            assert {gw.drones[0].flight, gw.drones[2].flight} <= {"flying", "hover"}
            assert wait_until(lambda: gw.drones[1].flight == "failed", 6.0)
            assert "no answer" in gw.drones[1].reason
            assert rig.fleet.drones[1].packets_in > 0  # it was asked, and never answered
    print(f"two drones connected after {connected:.2f} s while the third stayed silent")
