"""Flight on motion capture at swarm size: 10 simulated Crazyflies on one gateway.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/mocap_bench.py \
        [--drones 10] [--seconds 20] [--repeats 3] [--mocap-rate 100]

Each repeat starts `rtt cfsim` (the drones and their motion-capture stream at
--mocap-rate) and `rtt gateway` (real cflib over UDP, `--mocap` on that stream) as their
own processes, then flies every drone from this process through the `crazyflie` backend
(a robot's: a 0.1 s velocity command each step, waiting for the gateway to confirm it, all
drones in parallel) for --seconds of streamed flight, and lands them. Measured on the
simulated drones' side (kernel arrival stamps):

  setpoint rate / max gap / p99 gap   the low-level setpoint stream while flying
  extpos rate / max gap               external positions received
  extpos latency                      mocap frame sent → its extpos at the drone (ms)

Printed per repeat as the median and p95 over the drones, then the median of the repeats.
`--mocap-rate 0` flies without motion capture (the drones' own estimate), for the setpoint
stream's figures without it.
Figures are measured, never asserted; tests assert behaviour.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hardware.crazyflie_backend import CrazyflieBackend  # noqa: E402
from hardware.crazyflie_sim import free_udp_ports  # noqa: E402
from hardware.launch import mocap_yaml  # noqa: E402
from tracking.scenario import load_scenario  # noqa: E402
from transport.config import free_tcp_port, loopback_settings  # noqa: E402

ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")


def rtt(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "rtt.cli", *args], env=ENV, **kw)


def one_flight(n: int, seconds: float, rate: float, work: Path) -> dict:
    scen = work / "swarm.yaml"
    scen.write_text(subprocess.run([sys.executable, "-m", "rtt.cli", "scenarios", "make",
                                    "--robots", str(n), "--targets", str(n)], env=ENV,
                                   capture_output=True, text=True, check=True).stdout)
    sc = load_scenario(str(scen))
    *ports, mport = free_udp_ports(n + 1)
    (work / "mocap.yaml").write_text(mocap_yaml(n, f"127.0.0.1:{mport}"))
    zport = free_tcp_port()
    run = f"bench{os.getpid()}"
    logs = open(work / "procs.log", "w")
    mocap_sim = ["--mocap-to", f"127.0.0.1:{mport}", "--mocap-rate", str(rate)] if rate else []
    mocap_gw = ["--mocap", str(work / "mocap.yaml")] if rate else []
    sim = rtt("cfsim", "--scenario", str(scen), "--ports", *map(str, ports), "--stats",
              str(work / "stats.json"), *mocap_sim, stdout=subprocess.PIPE, stderr=logs,
              text=True)
    sim.stdout.readline()  # "cfsim: udp://…": bound
    gw = rtt("gateway", "--radio", "0", "--uris", *[f"udp://127.0.0.1:{p}" for p in ports],
             "--scenario", str(scen), "--run", run, "--alt-step", "0.1", "--takeoff-s", "1",
             "--toc-cache", str(work / "toc"), *mocap_gw,
             "--report", str(work / "report.json"), "--listen", f"tcp/127.0.0.1:{zport}",
             stdout=logs, stderr=logs)
    robots = []
    try:
        settings = loopback_settings(None, [zport])
        for i in range(n):  # each backend asks for its take-off at once and waits for it
            robots.append(CrazyflieBackend(sc, i, 0, settings, run, start_timeout=60,
                                           take_off=False))
        for r in robots:
            r._take_off(60)
        rng = np.random.default_rng(0)
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            for r in robots:
                r.apply(rng.uniform(-0.2, 0.2, 2))
            for r in robots:
                r.pose()
    finally:
        for r in robots:
            r.close(land=False)
        gw.send_signal(signal.SIGTERM)  # a stopping gateway lands every drone, then leaves
        gw.wait(30)
        sim.send_signal(signal.SIGTERM)
        sim.wait(30)
        logs.close()
    stats = json.loads((work / "stats.json").read_text())
    report = json.loads((work / "report.json").read_text())
    return {"stats": stats, "report": report}


def pct(xs, q):
    return float(np.percentile(xs, q)) if xs else float("nan")


def summarise(res: dict) -> dict:
    s = list(res["stats"].values())
    m = [d["mocap"] for d in s if "mocap" in d]
    rows = {
        "setpoint_rate_hz": [d["rate_hz"] for d in s],
        "setpoint_max_gap_ms": [d["max_gap_s"] * 1e3 for d in s],
        "setpoint_p99_gap_ms": [d["p99_gap_s"] * 1e3 for d in s],
    }
    if m:
        rows["extpos_rate_hz"] = [d["rate_hz"] for d in m]
        rows["extpos_max_gap_ms"] = [d["max_gap_s"] * 1e3 for d in m]
        rows["extpos_latency_median_ms"] = [d["latency_ms_median"] for d in m]
        rows["extpos_latency_p95_ms"] = [d["latency_ms_p95"] for d in m]
    out = {k: {"median": float(np.median(v)), "p95": pct(v, 95), "worst": float(
        max(v) if "rate" not in k else min(v))} for k, v in rows.items()}
    drops = [x for d in res["report"]["drones"].values() for x in d["mocap_dropouts"]]
    out["dropouts"] = len(drops)
    out["dropout_actions"] = sorted({x["action"] for x in drops})
    out["dropout_max_s"] = max([x["duration_s"] or 0.0 for x in drops], default=0.0)
    out["frames"] = {"sent": m[0]["frames_sent"], "read": res["report"]["mocap"]["frames"],
                     "skipped": res["report"]["mocap"]["skipped"]} if m else {}
    out["landed"] = sum(d["flight"] == "landed" for d in res["report"]["drones"].values())
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--drones", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--mocap-rate", type=float, default=100.0)
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()}", flush=True)
    runs = []
    for k in range(args.repeats):
        with tempfile.TemporaryDirectory() as d:
            s = summarise(one_flight(args.drones, args.seconds, args.mocap_rate, Path(d)))
        runs.append(s)
        print(f"repeat {k + 1}: " + ", ".join(
            f"{key} {v['median']:.2f} (p95 {v['p95']:.2f})" for key, v in s.items()
            if isinstance(v, dict) and "median" in v) + f"; mocap frames {s['frames']}, "
            f"gateway dropouts {s['dropouts']} (longest {s['dropout_max_s']:.2f} s, "
            f"{s['dropout_actions']}), landed {s['landed']}",
            flush=True)
    mocap = f"mocap {args.mocap_rate:.0f} Hz" if args.mocap_rate else "no mocap"
    print(f"\n{args.drones} drones, one gateway, {mocap}, "
          f"{args.seconds:.0f} s of flight, {args.repeats} repeats (median of repeats; "
          "per repeat the median / p95 / worst over the drones):")
    for key in runs[0]:
        if isinstance(runs[0][key], dict) and "median" in runs[0][key]:
            med = [r[key]["median"] for r in runs]
            p95 = [r[key]["p95"] for r in runs]
            worst = [r[key]["worst"] for r in runs]
            print(f"  {key:26s} median {np.median(med):8.2f}   p95 {np.median(p95):8.2f}   "
                  f"worst {np.median(worst):8.2f}")
    print(f"load average after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
