"""The receding-horizon planner (PlanShape.horizon > 1): its objective is the EKF's recursion
stage by stage, its Hessian is the Lagrangian's, every stage keeps the margins and the box,
its warm start is the last plan shifted, and a failed solve flies the last plan."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from tests.test_planner import BOUNDS, DT, SENSOR, ekf_posterior, make_input
from tracking.planner import Planner, PlanShape, Weights
from tracking.hessian_clip import ClippedHessian
from tracking.planner_horizon import predicted_information
from tracking.planner_model import build_problem
from tracking.zones import SensingZone, chance_residual, margin_coefficient

Q = 0.05
H = 4


@pytest.fixture(scope="module")
def lone() -> Planner:
    return Planner(PlanShape(1, 1, 1, 0, H), DT, SENSOR, compiled=False)


@pytest.fixture(scope="module")
def duo() -> Planner:
    return Planner(PlanShape(2, 2, 1, 1, H), DT, SENSOR, compiled=False)


def horizon_input(*args, **kw):
    inp = make_input(*args, **kw)
    inp.process_noise = Q
    return inp


def stage_positions(planner: Planner, x: np.ndarray, start: np.ndarray) -> list[np.ndarray]:
    lay, m = planner._lay, planner.shape.robots
    out, at = [], np.asarray(start, float).reshape(m, 2)
    for k in range(planner.shape.horizon):
        at = at + DT * x[lay.u_at(k)].reshape(m, 2)
        out.append(at)
    return out


def test_predicted_information_is_the_ekf_predict():
    y = np.array([[3.0, 0.7], [0.7, 2.0]])
    a, b, c = predicted_information(3.0, 0.7, 2.0, Q)
    np.testing.assert_allclose([[a, b], [b, c]], np.linalg.inv(np.linalg.inv(y) + Q * np.eye(2)))


def test_the_objective_is_the_ekf_recursion_stage_by_stage(duo):
    """With only the trace term on, f is Σ_k Σ_j trace(P⁺_jk) of an EKF that predicts
    P + Q·I between stages and updates at each stage's positions."""
    rng = np.random.default_rng(3)
    start = rng.uniform(-1, 1, (2, 2))
    targets = rng.uniform(-1, 1, (2, 2))
    inp = horizon_input(start, targets, weights=Weights(control=0.0, trace=1.0,
                                                        sensing_slack=0.0, comm_slack=0.0))
    duo._pack(inp)
    prob = build_problem(duo.shape, DT, SENSOR)
    x = np.zeros(duo._lay.n_x)
    x[:2 * 2 * H] = rng.uniform(-1, 1, 2 * 2 * H)
    f = float(ca.Function("f", [prob.x, prob.p], [prob.f])(x, duo._p))
    expected = 0.0
    for j, target in enumerate(targets):
        prior = 0.25 * np.eye(2)
        for pos in stage_positions(duo, x, start):
            post = ekf_posterior(pos, target, prior)
            expected += np.trace(post)
            prior = post + Q * np.eye(2)
    assert f == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("horizon", [2, 4, 5, 10])
def test_moves_cover_every_stage_and_the_first_two_stages_fly_their_own(horizon):
    """Move blocking: stage 0 (flown now) and stage 1 (what a failed solve flies next step)
    have their own command; the rest share, and every stage flies exactly one move."""
    lay = Planner(PlanShape(1, 1, 0, 0, horizon), DT, SENSOR, compiled=False)._lay
    assert sum(lay.blocks) == horizon and lay.blocks[:2] == (1, 1)
    assert [lay.move_of(k) for k in range(horizon)] == sorted(
        lay.move_of(k) for k in range(horizon))
    assert lay.move_of(0) == 0 and lay.move_of(1) == 1
    assert lay.move_of(horizon - 1) == lay.moves - 1
    assert lay.nu.start == 2 * lay.moves  # one robot: 2 controls a move, then the slacks


def test_a_held_moves_effort_counts_once_per_stage_it_holds(duo):
    """With only the control term on, f is Σ over stages of |u|², a move counted once for
    each stage it holds: a held move that counted once would make a long hold look cheap."""
    rng = np.random.default_rng(4)
    inp = horizon_input(rng.uniform(-1, 1, (2, 2)), rng.uniform(-1, 1, (2, 2)),
                        weights=Weights(control=1.0, trace=0.0, sensing_slack=0.0,
                                        comm_slack=0.0))
    duo._pack(inp)
    prob = build_problem(duo.shape, DT, SENSOR)
    lay = duo._lay
    assert lay.moves < H, "the test needs a move held for more than one stage"
    x = np.zeros(lay.n_x)
    x[:lay.nu.start] = rng.uniform(-1, 1, lay.nu.start)
    f = float(ca.Function("f", [prob.x, prob.p], [prob.f])(x, duo._p))
    assert f == pytest.approx(sum(np.sum(x[lay.u_at(k)] ** 2) for k in range(H)), rel=1e-12)


def test_the_structured_hessian_is_the_lagrangians(duo):
    """Without the c* coupling (use_c_star off) the assembled Hessian is the exact one."""
    rng = np.random.default_rng(5)
    inp = horizon_input(rng.uniform(-1, 1, (2, 2)), rng.uniform(-1, 1, (2, 2)),
                        sensing=[SensingZone((0.3, 0.2), (0.2, 0.1), 0.3)],
                        use_c_star=False)
    from tracking.zones import CommZone

    inp.comm_zones = [CommZone((-0.4, 0.1), (0.15, 0.2), 0.2)]
    duo._pack(inp)
    prob = build_problem(duo.shape, DT, SENSOR)
    lay = prob.layout
    lf, lg = ca.SX.sym("lf"), ca.SX.sym("lg", lay.n_g)
    exact = ca.Function("h", [prob.x, prob.p, lf, lg],
                        [ca.hessian(lf * prob.f + ca.dot(lg, prob.g), prob.x)[0]])
    for _ in range(3):
        x = rng.uniform(-0.5, 0.5, lay.n_x)
        lam = rng.uniform(-1, 1, lay.n_g)
        a = np.array(exact(x, duo._p, 1.0, lam))
        b = np.array(prob.hess_lag(x, duo._p, 1.0, lam))
        np.testing.assert_allclose(b, a, atol=1e-12 * max(1.0, np.abs(a).max()))


def test_the_clipped_hessian_is_the_nearest_positive_definite_one():
    """What CasADi's eigen-clip would give: controls' eigenvalues raised to the margin, the
    slack block's diagonal at the margin."""
    rng = np.random.default_rng(0)
    n_u, n_s = 6, 3
    a = rng.normal(size=(n_u, n_u))
    block = a + a.T  # indefinite
    x = ca.MX.sym("x", n_u + n_s)
    raw = ca.Function("raw", [x], [ca.diagcat(ca.MX(ca.DM(block)), ca.MX(n_s, n_s))])
    clipped = np.array(ClippedHessian(raw, n_u, 1e-3)(np.zeros(n_u + n_s)))
    w, v = np.linalg.eigh(block)
    np.testing.assert_allclose(clipped[:n_u, :n_u], (v * np.maximum(w, 1e-3)) @ v.T,
                               atol=1e-12)
    np.testing.assert_allclose(np.diag(clipped)[n_u:], 1e-3)
    assert np.linalg.eigvalsh(clipped).min() >= 1e-3 - 1e-12


def test_a_positive_definite_hessian_passes_the_clip_unchanged():
    """The Cholesky shortcut: a block whose eigenvalues all clear the margin comes out as it
    went in, and one with a single eigenvalue just below it is still clipped (a shortcut
    that tested against 0, not the margin, would pass that one through)."""
    rng = np.random.default_rng(1)
    n_u, n_s = 6, 2
    v, _ = np.linalg.qr(rng.normal(size=(n_u, n_u)))
    x = ca.MX.sym("x", n_u + n_s)
    for w in ([0.5, 1, 2, 3, 4, 5], [5e-4, 1, 2, 3, 4, 5]):
        block = (v * np.array(w)) @ v.T
        raw = ca.Function("raw", [x], [ca.diagcat(ca.MX(ca.DM(block)), ca.MX(n_s, n_s))])
        out = np.array(ClippedHessian(raw, n_u, 1e-3)(np.zeros(n_u + n_s)))[:n_u, :n_u]
        want = (v * np.maximum(w, 1e-3)) @ v.T
        np.testing.assert_allclose(out, want, atol=1e-12)
        assert np.linalg.eigvalsh(out).min() >= 1e-3 - 1e-12


def test_an_iterate_a_millimetre_inside_a_margin_is_flown_with_its_slack_raised(duo):
    """An iterate cut off by the iteration limit misses margins by its linearisation's
    error (at 16 × 16, N = 5, 104 of 200 solves fell back for 0.1–9 mm): the miss is put on
    the slack of that robot and zone, and the plan is applied. A centimetre's miss, or a
    later stage's box row missed by one, still falls back."""
    lay, sh = duo._lay, duo.shape
    stats = {"return_status": "Maximum_Iterations_Exceeded", "iter_count": 2}
    sensing_row = lay.g_at(2) + 1 * sh.sensing_slots + 0  # stage 2, robot 1, zone 0
    comm_row = lay.g_at(0) + sh.robots * sh.sensing_slots + 0  # stage 0, robot 0, zone 0
    try:
        for row, miss, usable in ((sensing_row, 1e-3, True), (comm_row, 4e-3, True),
                                  (lay.box.start, 1e-3, True), (comm_row, 2e-2, False),
                                  (lay.box.start, 2e-2, False)):
            duo._x[:] = np.clip(0.0, duo._lbx, duo._ubx)
            duo._lbg[:], duo._ubg[:] = -np.inf, np.inf
            duo._g[:] = 0.0
            duo._lbg[row] = miss
            assert duo._acceptable(False, stats) is usable, (row, miss)
            if usable and row < lay.box.start:
                # one slack per robot and kind: robot 1's sensing one, robot 0's comm one
                want = np.zeros(lay.n_x)
                want[lay.nu.start + 1 if row == sensing_row else lay.xi.start] = miss
                np.testing.assert_array_equal(duo._x, want)
                assert duo._g[row] >= duo._lbg[row]
    finally:
        duo._lbg[:], duo._ubg[:] = 0.0, np.inf
        duo.reset()


def test_one_slack_softens_all_of_a_robots_sensing_zones_at_every_stage():
    """A horizon's robot has one sensing slack for all its zones (a slack per zone made
    qpOASES's dense QP of 16 × 16 twice as slow). Stuck in a margin it cannot leave, the
    robot pays it once; both live slots report it, the unused third slot nothing, and no
    stage cuts deeper than the slack allows."""
    planner = Planner(PlanShape(1, 1, 3, 0, H), DT, SENSOR, compiled=False)
    assert planner._lay.n_x == 2 * planner._lay.moves + 1
    near = SensingZone((0.0, 0.0), (0.1, 0.1), 0.5)
    far = SensingZone((3.0, 3.0), (0.1, 0.1), 0.1)
    inp = horizon_input([[0.2, 0.1]], [[-1.0, 0.0]], sensing=[near, far], u_max=0.01)
    res = planner.solve(inp)
    assert res.ok and not res.fallback
    slack = res.sensing_slack[0]
    assert slack[0] > 0.1 and slack[1] == slack[0] and slack[2] == 0.0
    kappa = margin_coefficient(inp.eps_sensing)
    for pos in stage_positions(planner, planner._x, inp.positions):
        r = chance_residual(-pos[0, 0], -pos[0, 1], near.cov, near.clearance, kappa)
        assert r + slack[0] >= -1e-6


def test_every_stage_keeps_a_known_zones_margin(lone):
    """The zone lies between the robot and its target: no stage of the plan may cut into
    its margin (a plan checked at stage 0 only would aim straight through it later)."""
    zone = SensingZone((0.0, 0.0), (0.05, 0.05), 0.3)
    lone.reset()
    inp = horizon_input([[-0.65, 0.05]], [[0.9, 0.0]], sensing=[zone])
    kappa = margin_coefficient(inp.eps_sensing)
    for _ in range(8):
        res = lone.solve(inp)
        assert not res.fallback
        x = lone._x
        assert np.all(x[lone._lay.nu] < 1e-6), "no slack: the margin can hold"
        for pos in stage_positions(lone, x, inp.positions):
            r = chance_residual(-pos[0, 0], -pos[0, 1], zone.cov, zone.clearance, kappa)
            assert r > -1e-6
        inp.positions = inp.positions + DT * res.u


def test_later_stages_stay_in_the_box(lone):
    """The target is outside the box: stage 0 is held in by u's bounds, the later stages
    only by the box rows."""
    lone.reset()
    inp = horizon_input([[2.0, 0.0]], [[4.0, 0.0]], sensing=[])
    res = lone.solve(inp)
    assert not res.fallback
    for pos in stage_positions(lone, lone._x, inp.positions):
        assert BOUNDS[0][0] - 1e-6 <= pos[0, 0] <= BOUNDS[0][1] + 1e-6


def test_the_warm_start_is_the_last_plan_shifted_one_stage(lone):
    lone.reset()
    inp = horizon_input([[-1.0, 0.5]], [[1.0, 0.0]])
    res = lone.solve(inp)
    assert not res.fallback
    lay, x = lone._lay, lone._x.copy()
    first = 0
    for b, held in enumerate(lay.blocks):  # each move takes what its first stage flies next
        np.testing.assert_array_equal(lone._x0[lay.move_at(b)],
                                      x[lay.u_at(min(first + 1, H - 1))])
        first += held
    np.testing.assert_array_equal(res.u.ravel(), np.clip(x[lay.u], -1, 1))


def test_a_failed_solve_flies_the_last_plans_command_for_this_step(lone, monkeypatch):
    """A one-step planner holds its last command; a horizon planner has a plan for this
    step already (its second stage) and flies that."""
    lone.reset()
    inp = horizon_input([[-1.0, 0.5]], [[1.0, -0.5]])
    lone.solve(inp)
    planned = lone._x[lone._lay.u_at(1)].copy()
    assert not np.allclose(planned, lone._last_u.ravel()), "the plan turns: a real test"
    inp.positions = inp.positions + DT * lone._last_u
    monkeypatch.setattr(lone, "_attempt", lambda: (False, {"iter_count": 3}))
    res = lone.solve(inp)
    assert res.fallback
    np.testing.assert_allclose(res.u.ravel(), planned)


def test_a_compiled_horizon_planner_plans_as_the_interpreted_one(tmp_path, lone):
    """The compiled library's Hessian goes through the numpy clip too (`_load`): a compiled
    horizon planner that skipped it, or clipped another block, would plan otherwise."""
    compiled = Planner(lone.shape, DT, SENSOR, compiled=True, cache_dir=str(tmp_path))
    assert compiled.compiled
    assert compiled._lay.n_x == 2 * compiled._lay.moves + 1  # every move, one sensing slack
    # Close to its target, where the bearing information makes the Hessian indefinite.
    zone = SensingZone((-1.0, -1.0), (0.05, 0.05), 0.3)
    inp = horizon_input([[0.06, 0.03]], [[0.0, 0.0]], sensing=[zone])
    lone.reset()
    for _ in range(5):
        a, b = compiled.solve(inp), lone.solve(inp)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.u, b.u, atol=1e-6)
        inp.positions = inp.positions + DT * a.u


def test_the_mixed_wedge_is_gone_robot_1_goes_round_s2():
    """On `mixed` seed 0 robot 1's target passes between C0 and S2, whose margins meet
    across its path; one-step and horizon plans alike parked the robot there, 4.1 m behind
    its target at the end. The horizon plan's pull along the way round brings it over S2.
    Past S2 it may stop at the margin of S0 or C1, which the target enters at the end (2 m
    off on most seeds): the wedge is being left behind S2, some 4 m off."""
    from rtt.memory_run import run_memory
    from tracking.scenario import load_scenario, with_options

    rec = run_memory(with_options(load_scenario("mixed"), horizon=5), "resilient", 0)
    d = rec.to_dict()
    end = np.array(d["per_robot"]["1"]["position"][-1])
    target = np.array(d["targets"][-1][1])
    s2 = load_scenario("mixed").sensing_zones[2]
    assert end[0] > s2.mean[0], "robot 1 is still on the near side of S2"
    assert np.hypot(*(end - target)) < 3.0


def test_only_an_sqp_horizon_plan_gets_the_clipped_hessian():
    """IPOPT takes the upper triangle and corrects inertia itself; clipping its Hessian
    (whose nonzeros are not the dense block) failed to build the solver."""
    from tracking.hessian_clip import ClippedHessian as Clipped
    from tracking.planner_solver import interpreted_solver

    shape = PlanShape(2, 2, 1, 1, 3)
    sqp = interpreted_solver(shape, DT, SENSOR, max_iter=5)
    ipopt = interpreted_solver(shape, DT, SENSOR, max_iter=5, kind="ipopt")
    one = interpreted_solver(PlanShape(2, 2, 1, 1), DT, SENSOR, max_iter=5)
    assert isinstance(sqp.hessian, Clipped)
    assert not isinstance(ipopt.hessian, Clipped) and not isinstance(one.hessian, Clipped)


@pytest.mark.parametrize("kind, numpy_clip", [
    ("sqp-qpoases", True), ("sqp-qpoases-eigen", True), ("sqp-qpoases-none", False)])
def test_a_horizon_plans_hessian_is_clipped_once_whatever_the_kind_says(kind, numpy_clip):
    """The kind's third part decides for both clips: "-eigen" at horizon > 1 once meant
    numpy's clip and CasADi's eigen-clip on the clipped Hessian (the 10–160 ms a solve the
    numpy one replaced), and "-none" got numpy's anyway."""
    from tracking.hessian_clip import ClippedHessian as Clipped
    from tracking.planner_solver import interpreted_solver, solver_options

    bundle = interpreted_solver(PlanShape(2, 2, 1, 1, 3), DT, SENSOR, max_iter=5, kind=kind)
    assert isinstance(bundle.hessian, Clipped) is numpy_clip
    _, opts = solver_options(kind, 5, 3)
    assert "convexify_strategy" not in opts
    _, one = solver_options(kind, 5, 1)
    assert ("convexify_strategy" in one) is (kind != "sqp-qpoases-none")
