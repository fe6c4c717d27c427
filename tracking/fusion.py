"""Covariance intersection: fuse two estimates whose cross-correlation is unknown."""

from __future__ import annotations

import math

import numpy as np

from .ekf import Estimate

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_TOL = 1e-6
# A golden-section bracket shrinks by the same factor whatever the function values, so every
# target of a team estimate takes the same number of steps and all run as one array.
_STEPS = math.ceil(math.log(_TOL) / math.log(_GOLDEN))


def _fused_traces(omega: np.ndarray, i1: np.ndarray, i2: np.ndarray) -> np.ndarray:
    """trace((ω I1 + (1−ω) I2)⁻¹) per target; a 2×2 inverse's trace is trace/det."""
    w = omega[:, None, None]
    m = w * i1 + (1.0 - w) * i2
    return (m[:, 0, 0] + m[:, 1, 1]) / (m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0])


def best_omegas(i1: np.ndarray, i2: np.ndarray) -> np.ndarray:
    """Per target, ω ∈ [0, 1] minimising trace(Σm). trace((ωA + (1−ω)B)⁻¹) is convex in ω,
    so a golden-section search on the bracket finds the global minimum (ends included)."""
    n = len(i1)
    lo, hi = np.zeros(n), np.ones(n)
    a, b = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
    fa, fb = _fused_traces(a, i1, i2), _fused_traces(b, i1, i2)
    for _ in range(_STEPS):
        left = fa < fb  # the minimum is in [lo, b]
        hi = np.where(left, b, hi)
        lo = np.where(left, lo, a)
        new_a = hi - _GOLDEN * (hi - lo)
        new_b = lo + _GOLDEN * (hi - lo)
        a, b = np.where(left, new_a, b), np.where(left, a, new_b)
        fa, fb = (np.where(left, _fused_traces(a, i1, i2), fb),
                  np.where(left, fa, _fused_traces(b, i1, i2)))
    cands = np.stack([np.zeros(n), np.ones(n), 0.5 * (lo + hi)])
    scores = np.stack([_fused_traces(c, i1, i2) for c in cands])
    return cands[np.argmin(scores, axis=0), np.arange(n)]


def _intersect(z1, s1, z2, s2):
    i1, i2 = np.linalg.inv(s1), np.linalg.inv(s2)
    omega = best_omegas(i1, i2)
    w = omega[:, None, None]
    info = w * i1 + (1.0 - w) * i2
    sm = np.linalg.inv(info)
    zm = np.einsum("nij,nj->ni", sm, np.einsum("nij,nj->ni", w * i1, z1)
                   + np.einsum("nij,nj->ni", (1.0 - w) * i2, z2))
    return zm, 0.5 * (sm + np.swapaxes(sm, 1, 2)), omega


def covariance_intersection(z1: np.ndarray, s1: np.ndarray, z2: np.ndarray,
                            s2: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Σm⁻¹ = ω Σ1⁻¹ + (1−ω) Σ2⁻¹, ẑm = Σm (ω Σ1⁻¹ ẑ1 + (1−ω) Σ2⁻¹ ẑ2)."""
    zm, sm, omega = _intersect(np.asarray(z1, float)[None], np.asarray(s1, float)[None],
                               np.asarray(z2, float)[None], np.asarray(s2, float)[None])
    return zm[0], sm[0], float(omega[0])


def merge_estimates(a: Estimate, b: Estimate) -> Estimate:
    """Per-target covariance intersection of two team estimates (all targets at once)."""
    out = a.copy()
    out.means[:], out.covs[:], _ = _intersect(a.means, a.covs, b.means, b.covs)
    return out
