"""The world's attack, jamming and recovery rules."""

import dataclasses

import numpy as np

from sim_backend.world import World
from sim_backend.moves import planned_command
from tracking.scenario import load_scenario
from transport.messages import Plan


def test_ratio_jamming_needs_a_far_teammate():
    """Two ways to be jammed (ALGORITHM.md): outright by the distance ratio, else by the
    random draw on the attack field. Seeds only change the draw."""
    sc = load_scenario("comm")  # comm zone at [0.1, 0], ratio 0.1
    zone = sc.comm_zones[0]
    near_centre = np.array(zone.mean) + [0.05, 0.0]
    seeds = range(200)

    def jammed(positions, seed):
        return World(sc, seed).attack(np.array(positions))[0].comm_jammed

    # Teammate 2 m away: 0.05 < 0.1 × 2, jammed outright, whatever the draw.
    assert all(jammed([near_centre, near_centre + [2.0, 0.0]], s) for s in seeds)
    # Teammate 1 cm away: 0.05 > 0.1 × 0.01, so only the draw can jam: at some seeds.
    drawn = sum(jammed([near_centre, near_centre + [0.01, 0.0]], s) for s in seeds)
    assert 0 < drawn < len(seeds) / 2
    # Far from the zone: never.
    assert not any(jammed([[-2.0, 2.0], [-2.0, 1.9]], s) for s in seeds)


def test_recovery_only_after_leaving_the_field():
    sc = load_scenario("sensing")
    world = World(sc, 1)
    centre = np.array(sc.sensing_zones[0].mean)
    away = np.array([-2.0, -2.0])
    # Sit on the zone centre until attacked.
    for _ in range(500):
        st = world.attack(np.array([centre, away]))[0]
        if st.sensing_attacked:
            break
    assert st.sensing_attacked
    # While inside (field above recover_eps) the robot never recovers.
    for _ in range(50):
        st = world.attack(np.array([centre, away]))[0]
        assert st.sensing_attacked and not st.sensing_recovered
    # Far away, the first step with no new attack recovers it.
    st = world.attack(np.array([away, away]))[0]
    assert st.sensing_recovered and not st.sensing_attacked


def test_targets_move_linearly_and_random_walk_is_seeded():
    sc = load_scenario("sensing")
    world = World(sc, 0)
    start = world.targets.copy()
    for _ in range(10):
        world.advance_targets()
    assert np.allclose(world.targets - start, [[0.1, 0.0], [0.1, 0.0]])
    # Target 1 on a random walk: the same seed walks the same path, another seed another,
    # and the drift stays the linear one (target 0 is untouched).
    walk = dataclasses.replace(sc.targets[1], motion="random_walk", sigma=0.25)
    sc = dataclasses.replace(sc, targets=(sc.targets[0], walk))

    def path(seed):
        w = World(sc, seed)
        out = []
        for _ in range(50):
            w.advance_targets()
            out.append(w.targets.copy())
        return np.array(out)

    a, b, c = path(3), path(3), path(4)
    assert np.array_equal(a, b) and not np.allclose(a[:, 1], c[:, 1])
    assert np.allclose(a[:, 0], c[:, 0])  # the linear target walks no noise
    steps = np.diff(a[:, 1], axis=0) - sc.dt * np.array(walk.velocity)
    assert 0.5 < np.std(steps) / (np.sqrt(sc.dt) * 0.25) < 1.5

def test_the_world_moves_a_member_only_by_a_plan_its_radio_delivers():
    """Lockstep: the world sends the next status once it knows every move. A member's move
    is its command in the plan of a robot of its radio group that names it, but only if
    its radio passes that plan and its estimate: a member that never hears its plan plans
    alone, and the world must wait for its report instead."""
    plan = Plan(term=256, step=7, members=[0, 1], commands={0: [0.1, 0.0], 1: [0.0, -0.2]},
                solve_ms=1.0, ok=True)
    plans = {0: plan}
    every = lambda c, kind: True  # noqa: E731
    assert planned_command(1, [0, 1], plans.get, every).tolist() == [0.0, -0.2]
    assert planned_command(0, [0, 1], plans.get, every).tolist() == [0.1, 0.0]
    # its radio lost the plan, or only the estimate: not known until it reports
    assert planned_command(1, [0, 1], plans.get, lambda c, kind: kind != "plan") is None
    assert planned_command(1, [0, 1], plans.get, lambda c, kind: kind != "estimate") is None
    # the coordinator's own command needs no radio
    assert planned_command(0, [0, 1], plans.get, lambda c, kind: False).tolist() == [0.1, 0.0]
    # a plan of a robot outside its radio group, or one that leaves it out, moves nobody
    assert planned_command(1, [1], plans.get, every) is None
    left_out = {0: Plan(term=256, step=7, members=[0], commands={0: [0.1, 0.0]}, solve_ms=1.0,
                        ok=True)}
    assert planned_command(1, [0, 1], left_out.get, every) is None
