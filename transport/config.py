"""Zenoh session settings.

Local runs are a full mesh of peers on loopback: each process listens on one port and
connects to every other process's port. Peers do not forward for each other (zenoh 1.10: in
a chain A-B-C nothing A publishes reaches C), so every pair needs a direct link; with the
links given explicitly, neither multicast scouting (finding peers by UDP multicast) nor
gossip scouting (learning peers' locators from connected peers) adds anything, and both are
off. Gossip can be turned back on for meshes where not every endpoint is listed.
"""

from __future__ import annotations

import json
import random
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

DEFAULT_LEASE_MS = 500

# Zenoh config paths (zenoh 1.x).
LEASE_KEY = "transport/link/tx/lease"  # ms; a silent peer is declared gone after this
MULTICAST_KEY = "scouting/multicast/enabled"
GOSSIP_KEY = "scouting/gossip/enabled"
# Zenoh 1.10's default transport lets one link that dies without a TCP reset stall every
# other link of the process until it returns (measured: robots got no tick for a 3 s cut).
# The low-latency transport does not; it gives up Zenoh's priorities, which rtt never uses.
LOW_LATENCY = {"transport/unicast/lowlatency": True, "transport/unicast/qos/enabled": False}


@dataclass
class SessionSettings:
    mode: str = "peer"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    lease_ms: int = DEFAULT_LEASE_MS
    multicast_scouting: bool = False
    gossip_scouting: bool = False
    extra: dict[str, Any] = field(default_factory=lambda: dict(LOW_LATENCY))  # path → value
    base_file: str | None = None  # a zenoh config file the fields above override

    def to_json(self) -> dict[str, Any]:
        """The config paths this object sets, path → value (what `to_zenoh_config` inserts)."""
        if self.lease_ms is None or int(self.lease_ms) <= 0:
            raise ValueError(f"lease_ms must be a positive int, got {self.lease_ms!r}")
        out: dict[str, Any] = {
            "mode": self.mode,
            "listen/endpoints": list(self.listen),
            "connect/endpoints": list(self.connect),
            LEASE_KEY: int(self.lease_ms),
            MULTICAST_KEY: bool(self.multicast_scouting),
            GOSSIP_KEY: bool(self.gossip_scouting),
        }
        out.update(self.extra)
        return out

    def to_zenoh_config(self) -> zenoh.Config:
        cfg = zenoh.Config.from_file(self.base_file) if self.base_file else zenoh.Config()
        for path, value in self.to_json().items():
            cfg.insert_json5(path, json.dumps(value))
        return cfg


def loopback_settings(listen_port: int | None, connect_ports=(), lease_ms: int = DEFAULT_LEASE_MS,
                      **kwargs) -> SessionSettings:
    """A peer on 127.0.0.1: listens on `listen_port` (None: no listener) and dials the others."""
    listen = [f"tcp/127.0.0.1:{int(listen_port)}"] if listen_port is not None else []
    connect = [f"tcp/127.0.0.1:{int(p)}" for p in connect_ports]
    return SessionSettings(listen=listen, connect=connect, lease_ms=lease_ms, **kwargs)


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A port that was free just now (see `free_ports`)."""
    return free_ports(1, host)[0]


def _listen_range() -> tuple[int, int]:
    """Ports to pick listeners from: below the range the OS takes the source ports of
    outgoing connections from (ip_local_port_range). A port picked inside it could become
    some connection's source port before its process listens: on a busy machine (the test
    suite: hundreds of zenoh links) a team's world then dialled a stranger and never
    started. Below it, only another listener can take it."""
    try:
        lo = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        lo = 32768
    return (max(1024, lo - 12768), lo - 1) if lo > 4096 else (0, 0)


def free_ports(n: int, host: str = "127.0.0.1", kind: int = socket.SOCK_STREAM) -> list[int]:
    """n distinct ports of a socket kind that were free just now (held open together so
    they differ), from `_listen_range`. Another listener can still take one before its
    process listens; the window is short."""
    lo, hi = _listen_range()
    pick = random.SystemRandom()
    socks: list[socket.socket] = []
    try:
        while len(socks) < n:
            s = socket.socket(socket.AF_INET, kind)
            try:
                s.bind((host, pick.randint(lo, hi) if hi else 0))
            except OSError:  # taken: draw again
                s.close()
                continue
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_tcp_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    return free_ports(n, host, socket.SOCK_STREAM)


def mesh_settings(ports: list[int], lease_ms: int = DEFAULT_LEASE_MS, **kwargs) -> list[SessionSettings]:
    """Full mesh over loopback: process i listens on ports[i] and dials every later one.

    One dial per pair: when both ends dialed, zenoh refused the second link of each pair and
    logged an error for it every few seconds. The dialer re-dials if the other end
    restarts, and a restarted dialer dials again, so either restart heals the pair.
    """
    return [
        loopback_settings(p, [q for j, q in enumerate(ports) if j > i], lease_ms, **kwargs)
        for i, p in enumerate(ports)
    ]


def star_settings(router_port: int, clients: int, lease_ms: int = DEFAULT_LEASE_MS,
                  **kwargs) -> tuple[SessionSettings, list[SessionSettings]]:
    """One router on 127.0.0.1:`router_port` and `clients` client sessions dialling it.

    One host's team is a star, not a mesh: every link is kept alive by keep-alives every
    lease/4, and an idle full mesh of 17 peers cost each process 3.5 % of a core (0.6 of
    this 2-core machine's cores for the whole team, before a single message); 16 clients
    of one router cost 0.4 % each and the router 3.3 % (measured, zenoh 1.10). The router
    forwards in Zenoh's own threads, so the process that hosts it need not be idle.
    """
    router = SessionSettings(mode="router", listen=[f"tcp/127.0.0.1:{int(router_port)}"],
                             lease_ms=lease_ms, **kwargs)
    dial = [f"tcp/127.0.0.1:{int(router_port)}"]
    return router, [SessionSettings(mode="client", connect=list(dial), lease_ms=lease_ms,
                                    **kwargs) for _ in range(clients)]


def mesh_member(index: int, ports: list[int], lease_ms: int = DEFAULT_LEASE_MS, **kwargs) -> SessionSettings:
    return mesh_settings(ports, lease_ms, **kwargs)[index]


def settings_to_args(settings: SessionSettings) -> list[str]:
    """Serialise for a child process's command line (`--zenoh-json '...'`)."""
    return ["--zenoh-json", json.dumps(settings_as_dict(settings))]


def settings_as_dict(settings: SessionSettings) -> dict[str, Any]:
    return {
        "mode": settings.mode, "listen": settings.listen, "connect": settings.connect,
        "lease_ms": settings.lease_ms, "multicast_scouting": settings.multicast_scouting,
        "gossip_scouting": settings.gossip_scouting, "extra": settings.extra,
        "base_file": settings.base_file,
    }


def settings_from_dict(data: dict[str, Any]) -> SessionSettings:
    return SessionSettings(**data)


# A `lease` key anywhere in the file (JSON5 allows it quoted or bare).
_LEASE_RE = re.compile(r"""(?m)^[^/\n]*?(?:["']?)\blease\b(?:["']?)\s*:""")


def load_settings(path: str | Path, lease_ms: int = DEFAULT_LEASE_MS) -> SessionSettings:
    """Settings from a zenoh JSON5/JSON config file (`--zenoh CONFIG`).

    The file is authoritative for everything it sets; the lease is forced to `lease_ms` when
    the file does not set one (zenoh's own default, 10 s, is far too slow to notice a lost
    robot), and scouting keeps the file's choice or zenoh's default.
    """
    path = Path(path)
    text = path.read_text()
    cfg = zenoh.Config.from_file(str(path))  # zenoh's own parser: JSON5, errors included

    def get(key: str):
        try:
            return json.loads(cfg.get_json(key))
        except Exception:
            return None

    mode = get("mode") or "peer"
    listen = get("listen/endpoints")
    if isinstance(listen, dict):  # per-mode form {"router": [...], "peer": [...]}
        listen = listen.get(mode, [])
    connect = get("connect/endpoints")
    if isinstance(connect, dict):
        connect = connect.get(mode, [])
    lease = get(LEASE_KEY) if _LEASE_RE.search(text) else None
    multicast = get(MULTICAST_KEY)
    gossip = get(GOSSIP_KEY)
    return SessionSettings(
        mode=mode,
        listen=list(listen or []),
        connect=list(connect or []),
        lease_ms=int(lease) if lease is not None else lease_ms,
        multicast_scouting=True if multicast is None else bool(multicast),
        gossip_scouting=True if gossip is None else bool(gossip),
        base_file=str(path),
    )


__all__ = [
    "DEFAULT_LEASE_MS", "LEASE_KEY", "MULTICAST_KEY", "GOSSIP_KEY", "SessionSettings",
    "loopback_settings", "free_tcp_port", "free_tcp_ports", "mesh_settings", "mesh_member",
    "star_settings",
    "load_settings", "settings_to_args", "settings_as_dict", "settings_from_dict",
]
