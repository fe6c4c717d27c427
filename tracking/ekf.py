"""Position-only EKF per target, with real nonlinear range/bearing measurements.

State is a plain `Estimate` (means and covariances of every target); the functions return
new estimates and never mutate their inputs, so a coordinator can hand its state to the
next coordinator as data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .sensor import SensorModel, jacobian, noise_cov, predict_measurement, wrap_angle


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


# Gauss–Newton iterations of the update. At close range the bearing is far from linear
# over the prior's spread (a robot 0.1 m from a target sees a 0.05 m error as ~30°), and a
# single linearisation at the prior mean leaves the filter overconfident; re-linearising at
# the updated mean (the iterated EKF) fixes most of it at a few 2×2 solves per target.
ITERATIONS = 3


def update(est: Estimate, readings: list[Reading], model: SensorModel,
           iterations: int = ITERATIONS) -> Estimate:
    """Stack every reading of a target into one update: S = H P Hᵀ + R, K = P Hᵀ S⁻¹,
    re-linearised at the updated mean `iterations` times (1 = the plain EKF)."""
    out = est.copy()
    by_target: dict[int, list[Reading]] = {}
    for r in readings:
        by_target.setdefault(r.target, []).append(r)
    for j, rs in by_target.items():
        p_prior = est.covs[j]
        prior_mean = est.means[j]
        z = np.concatenate([np.asarray(r.z, float) for r in rs])
        # R is taken at the prior mean: the noise model, not the linearisation point.
        r_diag = np.concatenate([np.diag(noise_cov(r.position, prior_mean, model)) for r in rs])
        mean = prior_mean
        for _ in range(max(1, iterations)):
            h = np.vstack([jacobian(r.position, mean) for r in rs])
            pred = np.concatenate([predict_measurement(r.position, mean) for r in rs])
            nu = z - pred
            nu[1::2] = [wrap_angle(a) for a in nu[1::2]]
            s = h @ p_prior @ h.T + np.diag(r_diag)
            k = np.linalg.solve(s, h @ p_prior).T
            mean = prior_mean + k @ (nu + h @ (mean - prior_mean))
        out.means[j] = mean
        p_post = p_prior - k @ s @ k.T
        out.covs[j] = 0.5 * (p_post + p_post.T)
    return out


def posterior_cov_information(p_prior: np.ndarray, robots: np.ndarray, target: np.ndarray,
                              model: SensorModel) -> np.ndarray:
    """(P⁻⁻¹ + Σᵢ Hᵢᵀ Rᵢ⁻¹ Hᵢ)⁻¹: the planner's form of the same covariance recursion."""
    info = np.linalg.inv(p_prior)
    for r in np.atleast_2d(robots):
        h = jacobian(r, target)
        info = info + h.T @ np.linalg.inv(noise_cov(r, target, model)) @ h
    return np.linalg.inv(info)
