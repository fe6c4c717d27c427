"""The team file (`deploy/team.yaml`): which machine runs which process of one run.

Pure: a mapping in, a validated `Team` out (`parse_team`), and from it each process's
endpoints and Zenoh config as plain dicts (`zenoh_config`). Reading the file and writing
configs is `rtt.deploy_cmds`' job. Errors are `TeamError` with one line naming the field.

Topologies:
- `mesh` (default): every process dials every other one, as `rtt run` does on loopback.
  Zenoh peers do not forward for each other, so the links given are the links there are;
  no scouting.
- `router`: a router host besides, with gossip on: it introduces the sessions the team
  file does not list (each host's launcher monitor, the radio gateways, a tool) and is the
  one place an ACL sees them all. The world and robots still dial each other as in mesh:
  on zenoh 1.10 a router does not forward between peers (only to clients), and gossip dials
  a peer once, so two peers that dialed each other at the same instant could both drop the
  pair's link and never link again (robots 0 and 1 never heard each other in about 1 of 5
  secured starts under load); a dialed endpoint is redialed until it links.

A host may have a second network for the world's traffic (`world_address`): in
simulation the world is physics and referee, not radio, so a team whose radio network goes
down still gets its truth and ticks over it, the way a lab's motion-capture feed keeps
working when a robot's radio is jammed.

Its size (about 430 lines): one file format's validation and the configs derived from
it, read together; I/O is `rtt.deploy_cmds`'.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from transport import keys
from transport.gate import parse_fault

DEFAULT_PORT = 7447
DEFAULT_LEASE_MS = 500
CLOCKS = ("sim", "wall")
METHODS = ("resilient", "individual", "vanilla", "oracle")
TOPOLOGIES = ("mesh", "router")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,62}$")
_RUN_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
# Reconnect soon after a link returns: zenoh's default backoff grows to several seconds.
CONNECT_RETRY = {"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2}

_TOP_KEYS = {"team", "run", "scenario", "clock", "method", "seed", "steps", "lease_ms",
             "topology", "security", "zenoh", "faults", "hosts"}
_HOST_KEYS = {"address", "world_address", "port", "world", "robots", "router", "zenoh",
              "gateways"}
_SEC_KEYS = {"ca", "certs", "verify_name"}
# Where a team file on several machines, secured by default, finds its certificates.
DEFAULT_CERTS = "certs"


class TeamError(ValueError):
    pass


@dataclass(frozen=True)
class Process:
    name: str  # "world", "robot<i>", "router" — also its certificate's common name
    role: str  # world | robot | router
    host: str
    port: int
    robot: int | None = None


@dataclass(frozen=True)
class Host:
    name: str
    address: str
    world_address: str | None = None
    port: int = DEFAULT_PORT
    world: bool = False
    robots: tuple[int, ...] = ()
    router: bool = False
    zenoh: Path | None = None
    # Crazyradio gateways (`rtt gateway --radio K`) this host runs. Started by hand, not by
    # `rtt launch` (each needs its drones' URIs), with the config launch writes for it.
    gateways: tuple[int, ...] = ()

    def processes(self) -> list[Process]:
        """In port order: router, world, robots as listed."""
        out = []
        if self.router:
            out.append(Process("router", "router", self.name, 0))
        if self.world:
            out.append(Process("world", "world", self.name, 0))
        out += [Process(f"robot{i}", "robot", self.name, 0, i) for i in self.robots]
        return [Process(p.name, p.role, p.host, self.port + k, p.robot)
                for k, p in enumerate(out)]


@dataclass(frozen=True)
class Security:
    ca: Path
    certs: Path  # directory of <name>.pem / <name>.key
    verify_name: bool = True
    # True when the team file said nothing and spans machines: secured by default, with
    # the certificates in certs/ beside it (see `DEFAULT_CERTS`)
    by_default: bool = False

    def cert(self, name: str) -> tuple[Path, Path]:
        return self.certs / f"{name}.pem", self.certs / f"{name}.key"


@dataclass(frozen=True)
class Team:
    run: str
    scenario: str  # a shipped name, or an absolute path
    hosts: dict[str, Host]
    clock: str = "wall"
    method: str = "resilient"
    seed: int | None = None
    steps: int | None = None
    lease_ms: int = DEFAULT_LEASE_MS
    topology: str = "mesh"
    security: Security | None = None
    zenoh: Path | None = None
    faults: tuple[str, ...] = ()
    name: str = ""
    source: Path | None = None

    # ------------------------------------------------------------------ lookups
    def host(self, name: str) -> Host:
        if name not in self.hosts:
            raise TeamError(f"no host {name!r} in the team (hosts: {', '.join(self.hosts)})")
        return self.hosts[name]

    def processes(self) -> list[Process]:
        return [p for h in self.hosts.values() for p in h.processes()]

    def process(self, name: str) -> Process:
        for p in self.processes():
            if p.name == name:
                return p
        raise TeamError(f"no process {name!r} in the team")

    @property
    def world_host(self) -> Host:
        return next(h for h in self.hosts.values() if h.world)

    @property
    def robot_ids(self) -> list[int]:
        return sorted(i for h in self.hosts.values() for i in h.robots)

    @property
    def gateway_radios(self) -> list[int]:
        return sorted(k for h in self.hosts.values() for k in h.gateways)

    @property
    def routers(self) -> list[Process]:
        return [p for p in self.processes() if p.role == "router"]

    @property
    def protocol(self) -> str:
        return "tls" if self.security else "tcp"

    # ---------------------------------------------------------------- endpoints
    def endpoint(self, p: Process, world_side: bool = False) -> str:
        """Where `p` is reached; `world_side`: over the world's network, if its host has one."""
        h = self.hosts[p.host]
        addr = h.world_address if world_side and h.world_address else h.address
        if ":" in addr:
            addr = f"[{addr}]"
        return f"{self.protocol}/{addr}:{p.port}"

    def listen(self, p: Process) -> list[str]:
        h = self.hosts[p.host]
        out = [self.endpoint(p)]
        if h.world_address and p.role != "router":
            out.append(self.endpoint(p, world_side=True))
        return out

    def connect(self, p: Process) -> list[str]:
        others = [q for q in self.processes() if q.name != p.name]
        routers = [self.endpoint(q) for q in others if q.role == "router"]
        if p.role == "router":
            return routers
        # World links run over the world's network; robot links over the team's.
        return routers + [self.endpoint(q, world_side="world" in (p.role, q.role))
                          for q in others if q.role != "router"]

    def monitor_connect(self, host: str) -> list[str]:
        """What a host's launcher dials to hear the world's Control: the router(s), or the
        world itself."""
        if self.topology == "router":
            return [self.endpoint(q) for q in self.routers]
        return [self.endpoint(self.process("world"), world_side=True)]

    # ------------------------------------------------------------------- zenoh
    def zenoh_config(self, p: Process | None, *, monitor_of: str | None = None,
                     gateway: int | None = None) -> dict:
        """The Zenoh config (nested dict, the JSON5 file's content less its base) for process
        `p`, for the launcher of host `monitor_of` (it only listens for the world's stop), or
        for the Crazyradio gateway `gateway` (it talks to the robots' processes only)."""
        if gateway is not None:
            cert_name = f"gateway{gateway}"
            # parse_team allows gateways only with routers (see there): dial them.
            cfg = {"mode": "peer", "listen": {"endpoints": []},
                   "connect": {"endpoints": [self.endpoint(q) for q in self.routers]}}
            gossip = True
        elif p is None:
            host = self.host(monitor_of)
            cert_name = host.processes()[0].name
            # A peer, not a client: a client's open fails while nothing answers yet.
            cfg: dict[str, Any] = {"mode": "peer", "listen": {"endpoints": []},
                                   "connect": {"endpoints": self.monitor_connect(host.name)}}
            gossip = self.topology == "router"
        else:
            cert_name = p.name
            cfg = {"mode": "router" if p.role == "router" else "peer",
                   "listen": {"endpoints": self.listen(p)},
                   "connect": {"endpoints": self.connect(p)}}
            gossip = self.topology == "router"
        cfg["connect"]["retry"] = dict(CONNECT_RETRY)
        cfg["scouting"] = {"multicast": {"enabled": False}, "gossip": {"enabled": gossip}}
        # Low-latency transport (no TX pipeline, so no priorities): with zenoh 1.10's
        # pipelined transport, a link that goes dead without a reset (a cable pulled, a
        # radio gone) stalls the process's other links too until it comes back; measured
        # on namespaced hosts, ~3 s of no ticks for a 3 s cut.
        cfg["transport"] = {"link": {"tx": {"lease": self.lease_ms}},
                            "unicast": {"lowlatency": True, "qos": {"enabled": False}}}
        if self.security is not None:
            cert, key = self.security.cert(cert_name)
            cfg["transport"]["link"]["tls"] = {
                "root_ca_certificate": str(self.security.ca),
                "listen_certificate": str(cert), "listen_private_key": str(key),
                "connect_certificate": str(cert), "connect_private_key": str(key),
                "enable_mtls": True,
                "verify_name_on_connect": self.security.verify_name,
            }
            cfg["access_control"] = self.access_control()
        return cfg

    def access_control(self) -> dict:
        return access_control(self.run, list(self.robot_ids), [q.name for q in self.routers],
                              self.gateway_radios)

    def base_config(self, host: str) -> Path | None:
        return self.host(host).zenoh or self.zenoh


def access_control(run: str, robots: list[int], routers: list[str] = (),
                   gateways: list[int] = ()) -> dict:
    """Zenoh ACL: who may publish what, judged by each receiver on what arrives (ingress),
    by the sender's certificate common name. Everything else is denied.

    Each certificate is one identity and publishes only its own keys: `world` on
    `world/**`; `robotN` on `robot/N/**`, `report/N` and `group/N/**` (and its liveliness
    token `alive/robot/N`) and its drone's commands `hw/N/cmd`, so robot 1's real
    certificate cannot forge robot 0's plans, measurements or flight commands; `gatewayK`
    on the drone states `hw/*/state`, its status `hw/gateway/K` and its token. An e-stop
    (`hw/estop`, of any run) is every identity's to send: stopping must never be refused.
    (Receivers also check that a message's `src` names its key's owner.)
    Subscribing is open to every member (TLS keeps strangers out; within the team the data
    is not secret). Routers relay for others, so what they forward is allowed; a router
    applies the same rules to what it receives first-hand, which is where a forgery stops.
    """
    p = f"{keys.ROOT}/{run}"
    declares = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query",
                "query", "reply", "declare_queryable"]
    rules = [
        {"id": "send", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete", "liveliness_token", *declares], "key_exprs": [f"{p}/**"]},
        {"id": "listen", "permission": "allow", "flows": ["ingress"], "messages": declares,
         "key_exprs": [f"{p}/**"]},
        {"id": "relay", "permission": "allow", "flows": ["ingress"],
         "messages": ["put", "delete", "liveliness_token"], "key_exprs": [f"{p}/**"]},
        {"id": "estop", "permission": "allow", "flows": ["ingress"],
         "messages": ["put"], "key_exprs": [f"{keys.ROOT}/*/hw/estop"]},
    ]
    subjects: list[dict] = []
    policies: list[dict] = []

    def identity(name: str, publishes: list[str], token: str) -> None:
        """One certificate: its own keys to publish, its liveliness token, and the shared
        rules (send, listen, the e-stop)."""
        rules.extend([
            {"id": f"{name}-pub", "permission": "allow", "flows": ["ingress"],
             "messages": ["put", "delete"], "key_exprs": publishes},
            {"id": f"{name}-alive", "permission": "allow", "flows": ["ingress"],
             "messages": ["liveliness_token"], "key_exprs": [token]},
        ])
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": name, "rules": ["send", "listen", f"{name}-pub", f"{name}-alive",
                                               "estop"], "subjects": [name]})

    identity("world", [f"{p}/world/**"], f"{p}/alive/world/**")
    for i in robots:
        identity(f"robot{i}", [f"{p}/robot/{i}/**", f"{p}/report/{i}", f"{p}/group/{i}/**",
                               f"{p}/hw/{i}/cmd"], f"{p}/alive/robot/{i}")
    for k in gateways:
        identity(f"gateway{k}", [f"{p}/hw/*/state", f"{p}/hw/gateway/{k}"],
                 f"{p}/alive/gateway/{k}")
    if routers:
        subjects.append({"id": "routers", "cert_common_names": list(routers)})
        policies.append({"id": "routers", "rules": ["send", "listen", "relay"],
                         "subjects": ["routers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


# ------------------------------------------------------------------------- parsing
def _type(where: str, value, kind, label: str):
    if kind is int and isinstance(value, bool) or not isinstance(value, kind):
        raise TeamError(f"{where}: expected {label}, got {value!r}")
    return value


def _path(base: Path, value, where: str) -> Path:
    _type(where, value, str, "a path")
    p = Path(value).expanduser()
    return p if p.is_absolute() else (base / p).resolve()


def _unknown(where: str, data: dict, allowed: set[str]) -> None:
    extra = sorted(set(data) - allowed)
    if extra:
        raise TeamError(f"{where}: unknown field {extra[0]!r} (known: {', '.join(sorted(allowed))})")


def _owners(hosts: dict[str, Host], field: str, what: str) -> dict[int, str]:
    """Which host holds each robot (or gateway) id; an id on two hosts is an error."""
    owner: dict[int, str] = {}
    for h in hosts.values():
        for k in getattr(h, field):
            if k in owner:
                raise TeamError(f"hosts: {what} {k} is on both {owner[k]} and {h.name}")
            owner[k] = h.name
    return owner


def _small_ids(data: dict, where: str, key: str, what: str, one: str) -> list[int]:
    """`data[key]` (a host's `robots` or `gateways`): a list of distinct integers 0..255,
    the range of an id on the wire."""
    where = f"{where}.{key}"
    ids = data.get(key, [])
    _type(where, ids, list, f"a list of {what}")
    for k in ids:
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= 255:
            raise TeamError(f"{where}: {what} are integers 0..255, got {k!r}")
    if len(set(ids)) != len(ids):
        raise TeamError(f"{where}: {one} is listed twice")
    return ids


def _host(name: str, data, base: Path) -> Host:
    where = f"hosts.{name}"
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise TeamError(f"hosts: bad host name {name!r} (letters, digits, _ . -)")
    _type(where, data, dict, "a mapping")
    _unknown(where, data, _HOST_KEYS)
    if "address" not in data:
        raise TeamError(f"{where}.address: missing (an IP address or host name)")
    address = _type(f"{where}.address", data["address"], str, "an address")
    world_address = data.get("world_address")
    if world_address is not None:
        _type(f"{where}.world_address", world_address, str, "an address")
    for a, label in ((address, "address"), (world_address, "world_address")):
        if a is not None and (not a or any(c in a for c in " /,")):
            raise TeamError(f"{where}.{label}: not an address: {a!r}")
    port = _type(f"{where}.port", data.get("port", DEFAULT_PORT), int, "a port number")
    robots = _small_ids(data, where, "robots", "robot ids", "a robot")
    world = _type(f"{where}.world", data.get("world", False), bool, "true or false")
    router = _type(f"{where}.router", data.get("router", False), bool, "true or false")
    n = len(robots) + world + router
    if n == 0:
        raise TeamError(f"{where}: runs nothing (give world: true, robots: [...] or router: true)")
    if not 1 <= port <= 65535 - n + 1:
        raise TeamError(f"{where}.port: {port} is not a usable port for {n} processes")
    zenoh = _path(base, data["zenoh"], f"{where}.zenoh") if data.get("zenoh") else None
    gateways = _small_ids(data, where, "gateways", "radio numbers", "a radio")
    return Host(name, address, world_address, port, world, tuple(robots), router, zenoh,
                tuple(gateways))


def parse_team(data, base_dir: Path = Path(".")) -> Team:
    """A validated team from the file's mapping; relative paths are taken from `base_dir`."""
    base = Path(base_dir)
    _type("team file", data, dict, "a mapping of fields")
    _unknown("team file", data, _TOP_KEYS)
    for req in ("run", "scenario", "hosts"):
        if req not in data:
            raise TeamError(f"{req}: missing")
    run = _type("run", data["run"], str, "a run id")
    if not _RUN_RE.match(run):
        raise TeamError(f"run: {run!r} must match {_RUN_RE.pattern}")
    scenario = _type("scenario", data["scenario"], str, "a scenario name or path")
    if "/" in scenario or scenario.endswith((".yaml", ".yml")):
        scenario = str(_path(base, scenario, "scenario"))
    clock = data.get("clock", "wall")
    if clock not in CLOCKS:
        raise TeamError(f"clock: must be one of {', '.join(CLOCKS)}, got {clock!r}")
    method = data.get("method", "resilient")
    if method not in METHODS:
        raise TeamError(f"method: must be one of {', '.join(METHODS)}, got {method!r}")
    seed = data.get("seed")
    if seed is not None:
        _type("seed", seed, int, "an integer")
    steps = data.get("steps")
    if steps is not None and (_type("steps", steps, int, "an integer") <= 0):
        raise TeamError(f"steps: must be positive, got {steps}")
    lease = _type("lease_ms", data.get("lease_ms", DEFAULT_LEASE_MS), int, "milliseconds")
    if not 50 <= lease <= 60_000:
        raise TeamError(f"lease_ms: {lease} is outside 50..60000")
    topology = data.get("topology", "mesh")
    if topology not in TOPOLOGIES:
        raise TeamError(f"topology: must be one of {', '.join(TOPOLOGIES)}, got {topology!r}")
    faults = data.get("faults", [])
    _type("faults", faults, list, "a list of fault specs")
    for f in faults:
        _type("faults", f, str, "a fault spec string")
        try:
            kind = parse_fault(f).kind
        except ValueError as exc:
            raise TeamError(f"faults: {exc}") from None
        if kind in ("kill", "freeze"):
            # Processes on many hosts have no one owner to signal them (`rtt run`'s launcher
            # carries out the world's kill and freeze orders for its own children).
            raise TeamError(f"faults: {f!r}: kill and freeze need `rtt run`; on a deployed "
                            "team signal its process yourself (kill -STOP, kill -9)")
    security = None
    if "security" in data and data["security"] is None:
        raise TeamError("security: empty; give ca and certs, or say none")
    if data.get("security") == "none":
        pass  # said so: plain TCP
    elif data.get("security") is not None:
        sec = _type("security", data["security"], dict, "a mapping, or none")
        _unknown("security", sec, _SEC_KEYS)
        for req in ("ca", "certs"):
            if req not in sec:
                raise TeamError(f"security.{req}: missing")
        security = Security(_path(base, sec["ca"], "security.ca"),
                            _path(base, sec["certs"], "security.certs"),
                            _type("security.verify_name", sec.get("verify_name", True), bool,
                                  "true or false"))
    zenoh = _path(base, data["zenoh"], "zenoh") if data.get("zenoh") else None

    hosts_data = _type("hosts", data["hosts"], dict, "a mapping of host name to host")
    if not hosts_data:
        raise TeamError("hosts: empty")
    hosts = {name: _host(name, h, base) for name, h in hosts_data.items()}
    worlds = [h.name for h in hosts.values() if h.world]
    if len(worlds) != 1:
        raise TeamError(f"hosts: exactly one host runs the world, found {len(worlds)}"
                        + (f" ({', '.join(worlds)})" if worlds else ""))
    seen = _owners(hosts, "robots", "robot")
    radios = _owners(hosts, "gateways", "gateway")
    if not seen:
        raise TeamError("hosts: no host runs a robot")
    routers = [h.name for h in hosts.values() if h.router]
    if topology == "router" and not routers:
        raise TeamError("topology: router needs a host with router: true")
    if topology == "mesh" and routers:
        raise TeamError(f"hosts.{routers[0]}.router: a router needs topology: router")
    if topology == "mesh" and radios:
        # A gateway listens nowhere and dials; in a mesh peers do not forward, so only the
        # processes it dialled would reach it, and the world's or a launcher's e-stop would
        # not. Through a router every session does.
        k = min(radios)
        raise TeamError(f"hosts.{radios[k]}.gateways: a gateway needs topology: router")
    addresses = {a for h in hosts.values() for a in (h.address, h.world_address) if a}
    if "security" not in data and len(addresses) > 1:
        # A team on several machines crosses a network someone else may be on: TLS and the
        # per-identity ACL unless the file says `security: none`.
        security = Security(base / DEFAULT_CERTS / "ca.pem", base / DEFAULT_CERTS,
                            by_default=True)
    taken: dict[tuple[str, int], str] = {}
    for h in hosts.values():
        for p in h.processes():
            for addr in {h.address, h.world_address} - {None}:
                other = taken.setdefault((addr, p.port), p.name)
                if other != p.name:
                    raise TeamError(f"hosts.{h.name}: {p.name} and {other} would both listen "
                                    f"on {addr}:{p.port}")
    return Team(run, scenario, hosts, clock, method, seed, steps, lease, topology, security,
                zenoh, tuple(faults), str(data.get("team", "")))


def check_robots(team: Team, scenario_ids: list[int]) -> None:
    """Every robot of the scenario runs somewhere, and nothing else does."""
    have, want = set(team.robot_ids), set(scenario_ids)
    if want - have:
        raise TeamError(f"hosts: scenario robot(s) {sorted(want - have)} run on no host")
    if have - want:
        raise TeamError(f"hosts: robot(s) {sorted(have - want)} are not in the scenario "
                        f"(its robots: {sorted(want)})")


def load_team(path: str | Path) -> Team:
    """Read and validate a team file (YAML)."""
    import yaml

    from tracking.scenario_parse import yaml_problem

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise TeamError(f"cannot read: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise TeamError(f"not valid YAML: {yaml_problem(exc)}") from None
    return dataclasses.replace(parse_team(data, path.resolve().parent), source=path.resolve())
