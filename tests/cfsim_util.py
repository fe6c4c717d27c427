"""A simulated Crazyflie and cflib's own UDP link driver to it, for tests that send the
packets cflib's commanders send (hardware.crazyflie_sim)."""

from __future__ import annotations

import struct

import pytest

from hardware.crazyflie_sim import SimFleet


@pytest.fixture
def link():
    """(simulated drone, cflib link driver to it)."""
    import cflib.crtp
    from hardware.link import init_drivers

    init_drivers()
    with SimFleet([(0.0, 0.0)]) as fleet:
        d = fleet.drones[0]
        lk = cflib.crtp.get_link_driver(d.uri)
        try:
            yield d, lk
        finally:
            lk.close()


def send(lk, port, channel, data: bytes) -> None:
    from cflib.crtp.crtpstack import CRTPPacket

    pk = CRTPPacket()
    pk.set_header(port, channel)
    pk.data = data
    lk.send_packet(pk)


def position(lk, x, y, z, yaw=0.0):
    send(lk, 7, 0, struct.pack("<Bffff", 7, x, y, z, yaw))
