"""The planner against the EKF it plans for, its margins, its warm start and its fallback."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import rtt.planner_cache as build
import tracking.planner as planner_mod
from tracking.planner import PlanInput, Planner, PlanShape, Weights, planner_for, posterior_traces
from tracking.sensor import SensorModel, jacobian, noise_cov
from tracking.zones import CommZone, SensingZone, chance_residual, margin_coefficient

SENSOR = SensorModel()
DT = 0.1
BOUNDS = ((-2.2, 2.2), (-2.2, 2.2))
EPS_S, EPS_C = 0.05, 0.1


@pytest.fixture(scope="module")
def trio() -> Planner:
    return Planner(PlanShape(3, 2, 1, 1), DT, SENSOR, compiled=False)


@pytest.fixture(scope="module")
def pair() -> Planner:
    return Planner(PlanShape(2, 2, 1, 1), DT, SENSOR, compiled=False)


@pytest.fixture(scope="module")
def single() -> Planner:
    return Planner(PlanShape(1, 1, 1, 1), DT, SENSOR, compiled=False)


def make_input(positions, targets, *, assignment=None, covs=None, sensing=(), comm=(),
               u_max=1.0, weights=Weights(), use_c_star=True, active=None) -> PlanInput:
    pos = np.asarray(positions, float).reshape(-1, 2)
    tgt = np.asarray(targets, float).reshape(-1, 2)
    m, n = len(pos), len(tgt)
    return PlanInput(
        positions=pos, u_max=np.full(m, u_max), bounds=BOUNDS,
        active=np.ones(m, bool) if active is None else np.asarray(active, bool),
        can_sense=np.ones(m, bool),
        assignment=np.ones((m, n)) if assignment is None else np.asarray(assignment, float),
        target_means=tgt,
        target_prior_covs=np.tile(0.25 * np.eye(2), (n, 1, 1)) if covs is None else covs,
        sensing_zones=list(sensing), comm_zones=list(comm), eps_sensing=EPS_S, eps_comm=EPS_C,
        weights=weights, use_c_star=use_c_star)


def ekf_trace(robots: np.ndarray, target: np.ndarray, prior: np.ndarray) -> float:
    return float(np.trace(ekf_posterior(robots, target, prior)))


def ekf_posterior(robots: np.ndarray, target: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """P⁻ − K S Kᵀ with S = H P⁻ Hᵀ + R, the EKF's own form."""
    if len(robots) == 0:
        return np.array(prior, float)
    h = np.vstack([jacobian(r, target) for r in robots])
    r = np.zeros((2 * len(robots), 2 * len(robots)))
    for k, rob in enumerate(robots):
        r[2 * k:2 * k + 2, 2 * k:2 * k + 2] = noise_cov(rob, target, SENSOR)
    s = h @ prior @ h.T + r
    k = prior @ h.T @ np.linalg.inv(s)
    return prior - k @ s @ k.T


def spd(a: float, b: float, c: float) -> np.ndarray:
    low = np.array([[a, 0.0], [b, c]])
    return low @ low.T + 0.01 * np.eye(2)


coord = st.floats(-2.0, 2.0)
point = st.tuples(coord, coord)


@settings(max_examples=60, deadline=None)
@given(robots=st.lists(point, min_size=3, max_size=3),
       targets=st.lists(point, min_size=2, max_size=2),
       u=st.lists(st.floats(-1, 1), min_size=6, max_size=6),
       chol=st.lists(st.tuples(st.floats(0.1, 1.0), st.floats(-0.5, 0.5), st.floats(0.1, 1.0)),
                     min_size=2, max_size=2),
       mask=st.lists(st.booleans(), min_size=6, max_size=6))
def test_information_form_trace_equals_ekf_posterior(trio, robots, targets, u, chol, mask):
    pos, tgt = np.array(robots), np.array(targets)
    nxt = pos + DT * np.array(u).reshape(3, 2)
    # keep S well conditioned: the S form loses digits when a robot sits on a target
    assume(np.min(np.linalg.norm(nxt[:, None] - tgt[None], axis=2)) > 0.05)
    covs = np.array([spd(*c) for c in chol])
    assignment = np.array(mask, float).reshape(3, 2)
    inp = make_input(pos, tgt, assignment=assignment, covs=covs)
    got = posterior_traces(trio, inp, np.array(u).reshape(3, 2))
    for j in range(2):
        seen = nxt[assignment[:, j] > 0]
        assert got[j] == pytest.approx(ekf_trace(seen, tgt[j], covs[j]), rel=1e-9, abs=1e-9)
    # one more robot on a target never raises its trace
    for i in range(3):
        for j in range(2):
            more = assignment.copy()
            more[i, j] = 1.0
            less = assignment.copy()
            less[i, j] = 0.0
            t_more = posterior_traces(trio, make_input(pos, tgt, assignment=more, covs=covs),
                                      np.array(u).reshape(3, 2))[j]
            t_less = posterior_traces(trio, make_input(pos, tgt, assignment=less, covs=covs),
                                      np.array(u).reshape(3, 2))[j]
            assert t_more <= t_less + 1e-12


def test_robots_close_in_on_their_targets(pair):
    pair.reset()
    pos = np.array([[-2.0, 0.6], [-2.0, -0.6]])
    tgt = np.array([[-1.0, 0.4], [-1.0, -0.4]])

    def dist(p):
        return float(np.linalg.norm(p[:, None] - tgt[None], axis=2).min(axis=1).sum())

    start = dist(pos)
    history = [start]
    for _ in range(8):
        res = pair.solve(make_input(pos, tgt))
        assert res.ok and not res.fallback
        pos = pos + DT * res.u
        history.append(dist(pos))
    assert all(b < a for a, b in zip(history, history[1:])), history
    assert history[-1] < start - 0.3


def residual_at(x, zone, eps) -> float:
    return chance_residual(zone.mean[0] - x[0], zone.mean[1] - x[1], zone.cov, zone.clearance,
                           margin_coefficient(eps))


def test_known_zone_in_the_way_is_kept_clear_without_slack(single):
    single.reset()
    zone = SensingZone(mean=(0.0, 0.05), cov=(0.02, 0.02), clearance=0.3)
    pos = np.array([[-1.2, 0.0]])
    tgt = np.array([[1.2, 0.0]])
    closest = np.inf
    for _ in range(40):
        res = single.solve(make_input(pos, tgt, sensing=[zone]))
        assert res.ok and not res.fallback
        pos = pos + DT * res.u
        assert res.sensing_slack.max() <= 1e-6
        assert residual_at(pos[0], zone, EPS_S) >= -1e-6
        closest = min(closest, float(np.hypot(*(pos[0] - zone.mean))))
    assert pos[0, 0] > 0.3, "the robot detours around the zone to reach the target"
    assert closest < 0.8, "the margin was active, not trivially far"


def test_margin_that_cannot_hold_is_relaxed_by_slack(single):
    single.reset()
    zone = SensingZone(mean=(0.0, 0.0), cov=(0.1, 0.1), clearance=0.5)
    # (not within ~1 cm of the centre: there â = a/sqrt(a·a + 1e-4) shrinks, so the
    # residual has a spurious local maximum at the centre itself)
    res = single.solve(make_input([[0.2, 0.1]], [[-1.0, 0.0]], sensing=[zone], u_max=0.01))
    assert res.ok and not res.fallback
    assert res.sensing_slack[0, 0] > 0.1
    # the slack is priced at 100 per metre: the robot still backs out of the zone, away from
    # its target
    assert res.u[0] @ np.array([0.2, 0.1]) > 0


def test_comm_margin_uses_distance_to_teammate(pair):
    pair.reset()
    zone = CommZone(mean=(0.0, 0.0), cov=(0.01, 0.01), ratio=0.5)
    # the zone lies 0.6 from robot 0 whose teammate is 2 m away: δ·c* ≈ 1 > 0.6
    inp = make_input([[0.6, 0.0], [2.0, 1.6]], [[1.0, 0.0]] * 2, comm=[zone], u_max=0.05)
    with_c = pair.solve(inp)
    pair.reset()
    inp.use_c_star = False
    alone = pair.solve(inp)
    assert with_c.ok and alone.ok
    assert with_c.comm_slack[0, 0] > 1e-3
    assert alone.comm_slack[0, 0] <= 1e-6


def test_inactive_robot_stays_put_and_escape_plan_leaves_zone(pair, single):
    pair.reset()
    res = pair.solve(make_input([[-2.0, 0.6], [-2.0, -0.6]], [[-1.0, 0.4], [-1.0, -0.4]],
                                active=[True, False]))
    assert res.ok and np.all(res.u[1] == 0.0) and np.linalg.norm(res.u[0]) > 0.1
    single.reset()
    zone = SensingZone(mean=(0.0, 0.0), cov=(0.05, 0.05), clearance=0.4)
    res = single.solve(make_input([[0.1, 0.1]], [[-1.0, -1.0]], sensing=[zone],
                                  weights=Weights(trace=0.0), use_c_star=False))
    assert res.ok and res.u[0] @ np.array([1.0, 1.0]) > 0.5


def test_built_once_and_shared(monkeypatch):
    monkeypatch.setenv("RTT_PLANNER_COMPILE", "0")
    shape = PlanShape(2, 2, 1, 1)
    planner = planner_for(shape, DT, SENSOR)
    builds = planner_mod.BUILD_COUNT
    # A second owner gets its own planner (its own warm start) on the same built solver.
    other = planner_for(shape, DT, SENSOR)
    assert other is not planner and other.solver is planner.solver
    assert planner_mod.BUILD_COUNT == builds
    solver = planner.solver
    pos = np.array([[-2.0, 0.6], [-2.0, -0.6]])
    for _ in range(20):
        res = planner.solve(make_input(pos, [[-1.0, 0.4], [-1.0, -0.4]]))
        pos = pos + DT * res.u
    assert planner_mod.BUILD_COUNT == builds
    assert planner.solver is solver


def test_per_robot_zone_mask_only_binds_the_robot_that_knows():
    """`individual`: a zone known to robot 0 alone constrains robot 0, not robot 1."""
    from tracking.zones import SensingZone, chance_residual, margin_coefficient
    planner = planner_for(PlanShape(2, 2, 1, 0), DT, SENSOR)
    zone = SensingZone((-1.6, 0.0), (0.05, 0.05), 0.3)
    pos = np.array([[-1.6, 0.25], [-1.6, -0.25]])  # both deep inside the margin (≈ 0.59 m)
    base = make_input(pos, [[-1.0, 0.4], [-1.0, -0.4]], sensing=[zone])

    def solve(mask):
        kw = {k: getattr(base, k) for k in base.__dataclass_fields__}
        res = planner.solve(PlanInput(**dict(kw, sensing_mask=mask)))
        nxt = pos + DT * res.u
        r = [chance_residual(*(np.array(zone.mean) - x), zone.cov, zone.clearance,
                             margin_coefficient(EPS_S)) for x in nxt]
        return res, r

    both, r_both = solve(None)
    assert both.ok and both.sensing_slack[1, 0] > 1e-3  # robot 1 bound: it pays slack
    only0, r_only = solve(np.array([[True], [False]]))
    assert only0.ok
    assert r_only[1] < 0 and only0.sensing_slack[1, 0] == 0.0  # inside, free: slot is off
    assert r_only[0] + only0.sensing_slack[0, 0] >= -1e-6 and only0.sensing_slack[0, 0] > 1e-3

def within(u, inp: PlanInput) -> bool:
    from tracking.planner import control_bounds

    lo, hi = control_bounds(inp.positions, inp.u_max, inp.bounds, DT, inp.active)
    return bool(np.all(u >= lo - 1e-12) and np.all(u <= hi + 1e-12))


def test_fallback_on_nan_keeps_last_command_and_escapes_zones(pair):
    pair.reset()
    good = make_input([[2.15, 0.6], [-2.0, -0.6]], [[-1.0, 0.4], [-1.0, -0.4]])
    first = pair.solve(good)
    assert first.ok
    bad = make_input(good.positions, [[np.nan, 0.4], [-1.0, -0.4]])
    res = pair.solve(bad)
    assert res.fallback and not res.ok
    assert within(res.u, bad)
    np.testing.assert_allclose(res.u, first.u)
    zone = SensingZone(mean=(-2.0, -0.5), cov=(0.05, 0.05), clearance=0.3)
    bad.sensing_zones = [zone]
    res = pair.solve(bad)
    assert res.fallback and within(res.u, bad)
    assert res.u[1, 1] < -0.5, "robot 1, inside the zone, steps away from its centre"
    wrong = make_input([[0.0, 0.0]], [[1.0, 0.0]])  # one robot for a two-robot planner
    res = pair.solve(wrong)
    assert res.fallback and res.u.shape == (2, 2) and np.all(np.isfinite(res.u))


def test_a_held_command_never_carries_a_robot_into_a_known_zone():
    """The 32 × 32 livelock: the coordinator's solves failed, the fallback held the command
    that had taken it into a comm zone, and it went back in every step after escaping."""
    from tracking.planner import fallback_command
    from tracking.zones import chance_residual

    zone = CommZone(mean=(0.0, 0.0), cov=(0.05, 0.05), ratio=0.5)
    kappa = margin_coefficient(EPS_C)
    # Robot 0 just outside the zone's margin, heading for its centre; robot 1 far away.
    x0 = next(np.array([x, 0.0]) for x in np.arange(-0.3, -3.0, -0.01)
              if chance_residual(-x, 0.0, zone.cov, 0.0, kappa) > 0)
    inp = make_input([x0, [1.5, 1.5]], [[1.0, 1.0]], comm=[zone])
    last = np.array([[1.0, 0.0], [0.0, -1.0]])
    u = fallback_command(inp, last, None, None, DT)
    np.testing.assert_array_equal(u[0], [0.0, 0.0])
    np.testing.assert_array_equal(u[1], last[1])
    inp.comm_zones = []  # an unknown zone is no reason to stop
    np.testing.assert_array_equal(fallback_command(inp, last, None, None, DT), last)
    # Nor is a sensing zone ahead (it costs the robot its readings, not the team its radio).
    k_s = margin_coefficient(EPS_S)
    ahead = next(SensingZone((x0[0] + d, 0.0), zone.cov, 0.0) for d in np.arange(3.0, 0.0, -0.01)
                 if chance_residual(d, 0.0, zone.cov, 0.0, k_s) > 0
                 and chance_residual(d - DT, 0.0, zone.cov, 0.0, k_s) < 0)
    inp.sensing_zones = [ahead]
    np.testing.assert_array_equal(fallback_command(inp, last, None, None, DT)[0], last[0])


def test_solver_stopped_early_is_not_ok_and_stays_in_bounds():
    tiny = Planner(PlanShape(2, 2, 1, 1), DT, SENSOR, compiled=False, max_iter=1)
    inp = make_input([[-2.0, 0.6], [-2.0, -0.6]], [[1.0, 0.4], [1.0, -0.4]],
                     sensing=[SensingZone((-1.95, 0.5), (0.05, 0.05), 0.3)])
    res = tiny.solve(inp)
    assert not res.ok and res.iterations == 1
    assert within(res.u, inp)
    if not res.fallback:  # the cut-off iterate is kept only if it honours every margin
        zone = inp.sensing_zones[0]
        x1 = inp.positions[0] + DT * res.u[0]
        assert residual_at(x1, zone, EPS_S) + res.sensing_slack[0, 0] >= -1e-6


def test_warm_start_needs_no_more_iterations_than_cold(pair):
    zone = SensingZone(mean=(-1.5, 0.0), cov=(0.05, 0.05), clearance=0.3)
    pos = np.array([[-2.0, 0.6], [-2.0, -0.6]])
    tgt = np.array([[-1.0, 0.4], [-1.0, -0.4]])
    pair.reset()
    first = pair.solve(make_input(pos, tgt, sensing=[zone]))
    moved = pos + DT * first.u
    warm = pair.solve(make_input(moved, tgt + 0.01, sensing=[zone]))
    pair.reset()
    cold = pair.solve(make_input(moved, tgt + 0.01, sensing=[zone]))
    assert warm.ok and cold.ok
    assert warm.iterations <= cold.iterations
    np.testing.assert_allclose(warm.u, cold.u, atol=1e-5)
    # the warm start is really used: re-solving the same problem needs less than cold
    again = pair.solve(make_input(moved, tgt + 0.01, sensing=[zone]))
    assert again.ok and again.iterations < cold.iterations


def test_a_warm_start_the_solver_cannot_leave_is_retried_cold(pair, monkeypatch):
    """At 16×16 the warm start once became one sqpmethod left after 0 iterations,
    infeasible; kept, it failed every step after (153 fallbacks in 300 steps). The stuck
    attempt is retried once from zero controls, whose answer is used and kept."""
    inp = make_input([[-2.0, 0.6], [-2.0, -0.6]], [[-1.0, 0.4], [-1.0, -0.4]])
    pair.reset()
    reference = pair.solve(inp)
    pair.reset()
    pair._x0[pair._lay.u] = 0.3  # a warm start that is not zero controls
    real, starts = pair._attempt, []

    def stuck_when_warm():
        starts.append(pair._x0[pair._lay.u].copy())
        if np.any(starts[-1] != 0.0):
            pair._x[:] = np.nan  # what it left: nothing usable
            return False, {"iter_count": 0, "return_status": "Maximum_Iterations_Exceeded"}
        return real()

    monkeypatch.setattr(pair, "_attempt", stuck_when_warm)
    res = pair.solve(inp)
    assert len(starts) == 2 and np.all(starts[1] == 0.0)
    assert not res.fallback and res.ok
    np.testing.assert_allclose(res.u, reference.u, atol=1e-5)
    np.testing.assert_allclose(pair._x0[pair._lay.u].reshape(2, 2), res.u, atol=1e-6)


def test_a_solver_stopped_after_iterating_is_not_retried(pair, monkeypatch):
    """Only the stuck case is retried: an attempt that spent its iterations already cost
    a step's budget."""
    pair.reset()
    calls = []
    monkeypatch.setattr(pair, "_attempt", lambda: calls.append(1) or (
        False, {"iter_count": 6, "return_status": "Infeasible_Problem_Detected"}))
    res = pair.solve(make_input([[-2.0, 0.6], [-2.0, -0.6]], [[-1.0, 0.4], [-1.0, -0.4]]))
    assert res.fallback and len(calls) == 1


@pytest.mark.skipif(build._compiler() is None, reason="no C compiler")
def test_compiled_planner_matches_interpreter_and_is_cached(tmp_path, single):
    shape = PlanShape(1, 1, 1, 1)
    first = Planner(shape, DT, SENSOR, compiled=True, cache_dir=str(tmp_path))
    assert first.compiled
    again = Planner(shape, DT, SENSOR, compiled=True, cache_dir=str(tmp_path))
    assert again.compiled and again.build_seconds < first.build_seconds
    zone = SensingZone(mean=(0.0, 0.05), cov=(0.02, 0.02), clearance=0.3)
    inp = make_input([[-0.7, 0.0]], [[1.2, 0.0]], sensing=[zone])
    single.reset()
    a, b = again.solve(inp), single.solve(inp)
    assert a.ok and b.ok
    np.testing.assert_allclose(a.u, b.u, atol=1e-6)
    shutil.rmtree(tmp_path, ignore_errors=True)


@pytest.mark.skipif(build._compiler() is None, reason="no C compiler")
def test_compiling_a_shape_prints_no_qpoases_banner(tmp_path, capfd):
    """`rtt plan-build` printed qpOASES' licence banner (C++, file descriptor 1) twice per
    shape into its own output: making the solver to generate code from must be silenced
    like making the one that solves."""
    assert build.ensure_compiled(PlanShape(1, 1, 0, 0), DT, SENSOR, cache_dir=str(tmp_path))
    assert "qpOASES" not in capfd.readouterr().out


def test_broken_compiler_falls_back_to_interpreter(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    planner = Planner(PlanShape(1, 1, 0, 0), DT, SENSOR, compiled=True,
                      cache_dir=str(tmp_path))
    assert not planner.compiled
    assert planner.solve(make_input([[0.0, 0.0]], [[1.0, 0.0]])).ok


def test_large_shapes_compile_in_the_background_by_default(monkeypatch):
    monkeypatch.delenv("RTT_PLANNER_COMPILE", raising=False)
    assert build.compile_mode(None, PlanShape(32, 32, 3, 2)) == "background"
    assert build.compile_mode(None, PlanShape(4, 4, 3, 2)) == "inline"
    assert build.compile_mode(True, PlanShape(32, 32, 3, 2)) == "inline"
    assert build.compile_mode(False, PlanShape(1, 1, 0, 0)) == "off"


def test_tracking_alone_plans_in_the_vm_and_touches_no_disk(tmp_path):
    """tracking/ does no I/O: without rtt (which installs the compiling source) a planner is
    CasADi's VM and nothing is written to the planner cache, even for a shape rtt compiles
    inline. Before the compile moved to rtt, tracking.planner compiled into the cache."""
    import json
    import os
    import subprocess
    import sys

    code = ("import json, sys, numpy as np\n"
            "from tracking.planner import PlanShape, planner_for\n"
            "from tracking.sensor import SensorModel\n"
            "p = planner_for(PlanShape(1, 1, 0, 0), 0.1, SensorModel())\n"
            "print(json.dumps({'compiled': p.compiled, 'rtt': 'rtt' in sys.modules,\n"
            "                  'subprocess': 'subprocess' in sys.modules}))\n")
    env = dict(os.environ, RTT_CACHE_DIR=str(tmp_path), RTT_PLANNER_COMPILE="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True)
    seen = json.loads(out.stdout.strip().splitlines()[-1])
    assert seen == {"compiled": False, "rtt": False, "subprocess": False}
    assert not any(tmp_path.iterdir())


def test_importing_rtt_makes_planners_compiled(tmp_path):
    """rtt's entry points plan with compiled solvers: its import installs the source."""
    # (this module imports rtt.planner_cache, so rtt's __init__ has run)
    from tracking.planner_solver import interpreted_solver, solver_source

    if build._compiler() is None:
        pytest.skip("no C compiler")
    assert solver_source() is not interpreted_solver
    p = Planner(PlanShape(1, 1, 0, 1), DT, SENSOR, compiled=True, cache_dir=str(tmp_path))
    assert p.compiled
    with pytest.raises(ValueError, match="compiling solver source"):
        interpreted_solver(PlanShape(1, 1, 0, 1), DT, SENSOR, max_iter=5, compiled=True)
