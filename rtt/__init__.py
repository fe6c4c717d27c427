"""The command line, launchers and experiments of rtt."""


def version() -> str:
    """The installed distribution's version ("unknown" from a never-installed source tree)."""
    from importlib.metadata import PackageNotFoundError, version as dist_version

    try:
        return dist_version("rtt")
    except PackageNotFoundError:
        return "unknown"


# Exit status of a command stopped by Ctrl-C (the shell's 128 + SIGINT).
INTERRUPTED = 130



def _compiled_solver(*args, **kwargs):
    from rtt.planner_cache import compiled_solver  # casadi: only once a planner is built

    return compiled_solver(*args, **kwargs)


# Every rtt entry point (the CLI and the processes it starts, memory runs, benchmarks) plans
# with solvers compiled once per machine (rtt.planner_cache); tracking/, which does no I/O,
# would otherwise build them in CasADi's virtual machine (tracking.planner_solver).
from tracking.planner_solver import use_solver_source  # noqa: E402

use_solver_source(_compiled_solver)
