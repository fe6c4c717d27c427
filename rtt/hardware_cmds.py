"""`rtt gateway`, `rtt estop` and `rtt cfsim`: flying Crazyflies (or simulated ones)."""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import re
import signal
import sys
import threading
from pathlib import Path

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_CACHE = str(Path.home() / ".cache" / "rtt" / "cf-toc")


def _zenoh_args(p: argparse.ArgumentParser) -> None:
    z = p.add_mutually_exclusive_group()
    z.add_argument("--zenoh", metavar="CONFIG", help="Zenoh JSON5 config file")
    z.add_argument("--zenoh-json", metavar="JSON", help=argparse.SUPPRESS)
    z.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"Zenoh endpoint to dial, e.g. {DEFAULT_ENDPOINT}; repeatable")
    p.add_argument("--run", default="rtt", help="run id (default %(default)s)")
    p.add_argument("--log-level", default="WARNING")


def _settings(args, listen: list[str]):
    from transport.config import SessionSettings, load_settings, settings_from_dict

    if args.zenoh_json:
        return settings_from_dict(json.loads(args.zenoh_json))
    if args.zenoh:
        return load_settings(args.zenoh)
    return SessionSettings(listen=listen, connect=list(args.connect or []))


def register(sub: argparse._SubParsersAction) -> None:
    g = sub.add_parser(
        "gateway", help="own one Crazyradio and fly its drones for the robot processes",
        description="Connect to every drone on one radio (with a deadline: a drone that does "
        "not answer is reported and the others fly), publish their pose and battery on "
        "Zenoh, and stream each robot's commands as position setpoints at its altitude, "
        "inside the geofence and the speed limit. No command from a robot for 0.5 s: hover; "
        "3 s: land. Low battery: land, and refuse take-off. `rtt estop`: motors off.")
    g.add_argument("--radio", type=int, required=True,
                   help="Crazyradio index N: every radio:// URI must be radio://N/…")
    g.add_argument("--uris", nargs="+", required=True,
                   help="one URI per drone, e.g. radio://0/80/2M/E7E7E7E701 or "
                   "udp://127.0.0.1:19850 (a simulated drone)")
    g.add_argument("--ids", type=int, nargs="+", default=None,
                   help="the robot id of each URI (default 0, 1, …)")
    g.add_argument("--scenario", default=None,
                   help="scenario name or path: geofence from its bounds, speed limit from "
                   "u_max, take-off positions from the robots' starts")
    g.add_argument("--fence", type=float, nargs=4, metavar=("X0", "X1", "Y0", "Y1"),
                   help="geofence box, m (instead of the scenario's bounds)")
    g.add_argument("--fence-margin", type=float, default=0.1,
                   help="setpoints kept this far inside the box, m (default %(default)s)")
    g.add_argument("--z-max", type=float, default=2.0, help="ceiling, m")
    g.add_argument("--altitudes", type=float, nargs="+", default=None,
                   help="flight altitude of each drone, m (default: --alt-base + i·--alt-step)")
    g.add_argument("--alt-base", type=float, default=0.5)
    g.add_argument("--alt-step", type=float, default=0.25,
                   help="altitude separation between consecutive robots, m")
    g.add_argument("--u-max", type=float, default=None,
                   help="velocity limit per component, m/s (default: the scenario's)")
    g.add_argument("--max-speed", type=float, default=1.5, help="speed cap (norm), m/s")
    g.add_argument("--rate", type=float, default=20.0, help="setpoint rate, Hz (≥ 10)")
    g.add_argument("--takeoff-s", type=float, default=2.0, help="take-off duration, s")
    g.add_argument("--hover-after", type=float, default=0.5)
    g.add_argument("--land-after", type=float, default=3.0)
    g.add_argument("--vbat-land", type=float, default=3.2, help="land below this, V")
    g.add_argument("--vbat-takeoff", type=float, default=3.7, help="refuse take-off below, V")
    g.add_argument("--start-tol", type=float, default=0.3,
                   help="refuse take-off farther than this from the robot's scenario start, m "
                   "(negative: no check)")
    g.add_argument("--connect-timeout", type=float, default=10.0,
                   help="per drone, s: give up on a drone after this")
    g.add_argument("--toc-cache", default=DEFAULT_CACHE, help="cflib TOC cache directory")
    g.add_argument("--mocap", metavar="YAML", default=None,
                   help="motion capture: type, hostname, drone and target bodies (see "
                   "hardware/mocap.py, deploy/mocap.yaml); each drone is sent its body's "
                   "position as extpos, the targets are published as hw/targets")
    g.add_argument("--report", metavar="JSON", default=None,
                   help="at exit, write each drone's flight history and mocap dropouts here")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"Zenoh endpoint to listen on (default {DEFAULT_ENDPOINT})")
    _zenoh_args(g)
    g.set_defaults(func=gateway_main)

    e = sub.add_parser("estop", help="stop every drone of every gateway now",
                       description="Publish the emergency stop: every gateway reached sends "
                       "its drones the supervisor's emergency stop (motors off; a drone stays "
                       "locked until power-cycled). Exit 1 if no gateway was listening.")
    e.add_argument("--reason", default="operator")
    _zenoh_args(e)
    e.set_defaults(func=estop_main)

    c = sub.add_parser("cfsim", help="(started by rtt run --backend crazyflie-sim) simulated "
                       "Crazyflies on UDP for the gateway",
                       description="Simulated Crazyflies speaking CRTP over UDP, one per robot "
                       "of SCENARIO, on the ground at the robots' starts; connect the gateway "
                       "to udp://127.0.0.1:PORT.")
    c.add_argument("--scenario", required=True)
    c.add_argument("--ports", type=int, nargs="+", required=True, help="one UDP port per robot")
    c.add_argument("--silent", type=int, action="append", default=[],
                   help="robot whose simulated link never answers (repeatable)")
    c.add_argument("--deck", action="append", default=[],
                   help="a deck the drones declare present, as its deck.* parameter "
                   "(e.g. bcFlow2; repeatable)")
    c.add_argument("--tau", type=float, default=0.03, help="position tracking time constant, s")
    c.add_argument("--vbat", type=float, default=4.1)
    c.add_argument("--drain", type=float, default=0.0, help="battery drain in flight, V/s")
    c.add_argument("--stats", default=None, help="write setpoint statistics here at exit")
    c.add_argument("--mocap-to", metavar="HOST:PORT", default=None,
                   help="stream the drones' true positions as a motion-capture system would "
                   "(bodies cf0, cf1, …) to this UDP address (the gateway's mocap type cfsim)")
    c.add_argument("--mocap-rate", type=float, default=100.0, help="frames per second")
    c.add_argument("--mocap-noise", type=float, default=0.0005, help="position noise σ, m")
    c.add_argument("--mocap-dropout", action="append", default=[], metavar="R:AFTER:DUR",
                   help="leave robot R's body out of the frames for DUR s, AFTER s into its "
                   "streamed flight (repeatable)")
    c.add_argument("--log-level", default="WARNING")
    c.set_defaults(func=cfsim_main)


def _log(level: str) -> None:
    logging.basicConfig(level=level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")


def gateway_main(args) -> int:
    from hardware.drone import Limits, Timing
    from hardware.gateway import DroneSpec, Gateway, GatewayConfig
    from hardware.safety import Geofence

    _log(args.log_level)
    scenario = None
    if args.scenario:
        from rtt.scenarios_cmd import load_or_exit

        scenario = load_or_exit(args.scenario)
    ids = args.ids if args.ids is not None else list(range(len(args.uris)))
    problems = []
    if len(ids) != len(args.uris) or len(set(ids)) != len(ids):
        problems.append("--ids: one distinct robot id per URI")
    for uri in args.uris:
        m = re.match(r"^radio://(\d+)/", uri)
        if m and int(m.group(1)) != args.radio:
            problems.append(f"{uri}: not on radio {args.radio} (one radio per gateway)")
    if args.fence is None and scenario is None:
        problems.append("give --scenario or --fence")
    if scenario is not None:
        missing = [i for i in ids if not 0 <= i < len(scenario.robots)]
        if missing:
            problems.append(f"--ids {missing}: not robots of {scenario.name}")
    alts = args.altitudes or [args.alt_base + args.alt_step * k for k in range(len(ids))]
    if len(alts) != len(ids) or any(not 0.2 <= z <= args.z_max for z in alts):
        problems.append(f"--altitudes: one per drone, within [0.2, {args.z_max}] m")
    if args.rate < 10:
        problems.append("--rate: at least 10 Hz (the firmware levels the drone at 0.5 s)")
    if problems:
        for p in problems:
            print(f"rtt gateway: {p}", file=sys.stderr)
        return 2
    if args.fence is not None:
        bounds = ((args.fence[0], args.fence[1]), (args.fence[2], args.fence[3]))
    else:
        bounds = scenario.bounds.as_tuple()
    try:
        fence = Geofence.from_bounds(bounds, args.fence_margin, args.z_max)
    except ValueError as exc:
        print(f"rtt gateway: {exc}", file=sys.stderr)
        return 2
    u_max = args.u_max if args.u_max is not None else (scenario.u_max if scenario else 0.5)
    starts = {i: tuple(scenario.robots[i].start) for i in ids} if scenario else {}
    drones = [DroneSpec(i, uri, z, starts.get(i)) for i, uri, z in zip(ids, args.uris, alts)]
    timing = Timing(rate_hz=args.rate, takeoff_s=args.takeoff_s,
                    start_tol=None if args.start_tol < 0 else args.start_tol)
    mocap = None
    if args.mocap:
        from hardware.mocap import MocapConfig, MocapConfigError

        try:
            mocap = MocapConfig.load(args.mocap)
            mocap.check_robots(ids)
        except (OSError, MocapConfigError) as exc:
            print(f"rtt gateway: {args.mocap}: {exc}", file=sys.stderr)
            return 2
    cfg = GatewayConfig(args.run, _settings(args, args.listen or [DEFAULT_ENDPOINT]),
                        args.radio, drones, fence, Limits(u_max, args.max_speed), timing,
                        args.hover_after, args.land_after, args.vbat_land, args.vbat_takeoff,
                        args.connect_timeout, args.toc_cache or None, mocap=mocap,
                        report=args.report)
    from hardware.link import raise_priority

    if not raise_priority():
        logging.getLogger("rtt.hw.gateway").warning(
            "could not raise the gateway's scheduling priority (needs CAP_SYS_NICE); a busy "
            "machine can delay setpoints")
    # One control thread against cflib's link threads, zenoh's and the mocap reader, all
    # taking the GIL: with the default 5 ms switch interval a woken control thread waits
    # that long behind any of them, at every setpoint (as rtt agent, process_cmds).
    sys.setswitchinterval(2e-4)
    gw = Gateway(cfg)
    # SIGTERM/SIGINT: land first, then leave (the loop does it; the handler only asks).
    signal.signal(signal.SIGTERM, lambda *_: gw.stop())
    signal.signal(signal.SIGINT, lambda *_: gw.stop())
    from hardware.mocap import MocapUnavailable
    from transport.session import AlreadyRunning

    try:
        return gw.run()
    except AlreadyRunning as exc:  # a second gateway on the same radio
        print(f"rtt gateway: {exc}", file=sys.stderr)
        return 2
    except MocapUnavailable as exc:  # before any drone was dialled: nothing flies
        print(f"rtt gateway: {exc}", file=sys.stderr)
        return 2


def estop_main(args) -> int:
    from hardware.estop import send_estop

    _log(args.log_level)
    settings = _settings(args, [])
    if not args.zenoh and not args.zenoh_json and not args.connect:
        settings.connect = [DEFAULT_ENDPOINT]
    heard = send_estop(settings, args.run, args.reason)
    if not heard:
        print("rtt estop: NO GATEWAY WAS LISTENING — the drones were not stopped by this "
              "command", file=sys.stderr)
        return 1
    print("rtt estop: sent")
    return 0


def cfsim_main(args) -> int:
    from hardware.crazyflie_sim import SimFleet
    from rtt.scenarios_cmd import load_or_exit

    _log(args.log_level)
    scenario = load_or_exit(args.scenario)
    starts = [r.start for r in scenario.robots]
    try:  # firmware runs on its own CPU: keep the simulated one from being starved
        os.setpriority(os.PRIO_PROCESS, 0, -10)
    except OSError:
        pass
    if len(args.ports) != len(starts):
        print(f"rtt cfsim: {len(starts)} robots but {len(args.ports)} ports", file=sys.stderr)
        return 2
    from hardware.sim_mocap import Dropout, SimMocapPublisher

    try:
        dropouts = [Dropout.parse(t) for t in args.mocap_dropout]
        host, _, port = (args.mocap_to or ":0").rpartition(":")
        target = (host or "127.0.0.1", int(port))
    except ValueError as exc:
        print(f"rtt cfsim: {exc}", file=sys.stderr)
        return 2
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    with contextlib.ExitStack() as stack:
        fleet = stack.enter_context(SimFleet(starts, args.ports, args.silent, tau=args.tau,
                                             vbat=args.vbat, drain_v_per_s=args.drain,
                                             decks=args.deck))
        mocap = None
        if args.mocap_to:
            mocap = stack.enter_context(SimMocapPublisher(
                fleet, target, args.mocap_rate, args.mocap_noise, dropouts))
        print("cfsim: " + " ".join(fleet.uris), flush=True)
        done.wait()
        stats = fleet.stats()
        if mocap is not None:
            for name, m in mocap.stats().items():
                stats[name]["mocap"] = m
    if args.stats:
        with open(args.stats, "w") as f:
            json.dump(stats, f, indent=1)
    return 0
