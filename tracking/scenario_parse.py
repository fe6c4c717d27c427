"""Validation of a scenario file's mapping into a `Scenario`, once, so that bad input never
produces a traceback: each problem is a `ScenarioError` whose text is one line,
`file: field: problem`, with the field as a dotted path (`robots[1].start`,
`zones.sensing[0].cov`).

Pure: numpy and PyYAML only.
"""

from __future__ import annotations

import difflib
import math
import numbers
import re
from typing import Any

import numpy as np
import yaml

from tracking.scenario_spec import (DEFAULT_TARGET_SIGMA, FILTERS, MAX_HORIZON, MOTIONS,
                                    AttackSpec, Bounds, EstimatorSpec, PlannerSpec,
                                    PlannerWeights, RobotSpec, Scenario, ScenarioError,
                                    TargetSpec)
from tracking.sensor import Channel, SensorModel
from tracking.zones import CommZone, SensingZone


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


def yaml_problem(exc: yaml.YAMLError) -> str:
    """Where and what a YAML error is, in one line (scenario, team and mocap files)."""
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


def is_int(v) -> bool:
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
        if not is_int(v):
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
            if not is_int(a) or a not in (0, 1):
                c.fail(f"{p}[{j}]", f"expected 0 or 1, got {_describe(a)}")
        assignment.append(tuple(int(a) for a in row))

    sensor = _parse_sensor(c, c.optional(data, "sensor", {}))

    est = c.mapping(c.optional(data, "estimator", {}), "estimator", (), ("Q", "P0", "filter"))
    d_est = EstimatorSpec()
    estimator = EstimatorSpec(
        Q=c.number(c.optional(est, "Q", d_est.Q), "estimator.Q", positive=True),
        P0=c.number(c.optional(est, "P0", d_est.P0), "estimator.P0", positive=True),
        filter=c.string(c.optional(est, "filter", d_est.filter), "estimator.filter",
                        choices=FILTERS),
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
                                 "max_iter", "reassign_lost", "horizon"))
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
    horizon = c.optional(v, "horizon", 1)
    if isinstance(horizon, bool) or not isinstance(horizon, int) or not 1 <= horizon <= MAX_HORIZON:
        c.fail("planner.horizon", f"must be an integer in [1, {MAX_HORIZON}], got {horizon!r}")
    return PlannerSpec(weights=weights, max_iter=max_iter, reassign_lost=reassign,
                       horizon=horizon, **eps)


def parse_yaml(text: str, label: str) -> Scenario:
    """A scenario file's text → `Scenario`; every problem a one-line `ScenarioError`
    naming `label` (the file as the user wrote it)."""
    try:
        data = yaml.load(text, Loader=_Loader)  # noqa: S506 — _Loader is a SafeLoader
    except yaml.YAMLError as exc:
        raise ScenarioError(label, "yaml", yaml_problem(exc)) from None
    if data is None:
        raise ScenarioError(label, "scenario", "empty file, expected a mapping")
    return parse_scenario(data, label)
