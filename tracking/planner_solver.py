"""Where a planner's NLP solver comes from: the solver's options, and a process-wide source.

tracking/ does no I/O, so what it builds by itself is the solver in CasADi's virtual
machine (`interpreted_solver`). Compiling the problem to C and caching the library on disk
(gcc, a file lock, a background process) is the application's business: `rtt` installs
its `rtt.planner_cache.compiled_solver` as the source with `use_solver_source` when it is
imported, so every rtt entry point (the CLI, its processes, memory runs, benchmarks) plans
with compiled solvers, and code below rtt never learns how.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Protocol

# casadi is imported where it is used: rtt installs its source when it is imported, and a
# command that plans nothing (`rtt estop`) must not wait ~0.1 s for casadi.
if TYPE_CHECKING:
    import casadi as ca

    from tracking.planner_model import Layout, PlanShape
    from tracking.sensor import SensorModel


@dataclass
class SolverBundle:
    solver: ca.Function
    traces: ca.Function
    layout: Layout
    compiled: bool
    # the Hessian the solver calls: a Python callback must outlive the solver that calls it
    hessian: ca.Function | None = None


# SQP whose QPs qpOASES solves (dense). It was qrqp, whose active set cycles on this
# problem: at 8×8 a stretch of ~15 steps hit its iteration cap in every QP (12 ms each),
# whole solves took 250–390 ms, most ended as fallbacks, and in wall clock the
# coordinator fell three steps behind and was taken over. qpOASES solved the same run's
# QPs with no fallback (8×8 memory run: max 24 ms against 391 ms a solve) and tracks as
# well on the shipped scenarios (docs/runtime.md, "Where the time goes").
DEFAULT_KIND = "sqp-qpoases"

# Eigenvalues of the QP's Hessian are raised to at least this.
CONVEXIFY_MARGIN = 1e-3

# Active-set iterations of one qrqp QP (its default is 1000), for the kind sqp-qrqp: past
# a few dozen a QP was cycling (single SQP steps of 400 ms at 8×8).
QP_MAX_ITER = 50


def convexify(kind: str, horizon: int) -> str:
    """How a kind's QP Hessian is made positive definite: "casadi" (sqpmethod's own
    eigen-clip, a one-step plan), "numpy" (`ClippedHessian`, a horizon plan), or "none"
    (IPOPT corrects inertia itself; an SQP kind whose third part is not "eigen")."""
    parts = kind.split("-")
    if parts[0] != "sqp" or (len(parts) > 2 and parts[2] != "eigen"):
        return "none"
    return "casadi" if horizon == 1 else "numpy"


def solver_options(kind: str, max_iter: int, horizon: int) -> tuple[str, dict]:
    """CasADi's plugin name and its options for a solver kind: "sqp-<qp solver>[-eigen]"
    or "ipopt".

    A one-step plan's SQP clips the Hessian's eigenvalues itself ("-eigen"); a horizon
    plan's Hessian arrives clipped (`ClippedHessian`), so its SQP is told not to."""
    parts = kind.split("-")
    if parts[0] == "sqp":
        qp = parts[1] if len(parts) > 1 else "qpoases"
        qp_opts = {"qrqp": {"print_iter": False, "print_header": False, "print_info": False,
                            "error_on_fail": False,
                            "max_iter": QP_MAX_ITER},
                   "qpoases": {"printLevel": "none", "sparse": False, "error_on_fail": False},
                   "daqp": {"error_on_fail": False}}.get(qp, {})
        opts = {
            "qpsol": qp, "qpsol_options": qp_opts, "max_iter": max_iter,
            "print_header": False, "print_iteration": False, "print_status": False,
            "print_time": False, "error_on_fail": False,
            "tol_pr": 1e-8, "tol_du": 1e-6,
            "min_step_size": 1e-12,
            # A horizon's steps are long (a whole plan's worth of controls): with 3
            # backtracking trials its line search failed and SQP took the step anyway,
            # oscillating to the iteration cap on 45 of 300 plan-bench solves at 4 × 4;
            # with 20, all 300 converged. The one-step plan keeps its 3.
            "max_iter_ls": 3 if horizon == 1 else 20,
        }
        if convexify(kind, horizon) == "casadi":
            opts.update(convexify_strategy="eigen-clip", max_iter_eig=1000,
                        convexify_margin=CONVEXIFY_MARGIN)
        return "sqpmethod", opts
    return "ipopt", {
        "print_time": False, "error_on_fail": False,
        "ipopt": {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": 1e-8,
                  "warm_start_init_point": "yes", "mu_init": 1e-4,
                  "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6,
                  "mu_strategy": "monotone"},
    }


def clipped_hessian(hess: ca.Function, layout: Layout, kind: str) -> ca.Function:
    """`hess` with its control block's eigenvalues clipped (numpy's eigh) for a horizon
    plan, whose dense control block is 2 × robots × horizon square: CasADi's own
    eigen-clip spent 10–160 ms of each 8 × 8, horizon-5 solve (80 × 80) on it, and aborted
    the solve at its default iteration cap; numpy takes well under a millisecond. Adding a
    multiple of the identity instead (Gershgorin's bound, CasADi's "regularize") and
    Gauss–Newton (dropping the curvature blocks) cost nothing per iteration but left most
    solves at the 25-iteration cap. A one-step plan keeps CasADi's clip, and IPOPT
    corrects inertia itself: both get `hess` as it is (`convexify`)."""
    if convexify(kind, layout.shape.horizon) != "numpy":
        return hess
    from tracking.hessian_clip import ClippedHessian

    return ClippedHessian(hess, 2 * layout.shape.robots * layout.moves,
                          CONVEXIFY_MARGIN)


def hessian_for(kind: str, prob) -> ca.Function:
    """The Lagrangian's Hessian in the form the kind's solver takes."""
    import casadi as ca

    if kind.startswith("sqp"):
        return prob.hess_lag
    # IPOPT takes the upper triangle only
    lay = prob.layout
    x, p = ca.MX.sym("x", lay.n_x), ca.MX.sym("p", lay.n_p)
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", lay.n_g)
    return ca.Function("nlp_hess_l", [x, p, lf, lg], [ca.triu(prob.hess_lag(x, p, lf, lg))],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])


def problem(shape: PlanShape, dt: float, sensor: SensorModel, kind: str):
    """The symbolic problem, its Hessian for `kind`, and the NLP dict CasADi takes."""
    from tracking.planner_model import build_problem

    prob = build_problem(shape, dt, sensor)
    return prob, hessian_for(kind, prob), {"x": prob.x, "p": prob.p, "f": prob.f, "g": prob.g}


@contextlib.contextmanager
def quiet_native_stdout():
    """qpOASES prints its licence banner whenever a solver (and each of its memories) is
    made, and `rtt run` and `rtt plan-build` print results on stdout. CasADi's Python
    module sends its C++ output to Python's sys.stdout, so that is where it is caught
    (measured: silencing file descriptor 1 as well changed nothing, piped or not)."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield


class SolverSource(Protocol):
    def __call__(self, shape: PlanShape, dt: float, sensor: SensorModel, *, max_iter: int,
                 compiled: bool | None = None, cache_dir: str | None = None) -> SolverBundle:
        ...


def interpreted_solver(shape: PlanShape, dt: float, sensor: SensorModel, *, max_iter: int,
                       compiled: bool | None = None, cache_dir: str | None = None,
                       kind: str = DEFAULT_KIND) -> SolverBundle:
    """The solver in CasADi's virtual machine: built in memory, nothing read or written."""
    if compiled:
        raise ValueError("a compiled planner needs a compiling solver source "
                         "(import rtt, which installs rtt.planner_cache)")
    name, opts = solver_options(kind, max_iter, shape.horizon)
    return vm_bundle(kind, name, opts, *problem(shape, dt, sensor, kind))


def vm_bundle(kind: str, name: str, opts: dict, prob, hess, nlp) -> SolverBundle:
    """The solver of a built problem (`problem`'s three) in CasADi's virtual machine."""
    import casadi as ca

    hess = clipped_hessian(hess, prob.layout, kind)
    solver = ca.nlpsol("plan", name, nlp, dict(opts, hess_lag=hess))
    return SolverBundle(solver, prob.traces, prob.layout, False, hess)


_source: SolverSource = interpreted_solver


def use_solver_source(source: SolverSource) -> None:
    """Every planner built from now on in this process gets its solver from `source`."""
    global _source
    _source = source


def solver_source() -> Callable[..., SolverBundle]:
    return _source
