"""Position-only filter per target, with real nonlinear range/bearing measurements.

State is a plain `Estimate` (means and covariances of every target); the functions return
new estimates and never mutate their inputs, so a coordinator can hand its state to the
next coordinator as data. `update` takes the scenario's `estimator.filter`: `iekf` (the
default) or the paper's `ekf`, both here, or `iplf` (tracking.iplf).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import iplf
from .scenario_spec import FILTERS
from .sensor import (DIST_EPS2, SensorModel, inverse_variances, jacobian, noise_cov,
                     predict_measurement, wrap_angle)


@dataclass
class Estimate:
    means: np.ndarray  # (N, 2)
    covs: np.ndarray  # (N, 2, 2)

    @classmethod
    def initial(cls, starts: np.ndarray, p0: float) -> "Estimate":
        starts = np.asarray(starts, float)
        n = len(starts)
        return cls(starts.copy(), np.repeat(np.eye(2)[None] * p0, n, axis=0))

    def copy(self) -> "Estimate":
        return Estimate(self.means.copy(), self.covs.copy())

    def total_trace(self) -> float:
        return float(np.trace(self.covs, axis1=1, axis2=2).sum())

    def mse(self, truth: np.ndarray) -> float:
        """Mean over targets of the squared position error."""
        err = self.means - np.asarray(truth, float)
        return float(np.mean(np.sum(err * err, axis=1)))

    def nees(self, truth: np.ndarray) -> float:
        """Mean over targets of eᵀ P⁻¹ e (2 for a consistent filter)."""
        err = self.means - np.asarray(truth, float)
        return float(np.mean([e @ np.linalg.solve(p, e) for e, p in zip(err, self.covs)]))


@dataclass(frozen=True)
class Reading:
    """One robot's [range, bearing] of one target, taken from `position`."""

    robot: int
    target: int
    position: tuple[float, float]
    z: tuple[float, float]


def predict(est: Estimate, q: float) -> Estimate:
    """P⁻ = P + Q·I; the mean is unchanged (the filter assumes no target motion model)."""
    return Estimate(est.means.copy(), est.covs + q * np.eye(2))


# Gauss–Newton iterations of the `iekf` update. At close range the bearing is far from
# linear over the prior's spread (a robot 0.1 m from a target sees a 0.05 m error as ~30°),
# and a single linearisation at the prior mean leaves the filter overconfident;
# re-linearising at the updated mean fixes part of it at a few 2×2 solves per target (the
# iplf fixes the rest).
IEKF_ITERATIONS = 3


def update(est: Estimate, readings: list[Reading], model: SensorModel,
           filter: str = FILTERS[0]) -> Estimate:
    """Every reading of a target in one update, by the rule `filter` (FILTERS).

    Targets with the same number of readings are updated together as one batch of arrays:
    the reading-by-reading form took 16 ms of a 16-robot coordinator's 31 ms step."""
    batch = _BATCH[filter]
    out = est.copy()
    by_target: dict[int, list[Reading]] = {}
    for r in readings:
        by_target.setdefault(r.target, []).append(r)
    batches: dict[int, list[int]] = {}
    for j, rs in by_target.items():
        batches.setdefault(len(rs), []).append(j)
    for n, targets in batches.items():
        idx = np.array(targets)
        robots = np.array([[r.position for r in by_target[j]] for j in targets],
                          float).reshape(len(targets), n, 2)
        z = np.array([[r.z for r in by_target[j]] for j in targets],
                     float).reshape(len(targets), 2 * n)
        out.means[idx], out.covs[idx] = batch(est.means[idx], est.covs[idx], robots, z, model)
    return out


def _ekf_batch(prior_mean: np.ndarray, p_prior: np.ndarray, robots: np.ndarray,
               z: np.ndarray, model: SensorModel, iterations: int):
    """T targets with n readings each: means (T, 2), covs (T, 2, 2), robots (T, n, 2),
    z (T, 2n) as [range, bearing] pairs. S = H P Hᵀ + R, K = P Hᵀ S⁻¹, re-linearised at
    the updated mean `iterations` times (1: the plain EKF)."""
    # R is taken at the prior mean: the noise model, not the linearisation point.
    d0 = robots - prior_mean[:, None, :]
    q_r, q_b = inverse_variances(np.sqrt(np.einsum("tij,tij->ti", d0, d0) + DIST_EPS2), model)
    r_diag = np.stack([1.0 / q_r, 1.0 / q_b], axis=-1).reshape(len(z), -1)
    noise = r_diag[:, :, None] * np.eye(r_diag.shape[1])
    mean = prior_mean
    for _ in range(max(1, iterations)):
        at = mean[:, None, :]
        h = jacobian(robots, at).reshape(len(z), -1, 2)  # (T, 2n, 2)
        nu = z - predict_measurement(robots, at).reshape(len(z), -1)
        nu[:, 1::2] = wrap_angle(nu[:, 1::2])
        hp = h @ p_prior  # (T, 2n, 2)
        s = hp @ np.swapaxes(h, 1, 2) + noise
        k = np.swapaxes(np.linalg.solve(s, hp), 1, 2)  # (T, 2, 2n)
        lin = nu + np.einsum("tij,tj->ti", h, mean - prior_mean)
        mean = prior_mean + np.einsum("tij,tj->ti", k, lin)
    p_post = p_prior - k @ s @ np.swapaxes(k, 1, 2)
    return mean, 0.5 * (p_post + np.swapaxes(p_post, 1, 2))


_BATCH = {
    "iekf": lambda m, p, r, z, model: _ekf_batch(m, p, r, z, model, IEKF_ITERATIONS),
    # Started at the iterated EKF's posterior: from the prior, the first regression of a
    # robot inside the prior's spread sees bearings all round and learns almost nothing
    # (measured: MSE 0.118 against 0.084 m² at 0.1 m, nees_bench's geometry).
    "iplf": lambda m, p, r, z, model: iplf.update_batch(
        m, p, r, z, model, start=_ekf_batch(m, p, r, z, model, IEKF_ITERATIONS)),
    "ekf": lambda m, p, r, z, model: _ekf_batch(m, p, r, z, model, 1),
}
assert tuple(_BATCH) == FILTERS


def posterior_cov_information(p_prior: np.ndarray, robots: np.ndarray, target: np.ndarray,
                              model: SensorModel) -> np.ndarray:
    """(P⁻⁻¹ + Σᵢ Hᵢᵀ Rᵢ⁻¹ Hᵢ)⁻¹: the planner's form of the same covariance recursion."""
    info = np.linalg.inv(p_prior)
    for r in np.atleast_2d(robots):
        h = jacobian(r, target)
        info = info + h.T @ np.linalg.inv(noise_cov(r, target, model)) @ h
    return np.linalg.inv(info)
