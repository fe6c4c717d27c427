"""Symbolic problem of the planner: the layout of every horizon, and the one-step problem
(objective, constraints, Hessian); the N-step problem is `planner_horizon`'s.

Everything that changes step to step is a parameter, so one built problem serves every step
of one shape. The trace term uses the information form so its cost is O(robots × targets):
Y_j = inv(P⁻_j) + Σ_i m_ij J_ij, trace(P⁺_j) = (Y11 + Y22) / det(Y_j).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from tracking.sensor import SensorModel, information_entries
from tracking.zones import chance_residual

# Smooth max over teammates' distances: c*_i = (Σ_m a_m (|x_i − x_m|² + eps)^(p/2))^(1/p).
# A p-norm is ≥ the true max (by at most a factor n^(1/p)), so the comm margin errs on the
# safe side; p = 8 keeps the curvature mild enough for the Newton steps.
CSTAR_P = 8
CSTAR_EPS2 = 1e-4
# Keeps (0)^(1/p) differentiable when a robot is alone (the sum is then identically 0).
CSTAR_FLOOR = 1e-30


@dataclass(frozen=True)
class PlanShape:
    robots: int
    targets: int
    sensing_slots: int
    comm_slots: int
    # Control steps the plan looks ahead (1: the paper's planner; see planner_horizon).
    horizon: int = 1


# Zone slot parameters: mean (2), cov diagonal (2), clearance r_l or ratio δ_k (1).
ZONE_PARAMS = 5
# Scalars: κ_s, κ_c, w_trace, w_control, w_sslack, w_cslack, use_c_star.
N_SCALARS = 7


@dataclass(frozen=True)
class Layout:
    """Offsets of each block in the flat parameter vector and the decision vector."""

    shape: PlanShape

    # parameter vector ------------------------------------------------------------------
    @property
    def pos(self) -> slice:  # robot positions x_t, (M, 2) row-major
        return slice(0, 2 * self.shape.robots)

    @property
    def active(self) -> slice:  # 1 for robots counted in c*
        s = self.pos.stop
        return slice(s, s + self.shape.robots)

    @property
    def mask(self) -> slice:  # m_ij, (M, N) row-major
        s = self.active.stop
        return slice(s, s + self.shape.robots * self.shape.targets)

    @property
    def means(self) -> slice:  # p̂_j, (N, 2)
        s = self.mask.stop
        return slice(s, s + 2 * self.shape.targets)

    @property
    def prior_info(self) -> slice:  # unique entries of inv(P⁻_j), (N, 3)
        s = self.means.stop
        return slice(s, s + 3 * self.shape.targets)

    @property
    def sensing(self) -> slice:  # (S, 5)
        s = self.prior_info.stop
        return slice(s, s + ZONE_PARAMS * self.shape.sensing_slots)

    @property
    def comm(self) -> slice:  # (C, 5)
        s = self.sensing.stop
        return slice(s, s + ZONE_PARAMS * self.shape.comm_slots)

    @property
    def scalars(self) -> slice:
        s = self.comm.stop
        return slice(s, s + N_SCALARS)

    @property
    def q(self) -> slice:  # the estimator's process noise Q, which only a horizon needs
        s = self.scalars.stop
        return slice(s, s + (1 if self.shape.horizon > 1 else 0))

    @property
    def detour(self) -> slice:  # per robot: the detour's first corner (2) and its weight
        s = self.q.stop
        return slice(s, s + (3 * self.shape.robots if self.shape.horizon > 1 else 0))

    @property
    def n_p(self) -> int:
        return self.detour.stop

    # decision vector: every control move's u (move-major, so stage 0's is where the
    # one-step problem has it; `move_blocks`), then the slack of every robot's sensing
    # and comm margins. The one-step problem has one per robot and zone (the paper's).
    # A horizon's slack serves its margins at every stage, because a slack per stage
    # made the QP of an 8 × 8 plan of horizon 5 twice as large (240 variables against
    # 112) and its solves too slow for a step; and one slack serves all of a robot's
    # zones of a kind (its penalty is on the worst margin, not the sum), because
    # qpOASES's dense QP costs about the cube of its variables: a 16 × 16, N = 5 QP
    # took 41 ms with a slack per robot and zone (240 variables) against 18 ms with one
    # per robot and kind (192).
    @property
    def sensing_slacks(self) -> int:  # per robot
        sh = self.shape
        return min(sh.sensing_slots, 1) if sh.horizon > 1 else sh.sensing_slots

    @property
    def comm_slacks(self) -> int:  # per robot
        sh = self.shape
        return min(sh.comm_slots, 1) if sh.horizon > 1 else sh.comm_slots

    @property
    def blocks(self) -> tuple[int, ...]:  # stages each control move holds for
        return move_blocks(self.shape.horizon)

    @property
    def moves(self) -> int:
        return len(self.blocks)

    @property
    def stage_moves(self) -> tuple[int, ...]:  # per stage, the control move it flies
        return tuple(b for b, held in enumerate(self.blocks) for _ in range(held))

    def move_of(self, k: int) -> int:
        return self.stage_moves[k]

    def move_at(self, b: int) -> slice:  # (M, 2) of move b
        m2 = 2 * self.shape.robots
        return slice(b * m2, (b + 1) * m2)

    def u_at(self, k: int) -> slice:  # (M, 2) of stage k: its move's
        return self.move_at(self.move_of(k))

    @property
    def u(self) -> slice:  # the command applied now, (M, 2)
        return self.u_at(0)

    @property
    def nu(self) -> slice:  # sensing slack, (M, sensing_slacks)
        s = self.move_at(self.moves).start
        return slice(s, s + self.shape.robots * self.sensing_slacks)

    @property
    def xi(self) -> slice:  # comm slack, (M, comm_slacks)
        s = self.nu.stop
        return slice(s, s + self.shape.robots * self.comm_slacks)

    def slack_of_rows(self, kind: str) -> np.ndarray:
        """Per row of one stage's sensing ('sensing') or comm rows, (M·slots,): the index,
        within its slack block, of the slack the row is softened by."""
        sh = self.shape
        slots = sh.sensing_slots if kind == "sensing" else sh.comm_slots
        per = self.sensing_slacks if kind == "sensing" else self.comm_slacks
        robot, slot = np.divmod(np.arange(sh.robots * slots), max(slots, 1))
        return robot * per + (slot if per == slots else 0)

    @property
    def n_x(self) -> int:
        return self.xi.stop

    # constraint vector: per stage, sensing (M, S) then comm (M, C), each residual + slack
    # ≥ 0; then the positions of stages 1.. (M, 2 each), kept in the box ------------------
    def g_at(self, k: int) -> int:  # offset of stage k's sensing rows
        return k * self.shape.robots * (self.shape.sensing_slots + self.shape.comm_slots)

    @property
    def box(self) -> slice:
        s = self.g_at(self.shape.horizon)
        return slice(s, s + 2 * self.shape.robots * (self.shape.horizon - 1))

    @property
    def n_g(self) -> int:
        return self.box.stop

    def shifted(self) -> tuple[np.ndarray, np.ndarray]:
        """Index maps (x, g) that turn a solution into the next step's warm start: every
        stage moves one earlier and the last one is repeated (identity at horizon 1); a
        move takes the control its first stage will fly, the one of the stage after it."""
        h, m2 = self.shape.horizon, 2 * self.shape.robots
        ax, ag = np.arange(self.n_x), np.arange(self.n_g)
        xi, gi = ax.copy(), ag.copy()
        rows = self.g_at(1)  # constraint rows of one stage
        for b in range(self.moves):
            first = self.stage_moves.index(b)
            xi[self.move_at(b)] = ax[self.u_at(min(first + 1, h - 1))]
        for k in range(h):
            src = min(k + 1, h - 1)
            gi[self.g_at(k):self.g_at(k) + rows] = ag[self.g_at(src):self.g_at(src) + rows]
        b = self.box.start
        for k in range(h - 1):  # box block k holds the positions after stage k + 1
            src = min(k + 1, h - 2)
            gi[b + k * m2:b + (k + 1) * m2] = ag[b + src * m2:b + (src + 1) * m2]
        return xi, gi


# Control moves of a horizon plan (move blocking): stages 0 and 1 have their own command
# (the one flown now, and the one a failed solve flies next step); later stages share one
# per MOVE_HOLD stages. qpOASES's dense QP costs about the cube of its variables, 2 × robots
# a move: a 16 × 16 plan of N = 5 has 3 moves (128 variables with the slacks, against 192
# with a command per stage), and its plan-bench p95 fell from 110–124 to 62–73 ms (three
# alternating rounds) while the shipped scenarios tracked the same within noise
# (docs/results.md, "Horizon planner"). A hold of 2 (4 moves at N = 5) measured no faster
# than none at 8 × 8.
MOVE_HOLD = 3


def move_blocks(horizon: int) -> tuple[int, ...]:
    """Stages each control move holds for, in order (sum: horizon)."""
    head = min(horizon, 2)
    rest = horizon - head
    return (1,) * head + (MOVE_HOLD,) * (rest // MOVE_HOLD) + ((rest % MOVE_HOLD,)
                                                               if rest % MOVE_HOLD else ())


def info_trace(y11, y12, y22):
    """trace(inv(Y)) of Y = [[y11, y12], [y12, y22]] without forming the inverse."""
    return (y11 + y22) / (y11 * y22 - y12 * y12)


@dataclass
class Problem:
    """The symbolic NLP plus the functions the planner and the tests evaluate."""

    layout: Layout
    x: ca.SX
    p: ca.SX
    f: ca.SX
    g: ca.SX
    hess_lag: ca.Function  # (x, p, lam_f, lam_g) → Lagrangian Hessian (full, symmetric)
    traces: ca.Function  # (x, p) → trace(P⁺_j) per target at x_{t+1}


def _unpack(layout: Layout, p: ca.SX, dt: float):
    sh = layout.shape
    return dict(
        pos=ca.reshape(p[layout.pos], 2, sh.robots),  # columns are robots
        active=p[layout.active],
        mask=ca.reshape(p[layout.mask], sh.targets, sh.robots),  # [j, i]
        means=ca.reshape(p[layout.means], 2, sh.targets),
        prior=ca.reshape(p[layout.prior_info], 3, sh.targets),
        sensing=ca.reshape(p[layout.sensing], ZONE_PARAMS, sh.sensing_slots),
        comm=ca.reshape(p[layout.comm], ZONE_PARAMS, sh.comm_slots),
        scalars=p[layout.scalars],
    )


def _next_positions(layout: Layout, x: ca.SX, pos: ca.SX, dt: float) -> ca.SX:
    return pos + dt * ca.reshape(x[layout.u], 2, layout.shape.robots)


def _information(xn, par, sensor: SensorModel):
    """Per-target Y_j entries (3, N) at next positions xn (2, M)."""
    sh_m, sh_n = xn.shape[1], par["means"].shape[1]
    rows = []
    for j in range(sh_n):
        y = [par["prior"][0, j], par["prior"][1, j], par["prior"][2, j]]
        for i in range(sh_m):
            dx = xn[0, i] - par["means"][0, j]
            dy = xn[1, i] - par["means"][1, j]
            a, b, c = information_entries(dx, dy, sensor, xp=ca)
            m = par["mask"][j, i]
            y = [y[0] + m * a, y[1] + m * b, y[2] + m * c]
        rows.append(ca.vertcat(*y))
    return ca.horzcat(*rows)


def _c_star(xn, active):
    """Smooth farthest-teammate distance per robot (M,), counting only active teammates."""
    m = xn.shape[1]
    out = []
    for i in range(m):
        s = 0
        for k in range(m):
            if k == i:
                continue
            d2 = (xn[0, i] - xn[0, k]) ** 2 + (xn[1, i] - xn[1, k]) ** 2 + CSTAR_EPS2
            d4 = d2 * d2
            s = s + active[k] * d4 * d4
        out.append((s + CSTAR_FLOOR) ** (1.0 / CSTAR_P) if m > 1 else ca.SX(0))
    return out


def _residuals(xn, par, c_star, offset_of_zone: str):
    """Chance residuals (M, K) for the sensing ('clearance') or comm ('ratio') slots."""
    zones = par["sensing"] if offset_of_zone == "clearance" else par["comm"]
    kappa = par["scalars"][0] if offset_of_zone == "clearance" else par["scalars"][1]
    use_c = par["scalars"][6]
    res = []
    for i in range(xn.shape[1]):
        for k in range(zones.shape[1]):
            z = zones[:, k]
            ax = z[0] - xn[0, i]
            ay = z[1] - xn[1, i]
            if offset_of_zone == "clearance":
                offset = z[4]
            else:
                offset = z[4] * c_star[i] * use_c
            res.append(chance_residual(ax, ay, (z[2], z[3]), offset, kappa, xp=ca))
    return res


def build_problem(shape: PlanShape, dt: float, sensor: SensorModel) -> Problem:
    if shape.horizon > 1:
        from tracking.planner_horizon import build_horizon_problem

        return build_horizon_problem(shape, dt, sensor)
    layout = Layout(shape)
    x = ca.SX.sym("x", layout.n_x)
    p = ca.SX.sym("p", layout.n_p)
    par = _unpack(layout, p, dt)
    xn = _next_positions(layout, x, par["pos"], dt)
    sc = par["scalars"]
    w_trace, w_control, w_ss, w_cs = sc[2], sc[3], sc[4], sc[5]

    info = _information(xn, par, sensor)
    traces = ca.vertcat(*[info_trace(info[0, j], info[1, j], info[2, j])
                          for j in range(shape.targets)]) if shape.targets else ca.SX(0, 1)
    u = x[layout.u]
    f = (w_trace * ca.sum1(traces) + w_control * ca.sumsqr(u)
         + w_ss * ca.sum1(x[layout.nu]) + w_cs * ca.sum1(x[layout.xi]))

    c_star = _c_star(xn, par["active"])
    g_s = _residuals(xn, par, c_star, "clearance")
    g_c = _residuals(xn, par, c_star, "ratio")
    g = ca.vertcat(*g_s, *g_c) + ca.vertcat(x[layout.nu], x[layout.xi])

    hess = _structured_hessian(layout, x, p, par, xn, info, sensor, dt)
    return Problem(layout, x, p, f, g, hess, ca.Function("traces", [x, p], [traces]))


def _structured_hessian(layout, x, p, par, xn, info, sensor, dt) -> ca.Function:
    """Hessian of the Lagrangian assembled from the problem's structure.

    With g_j = trace(inv(Y_j)) and Y_j linear in per-robot terms J_ij(x_i), the Hessian is
    Σ_j A_jᵀ ∇²g_j A_j (A_j = ∂Y_j/∂u; ∇²g_j is PD, so this part is a Gram matrix BᵀB)
    plus block-diagonal 2×2 curvature per robot (of each J_ij and each zone residual in its
    own robot's position). Only the c* coupling between robots' comm margins is left out.
    This is far cheaper than CasADi's AD Hessian of the expanded objective. It is not PSD
    near a target (the bearing information is ~1/d²): the solver clips eigenvalues. An
    earlier variant clipped each robot's block to PSD before adding BᵀB; that discards the
    cancellation between the two parts (in 1-D near a target: 8/c − 6/c) and made SQP
    crawl at a linear rate for tens of iterations.
    """
    sh = layout.shape
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", layout.n_g)
    sc = par["scalars"]
    w_trace, w_control = sc[2], sc[3]

    # per-target first and second derivatives of trace(inv(Y)) in (y11, y12, y22)
    ysym = ca.SX.sym("y", 3)
    gy = info_trace(ysym[0], ysym[1], ysym[2])
    hy, gyv = ca.hessian(gy, ysym)
    ty = ca.Function("ty", [ysym], [gyv, ca.chol(hy).T])  # L with ∇²g = L Lᵀ

    jpair, hr = local_derivatives(sensor)
    blocks = [ca.SX.zeros(2, 2) for _ in range(sh.robots)]
    rows_b = []
    for j in range(sh.targets):
        gj, lj = ty(info[:, j])
        bj = []
        for i in range(sh.robots):
            m = par["mask"][j, i]
            jac, curv = jpair(xn[:, i], par["means"][:, j], w_trace * lam_f * m * gj)
            bj.append(ca.mtimes(lj.T, m * jac))  # 3×2
            blocks[i] = blocks[i] + curv
        rows_b.append(ca.horzcat(*bj))
    add_zone_curvature(blocks, xn, par, lam_g, 0, sh, hr)

    ctrl = 2 * w_control * lam_f / (dt * dt)
    diag = [dt * dt * (blk + ctrl * ca.SX.eye(2)) for blk in blocks]
    scale = dt * ca.sqrt(ca.fmax(w_trace * lam_f, 0))
    bmat = scale * ca.vertcat(*rows_b) if sh.targets else ca.SX(0, 2 * sh.robots)
    parts = ca.Function("hess_parts", [x, p, lam_f, lam_g], [bmat, ca.diagcat(*diag)])
    return mx_hessian(layout, parts, lambda bm, dm: ca.mtimes(bm.T, bm) + dm)


def local_derivatives(sensor: SensorModel) -> tuple[ca.Function, ca.Function]:
    """The per-robot pieces of a structured Hessian, as functions of a robot's position d:
    jpair(d, target, w) → (∂J/∂d (3 × 2), ∇²(w·J) (2 × 2)) of one robot–target pair's
    information entries J, and hr(d, zone, κ) → ∇² of a zone's chance residual (its offset
    held constant: the c* coupling between robots is left out)."""
    d = ca.SX.sym("d", 2)
    tgt = ca.SX.sym("tgt", 2)
    wy = ca.SX.sym("wy", 3)
    jab = ca.vertcat(*information_entries(d[0] - tgt[0], d[1] - tgt[1], sensor, xp=ca))
    jpair = ca.Function("jpair", [d, tgt, wy],
                        [ca.jacobian(jab, d), ca.hessian(ca.dot(wy, jab), d)[0]])
    zs = ca.SX.sym("z", ZONE_PARAMS)
    ks = ca.SX.sym("k")
    r = chance_residual(zs[0] - d[0], zs[1] - d[1], (zs[2], zs[3]), 0, ks, xp=ca)
    return jpair, ca.Function("hr", [d, zs, ks], [ca.hessian(r, d)[0]])


def add_zone_curvature(blocks: list, xn, par, lam_g, base: int, shape: PlanShape,
                       hr: ca.Function) -> None:
    """blocks[i] += every zone residual's curvature in robot i's own position xn[:, i],
    weighted by its multiplier: the sensing rows (M, S) then the comm rows (M, C) of one
    stage, starting at constraint row `base`."""
    m = shape.robots
    for zones, kappa, nslots in ((par["sensing"], par["scalars"][0], shape.sensing_slots),
                                 (par["comm"], par["scalars"][1], shape.comm_slots)):
        for k in range(nslots):
            for i in range(m):
                blocks[i] = blocks[i] + lam_g[base + i * nslots + k] * hr(xn[:, i],
                                                                          zones[:, k], kappa)
        base += m * nslots


def mx_hessian(layout: Layout, parts: ca.Function, assemble) -> ca.Function:
    """The Hessian function the solver takes: `assemble`(*parts' outputs) as MX products
    for the controls' block, zero for the slacks. The Gram products are O(M²N): as MX
    matrix products they run as dense loops in the VM and in generated C, where unrolled
    SX would be ~25 M²N scalar instructions (minutes of gcc at 32 robots)."""
    xm = ca.MX.sym("x", layout.n_x)
    pm = ca.MX.sym("p", layout.n_p)
    lfm = ca.MX.sym("lam_f")
    lgm = ca.MX.sym("lam_g", layout.n_g)
    hu = assemble(*parts(xm, pm, lfm, lgm))
    n_slack = layout.n_x - hu.shape[0]
    h = ca.diagcat(hu, ca.MX(n_slack, n_slack))
    return ca.Function("nlp_hess_l", [xm, pm, lfm, lgm], [h],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
