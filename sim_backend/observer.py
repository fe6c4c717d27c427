"""What the world tells an observer (a Rerun recording) about each step.

The world process draws the run through this interface and imports no drawing code:
`rtt` hands it a `viz.Recorder`, a test or a headless run nothing. `NullObserver` is the
interface, with every call a no-op.
"""

from __future__ import annotations


class NullObserver:
    """Draws nothing. The methods and arguments are those of `viz.Recorder`."""

    def warm_up(self, robots=()) -> None:
        """Before the start-up barrier: anything slow on the first step."""

    def static_scene(self, bounds, zones_truth=None, title=None) -> None:
        """Once, when the run starts: the arena and the zones."""

    def robot_step(self, step, t, robot, position, mode, estimate_means=None,
                   estimate_covs=None, solve_ms=0.0, plan_age=0, known_zones=(),
                   is_coordinator=False) -> None:
        """One robot's step, from its report."""

    def world_step(self, step, t, truth, groups=(), metrics_row=None, *, positions=None,
                   team_means=None, team_covs=None, dead=()) -> None:
        """The world's side of a step: targets, radio groups, metrics."""

    def events(self, step, t, events, position=None, source=None) -> None:
        """Attacks, recoveries, faults, merges of a step."""

    def close(self) -> None:
        """The run is over: flush."""
