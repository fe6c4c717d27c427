"""`rtt run --backend crazyflie-sim`: the flight processes beside the world and the robots.

Simulated Crazyflies on free UDP ports (`rtt cfsim`) and one gateway dialling them through
real cflib (`rtt gateway`), so the robots → gateway → cflib → drone path is the flight's.
"""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

from .crazyflie_sim import free_udp_ports
from transport.config import SessionSettings, settings_to_args

SIM_TAKEOFF_S = 1.0  # a short take-off: CI time, not realism


def _wait_bound(ports: list[int], proc, timeout: float = 60.0) -> None:
    """Until another process holds every UDP port (our own bind then fails)."""
    deadline = time.monotonic() + timeout
    pending = list(ports)
    while pending and time.monotonic() < deadline and proc.poll() is None:
        still = []
        for p in pending:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", p))
                    still.append(p)  # free: the simulator has not bound it yet
                except OSError:
                    pass
        pending = still
        if pending:
            time.sleep(0.05)  # a bind has no event to await


def start_simulated_flight(spec, run: str, common: list[str], gateway_settings: SessionSettings,
                           logs_dir: Path, log_file, flight: list, spawn) -> dict:
    """Start the drones, then the gateway; `flight` gets [gateway, drones] (the stop order).
    Returns what pids.json records about them."""
    n = spec.n_robots
    *ports, mocap_port = free_udp_ports(n + 1)
    scenario = ["--scenario", spec.scenario_arg, "--log-level", spec.log_level]
    # A flight has a positioning system: the simulated drones' mocap stream, sent to the
    # gateway, which forwards each drone its own position as extpos (hardware.mocap).
    mocap = logs_dir / "mocap.yaml"
    mocap.write_text(mocap_yaml(n, f"127.0.0.1:{mocap_port}"))
    dropouts = [a for d in spec.mocap_dropouts for a in ("--mocap-dropout", d)]
    drones = spawn(["cfsim", *scenario, "--ports", *map(str, ports),
                    "--stats", str(logs_dir / "cfsim-stats.json"),
                    "--mocap-to", f"127.0.0.1:{mocap_port}", *dropouts],
                   log_file("cfsim"), spec.env)
    flight.append(drones)
    # A gateway that dials before the drones listen gets "connection refused" from cflib's
    # UDP link (a traceback in its log, then a retry): start it once they are bound.
    _wait_bound(ports, drones)
    gateway = spawn(["gateway", "--radio", "0", "--uris",
                     *[f"udp://127.0.0.1:{p}" for p in ports], *scenario, "--run", run,
                     "--takeoff-s", str(SIM_TAKEOFF_S), "--toc-cache", str(logs_dir / "cf-toc"),
                     "--mocap", str(mocap), "--report", str(logs_dir / "gateway-report.json"),
                     *settings_to_args(gateway_settings)], log_file("gateway"), spec.env)
    flight.insert(0, gateway)
    return {"gateway": gateway.pid,
            "gateway_endpoint": (gateway_settings.listen or gateway_settings.connect)[0],
            "cfsim": drones.pid, "drone_ports": ports}


def mocap_yaml(n: int, where: str) -> str:
    """The gateway's mocap config for n simulated drones streaming to `where`."""
    bodies = "".join(f"  {i}: cf{i}\n" for i in range(n))
    return f"type: cfsim\nhostname: \"{where}\"\ndrones:\n{bodies}"


def merge_flight_report(out: Path) -> None:
    """The gateway's report (each drone's flight history, mocap dropouts, extpos sent) into
    the run's metrics.json, under "hardware", so the run says what the drones went through."""
    report, metrics = out / "logs" / "gateway-report.json", out / "metrics.json"
    if not (report.exists() and metrics.exists()):
        return
    try:
        data = json.loads(metrics.read_text())
        data["hardware"] = json.loads(report.read_text())
        metrics.write_text(json.dumps(data))
    except (OSError, ValueError):
        pass  # a run whose files are broken says so elsewhere; the report stays in logs/


def _dropout_text(x: dict) -> str:
    how_long = "the rest of the run" if x["duration_s"] is None else f"{x['duration_s']:.2f} s"
    return f"mocap lost at {x['at_s']:.1f} s for {how_long} while {x['during']} -> {x['action']}"


def flight_line(hw: dict) -> str:
    """The run's end line about the drones: each one's mocap dropouts and how it ended."""
    parts = []
    for robot, d in sorted(hw.get("drones", {}).items(), key=lambda kv: int(kv[0])):
        drops = "; ".join(_dropout_text(x) for x in d.get("mocap_dropouts", []))
        end = d["flight"] + (f" ({d['reason']})" if d.get("reason") else "")
        parts.append(f"robot {robot}: {drops + ', ' if drops else ''}{end}, "
                     f"{d.get('extpos_sent', 0)} extpos")
    return "flight: " + " | ".join(parts)
