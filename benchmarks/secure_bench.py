"""The secured team's step overhead: the same lockstep team, with and without TLS + ACL.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/secure_bench.py [--repeats 3] [--steps 300]

One team file on loopback (a router host, the world's host, one host per robot: four
`rtt launch` processes, as on four laptops), run alternately plain (`tcp/`) and secured
(`security:`, certificates made by the shipped deploy/make-certs.sh into a temporary
directory, mutual TLS and the per-identity ACL). Prints the world's step time (median and
p95 over every step of every run) and the ratio of the medians. Measured, not asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from transport.config import free_tcp_ports  # noqa: E402

ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1")
HOSTS = ("hub", "ground", "a", "b")


def team_file(d: Path, steps: int, certs: Path | None) -> Path:
    ports = free_tcp_ports(4)
    hosts = {"hub": {"address": "127.0.0.1", "port": ports[0], "router": True},
             "ground": {"address": "127.0.0.1", "port": ports[1], "world": True},
             "a": {"address": "127.0.0.1", "port": ports[2], "robots": [0]},
             "b": {"address": "127.0.0.1", "port": ports[3], "robots": [1]}}
    team = {"run": f"bench{ports[0]}", "scenario": "sensing", "clock": "sim", "seed": 0,
            "steps": steps, "topology": "router", "hosts": hosts,
            "security": ({"ca": str(certs / "ca.pem"), "certs": str(certs)} if certs
                         else "none")}
    path = d / "team.yaml"
    path.write_text(yaml.safe_dump(team, sort_keys=False))
    return path


def run_team(path: Path, out: Path) -> list[float]:
    procs = {h: subprocess.Popen([sys.executable, "-m", "rtt.cli", "launch", str(path), "--host",
                                  h, "--out", str(out / h)], env=ENV,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for h in HOSTS}
    try:
        for h, p in procs.items():
            text, _ = p.communicate(timeout=600)
            if p.returncode != 0:
                raise SystemExit(f"secure_bench: host {h} exited {p.returncode}:\n{text[-2000:]}")
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    m = json.loads((out / "ground" / "metrics.json").read_text())
    return m["step_ms"]["series"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args()
    steps = {"plain": [], "secured": []}
    medians = {"plain": [], "secured": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        certs = tmp / "certs"
        subprocess.run([str(ROOT / "deploy" / "make-certs.sh"), str(certs), "world=127.0.0.1",
                        "robot0=127.0.0.1", "robot1=127.0.0.1", "router=127.0.0.1"],
                       check=True, capture_output=True)
        for r in range(args.repeats):
            for kind in ("plain", "secured"):  # alternating: the VM's speed drifts
                d = tmp / f"{kind}{r}"
                d.mkdir()
                series = run_team(team_file(d, args.steps, certs if kind == "secured" else None),
                                  d / "out")
                steps[kind] += series
                medians[kind].append(statistics.median(series))
    print(f"lockstep sensing, {args.steps} steps, 4 hosts on loopback through a router, "
          f"{args.repeats} runs each, alternating; load {os.getloadavg()[0]:.2f}")
    for kind, xs in steps.items():
        print(f"  {kind:8s} step median {statistics.median(xs):.2f} ms, p95 "
              f"{np.percentile(xs, 95):.2f} ms (run medians "
              f"{', '.join(f'{x:.2f}' for x in medians[kind])})")
    ratio = statistics.median(steps["secured"]) / statistics.median(steps["plain"])
    print(f"  secured / plain (medians): {ratio:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
