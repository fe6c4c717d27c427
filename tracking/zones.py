"""Danger zones: the attack field, per-step attack draws, jamming, recovery, chance margins.

Pure functions of positions and zone parameters. The margin functions take `xp` (numpy or
casadi) so the planner's constraint and the tests' sampling check use one formula.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

# Keeps the unit vector â = a/|a| defined at the zone centre.
UNIT_EPS2 = 1e-4


@dataclass(frozen=True)
class SensingZone:
    mean: tuple[float, float]
    cov: tuple[float, float]  # diagonal of Σ_l
    clearance: float  # r_l


@dataclass(frozen=True)
class CommZone:
    mean: tuple[float, float]
    cov: tuple[float, float]  # diagonal of Σ_k
    ratio: float  # δ_k


Zone = SensingZone | CommZone


def attack_field(x: np.ndarray, mean, cov) -> float:
    """φ(x) = N(x; μ, Σ), the Gaussian pdf (the paper prints Σ where Σ⁻¹ belongs)."""
    a0 = mean[0] - x[0]
    a1 = mean[1] - x[1]
    quad = a0 * a0 / cov[0] + a1 * a1 / cov[1]
    return math.exp(-0.5 * quad) / (2.0 * math.pi * math.sqrt(cov[0] * cov[1]))


def attack_probability(x: np.ndarray, zone: Zone, dt: float, period: float) -> float:
    """Per-step probability that `zone` attacks a robot at x: min(1, φ(x)·dt/period)."""
    return min(1.0, attack_field(x, zone.mean, zone.cov) * dt / period)


def jammed_by_ratio(x: np.ndarray, zone: CommZone, c_star: float) -> bool:
    """Distance-ratio jamming: |μ_k − x| < δ_k · c*, c* = distance to the farthest teammate."""
    return math.hypot(zone.mean[0] - x[0], zone.mean[1] - x[1]) < zone.ratio * c_star


def recovered(x: np.ndarray, zones, eps_recover: float) -> bool:
    """True when φ(x) < ε_recover for every zone of the kind the robot was attacked by."""
    return all(attack_field(x, z.mean, z.cov) < eps_recover for z in zones)


def margin_coefficient(eps: float) -> float:
    """erfinv(1 − 2ε)·√2 = Φ⁻¹(1 − ε): standard deviations of margin for risk ε."""
    if not 0.0 < eps < 1.0:
        raise ValueError(f"risk level must lie in (0, 1), got {eps}")
    return NormalDist().inv_cdf(1.0 - eps)


def chance_residual(ax, ay, cov, offset, kappa, xp=np):
    """âᵀa − offset − κ·sqrt(âᵀ Σ â), with a = μ − x; the constraint is residual + slack ≥ 0.

    `offset` is r_l for a sensing zone and δ_k·c* for a comm zone.
    """
    norm = xp.sqrt(ax * ax + ay * ay + UNIT_EPS2)
    ux = ax / norm
    uy = ay / norm
    spread = ux * ux * cov[0] + uy * uy * cov[1]
    return ux * ax + uy * ay - offset - kappa * xp.sqrt(spread)


def recovery_coefficient(cov, eps_recover: float) -> float:
    """c such that φ(x) < ε_recover outside the ellipse aᵀΣ⁻¹a = c² (0: nowhere above).

    A margin of κ standard deviations along â clears that ellipse in every direction when
    κ ≥ c, since (âᵀΣâ)(âᵀΣ⁻¹â) ≥ 1.
    """
    peak = 1.0 / (2.0 * math.pi * math.sqrt(cov[0] * cov[1]))
    return math.sqrt(2.0 * math.log(peak / eps_recover)) if peak > eps_recover else 0.0


def risk_for_coefficient(kappa: float) -> float:
    """The ε whose margin coefficient is κ (inverse of `margin_coefficient`)."""
    return 1.0 - NormalDist().cdf(kappa)


def danger_semi_axes(mean, cov, eps: float) -> tuple[float, float]:
    """Semi-axes of {x: φ(x) ≥ eps} for the zone's Gaussian field φ (diagonal cov): where
    attacks recur, the region `time_in_zones` counts and every picture draws the zone."""
    # φ = exp(-q/2) / (2π sqrt|Σ|) ≥ eps  ⇔  q ≤ -2 ln(2π sqrt|Σ| eps)
    level = -2.0 * math.log(2.0 * math.pi * math.sqrt(cov[0] * cov[1]) * eps)
    if level <= 0:
        return (0.0, 0.0)
    return (math.sqrt(cov[0] * level), math.sqrt(cov[1] * level))
