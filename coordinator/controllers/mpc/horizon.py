"""The N-step cluster MPC over the robot twists (``mode = "horizon"``, the default; beyond the
thesis): :class:`HorizonMPC`, one linearised QP per period (a real-time iteration):

* prediction: ideal unicycles with the midpoint rule ``x+ = x + h v cos(q + h w/2)``,
  ``y+ = y + h v sin(q + h w/2)``, ``q+ = q + h w`` (``h = dt_s``; it integrates in closed
  form, see :meth:`HorizonMPC._rollout`) and the cluster map ``c = f(r)``, linearised
  around a nominal plan ``ubar`` and its rollout ``rbar``: ``r_{k+1} - rbar_{k+1} = A_k (r_k -
  rbar_k) + B_k (u_k - ubar_k)``, ``E_c,k = Ebar_k - J_p(rbar_k) (r_k - rbar_k)``.  Decision
  variables: the twists ``u_0..u_{N-1}`` and the state deviations (sparse: the dynamics are
  equality rows), the matrices' sparsity pattern is built once and only their values and
  the vectors change per step;
* nominal: whichever has the lower true (nonlinear) predicted cost of the previous plan
  shifted by one control period and the saturated kinematic command held over the horizon
  (the kinematic seed matters at start-up: around ``v = 0`` a unicycle's linearisation
  cannot move sideways, so a QP linearised there would never turn a robot);
* reference over the horizon: the second-order Taylor expansion of the sample
  ``(c_d, c_dot_d, c_ddot_d)`` (the controller interface gives one sample per period);
* cost: ``sum_k E_c,k' Q E_c,k`` with ``Q`` = ``weights`` (default: the formation
  variables weigh ``shape_priority`` = 4 times the centre position - the thesis's "more
  weight to the cluster formation shape states"; angles are scaled by 0.25 m to compare with
  lengths) and the last stage ``terminal_weight`` times (a cheap cost-to-go), plus
  ``rate_weight`` on the command changes (the first against the previous command),
  ``trust_weight`` on the deviation from the nominal (a soft trust region for the
  linearisation) and ``input_weight`` (default 0) on the deviation from the reference twists
  ``(v_id, w_id)`` - it would penalise a robot that follows its path driving backwards;
* constraints on every step: the wheel-speed limits ``|v| + theta |w| <= alpha`` (erratum 5:
  ``alpha`` = ``max_wheel_speed_radps * wheel_radius_m`` the rim speed limit, ``theta`` half
  the wheel separation) - the diamond, 4 linear inequalities per robot
  (``constraint="diamond"``, default); or ``constraint="ellipse"``: eq. 6.3 with erratum 5
  (angular semi-axis ``b / theta``) and ``b = alpha / sqrt 2``, the largest ellipse inside
  the diamond (the one through its corners, ``b = alpha``, admits infeasible commands).  An
  ellipse is a second-order cone, which a QP cannot take: we impose the 16-gon inscribed in
  it (16 linear inequalities per robot, at most 2 % inside the ellipse);
* curvature: besides the Gauss-Newton ``J_p' Q J_p`` the QP's Hessian gets the convex part
  of the dynamics' second-order term (SQP's Lagrangian Hessian: the costate of the nominal
  times the second derivatives of the midpoint step, on the headings and turn rates; see
  :meth:`HorizonMPC._curvature`).  It vanishes near the reference and matters far from
  it: with a target metres ahead of a robot, turning away loses progress at second order,
  which the linear heading model cannot see - without it, from 9.5 m behind the thesis
  sinusoid the QP proposed full turns in place, the step was rejected on every period and
  the robots drove straight on (e_x reached -30 m);
* the QP's plan is accepted when its true predicted cost is no larger than the nominal's;
  otherwise a backtracking line search tries steps of 1/2, 1/4 and 1/8 from the nominal
  toward it (all inside the convex twist set) and takes the first that does not raise the
  true cost (``info["step_size"]``); if none does, the nominal is applied
  (``info["step_accepted"]`` False, ``step_size`` 0).

Default horizon: N = 20 steps of ``dt_s`` = 0.1 s (2 s), longer than the control period
(``dt_s=None`` uses the period).  Measured on the thesis line at a 5 rad/s wheel limit from
seven starts (those of tests/coordinator/test_pd.py): 20 x 25 ms, 20 x 50 ms, 10 x 0.1 s
and 20 x 0.1 s all settle every start below 1 cm; 2 s is fastest for the worst start (17 s
against 21-22 s at 0.1 m/s) and leaves the smallest residual on the slow 0.01 m/s line
(<= 2 mm against up to 3 mm and 8 mrad).  ``terminal_weight`` = 10 (a cheap cost-to-go)
removes the residual that 2 leaves there (x_c 3.5 mm off after 40 s from the thesis start:
a small sideways error costs less over the horizon than the turns that would close it).
The plan is piecewise constant over ``dt_s``; shifting it by a
control period shorter than ``dt_s`` keeps the step it falls in.

Saturation, fallback, solver and purity: :mod:`coordinator.controllers.mpc.base`.
"""

from __future__ import annotations

import math

import numpy as np
import osqp

from coordinator.controllers.mpc.base import ACCEPTED, MPCController, MPCMemory, csc_pattern

__all__ = ["HorizonMPC"]

#: step sizes tried on the QP's step when the full step does not lower the true cost
_LINE_SEARCH = (0.5, 0.25, 0.125)


class HorizonMPC(MPCController):
    """The N-step twist MPC (``mode = "horizon"``; see the module docstring).

    ``HorizonMPC(gains, cluster)`` as :class:`~.base.MPCController`.  :meth:`step`'s info adds
    ``plan`` ``(N, n, 2)``, ``nominal`` (``"shifted"`` or ``"kinematic"``), ``nominal_cost``,
    ``step_accepted`` and ``step_size`` (1 for the QP's plan, 1/2..1/8 after the line search,
    0 when the nominal was kept); ``predicted_cost`` is the true nonlinear predicted cost of
    the applied plan.
    """

    mode = "horizon"

    def _setup(self) -> None:
        """The horizon QP's sparsity pattern and workspace.

        Variables ``[dr_1 .. dr_N, u_0 .. u_{N-1}]`` (``dr_k = r_k - rbar_k``, 3n each; ``u_k``
        the twists, 2n each).  Rows: the linearised dynamics ``dr_{k+1} - A_k dr_k - B_k u_k
        = -B_k ubar_k`` (equalities, 3n per step), then the twist set per step and robot.
        """
        g = self.gains
        n, steps = self._n, g.horizon
        nr, nu = 3 * n, 2 * n
        m_c = self._rows_n.shape[1]
        n_var = steps * (nr + nu)
        self._nr, self._nu = nr, nu

        def dr(k: int) -> int:  # offset of delta r_k, k = 1..N
            return (k - 1) * nr

        # ---- P (upper triangle): per-stage dense delta-r blocks, then the twist band
        iu = np.triu_indices(nr)
        p_rows = [dr(k) + iu[0] for k in range(1, steps + 1)]
        p_cols = [dr(k) + iu[1] for k in range(1, steps + 1)]
        self._p_block = iu
        diag_u = np.arange(steps * nr, n_var)
        p_rows.append(diag_u)
        p_cols.append(diag_u)
        if steps > 1:
            off = np.arange(steps * nr, n_var - nu)
            p_rows.append(off)
            p_cols.append(off + nu)
        p_rows_a, p_cols_a = np.concatenate(p_rows), np.concatenate(p_cols)
        p_pattern, self._p_order = csc_pattern(p_rows_a, p_cols_a, (n_var, n_var))
        w_rate = np.tile(np.array(g.rate_weight), n)
        w_in = np.tile(np.array(g.input_weight), n)
        w_tr = np.tile(np.array(g.trust_weight), n)
        count = np.full(steps, 2.0)  # rate terms each twist appears in (the last: one)
        count[-1] = 1.0
        diag_vals = 2.0 * (count[:, None] * w_rate[None, :] + w_in + w_tr).ravel()
        off_vals = np.tile(-2.0 * w_rate, steps - 1)
        self._p_const = np.concatenate((diag_vals, off_vals))
        self._w_rate, self._w_in, self._w_tr = w_rate, w_in, w_tr

        # ---- A: dynamics rows (N nr), then the twist-set rows (N n m_c)
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []

        def add(r_idx, c_idx):
            rows.append(np.asarray(r_idx).ravel())
            cols.append(np.asarray(c_idx).ravel())

        kk = np.arange(steps)[:, None]
        ii = np.arange(n)[None, :]
        base = kk * nr + 3 * ii  # row of robot i's x in block k, shape (N, n)
        # G1: +1 on delta r_{k+1}
        comp = np.arange(3)[None, None, :]
        add(base[..., None] + comp, (kk * nr + 3 * ii)[..., None] + comp)
        if steps > 1:
            k1 = np.arange(1, steps)[:, None]
            b1 = k1 * nr + 3 * ii
            # G2: -1 on delta r_k (k >= 1)
            add(b1[..., None] + comp, ((k1 - 1) * nr + 3 * ii)[..., None] + comp)
            # G3: the heading coupling of the x and y rows (k >= 1)
            xy = np.arange(2)[None, None, :]
            add(b1[..., None] + xy, np.repeat(((k1 - 1) * nr + 3 * ii + 2)[..., None], 2, -1))
        xy = np.arange(2)[None, None, :]
        v_col = steps * nr + kk * nu + 2 * ii
        # G4: v_k in the x and y rows; G5: w_k in the x and y rows; G6: w_k in the q row
        add(base[..., None] + xy, np.repeat(v_col[..., None], 2, -1))
        add(base[..., None] + xy, np.repeat((v_col + 1)[..., None], 2, -1))
        add(base + 2, v_col + 1)
        # G7: the twist set, per step and robot: rows @ [v, w]
        n_dyn = steps * nr
        cr = n_dyn + (kk * n + ii)[..., None, None] * m_c + np.arange(m_c)[None, None, :, None]
        cc = v_col[..., None, None] + np.arange(2)[None, None, None, :]
        cr, cc = np.broadcast_arrays(cr, cc)
        add(cr, cc)
        a_rows, a_cols = np.concatenate(rows), np.concatenate(cols)
        self._m = n_dyn + steps * n * m_c
        a_pattern, self._a_order = csc_pattern(a_rows, a_cols, (self._m, n_var))
        self._a_pattern = a_pattern  # the sparsity pattern (its data is overwritten per step)
        self._n_dyn = n_dyn
        self._a_set = np.broadcast_to(self._rows_n, (steps, n, m_c, 2)).ravel()
        self._bound_all = np.tile(self._bound_n.ravel(), steps)
        self._n_var = n_var

        # ---- set up once; a representative problem (robots on a 0.25 m circle heading +y,
        # driving at half the limit) fills the pattern: every step replaces all the values
        angle = 2.0 * math.pi * np.arange(n) / n
        r0 = np.zeros(nr)
        r0[0::3] = 0.25 * np.cos(angle)
        r0[1::3] = 0.25 * np.sin(angle)
        r0[2::3] = 0.5 * math.pi
        rim_mps = self.max_wheel_speed_radps * self.wheel_radius_m  # each robot's
        u_bar = np.zeros((steps, n, 2))
        u_bar[:, :, 0] = 0.5 * rim_mps
        h = 0.025 if g.dt_s is None else g.dt_s
        r_bar = self._rollout(r0, u_bar, h)
        jp = np.array([self.cluster.jacobian(rb)[: self.cluster.n_pose] for rb in r_bar[1:]])
        p_pattern.data[:] = self._p_values(jp)
        a_pattern.data[:] = self._a_values(r_bar, u_bar, h)
        solver = osqp.OSQP()
        rhs = np.zeros(self._m)
        rhs[n_dyn:] = self._bound_all
        low = rhs.copy()
        low[n_dyn:] = -self._bound_all
        solver.setup(p_pattern, np.zeros(n_var), a_pattern, low, rhs, **self._settings)
        self._solver = solver

    def _stage_weights(self) -> np.ndarray:
        w = np.ones(self.gains.horizon)
        w[-1] = self.gains.terminal_weight
        return w

    def _p_values(
        self, jp: np.ndarray, q_curv: np.ndarray | None = None, w_curv: np.ndarray | None = None
    ) -> np.ndarray:
        """P data (CSC order) for stage Jacobians ``jp`` ``(N, n_pose, nr)``, plus the
        curvature ``q_curv`` ``(N, n)`` on the headings of ``r_1..r_N`` and ``w_curv``
        ``(N, n)`` on the turn rates (see :meth:`_curvature`)."""
        blocks = np.einsum("kpa,p,kpb->kab", jp, self._q, jp)
        blocks *= 2.0 * self._stage_weights()[:, None, None]
        const = self._p_const
        if q_curv is not None and w_curv is not None:
            heading = np.arange(2, self._nr, 3)
            blocks[:, heading, heading] += q_curv
            const = const.copy()
            const[1 : self._nu * self.gains.horizon : 2] += w_curv.ravel()
        upper = blocks[:, self._p_block[0], self._p_block[1]].ravel()
        values = np.concatenate((upper, const))
        return values[self._p_order]

    def _curvature(self, grad: np.ndarray, r_bar: np.ndarray, u_bar: np.ndarray, h: float):
        """The convex part of the dynamics' second-order term (SQP's Lagrangian Hessian).

        Gauss-Newton drops ``lambda' f''``: the costate ``lambda_{k+1}`` (gradient of the
        cost-to-go along the nominal, from ``grad`` ``(N, nr)``, the stage-cost gradients
        with respect to ``r_1..r_N``) times the second derivatives of the midpoint step.
        With a large error ahead of a robot (a far start) that term dominates: moving along
        the heading lowers the cost, and turning away loses it at second order - which
        the linear heading model does not see, so the QP would trade all the speed for a
        full turn.  Per step and robot, ``lambda' f''`` in ``(q_k, w_k)`` is ``c_k (dq_k +
        h/2 dw_k)^2 / 2`` with ``c_k = -h v_k (lambda_x cos qm_k + lambda_y sin qm_k)``;
        we keep ``max(c_k, 0)``, bounded by the diagonal ``c_k dq_k^2 + c_k h^2/4 dw_k^2``
        (``dq_0 = 0``: the first step exactly ``c_0 h^2/8 dw_0^2``), a positive
        semidefinite addition (OSQP needs a convex QP).  Zero near the
        reference (a vanishing costate), the QP is then the Gauss-Newton one.  Returns
        ``(q_curv, w_curv)`` ``(N, n)`` for :meth:`_p_values` (P entries).
        """
        steps = self.gains.horizon
        cq, sq, v = self._coefficients(r_bar, u_bar, h)
        lam = np.empty_like(grad)  # lam[k]: costate of r_{k+1}
        lam[-1] = grad[-1]
        for k in range(steps - 1, 0, -1):  # r_k -> r_{k+1} is step k
            nxt = lam[k]
            lam[k - 1] = grad[k - 1] + nxt
            lam[k - 1, 2::3] += h * v[k] * (cq[k] * nxt[1::3] - sq[k] * nxt[0::3])
        along = lam[:, 0::3] * cq + lam[:, 1::3] * sq
        c = np.maximum(-h * v * along, 0.0)
        q_curv = np.zeros_like(c)
        q_curv[:-1] = 2.0 * c[1:]  # dq_k of step k >= 1 is the heading of r_k (block k - 1)
        w_curv = 0.5 * h * h * c
        w_curv[0] *= 0.5
        return q_curv, w_curv

    def _coefficients(self, r_bar: np.ndarray, u_bar: np.ndarray, h: float):
        """Per step and robot: midpoint heading terms of the linearised unicycle."""
        q = r_bar[:-1, 2::3]  # (N, n)
        v, w = u_bar[..., 0], u_bar[..., 1]
        qm = q + 0.5 * h * w
        return np.cos(qm), np.sin(qm), v

    def _a_values(self, r_bar: np.ndarray, u_bar: np.ndarray, h: float) -> np.ndarray:
        steps, n = self.gains.horizon, self._n
        cq, sq, v = self._coefficients(r_bar, u_bar, h)
        parts = [np.ones(steps * n * 3)]
        if steps > 1:
            parts.append(-np.ones((steps - 1) * n * 3))
            # -A_k heading column: x row +h v sin qm, y row -h v cos qm (k >= 1)
            parts.append(np.stack((h * v[1:] * sq[1:], -h * v[1:] * cq[1:]), -1).ravel())
        parts.append(np.stack((-h * cq, -h * sq), -1).ravel())  # -B_k, v column
        parts.append(np.stack((0.5 * h * h * v * sq, -0.5 * h * h * v * cq), -1).ravel())
        parts.append(np.full(steps * n, -h))
        parts.append(self._a_set)
        return np.concatenate(parts)[self._a_order]

    def _rollout(self, r0: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
        """Robot vectors ``(N + 1, 3n)`` under twists ``u`` ``(N, n, 2)`` (midpoint rule).

        The midpoint unicycle integrates in closed form: the headings are a cumulative sum of
        the turn rates, and then the positions a cumulative sum of the chords.
        """
        steps = u.shape[0]
        v, w = u[..., 0], u[..., 1]
        q = r0[2::3] + h * np.concatenate((np.zeros((1, self._n)), np.cumsum(w, axis=0)))
        qm = q[:-1] + 0.5 * h * w
        out = np.empty((steps + 1, r0.size))
        out[0] = r0
        out[1:, 0::3] = r0[0::3] + np.cumsum(h * v * np.cos(qm), axis=0)
        out[1:, 1::3] = r0[1::3] + np.cumsum(h * v * np.sin(qm), axis=0)
        out[:, 2::3] = q
        return out

    def _plan_cost(self, r, u, c_d, u_prev, u_ref, h):
        """True (nonlinear) predicted cost of the plan ``u``: ``(cost, r_bar, E_c)``."""
        r_bar = self._rollout(r, u, h)
        clusters = np.array([self.cluster.forward(rb) for rb in r_bar[1:]])
        err = self._errors(c_d, clusters)
        cost = float(((err * err) @ self._q) @ self._stage_weights())
        flat = u.reshape(u.shape[0], -1)
        diff = np.diff(np.vstack((u_prev, flat)), axis=0)
        cost += float(np.sum(diff * diff * self._w_rate))
        dev = flat - u_ref
        cost += float(np.sum(dev * dev * self._w_in))
        return cost, r_bar, err

    def _shift_index(self, dt: float, h: float) -> np.ndarray:
        """Plan step indices of the previous plan ``dt`` later (piecewise-constant plan)."""
        steps = self.gains.horizon
        index = np.floor(np.arange(steps) + dt / h + 1e-9).astype(int)
        return np.minimum(index, steps - 1)

    def _step(self, memory, r, ref, h, dt, u_kin_raw, kin_info):
        g = self.gains
        n, steps, nr, nu = self._n, g.horizon, self._nr, self._nu
        u_kin, _ = self._saturate(u_kin_raw)
        c_d = self._reference_horizon(ref, h, steps)
        u_ref = np.column_stack((kin_info["v_d"], kin_info["w_d"])).ravel()
        u_prev = (u_kin if memory.command is None else memory.command).ravel()
        candidates = [("kinematic", np.broadcast_to(u_kin, (steps, n, 2)).copy())]
        if memory.solution is not None and memory.solution.shape == (steps, n, 2):
            candidates.append(("shifted", memory.solution[self._shift_index(dt, h)]))
        best, problem = None, None
        for name, plan in candidates:
            try:  # a plan that runs into a singular formation is no candidate
                cost, r_bar, err = self._plan_cost(r, plan, c_d, u_prev, u_ref, h)
            except ValueError as exc:
                problem = exc
                continue
            if best is None or cost < best[1]:
                best = (name, cost, plan, r_bar, err)
        if best is None:
            return self._fallback(
                u_kin_raw, kin_info, "prediction failed: %s" % problem, memory, {}
            )
        nominal, nominal_cost, u_bar, r_bar, err = best
        # (forward() accepted every predicted formation, so the Jacobians exist)
        jp = np.array([self.cluster.jacobian(rb)[: self.cluster.n_pose] for rb in r_bar[1:]])
        extra = {"nominal": nominal, "nominal_cost": nominal_cost}
        # linear cost: delta r_k: -2 w_k Jp_k' Q Ebar_k; u_k: rate, input and trust terms
        sw = 2.0 * self._stage_weights()
        q_r = -np.einsum("k,kpa,p,kp->ka", sw, jp, self._q, err).ravel()
        ubar_flat = u_bar.reshape(steps, nu)
        q_curv, w_curv = self._curvature(q_r.reshape(steps, nr), r_bar, u_bar, h)
        q_u = -2.0 * (self._w_in * u_ref + self._w_tr * ubar_flat)
        q_u[:, 1::2] -= w_curv * u_bar[..., 1]
        q_u[0] -= 2.0 * self._w_rate * u_prev
        q_vec = np.concatenate((q_r, q_u.ravel()))
        # dynamics right-hand side: -B_k ubar_k
        cq, sq, v = self._coefficients(r_bar, u_bar, h)
        w = u_bar[..., 1]
        rhs = np.empty((steps, n, 3))
        rhs[..., 0] = -(h * cq * v - 0.5 * h * h * v * sq * w)
        rhs[..., 1] = -(h * sq * v + 0.5 * h * h * v * cq * w)
        rhs[..., 2] = -h * w
        low = np.concatenate((rhs.ravel(), -self._bound_all))
        high = np.concatenate((rhs.ravel(), self._bound_all))
        solver = self._solver
        self._load(solver, self._p_values(jp, q_curv, w_curv), self._a_values(r_bar, u_bar, h))
        solver.update(q=q_vec, l=low, u=high)
        # warm start: the nominal (feasible: delta r = 0) and the previous dual, shifted
        x0 = np.concatenate((np.zeros(steps * nr), ubar_flat.ravel()))
        y0 = np.zeros(self._m)
        if memory.dual is not None and memory.dual.size == self._m:
            index = self._shift_index(dt, h)
            dyn = memory.dual[: self._n_dyn].reshape(steps, nr)
            con = memory.dual[self._n_dyn :].reshape(steps, -1)
            y0 = np.concatenate((dyn[index].ravel(), con[index].ravel()))
        result, status = self._solve(solver, x0, y0)
        solve_time = float(result.info.run_time)
        iters = int(result.info.iter)
        if status not in ACCEPTED:
            out = self._fallback(u_kin_raw, kin_info, status, memory, extra)
            out[2]["solve_time_s"] = solve_time
            out[2]["iterations"] = iters
            return out
        plan_raw = np.array(result.x[steps * nr :]).reshape(steps, n, 2)
        plan, _ = self._saturate(plan_raw)
        try:
            cost, _, _ = self._plan_cost(r, plan, c_d, u_prev, u_ref, h)
        except ValueError:
            cost = math.inf
        step_size = 1.0
        accepted = cost <= nominal_cost
        if not accepted:
            # backtracking line search along the QP step (the set is convex: every point
            # between the nominal and the saturated QP plan respects the wheel limits)
            for step_size in _LINE_SEARCH:
                trial = u_bar + step_size * (plan - u_bar)
                try:
                    cost, _, _ = self._plan_cost(r, trial, c_d, u_prev, u_ref, h)
                except ValueError:
                    continue
                if cost <= nominal_cost:
                    accepted = True
                    plan = plan_raw = trial
                    break
        if not accepted:
            step_size = 0.0
            plan, plan_raw, cost = u_bar, u_bar, nominal_cost
        raw = plan_raw[0]
        command, over = self._saturate(raw)
        info = self._info(kin_info, status, False, solve_time, iters, cost, raw, command, over)
        info.update(extra)
        info["step_accepted"] = accepted
        info["step_size"] = step_size
        info["plan"] = plan
        new_memory = MPCMemory(command=command, solution=plan, dual=np.array(result.y))
        return command, new_memory, info
