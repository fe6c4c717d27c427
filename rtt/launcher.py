"""`rtt run --transport zenoh`: the world and one OS process per robot, on loopback Zenoh.

The launcher holds one of the team's Zenoh sessions (the router, in a large team), starts
the children, carries out the world's kill, freeze and thaw orders (it owns the
processes), and makes sure no child outlives the run: children get SIGKILL if the launcher
itself dies (PR_SET_PDEATHSIG), SIGTERM at the end or on Ctrl-C, and SIGKILL if they are
still there 5 s later.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import rtt
from transport import keys
from transport.bus import Bus
from transport.config import (SessionSettings, free_tcp_port, free_tcp_ports,
                              mesh_settings, settings_to_args, star_settings)
from transport.gate import Fault
from transport.messages import FaultOrder, Tick

from .flags import option_argv
from .zygote import DIE_WITH_ENV, Zygote

EXIT_GRACE_S = 5.0


@dataclass
class LaunchSpec:
    scenario_arg: str  # as given on the command line (name or path), passed to children
    n_robots: int
    method: str
    seed: int
    out: Path
    clock: str = "sim"
    steps: int | None = None
    faults: list[Fault] = field(default_factory=list)
    fault_specs: list[str] = field(default_factory=list)
    log_level: str = "WARNING"
    # More Zenoh endpoints every process dials (an observer, a test's hostile peer).
    extra_connect: list[str] = field(default_factory=list)
    backend: str = "sim"  # sim | crazyflie-sim
    filter: str | None = None  # --filter for every process; None: the scenario's
    horizon: int | None = None  # --horizon for every process; None: the scenario's
    mocap_dropouts: list[str] = field(default_factory=list)  # crazyflie-sim: R:AFTER:DUR
    env: dict[str, str] = field(default_factory=dict)  # for every child (e.g. RTT_RERUN_*)


@dataclass
class Children:
    world: subprocess.Popen
    robots: dict[int, subprocess.Popen]
    # Flight processes (crazyflie-sim: gateway, then simulated drones), stopped after the
    # robots and in this order, so the gateway lands its drones while they still answer.
    flight: list[subprocess.Popen] = field(default_factory=list)

    def all(self) -> list[subprocess.Popen]:
        return [self.world, *self.robots.values()]


def _child_env(extra_env: dict[str, str] | None) -> dict[str, str]:
    env = {"OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1", **(extra_env or {})}
    # The world reports start-up time from here (`rtt run` sets it when it starts).
    env.setdefault("RTT_LAUNCHED_AT", os.environ.get("RTT_LAUNCHED_AT", repr(time.time())))
    return env


def _spawn(args: list[str], log, extra_env: dict[str, str] | None = None) -> subprocess.Popen:
    """A child as a new Python process (the flight processes; the team without a zygote).

    It arms its own death with this process (`rtt.cli` reads DIE_WITH_ENV) instead of a
    `preexec_fn`: Python code between fork and exec can deadlock the child when the parent
    has threads, and the launcher's Zenoh session has several by then."""
    env = dict(os.environ, **_child_env(extra_env), **{DIE_WITH_ENV: str(os.getpid())})
    return subprocess.Popen([sys.executable, "-m", "rtt.cli", *args], stdin=subprocess.DEVNULL,
                            stdout=log, stderr=subprocess.STDOUT, env=env)


def _start_zygote() -> Zygote | None:
    """The process the world and robots are forked from (rtt.zygote says why), or None
    (RTT_ZYGOTE=0, or it failed to start: every child is then a new Python process)."""
    if os.environ.get("RTT_ZYGOTE", "1") == "0":
        return None
    try:
        return Zygote(dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1"))
    except (OSError, RuntimeError, ValueError) as exc:
        print(f"rtt run: starting processes one by one ({exc})", file=sys.stderr)
        return None


def stop_all(procs: list[subprocess.Popen], grace: float = EXIT_GRACE_S) -> None:
    """SIGTERM whoever is still running, then SIGKILL after `grace` seconds."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGCONT)  # a frozen child cannot act on SIGTERM
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def wait_all(procs, grace: float = EXIT_GRACE_S) -> None:
    """Give processes that were told to stop `grace` seconds, together, to leave."""
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass


# Up to this many robots a lockstep team is a full mesh of peers; above it, a star.
MESH_MAX_ROBOTS = 4
# A mesh peer's session: `open` returns at once (zenoh's peer default waits 500 ms for
# peers that are still starting; the barrier waits for them instead: that was +0.5 s on
# every run), and a link lost to a freeze is dialled again within 250 ms (with zenoh's
# default back-off, 1–4 s, a thawed robot stayed `dead` 1 s longer than its freeze, and
# in 1 of 6 runs until the end).
MESH_EXTRA = {"scouting/delay": 0,
              "connect/retry": {"period_init_ms": 50, "period_max_ms": 250,
                                "period_increase_factor": 1.5}}


def team_sessions(n: int, extra_connect: list[str], clock: str
                  ) -> tuple[SessionSettings, list[SessionSettings]]:
    """The launcher's session and those of the world, the n robots and the gateway.

    A small lockstep team is a full mesh: every message goes straight to its receivers, one
    process and one socket hop less than through a router. That is a quarter of a
    lockstep step's transport (`benchmarks/runtime_bench.py --only lockstep`, 2 robots:
    3.40 against 4.03 ms a step, medians of 8 alternating runs). A mesh's links grow as
    the square of its size, and each idle link costs keep-alives (an idle mesh of 17
    peers: 3.5 % of a core each), so a larger team is a star: the launcher's session is
    its router and every other process a client (`star_settings`). Extra endpoints (an
    observer, a test's hostile peer) are dialled by the router, or in a mesh by every
    process, since peers do not forward for each other.

    Wall clock stays a star at every size: after a freeze, a mesh's links to the thawed
    robot come back only once both ends have let the old ones lapse (each refuses a new
    link while it holds one; zenoh logs "close message … in response to an OpenSyn"), up
    to a second after the thaw, and a wall-clock team does not wait for it: in one CI run
    of `test_healing` the thawed robot was still `dead` 1 s after its freeze. A client
    re-dials its router at once, and lockstep waits for a thawed robot anyway."""
    if n <= MESH_MAX_ROBOTS and clock == "sim":
        sessions = mesh_settings(free_tcp_ports(n + 3))
        for s in sessions:
            s.connect.extend(extra_connect)
            s.extra.update(MESH_EXTRA)
        return sessions[0], sessions[1:]
    router, clients = star_settings(free_tcp_port(), n + 2)
    router.connect.extend(extra_connect)
    return router, clients


def launch(spec: LaunchSpec, progress=None) -> int:
    spec.out.mkdir(parents=True, exist_ok=True)
    run = f"r{os.getpid()}-{secrets.token_hex(3)}"
    n = spec.n_robots
    flying = spec.backend == "crazyflie-sim"
    own_zenoh, clients = team_sessions(n, spec.extra_connect, spec.clock)
    world_zenoh, robot_zenoh, gateway_zenoh = clients[0], clients[1:n + 1], clients[n + 1]
    common = ["--scenario", spec.scenario_arg, "--run", run, "--method", spec.method,
              "--seed", str(spec.seed), "--clock", spec.clock, "--log-level", spec.log_level]
    for f in spec.fault_specs:
        common += ["--fault", f]
    common += option_argv(spec.filter, spec.horizon)
    logs_dir = spec.out / "logs"
    logs_dir.mkdir(exist_ok=True)
    opened = []

    def log_file(name: str):
        f = open(logs_dir / f"{name}.log", "w")
        opened.append(f)
        return f

    world_args = ["world", *common, "--out", str(spec.out), *settings_to_args(world_zenoh)]
    if spec.steps:
        world_args += ["--steps", str(spec.steps)]
    children: Children | None = None
    flight: list[subprocess.Popen] = []
    pids: dict = {"run": run}
    agent_args = ["--backend", "crazyflie"] if flying else []
    # Before the launcher's Zenoh session exists: the zygote must hold no threads.
    zygote = _start_zygote()

    def spawn_team(args: list[str], log, extra_env=None):
        if zygote is None:
            return _spawn(args, log, extra_env)
        return zygote.spawn(args, log.name, _child_env(extra_env))

    try:
        with Bus(own_zenoh, run, "launcher") as bus:
            bus.subscribe([keys.world_tick(run), keys.world_fault(run)])
            if flying:
                from hardware.launch import start_simulated_flight

                pids.update(start_simulated_flight(spec, run, common, gateway_zenoh, logs_dir,
                                                   log_file, flight, _spawn))
            world = spawn_team(world_args, log_file("world"), spec.env)
            robots = {i: spawn_team(["agent", *common, "--id", str(i), *agent_args,
                                     *settings_to_args(robot_zenoh[i])],
                                    log_file(f"robot{i}"), spec.env) for i in range(n)}
            children = Children(world, robots, flight)
            (spec.out / "pids.json").write_text(json.dumps(
                {**pids, "world": world.pid,
                 "robots": {str(i): p.pid for i, p in robots.items()}}))
            return _supervise(spec, bus, children, progress)
    except KeyboardInterrupt:
        return rtt.INTERRUPTED
    finally:
        if children is not None:
            stop_all(children.all())
        for p in flight:
            stop_all([p])
        if flying:
            from hardware.launch import merge_flight_report

            merge_flight_report(spec.out)
        if zygote is not None:
            zygote.close()
        for f in opened:
            f.close()


def _supervise(spec: LaunchSpec, bus: Bus, ch: Children, progress) -> int:
    """Until the world exits: progress, the world's fault orders, and early failure of any
    child. The world decides when a kill or freeze fires and whom it hits (FaultOrder);
    the launcher, which owns the processes, carries it out."""
    last_step = -1
    orders = Orders([f for f in spec.faults if f.kind in ("kill", "freeze")])
    while ch.world.poll() is None:
        msg = bus.recv(0.2)
        if isinstance(msg, FaultOrder) and orders.admit(msg):
            _carry_out(msg, ch)
        elif isinstance(msg, Tick) and msg.step > last_step:
            last_step = msg.step
            if progress:
                progress(msg.step, spec.steps)
        dead = [i for i, p in ch.robots.items() if p.poll() not in (None, 0, -signal.SIGKILL)]
        if dead and last_step < 0:
            print(f"rtt run: robot process {dead[0]} failed at start-up; see "
                  f"{spec.out / 'logs'}", file=sys.stderr)
            return 1
    code = ch.world.returncode
    # The world said stop; agents leave on their own, else stop_all ends them.
    wait_all(ch.robots.values())
    if code != 0:
        print(f"rtt run: the world process exited with {code}; see {spec.out / 'logs'}",
              file=sys.stderr)
        return 1
    return 0


@dataclass
class Orders:
    """The kill and freeze faults of this run's command line, each to be carried out once:
    an order on the bus that matches none (a forged one, say) is ignored, so nothing but
    what the user asked for can stop a robot."""

    todo: list[Fault]
    frozen: dict[int, Fault] = field(default_factory=dict)

    def admit(self, order: FaultOrder) -> bool:
        if order.action == "thaw":
            f = self.frozen.get(order.robot)
            if f is None or f.until is None or f.until > order.t + 1e-6:
                return False
            del self.frozen[order.robot]
            return True
        for f in self.todo:
            if (f.kind == order.action and f.at <= order.t + 1e-6
                    and (f.target == "leader" or f.robot == order.robot)):
                self.todo.remove(f)
                if f.kind == "freeze":
                    self.frozen[order.robot] = f
                return True
        return False


def _carry_out(order: FaultOrder, ch: Children) -> None:
    proc = ch.robots.get(order.robot)
    if proc is None or proc.poll() is not None:
        return
    if order.action == "kill":
        proc.kill()
    elif order.action == "freeze":  # the process stops mid-whatever, as a hung computer would
        proc.send_signal(signal.SIGSTOP)
    else:
        proc.send_signal(signal.SIGCONT)
