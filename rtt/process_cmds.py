"""`rtt agent` and `rtt world`: the processes of a run, started by `rtt run` or by hand."""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
from pathlib import Path

from rtt.flags import add_team_flags
from tracking.methods import Method

DEFAULT_RUN = "rtt"


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="shipped scenario name or YAML path")
    p.add_argument("--run", default=DEFAULT_RUN,
                   help="run id: every process of one run uses the same (default %(default)s)")
    z = p.add_mutually_exclusive_group()
    z.add_argument("--zenoh", metavar="CONFIG", help="Zenoh JSON5 config file")
    z.add_argument("--zenoh-json", metavar="JSON", help=argparse.SUPPRESS)
    add_team_flags(p, process=True)
    p.add_argument("--log-level", default="WARNING",
                   help="DEBUG, INFO, WARNING (default) or ERROR, to stderr")


def register(sub: argparse._SubParsersAction) -> None:
    a = sub.add_parser("agent", help="(one process of a team; rtt run and rtt launch start it) "
                       "one robot",
                       description="Run one robot: sense, talk to its group over Zenoh, plan.")
    _common(a)
    a.add_argument("--id", type=int, required=True, help="robot id in the scenario")
    a.add_argument("--backend", choices=["sim", "crazyflie"], default="sim",
                   help="sim: simulated physics; crazyflie: a drone flown by `rtt gateway`")
    a.set_defaults(func=agent_main)
    w = sub.add_parser("world", help="(one process of a team; rtt run and rtt launch start it) "
                       "the simulated world and referee",
                       description="Simulate targets, hidden danger zones and attacks; record "
                       "the metrics into OUT/metrics.json.")
    _common(w)
    w.add_argument("--out", required=True, help="directory for metrics.json")
    w.add_argument("--steps", type=int, default=None)
    w.add_argument("--targets-from-mocap", action="store_true",
                   help="hardware run: the targets' truth is the motion-capture feed the "
                   "gateway publishes (hw/targets), not the simulated targets")
    w.set_defaults(func=world_main)


def _setup(args, who: str):
    """`who`: "agent --id N" or "world", for the lines the process prints about itself."""
    from rtt.restart import restart_when_stuck
    from rtt.scenarios_cmd import load_or_exit
    from transport.config import load_settings, loopback_settings, settings_from_dict
    from transport.gate import parse_fault

    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    # SIGTERM from the launcher: unwind normally so the Zenoh session is closed.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    # Zenoh's threads take the GIL to enqueue each sample; with the default 5 ms switch
    # interval the control loop waited for it at every hop (measured: step median 9.8 →
    # 7.2 ms on `sensing`).
    sys.setswitchinterval(2e-4)
    restart_when_stuck(who)
    from tracking.scenario import with_options

    scenario = with_options(load_or_exit(args.scenario), args.filter, args.horizon)
    faults = []
    specs = list(scenario.faults) + list(args.fault)
    for spec in specs:
        try:
            faults.append(parse_fault(spec))
        except ValueError as exc:
            print(f"rtt: --fault: {exc}", file=sys.stderr)
            raise SystemExit(2)
    if args.zenoh_json:
        settings = settings_from_dict(json.loads(args.zenoh_json))
    elif args.zenoh:
        settings = load_settings(args.zenoh)
    else:
        settings = loopback_settings(None)
    seed = scenario.seed if args.seed is None else args.seed
    return scenario, settings, faults, seed


def _profiled(name: str, loop) -> int:
    """`loop()`, under cProfile when RTT_PROFILE_DIR is set: each process writes
    DIR/<name>.pstats (read with `python -m pstats`), to see where its time goes."""
    where = os.environ.get("RTT_PROFILE_DIR")
    if not where:
        return loop()
    import cProfile

    prof = cProfile.Profile()
    try:
        return prof.runcall(loop)
    finally:
        prof.dump_stats(str(Path(where) / f"{name}.pstats"))


def agent_main(args) -> int:
    from agents.agent import Agent, AgentConfig
    from transport.session import AlreadyRunning

    scenario, settings, faults, seed = _setup(args, f"agent --id {args.id}")
    if not 0 <= args.id < len(scenario.robots):
        print(f"rtt agent: --id: no robot {args.id} in {scenario.name}", file=sys.stderr)
        return 2
    if args.backend == "crazyflie":
        from hardware.crazyflie_backend import CrazyflieBackend, DroneUnavailable

        try:
            backend = CrazyflieBackend(scenario, args.id, seed, settings, args.run)
        except DroneUnavailable as exc:
            print(f"rtt agent: {exc}", file=sys.stderr)
            return 1
    else:
        from sim_backend.physics import SimRobot

        backend = SimRobot(scenario, args.id, seed)
    cfg = AgentConfig(scenario, args.id, args.run, settings, Method(args.method), seed,
                      args.clock, faults)
    try:
        return _profiled(f"robot{args.id}", Agent(cfg, backend).run)
    except AlreadyRunning as exc:
        print(f"rtt agent: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        backend.close()


def world_main(args) -> int:
    from sim_backend.world_process import WorldConfig, WorldProcess
    from transport.session import AlreadyRunning

    import viz

    scenario, settings, faults, seed = _setup(args, "world")
    recorder = viz.Recorder.from_env("world", zones=viz.zone_table(scenario), primary=True)
    truth = None
    if args.targets_from_mocap:
        from hardware.target_truth import MocapTruth

        truth = MocapTruth(settings, args.run, len(scenario.targets))
    cfg = WorldConfig(scenario, args.run, settings, Path(args.out), Method(args.method), seed,
                      args.clock, args.steps, faults, observer=recorder,
                      truth_source=truth.latest if truth else None)
    try:
        return _profiled("world", WorldProcess(cfg).run)
    except AlreadyRunning as exc:
        print(f"rtt world: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        if truth is not None:
            truth.close()
