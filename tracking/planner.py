"""The chance-constrained planner (group, jammed-single and escape plans), one or N steps ahead.

One CasADi NLP per `PlanShape`, built once and re-solved every step with new parameters,
warm-started from the previous primal solution. The solver is CasADi's SQP
(`sqpmethod`) with the active-set QP solver qpOASES, a Hessian assembled from the problem's
structure (see `planner_model`) and eigenvalue clipping: a warm-started step usually needs
1–2 SQP iterations, where IPOPT, which must re-centre from a warm start, needs ~5 and is
3× slower here. Where the solver comes from is `planner_solver`'s source: by itself
tracking/ builds it in CasADi's virtual machine; rtt installs one that compiles the
problem's functions to C once per shape and caches them on disk (`rtt.planner_cache`).

Its size (about 550 lines) is one solve loop, its parameter packing and its recovery rules
(warm start, the multiplier re-solve, the cold start, the fallback), kept together because
each rule answers another's failure; the models are `planner_model` (one step) and
`planner_horizon` (N steps, `PlanShape.horizon`), the solver's source `planner_solver`.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import casadi as ca
import numpy as np

from tracking.detour import detours
from tracking.planner_model import ZONE_PARAMS, PlanShape, info_trace
from tracking.planner_solver import SolverBundle, quiet_native_stdout, solver_source
from tracking.sensor import SensorModel
from tracking.weights import Weights
from tracking.zones import CommZone, SensingZone, chance_residual, margin_coefficient

__all__ = ["PlanShape", "Weights", "PlanInput", "PlanResult", "Planner", "planner_for"]

log = logging.getLogger(__name__)

# An unused zone slot is parked far away with unit spread so its (switched-off) residual
# stays finite and smooth.
_PARKED_ZONE = (1e3, 1e3, 1.0, 1.0, 0.0)
_CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
_ITER_LIMIT = "Maximum_Iterations_Exceeded"
# SQP found no step worth taking (its QP step below min_step_size) while its dual
# tolerance was not met: the iterate is as good as the QP model can make it. A horizon
# plan ended so on a quarter of the 2 × 2 plan-bench's solves (76 of 300, every one after
# a single iteration) and fell back each time, so a horizon plan accepts it. The one-step
# plan (4 of 300) does not: accepting it moved docs/results.md's numbers (comm2's
# robot-steps in zones 178.5 → 178.1), which are the paper's planner's.
_STALLED = "Search_Direction_Becomes_Too_Small"
# Margin violation (m) tolerated in an iterate returned at the iteration limit.
FEAS_TOL = 1e-4
# A horizon plan cut off by its iteration budget misses a margin by its linearisation's
# error, which a slack can carry: up to this much (m), the slack of the missed row is
# raised by the miss and the plan is flown (`Planner._repaired`). Its later stages' box rows
# get the same tolerance: only stage 0 is flown, the rest is the next step's warm start.
# At 16 × 16, N = 5 (a budget of 2 iterations) 240 of 300 plan-bench solves fell back with
# FEAS_TOL for misses of 0.1–0.5 mm at stage 0 and up to 9 mm later, and the robots flew
# their last plan instead of a better one; now none does. (The objective reported stays the
# solver's, without the raised slacks' penalty.)
HORIZON_MISS_TOL = 1e-2


# Real-time iteration budget. A warm-started SQP step usually converges in 1–3 iterations,
# but on hard steps (a robot in a target's bearing well, a zone boundary) it ran to the
# 25-iteration cap, twice with the multiplier re-solve: 147 ms at 16×16 (3.4 ms an
# iteration), past dt. An iteration costs about ∝ robots × targets, so the budget keeps
# their product × iterations within what 25 iterations cost at 8×8 — a quarter of a
# 0.1 s step on a 2-core machine — never below 2. As in real-time-iteration MPC, an
# unconverged iterate that keeps every margin is applied, and the next step starts from it.
# Iterations, not milliseconds, so lockstep and the in-memory run stay identical. Up to 8×8
# (every shipped scenario) the budget is the old cap: their results did not change.
MAX_ITER = 25
BUDGET_PAIR_ITERS = MAX_ITER * 64  # at dt = 0.1 s


@dataclass
class PlanInput:
    positions: np.ndarray  # (M, 2)
    u_max: np.ndarray  # (M,)
    bounds: tuple[tuple[float, float], tuple[float, float]]  # ((xmin, xmax), (ymin, ymax))
    active: np.ndarray  # (M,) bool
    can_sense: np.ndarray  # (M,) bool
    assignment: np.ndarray  # (M, N) 0/1
    target_means: np.ndarray  # (N, 2)
    target_prior_covs: np.ndarray  # (N, 2, 2), P⁻ = P + Q
    sensing_zones: Sequence[SensingZone]
    comm_zones: Sequence[CommZone]
    eps_sensing: float
    eps_comm: float
    weights: Weights = field(default_factory=Weights)
    use_c_star: bool = True  # False for the single-robot plan (c* = 0)
    # Which robot plans around which zone slot, (M, S) and (M, C); None: every robot around
    # every zone given. Under `individual` each robot knows only its own zones.
    sensing_mask: np.ndarray | None = None
    comm_mask: np.ndarray | None = None
    # The estimator's Q (P⁻ = P + Q·I a step): how a horizon plan predicts the covariance
    # between its stages. A one-step plan has it in target_prior_covs already.
    process_noise: float = 0.0


@dataclass
class PlanResult:
    u: np.ndarray  # (M, 2), always within bounds
    sensing_slack: np.ndarray  # (M, S)
    comm_slack: np.ndarray  # (M, C)
    ok: bool  # solver converged
    fallback: bool  # u is the fallback command, not a solution
    iterations: int
    solve_ms: float
    objective: float


def control_bounds(positions: np.ndarray, u_max: np.ndarray, bounds, dt: float,
                   active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-component u box: the speed limit intersected with staying inside the position box.

    A robot already outside the box (by more than one step) gets a box that drives it back
    at full speed instead of an empty one.
    """
    lo_box = np.array([bounds[0][0], bounds[1][0]])
    hi_box = np.array([bounds[0][1], bounds[1][1]])
    um = np.asarray(u_max, float)[:, None]
    lo = np.maximum(-um, (lo_box - positions) / dt)
    hi = np.minimum(um, (hi_box - positions) / dt)
    lo = np.minimum(lo, um)
    hi = np.maximum(hi, -um)
    hi = np.maximum(hi, lo)
    off = ~np.asarray(active, bool)
    lo[off] = 0.0
    hi[off] = 0.0
    return lo, hi


class Planner:
    """Solves the plan of one shape, step after step, warm-started."""

    def __init__(self, shape: PlanShape, dt: float, sensor: SensorModel, *,
                 compiled: bool | None = None, cache_dir: str | None = None,
                 max_iter: int = MAX_ITER):
        t0 = time.perf_counter()
        self.shape = shape
        self.dt = float(dt)
        self.sensor = sensor
        with quiet_native_stdout():
            self._b: SolverBundle = shared_bundle(shape, self.dt, sensor, compiled=compiled,
                                                  cache_dir=cache_dir, max_iter=max_iter)
        self.build_seconds = time.perf_counter() - t0
        self.compiled = self._b.compiled
        lay = self._b.layout
        self._lay = lay
        # The solver reads its inputs from, and writes its outputs to, these arrays in place
        # (CasADi's zero-copy buffer): no DM conversion and no dict per call.
        self._x0, self._p = np.zeros(lay.n_x), np.zeros(lay.n_p)
        self._lbx, self._ubx = np.zeros(lay.n_x), np.full(lay.n_x, np.inf)
        self._lbg, self._ubg = np.zeros(lay.n_g), np.full(lay.n_g, np.inf)
        self._lam_x0, self._lam_g0 = np.zeros(lay.n_x), np.zeros(lay.n_g)
        self._x, self._f, self._g = np.zeros(lay.n_x), np.zeros(1), np.zeros(lay.n_g)
        self._lam_x, self._lam_g = np.zeros(lay.n_x), np.zeros(lay.n_g)
        self._lam_p = np.zeros(lay.n_p)
        self._last_u = np.zeros((shape.robots, 2))
        # next step's warm start from this step's solution (identity at horizon 1)
        self._shift_x, self._shift_g = lay.shifted()
        # per zone row of one stage (sensing rows, then comm): the x index of its slack
        self._row_slack = np.concatenate([lay.nu.start + lay.slack_of_rows("sensing"),
                                          lay.xi.start + lay.slack_of_rows("comm")])
        self.reset()

    @property
    def solver(self) -> ca.Function:
        return self._b.solver

    def _new_memory(self) -> None:
        """A solver memory of this planner's own, never used before. The QP solver keeps
        state in it between solves (qpOASES hot-starts from the last QP's working set), so
        a memory another planner released, or this planner's warm-up left, would make the
        next solves depend on what ran before in the process: in a memory run the first
        steps of a team differed in the last bit from those of its robot processes."""
        with quiet_native_stdout():
            buf, run = self._b.solver.buffer()
        # CasADi hands a released memory, state and all, to the next buffer: every buffer
        # stays alive for the life of the process (one per planner and warm-up).
        _MEMORIES.append(buf)
        self._buf, self._run = buf, run
        for k, arr in enumerate((self._x0, self._p, self._lbx, self._ubx, self._lbg,
                                 self._ubg, self._lam_x0, self._lam_g0)):
            buf.set_arg(k, memoryview(arr))
        for k, arr in enumerate((self._x, self._f, self._g, self._lam_x, self._lam_g,
                                 self._lam_p)):
            buf.set_res(k, memoryview(arr))

    def reset(self) -> None:
        self._new_memory()
        self._x0.fill(0.0)
        self._lam_x0.fill(0.0)
        self._lam_g0.fill(0.0)
        self._last_u.fill(0.0)

    def warm_up(self, inp: "PlanInput") -> None:
        """Solve once and forget it: the first call of a loaded solver costs several
        times a later one (allocation, page faults of the library), which is a missed
        deadline at a robot's first real step. The planner is left as new."""
        self.solve(inp)
        self.reset()

    # parameter packing --------------------------------------------------------------------
    def _pack(self, inp: PlanInput) -> tuple[np.ndarray, np.ndarray]:
        sh, lay, p = self.shape, self._lay, self._p
        pos = np.asarray(inp.positions, float).reshape(sh.robots, 2)
        active = np.asarray(inp.active, bool).reshape(sh.robots)
        sense = np.asarray(inp.can_sense, bool).reshape(sh.robots)
        p[lay.pos] = pos.ravel()
        p[lay.active] = active
        mask = np.asarray(inp.assignment, float).reshape(sh.robots, sh.targets)
        mask = mask * (sense & active)[:, None]
        p[lay.mask] = mask.ravel()
        p[lay.means] = np.asarray(inp.target_means, float).reshape(-1)
        p[lay.prior_info] = _prior_information(inp.target_prior_covs, sh.targets)
        ns = _pack_zones(p[lay.sensing], inp.sensing_zones, sh.sensing_slots, "clearance")
        nc = _pack_zones(p[lay.comm], inp.comm_zones, sh.comm_slots, "ratio")
        w = inp.weights
        p[lay.scalars] = (_kappa(inp.eps_sensing), _kappa(inp.eps_comm),
                          w.trace, w.control, w.sensing_slack, w.comm_slack,
                          1.0 if inp.use_c_star and sh.robots > 1 else 0.0)
        p[lay.q] = float(inp.process_noise)

        lo, hi = control_bounds(pos, inp.u_max, inp.bounds, self.dt, active)
        self._lbx[lay.u] = lo.ravel()
        self._ubx[lay.u] = hi.ravel()
        self._set_slots(ns, nc, active, inp.sensing_mask, inp.comm_mask)
        if sh.horizon > 1:
            self._later_stages(pos, np.asarray(inp.u_max, float).reshape(sh.robots), active,
                               inp.bounds)
            p[lay.detour] = detours(inp, pos, mask, active, sh.horizon, self.dt).ravel()
        return lo, hi

    def _later_stages(self, pos: np.ndarray, u_max: np.ndarray, active: np.ndarray,
                      bounds) -> None:
        """Bounds of a horizon's stages 1..: the speed limit on u, and each position in the
        box, or as close to it as full speed gets a robot that starts outside; a robot
        held still has no stages to plan."""
        sh, lay = self.shape, self._lay
        um = np.repeat(np.where(active, u_max, 0.0), 2)
        box_lo = np.array([bounds[0][0], bounds[1][0]])
        box_hi = np.array([bounds[0][1], bounds[1][1]])
        m2 = 2 * sh.robots
        on = np.repeat(active, 2)
        for k in range(1, sh.horizon):
            self._lbx[lay.u_at(k)] = -um
            self._ubx[lay.u_at(k)] = um
            reach = ((k + 1) * self.dt * u_max)[:, None]
            lo = np.minimum(box_lo, pos + reach).ravel()
            hi = np.maximum(box_hi, pos - reach).ravel()
            rows = slice(lay.box.start + (k - 1) * m2, lay.box.start + k * m2)
            self._lbg[rows] = np.where(on, lo, -np.inf)
            self._ubg[rows] = np.where(on, hi, np.inf)

    def _set_slots(self, n_sensing: int, n_comm: int, active: np.ndarray,
                   sensing_mask: np.ndarray | None, comm_mask: np.ndarray | None) -> None:
        """A slot is live for an active robot and a known zone; otherwise its constraint is
        dropped (lbg = −inf) at every stage, and a slack none of whose rows is live is fixed
        at 0. Keeps the live rows of one stage (`_live`) for the plan's slack report."""
        sh, lay = self.shape, self._lay
        live = []
        for slots, n_on, mask in ((sh.sensing_slots, n_sensing, sensing_mask),
                                  (sh.comm_slots, n_comm, comm_mask)):
            on = np.zeros((sh.robots, slots), bool)
            on[:, :n_on] = active[:, None]
            if mask is not None and slots:
                on[:, :n_on] &= np.asarray(mask, bool).reshape(sh.robots, -1)[:, :n_on]
            live.append(on.ravel())
        self._live = np.concatenate(live)
        slacks = slice(lay.nu.start, lay.xi.stop)
        used = np.zeros(lay.n_x, bool)
        used[self._row_slack[self._live]] = True
        self._ubx[slacks] = np.where(used[slacks], np.inf, 0.0)
        rows = lay.g_at(1)
        for k in range(sh.horizon):
            self._lbg[k * rows:(k + 1) * rows] = np.where(self._live, 0.0, -np.inf)

    # solve ------------------------------------------------------------------------------
    def solve(self, inp: PlanInput) -> PlanResult:
        t0 = time.perf_counter()
        try:
            lo, hi = self._pack(inp)
        except (ValueError, TypeError) as exc:  # malformed input: nothing to solve
            log.warning("planner input rejected: %s", exc)
            return self._fallback(inp, None, None, t0, 0)
        if not (np.all(np.isfinite(self._p)) and np.all(np.isfinite(lo))
                and np.all(np.isfinite(hi))):
            return self._fallback(inp, lo, hi, t0, 0)
        x0 = self._x0
        x0[self._lay.u] = np.clip(x0[self._lay.u], lo.ravel(), hi.ravel())
        np.clip(x0, self._lbx, self._ubx, out=x0)
        try:
            ok, stats = self._attempt()
            good = self._acceptable(ok, stats)
            if not good and int(stats.get("iter_count", 0)) == 0:
                # A warm start the QP cannot leave (it stops after 0 iterations, infeasible)
                # used to be kept, so every later step failed the same way: a 16×16 team
                # planned nothing from step 140 to the end (153 fallbacks in 300 steps).
                # One cold start from zero controls, kept only if it does better. (Only
                # then: the stuck attempt cost next to nothing, so the step costs at most
                # one budget of iterations.)
                warm = [a.copy() for a in (self._x0, self._lam_x0, self._lam_g0)]
                self._x0[:] = np.clip(0.0, self._lbx, self._ubx)
                self._x0[self._lay.u] = np.clip(self._x0[self._lay.u], lo.ravel(), hi.ravel())
                self._lam_x0[:] = 0.0
                self._lam_g0[:] = 0.0
                try:
                    ok, stats = self._attempt()
                    good = self._acceptable(ok, stats)
                except RuntimeError:
                    good = False
                if not good:
                    self._x0[:], self._lam_x0[:], self._lam_g0[:] = warm
        except RuntimeError as exc:  # CasADi raises on evaluation errors
            log.debug("planner solve raised: %s", exc)
            return self._fallback(inp, lo, hi, t0, 0)
        iters = int(stats.get("iter_count", 0))
        x = self._x
        if not good:
            return self._fallback(inp, lo, hi, t0, iters)
        self._x0[:] = x[self._shift_x]
        self._lam_x0[:] = self._lam_x[self._shift_x]
        self._lam_g0[:] = self._lam_g[self._shift_g]
        lay, sh = self._lay, self.shape
        u = np.clip(x[lay.u].reshape(sh.robots, 2), lo, hi)
        self._last_u = u.copy()
        return PlanResult(
            u=u,
            **self._slot_slacks(x),
            ok=ok, fallback=False, iterations=iters,
            solve_ms=1e3 * (time.perf_counter() - t0), objective=float(self._f[0]))

    def _slot_slacks(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """sensing_slack (M, S) and comm_slack (M, C): the slack each live slot's margin got
        (a horizon's robot has one per kind, `Layout.sensing_slacks`), 0 where it is off."""
        sh = self.shape
        per_row = np.where(self._live, x[self._row_slack], 0.0)
        n_s = sh.robots * sh.sensing_slots
        return {"sensing_slack": per_row[:n_s].reshape(sh.robots, sh.sensing_slots),
                "comm_slack": per_row[n_s:].reshape(sh.robots, sh.comm_slots)}

    def _acceptable(self, ok: bool, stats: dict) -> bool:
        """Converged, or an SQP iterate cut off by the iteration limit that keeps every
        (slackened) margin: it has still descended from the warm start and is a better
        command than the fallback (reported as not ok, but not as a fallback)."""
        if ok:
            return True
        finite = bool(np.all(np.isfinite(self._x)) and np.isfinite(self._f[0]))
        status = stats.get("return_status")
        if self.shape.horizon == 1:
            return finite and status == _ITER_LIMIT and self._feasible()
        return finite and status in (_ITER_LIMIT, _STALLED) and self._repaired()

    def _repaired(self) -> bool:
        """A horizon iterate's margin misses up to HORIZON_MISS_TOL carried by its slacks
        (each raised by the largest miss of the rows it softens, over every stage), and
        whether it is then feasible, its later stages' box rows to that tolerance."""
        lay, sh, g = self._lay, self.shape, self._g
        zone_rows = np.arange(lay.g_at(sh.horizon)).reshape(sh.horizon, lay.g_at(1))
        miss = np.maximum(self._lbg[zone_rows] - g[zone_rows], 0.0).max(axis=0)
        if miss.max(initial=0.0) > HORIZON_MISS_TOL:
            return False
        raised = np.zeros(lay.n_x)
        np.maximum.at(raised, self._row_slack, miss)
        self._x += raised
        g[zone_rows] += raised[self._row_slack]
        return self._feasible(later=HORIZON_MISS_TOL)

    def _attempt(self) -> tuple[bool, dict]:
        """One solve from the current warm start (raises RuntimeError as CasADi does)."""
        self._run()
        ok, stats = self._outcome()
        if ok and not self._multipliers_consistent():
            # The last step's multipliers let sqpmethod accept a stale vertex at once:
            # its termination test checks stationarity and feasibility, not the signs
            # of the multipliers (seen on `sensing` seeds 5 and 7: both robots parked
            # in the box corners for 200 steps, "converged" after one iteration).
            # Solve again from that point without the offending multipliers; keep the
            # first answer if that one does not converge.
            first = [a.copy() for a in self._outputs()]
            bad_x, bad_g = self._inconsistent()
            self._x0[:] = self._x
            self._lam_x0[:] = np.where(bad_x, 0.0, self._lam_x)
            self._lam_g0[:] = np.where(bad_g, 0.0, self._lam_g)
            self._run()
            ok, stats2 = self._outcome()
            if ok:
                stats = stats2
            else:
                for a, saved in zip(self._outputs(), first):
                    a[:] = saved
                ok = True
        return ok, stats

    def _outputs(self) -> tuple[np.ndarray, ...]:
        return (self._x, self._f, self._g, self._lam_x, self._lam_g)

    def _outcome(self) -> tuple[bool, dict]:
        try:
            stats = self._buf.stats()
        except RuntimeError:  # sqpmethod leaves no status when it aborts internally
            stats = {}
        # sqpmethod may report success=False beside "Solve_Succeeded" when it converges on
        # the first iterate of a warm start; the status string is the reliable one.
        finite = bool(np.all(np.isfinite(self._x)) and np.isfinite(self._f[0]))
        ok = finite and (bool(stats.get("success", False))
                         or stats.get("return_status") in _CONVERGED)
        return ok, stats

    def _inconsistent(self, tol: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
        """Where the KKT signs fail (CasADi: λ > 0 at an active upper bound, < 0 at an
        active lower one) or a multiplier sits on a bound or constraint that is not active."""
        x, lam_x, g, lam_g = self._x, self._lam_x, self._g, self._lam_g
        scale = tol * (1.0 + np.max(np.abs(lam_x), initial=0.0)
                       + np.max(np.abs(lam_g), initial=0.0))
        gap = 1e-7
        bad_x = (((lam_x > scale) & (x < self._ubx - gap))
                 | ((lam_x < -scale) & (x > self._lbx + gap)))
        bad_g = (((lam_g > scale) & (g < self._ubg - gap))
                 | ((lam_g < -scale) & (g > self._lbg + gap)))
        return bad_x, bad_g

    def _multipliers_consistent(self) -> bool:
        bad_x, bad_g = self._inconsistent()
        return not (bad_x.any() or bad_g.any())

    def _feasible(self, later: float = FEAS_TOL) -> bool:
        """Every bound and row kept to FEAS_TOL; a horizon plan's later stages' box rows to
        `later`."""
        box = self._lay.box.start
        g, lbg, ubg = self._g, self._lbg, self._ubg
        return bool(np.all(g[:box] >= lbg[:box] - FEAS_TOL)
                    and np.all(g[:box] <= ubg[:box] + FEAS_TOL)
                    and np.all(g[box:] >= lbg[box:] - later)
                    and np.all(g[box:] <= ubg[box:] + later)
                    and np.all(self._x >= self._lbx - FEAS_TOL)
                    and np.all(self._x <= self._ubx + FEAS_TOL))

    def _fallback(self, inp: PlanInput, lo, hi, t0: float, iters: int) -> PlanResult:
        """Last command, clipped; a robot inside a known zone steps away from its centre.
        A horizon plan's "last command" is the last plan's command for this step, and the
        plan moves on a stage (receding-horizon MPC keeps flying its last plan)."""
        sh = self.shape
        # The warm start holds the last converged solution only, so it is kept: dropping
        # it made one hard step (a robot in the ~1 cm bearing well at a target) cascade
        # into cold starts that failed again.
        last = self._last_u
        if sh.horizon > 1:
            last = self._x0[self._lay.u].reshape(sh.robots, 2).copy()
            self._x0[:] = self._x0[self._shift_x]
            self._lam_x0[:] = self._lam_x0[self._shift_x]
            self._lam_g0[:] = self._lam_g0[self._shift_g]
        u = fallback_command(inp, last, lo, hi, self.dt)
        self._last_u = u.copy()
        return PlanResult(
            u=u, sensing_slack=np.zeros((sh.robots, sh.sensing_slots)),
            comm_slack=np.zeros((sh.robots, sh.comm_slots)), ok=False, fallback=True,
            iterations=iters, solve_ms=1e3 * (time.perf_counter() - t0),
            objective=math.nan)


def fallback_command(inp: PlanInput, last_u: np.ndarray, lo, hi, dt: float) -> np.ndarray:
    """Per robot: the last command, or full speed away from the centre of a known zone it
    is inside, or a stop where the last command would carry it into a known comm zone;
    clipped to the current box. Input too broken to read gives zero.

    The stop: a 32 × 32 coordinator (wall clock) whose solves kept failing held the command
    that had taken it into a comm zone, so it re-entered the zone every step after it
    escaped: jammed every other step for 130 steps, its team without a plan each time.
    Comm zones only: stopping at sensing zones too (which cost a robot its own readings,
    not its team's radio) kept robots parked at margins while the solves failed, and the
    16 × 16 and 32 × 32 memory runs (seed 0) tracked 2.6× and 3.6× worse."""
    m = last_u.shape[0]
    try:
        pos = np.nan_to_num(np.asarray(inp.positions, float).reshape(m, 2))
        u_max = np.nan_to_num(np.asarray(inp.u_max, float).reshape(m))
        if lo is None or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            lo, hi = control_bounds(pos, u_max, inp.bounds, dt,
                                    np.asarray(inp.active, bool).reshape(m))
            lo, hi = np.nan_to_num(lo), np.nan_to_num(hi)
            hi = np.maximum(hi, lo)
    except (ValueError, TypeError, IndexError):
        return np.zeros((m, 2))
    u = np.array(last_u, float)
    for i in range(m):
        away = _escape_direction(pos[i], inp)
        if away is not None:
            u[i] = away * u_max[i]
        elif _escape_direction(pos[i] + dt * u[i], inp, sensing=False) is not None:
            u[i] = 0.0
    return np.clip(u, lo, hi)


def _escape_direction(x: np.ndarray, inp: PlanInput,
                      sensing: bool = True) -> np.ndarray | None:
    """Unit vector away from the centre of the known zone whose margin x violates most
    (`sensing` False: comm zones only)."""
    worst, centre = 0.0, None
    kinds = [(inp.sensing_zones, inp.eps_sensing)] if sensing else []
    for zones, eps in kinds + [(inp.comm_zones, inp.eps_comm)]:
        try:
            kappa = margin_coefficient(eps)
        except ValueError:
            continue
        for z in zones:
            offset = z.clearance if isinstance(z, SensingZone) else 0.0
            r = chance_residual(z.mean[0] - x[0], z.mean[1] - x[1], z.cov, offset, kappa)
            if np.isfinite(r) and r < worst:
                worst, centre = r, np.asarray(z.mean, float)
    if centre is None:
        return None
    d = x - centre
    n = float(np.hypot(d[0], d[1]))
    return d / n if n > 1e-9 else np.array([1.0, 0.0])


@functools.lru_cache(maxsize=64)
def _kappa(eps: float) -> float:
    return margin_coefficient(float(eps))


def _prior_information(covs, n: int) -> np.ndarray:
    """Unique entries (y11, y12, y22) of inv(P⁻_j), closed form, flattened."""
    c = np.asarray(covs, float).reshape(n, 2, 2)
    a, b, d = c[:, 0, 0], 0.5 * (c[:, 0, 1] + c[:, 1, 0]), c[:, 1, 1]
    det = a * d - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.stack([d / det, -b / det, a / det], axis=1)
    return out.ravel()


def _pack_zones(view: np.ndarray, zones, slots: int, offset_attr: str) -> int:
    """Writes known zones into the slot block; returns how many slots are live."""
    if len(zones) > slots:
        raise ValueError(f"{len(zones)} zones for {slots} slots")
    block = view.reshape(slots, ZONE_PARAMS) if slots else view
    for k in range(slots):
        if k < len(zones):
            z = zones[k]
            block[k] = (z.mean[0], z.mean[1], z.cov[0], z.cov[1], getattr(z, offset_attr))
        else:
            block[k] = _PARKED_ZONE
    return len(zones)


def posterior_traces(planner: Planner, inp: PlanInput, u: np.ndarray) -> np.ndarray:
    """trace(P⁺_j) per target after applying u, from the planner's own CasADi function."""
    planner._pack(inp)
    x = np.zeros(planner._lay.n_x)
    x[planner._lay.u] = np.asarray(u, float).ravel()
    return np.asarray(planner._b.traces(x, planner._p)).ravel()


_BUNDLES: dict[tuple, SolverBundle] = {}
# Solvers built in this process (tests check that a planner never rebuilds).
BUILD_COUNT = 0


_MEMORIES: list = []  # see Planner._new_memory


def shared_bundle(shape: PlanShape, dt: float, sensor: SensorModel, **options) -> SolverBundle:
    """The built solver of a shape, once per process. Every Planner of that shape shares it
    and keeps its own buffers and warm start."""
    global BUILD_COUNT
    source = solver_source()
    key = (source, shape, float(dt), sensor, tuple(sorted(options.items())))
    bundle = _BUNDLES.get(key)
    if bundle is None:
        BUILD_COUNT += 1
        bundle = _BUNDLES[key] = source(shape, dt, sensor, **options)
    return bundle


def iteration_budget(shape: PlanShape, dt: float) -> int:
    # a horizon's iteration costs about `horizon` one-step ones (its QP more)
    pairs = max(1, shape.robots * shape.targets * shape.horizon)
    return int(max(2, min(MAX_ITER, (BUDGET_PAIR_ITERS * dt / 0.1) // pairs)))


def planner_for(shape: PlanShape, dt: float, sensor: SensorModel,
                max_iter: int | None = None) -> Planner:
    """A planner of its own for one user (its own warm start), on the shared solver.

    Each robot owns its planners, in one process or many, so a warm start never carries
    over from another robot's problem and every transport solves the same sequence.
    `max_iter`: SQP iterations per solve (default: `iteration_budget`).
    """
    return Planner(shape, dt, sensor,
                   max_iter=iteration_budget(shape, dt) if max_iter is None else max_iter)


# keep the closed form importable from here for callers that score plans
trace_from_information = info_trace
