"""The filters, information form and covariance intersection: the estimation math, no
processes. Tests of a filter's contract run over every `estimator.filter`."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracking.ekf import Estimate, Reading, posterior_cov_information, predict, update
from tracking.fusion import covariance_intersection, merge_estimates
from tracking.scenario_spec import FILTERS
from tracking.sensor import (SensorModel, inverse_variances, measure, normal_cdf,
                             predict_measurement, reported_range_moments)

MODEL = SensorModel()
coord = st.floats(-4.0, 4.0, allow_nan=False)
point = st.tuples(coord, coord).map(np.array)


def spd(draw_a, draw_b, draw_c):
    l = np.array([[draw_a, 0.0], [draw_c, draw_b]])
    return l @ l.T + 1e-3 * np.eye(2)


spd_matrix = st.builds(spd, st.floats(0.05, 2.0), st.floats(0.05, 2.0), st.floats(-1.0, 1.0))


def stacked_posterior(p_prior, robots, target):
    """The S⁻¹ form, P⁺ = P⁻ − K S Kᵀ, through the filter's own update."""
    readings = [Reading(0, 0, tuple(r), tuple(predict_measurement(r, target))) for r in robots]
    est = Estimate(np.array([target], float), np.array([p_prior]))
    return update(est, readings, MODEL, "ekf").covs[0]


@settings(max_examples=200, deadline=None)
@given(spd_matrix, st.lists(point, min_size=1, max_size=5), point)
def test_information_form_equals_innovation_form(p_prior, robots, target):
    robots = [r for r in robots if np.linalg.norm(r - target) > 0.05] or [target + 1.0]
    info = posterior_cov_information(p_prior, np.array(robots), target, MODEL)
    inno = stacked_posterior(p_prior, robots, target)
    assert np.allclose(info, inno, atol=1e-9, rtol=1e-9)


@settings(max_examples=100, deadline=None)
@given(spd_matrix, st.lists(point, min_size=1, max_size=4), point, point)
def test_posterior_spd_and_more_robots_never_raise_trace(p_prior, robots, extra, target):
    robots = np.array(robots)
    p1 = posterior_cov_information(p_prior, robots, target, MODEL)
    p2 = posterior_cov_information(p_prior, np.vstack([robots, extra]), target, MODEL)
    assert np.allclose(p1, p1.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(p1) > 0)
    assert np.trace(p2) <= np.trace(p1) + 1e-12


@pytest.mark.parametrize("rule", FILTERS)
def test_filter_converges_and_is_consistent(rule):
    """Over many seeds: the error shrinks well below the initial one, and the average NEES
    is near its expected value of 2 (the covariance neither lies nor wastes)."""
    truth = np.array([1.0, 0.5])
    robots = [np.array([-1.0, 0.0]), np.array([0.5, -1.5])]
    errors, nees = [], []
    for seed in range(60):
        rng = np.random.default_rng(seed)
        start = truth + rng.standard_normal(2) * np.sqrt(0.5)
        est = Estimate(np.array([start]), np.array([np.eye(2) * 0.5]))
        for _ in range(30):
            est = predict(est, 0.01)
            est = update(est, [Reading(0, 0, tuple(r), tuple(measure(r, truth, MODEL, rng)))
                               for r in robots], MODEL, rule)
        errors.append(float(np.sum((est.means[0] - truth) ** 2)))
        nees.append(est.nees(np.array([truth])))
    assert np.mean(errors) < 0.25 * 2 * 0.5
    assert 1.0 < np.mean(nees) < 3.5


def _close_range_nees(rule: str, dist: float, trials: int = 400) -> float:
    """Mean NEES of one update with the robot `dist` from the estimate and the truth drawn
    from a prior of 0.07 m² a side (benchmarks/nees_bench.py, one cell)."""
    rng = np.random.default_rng(7)
    prior = np.eye(2) * 0.07
    out = []
    for _ in range(trials):
        truth = rng.standard_normal(2) * np.sqrt(0.07)
        a = rng.uniform(-np.pi, np.pi)
        robot = dist * np.array([np.cos(a), np.sin(a)])
        z = measure(robot, truth, MODEL, rng)
        est = update(Estimate(np.zeros((1, 2)), prior[None].copy()),
                     [Reading(0, 0, tuple(robot), tuple(z))], MODEL, rule)
        e = truth - est.means[0]
        out.append(e @ np.linalg.solve(est.covs[0], e))
    return float(np.mean(out))


def test_the_iplf_is_honest_close_to_a_target_where_the_iekf_is_overconfident():
    """0.2 m from the estimate, the iterated EKF's covariance is a fraction of its error
    (NEES ≈ 5); the posterior-linearisation update stays near 2 (issue: ≤ 3 at 0.2 m)."""
    assert _close_range_nees("iekf", 0.2) > 4.0
    assert 1.5 < _close_range_nees("iplf", 0.2) < 3.0


@pytest.mark.parametrize("dist", [0.05, 0.3, 1.5])
def test_reported_range_moments_are_those_of_the_clamped_sensor(dist):
    """The iplf's range model is what `measure` reports, max(0, d + ε): its mean sits
    above d close to a target (the clamp's bias) and equals d far away."""
    rng = np.random.default_rng(3)
    q_r, _ = inverse_variances(np.sqrt(dist * dist + 1e-4), MODEL)
    draws = np.maximum(0.0, dist + rng.standard_normal(200_000) / np.sqrt(q_r))
    mean, var = reported_range_moments(np.array(dist), q_r)
    assert abs(mean - draws.mean()) < 3e-3 and abs(var - draws.var()) < 3e-3
    assert (mean > dist + 0.05) == (dist < 0.2)


def test_normal_cdf_is_the_standard_normals():
    from statistics import NormalDist

    x = np.linspace(-6.0, 6.0, 121)
    assert normal_cdf(x) == pytest.approx([NormalDist().cdf(v) for v in x], abs=2e-7)


@pytest.mark.parametrize("rule", FILTERS)
def test_bearing_innovation_wraps_across_pi(rule):
    # Target straight behind the robot along −x: bearing near ±π. A reading of −π + δ
    # against a prediction of π − δ is a 2δ innovation, not 2π − 2δ.
    robot, target = np.array([0.0, 0.0]), np.array([-2.0, 1e-3])
    z = predict_measurement(robot, target)
    wrapped = (z[0], z[1] - 2 * np.pi + 1e-4)
    est = Estimate(np.array([target]), np.array([np.eye(2) * 0.1]))
    out = update(est, [Reading(0, 0, tuple(robot), wrapped)], MODEL, rule)
    assert np.linalg.norm(out.means[0] - target) < 0.01


@settings(max_examples=200, deadline=None)
@given(point, spd_matrix, point, spd_matrix)
def test_covariance_intersection_properties(z1, s1, z2, s2):
    zm, sm, omega = covariance_intersection(z1, s1, z2, s2)
    assert 0.0 <= omega <= 1.0
    assert np.trace(sm) <= min(np.trace(s1), np.trace(s2)) + 1e-9
    assert np.all(np.linalg.eigvalsh(sm) > 0)
    assert np.all(np.isfinite(zm))


@settings(max_examples=100, deadline=None)
@given(point, spd_matrix)
def test_fusing_an_estimate_with_itself_returns_it(z, s):
    zm, sm, _ = covariance_intersection(z, s, z, s)
    assert np.allclose(zm, z, atol=1e-9)
    assert np.allclose(sm, s, atol=1e-9)


def test_ci_picks_the_better_estimate_when_one_dominates():
    good = (np.array([0.0, 0.0]), np.eye(2) * 0.01)
    bad = (np.array([1.0, 1.0]), np.eye(2) * 10.0)
    zm, sm, omega = covariance_intersection(*good, *bad)
    assert omega > 0.99
    assert np.linalg.norm(zm) < 0.02


def test_merge_estimates_is_per_target():
    a = Estimate(np.array([[0.0, 0.0], [5.0, 5.0]]), np.array([np.eye(2) * 0.01, np.eye(2) * 9]))
    b = Estimate(np.array([[1.0, 1.0], [6.0, 6.0]]), np.array([np.eye(2) * 9, np.eye(2) * 0.01]))
    m = merge_estimates(a, b)
    assert np.linalg.norm(m.means[0] - a.means[0]) < 0.05
    assert np.linalg.norm(m.means[1] - b.means[1]) < 0.05
