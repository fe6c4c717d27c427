"""The receding-horizon problem: the planner looking N control steps ahead (horizon > 1).

Stage k = 0 … N−1 moves every robot by dt·u_k, so the positions after stage k are
X_k = x_t + dt·Σ_{l≤k} u_l, where u_k is the command of the move stage k flies: stages 0
and 1 have their own, later ones share one per three stages (`planner_model.move_blocks`),
which keeps the dense QP small enough for 16 robots. Every stage has the one-step
problem's chance constraints, softened by the same slack (one per robot and kind of zone,
`Layout`), and its own trace term: target j's information after stage k is
Y_jk = Ȳ_jk + Σ_i m_ij J_ij(X_k,i), where Ȳ_j0 is the prior's (a parameter, as in the
one-step problem) and Ȳ_j,k+1 = inv(inv(Y_jk) + Q·I) is the estimator's predict written
in information form. The target means stay where they are (the filter has no motion model,
`tracking.ekf.predict`); who senses which target is as now. The objective sums every
stage's trace, control effort (a move's once for each stage it holds) and slack; the
command applied is u_0, and the rest of the solution, shifted one stage, is the next step's
warm start (`Layout.shifted`).

Positions after stages 1 … N−1 are kept in the box by linear constraints (stage 0 by the
bounds on u_0, as in the one-step problem). A robot whose way to its target is blocked by
margins of zones it knows also has its last stage drawn toward a point on the way round
them (`tracking.detour`, the parameter block `Layout.detour`: point and weight per robot,
weight 0 where the way is straight): every plan starts from the last one, so without it no
horizon switches a robot from one side of a zone to the other.

The Hessian follows the one-step problem's structure (`planner_model._structured_hessian`),
with a target's stage chain in place of its single trace: per target, the chain
Φ_j(s_j0 … s_j,N−1) of the stages' measurement information s_jk = Σ_i m_ij J_ij is a
function of 3N numbers, so ∇²Φ_j is 3N × 3N, and the Hessian in the positions X is
Σ_j B_jᵀ ∇²Φ_j B_j (B_j = ∂s_j/∂X, one 3 × 2 block per robot and stage) plus each
robot's and stage's own 2 × 2 curvature; in the moves u it is Tᵀ (…) T with
T = ∂X/∂u = dt·((lower triangle of ones)·E ⊗ I), E the stages × moves incidence.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from tracking.planner_model import (Layout, PlanShape, Problem, _c_star, _information,
                                    _residuals, _unpack, add_zone_curvature, info_trace,
                                    local_derivatives, mx_hessian)
from tracking.sensor import SensorModel


def predicted_information(a, b, c, q):
    """Entries of inv(inv(Y) + q·I) for Y = [[a, b], [b, c]], closed form: with
    det = ac − b², it is [[a + q·det, b], [b, c + q·det]] / (1 + q(a + c) + q²·det)."""
    det = a * c - b * b
    den = 1 + q * (a + c) + q * q * det
    return (a + q * det) / den, b / den, (c + q * det) / den


def _chain(horizon: int) -> ca.Function:
    """One target's Σ_k trace(inv(Y_k)) as a function of its stages' measurement
    information s (3N), its prior information y0 (3) and Q: value, gradient, Hessian."""
    s = ca.SX.sym("s", 3 * horizon)
    y0 = ca.SX.sym("y0", 3)
    q = ca.SX.sym("q")
    total = 0
    prior = (y0[0], y0[1], y0[2])
    for k in range(horizon):
        y = tuple(prior[e] + s[3 * k + e] for e in range(3))
        total = total + info_trace(*y)
        prior = predicted_information(*y, q)
    hess, grad = ca.hessian(total, s)
    return ca.Function("chain", [s, y0, q], [total, grad, hess])


def _stage_positions(layout: Layout, x: ca.SX, pos: ca.SX, dt: float) -> list[ca.SX]:
    """X_k (2, M) for every stage."""
    out, at = [], pos
    for k in range(layout.shape.horizon):
        at = at + dt * ca.reshape(x[layout.u_at(k)], 2, layout.shape.robots)
        out.append(at)
    return out


def build_horizon_problem(shape: PlanShape, dt: float, sensor: SensorModel) -> Problem:
    layout = Layout(shape)
    h, m, n = shape.horizon, shape.robots, shape.targets
    x = ca.SX.sym("x", layout.n_x)
    p = ca.SX.sym("p", layout.n_p)
    par = _unpack(layout, p, dt)
    q = p[layout.q][0]
    sc = par["scalars"]
    w_trace, w_control, w_ss, w_cs = sc[2], sc[3], sc[4], sc[5]
    xs = _stage_positions(layout, x, par["pos"], dt)
    # per stage, the measurement information alone (3, N): _information with no prior
    no_prior = dict(par, prior=ca.SX.zeros(3, n))
    meas = [_information(xk, no_prior, sensor) for xk in xs]
    chain = _chain(h)
    chains = [chain(ca.vertcat(*[meas[k][:, j] for k in range(h)]), par["prior"][:, j], q)
              for j in range(n)]

    # a move's effort counts once per stage it holds for, as the stages' commands would
    effort = sum((held * ca.sumsqr(x[layout.move_at(b)])
                  for b, held in enumerate(layout.blocks)), ca.SX(0))
    trace_sum = sum((c[0] for c in chains), ca.SX(0))
    detour = ca.reshape(p[layout.detour], 3, m)  # columns: corner x, y, weight
    pull = sum((detour[2, i] * ca.sumsqr(xs[-1][:, i] - detour[:2, i]) for i in range(m)),
               ca.SX(0))
    f = (w_trace * trace_sum + w_control * effort + pull
         + w_ss * ca.sum1(x[layout.nu]) + w_cs * ca.sum1(x[layout.xi]))

    # each row softened by its robot's slack of the kind (`Layout.sensing_slacks`)
    nu, xi = x[layout.nu], x[layout.xi]
    nu_rows = ca.vertcat(*[nu[int(r)] for r in layout.slack_of_rows("sensing")])
    xi_rows = ca.vertcat(*[xi[int(r)] for r in layout.slack_of_rows("comm")])
    g = []
    for k, xk in enumerate(xs):
        c_star = _c_star(xk, par["active"])
        g += [ca.vertcat(*_residuals(xk, par, c_star, "clearance"))
              + nu_rows if shape.sensing_slots else ca.SX(0, 1),
              ca.vertcat(*_residuals(xk, par, c_star, "ratio"))
              + xi_rows if shape.comm_slots else ca.SX(0, 1)]
    g += [ca.reshape(xk, 2 * m, 1) for xk in xs[1:]]

    first = meas[0] + par["prior"]
    traces = ca.vertcat(*[info_trace(first[0, j], first[1, j], first[2, j])
                          for j in range(n)]) if n else ca.SX(0, 1)
    hess = _structured_hessian(layout, x, p, par, xs, meas, chains, sensor, dt)
    return Problem(layout, x, p, f, ca.vertcat(*g), hess,
                   ca.Function("traces", [x, p], [traces]))


def _structured_hessian(layout, x, p, par, xs, meas, chains, sensor, dt) -> ca.Function:
    """The Lagrangian's Hessian from the problem's structure (module docstring); as in the
    one-step problem, only the c* coupling between robots' comm margins is left out."""
    sh = layout.shape
    h, m, n = sh.horizon, sh.robots, sh.targets
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", layout.n_g)
    sc = par["scalars"]
    w_trace, w_control = sc[2], sc[3]
    wf = w_trace * lam_f
    jpair, hr = local_derivatives(sensor)

    # own-position curvature of every robot at every stage, stage-major as the u blocks
    blocks = [[ca.SX.zeros(2, 2) for _ in range(m)] for _ in range(h)]
    b_rows, d_blocks = [], []
    for j in range(n):
        _, grad, hess = chains[j]
        rows = []
        for k in range(h):
            cols = []
            for i in range(m):
                mij = par["mask"][j, i]
                jac, curv = jpair(xs[k][:, i], par["means"][:, j],
                                  wf * mij * grad[3 * k:3 * k + 3])
                cols.append(mij * jac)
                blocks[k][i] = blocks[k][i] + curv
            rows.append(ca.horzcat(*[ca.SX(3, 2 * m)] * k, ca.horzcat(*cols),
                                   *[ca.SX(3, 2 * m)] * (h - 1 - k)))
        b_rows.append(ca.vertcat(*rows))
        d_blocks.append(wf * hess)
    for k in range(h):
        add_zone_curvature(blocks[k], xs[k], par, lam_g, layout.g_at(k), sh, hr)
    detour = ca.reshape(p[layout.detour], 3, m)
    for i in range(m):  # the pull of the last stage toward its detour point
        blocks[h - 1][i] = blocks[h - 1][i] + 2 * lam_f * detour[2, i] * ca.SX.eye(2)
    curv = ca.diagcat(*[blocks[k][i] for k in range(h) for i in range(m)])
    bmat = ca.vertcat(*b_rows) if n else ca.SX(0, 2 * m * h)
    dmat = ca.diagcat(*d_blocks) if n else ca.SX(0, 0)
    ctrl = 2 * w_control * lam_f
    parts = ca.Function("hess_parts", [x, p, lam_f, lam_g], [bmat, dmat, curv, ctrl])
    # in the positions X: BᵀDB + blocks; in the moves u: Tᵀ(…)T with T = ∂X/∂u (stage k's
    # position sums dt × every earlier stage's move), plus the control term
    held = np.zeros((h, layout.moves))
    held[np.arange(h), layout.stage_moves] = 1.0
    t = dt * ca.kron(ca.DM(np.tril(np.ones((h, h))) @ held), ca.DM.eye(2 * m))
    effort = ca.DM(np.repeat(np.asarray(layout.blocks, float), 2 * m))
    return mx_hessian(layout, parts, lambda bm, dm, cm, c: (
        ca.mtimes(t.T, ca.mtimes(ca.mtimes(bm.T, ca.mtimes(dm, bm)) + cm, t))
        + c * ca.diag(effort)))
