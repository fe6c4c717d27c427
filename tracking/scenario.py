"""Scenario files: the typed description of one experiment and its validating loader.

The schema is the contract in SCENARIOS.md. Validation happens once, here, so every other
module can trust a `Scenario` without re-checking it. Bad input never produces a traceback:
each problem is a `ScenarioError` whose text is one line, `file: field: problem`, with the
field as a dotted path (`robots[1].start`, `zones.sensing[0].cov`).

Pure: numpy and PyYAML only.
"""

from __future__ import annotations

import difflib
import math
import numbers
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tracking.sensor import Channel, SensorModel
from tracking.weights import Weights
from tracking.zones import CommZone, SensingZone

# Package data, so a plain (not editable) install ships them too.
SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
MOTIONS = ("linear", "random_walk")
DEFAULT_TARGET_SIGMA = 0.1


# ---------------------------------------------------------------------------------------
# Types
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Bounds:
    x: tuple[float, float]
    y: tuple[float, float]

    def contains(self, p) -> bool:
        return self.x[0] <= p[0] <= self.x[1] and self.y[0] <= p[1] <= self.y[1]

    def as_tuple(self) -> tuple[tuple[float, float], tuple[float, float]]:
        return (self.x, self.y)


@dataclass(frozen=True)
class RobotSpec:
    id: int
    start: tuple[float, float]
    u_max: float


@dataclass(frozen=True)
class TargetSpec:
    id: int
    start: tuple[float, float]
    velocity: tuple[float, float]
    motion: str  # 'linear' | 'random_walk'
    # Random-walk speed noise (m/s): position += dt*velocity + sqrt(dt)*sigma*N(0, I).
    # Kept for linear targets too, where it is ignored, so a file round-trips unchanged.
    sigma: float = DEFAULT_TARGET_SIGMA


@dataclass(frozen=True)
class EstimatorSpec:
    Q: float = 0.05
    P0: float = 0.2


PlannerWeights = Weights  # the scenario's `planner.weights`, as the planner takes them


@dataclass(frozen=True)
class PlannerSpec:
    weights: PlannerWeights = field(default_factory=PlannerWeights)
    eps_sensing: float = 0.1
    eps_comm: float = 0.2
    eps_comm_single: float = 0.05
    # SQP iterations per control step; None: `iteration_budget` of the problem's size.
    max_iter: int | None = None
    # A coordinator gives a dead robot's targets to its group (tracking.assignment);
    # False keeps the paper's fixed assignment.
    reassign_lost: bool = True


@dataclass(frozen=True)
class AttackSpec:
    period: float
    recover_eps: float


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    dt: float
    steps: int
    seed: int
    bounds: Bounds
    u_max: float
    robots: tuple[RobotSpec, ...]
    targets: tuple[TargetSpec, ...]
    assignment: tuple[tuple[int, ...], ...]  # rows = robots, columns = targets, 0/1
    sensor: SensorModel
    estimator: EstimatorSpec
    planner: PlannerSpec
    sensing_zones: tuple[SensingZone, ...]
    comm_zones: tuple[CommZone, ...]
    attack: AttackSpec
    faults: tuple[str, ...] = ()
    source: str = ""  # the file it came from, or whatever the caller of parse_scenario named

    @property
    def n_robots(self) -> int:
        return len(self.robots)

    @property
    def n_targets(self) -> int:
        return len(self.targets)

    def assignment_array(self) -> np.ndarray:
        return np.array(self.assignment, dtype=int).reshape(self.n_robots, self.n_targets)


class ScenarioError(Exception):
    """One problem with one scenario: `str(e) == f"{file}: {field}: {problem}"`."""

    def __init__(self, file: str, field: str, problem: str):
        self.file = str(file)
        self.field = field
        self.problem = problem
        super().__init__(f"{self.file}: {field}: {problem}")


# ---------------------------------------------------------------------------------------
# YAML
# ---------------------------------------------------------------------------------------


class _Loader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate keys and reads `1e-4` as a number.

    PyYAML follows YAML 1.1, where a float needs a dot, so `1e-4` would otherwise arrive as
    a string and fail with a baffling "expected a number"; and it silently keeps the last
    of two equal keys, which hides exactly the kind of edit mistake validation is for.
    """

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    duplicate = key in seen
                    seen.add(key)
                except TypeError:
                    continue  # unhashable: the base class reports it
                if duplicate:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r}", key_node.start_mark)
        return super().construct_mapping(node, deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _yaml_problem(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    problem = getattr(exc, "problem", None) or getattr(exc, "context", None)
    if mark is not None and problem:
        return f"line {mark.line + 1}, column {mark.column + 1}: {problem}"
    return " ".join(str(exc).split())


# ---------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _short(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _describe(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, (bool, np.bool_)):
        return f"a boolean ({'true' if v else 'false'})"
    if isinstance(v, str):
        return f"a string ({_short(repr(v))})"
    if isinstance(v, numbers.Real):
        return f"the number {_fmt(v)}"
    if isinstance(v, dict):
        return "a mapping"
    if isinstance(v, (list, tuple)):
        return f"a list of {len(v)}"
    return f"a {type(v).__name__}"


def _fmt(x) -> str:
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(_fmt(e) for e in x) + "]"
    if isinstance(x, float):
        return f"{x:g}"
    return str(x)


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


class _Checker:
    """Validators for one source; each returns the clean value or raises ScenarioError."""

    def __init__(self, file: str):
        self.file = file

    def fail(self, path: str, problem: str):
        raise ScenarioError(self.file, path or "scenario", problem)

    def mapping(self, v, path, required=(), optional=()) -> dict:
        if not isinstance(v, dict):
            self.fail(path, f"expected a mapping, got {_describe(v)}")
        allowed = (*required, *optional)
        # Unknown keys first: a typo of a required key should read "unknown field, did you
        # mean ..." rather than "missing field".
        for key in v:
            if not isinstance(key, str) or key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1)
                hint = (f"did you mean '{close[0]}'?" if close
                        else f"expected one of: {', '.join(allowed)}")
                self.fail(_join(path, str(key)), f"unknown field ({hint})")
        for key in required:
            if key not in v:
                self.fail(_join(path, key), "missing field")
        return v

    def number(self, v, path, *, positive=False, nonneg=False, open_interval=None) -> float:
        if not _is_number(v):
            self.fail(path, f"expected a number, got {_describe(v)}")
        x = float(v)
        if not math.isfinite(x):
            self.fail(path, f"expected a finite number, got {x}")
        if positive and not x > 0.0:
            self.fail(path, f"must be positive, got {_fmt(x)}")
        if nonneg and not x >= 0.0:
            self.fail(path, f"must be non-negative, got {_fmt(x)}")
        if open_interval is not None:
            lo, hi = open_interval
            if not lo < x < hi:
                self.fail(path, f"must lie in ({_fmt(lo)}, {_fmt(hi)}), got {_fmt(x)}")
        return x

    def integer(self, v, path, *, positive=False, nonneg=False) -> int:
        if not _is_int(v):
            self.fail(path, f"expected an integer, got {_describe(v)}")
        n = int(v)
        if positive and n <= 0:
            self.fail(path, f"must be positive, got {n}")
        if nonneg and n < 0:
            self.fail(path, f"must be non-negative, got {n}")
        return n

    def string(self, v, path, *, choices=None, one_line=False) -> str:
        if not isinstance(v, str):
            self.fail(path, f"expected a string, got {_describe(v)}")
        s = v.strip()
        if not s:
            self.fail(path, "must not be empty")
        if one_line and "\n" in s:
            self.fail(path, "must be a single line")
        if choices is not None and s not in choices:
            self.fail(path, f"unknown value {_short(repr(s))} (expected one of: {', '.join(choices)})")
        return s

    def sequence(self, v, path, *, nonempty=False) -> list:
        if not isinstance(v, (list, tuple)):
            self.fail(path, f"expected a list, got {_describe(v)}")
        if nonempty and not v:
            self.fail(path, "must not be empty")
        return list(v)

    def vec2(self, v, path, **kw) -> tuple[float, float]:
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            self.fail(path, f"expected a list of 2 numbers [x, y], got {_describe(v)}")
        return (self.number(v[0], f"{path}[0]", **kw), self.number(v[1], f"{path}[1]", **kw))

    def interval(self, v, path) -> tuple[float, float]:
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            self.fail(path, f"expected a list of 2 numbers [min, max], got {_describe(v)}")
        lo, hi = self.number(v[0], f"{path}[0]"), self.number(v[1], f"{path}[1]")
        if not lo < hi:
            self.fail(path, f"min must be below max, got {_fmt([lo, hi])}")
        return (lo, hi)

    def cov(self, v, path) -> tuple[float, float]:
        # A single number c is the isotropic [c, c], as the paper's table writes it.
        if _is_number(v):
            c = self.number(v, path, positive=True)
            return (c, c)
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            self.fail(path, f"expected a number or a list of 2 numbers (diagonal), got {_describe(v)}")
        return self.vec2(v, path, positive=True)

    def optional(self, data: dict, key: str, default):
        # An optional key written with no value (`faults:`) means the default, as if absent.
        v = data.get(key)
        return default if v is None else v


_TOP_REQUIRED = ("name", "description", "dt", "steps", "seed", "bounds", "u_max", "robots",
                 "targets", "assignment", "zones", "attack")
_TOP_OPTIONAL = ("sensor", "estimator", "planner", "faults")


def parse_scenario(data: dict, source: str) -> Scenario:
    """Validate an already-parsed mapping; `source` names it in errors and in `.source`."""
    c = _Checker(source)
    c.mapping(data, "", _TOP_REQUIRED, _TOP_OPTIONAL)

    name = c.string(data["name"], "name", one_line=True)
    if any(ch.isspace() or ch in "/\\" for ch in name):
        c.fail("name", f"must be one word without slashes, got {_short(repr(name))}")
    description = c.string(data["description"], "description", one_line=True)
    dt = c.number(data["dt"], "dt", positive=True)
    steps = c.integer(data["steps"], "steps", positive=True)
    # numpy's Generator wants a non-negative seed.
    seed = c.integer(data["seed"], "seed", nonneg=True)

    c.mapping(data["bounds"], "bounds", ("x", "y"))
    bounds = Bounds(c.interval(data["bounds"]["x"], "bounds.x"),
                    c.interval(data["bounds"]["y"], "bounds.y"))
    u_max = c.number(data["u_max"], "u_max", positive=True)

    def start_in_bounds(v, path):
        p = c.vec2(v, path)
        if not bounds.contains(p):
            c.fail(path, f"{_fmt(p)} lies outside the bounds "
                         f"x {_fmt(bounds.x)}, y {_fmt(bounds.y)}")
        return p

    def ident(v, path, index, what):
        i = c.integer(v, path)
        if i != index:
            c.fail(path, f"expected {index}: {what} ids run 0, 1, 2, ... in file order, got {i}")
        return i

    robots = []
    for i, r in enumerate(c.sequence(data["robots"], "robots", nonempty=True)):
        p = f"robots[{i}]"
        c.mapping(r, p, ("id", "start"), ("u_max",))
        robots.append(RobotSpec(
            id=ident(r["id"], f"{p}.id", i, "robot"),
            start=start_in_bounds(r["start"], f"{p}.start"),
            u_max=c.number(c.optional(r, "u_max", u_max), f"{p}.u_max", positive=True),
        ))

    targets = []
    for j, t in enumerate(c.sequence(data["targets"], "targets", nonempty=True)):
        p = f"targets[{j}]"
        c.mapping(t, p, ("id", "start", "velocity", "motion"), ("sigma",))
        targets.append(TargetSpec(
            id=ident(t["id"], f"{p}.id", j, "target"),
            start=start_in_bounds(t["start"], f"{p}.start"),
            velocity=c.vec2(t["velocity"], f"{p}.velocity"),
            motion=c.string(t["motion"], f"{p}.motion", choices=MOTIONS),
            sigma=c.number(c.optional(t, "sigma", DEFAULT_TARGET_SIGMA), f"{p}.sigma",
                           nonneg=True),
        ))

    m, n = len(robots), len(targets)
    rows = c.sequence(data["assignment"], "assignment")
    if len(rows) != m:
        c.fail("assignment", f"expected {m}x{n} (robots x targets), got {len(rows)} rows")
    assignment = []
    for i, row in enumerate(rows):
        p = f"assignment[{i}]"
        row = c.sequence(row, p)
        if len(row) != n:
            c.fail(p, f"expected {n} columns (one per target), got {len(row)}")
        for j, a in enumerate(row):
            if not _is_int(a) or a not in (0, 1):
                c.fail(f"{p}[{j}]", f"expected 0 or 1, got {_describe(a)}")
        assignment.append(tuple(int(a) for a in row))

    sensor = _parse_sensor(c, c.optional(data, "sensor", {}))

    est = c.mapping(c.optional(data, "estimator", {}), "estimator", (), ("Q", "P0"))
    d_est = EstimatorSpec()
    estimator = EstimatorSpec(
        Q=c.number(c.optional(est, "Q", d_est.Q), "estimator.Q", positive=True),
        P0=c.number(c.optional(est, "P0", d_est.P0), "estimator.P0", positive=True),
    )

    planner = _parse_planner(c, c.optional(data, "planner", {}))

    zones = c.mapping(data["zones"], "zones", (), ("sensing", "comm"))
    sensing_zones = _parse_zones(c, zones, "sensing", "clearance", SensingZone)
    comm_zones = _parse_zones(c, zones, "comm", "ratio", CommZone)

    c.mapping(data["attack"], "attack", ("period", "recover_eps"))
    attack = AttackSpec(
        period=c.number(data["attack"]["period"], "attack.period", positive=True),
        recover_eps=c.number(data["attack"]["recover_eps"], "attack.recover_eps", positive=True),
    )

    faults = tuple(c.string(f, f"faults[{k}]", one_line=True)
                   for k, f in enumerate(c.sequence(c.optional(data, "faults", []), "faults")))

    return Scenario(
        name=name, description=description, dt=dt, steps=steps, seed=seed, bounds=bounds,
        u_max=u_max, robots=tuple(robots), targets=tuple(targets), assignment=tuple(assignment),
        sensor=sensor, estimator=estimator, planner=planner,
        sensing_zones=tuple(sensing_zones), comm_zones=tuple(comm_zones), attack=attack,
        faults=faults, source=str(source),
    )


def _parse_zones(c: "_Checker", zones: dict, kind: str, param: str, cls) -> list:
    """`zones.<kind>`: each {mean, cov, <param>}, param being clearance or ratio."""
    out = []
    for k, z in enumerate(c.sequence(c.optional(zones, kind, []), f"zones.{kind}")):
        p = f"zones.{kind}[{k}]"
        c.mapping(z, p, ("mean", "cov", param))
        out.append(cls(c.vec2(z["mean"], f"{p}.mean"), c.cov(z["cov"], f"{p}.cov"),
                       c.number(z[param], f"{p}.{param}", positive=True)))
    return out


def _parse_sensor(c: _Checker, v) -> SensorModel:
    c.mapping(v, "sensor", (), ("range", "bearing"))
    channels = {}
    for key in ("range", "bearing"):
        p = f"sensor.{key}"
        ch = c.mapping(c.optional(v, key, {}), p, (), ("peak", "shape"))
        d = Channel()
        channels[key] = Channel(
            peak=c.number(c.optional(ch, "peak", d.peak), f"{p}.peak", positive=True),
            shape=c.number(c.optional(ch, "shape", d.shape), f"{p}.shape", nonneg=True),
        )
    return SensorModel(**channels)


def _parse_planner(c: _Checker, v) -> PlannerSpec:
    c.mapping(v, "planner", (), ("weights", "eps_sensing", "eps_comm", "eps_comm_single",
                                 "max_iter", "reassign_lost"))
    w = c.mapping(c.optional(v, "weights", {}), "planner.weights", (),
                  ("control", "trace", "sensing_slack", "comm_slack"))
    dw = PlannerWeights()
    # Weights may be zero (switch a term off) but not negative: that would reward the very
    # thing the term penalises and leave the problem unbounded.
    weights = PlannerWeights(**{
        k: c.number(c.optional(w, k, getattr(dw, k)), f"planner.weights.{k}", nonneg=True)
        for k in ("control", "trace", "sensing_slack", "comm_slack")
    })
    dp = PlannerSpec()
    # Below 0.5 so the chance margin erfinv(1 − 2ε) stays positive: a risk level of 0.5 or
    # more would let the planner aim for the zone.
    eps = {k: c.number(c.optional(v, k, getattr(dp, k)), f"planner.{k}", open_interval=(0.0, 0.5))
           for k in ("eps_sensing", "eps_comm", "eps_comm_single")}
    max_iter = c.optional(v, "max_iter", None)
    if max_iter is not None and (isinstance(max_iter, bool) or not isinstance(max_iter, int)
                                 or not 1 <= max_iter <= 1000):
        c.fail("planner.max_iter", f"must be an integer in [1, 1000], got {max_iter!r}")
    reassign = c.optional(v, "reassign_lost", True)
    if not isinstance(reassign, bool):
        c.fail("planner.reassign_lost", f"must be true or false, got {reassign!r}")
    return PlannerSpec(weights=weights, max_iter=max_iter, reassign_lost=reassign, **eps)


# ---------------------------------------------------------------------------------------
# Files and names
# ---------------------------------------------------------------------------------------


def _shipped_names() -> list[str]:
    if not SCENARIO_DIR.is_dir():
        return []
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml") if p.is_file())


def _resolve(name_or_path: str) -> Path:
    # A bare word naming a shipped scenario wins over a same-named file in the working
    # directory: `rtt run sensing` must mean the same thing everywhere.
    bare = "/" not in name_or_path and "\\" not in name_or_path and not name_or_path.endswith(
        (".yaml", ".yml"))
    if bare and name_or_path in _shipped_names():
        return SCENARIO_DIR / f"{name_or_path}.yaml"
    path = Path(name_or_path)
    if not bare or path.is_file():
        return path
    raise ScenarioError(name_or_path, "scenario", "unknown scenario (shipped: "
                        + ", ".join(_shipped_names()) + ")")


def load_scenario(name_or_path: str) -> Scenario:
    """A shipped scenario by name, or any scenario file by path (.yaml/.yml)."""
    name_or_path = str(name_or_path)
    path = _resolve(name_or_path)
    # Errors name the file the way the user wrote it; shipped ones by their real path.
    label = str(path) if path.parent == SCENARIO_DIR else name_or_path
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(label, "file", "no such file") from None
    except UnicodeDecodeError:
        raise ScenarioError(label, "file", "not UTF-8 text") from None
    except OSError as exc:
        raise ScenarioError(label, "file", f"cannot read ({exc.strerror or exc})") from None
    try:
        data = yaml.load(text, Loader=_Loader)  # noqa: S506 — _Loader is a SafeLoader
    except yaml.YAMLError as exc:
        raise ScenarioError(label, "yaml", _yaml_problem(exc)) from None
    if data is None:
        raise ScenarioError(label, "scenario", "empty file, expected a mapping")
    return parse_scenario(data, label)


def shipped_scenarios() -> list[tuple[str, str]]:
    """(name, description) of every shipped scenario, sorted by name."""
    return [(n, load_scenario(n).description) for n in _shipped_names()]


def scenario_to_dict(s: Scenario) -> dict:
    """Plain mapping in the file schema, every default written out; parse_scenario inverts it."""

    def pair(p):
        return [float(p[0]), float(p[1])]

    return {
        "name": s.name,
        "description": s.description,
        "dt": s.dt,
        "steps": s.steps,
        "seed": s.seed,
        "bounds": {"x": pair(s.bounds.x), "y": pair(s.bounds.y)},
        "u_max": s.u_max,
        "robots": [{"id": r.id, "start": pair(r.start), "u_max": r.u_max} for r in s.robots],
        "targets": [{"id": t.id, "start": pair(t.start), "velocity": pair(t.velocity),
                     "motion": t.motion, "sigma": t.sigma} for t in s.targets],
        "assignment": [list(row) for row in s.assignment],
        "sensor": {k: {"peak": getattr(s.sensor, k).peak, "shape": getattr(s.sensor, k).shape}
                   for k in ("range", "bearing")},
        "estimator": {"Q": s.estimator.Q, "P0": s.estimator.P0},
        "planner": {
            "weights": {k: getattr(s.planner.weights, k)
                        for k in ("control", "trace", "sensing_slack", "comm_slack")},
            "eps_sensing": s.planner.eps_sensing,
            "eps_comm": s.planner.eps_comm,
            "eps_comm_single": s.planner.eps_comm_single,
            **({"max_iter": s.planner.max_iter} if s.planner.max_iter is not None else {}),
        },
        "zones": {
            "sensing": [{"mean": pair(z.mean), "cov": pair(z.cov), "clearance": z.clearance}
                        for z in s.sensing_zones],
            "comm": [{"mean": pair(z.mean), "cov": pair(z.cov), "ratio": z.ratio}
                     for z in s.comm_zones],
        },
        "attack": {"period": s.attack.period, "recover_eps": s.attack.recover_eps},
        "faults": list(s.faults),
    }


class _Dumper(yaml.SafeDumper):
    pass


def _represent_dict(dumper, data):
    # One robot, target or zone per line, as the shipped files are written: a mapping whose
    # values are scalars or flat lists goes inline, anything deeper stays in block style.
    flat = all(not isinstance(v, dict)
               and not (isinstance(v, list) and any(isinstance(e, (dict, list)) for e in v))
               for v in data.values())
    return dumper.represent_mapping("tag:yaml.org,2002:map", data, flow_style=True if flat else None)


_Dumper.add_representer(dict, _represent_dict)


def dump_yaml(data: dict) -> str:
    """YAML text of a scenario mapping (e.g. from scenario_to_dict), in the shipped files' style."""
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=None,
                     allow_unicode=True, width=100)


# ---------------------------------------------------------------------------------------
# Generator
# ---------------------------------------------------------------------------------------


def make_scenario(robots: int, targets: int, seed: int, sensing_zones: int = 3,
                  comm_zones: int = 2) -> dict:
    """A repeatable M-robot, N-target scenario for scale tests, as a file-schema mapping.

    Layout: a square field of half-width 2 + 0.5·sqrt(max(M, N)); robots in a column near
    the left edge, evenly spread in y; targets in a column 1 m to their right, moving +x at
    0.1 m/s (linear), so over 30 s they cover 3 m. Robots and targets are both ordered by y,
    so assignment pairs neighbours: robot i tracks the target at its own relative height
    and the next one (the previous one at the top), and every target is also tracked by the
    robot at its relative height, so no target and no robot is left without a partner.
    Zones (clearance 0.1, ratio 0.1, isotropic cov in [0.15, 0.4]) are drawn from
    `numpy.random.default_rng(seed)` over the strip the robots cross to follow the targets.
    """
    for label, value, low in (("robots", robots, 1), ("targets", targets, 1),
                              ("sensing_zones", sensing_zones, 0), ("comm_zones", comm_zones, 0)):
        if not _is_int(value) or value < low:
            raise ValueError(f"{label} must be an integer >= {low}, got {value!r}")
    if not _is_int(seed) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    m, n = int(robots), int(targets)
    rng = np.random.default_rng(int(seed))
    dt, steps, speed = 0.1, 300, 0.1

    half = round(2.0 + 0.5 * math.sqrt(max(m, n)), 3)
    edge = half - 0.5  # keep starts off the boundary, where the position box clamps motion

    def column(count):
        if count == 1:
            return [0.0]
        return [round(-edge + 2 * edge * k / (count - 1), 3) for k in range(count)]

    robot_x = round(-half + 0.2, 3)
    target_x = round(robot_x + 1.0, 3)
    a = np.zeros((m, n), dtype=int)
    for i in range(m):
        j = min(n - 1, (2 * i + 1) * n // (2 * m))
        a[i, j] = 1
        if n > 1:
            a[i, j + 1 if j + 1 < n else j - 1] = 1
    for j in range(n):
        a[min(m - 1, (2 * j + 1) * m // (2 * n)), j] = 1

    x_lo, x_hi = robot_x + 0.5, target_x + speed * dt * steps
    def zone_params():
        return ([round(float(rng.uniform(x_lo, x_hi)), 3),
                 round(float(rng.uniform(-edge, edge)), 3)],
                round(float(rng.uniform(0.15, 0.4)), 3))

    s_zones = []
    for _ in range(sensing_zones):
        mean, c = zone_params()
        s_zones.append({"mean": mean, "cov": [c, c], "clearance": 0.1})
    c_zones = []
    for _ in range(comm_zones):
        mean, c = zone_params()
        c_zones.append({"mean": mean, "cov": [c, c], "ratio": 0.1})

    raw = {
        "name": f"gen-m{m}-t{n}-s{seed}",
        "description": (f"generated: {m} robots, {n} targets, {sensing_zones} sensing + "
                        f"{comm_zones} comm zones, seed {seed}"),
        "dt": dt,
        "steps": steps,
        "seed": int(seed),
        "bounds": {"x": [-half, half], "y": [-half, half]},
        "u_max": 1.0,
        "robots": [{"id": i, "start": [robot_x, y]} for i, y in enumerate(column(m))],
        "targets": [{"id": j, "start": [target_x, y], "velocity": [speed, 0.0],
                     "motion": "linear"} for j, y in enumerate(column(n))],
        "assignment": a.tolist(),
        "zones": {"sensing": s_zones, "comm": c_zones},
        "attack": {"period": 1.0, "recover_eps": 0.2},
    }
    # Round-trip through the validator: the output is guaranteed loadable, every default
    # written out.
    return scenario_to_dict(parse_scenario(raw, raw["name"]))
