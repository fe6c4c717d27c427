"""Where a robot should head when known zones' margins stand between it and its target.

A horizon plan improves the last plan locally, so it cannot switch from one side of a zone
to the other: on `mixed` a robot whose target passes between two zones whose margins meet
parks at the wall for the rest of the run, under any horizon (docs/results.md, "Horizon
planner"). This module finds the shortest way to the target around the margins — a
visibility graph over polygons circumscribing each margin's disc — and gives its first
corner, which the horizon plan's last stage is drawn toward (`planner_horizon`).

Each margin is taken as a disc of radius offset + κ·√(largest variance): the chance
constraint's margin in its widest direction, so the way round is safe in every direction.
Pure numpy, no I/O.
"""

from __future__ import annotations

import heapq
import math
from typing import TYPE_CHECKING

import numpy as np

from tracking.zones import SensingZone, margin_coefficient

if TYPE_CHECKING:
    from tracking.planner import PlanInput

# Weight (per m²) of a horizon plan's pull of its last stage toward the point one plan's
# reach along the way round known margins (`detours`). On `mixed` seed 0 (N = 5) at 0.5 and
# 2 the wedged robot stayed parked (mean trace 0.109, as with no pull); at 8 it went round
# S2 (0.095); at 30, 0.098.
W_DETOUR = 8.0

# Corners of the polygon drawn round each disc; the polygon circumscribes the disc, so the
# way along its edges never cuts the margin.
CORNERS = 12
# The corners stand this much further out, so a path along the polygon clears the disc
# by a little more than the solver's tolerance.
CUSHION = 1.05


def _blocked_between(starts: np.ndarray, ends: np.ndarray, centres: np.ndarray,
                     radii: np.ndarray) -> np.ndarray:
    """(I, J): whether segment starts[i]–ends[j] comes closer than its radius to any disc's
    centre. One array expression for every pair: a Python loop over the pairs and discs was
    9 ms of each 8 × 8 horizon solve (27 000 segment tests)."""
    d = ends[None, :, :] - starts[:, None, :]                  # (I, J, 2)
    dd = np.einsum("ijx,ijx->ij", d, d)
    rel = centres[None, :, :] - starts[:, None, :]             # (I, K, 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(dd[:, :, None] == 0.0, 0.0,
                     np.einsum("ijx,ikx->ijk", d, rel) / dd[:, :, None])
    t = np.clip(t, 0.0, 1.0)                                   # (I, J, K)
    near = (starts[:, None, None, :] + t[..., None] * d[:, :, None, :]
            - centres[None, None, :, :])                       # (I, J, K, 2)
    return np.any(np.einsum("ijkx,ijkx->ijk", near, near) < radii * radii, axis=2)


def _blocked(a: np.ndarray, b: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> bool:
    """Whether segment a–b comes closer than its radius to any disc's centre."""
    return bool(_blocked_between(a[None], b[None], centres, radii)[0, 0])


def _nearest_free(p: np.ndarray, centres, radii) -> np.ndarray | None:
    """The point nearest `p` outside every disc: on one disc's rim, the nearest such point
    that no other disc covers (a target inside a margin is watched from its edge)."""
    angles = 2.0 * math.pi * np.arange(4 * CORNERS) / (4 * CORNERS)
    circle = np.column_stack([np.cos(angles), np.sin(angles)])
    rim = (centres[:, None, :] + CUSHION * radii[:, None, None] * circle[None]).reshape(-1, 2)
    free = ~_inside(rim, centres, radii)
    if not free.any():
        return None
    d = np.hypot(*(rim - p).T)
    return rim[np.flatnonzero(free)[np.argmin(d[free])]]


def _inside(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Per point (rows): whether it lies inside any disc."""
    gap = points[:, None, :] - centres[None]
    return np.any(np.einsum("pkx,pkx->pk", gap, gap) < radii ** 2, axis=1)


def carrot(start, goal, centres, radii, reach: float) -> np.ndarray | None:
    """The point `reach` along the shortest way from `start` to `goal` round the discs (the
    goal if the way is shorter), or None when the straight way is clear or no way round
    exists. A `goal` inside a disc is moved to the nearest point outside them all; a
    `start` inside one gets None (the chance constraint, not a detour, moves that robot).
    The way's first corner alone is no guide: a robot parked where two margins meet has
    one beside it."""
    path = shortest_way(start, goal, centres, radii)
    if path is None:
        return None
    left = float(reach)
    for a, b in zip(path[:-1], path[1:]):
        step = float(np.hypot(*(b - a)))
        if step >= left:
            return a + (b - a) * (left / step)
        left -= step
    return path[-1]


def shortest_way(start, goal, centres, radii) -> list[np.ndarray] | None:
    """The corners of the shortest way round the discs, start and goal included; None as
    in `carrot`."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    centres = np.asarray(centres, float).reshape(-1, 2)
    radii = np.asarray(radii, float).reshape(-1)
    if len(radii) == 0 or not _blocked(start, goal, centres, radii):
        return None
    if _inside(start[None], centres, radii)[0]:
        return None
    if _inside(goal[None], centres, radii)[0]:
        goal = _nearest_free(goal, centres, radii)
        if goal is None or not _blocked(start, goal, centres, radii):
            return None
    angles = 2.0 * math.pi * np.arange(CORNERS) / CORNERS
    ring = np.column_stack([np.cos(angles), np.sin(angles)]) / math.cos(math.pi / CORNERS)
    corners = (centres[:, None, :] + CUSHION * radii[:, None, None] * ring[None]).reshape(-1, 2)
    nodes = np.vstack([start, goal, corners[~_inside(corners, centres, radii)]])
    blocked = _blocked_between(nodes, nodes, centres, radii)
    steps = np.hypot(*(nodes[None, :, :] - nodes[:, None, :]).transpose(2, 0, 1))
    dist = {0: 0.0}
    prev: dict[int, int] = {}
    heap = [(0.0, 0)]
    done = set()
    while heap:
        d0, i = heapq.heappop(heap)
        if i in done:
            continue
        done.add(i)
        if i == 1:
            break
        for j in range(1, len(nodes)):
            if j in done or blocked[i, j]:
                continue
            nd = d0 + float(steps[i, j])
            if nd < dist.get(j, math.inf):
                dist[j], prev[j] = nd, i
                heapq.heappush(heap, (nd, j))
    if 1 not in prev:
        return None
    way, j = [nodes[1]], 1
    while j != 0:
        j = prev[j]
        way.append(nodes[j])
    return way[::-1]


def detours(inp: "PlanInput", pos: np.ndarray, mask: np.ndarray, active: np.ndarray,
            horizon: int, dt: float) -> np.ndarray:
    """Per robot (x, y, weight): the point one plan's reach (horizon × dt × u_max) along the
    way round the margins of the zones it knows to its nearest target (`carrot`), weight 0
    where the way is straight: the planner's `Layout.detour` parameters, toward which a
    horizon plan's last stage is drawn. Outside the NLP because the way round is a graph
    search, not a smooth function of the positions."""
    m = len(pos)
    out = np.zeros((m, 3))
    kappa_s, kappa_c = margin_coefficient(inp.eps_sensing), margin_coefficient(inp.eps_comm)
    others = [np.delete(pos, i, axis=0)[np.delete(active, i)] for i in range(m)]
    for i in range(m):
        if not active[i] or not np.any(mask[i] > 0):
            continue
        targets = np.asarray(inp.target_means, float)[mask[i] > 0]
        goal = targets[np.argmin(np.sum((targets - pos[i]) ** 2, axis=1))]
        c_star = (float(np.max(np.hypot(*(others[i] - pos[i]).T)))
                  if inp.use_c_star and len(others[i]) else 0.0)
        centres, radii = [], []
        for zones, known, kappa in ((inp.sensing_zones, inp.sensing_mask, kappa_s),
                                    (inp.comm_zones, inp.comm_mask, kappa_c)):
            for k, z in enumerate(zones):
                if known is not None and not np.asarray(known, bool)[i, k]:
                    continue
                offset = z.clearance if isinstance(z, SensingZone) else z.ratio * c_star
                centres.append(z.mean)
                radii.append(offset + kappa * math.sqrt(max(z.cov)))
        reach = horizon * dt * float(inp.u_max[i])
        point = carrot(pos[i], goal, centres, radii, reach)
        if point is not None:
            out[i] = (point[0], point[1], W_DETOUR)
    return out
