"""The iterated posterior-linearisation update (IPLF): `estimator.filter: iplf`.

An EKF linearises range/bearing at one point, and close to a target that point says little:
0.1 m from a target a 0.05 m error turns the bearing by ~30°, and the range folds at 0. The
EKF (and, less so, the iterated EKF) then reports a covariance far smaller than its error
(Monte Carlo NEES 13–60 at 0.1 m, benchmarks/nees_bench.py). Here the measurement model is
fitted instead of differentiated: a statistical linear regression of the reading on the target's
position over a Gauss–Hermite grid of the current posterior, z ≈ A x + b + e with e's
covariance Ω the noise plus the fit's own residual; the Kalman update with that linear model
is repeated at the new posterior (García-Fernández et al., "Posterior linearization filter",
IEEE TSP 2015). Where the model is nearly linear over the spread Ω is the noise and this is
the iterated EKF; where it is not Ω grows and the filter says so. The price: a reading whose
information the linear fit cannot carry is discounted, so over a run this filter is
pessimistic (docs/results.md, "Filters").

The reading's model is the sensor's own (`sensor.measure`): the reported range is
max(0, d + ε), whose mean and variance (`reported_range_moments`) the regression uses, so a
clamped reading near a target is not taken for an unbiased one.
"""

from __future__ import annotations

import numpy as np

from .sensor import DIST_EPS2, SensorModel, inverse_variances, reported_range_moments, wrap_angle

# Regressions per update, after a start at the iterated EKF's posterior (ekf._BATCH).
# Over a bench run (resilient, 10 seeds, sensing/comm2/mixed) one gave run NEES 1.5/2.1/1.5
# and MSE 2–14 % above the iekf's; three drifted to a more pessimistic fixed point (NEES
# 1.3/0.9/1.3, MSE 6–20 % above). Per update one is less cautious at 0.1 m (nees_bench).
ITERATIONS = 1


def _grid(order: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Product Gauss–Hermite rule for N(0, I₂): points (order², 2) and weights summing to 1.
    Order 3 (9 points, exact for polynomials of degree 5 in each axis) is as consistent as
    order 5 here, and its weights are positive, which keeps Ω positive semi-definite."""
    x, w = np.polynomial.hermite_e.hermegauss(order)
    w = w / w.sum()
    px, py = np.meshgrid(x, x)
    return np.stack([px.ravel(), py.ravel()], axis=1), np.outer(w, w).ravel()


_POINTS, _WEIGHTS = _grid()


def update_batch(prior_mean: np.ndarray, p_prior: np.ndarray, robots: np.ndarray,
                 z: np.ndarray, model: SensorModel, start=None, iterations: int = ITERATIONS):
    """T targets with n readings each, as `ekf._ekf_batch`: means (T, 2), covs (T, 2, 2),
    robots (T, n, 2), z (T, 2n) as [range, bearing] pairs. Returns the posterior means and
    covariances. `start`: the (means, covs) the first regression is taken over (default the
    prior)."""
    t_count, width = z.shape
    w = _WEIGHTS
    mean, cov = (prior_mean, p_prior) if start is None else start
    bearing_z = z[:, None, 1::2]
    for _ in range(iterations):
        chol = np.linalg.cholesky(cov)
        pts = mean[:, None, :] + np.einsum("pk,tjk->tpj", _POINTS, chol)  # (T, P, 2)
        d = pts[:, :, None, :] - robots[:, None, :, :]  # target − robot, (T, P, n, 2)
        dist = np.hypot(d[..., 0], d[..., 1])
        q_r, q_b = inverse_variances(np.sqrt(dist * dist + DIST_EPS2), model)
        r_mean, r_var = reported_range_moments(dist, q_r)
        # Bearings unwrapped next to the reading, so the regression never straddles ±π.
        b_mean = bearing_z + wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - bearing_z)
        zs = np.stack([r_mean, b_mean], axis=-1).reshape(t_count, len(w), width)
        noise = np.stack([r_var, 1.0 / q_b], axis=-1).reshape(t_count, len(w), width)
        z_bar = np.einsum("p,tpk->tk", w, zs)
        dx, dz = pts - mean[:, None, :], zs - z_bar[:, None, :]
        psi = np.einsum("p,tpi,tpk->tik", w, dx, dz)  # cross-covariance (T, 2, 2n)
        phi = np.einsum("p,tpk,tpl->tkl", w, dz, dz)
        phi[:, np.arange(width), np.arange(width)] += np.einsum("p,tpk->tk", w, noise)
        a = np.swapaxes(np.linalg.solve(cov, psi), 1, 2)  # (T, 2n, 2)
        omega = phi - a @ cov @ np.swapaxes(a, 1, 2)
        b = z_bar - np.einsum("tki,ti->tk", a, mean)
        ap = a @ p_prior
        s = ap @ np.swapaxes(a, 1, 2) + omega
        k = np.swapaxes(np.linalg.solve(s, ap), 1, 2)  # (T, 2, 2n)
        nu = z - b - np.einsum("tki,ti->tk", a, prior_mean)
        mean = prior_mean + np.einsum("tik,tk->ti", k, nu)
        cov = p_prior - k @ s @ np.swapaxes(k, 1, 2)
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    return mean, cov
