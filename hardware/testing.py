"""A whole flight rig in one process, for tests and dry runs: simulated Crazyflies, a gateway
on its own thread flying them through real cflib, and Zenoh settings for clients."""

from __future__ import annotations

import contextlib
import secrets
import threading
import time
from dataclasses import dataclass, replace

from .crazyflie_sim import SimFleet, free_udp_ports
from .mocap import MocapConfig
from .sim_mocap import SimMocapPublisher, SimMocapSource
from transport.config import free_tcp_port, loopback_settings

from .drone import Limits, Timing
from .gateway import DroneSpec, Gateway, GatewayConfig
from .safety import Geofence


@dataclass
class Rig:
    fleet: SimFleet
    gateway: Gateway
    run: str
    port: int  # the gateway's Zenoh listener
    mocap: SimMocapPublisher | None = None

    def client_settings(self):
        return loopback_settings(None, [self.port])

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"


def wait_until(pred, timeout: float, poll: float = 0.01) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll)
    return bool(pred())


@contextlib.contextmanager
def flight_rig(starts, *, silent=(), bounds=((-2.0, 2.0), (-2.0, 2.0)), margin: float = 0.1,
               u_max: float = 1.0, timing: Timing | None = None, connect_timeout: float = 3.0,
               toc_cache: str | None = None, vbat: float = 4.1, sim_mocap: dict | None = None,
               mocap: MocapConfig | None = None, **cfg_kw):
    """`sim_mocap`: the drones' motion-capture stream (SimMocapPublisher's keywords, e.g.
    dropouts) with every drone's body in the gateway's config (`mocap` overrides it)."""
    timing = timing or Timing(takeoff_s=0.5, land_min_s=0.5, land_speed=1.0)
    run = f"hw{secrets.token_hex(3)}"
    port = free_tcp_port()
    # the stack closes the mocap source even when the gateway cannot be made
    with SimFleet(starts, silent=silent, vbat=vbat) as fleet, contextlib.ExitStack() as stack:
        drones = [DroneSpec(i, uri, 0.5 + 0.25 * i, tuple(s[:2]))
                  for i, (uri, s) in enumerate(zip(fleet.uris, starts))]
        pub = None
        if sim_mocap is not None:
            where = f"127.0.0.1:{free_udp_ports(1)[0]}"
            mocap = mocap or MocapConfig("cfsim", where, drones={
                i: d.name for i, d in enumerate(fleet.drones)})
            source = SimMocapSource(where)
            stack.callback(source.close)
            cfg_kw["mocap_source"] = source
            pub = SimMocapPublisher(fleet, ("127.0.0.1", int(where.rsplit(":", 1)[1])),
                                    **sim_mocap)
        cfg = GatewayConfig(run, loopback_settings(port), 0, drones,
                            Geofence.from_bounds(bounds, margin), Limits(u_max), timing,
                            connect_timeout_s=connect_timeout, toc_cache=toc_cache,
                            mocap=mocap, **cfg_kw)
        gw = Gateway(cfg)
        if pub is not None:
            stack.enter_context(pub)
        result = {}
        t = threading.Thread(target=lambda: result.setdefault("code", gw.run()),
                             name="gateway", daemon=True)
        t.start()
        try:
            yield Rig(fleet, gw, run, port, pub)
        finally:
            gw.stop()
            t.join(15.0)
            if t.is_alive():
                raise RuntimeError("the gateway thread did not stop")


def with_timing(**kw) -> Timing:
    return replace(Timing(takeoff_s=0.5, land_min_s=0.5, land_speed=1.0), **kw)
