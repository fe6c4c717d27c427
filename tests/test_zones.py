"""Danger zones: attack draws, their rate, and the chance-constraint margin."""

import math

import numpy as np
import pytest

from sim_backend.world import World
from tracking.scenario import load_scenario
from tracking.zones import (SensingZone, attack_field, attack_probability, chance_residual,
                            margin_coefficient)


def binomial_interval_99(n, p):
    half = 2.5758 * math.sqrt(n * p * (1 - p))
    return n * p - half, n * p + half


def run_attacks(seed, point, steps):
    sc = load_scenario("sensing")
    world = World(sc, seed)
    pos = np.array([point, [5.0, 5.0]])  # robot 1 far from the zone
    return [world.attack(pos)[0].new_sensing for _ in range(steps)]


def test_same_seed_same_attacks_other_seed_other_attacks():
    a = run_attacks(3, [0.1, 0.2], 400)
    assert a == run_attacks(3, [0.1, 0.2], 400)
    assert a != run_attacks(4, [0.1, 0.2], 400)


@pytest.mark.parametrize("point", [[0.1, 0.0], [0.5, 0.4], [0.9, -0.6]])
def test_empirical_attack_rate_matches_field(point):
    sc = load_scenario("sensing")
    zone = sc.sensing_zones[0]
    p = attack_probability(np.array(point), zone, sc.dt, sc.attack.period)
    n = 20000
    hits = sum(bool(s) for s in run_attacks(11, point, n))
    lo, hi = binomial_interval_99(n, p)
    assert lo <= hits <= hi, (hits, n * p)


def test_attack_field_is_the_gaussian_pdf():
    mean, cov = (0.1, 0.0), (0.3, 0.5)
    x = np.array([0.7, -0.4])
    a = np.array(mean) - x
    pdf = math.exp(-0.5 * a @ np.diag(1 / np.array(cov)) @ a) / (2 * math.pi * math.sqrt(0.15))
    assert attack_field(x, mean, cov) == pytest.approx(pdf, rel=1e-12)


def point_on_margin(zone, kappa, direction):
    """Robot position along `direction` from the zone mean where the residual is 0."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)

    def residual(s):
        a = -s * d  # a = μ − x with x = μ + s d
        return chance_residual(a[0], a[1], zone.cov, zone.clearance, kappa)

    lo, hi = 0.0, 20.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if residual(mid) < 0 else (lo, mid)
    return np.asarray(zone.mean) + 0.5 * (lo + hi) * d


@pytest.mark.parametrize("eps,direction", [(0.1, [1, 0]), (0.05, [1, 2]), (0.2, [-1, 0.3])])
def test_chance_margin_leaves_eps_mass_beyond_linearised_boundary(eps, direction):
    zone = SensingZone(mean=(0.1, 0.0), cov=(0.3, 0.15), clearance=0.1)
    kappa = margin_coefficient(eps)
    x = point_on_margin(zone, kappa, direction)
    rng = np.random.default_rng(7)
    n = 200_000
    centres = np.asarray(zone.mean) + rng.standard_normal((n, 2)) * np.sqrt(zone.cov)
    a = np.asarray(zone.mean) - x
    a_hat = a / math.sqrt(a @ a + 1e-4)
    # Linearised boundary: the true centre's projection on â must stay beyond the clearance.
    wrong_side = np.mean((centres - x) @ a_hat < zone.clearance)
    sigma = math.sqrt(eps * (1 - eps) / n)
    assert abs(wrong_side - eps) < 4 * sigma + 2e-3, wrong_side


def test_margin_coefficient_is_erfinv_form():
    from statistics import NormalDist
    for eps in (0.01, 0.05, 0.1, 0.3):
        erfinv = NormalDist().inv_cdf((1 - 2 * eps + 1) / 2) / math.sqrt(2)
        assert margin_coefficient(eps) == pytest.approx(erfinv * math.sqrt(2), rel=1e-12)
