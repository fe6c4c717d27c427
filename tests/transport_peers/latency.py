"""One-way latency of a Measurement between two processes over loopback zenoh.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python tests/transport_peers/latency.py [--count 1000] [--period 0.01] [--batch] [--router]

A child process (peer.py --mode stream) publishes Measurements stamped with wall-clock
time in `t`; this process receives them through Bus (decode + validation included) and
reports recv_time − t. Both clocks are the same host clock, so no offset correction.
`--router`: both are clients of a router session held by this process, as in `rtt run`'s
star (`transport.config.star_settings`), instead of two peers.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import subprocess
import sys
import time
import uuid
from pathlib import Path

import zenoh

from transport import Bus, keys
from transport.config import (free_tcp_ports, loopback_settings, settings_as_dict,
                              star_settings)

PEER = Path(__file__).with_name("peer.py")


def receive(a, run: str, mine, theirs) -> list[float]:
    """Latencies (s) of the Measurements the peer streams to this process's Bus."""
    lat = []
    with Bus(mine, run, "robot/0") as bus:
        bus.subscribe(keys.robot_meas(run, 1))
        cmd = [sys.executable, str(PEER), "--run", run, "--robot", "1", "--mode", "stream",
               "--count", str(a.count), "--period", str(a.period),
               "--settings", json.dumps(settings_as_dict(theirs))]
        if a.batch:
            cmd.append("--batch")
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE)
        try:
            deadline = time.monotonic() + 30 + a.count * a.period
            while len(lat) < a.count and time.monotonic() < deadline:
                msg = bus.recv(timeout=1.0)
                if msg is not None:
                    lat.append(time.time() - msg.t)
        finally:
            proc.kill()
            proc.wait()
    return lat


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=1000)
    ap.add_argument("--period", type=float, default=0.01)
    ap.add_argument("--batch", action="store_true")
    ap.add_argument("--router", action="store_true")
    a = ap.parse_args()
    run = f"lat{uuid.uuid4().hex[:8]}"
    port, peer_port = free_tcp_ports(2)
    if a.router:
        router, (mine, theirs) = star_settings(port, 2)
    else:
        router = None
        mine, theirs = loopback_settings(port, []), loopback_settings(peer_port, [port])
    with contextlib.ExitStack() as stack:
        if router is not None:  # held here, as the launcher holds a team's router
            stack.enter_context(zenoh.open(router.to_zenoh_config()))
        lat = receive(a, run, mine, theirs)
    if not lat:
        print("nothing received")
        return 1
    lat_ms = sorted(x * 1e3 for x in lat)
    p95 = lat_ms[int(0.95 * (len(lat_ms) - 1))]
    print(json.dumps({"received": len(lat_ms), "sent": a.count, "express": not a.batch,
                      "router": a.router, "median_ms": round(statistics.median(lat_ms), 3),
                      "p95_ms": round(p95, 3), "max_ms": round(lat_ms[-1], 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
