"""A Hessian function clipped to positive definite by numpy, for the horizon planner.

Apart from `planner_horizon` because nothing here reaches the generated C: the compiled
planner's cache key hashes the modules that do, and an edit here must not recompile them.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class ClippedHessian(ca.Callback):
    """A Hessian function whose first `n_u` rows and columns (the controls) come out with
    their eigenvalues raised to `margin`, and whose zero slack block gets `margin` on its
    diagonal: what CasADi's eigen-clip does, by numpy (see
    `tracking.planner_solver.clipped_hessian`). It runs on CasADi's buffers, with no
    conversion to and from DM: converting cost 2.3 ms of a 3.4 ms call at 8 × 8."""

    def __init__(self, hess: ca.Function, n_u: int, margin: float):
        ca.Callback.__init__(self)
        self._hess, self._n_u, self._margin = hess, n_u, margin
        self._margin_eye = margin * np.eye(n_u)
        n = hess.size1_out(0)
        self._sp = ca.diagcat(ca.Sparsity.dense(n_u, n_u), ca.Sparsity.diag(n - n_u))
        if hess.nnz_out(0) != n_u * n_u:
            raise ValueError("the Hessian's control block must be its only nonzero block")
        self.construct("nlp_hess_l", {})

    def get_n_in(self):
        return self._hess.n_in()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return self._hess.name_in(i)

    def get_name_out(self, i):
        return self._hess.name_out(i)

    def get_sparsity_in(self, i):
        return self._hess.sparsity_in(i)

    def get_sparsity_out(self, i):
        return self._sp

    def has_eval_buffer(self):
        return True

    def eval_buffer(self, arg, res):
        n = self._n_u
        # a buffer of its own per call: planners of one shape share this function
        raw = np.empty(n * n)
        buf, run = self._hess.buffer()
        for i, a in enumerate(arg):
            buf.set_arg(i, a)
        buf.set_res(0, memoryview(raw))
        run()
        h = raw.reshape(n, n)
        out = np.frombuffer(res[0], dtype=np.float64)
        out[n * n:] = self._margin
        try:
            # Every eigenvalue already above the margin: clipping leaves h as it is, and a
            # Cholesky factor says so in 0.4 ms against eigh's 5.6 (160 × 160: 16 × 16 at
            # N = 5; about 40 % of its calls).
            np.linalg.cholesky(h - self._margin_eye)
            out[:n * n] = raw
            return 0
        except np.linalg.LinAlgError:
            pass
        w, v = np.linalg.eigh(h)
        out[:n * n] = ((v * np.maximum(w, self._margin)) @ v.T).ravel()
        return 0
