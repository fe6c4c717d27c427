"""Scenario schema, the five shipped scenarios, the generator and `rtt scenarios`. (About 470
lines: one case per rule of SCENARIOS.md.)"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from rtt.scenarios_cmd import load_or_exit
from tracking.scenario import (
    SCENARIO_DIR,
    Bounds,
    ScenarioError,
    dump_yaml,
    load_scenario,
    make_scenario,
    parse_scenario,
    scenario_to_dict,
    shipped_scenarios,
)
from tracking.sensor import Channel, SensorModel
from tracking.zones import CommZone, SensingZone

SHIPPED = ["comm", "comm2", "mixed", "sensing", "sensing3"]
REPO = Path(__file__).resolve().parent.parent


def rtt(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "rtt.cli", *args], capture_output=True,
                          text=True, cwd=REPO, env=env, timeout=120)


def base() -> dict:
    """The sensing scenario as a plain mapping, exactly as the file holds it."""
    return yaml.safe_load((SCENARIO_DIR / "sensing.yaml").read_text())


def write(tmp_path: Path, data, name: str = "case.yaml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return path


def error_of(data) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "mem.yaml")
    return info.value


# --- the shipped five ---------------------------------------------------------------------


def test_shipped_list_is_the_five_sorted_with_one_line_descriptions():
    rows = shipped_scenarios()
    assert [n for n, _ in rows] == SHIPPED
    for name, description in rows:
        assert description and "\n" not in description
        assert load_scenario(name).name == name  # file stem and `name:` agree


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_common_values(name):
    s = load_scenario(name)
    assert s.steps == 300 and s.seed == 0
    assert s.sensor == SensorModel(Channel(15.0, 0.2), Channel(15.0, 0.2))
    assert (s.estimator.Q, s.estimator.P0) == (0.05, 0.2)
    assert all(t.velocity == (0.1, 0.0) and t.motion == "linear" for t in s.targets)
    assert all(r.u_max == s.u_max for r in s.robots)
    assert s.faults == ()
    assert Path(s.source).resolve() == (SCENARIO_DIR / f"{name}.yaml").resolve()


def test_sensing_values():
    s = load_scenario("sensing")
    assert s.dt == 0.1 and s.u_max == 1.0
    assert s.bounds == Bounds((-2.2, 2.2), (-2.2, 2.2))
    assert [r.start for r in s.robots] == [(-2.0, 0.6), (-2.0, -0.6)]
    assert [t.start for t in s.targets] == [(-1.0, 0.4), (-1.0, -0.4)]
    assert s.assignment_array().tolist() == [[1, 1], [1, 1]]
    assert s.sensing_zones == (SensingZone((0.1, 0.0), (0.3, 0.3), 0.1),)
    assert s.comm_zones == ()
    assert (s.attack.period, s.attack.recover_eps) == (1.0, 0.3)
    w = s.planner.weights
    assert (w.control, w.trace, w.sensing_slack, w.comm_slack) == (0.05, 10.0, 100.0, 100.0)
    assert (s.planner.eps_sensing, s.planner.eps_comm, s.planner.eps_comm_single) == (0.1, 0.2, 0.05)


def test_sensing3_values():
    s = load_scenario("sensing3")
    assert s.dt == 0.2 and s.bounds.as_tuple() == ((-5.0, 5.0), (-5.0, 5.0))
    assert [r.start for r in s.robots] == [(-2.5, -0.5), (-2.5, 0.5)]
    assert [t.start for t in s.targets] == [(-1.0, -0.8), (-1.0, 0.2)]
    assert [(z.mean, z.cov, z.clearance) for z in s.sensing_zones] == [
        ((0.0, -0.3), (0.7, 0.7), 0.1), ((-3.0, -2.0), (0.5, 0.5), 0.1),
        ((3.0, 1.5), (0.5, 0.5), 0.1)]
    assert (s.attack.period, s.attack.recover_eps) == (0.4, 0.2)
    w = s.planner.weights
    assert (w.control, w.trace, w.sensing_slack, w.comm_slack) == (0.01, 5.0, 10.0, 10.0)
    assert (s.planner.eps_sensing, s.planner.eps_comm) == (0.05, 0.2)


def test_comm_values():
    s = load_scenario("comm")
    assert s.dt == 0.1 and s.u_max == 0.5
    assert s.assignment_array().tolist() == [[1, 0], [0, 1]]
    assert s.sensing_zones == ()
    assert s.comm_zones == (CommZone((0.1, 0.0), (0.3, 0.3), 0.1),)
    assert s.attack.recover_eps == 0.2
    assert (s.planner.eps_sensing, s.planner.eps_comm, s.planner.eps_comm_single) == (0.05, 0.1, 0.05)


def test_comm2_values():
    s = load_scenario("comm2")
    assert (s.n_robots, s.n_targets) == (2, 4)
    assert [r.start for r in s.robots] == [(-2.0, 0.8), (-2.0, -0.8)]
    assert [t.start for t in s.targets] == [(-1.5, 0.6), (-1.5, 0.3), (-1.5, -0.3), (-1.5, -0.6)]
    a = s.assignment_array()
    assert a.shape == (2, 4) and a.dtype.kind == "i"
    assert a.tolist() == [[1, 1, 0, 0], [0, 0, 1, 1]]
    assert [(z.mean, z.cov, z.ratio) for z in s.comm_zones] == [
        ((-0.3, 0.0), (0.3, 0.3), 0.1), ((1.0, 0.2), (0.2, 0.2), 0.1)]
    assert s.u_max == 0.5
    assert (s.planner.eps_comm, s.planner.eps_comm_single) == (0.1, 0.1)


def test_mixed_values():
    s = load_scenario("mixed")
    assert s.dt == 0.2 and s.u_max == 0.5 and s.bounds.x == (-4.0, 4.0)
    assert [r.start for r in s.robots] == [(-3.3, -1.2), (-3.3, 1.2)]
    assert [t.start for t in s.targets] == [(-2.5, -0.7), (-2.5, 0.7)]
    assert [(z.mean, z.cov[0]) for z in s.sensing_zones] == [
        ((2.2, 1.0), 0.2), ((-2.5, -2.0), 0.4), ((0.5, 1.5), 0.3)]
    assert [(z.mean, z.cov[0]) for z in s.comm_zones] == [((-0.5, 0.0), 0.5), ((2.5, -0.2), 0.3)]
    assert all(z.clearance == 0.1 for z in s.sensing_zones)
    assert all(z.ratio == 0.1 for z in s.comm_zones)
    assert s.attack.recover_eps == 0.15
    assert (s.planner.eps_sensing, s.planner.eps_comm) == (0.05, 0.05)


@pytest.mark.parametrize("name", SHIPPED)
def test_round_trip(name, tmp_path):
    s = load_scenario(name)
    assert parse_scenario(scenario_to_dict(s), s.source) == s
    # And through a file: the YAML that `show` prints loads back to the same scenario.
    path = write(tmp_path, dump_yaml(scenario_to_dict(s)))
    assert load_scenario(str(path)) == parse_scenario(scenario_to_dict(s), str(path))


def test_round_trip_keeps_non_defaults():
    d = base()
    d["robots"][1]["u_max"] = 0.3
    d["targets"][1].update(motion="random_walk", sigma=0.25)
    d["sensor"]["bearing"] = {"peak": 7.0, "shape": 0.0}
    d["planner"]["weights"]["comm_slack"] = 0.0
    d["faults"] = ["kill:leader@3"]
    d["estimator"]["filter"] = "iplf"
    d["planner"]["horizon"] = 5
    s = parse_scenario(d, "mem.yaml")
    again = parse_scenario(scenario_to_dict(s), "mem.yaml")
    assert again == s
    assert again.planner.horizon == 5
    assert (again.targets[1].sigma, again.robots[1].u_max, again.faults) == (0.25, 0.3, ("kill:leader@3",))
    assert again.estimator.filter == "iplf"


def test_bounds_contains_is_inclusive():
    b = Bounds((-1.0, 1.0), (0.0, 2.0))
    assert b.contains((1.0, 2.0)) and b.contains((0.0, 1.0))
    assert not b.contains((1.01, 1.0)) and not b.contains((0.0, -0.1))


# --- defaults and accepted forms ------------------------------------------------------------


def test_defaults_fill_optional_sections():
    d = base()
    for key in ("sensor", "estimator", "planner", "faults"):
        del d[key]
    del d["zones"]["comm"]
    d["robots"][1]["u_max"] = 0.25
    d["targets"][0]["motion"] = "random_walk"
    s = parse_scenario(d, "mem.yaml")
    assert s.sensor == SensorModel()
    assert (s.estimator.Q, s.estimator.P0, s.estimator.filter) == (0.05, 0.2, "iekf")
    assert (s.planner.weights.trace, s.planner.eps_comm_single) == (10.0, 0.05)
    assert s.comm_zones == () and s.faults == ()
    assert [r.u_max for r in s.robots] == [1.0, 0.25]
    assert s.targets[0].sigma == 0.1


def test_partial_sections_keep_other_defaults():
    d = base()
    d["sensor"] = {"range": {"peak": 9.0}}
    d["planner"] = {"weights": {"trace": 3.0}, "eps_comm": 0.3}
    s = parse_scenario(d, "mem.yaml")
    assert s.sensor == SensorModel(Channel(9.0, 0.2), Channel(15.0, 0.2))
    assert (s.planner.weights.trace, s.planner.weights.control) == (3.0, 0.05)
    assert (s.planner.eps_comm, s.planner.eps_sensing) == (0.3, 0.1)


def test_scalar_cov_means_isotropic_and_ints_become_floats():
    d = base()
    d["zones"]["sensing"][0]["cov"] = 0.3
    d["robots"][0]["start"] = [-2, 1]
    s = parse_scenario(d, "mem.yaml")
    assert s.sensing_zones[0].cov == (0.3, 0.3)
    assert s.robots[0].start == (-2.0, 1.0) and isinstance(s.robots[0].start[0], float)


def test_exponent_without_dot_is_a_number_and_faults_are_kept(tmp_path):
    text = (SCENARIO_DIR / "sensing.yaml").read_text()
    text = text.replace("estimator: {Q: 0.05, P0: 0.2}", "estimator: {Q: 5e-2, P0: 0.2}")
    text = text.replace("faults: []", "faults: ['kill:robot1@5', 'cut:robot0@2+3']")
    s = load_scenario(str(write(tmp_path, text)))
    assert s.estimator.Q == 0.05
    assert s.faults == ("kill:robot1@5", "cut:robot0@2+3")


# --- rejected input, in process --------------------------------------------------------------


def _set(path: str, value):
    """A mutation of base() at a dotted path; value DELETE removes the key."""
    def mutate(d):
        node, keys = d, path.replace("]", "").replace("[", ".").split(".")
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node[k]
        last = int(keys[-1]) if isinstance(node, list) else keys[-1]
        if value is DELETE:
            del node[last]
        else:
            node[last] = value
        return d
    return mutate


DELETE = object()

BAD = [
    # (mutation, field, words in the problem)
    (_set("dt", 0.0), "dt", "positive"),
    (_set("dt", -0.1), "dt", "positive"),
    (_set("dt", float("nan")), "dt", "finite"),
    (_set("dt", True), "dt", "boolean"),
    (_set("dt", "fast"), "dt", "number"),
    (_set("steps", 0), "steps", "positive"),
    (_set("steps", 300.5), "steps", "integer"),
    (_set("seed", -1), "seed", "non-negative"),
    (_set("u_max", 0), "u_max", "positive"),
    (_set("name", ""), "name", "empty"),
    (_set("description", "two\nlines"), "description", "single line"),
    (_set("bounds.x", [2.0, -2.0]), "bounds.x", "below max"),
    (_set("bounds.y", [1.0]), "bounds.y", "2 numbers"),
    (_set("bounds.z", [0, 1]), "bounds.z", "unknown field"),
    (_set("robots", []), "robots", "empty"),
    (_set("robots[1].id", 2), "robots[1].id", "expected 1"),
    (_set("robots[0].start", [-2.0, 3.0]), "robots[0].start", "outside the bounds"),
    (_set("robots[0].start", [-2.0, 0.6, 0.0]), "robots[0].start", "2 numbers"),
    (_set("robots[0].u_max", -1.0), "robots[0].u_max", "positive"),
    (_set("robots[0].strat", [0, 0]), "robots[0].strat", "did you mean 'start'"),
    (_set("targets[0].motion", "zigzag"), "targets[0].motion", "unknown value"),
    (_set("targets[1].id", 0), "targets[1].id", "expected 1"),
    (_set("targets[0].sigma", -0.1), "targets[0].sigma", "non-negative"),
    (_set("targets[0].velocity", None), "targets[0].velocity", "null"),
    (_set("targets[1].start", [5.0, 0.0]), "targets[1].start", "outside the bounds"),
    (_set("assignment", [[1, 1]]), "assignment", "2x2"),
    (_set("assignment", [[1, 1], [1, 1, 0]]), "assignment[1]", "2 columns"),
    (_set("assignment", [[1, 2], [1, 1]]), "assignment[0][1]", "0 or 1"),
    (_set("assignment", [[True, 1], [1, 1]]), "assignment[0][0]", "0 or 1"),
    (_set("sensor.range.peak", 0.0), "sensor.range.peak", "positive"),
    (_set("sensor.bearing.shape", -0.2), "sensor.bearing.shape", "non-negative"),
    (_set("estimator.Q", 0.0), "estimator.Q", "positive"),
    (_set("estimator.P0", -0.2), "estimator.P0", "positive"),
    (_set("estimator.R", 1.0), "estimator.R", "unknown field"),
    (_set("estimator.filter", "ukf"), "estimator.filter", "unknown value"),
    (_set("planner.eps_sensing", 0.5), "planner.eps_sensing", "(0, 0.5)"),
    (_set("planner.eps_comm", 0.0), "planner.eps_comm", "(0, 0.5)"),
    (_set("planner.weights.trace", -1.0), "planner.weights.trace", "non-negative"),
    (_set("planner.horizon", 0), "planner.horizon", "[1, 20]"),
    (_set("planner.horizon", 2.5), "planner.horizon", "integer"),
    (_set("planner.horizon", True), "planner.horizon", "integer"),
    (_set("planner.weights.tracee", 1.0), "planner.weights.tracee", "did you mean 'trace'"),
    (_set("zones.sensing[0].cov", [0.3, -0.3]), "zones.sensing[0].cov[1]", "positive"),
    (_set("zones.sensing[0].cov", -0.3), "zones.sensing[0].cov", "positive"),
    (_set("zones.sensing[0].clearance", 0.0), "zones.sensing[0].clearance", "positive"),
    (_set("zones.sensing[0].ratio", 0.1), "zones.sensing[0].ratio", "unknown field"),
    (_set("zones.comm", [{"mean": [0, 0], "cov": 0.3, "ratio": 0}]), "zones.comm[0].ratio",
     "positive"),
    (_set("zones.comm", [{"mean": [0, 0], "cov": 0.3}]), "zones.comm[0].ratio", "missing"),
    (_set("attack.period", 0.0), "attack.period", "positive"),
    (_set("attack.recover_eps", -0.3), "attack.recover_eps", "positive"),
    (_set("attack", DELETE), "attack", "missing field"),
    (_set("faults", [3]), "faults[0]", "string"),
    (_set("zones", DELETE), "zones", "missing field"),
]


@pytest.mark.parametrize("mutate,field,words", BAD, ids=[f"{b[1]}:{b[2]}" for b in BAD])
def test_bad_values_name_field_and_problem(mutate, field, words):
    e = error_of(mutate(base()))
    assert (e.file, e.field) == ("mem.yaml", field)
    assert words in e.problem
    assert str(e) == f"mem.yaml: {field}: {e.problem}"
    assert "\n" not in str(e)


def test_non_mapping_is_rejected(tmp_path):
    assert error_of([1, 2]).field == "scenario"
    with pytest.raises(ScenarioError, match="empty"):
        load_scenario(str(write(tmp_path, "")))
    with pytest.raises(ScenarioError, match="mapping"):
        load_scenario(str(write(tmp_path, "- 1\n- 2\n")))


def test_duplicate_key_is_a_yaml_error(tmp_path):
    text = (SCENARIO_DIR / "sensing.yaml").read_text().replace("steps: 300", "steps: 300\ndt: 0.2")
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(write(tmp_path, text)))
    assert info.value.field == "yaml" and "duplicate key 'dt'" in info.value.problem


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(tmp_path / "absent.yaml"))
    assert info.value.field == "file"
    with pytest.raises(ScenarioError):
        load_scenario(str(tmp_path) + "/")


def test_load_or_exit(tmp_path, capsys):
    assert load_or_exit("comm").name == "comm"
    with pytest.raises(SystemExit) as info:
        load_or_exit("nonesuch")
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err == ("nonesuch: scenario: unknown scenario "
                   "(shipped: comm, comm2, mixed, sensing, sensing3)\n")


# --- rejected input, through the command line ------------------------------------------------


def _check_one_line(proc, path, field, words):
    assert proc.returncode == 2, proc
    assert proc.stdout == ""
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"{path}: {field}: "), lines[0]
    assert words in lines[0]


CLI_BAD = [
    ("missing", _set("dt", DELETE), "dt", "missing field"),
    ("shape", _set("assignment", [[1, 1, 1], [1, 1, 1]]), "assignment[0]", "2 columns"),
    ("negcov", _set("zones.sensing[0].cov", [-0.3, 0.3]), "zones.sensing[0].cov[0]", "positive"),
    ("outside", _set("robots[1].start", [-2.5, -0.6]), "robots[1].start", "outside the bounds"),
    ("unknown", _set("targets[0].speed", 1.0), "targets[0].speed", "unknown field"),
    ("bool", _set("u_max", True), "u_max", "expected a number, got a boolean"),
]


@pytest.mark.parametrize("label,mutate,field,words", CLI_BAD, ids=[c[0] for c in CLI_BAD])
def test_check_reports_one_line(tmp_path, label, mutate, field, words):
    path = write(tmp_path, mutate(base()), f"{label}.yaml")
    _check_one_line(rtt("scenarios", "check", str(path)), path, field, words)


def test_check_malformed_yaml(tmp_path):
    path = write(tmp_path, "name: x\nrobots: [\n  {id: 0, start: [0, 0]\ndt: 0.1\n", "bad.yaml")
    proc = rtt("scenarios", "check", str(path))
    _check_one_line(proc, path, "yaml", "line ")


def test_unknown_scenario_name():
    proc = rtt("scenarios", "show", "nonesuch")
    _check_one_line(proc, "nonesuch", "scenario", "unknown scenario (shipped: comm, comm2, "
                                                  "mixed, sensing, sensing3)")


def test_check_mixed_good_and_bad(tmp_path):
    good = write(tmp_path, base(), "good.yaml")
    bad = write(tmp_path, _set("steps", -3)(base()), "bad.yaml")
    proc = rtt("scenarios", "check", str(good), str(bad))
    assert proc.returncode == 2
    assert proc.stdout.splitlines() == [f"ok {good}"]
    assert proc.stderr.splitlines() == [f"{bad}: steps: must be positive, got -3"]
    proc = rtt("scenarios", "check", str(good), *(str(SCENARIO_DIR / f"{n}.yaml") for n in SHIPPED))
    assert proc.returncode == 0 and proc.stderr == ""
    assert len(proc.stdout.splitlines()) == 6


def test_list_and_show():
    proc = rtt("scenarios")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert [ln.split()[0] for ln in lines] == SHIPPED
    # Descriptions start in one column.
    starts = {ln.index(desc) for ln, (_, desc) in zip(lines, shipped_scenarios())}
    assert starts == {len("sensing3") + 2}
    proc = rtt("scenarios", "show", "comm2")
    assert proc.returncode == 0, proc.stderr
    assert parse_scenario(yaml.safe_load(proc.stdout), "x") == parse_scenario(
        scenario_to_dict(load_scenario("comm2")), "x")


def test_make_through_cli(tmp_path):
    proc = rtt("scenarios", "make", "--robots", "4", "--targets", "3", "--seed", "7",
               "--sensing-zones", "1", "--comm-zones", "0")
    assert proc.returncode == 0, proc.stderr
    path = write(tmp_path, proc.stdout, "gen.yaml")
    s = load_scenario(str(path))
    assert (s.n_robots, s.n_targets, len(s.sensing_zones), len(s.comm_zones)) == (4, 3, 1, 0)
    assert rtt("scenarios", "check", str(path)).stdout == f"ok {path}\n"
    assert rtt("scenarios", "make", "--robots", "0", "--targets", "1").returncode == 2


# --- generator ---------------------------------------------------------------------------------


@pytest.mark.parametrize("m,n", [(1, 1), (2, 3), (5, 2), (16, 16), (3, 9)])
def test_make_scenario_parses_and_covers_everyone(m, n):
    d = make_scenario(m, n, seed=0)
    s = parse_scenario(copy.deepcopy(d), "gen")
    assert (s.n_robots, s.n_targets) == (m, n)
    assert (len(s.sensing_zones), len(s.comm_zones)) == (3, 2)
    assert (s.dt, s.steps) == (0.1, 300)
    a = s.assignment_array()
    assert (a.sum(axis=0) >= 1).all() and (a.sum(axis=1) >= 1).all()
    # Targets stay inside the field for the whole run.
    for t in s.targets:
        end = np.add(t.start, np.multiply(t.velocity, s.dt * s.steps))
        assert s.bounds.contains(end)
    assert all(t.motion == "linear" and t.velocity == (0.1, 0.0) for t in s.targets)
    # The field grows with the team.
    assert s.bounds.x == pytest.approx((-(2 + 0.5 * max(m, n) ** 0.5), 2 + 0.5 * max(m, n) ** 0.5), abs=1e-3)


def test_make_scenario_repeatable_per_seed():
    assert make_scenario(6, 4, seed=3) == make_scenario(6, 4, seed=3)
    assert make_scenario(6, 4, seed=3)["zones"] != make_scenario(6, 4, seed=4)["zones"]
    assert make_scenario(6, 4, 0, sensing_zones=0, comm_zones=5)["zones"]["sensing"] == []
    with pytest.raises(ValueError):
        make_scenario(0, 3, 0)


def test_a_plain_install_runs_a_shipped_scenario_from_another_directory(tmp_path):
    """The shipped scenarios lay beside the packages, not in one, so only an editable
    install found them: a plain install said "sensing: scenario: unknown scenario
    (shipped: )" and exited 2. (A copy installed with --target stands for a fresh venv:
    it is what such a venv's site-packages would hold.)"""
    site = tmp_path / "site"
    build = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                            "--target", str(site), str(REPO)],
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = dict(os.environ, PYTHONPATH=str(site))  # the copy, ahead of the editable install
    run = subprocess.run([sys.executable, "-c", "import tracking; print(tracking.__file__)"],
                         capture_output=True, text=True, cwd=elsewhere, env=env)
    assert run.stdout.startswith(str(site)), run.stdout + run.stderr
    run = subprocess.run([sys.executable, "-m", "rtt.cli", "run", "sensing", "--transport",
                          "memory", "--steps", "5", "--out", "out", "--quiet", "--no-report"],
                         capture_output=True, text=True, cwd=elsewhere, env=env, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert (elsewhere / "out" / "metrics.json").is_file()


def test_the_convoys_of_results_md_load_and_say_what_they_are():
    """benchmarks/convoys/ holds the collaboration study of docs/results.md; its command
    runs them by path, so a file the schema refuses would break the doc's figures."""
    files = sorted((SCENARIO_DIR.parents[1] / "benchmarks" / "convoys").glob("*.yaml"))
    assert len(files) == 6
    for f in files:
        s = load_scenario(str(f))
        assert s.name == f.stem and len(s.robots) == len(s.targets) >= 3
        assert len(s.sensing_zones) == 1 and not s.comm_zones
