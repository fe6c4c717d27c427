"""Range/bearing sensor: measurement model, Jacobian and distance-dependent noise.

Every function here is written with plain arithmetic plus the `exp`/`sqrt` of the module
passed as `xp`, so the same formula serves numpy (the EKF, the world) and CasADi symbols (the
planner). One formula, two evaluators: the planner's objective is the EKF's covariance
recursion, not a copy of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Keeps |d| away from zero so the Jacobian stays finite when a robot sits on a target.
DIST_EPS2 = 1e-4
# Floor of the inverse variance: far targets still carry a sliver of information.
INFO_FLOOR = 1e-4


@dataclass(frozen=True)
class Channel:
    """Inverse variance of one channel: `peak * exp(-shape * |d|) + 1e-4`."""

    peak: float = 15.0
    shape: float = 0.2


@dataclass(frozen=True)
class SensorModel:
    range: Channel = Channel()
    bearing: Channel = Channel()


def inverse_variances(dist, model: SensorModel, xp=np):
    """(1/σ_r², 1/σ_b²) at distance `dist`."""
    q_r = model.range.peak * xp.exp(-model.range.shape * dist) + INFO_FLOOR
    q_b = model.bearing.peak * xp.exp(-model.bearing.shape * dist) + INFO_FLOOR
    return q_r, q_b


def information_entries(dx, dy, model: SensorModel, xp=np):
    """Unique entries (a, b, c) of Hᵀ R⁻¹ H = [[a, b], [b, c]] for d = robot − target.

    With h_r = −d/n and h_b = Rot d / n² (n² = d·d + 1e-4), h_r h_rᵀ = d dᵀ / n² and
    h_b h_bᵀ = (|d|² I − d dᵀ) / n⁴, so the 2×2 information needs no matrix products.
    """
    dd = dx * dx + dy * dy
    n2 = dd + DIST_EPS2
    q_r, q_b = inverse_variances(xp.sqrt(n2), model, xp)
    r_w = q_r / n2
    b_w = q_b / (n2 * n2)
    a = r_w * dx * dx + b_w * (dd - dx * dx)
    b = (r_w - b_w) * dx * dy
    c = r_w * dy * dy + b_w * (dd - dy * dy)
    return a, b, c


def jacobian(robot: np.ndarray, target: np.ndarray) -> np.ndarray:
    """H (…, 2, 2): rows ∂range/∂p and ∂bearing/∂p at target position p; any leading axes
    of `robot` − `target` are kept (the EKF evaluates all readings of a batch at once)."""
    d = np.asarray(robot, float) - np.asarray(target, float)
    n2 = np.sum(d * d, axis=-1) + DIST_EPS2
    rng_row = -d / np.sqrt(n2)[..., None]
    brg_row = np.stack([d[..., 1], -d[..., 0]], axis=-1) / n2[..., None]
    return np.stack([rng_row, brg_row], axis=-2)


def noise_cov(robot: np.ndarray, target: np.ndarray, model: SensorModel) -> np.ndarray:
    """R (2×2, diagonal) for a measurement of `target` from `robot`."""
    d = np.asarray(robot, float) - np.asarray(target, float)
    q_r, q_b = inverse_variances(math.sqrt(float(d @ d) + DIST_EPS2), model)
    return np.diag([1.0 / q_r, 1.0 / q_b])


def predict_measurement(robot: np.ndarray, target: np.ndarray) -> np.ndarray:
    """h(p) = [range, bearing] (…, 2), bearing = atan2 of the target seen from the robot."""
    e = np.asarray(target, float) - np.asarray(robot, float)
    if e.ndim == 1:
        # One reading (the world's sensor): math.hypot, which the recorded results used
        # (it can differ from numpy's in the last bit).
        return np.array([math.hypot(e[0], e[1]), math.atan2(e[1], e[0])])
    return np.stack([np.hypot(e[..., 0], e[..., 1]), np.arctan2(e[..., 1], e[..., 0])], axis=-1)


def measure(robot: np.ndarray, target: np.ndarray, model: SensorModel,
            rng: np.random.Generator) -> np.ndarray:
    """A noisy [range, bearing] reading of the true target.

    A range is never negative: close to a target the noise (σ ≈ 0.26 m) would otherwise
    report one, which no sensor does and the wire protocol rightly refuses.
    """
    std = np.sqrt(np.diag(noise_cov(robot, target, model)))
    z = predict_measurement(robot, target) + std * rng.standard_normal(2)
    z[0] = max(0.0, z[0])
    z[1] = wrap_angle(z[1])
    return z


def reported_range_moments(dist, q_r):
    """Mean and variance of the range a sensor reports, max(0, dist + ε) with
    ε ~ N(0, 1/q_r) (`measure`): a rectified Gaussian. Close to a target the clamp biases the
    reading outward (0.1 m away with σ = 0.26 m its mean is 0.16 m), so a filter that takes
    the reading for dist + ε moves its estimate away from the robot; numpy arrays in, out."""
    sigma = 1.0 / np.sqrt(q_r)
    a = dist / sigma
    cdf = normal_cdf(a)
    pdf = np.exp(-0.5 * a * a) / math.sqrt(2.0 * math.pi)
    mean = dist * cdf + sigma * pdf
    second = (dist * dist + sigma * sigma) * cdf + dist * sigma * pdf
    # Far from the clamp this is σ² to rounding; the floor keeps a variance positive.
    return mean, np.maximum(second - mean * mean, 1e-12 * sigma * sigma)


def normal_cdf(a):
    """Φ(a), elementwise, through erf to 1.5e-7 (Abramowitz & Stegun 7.1.26): numpy has no
    erf and the filter needs no more."""
    x = np.asarray(a, float) / math.sqrt(2.0)
    t = 1.0 / (1.0 + 0.3275911 * np.abs(x))
    poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027
                                                                          + t * 1.061405429))))
    return 0.5 * (1.0 + np.sign(x) * (1.0 - poly * np.exp(-x * x)))


def wrap_angle(a):
    """Angle(s) in (−π, π]."""
    if np.ndim(a) == 0:
        w = math.remainder(a, 2.0 * math.pi)
        return math.pi if w == -math.pi else w
    a = np.asarray(a, float)
    w = a - 2.0 * np.pi * np.round(a / (2.0 * np.pi))
    return np.where(w <= -np.pi, w + 2.0 * np.pi, w)
