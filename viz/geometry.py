"""Pure geometry for the map: covariance ellipses, zone outlines, plus markers.

No Rerun here, so the rotation of an ellipse can be tested with numbers alone.
"""

from __future__ import annotations

import numpy as np

ELLIPSE_POINTS = 36


def ellipse_axes(cov, n_sigma: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Half-axis lengths (major first) and their unit directions (columns) of the
    n_sigma ellipse {x : xᵀ P⁻¹ x = n_sigma²} of a 2×2 covariance P."""
    p = np.asarray(cov, float).reshape(2, 2)
    p = 0.5 * (p + p.T)  # a wire round-trip can leave P a hair off symmetric
    vals, vecs = np.linalg.eigh(p)
    order = np.argsort(vals)[::-1]
    vals, vecs = np.clip(vals[order], 0.0, None), vecs[:, order]
    return n_sigma * np.sqrt(vals), vecs


def ellipse_polyline(mean, cov, n_sigma: float = 2.0, n: int = ELLIPSE_POINTS) -> np.ndarray:
    """Closed polyline (n+1, 2) of the n_sigma ellipse centred on `mean`."""
    half, vecs = ellipse_axes(cov, n_sigma)
    th = np.linspace(0.0, 2.0 * np.pi, n + 1)
    unit = np.stack([np.cos(th) * half[0], np.sin(th) * half[1]])  # (2, n+1) in the eigenframe
    return (vecs @ unit).T + np.asarray(mean, float).reshape(1, 2)


def ellipse_polylines(means, covs, n_sigma: float = 2.0, n: int = ELLIPSE_POINTS) -> np.ndarray:
    """Vectorised `ellipse_polyline` for (N, 2) means and (N, 2, 2) covariances → (N, n+1, 2)."""
    means = np.asarray(means, float).reshape(-1, 2)
    covs = np.asarray(covs, float).reshape(-1, 2, 2)
    covs = 0.5 * (covs + np.swapaxes(covs, 1, 2))
    vals, vecs = np.linalg.eigh(covs)  # ascending; the shape is the same either way round
    half = n_sigma * np.sqrt(np.clip(vals, 0.0, None))  # (N, 2)
    th = np.linspace(0.0, 2.0 * np.pi, n + 1)
    circle = np.stack([np.cos(th), np.sin(th)])  # (2, n+1)
    pts = np.einsum("nij,nj,jk->nki", vecs, half, circle)
    return pts + means[:, None, :]


def axis_ellipse(mean, diag, n_sigma: float, n: int = ELLIPSE_POINTS) -> np.ndarray:
    """A zone's outline: the n_sigma ellipse of a diagonal covariance (the zones' Σ)."""
    return ellipse_polyline(mean, np.diag(np.asarray(diag, float)), n_sigma, n)


def plus_segments(points, size: float) -> np.ndarray:
    """Two segments per point, a '+' of half-width `size`: (2·N, 2, 2)."""
    p = np.asarray(points, float).reshape(-1, 2)
    if not len(p):
        return np.zeros((0, 2, 2))
    dx = np.array([size, 0.0])
    dy = np.array([0.0, size])
    h = np.stack([p - dx, p + dx], axis=1)
    v = np.stack([p - dy, p + dy], axis=1)
    return np.concatenate([h, v])


def bounds_polyline(x: tuple[float, float], y: tuple[float, float]) -> np.ndarray:
    return np.array([[x[0], y[0]], [x[1], y[0]], [x[1], y[1]], [x[0], y[1]], [x[0], y[0]]])


# Rerun's 2D view puts y down, as images do, and takes no view coordinates yet
# (rerun-io/rerun#1387); report.png and every robotics map put y up. The map's root entity
# carries this mirror, so the view shows y up while each entity keeps the scenario's
# coordinates (hover and selection read what was logged).
MAP_MIRROR = (1.0, -1.0, 1.0)


def view_bounds(bounds) -> tuple[tuple[float, float], tuple[float, float]]:
    """The map's ((x0, x1), (y0, y1)) in the 2D view's coordinates, after MAP_MIRROR."""
    (x0, x1), (y0, y1) = bounds
    sx, sy = MAP_MIRROR[0], MAP_MIRROR[1]
    xs, ys = sorted((sx * x0, sx * x1)), sorted((sy * y0, sy * y1))
    return (xs[0], xs[1]), (ys[0], ys[1])
