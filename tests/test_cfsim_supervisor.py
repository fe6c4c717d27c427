"""The simulated Crazyflie's supervisor and link rules, driven through cflib's own UDP link
driver with the packets cflib's commander and supervisor send (hardware.crazyflie_sim)."""

from __future__ import annotations

import struct

import numpy as np

from cfsim_util import link, position, send  # noqa: F401 (link: a fixture)
from hardware.testing import wait_until


def test_watchdog_cut_locks_the_drone_until_reboot(link):  # noqa: F811
    d, lk = link
    position(lk, 0, 0, 0.5)
    assert wait_until(lambda: d.p[2] > 0.4, 3)
    assert wait_until(lambda: d.first_event("watchdog_cut") is not None, 3)
    assert d.locked and not d.motors
    position(lk, 0, 0, 0.5)  # the firmware stays locked: no more flying on the next setpoint
    send(lk, 9, 0, bytes([0x0C]))
    assert wait_until(lambda: d.packets_in >= 3, 2)
    assert not d.motors and d.locked
    d.reboot()
    position(lk, 0, 0, 0.3)
    assert wait_until(lambda: d.motors, 2)


def test_emergency_stop_watchdog_not_renewed_locks(link):  # noqa: F811
    d, lk = link
    position(lk, 0, 0, 0.3)
    send(lk, 9, 1, bytes([0x04]))  # supervisor: arm the emergency-stop watchdog
    for _ in range(3):  # renewed with the setpoints: keeps flying
        assert wait_until(lambda: d.p[2] > 0.25, 2)
        position(lk, 0, 0, 0.3)
        send(lk, 9, 1, bytes([0x04]))
    assert not d.locked
    position(lk, 0, 0, 0.3)  # setpoints alone do not renew it: stopped 1 s after the last
    t = d.events[-1][0]
    assert wait_until(lambda: d.first_event("estop", t) is not None, 2)
    assert d.locked and not d.motors


def test_malformed_packets_are_dropped_and_counted(link):  # noqa: F811
    d, lk = link
    send(lk, 7, 0, bytes([7, 1, 2]))  # a position setpoint cut short
    send(lk, 8, 0, bytes([12]))  # a go_to without its body
    send(lk, 2, 1, b"")  # a parameter read without an id
    assert wait_until(lambda: d.dropped == 3, 2)
    send(lk, 15, 0, b"ping")  # and the drone still answers
    pk = lk.receive_packet(2)
    while pk is not None and (pk.port, pk.channel) != (15, 0):
        pk = lk.receive_packet(2)
    assert pk is not None and bytes(pk.data) == b"ping"


def test_non_finite_setpoints_are_dropped_not_flown(link):  # noqa: F811
    d, lk = link
    position(lk, 0, 0, 0.3)
    assert wait_until(lambda: d.p[2] > 0.25, 2)
    position(lk, float("nan"), 0, 0.3)
    send(lk, 7, 1, struct.pack("<BI", 0, 0))  # notify setpoint stop: the high level flies
    send(lk, 8, 0, struct.pack("<BBBBfffff", 12, 0, 0, 0, 1.0, float("inf"), 1.0, 0.0, 2.0))
    assert wait_until(lambda: d.dropped == 2, 2)
    send(lk, 8, 0, struct.pack("<BBBBfffff", 12, 0, 0, 0, 0.1, 0.0, 0.3, 0.0, 0.5))
    assert wait_until(lambda: abs(d.p[0] - 0.1) < 0.01, 3)
    assert np.isfinite(d.p).all()
