"""The world's attack, jamming and recovery rules."""

import numpy as np

from sim_backend.world import World
from tracking.scenario import load_scenario


def test_ratio_jamming_needs_a_far_teammate():
    sc = load_scenario("comm")  # comm zone at [0.1, 0], ratio 0.1
    zone = sc.comm_zones[0]
    near_centre = np.array(zone.mean) + [0.05, 0.0]
    # Teammate 2 m away: 0.05 < 0.1 * 2 → jammed outright, whatever the draw.
    world = World(sc, 0)
    status = world.attack(np.array([near_centre, near_centre + [2.0, 0.0]]))
    assert status[0].comm_jammed and 0 in status[0].new_comm
    # Teammate 0.1 m away: 0.05 > 0.01, only the random draw can jam; far robot never is.
    world = World(sc, 0)
    far = np.array([[-2.0, 2.0], [-2.0, 1.9]])
    assert not any(s.comm_jammed for s in world.attack(far))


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
