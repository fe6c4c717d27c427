"""The gateway's cflib logic against `MagicMock(spec=Crazyflie)`: what the simulated link cannot
produce (radio errors, a missing dongle, a link that drops mid-flight), and the exact packet
sequences (take-off, landing hand-over, e-stop), on an injected clock."""

from __future__ import annotations

import queue
import threading
import time
from unittest.mock import MagicMock

import numpy as np
import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.commander import Commander
from cflib.crazyflie.high_level_commander import HighLevelCommander
from cflib.crazyflie.log import Log
from cflib.crazyflie.supervisor import Supervisor
from cflib.utils.callbacks import Caller

from hardware import link as cflink
from hardware import messages as hm
from hardware.drone import Drone, Limits, Timing
from hardware.gateway import DroneSpec, Gateway, GatewayConfig
from hardware.safety import BatteryMonitor, Geofence, Watchdog
from hardware.testing import wait_until
from transport.config import free_tcp_port, loopback_settings

FENCE = Geofence.from_bounds(((-2.0, 2.0), (-2.0, 2.0)), 0.1)


def mock_cf(on_open=None) -> MagicMock:
    cf = MagicMock(spec=Crazyflie)
    # Instance attributes are not in the class spec; give them their real types.
    cf.fully_connected, cf.connection_failed, cf.connection_lost = Caller(), Caller(), Caller()
    cf.commander = MagicMock(spec=Commander)
    cf.high_level_commander = MagicMock(spec=HighLevelCommander)
    cf.supervisor = MagicMock(spec=Supervisor)
    cf.log = MagicMock(spec=Log)
    cf.link = None
    cf.log.add_config.side_effect = lambda conf: setattr(conf, "cf", cf)
    if on_open is not None:
        cf.open_link.side_effect = lambda uri: on_open(cf, uri)
    return cf


def answers(cf, uri):
    cf.fully_connected.call(uri)


def telemetry(x=0.0, y=0.0, z=0.0, vbat=4.0) -> dict:
    return {"stateEstimate.x": x, "stateEstimate.y": y, "stateEstimate.z": z, "pm.vbat": vbat}


def drone(timing: Timing | None = None, start=(0.0, 0.0)) -> Drone:
    return Drone(0, "radio://0/80/2M/E7E7E7E701", 0.5, FENCE, Limits(1.0, 1.5),
                 timing or Timing(takeoff_s=1.0, land_min_s=1.0),
                 BatteryMonitor(3.2, 3.7, 0.5), Watchdog(0.5, 3.0), start)


def cmd(mode, v=(0.0, 0.0), duration=0.0, seq=1):
    return hm.DroneCommand(0, mode, list(v), duration, seq=seq, src="robot/0")


def flying_drone(t0=0.0):
    d, cf = drone(), mock_cf()
    d.attach(cf, t0)
    d.on_log(t0, telemetry(vbat=4.0))
    d.on_command(t0, cmd("takeoff"))
    d.on_log(t0 + 1.0, telemetry(z=0.5))
    d.tick(t0 + 1.0)
    assert d.flight == "flying"
    return d, cf


# ---------------------------------------------------------------------- connecting
def test_connect_sets_up_telemetry_and_forwards_it():
    sink = queue.Queue()
    cf = cflink.connect("radio://0/80/2M/E7E7E7E701", 3, sink, 1.0, lambda: mock_cf(answers))
    conf = cf.log.add_config.call_args.args[0]
    assert {v.name for v in conf.variables} == set(cflink.LOG_VARS)
    conf.data_received_cb.call(123, telemetry(1.0), conf)
    cf.connection_lost.call("uri", "Too many packets lost")
    assert sink.get_nowait()[:2] == ("log", 3)
    assert sink.get_nowait() == ("lost", 3, "Too many packets lost")


def test_missing_radio_is_retried_then_reported_within_the_deadline():
    made = []

    def no_dongle(cf, uri):
        raise Exception("Cannot find a Crazyradio Dongle")

    def factory():
        made.append(mock_cf(no_dongle))
        return made[-1]

    t0 = time.monotonic()
    with pytest.raises(cflink.ConnectFailed, match="Crazyradio"):
        cflink.connect("radio://0/80/2M/E7E7E7E701", 0, queue.Queue(), 1.0, factory)
    assert time.monotonic() - t0 < 2.0
    assert len(made) >= 2  # retried
    for cf in made:  # every failed attempt's link is closed
        cf.close_link.assert_called()


def test_link_error_during_setup_is_retried():
    attempts = []

    def flaky(cf, uri):
        attempts.append(uri)
        if len(attempts) < 3:
            cf.connection_failed.call(uri, "Too many packets lost")
        else:
            cf.fully_connected.call(uri)

    cf = cflink.connect("radio://0/80/2M/E7E7E7E701", 0, queue.Queue(), 3.0,
                        lambda: mock_cf(flaky))
    assert len(attempts) == 3 and cf is not None


def test_a_peer_that_never_answers_times_out():
    t0 = time.monotonic()
    with pytest.raises(cflink.ConnectFailed, match="no answer"):
        cflink.connect("radio://0/80/2M/E7E7E7E701", 0, queue.Queue(), 0.4,
                       lambda: mock_cf(lambda cf, uri: None))
    assert 0.35 < time.monotonic() - t0 < 1.5


# ---------------------------------------------------------------------- packet sequences
def test_takeoff_then_position_stream_then_landing_hands_over():
    d, cf = flying_drone()
    cf.supervisor.send_arming_request.assert_called_once_with(True)
    cf.high_level_commander.takeoff.assert_called_once_with(0.5, 1.0)
    cf.commander.send_position_setpoint.assert_called_with(0.0, 0.0, 0.5, 0.0)
    order = MagicMock()
    order.attach_mock(cf.commander.send_notify_setpoint_stop, "notify")
    order.attach_mock(cf.high_level_commander.land, "land")
    d.on_command(1.1, cmd("land", seq=2))
    # Low-level setpoints pre-empt the high-level commander: notify first, then land.
    assert [c[0] for c in order.mock_calls] == ["notify", "land"]
    assert d.flight == "landing"
    d.tick(d._phase_end)
    cf.high_level_commander.stop.assert_called_once()
    assert d.flight == "landed"


def test_fly_command_is_clamped_to_speed_and_fence():
    d, cf = flying_drone()
    sent = []
    t = 1.0
    for k in range(3):  # 9 m/s for 5 s, three times: far outside the fence
        d.on_command(t, cmd("fly", (9.0, 0.0), 5.0, seq=10 + k))
        end = t + 1.1
        while t < end:
            t = max(t, d.next_wake(t))
            d.on_log(t, telemetry(*d.setpoint[:2], 0.5))
            d.on_command(t, cmd("hold"))  # the robot is alive, so no hover
            d.tick(t)
            sent.append((t, *cf.commander.send_position_setpoint.call_args.args[:2]))
            t += 1e-3
        assert d.cmd_done == 10 + k  # max_duration (1 s) cuts each period
    xs = np.array([s[1] for s in sent])
    ts = np.array([s[0] for s in sent])
    assert xs.max() == pytest.approx(FENCE.x[1])  # reached and held at the fence
    speed = np.diff(xs) / np.diff(ts)
    assert speed.max() <= 1.0 + 1e-6  # u_max, not 9
    assert d.clamped >= 1


def test_agent_silence_hovers_then_lands():
    d, cf = flying_drone()
    d.on_command(1.0, cmd("fly", (0.5, 0.0), 0.1, seq=3))
    d.tick(1.4)
    assert d.flight == "flying"
    d.tick(1.51)
    assert d.flight == "hover" and d.cmd_done == 3
    d.tick(3.9)
    assert d.flight == "hover"
    d.tick(4.0)
    assert d.flight == "landing"
    cf.high_level_commander.land.assert_called_once()


def test_low_battery_lands_and_refuses_takeoff():
    d, cf = flying_drone()
    d.on_log(2.0, telemetry(z=0.5, vbat=3.0))
    d.on_command(2.0, cmd("hold"))
    d.tick(2.2)
    assert d.flight == "flying"  # a sag is not yet a low battery
    d.on_log(2.5, telemetry(z=0.5, vbat=3.0))
    d.on_command(2.5, cmd("hold"))
    d.tick(2.5)
    assert d.flight == "landing" and "battery" in d.reason
    d.tick(d._phase_end)
    d.on_command(d._phase_end, cmd("takeoff", seq=9))
    assert d.flight == "landed" and "refused" in d.reason
    assert cf.high_level_commander.takeoff.call_count == 1


def test_takeoff_refused_away_from_start():
    d, cf = drone(start=(1.0, 1.0)), mock_cf()
    d.attach(cf, 0.0)
    d.on_log(0.0, telemetry(0.0, 0.0, vbat=4.0))
    d.on_command(0.0, cmd("takeoff"))
    assert d.flight == "idle" and "from its start" in d.reason
    cf.high_level_commander.takeoff.assert_not_called()


def test_estop_cuts_motors_and_ignores_commands():
    d, cf = flying_drone()
    d.estop(2.0, "operator")
    cf.supervisor.send_emergency_stop.assert_called()
    cf.commander.send_stop_setpoint.assert_called()
    n = cf.commander.send_position_setpoint.call_count
    d.on_command(2.1, cmd("fly", (0.5, 0.0), 0.1, seq=4))
    d.on_command(2.1, cmd("takeoff", seq=5))
    d.tick(2.2)
    assert d.flight == "estop" and d.cmd_done == 4  # answered, not flown
    assert cf.commander.send_position_setpoint.call_count == n
    cf.high_level_commander.takeoff.assert_called_once()  # only the first take-off


def test_radio_send_errors_mark_the_drone_lost():
    d, cf = flying_drone()
    cf.commander.send_position_setpoint.side_effect = OSError("USB error: pipe")
    t = 1.0
    for _ in range(Timing().max_send_errors + 1):
        t += 0.06
        d.on_command(t, cmd("hold"))
        d.tick(t)
    assert d.flight == "lost" and "USB error" in d.reason and d.cf is None


# ---------------------------------------------------------------------- gateway + mocks
def test_gateway_keeps_flying_the_others_when_one_link_drops():
    mocks: dict[str, MagicMock] = {}

    def factory():
        cf = mock_cf(lambda c, uri: (mocks.__setitem__(uri, c), c.fully_connected.call(uri)))
        return cf

    factory.needs_drivers = False
    uris = ["radio://0/80/2M/E7E7E7E701", "radio://0/80/2M/E7E7E7E702"]
    cfg = GatewayConfig("mock", loopback_settings(free_tcp_port()), 0,
                        [DroneSpec(i, u, 0.5, (0.0, 0.0)) for i, u in enumerate(uris)], FENCE,
                        timing=Timing(takeoff_s=0.2), land_after_s=30.0, hover_after_s=30.0)
    gw = Gateway(cfg, factory)
    t = threading.Thread(target=gw.run, daemon=True)
    t.start()
    try:
        assert wait_until(lambda: all(d.cf is not None for d in gw.drones.values()), 5)
        for i in (0, 1):
            gw.events.put(("log", i, time.monotonic(), telemetry(vbat=4.0)))
            gw.events.put(("cmd", hm.cmd_key("mock", i), hm.encode(
                hm.DroneCommand(i, "takeoff", src=f"robot/{i}", seq=1))))
        time.sleep(0.25)
        for i in (0, 1):
            gw.events.put(("log", i, time.monotonic(), telemetry(z=0.5, vbat=4.0)))
        assert wait_until(lambda: all(d.flight == "flying" for d in gw.drones.values()), 2)
        gw.events.put(("lost", 0, "Too many packets lost"))
        assert wait_until(lambda: gw.drones[0].flight == "lost", 1)
        n = mocks[uris[1]].commander.send_position_setpoint.call_count
        time.sleep(0.3)
        assert mocks[uris[1]].commander.send_position_setpoint.call_count >= n + 4
        assert gw.drones[1].flight == "flying"
    finally:
        gw.stop()
        t.join(10)
    assert not t.is_alive()
    mocks[uris[1]].high_level_commander.land.assert_called()  # landed before leaving
