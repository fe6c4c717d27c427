"""Robot and target motion."""

from __future__ import annotations

import math

import numpy as np


def clip_command(u: np.ndarray, u_max: float) -> np.ndarray:
    return np.clip(np.asarray(u, float), -u_max, u_max)


def step_robot(x: np.ndarray, u: np.ndarray, dt: float, u_max: float,
               bounds: tuple[tuple[float, float], tuple[float, float]]) -> np.ndarray:
    """First order, x⁺ = x + dt·u, velocity per component in [−u_max, u_max], kept in the box."""
    nxt = np.asarray(x, float) + dt * clip_command(u, u_max)
    (x0, x1), (y0, y1) = bounds
    return np.array([min(max(nxt[0], x0), x1), min(max(nxt[1], y0), y1)])


def step_target(p: np.ndarray, velocity: np.ndarray, dt: float, motion: str, sigma: float,
                rng: np.random.Generator) -> np.ndarray:
    """`linear`: constant velocity. `random_walk`: the same drift plus √dt·σ·N(0, I)."""
    nxt = np.asarray(p, float) + dt * np.asarray(velocity, float)
    if motion == "random_walk":
        nxt = nxt + math.sqrt(dt) * sigma * rng.standard_normal(2)
    return nxt
