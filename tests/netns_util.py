"""Network namespaces as hosts: a small lab of machines joined by switched networks.

Every host is a namespace; every network is a Linux bridge living in one more namespace
(the "switch"), so nothing is added to the root namespace. A host joins a network through a
veth pair: the host end is named after the network (`radio`, `ground`), the switch end after
the host. Addresses come from 198.18.0.0/15 (RFC 2544 benchmarking space), never a real one.

Names carry a per-run tag (`rttd<hex>-...`), so a run that crashed earlier cannot collide
with this one; `clean_stale()` removes whatever an earlier run left behind.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import subprocess
from dataclasses import dataclass, field

PREFIX = "rttd"
BENCH_NET = "198.18."  # every address a lab hands out must start with this


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {proc.stderr.strip()}")
    return proc


def unavailable() -> str | None:
    """Why namespaces cannot be made here, or None when they can."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2 is not installed)"
    if os.geteuid() != 0:
        return "network namespaces need root (CAP_NET_ADMIN)"
    probe = f"{PREFIX}probe{secrets.token_hex(3)}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


def clean_stale() -> list[str]:
    """Delete every namespace with this module's prefix (left by a crashed run)."""
    out = _ip("netns", "list", check=False).stdout.split("\n")
    names = [line.split()[0] for line in out if line.startswith(PREFIX)]
    for name in names:
        # Processes of that run may still hold it (a killed pytest runs no finally).
        for pid in _ip("netns", "pids", name, check=False).stdout.split():
            try:
                os.kill(int(pid), signal.SIGKILL)
            except (ProcessLookupError, ValueError):
                pass
        _ip("netns", "del", name, check=False)
    return names


@dataclass
class Lab:
    tag: str = field(default_factory=lambda: secrets.token_hex(3))
    hosts: dict[str, dict[str, str]] = field(default_factory=dict)  # host → {net: address}
    nets: dict[str, int] = field(default_factory=dict)  # net → prefix length
    _made: list[str] = field(default_factory=list)

    @property
    def switch(self) -> str:
        return f"{PREFIX}{self.tag}-sw"

    def ns(self, host: str) -> str:
        return f"{PREFIX}{self.tag}-{host}"

    def _netns(self, name: str) -> None:
        _ip("netns", "add", name)
        self._made.append(name)
        _ip("-n", name, "link", "set", "lo", "up")

    def add_network(self, net: str, prefix_len: int = 24) -> None:
        if not self._made:
            self._netns(self.switch)
        _ip("-n", self.switch, "link", "add", f"br-{net}", "type", "bridge")
        _ip("-n", self.switch, "link", "set", f"br-{net}", "up")
        self.nets[net] = prefix_len

    def add_host(self, host: str, addresses: dict[str, str]) -> str:
        """A namespace with one interface per network, named after the network."""
        ns = self.ns(host)
        self._netns(ns)
        for i, (net, addr) in enumerate(addresses.items()):
            if not addr.startswith(BENCH_NET):
                raise ValueError(f"{addr}: lab addresses must be in 198.18.0.0/15")
            port = f"{host[:8]}-{i}"  # switch side; IFNAMSIZ is 16
            _ip("-n", self.switch, "link", "add", port, "type", "veth", "peer", "name", net,
                "netns", ns)
            _ip("-n", self.switch, "link", "set", port, "master", f"br-{net}", "up")
            _ip("-n", ns, "addr", "add", f"{addr}/{self.nets[net]}", "dev", net)
            _ip("-n", ns, "link", "set", net, "up")
        self.hosts[host] = dict(addresses)
        return ns

    def set_link(self, host: str, net: str, up: bool) -> None:
        _ip("-n", self.ns(host), "link", "set", net, "up" if up else "down")

    def cmd(self, host: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns(host), *argv]

    def kill_inside(self) -> list[int]:
        """SIGKILL whatever still runs in this lab's namespaces (the test's own children:
        a namespace is not freed while a process holds it)."""
        pids = []
        for name in self._made:
            out = _ip("netns", "pids", name, check=False).stdout.split()
            pids += [int(p) for p in out if p.isdigit()]
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        return pids

    def close(self) -> None:
        self.kill_inside()
        # Deleting a namespace deletes its veth ends, and with them their peers.
        for name in reversed(self._made):
            _ip("netns", "del", name, check=False)
        self._made.clear()
