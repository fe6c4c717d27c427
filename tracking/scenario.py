"""Scenario files: load one (shipped by name, or any file by path), write one, make one.

The schema is the contract in SCENARIOS.md; the types are in `tracking.scenario_spec` and
the validation in `tracking.scenario_parse`, both re-exported here, where every caller
gets them.

Pure: numpy and PyYAML only.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import yaml

from tracking.scenario_parse import is_int, parse_scenario, parse_yaml
from tracking.scenario_spec import (DEFAULT_TARGET_SIGMA, MOTIONS, AttackSpec, Bounds,
                                    EstimatorSpec, PlannerSpec, RobotSpec, Scenario,
                                    ScenarioError, TargetSpec)

__all__ = ["SCENARIO_DIR", "MOTIONS", "DEFAULT_TARGET_SIGMA", "AttackSpec", "Bounds",
           "EstimatorSpec", "PlannerSpec", "RobotSpec", "Scenario", "ScenarioError",
           "TargetSpec", "parse_scenario", "load_scenario", "shipped_scenarios",
           "scenario_to_dict", "dump_yaml", "make_scenario"]

# Package data, so a plain (not editable) install ships them too.
SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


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
    return parse_yaml(text, label)


def with_options(s: Scenario, filter: str | None = None,
                 horizon: int | None = None) -> Scenario:
    """The scenario with its measurement update set to `filter` (FILTERS) and its planner's
    look-ahead to `horizon` steps; None keeps the file's. The `--filter` and `--horizon`
    flags of `rtt run`, its processes and `rtt bench`."""
    if filter is not None and filter != s.estimator.filter:
        s = dataclasses.replace(s, estimator=dataclasses.replace(s.estimator, filter=filter))
    if horizon is not None and horizon != s.planner.horizon:
        s = dataclasses.replace(s, planner=dataclasses.replace(s.planner, horizon=horizon))
    return s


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
        "estimator": {"Q": s.estimator.Q, "P0": s.estimator.P0, "filter": s.estimator.filter},
        "planner": {
            "weights": {k: getattr(s.planner.weights, k)
                        for k in ("control", "trace", "sensing_slack", "comm_slack")},
            "eps_sensing": s.planner.eps_sensing,
            "eps_comm": s.planner.eps_comm,
            "eps_comm_single": s.planner.eps_comm_single,
            **({"max_iter": s.planner.max_iter} if s.planner.max_iter is not None else {}),
            **({"horizon": s.planner.horizon} if s.planner.horizon != 1 else {}),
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
        if not is_int(value) or value < low:
            raise ValueError(f"{label} must be an integer >= {low}, got {value!r}")
    if not is_int(seed) or seed < 0:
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
