"""Filter consistency: Monte Carlo NEES of one range/bearing update, by robot–target distance,
for every measurement update (`estimator.filter`), beside the exact Bayes posterior.

    .venv/bin/python benchmarks/nees_bench.py [--trials 2000] [--prior 0.07] [--robots 1]

One trial: a prior N(0, prior·I) (0.07 m² a side is a bench run's typical P⁻ = P + Q), the
truth drawn from it, `--robots` robots at distance d (in random directions), one reading each
from the sensor (`sensor.measure`, range clamped at 0), one update; NEES = eᵀ P⁺⁻¹ e. A
consistent filter averages 2. Two geometries:
- *from the estimate*: the robots stand d from the prior mean, which is where a planner that
  sees only the estimate puts them; here the exact posterior averages 2 and is the
  reference;
- *from the truth*: d from the true target (the robot–target distance of the issue). Placing
  the robot by the truth tells the filter something it is not told, so even the exact
  posterior is not at 2 there.
`exact` is the posterior's mean and covariance on a 201×201 grid (±5 σ) with the sensor's
true likelihood, the clamp included. Also printed: the mean error along the robot→target
line (+: the estimate lies beyond the target, the clamp's bias), and each filter's time for
a 16-robot coordinator's update (16 targets × 16 readings; median and p95 over `--reps`).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tracking.ekf import Estimate, Reading, update  # noqa: E402
from tracking.scenario_spec import FILTERS  # noqa: E402
from tracking.sensor import (DIST_EPS2, SensorModel, inverse_variances, measure,  # noqa: E402
                             normal_cdf, wrap_angle)

DISTANCES = (0.1, 0.2, 0.5, 1.0, 2.0)
MODEL = SensorModel()


def exact_posterior(prior_var: float, robots: np.ndarray, z: np.ndarray, n: int = 201):
    """Mean and covariance of the true posterior on a grid: the reference."""
    s = np.sqrt(prior_var)
    g = np.linspace(-5 * s, 5 * s, n)
    gx, gy = np.meshgrid(g, g)
    x = np.stack([gx.ravel(), gy.ravel()], axis=1)
    logp = -0.5 * np.sum(x * x, axis=1) / prior_var
    d = x[:, None, :] - robots[None]
    dist = np.hypot(d[..., 0], d[..., 1])
    q_r, q_b = inverse_variances(np.sqrt(dist * dist + DIST_EPS2), MODEL)
    for i, (zr, zb) in enumerate(z):
        sr = 1.0 / np.sqrt(q_r[:, i])
        if zr <= 0.0:  # a clamped reading says only that d + ε ≤ 0
            logp += np.log(np.maximum(normal_cdf(-dist[:, i] / sr), 1e-300))
        else:
            logp += -0.5 * ((zr - dist[:, i]) / sr) ** 2 - np.log(sr)
        db = wrap_angle(zb - np.arctan2(d[:, i, 1], d[:, i, 0]))
        logp += -0.5 * db * db * q_b[:, i] + 0.5 * np.log(q_b[:, i])
    p = np.exp(logp - logp.max())
    p /= p.sum()
    mean = p @ x
    e = x - mean
    return mean, (p[:, None] * e).T @ e


def nees_at(dist: float, prior_var: float, trials: int, rule: str, n_robots: int,
            from_truth: bool, seed: int) -> tuple[float, float]:
    """(mean NEES, mean error along robot 0 → target) over `trials`, same draws per rule."""
    rng = np.random.default_rng(seed)
    prior = np.eye(2) * prior_var
    nees, bias = [], []
    for _ in range(trials):
        truth = rng.standard_normal(2) * np.sqrt(prior_var)
        ang = rng.uniform(-np.pi, np.pi, n_robots)
        robots = (truth if from_truth else 0.0) + dist * np.stack([np.cos(ang), np.sin(ang)], 1)
        z = np.array([measure(r, truth, MODEL, rng) for r in robots])
        if rule == "exact":
            mean, cov = exact_posterior(prior_var, robots, z)
        else:
            est = update(Estimate(np.zeros((1, 2)), prior[None].copy()),
                         [Reading(i, 0, tuple(r), tuple(zz)) for i, (r, zz) in
                          enumerate(zip(robots, z))], MODEL, rule)
            mean, cov = est.means[0], est.covs[0]
        e = truth - mean
        nees.append(float(e @ np.linalg.solve(cov, e)))
        away = truth - robots[0]
        bias.append(float(-e @ away / max(np.linalg.norm(away), 1e-9)))
    return float(np.mean(nees)), float(np.mean(bias))


def time_update(rule: str, reps: int) -> tuple[float, float]:
    """Median and p95 ms of one 16 targets × 16 readings update."""
    rng = np.random.default_rng(1)
    targets = rng.uniform(-2, 2, (16, 2))
    robots = rng.uniform(-2, 2, (16, 2))
    readings = [Reading(i, j, tuple(r), tuple(measure(r, t, MODEL, rng)))
                for i, r in enumerate(robots) for j, t in enumerate(targets)]
    est = Estimate(targets + 0.1, np.repeat(np.eye(2)[None] * 0.07, 16, axis=0))
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        update(est, readings, MODEL, rule)
        times.append(1e3 * (time.perf_counter() - t0))
    times.sort()
    return statistics.median(times), times[int(0.95 * (len(times) - 1))]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=2000)
    p.add_argument("--prior", type=float, default=0.07, help="prior variance per axis [m²]")
    p.add_argument("--robots", type=int, default=1)
    p.add_argument("--reps", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    print(f"NEES (2 is consistent) / error along robot→target [m]; prior {a.prior} m² a side, "
          f"{a.robots} robot(s), {a.trials} trials, seed {a.seed}; load {os.getloadavg()[0]:.2f}")
    for from_truth in (False, True):
        print(f"\nrobots at d from the {'truth' if from_truth else 'estimate'}")
        print(f"{'filter':8s}" + "".join(f"{f'd = {d} m':>16s}" for d in DISTANCES))
        for rule in (*FILTERS, "exact"):
            cells = [nees_at(d, a.prior, a.trials, rule, a.robots, from_truth, a.seed)
                     for d in DISTANCES]
            print(f"{rule:8s}" + "".join(f"{n:8.2f} {b:+.3f}".rjust(16) for n, b in cells),
                  flush=True)
    print(f"\nupdate time, 16 targets × 16 readings, {a.reps} reps [ms]")
    for rule in FILTERS:
        med, p95 = time_update(rule, a.reps)
        print(f"{rule:8s} median {med:6.2f}  p95 {p95:6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
