"""The way round known margins (tracking.detour) that draws a horizon plan out of a wedge."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tracking.detour import carrot, shortest_way

DISC = ([0.0, 0.0],), (1.0,)


def length(way) -> float:
    return sum(float(np.hypot(*(b - a))) for a, b in zip(way[:-1], way[1:]))


def test_a_clear_way_needs_no_detour():
    assert carrot([-2.0, 2.0], [2.0, 2.0], *DISC, reach=1.0) is None


def test_the_way_round_a_disc_never_cuts_it_and_is_nearly_the_shortest():
    way = shortest_way([-3.0, 0.0], [3.0, 0.0], *DISC)
    for a, b in zip(way[:-1], way[1:]):
        t = np.clip(-a @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        assert np.hypot(*(a + t * (b - a))) >= 1.0
    # two tangents of √(3² − 1) and an arc of π − 2·acos(1/3) round the unit disc
    best = 2 * math.sqrt(8.0) + (math.pi - 2 * math.acos(1.0 / 3.0))
    assert best <= length(way) <= 1.05 * best


def test_a_goal_inside_a_margin_is_watched_from_its_edge():
    """The wedge: the target's path runs through where two margins meet; the way ends at the
    nearest point outside both, not at the target."""
    centres, radii = [[-1.0, 0.0], [1.0, 0.0]], [1.2, 1.2]
    way = shortest_way([0.0, 3.0], [0.0, -0.2], centres, radii)
    end = way[-1]
    assert all(np.hypot(*(end - c)) >= r for c, r in zip(np.array(centres), radii))
    # the cushioned rims cross at (0, −√(1.26² − 1)) ≈ (0, −0.77), 0.57 m from the goal;
    # the rim is sampled every 7.5°, so the point taken lies within a few cm of there
    assert np.hypot(*(end - [0.0, -0.2])) < 0.7


def test_the_carrot_lies_one_reach_along_the_way():
    start, goal = np.array([-3.0, 0.0]), np.array([3.0, 0.0])
    way = shortest_way(start, goal, *DISC)
    point = carrot(start, goal, *DISC, reach=1.5)
    first = way[1]
    assert np.hypot(*(first - start)) > 1.5  # so the carrot lies on the first leg
    np.testing.assert_allclose(point, start + 1.5 * (first - start) / np.hypot(*(first - start)))
    assert carrot(start, goal, *DISC, reach=100.0) == pytest.approx(goal)


def test_a_robot_inside_a_margin_gets_no_detour():
    assert carrot([0.2, 0.0], [3.0, 0.0], *DISC, reach=1.0) is None
