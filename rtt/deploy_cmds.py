"""`rtt launch TEAM --host NAME` and `rtt router --zenoh CONFIG`: a run over many machines.

`rtt launch` starts the processes the team file puts on one host — the same children `rtt
run` starts (`python -m rtt.cli world|agent ...`), with the same guarantees: they die with
the launcher (PR_SET_PDEATHSIG), get SIGTERM when it ends and SIGKILL 5 s later. It writes
each process's Zenoh config (endpoints from the team file, TLS and ACL if the team is
secured) to OUT/zenoh/, logs to OUT/logs/, and the world's OUT/metrics.json on its host.
The world's host is done when the world exits; any other host when the world's Control
stop arrives (its launcher listens with a Zenoh client session of its own).
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import sys
import threading
import time
from pathlib import Path

from rtt import cpu_latency
from rtt.flags import add_cpu_latency_flag

PROBE_TIMEOUT_S = 5.0
WORLD_GONE_S = 10.0  # longer than a link outage a run should ride out


def _stop_on_signals() -> tuple[threading.Event, list[int]]:
    """SIGTERM and SIGINT set the event (and are recorded) instead of raising mid-cleanup."""
    stop, got = threading.Event(), []

    def on_signal(signum, _frame):
        got.append(signum)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    return stop, got


def register(sub: argparse._SubParsersAction) -> None:
    la = sub.add_parser(
        "launch", help="start one host's processes of a team run",
        description="Start the processes TEAM (a team YAML file, see deploy/team.yaml) puts on "
        "host NAME. Exit status 0 when the run finished, 1 if a process failed, 2 for a bad "
        "team file, an unknown host or an unreachable router.")
    la.add_argument("team", metavar="TEAM", help="team file (YAML)")
    la.add_argument("--host", required=True, metavar="NAME", help="this machine's name in TEAM")
    la.add_argument("--out", metavar="DIR", default=None,
                    help="output directory (default runs/RUN-HOST)")
    la.add_argument("--probe-timeout", type=float, default=PROBE_TIMEOUT_S, metavar="S",
                    help="how long to keep trying the router's endpoint before giving up "
                    "(default %(default)s s)")
    la.add_argument("--configs-only", action="store_true",
                    help="write OUT/zenoh/*.json5 and exit, starting nothing")
    la.add_argument("--log-level", default="WARNING")
    add_cpu_latency_flag(la)
    la.set_defaults(func=launch_main)

    ro = sub.add_parser(
        "router", help="a Zenoh router (no zenohd needed)",
        description="Run a Zenoh session in router mode from CONFIG until SIGTERM or SIGINT. "
        "It declares the liveliness token rtt/RUN/alive/router/NAME while it runs.")
    ro.add_argument("--zenoh", required=True, metavar="CONFIG", help="Zenoh JSON5 config file")
    ro.add_argument("--run", default="rtt", help="run id for the liveliness token")
    ro.add_argument("--name", default="0", help="router id for the liveliness token")
    ro.add_argument("--log-level", default="WARNING")
    ro.set_defaults(func=router_main)


def make_certs(team) -> str:
    """The deploy/make-certs.sh line that makes every certificate the team needs, each
    naming the addresses its process listens on."""
    words = ["deploy/make-certs.sh", _shown(team.security.certs)]
    for h in team.hosts.values():
        addrs = ",".join(a for a in (h.address, h.world_address) if a)
        words += [f"{p.name}={addrs}" for p in h.processes()]
        words += [f"gateway{k}={addrs}" for k in h.gateways]
    return " ".join(words)


def _shown(path: Path) -> str:
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _fail(msg: str, code: int = 2) -> int:
    print(f"rtt launch: {msg}", file=sys.stderr)
    return code


# ------------------------------------------------------------------------------ router
def router_main(args) -> int:
    from transport import keys
    from transport.session import init_zenoh_logging
    from transport.config import load_settings

    try:
        keys.check_run(args.run)
        keys.alive(args.run, "router", args.name)
    except ValueError as exc:
        print(f"rtt router: {exc}", file=sys.stderr)
        return 2
    try:
        settings = load_settings(args.zenoh)
    except Exception as exc:  # zenoh's own parse error, one line
        print(f"rtt router: {args.zenoh}: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    settings.mode = "router"
    stop, got = _stop_on_signals()
    init_zenoh_logging()
    import zenoh

    try:
        session = zenoh.open(settings.to_zenoh_config())
    except Exception as exc:
        print(f"rtt router: cannot open: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    try:
        token = session.liveliness().declare_token(keys.alive(args.run, "router", args.name))
        print(f"rtt router: {session.info.zid()} listening on "
              f"{', '.join(settings.listen) or '(nothing)'}", file=sys.stderr, flush=True)
        while not stop.wait(1.0):  # a timed wait so signals are handled promptly
            pass
        token.undeclare()
    finally:
        session.close()
    return 0


# ------------------------------------------------------------------------------ launch
def _deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def write_configs(team, host: str, out: Path) -> dict[str, Path]:
    """OUT/zenoh/<process>.json5 for each process of `host`, `monitor.json5` for its
    launcher, and `gateway<K>.json5` for each gateway it lists (`rtt gateway --zenoh`). A
    base config (team or host `zenoh:`) is read with zenoh's own parser and the generated
    values are laid over it."""
    import zenoh

    d = out / "zenoh"
    d.mkdir(parents=True, exist_ok=True)
    base_path = team.base_config(host)
    base = json.loads(str(zenoh.Config.from_file(str(base_path)))) if base_path else {}
    paths = {}
    items = [(p.name, team.zenoh_config(p)) for p in team.host(host).processes()]
    if not team.host(host).world:
        items.append(("monitor", team.zenoh_config(None, monitor_of=host)))
    items += [(f"gateway{k}", team.zenoh_config(None, gateway=k)) for k in team.host(host).gateways]
    for name, cfg in items:
        path = d / f"{name}.json5"
        # One key per line: `load_settings` looks for a `lease` key line by line.
        path.write_text(json.dumps(_deep_merge(base, cfg), indent=2) + "\n")
        paths[name] = path
    return paths


def _endpoint_addr(endpoint: str) -> tuple[str, int]:
    loc = endpoint.split("/", 1)[1].split("#", 1)[0].split("?", 1)[0]
    host, _, port = loc.rpartition(":")
    return host.strip("[]"), int(port)


def bindable(endpoint: str) -> str | None:
    """None if this machine can listen on `endpoint`, else why not: a host whose address is
    not one of this machine's used to start its processes, which died in zenoh tracebacks
    ("Cannot assign requested address") while `rtt launch` exited 1."""
    host, port = _endpoint_addr(endpoint)
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
    except OSError as exc:
        return exc.strerror or str(exc) or type(exc).__name__
    return None


def probe(endpoint: str, timeout: float) -> str | None:
    """None if a TCP connect to `endpoint` succeeds within `timeout` s (retrying, since the
    router may be starting too), else why not."""
    host, port = _endpoint_addr(endpoint)
    deadline = time.monotonic() + timeout
    why = "timed out"
    while True:
        left = deadline - time.monotonic()
        try:
            with socket.create_connection((host, port), timeout=max(0.1, min(left, 1.0))):
                return None
        except OSError as exc:
            why = exc.strerror or str(exc) or type(exc).__name__
        if time.monotonic() + 0.2 >= deadline:
            return why
        time.sleep(0.2)  # the router is not up yet: nothing to wait on but time


def launch_main(args) -> int:
    from rtt.team import TeamError, check_robots, load_team

    try:
        team = load_team(args.team)
        host = team.host(args.host)
    except TeamError as exc:
        return _fail(f"{args.team}: {exc}")
    from tracking.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(team.scenario)
        check_robots(team, [r.id for r in scenario.robots])
    except ScenarioError as exc:
        return _fail(f"{args.team}: scenario: {exc}")
    except TeamError as exc:
        return _fail(f"{args.team}: {exc}")
    if team.security is not None:
        names = [p.name for p in host.processes()] + [f"gateway{k}" for k in host.gateways]
        for f in [team.security.ca, *(x for n in names for x in team.security.cert(n))]:
            if not f.is_file():
                hint = (" (a team on several machines is secured unless its file says "
                        f"`security: none`; make the certificates with `{make_certs(team)}`)"
                        if team.security.by_default else "")
                return _fail(f"{args.team}: security: no file {f}{hint}")
    out = Path(args.out or f"runs/{team.run}-{host.name}")
    out.mkdir(parents=True, exist_ok=True)
    try:
        configs = write_configs(team, host.name, out)
    except Exception as exc:
        return _fail(f"{args.team}: zenoh config: {str(exc).splitlines()[0]}")
    if args.configs_only:
        for path in configs.values():
            print(path)
        return 0
    for k in host.gateways:  # started by hand: each needs its drones' URIs
        print(f"rtt launch: start gateway {k} with `rtt gateway --radio {k} --run {team.run} "
              f"--zenoh {configs[f'gateway{k}']} --uris ...`", file=sys.stderr)
    for p in host.processes():
        for ep in team.listen(p):
            why = bindable(ep)
            if why is not None:
                return _fail(f"host {host.name}: cannot listen on {ep} for {p.name}: {why} "
                             "(is this machine that host? deploy/team-local.yaml runs a team "
                             "on one machine)")
    if not host.router:
        for r in team.routers:
            ep = team.endpoint(r)
            why = probe(ep, args.probe_timeout)
            if why is not None:
                return _fail(f"router {r.host} at {ep} is unreachable: {why}")
    try:
        with cpu_latency.held(args.cpu_latency) as cpu:
            if cpu.startswith("unavailable") and team.clock == "wall":
                print(f"rtt launch: {host.name}'s CPUs are free to sleep deeply between steps "
                      f"({cpu}); see --cpu-latency", file=sys.stderr)
            return _run_host(team, host, out, configs, args.log_level)
    except cpu_latency.CpuLatencyError as exc:
        return _fail(f"--cpu-latency on: {exc}")


def _child_args(team, host, out: Path, configs: dict[str, Path], log_level: str):
    common = ["--scenario", team.scenario, "--run", team.run, "--method", team.method,
              "--clock", team.clock, "--log-level", log_level]
    if team.seed is not None:
        common += ["--seed", str(team.seed)]
    for f in team.faults:
        common += ["--fault", f]
    for p in host.processes():
        cfg = ["--zenoh", str(configs[p.name])]
        if p.role == "router":
            yield p, ["router", *cfg, "--run", team.run, "--name", host.name,
                      "--log-level", log_level]
        elif p.role == "world":
            steps = ["--steps", str(team.steps)] if team.steps else []
            yield p, ["world", *common, *cfg, "--out", str(out), *steps]
        else:
            yield p, ["agent", *common, *cfg, "--id", str(p.robot)]


def _run_host(team, host, out: Path, configs: dict[str, Path], log_level: str) -> int:
    from rtt.launcher import _spawn, stop_all

    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    opened, procs = [], {}
    stop, signalled = _stop_on_signals()
    monitor = None
    try:
        if not host.world:
            monitor = _Monitor(team, configs["monitor"], stop)
            monitor.open()
        for p, argv in _child_args(team, host, out, configs, log_level):
            f = open(logs / f"{p.name}.log", "w")
            opened.append(f)
            procs[p.name] = _spawn(argv, f)
        (out / "pids.json").write_text(json.dumps(
            {"run": team.run, "host": host.name, **{n: q.pid for n, q in procs.items()}}))
        return _supervise(team, host, procs, stop, signalled, monitor, out)
    finally:
        if monitor is not None:
            monitor.close()
        stop_all(list(procs.values()))
        for f in opened:
            f.close()


def _supervise(team, host, procs, stop, signalled, monitor, out: Path) -> int:
    workers = {n: q for n, q in procs.items() if n != "router"}
    failed = None
    while not stop.is_set():
        if host.world and procs["world"].poll() is not None:
            break
        if workers and all(q.poll() is not None for q in workers.values()) and not host.world:
            break  # every agent here saw the stop (or failed) on its own
        bad = [n for n, q in procs.items() if q.poll() not in (None, 0)]
        if bad:
            failed = bad[0]
            break
        stop.wait(0.1)  # children and signals both end this wait; a child's exit has no fd
    if signalled:
        return 128 + signalled[0]
    if monitor is not None and monitor.world_gone and not monitor.got_stop:
        print(f"rtt launch: the world left without a stop reaching {host.name}; stopping",
              file=sys.stderr)
    if failed is not None:
        print(f"rtt launch: {failed} exited with {procs[failed].returncode}; see "
              f"{out / 'logs'}", file=sys.stderr)
        return 1
    # The run is over: the agents here leave on the world's stop; stop_all ends the rest.
    from rtt.launcher import wait_all

    wait_all(workers.values())
    codes = {n: q.returncode for n, q in workers.items()}
    bad = {n: c for n, c in codes.items() if c not in (0, None)}
    if bad:
        n = next(iter(bad))
        print(f"rtt launch: {n} exited with {bad[n]}; see {out / 'logs'}", file=sys.stderr)
        return 1
    return 0


class _Monitor:
    """A Zenoh session of the launcher's own: sets `stop` when the world's Control stop
    arrives, or when the world's liveliness has been gone for WORLD_GONE_S (a stop lost,
    or a world that died: either way nobody will tick again)."""

    def __init__(self, team, config: Path, stop: threading.Event):
        self.team, self.config, self.stop = team, config, stop
        self.session = None
        self.got_stop = False
        self.world_gone = False
        self._timer: threading.Timer | None = None
        self._lock = threading.Lock()

    def _on_world(self, sample) -> None:
        import zenoh

        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
            if sample.kind == zenoh.SampleKind.DELETE:
                self._timer = threading.Timer(WORLD_GONE_S, self._gone)
                self._timer.daemon = True
                self._timer.start()

    def _gone(self) -> None:
        self.world_gone = True
        self.stop.set()

    def open(self) -> None:
        import zenoh

        from transport import keys
        from transport.session import init_zenoh_logging
        from transport.codec import Decoder, Rejected
        from transport.config import load_settings
        from transport.freshness import WorldPin

        init_zenoh_logging()
        decoder = Decoder(run=self.team.run)
        pin = WorldPin()  # a stop counts only from the world whose statuses this host saw

        def on_status(sample):
            if pin.inc is None:  # one decode, the first status; then nothing
                try:
                    pin.verdict(decoder.decode(str(sample.key_expr), sample.payload.to_bytes()))
                except Rejected:
                    pass

        def on_control(sample):
            try:
                msg = decoder.decode(str(sample.key_expr), sample.payload.to_bytes())
            except Rejected:
                return
            if (getattr(msg, "command", None) == "stop" and pin.inc is not None
                    and pin.verdict(msg) is None):
                self.got_stop = True
                self.stop.set()

        self.session = zenoh.open(load_settings(self.config).to_zenoh_config())
        self.session.declare_subscriber(keys.world_control(self.team.run), on_control)
        self.session.declare_subscriber(f"{keys.prefix(self.team.run)}/world/status/*", on_status)
        self.session.liveliness().declare_subscriber(
            f"{keys.prefix(self.team.run)}/alive/world/*", self._on_world, history=True)

    def close(self) -> None:
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
        if self.session is not None:
            self.session.close()
            self.session = None
