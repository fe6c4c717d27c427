"""Covariance intersection: fuse two estimates whose cross-correlation is unknown."""

from __future__ import annotations

import math

import numpy as np

from .ekf import Estimate

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def _fused_trace(omega: float, i1: np.ndarray, i2: np.ndarray) -> float:
    return float(np.trace(np.linalg.inv(omega * i1 + (1.0 - omega) * i2)))


def best_omega(i1: np.ndarray, i2: np.ndarray, tol: float = 1e-6) -> float:
    """ω ∈ [0, 1] minimising trace(Σm); trace((ωA + (1−ω)B)⁻¹) is convex in ω, so a
    golden-section search on the bracket finds the global minimum (endpoints included)."""
    lo, hi = 0.0, 1.0
    a = hi - _GOLDEN * (hi - lo)
    b = lo + _GOLDEN * (hi - lo)
    fa, fb = _fused_trace(a, i1, i2), _fused_trace(b, i1, i2)
    while hi - lo > tol:
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - _GOLDEN * (hi - lo)
            fa = _fused_trace(a, i1, i2)
        else:
            lo, a, fa = a, b, fb
            b = lo + _GOLDEN * (hi - lo)
            fb = _fused_trace(b, i1, i2)
    mid = 0.5 * (lo + hi)
    # The minimum of a convex function on [0, 1] may sit at an end.
    return min((0.0, 1.0, mid), key=lambda w: _fused_trace(w, i1, i2))


def covariance_intersection(z1: np.ndarray, s1: np.ndarray, z2: np.ndarray,
                            s2: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Σm⁻¹ = ω Σ1⁻¹ + (1−ω) Σ2⁻¹, ẑm = Σm (ω Σ1⁻¹ ẑ1 + (1−ω) Σ2⁻¹ ẑ2)."""
    i1, i2 = np.linalg.inv(s1), np.linalg.inv(s2)
    omega = best_omega(i1, i2)
    info = omega * i1 + (1.0 - omega) * i2
    sm = np.linalg.inv(info)
    zm = sm @ (omega * i1 @ z1 + (1.0 - omega) * i2 @ z2)
    return zm, 0.5 * (sm + sm.T), omega


def merge_estimates(a: Estimate, b: Estimate) -> Estimate:
    """Per-target covariance intersection of two team estimates."""
    out = a.copy()
    for j in range(len(a.means)):
        out.means[j], out.covs[j], _ = covariance_intersection(
            a.means[j], a.covs[j], b.means[j], b.covs[j])
    return out
