"""benchmarks/watch_distance.py, which docs/results.md cites for oracle against resilient:
its distance is each target's to its nearest robot, and a folder without runs is one line
and exit 2."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "watch_distance.py"
_spec = importlib.util.spec_from_file_location("watch_distance", _PATH)
wd = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(wd)


def _metrics() -> dict:
    # two steps; robot 0 near target 0, robot 1 far from both at step 0, on target 1 at step 1
    return {"steps_completed": 2, "dt": 0.1,
            "per_robot": {"0": {"position": [[0.0, 0.0], [0.0, 0.0]]},
                          "10": {"position": [[9.0, 9.0], [3.0, 4.0]]},
                          "1": {"position": [[5.0, 5.0], [5.0, 5.0]]}},
            "targets": [[[0.0, 1.0], [3.0, 0.0]], [[0.0, 1.0], [3.0, 4.0]]],
            "events": [{"kind": "sensing_attack", "step": 1}, {"kind": "comm_attack", "step": 0},
                       {"kind": "sensing_attack", "step": 1}]}


def test_the_distance_is_each_targets_to_its_nearest_robot_not_a_robots_to_its_target():
    d = wd.watch_distance(_metrics())
    # step 0: target 0 is 1 from robot 0, target 1 is 3 from robot 0; step 1: 1 and 0
    np.testing.assert_allclose(d, [2.0, 0.5])


def test_only_sensing_attacks_are_counted_and_they_accumulate():
    np.testing.assert_array_equal(wd.attacks_so_far(_metrics()), [0, 2])


def test_a_folder_without_the_scenarios_runs_is_one_line_and_exit_2(tmp_path, capsys):
    assert wd.main([str(tmp_path), "mixed", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "mixed" in err
    assert not (tmp_path / "x.png").exists()
