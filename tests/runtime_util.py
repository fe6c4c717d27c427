"""Running `rtt run` as a real command from tests."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

from transport.config import free_tcp_ports

ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1")


def rtt(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rtt.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=ENV)


def rtt_run(scenario: str, out: Path, *args: str, timeout: float = 600) -> dict:
    proc = rtt("run", scenario, "--out", str(out), "--quiet", *args, timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr + logs(out)
    return json.loads((out / "metrics.json").read_text())


def logs(out: Path) -> str:
    d = Path(out) / "logs"
    if not d.is_dir():
        return ""
    return "".join(f"\n--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(d.glob("*.log")))


def free_port_pair() -> int:
    """A port p such that p and p + 1 are both free just now (a team-file host listens on
    consecutive ports)."""
    while True:
        (p,) = free_tcp_ports(1)
        try:
            with socket.socket() as s:
                s.bind(("127.0.0.1", p + 1))
            return p
        except OSError:
            continue


def two_host_ports() -> tuple[int, int]:
    """Free ports for deploy/team-local.yaml's two hosts: laptop-a listens on a and a + 1
    (world, robot 0), laptop-b on b."""
    a, b = free_port_pair(), free_tcp_ports(1)[0]
    while b in (a, a + 1):
        b = free_tcp_ports(1)[0]
    return a, b
