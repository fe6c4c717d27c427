"""Who tracks which target when robots are lost, without I/O.

The paper's assignment is fixed (scenario `assignment`, robots × targets). When a robot
dies its targets were tracked by no one: after `kill:leader@1.8` on `comm` the trace was
50× the fault-free run's 5 s later and stayed there. A coordinator now hands each target
whose every assigned robot is lost to the member of its group nearest the target's
estimate. Only lost (dead) robots count, not robots merely out of reach (jammed, cut, the
other side of a partition): those still track their own targets, and the paper's
comparison (jamming is its subject) is unchanged. `planner.reassign_lost: false` in a
scenario keeps the fixed assignment even then.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence

import numpy as np


def reassigned(assignment: np.ndarray, robot_ids: Sequence[int], members: Collection[int],
               lost: Collection[int], positions: Mapping[int, np.ndarray],
               target_means: np.ndarray) -> np.ndarray:
    """`assignment` (rows = `robot_ids`, 0/1) with each orphaned target given to the member
    nearest its estimated position. A target is orphaned when it has assigned robots and all
    of them are lost; targets nobody was assigned stay so. Ties go to the lower id."""
    out = np.array(assignment, float, copy=True)
    ids = list(robot_ids)
    lost, candidates = set(lost), sorted(set(members) - set(lost))
    if not lost or not candidates:
        return out
    rows_lost = [r for r, i in enumerate(ids) if i in lost]
    rows_alive = [r for r, i in enumerate(ids) if i not in lost]
    means = np.asarray(target_means, float).reshape(-1, 2)
    for j in range(out.shape[1]):
        col = out[:, j]
        if col[rows_lost].any() and not col[rows_alive].any():
            d = [float(np.hypot(*(np.asarray(positions[i], float) - means[j])))
                 for i in candidates]
            out[ids.index(candidates[int(np.argmin(d))]), j] = 1.0
    return out
