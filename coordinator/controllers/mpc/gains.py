"""The thesis's gain-tuning cluster MPC (eq. 6.6, ``mode = "gains"``): :class:`GainTuningMPC`.

Each period it chooses the gains ``k_i1, k_i2, k_i3`` of the kinematic controller (eq. 6.5,
:mod:`coordinator.controllers.kinematic`) of every robot within bounds so that the predicted
cluster error ``Ec_n = (E_c, theta_1e, ..., theta_ne)`` is smallest, subject to the
wheel-speed limits.  The command is affine in the gains (``v_i = v_id cos theta_ie + k_i1
x_ie``, ``w_i = w_id + k_i2 v_turn y_ie + k_i3 v_turn sin theta_ie``); the prediction is
linear: ``E_c(t + tau) = c_d(t + tau) - c(t) - tau J_p(r) M(q) u`` (``J_p`` the pose rows of
the cluster Jacobian, ``M`` the unicycle's ``r_dot = M u``) and, for the heading errors, eq.
6.4's ``theta_ie' = w_id - w_i``, with the command held for ``horizon`` steps of ``dt_s``
(the thesis experiment: one step ahead).  So eq. 6.6 with the squared weighted norm
(``weights`` on ``E_c``, ``heading_weight`` on ``theta_ie``, plus ``rate_weight`` on the
change of the command) is a QP in the ``3 n`` gains, solved in gains scaled to [0, 1] with a
tiny pull toward the nominal ``k`` (uniqueness), box bounds ``k_min..k_max`` and the wheel
limits as linear inequalities in the command.  The thesis's "four controller variables" are
not specified further; we tune the ``3 n`` gains and keep ``W`` fixed
(``kinematic_weights``).  When no admissible gains exist (the reference alone already exceeds
the limits) OSQP reports the problem primal infeasible and the step falls back to the
kinematic controller with the nominal gains (saturation, fallback, solver and purity:
:mod:`coordinator.controllers.mpc.base`).
"""

from __future__ import annotations

import numpy as np
import osqp

from coordinator.controllers.mpc.base import ACCEPTED, MPCController, MPCMemory, csc_pattern

__all__ = ["GainTuningMPC"]

#: weight of the pull toward the nominal gains, on the gains scaled to [0, 1]
_GAIN_REGULARISATION = 1e-4


class GainTuningMPC(MPCController):
    """The thesis's gain-tuning MPC (``mode = "gains"``; see the module docstring).

    ``GainTuningMPC(gains, cluster)`` as :class:`~.base.MPCController`.  :meth:`step`'s info
    adds ``gains`` ``(n, 3)`` (the chosen ``k_i1..k_i3``); ``predicted_cost`` is the QP's
    model cost.
    """

    mode = "gains"

    def _setup(self) -> None:
        n = self._n
        nk = 3 * n
        m_c = self._rows_n.shape[1]
        iu = np.triu_indices(nk)
        self._g_p_index = iu
        p_pattern, self._g_p_order = csc_pattern(iu[0], iu[1], (nk, nk))
        # constraints: box on the scaled gains (identity), then the twist set per robot
        rows = [np.arange(nk)]
        cols = [np.arange(nk)]
        for i in range(n):
            rr, cc = np.meshgrid(np.arange(m_c), np.arange(3), indexing="ij")
            rows.append(nk + i * m_c + rr.ravel())
            cols.append(3 * i + cc.ravel())
        a_rows, a_cols = np.concatenate(rows), np.concatenate(cols)
        a_pattern, self._g_a_order = csc_pattern(a_rows, a_cols, (nk + n * m_c, nk))
        self._g_m = nk + n * m_c
        solver = osqp.OSQP()
        p_pattern.data[:] = np.where(iu[0] == iu[1], 1.0, 0.1)[self._g_p_order]
        solver.setup(
            p_pattern,
            np.zeros(nk),
            a_pattern,
            -np.ones(self._g_m),
            np.ones(self._g_m),
            **self._settings,
        )
        self._g_solver = solver

    def _step(self, memory, r, ref, h, dt, u_kin_raw, kin_info):
        g = self.gains
        n, n_pose, steps = self._n, self.cluster.n_pose, g.horizon
        x_e, y_e, th_e = kin_info["x_e"], kin_info["y_e"], kin_info["theta_e"]
        v_d, w_d = kin_info["v_d"], kin_info["w_d"]
        v_turn = np.maximum(v_d, g.min_turn_speed_mps)
        # u = u0 + G k, k = [k_11, k_12, k_13, k_21, ...]; u = [v_1, w_1, v_2, w_2, ...]
        u0 = np.column_stack((v_d * np.cos(th_e), w_d)).ravel()
        gmat = np.zeros((2 * n, 3 * n))
        for i in range(n):
            gmat[2 * i, 3 * i] = x_e[i]
            gmat[2 * i + 1, 3 * i + 1] = v_turn[i] * y_e[i]
            gmat[2 * i + 1, 3 * i + 2] = v_turn[i] * np.sin(th_e[i])
        # linear prediction of E_c: e_j = ebar_j - tau_j Jp M u
        c = kin_info["cluster"]
        jp = self.cluster.jacobian(r)[:n_pose]
        q_r = r[2::3]
        m_mat = np.zeros((3 * n, 2 * n))
        m_mat[0::3, 0::2] = np.diag(np.cos(q_r))
        m_mat[1::3, 0::2] = np.diag(np.sin(q_r))
        m_mat[2::3, 1::2] = np.eye(n)
        jm = jp @ m_mat  # (n_pose, 2n)
        tau = h * np.arange(1, steps + 1)
        ebar = self._errors(self._reference_horizon(ref, h, steps), np.tile(c, (steps, 1)))
        # theta_j = th_e + tau_j (w_d - w): select w rows
        sel_w = np.zeros((n, 2 * n))
        sel_w[np.arange(n), 2 * np.arange(n) + 1] = 1.0
        # quadratic in u: sum_j |ebar_j - tau_j jm u|^2_Q + hw |th + tau_j (w_d - S u)|^2
        qd = self._q
        hess_u = (tau @ tau) * (jm.T @ (qd[:, None] * jm)) + g.heading_weight * (tau @ tau) * (
            sel_w.T @ sel_w
        )
        grad_u = -2.0 * jm.T @ (qd * (tau @ ebar)) - 2.0 * g.heading_weight * sel_w.T @ (
            tau.sum() * th_e + (tau @ tau) * w_d
        )
        hess_u = 2.0 * hess_u
        # rate penalty against the previous command
        rate = np.tile(np.array(g.rate_weight), n)
        if memory.command is None:
            u_prev = self._saturate(u_kin_raw)[0].ravel()
        else:
            u_prev = memory.command.ravel()
        hess_u = hess_u + 2.0 * np.diag(rate)
        grad_u = grad_u - 2.0 * rate * u_prev
        # to the gains, scaled to kappa in [0, 1]: k = k_min + span kappa (conditioning);
        # a small regularisation toward the nominal gains makes the optimum unique
        k_lo = self._k_min.ravel()
        span = self._k_max.ravel() - k_lo
        gs = gmat * span[None, :]
        u_lo = u0 + gmat @ k_lo
        kappa_nom = np.clip((self._k_nominal.ravel() - k_lo) / np.where(span > 0, span, 1), 0, 1)
        hess = gs.T @ hess_u @ gs + 2.0 * _GAIN_REGULARISATION * np.eye(3 * n)
        grad = gs.T @ (hess_u @ u_lo + grad_u) - 2.0 * _GAIN_REGULARISATION * kappa_nom
        # constraints: kappa box; |rows u_i| <= bound, linear in kappa
        rows_c, bound = self._rows_n, self._bound_n
        blocks = np.empty((n, rows_c.shape[1], 3))
        offsets = np.empty((n, rows_c.shape[1]))
        for i in range(n):
            blocks[i] = rows_c[i] @ gs[2 * i : 2 * i + 2, 3 * i : 3 * i + 3]
            offsets[i] = rows_c[i] @ u_lo[2 * i : 2 * i + 2]
        low_v = np.concatenate((np.zeros(3 * n), (-bound - offsets).ravel()))
        high_v = np.concatenate((np.ones(3 * n), (bound - offsets).ravel()))
        # our own (deterministic) equilibration: z = kappa / d with d = diag(hess)^-1/2, and
        # every constraint row scaled to unit norm (OSQP's own scaling is off: see _settings)
        d = 1.0 / np.sqrt(np.diag(hess))
        blocks *= d.reshape(n, 1, 3)
        norms = np.linalg.norm(blocks, axis=2)
        blocks /= np.where(norms > 0.0, norms, 1.0)[..., None]
        row_scale = 1.0 / np.concatenate((d, np.where(norms > 0.0, norms, 1.0).ravel()))
        a_vals = np.concatenate((np.ones(3 * n), blocks.ravel()))
        hess_z = hess * d[:, None] * d[None, :]
        solver = self._g_solver
        self._load(solver, hess_z[self._g_p_index][self._g_p_order], a_vals[self._g_a_order])
        solver.update(q=grad * d, l=low_v * row_scale, u=high_v * row_scale)
        x0 = kappa_nom
        if memory.gains is not None:
            x0 = np.clip((memory.gains.ravel() - k_lo) / np.where(span > 0, span, 1), 0, 1)
        y0 = memory.dual
        if y0 is None or y0.size != self._g_m:
            y0 = np.zeros(self._g_m)
        result, status = self._solve(solver, x0 / d, y0 / row_scale)
        solve_time = float(result.info.run_time)
        iters = int(result.info.iter)
        if status not in ACCEPTED:
            out = self._fallback(u_kin_raw, kin_info, status, memory, {"gains": self._k_nominal})
            out[2]["solve_time_s"] = solve_time
            out[2]["iterations"] = iters
            return out
        kappa = np.clip(np.array(result.x) * d, 0.0, 1.0)
        dual = np.array(result.y) * row_scale
        k_opt = k_lo + span * kappa
        raw = (u0 + gmat @ k_opt).reshape(n, 2)
        command, over = self._saturate(raw)
        u_opt = raw.ravel()
        e_pred = ebar - tau[:, None] * (jm @ u_opt)[None, :]
        th_pred = th_e[None, :] + tau[:, None] * (w_d - u_opt[1::2])[None, :]
        cost = float(
            np.sum(e_pred * e_pred * qd)
            + g.heading_weight * np.sum(th_pred * th_pred)
            + rate @ ((u_opt - u_prev) ** 2)
        )
        info = self._info(kin_info, status, False, solve_time, iters, cost, raw, command, over)
        info["gains"] = k_opt.reshape(n, 3)
        new_memory = MPCMemory(command=command, dual=dual, gains=k_opt.reshape(n, 3))
        return command, new_memory, info
