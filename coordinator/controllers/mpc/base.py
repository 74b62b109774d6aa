"""Model predictive control of the cluster under wheel-speed saturation (thesis ch. 6).

Two modes share one controller, :class:`MPCController` (``output = "twist"``):

``mode="gains"`` - the thesis's MPC (eq. 6.6).  Each period it chooses the gains
``k_i1, k_i2, k_i3`` of the kinematic controller (eq. 6.5, :mod:`.kinematic`) of every robot
within bounds so that the predicted cluster error ``Ec_n = (E_c, theta_1e, ..., theta_ne)`` is
smallest, subject to the wheel-speed limits.  The command is affine in the gains
(``v_i = v_id cos theta_ie + k_i1 x_ie``, ``w_i = w_id + k_i2 v_turn y_ie + k_i3 v_turn sin
theta_ie``); the prediction is linear: ``E_c(t + tau) = c_d(t + tau) - c(t) - tau J_p(r) M(q)
u`` (``J_p`` the pose rows of the cluster Jacobian, ``M`` the unicycle's ``r_dot = M u``) and,
for the heading errors, eq. 6.4's ``theta_ie' = w_id - w_i``, with the command held for
``horizon`` steps of ``dt_s`` (the thesis experiment: one step ahead).  So eq. 6.6 with the
squared weighted norm (``weights`` on ``E_c``, ``heading_weight`` on ``theta_ie``, plus
``rate_weight`` on the change of the command) is a QP in the ``3 n`` gains, solved in gains
scaled to [0, 1] with a tiny pull toward the nominal ``k`` (uniqueness), box bounds
``k_min..k_max`` and the wheel limits as linear inequalities in the command.  The thesis's
"four controller variables" are not specified further; we tune the ``3 n`` gains and keep
``W`` fixed (``kinematic_weights``).  When no admissible gains exist (the reference alone
already exceeds the limits) OSQP reports the problem primal infeasible and the step falls
back (below).

``mode="horizon"`` (beyond the thesis; the default) - an N-step MPC over the robot twists,
one linearised QP per period (a real-time iteration):

* prediction: ideal unicycles with the midpoint rule ``x+ = x + h v cos(q + h w/2)``,
  ``y+ = y + h v sin(q + h w/2)``, ``q+ = q + h w`` (``h = dt_s``; it integrates in closed
  form, see :meth:`MPCController._rollout`) and the cluster map ``c = f(r)``, linearised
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
  :meth:`MPCController._curvature`).  It vanishes near the reference and matters far from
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

Saturation and fallback.  Whatever the mode, the returned command is scaled onto the
constraint set (both wheels by one factor - the curvature is kept - as ``agents/drive.py``
does; a no-op for a solved QP beyond its tolerance), so every command respects the wheel
limits.  On solver failure - any OSQP status but "solved" (an iteration or time limit, an
infeasible or inaccurate solve), or every candidate plan running into a singular formation -
the step falls back to the kinematic controller with the nominal gains ``k``, scaled onto the
constraint set: ``info["fallback"]`` is True and ``info["solver_status"]`` says why.

Solver, measured here (``python -m benchmarks.bench_mpc --compare-casadi``: closed loop on
the thesis line from the thesis start, 50 ms period, 5 rad/s limit, 5 x 400 steps; Python
3.11, 2 shared cores; whole ``step`` timed by the caller).  OSQP 1.1 (one warm-started
sparse QP per step): two robots N = 20 median 1.1 ms, p99 2.2 ms (N = 10: 0.8 / 1.2-1.5 ms;
N = 1: 0.5 / 0.8 ms); three robots N = 20: 1.7-2.1 / 2.5-3.8 ms; the thesis gains mode
(N = 1): 0.4 / 0.7-0.9 ms (two robots).  CasADi 3.8 + IPOPT on the same horizon as a
nonlinear program (exact midpoint model and cluster map, same cost and diamond,
warm-started): two robots N = 20 median 3.2 ms, p99 17 ms, max 107 ms (N = 10: 2.1 / 7.1
ms).  OSQP is the choice: its p99 is inside the 5 ms target with margin, IPOPT's is not
(its iteration count varies with the transient), and the real-time iteration
re-linearises every period around a plan that already nearly fits.  Most of the OSQP step
is Python (three rollouts of 20 cluster maps, 20 Jacobians); the QP itself (OSQP's run
time) takes a median 0.1 ms for two robots and 0.3 ms for three at N = 20.

Purity.  Apart from the diagnostic ``info["solve_time_s"]`` (OSQP's own measurement of the
QP's run time, returned for logs only; nothing depends on it) a step is a pure function of
``(memory, measurement, reference, dt_s)`` - tested bit for bit: the solver workspaces are
built once, each step loads all matrix values and vectors, resets OSQP's penalty ``rho``
and warm-starts from values in ``memory``; OSQP's own equilibration is off: with it on,
identical inputs after different earlier steps gave different results (40 against 25
iterations), the scaled data keeping a trace of earlier matrix updates (the gains QP is
equilibrated here instead, deterministically; the horizon QP does well without); iterations are
bounded by ``max_iter``, not by a clock.  ``time_limit_s`` (default None) adds OSQP's
wall-clock limit: the one setting that makes a step depend on the machine's speed, for
callers that need a hard real-time bound.  Callers time the whole step themselves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sparse

from coordinator.cluster import ClusterDefinition
from coordinator.controllers.base import as_measurement, reference_arrays
from coordinator.controllers.kinematic import (
    DEFAULT_K,
    DEFAULT_MIN_TURN_SPEED_MPS,
    KinematicController,
    KinematicGains,
)
from protocol.errors import ConfigError
from protocol.mathutil import wrap_to_pi

__all__ = ["MPCController", "MPCGains", "MPCMemory", "build", "wheel_speeds_radps"]

MODES = ("gains", "horizon")
CONSTRAINTS = ("diamond", "ellipse")
MAX_HORIZON = 20

#: sides of the polygon imposed for ``constraint="ellipse"`` (inscribed in the ellipse)
ELLIPSE_SIDES = 16
#: length (m) that converts an angle error into a comparable length in the default weights
ANGLE_LENGTH_M = 0.25
#: OSQP's initial penalty, reset every step (purity)
_RHO = 0.1
#: weight of the pull toward the nominal gains (mode "gains"), on the gains scaled to [0, 1]
_GAIN_REGULARISATION = 1e-4
_ACCEPTED = ("solved",)
#: step sizes tried on the horizon QP's step when the full step does not lower the true cost
_LINE_SEARCH = (0.5, 0.25, 0.125)

DEFAULT_K_MIN = (0.05, 1.0, 0.05)
DEFAULT_K_MAX = (10.0, 200.0, 40.0)

_FIELDS = (
    "mode",
    "horizon",
    "dt_s",
    "max_wheel_speed_radps",
    "wheel_radius_m",
    "wheel_separation_m",
    "constraint",
    "weights",
    "shape_priority",
    "terminal_weight",
    "heading_weight",
    "rate_weight",
    "input_weight",
    "trust_weight",
    "k",
    "k_min",
    "k_max",
    "kinematic_weights",
    "min_turn_speed_mps",
    "max_iter",
    "tolerance",
    "time_limit_s",
)


def _number(value: Any, name: str, *, low: float = 0.0, strict: bool = True) -> float:
    """``value`` as a finite float ``> low`` (``>= low`` unless ``strict``) or ConfigError."""
    if isinstance(value, bool):
        raise ConfigError("%s must be a number, got %r" % (name, value))
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise ConfigError("%s must be a number, got %r" % (name, value)) from exc
    ok = math.isfinite(number) and (number > low if strict else number >= low)
    if not ok:
        raise ConfigError(
            "%s must be finite and %s %r, got %r" % (name, ">" if strict else ">=", low, value)
        )
    return number


def _numbers(value: Any, name: str, size: int | None = None) -> tuple[float, ...]:
    """A non-empty tuple of finite floats ``>= 0`` (of length ``size`` if given)."""
    if isinstance(value, (str, bytes)):
        raise ConfigError("%s must be a sequence of numbers, got %r" % (name, value))
    try:
        items = tuple(value)
    except TypeError as exc:
        raise ConfigError("%s must be a sequence of numbers, got %r" % (name, value)) from exc
    out = tuple(_number(v, name, strict=False) for v in items)
    if not out or (size is not None and len(out) != size):
        raise ConfigError(
            "%s must have %s values, got %d" % (name, size if size else "one or more", len(out))
        )
    return out


def _pair(value: Any, name: str) -> tuple[float, float]:
    """A number (used for v and w alike) or a ``(v, w)`` pair of numbers ``>= 0``."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        x = _number(value, name, strict=False)
        return (x, x)
    first, second = _numbers(value, name, 2)
    return (first, second)


def _kinematic_gains(**values: Any) -> KinematicGains:
    """:class:`KinematicGains` from our keywords, its errors renamed to our keys."""
    names = {
        "k": "k",
        "k_min": "k",
        "k_max": "k",
        "weights": "weights",
        "floor": "min_turn_speed_mps",
    }
    ours = {"weights": "kinematic_weights", "floor": "min_turn_speed_mps"}
    kwargs = {names[key]: value for key, value in values.items()}
    try:
        return KinematicGains(**kwargs)
    except ConfigError as exc:
        message = str(exc)
        for key in values:
            theirs = names[key]
            if message.startswith(theirs + " "):
                message = ours.get(key, key) + message[len(theirs) :]
        raise ConfigError(message) from exc


@dataclass(frozen=True, init=False)
class MPCGains:
    """Frozen settings of :class:`MPCController` (keyword-only; unknown keywords raise).

    Problem:

    * ``mode`` - ``"horizon"`` (default; N-step twist MPC) or ``"gains"`` (the thesis's
      gain-tuning MPC); see the module docstring.
    * ``horizon`` - N, prediction steps, integer 1..20; default 20.  The thesis experiment
      is ``mode="gains", horizon=1``.
    * ``dt_s`` - prediction step (s, > 0), default 0.1 (a 2 s horizon; see the module
      docstring), or None: the control period passed to :meth:`~MPCController.step`.
    * ``max_wheel_speed_radps`` (default 15, the agents' default), ``wheel_radius_m`` (0.028),
      ``wheel_separation_m`` (0.118): the wheel-speed limit and the EV3 geometry.
    * ``constraint`` - ``"diamond"`` (default; exact) or ``"ellipse"`` (inscribed).

    Cost:

    * ``weights`` - diagonal of ``Q`` on the ``n_pose`` cluster errors (1/m^2 for lengths,
      1/rad^2 for angles, each >= 0, not all 0) or None (default): ``x_c, y_c`` weigh 1, the
      other (formation) variables ``shape_priority`` (lengths) or ``shape_priority * 0.25^2``
      (angles).
    * ``shape_priority`` - default 4 (> 0).
    * ``terminal_weight`` - factor on the last stage (``"horizon"``), default 10 (> 0).
    * ``heading_weight`` - weight (1/rad^2, >= 0) of the ``theta_ie`` terms of ``Ec_n``
      (``"gains"`` only), default 0.1.
    * ``rate_weight`` - weights (s^2/m^2, s^2/rad^2) on the change of ``(v, w)`` between steps,
      one number for both or a pair; default ``(0.2, 0.002)``.
    * ``input_weight`` - weights on the deviation of ``(v, w)`` from the reference robot twists
      (``"horizon"``), default 0.
    * ``trust_weight`` - weights on the deviation of ``(v, w)`` from the nominal plan
      (``"horizon"``), default ``(0.05, 0.0005)``.

    Kinematic controller (the fallback, the horizon mode's seed and the gains mode's law):

    * ``k`` - nominal ``(k_i1, k_i2, k_i3)``, 3 values or 3 per robot; default ``(1, 20, 4)``
      as :class:`~coordinator.controllers.kinematic.KinematicGains`.
    * ``k_min``, ``k_max`` - the gains mode's bounds (3 values or 3 per robot, ``0 < k_min
      <= k_max``); default ``(0.05, 1, 0.05)`` and ``(10, 200, 40)``.
    * ``kinematic_weights`` - the kinematic ``W`` (None = ones); ``min_turn_speed_mps``
      (default 0.05) - see :mod:`.kinematic`.

    Solver (OSQP):

    * ``max_iter`` - iteration limit (integer >= 1), default 400;
    * ``tolerance`` - absolute and relative tolerance (> 0), default 1e-4;
    * ``time_limit_s`` - wall-clock limit per solve (s, > 0) or None (default; see Purity in
      the module docstring).
    """

    mode: str
    horizon: int
    dt_s: float | None
    max_wheel_speed_radps: float
    wheel_radius_m: float
    wheel_separation_m: float
    constraint: str
    weights: tuple[float, ...] | None
    shape_priority: float
    terminal_weight: float
    heading_weight: float
    rate_weight: tuple[float, float]
    input_weight: tuple[float, float]
    trust_weight: tuple[float, float]
    k: tuple[float, ...]
    k_min: tuple[float, ...]
    k_max: tuple[float, ...]
    kinematic_weights: tuple[float, ...] | None
    min_turn_speed_mps: float
    max_iter: int
    tolerance: float
    time_limit_s: float | None

    def __init__(
        self,
        *,
        mode: Any = "horizon",
        horizon: Any = 20,
        dt_s: Any = 0.1,
        max_wheel_speed_radps: Any = 15.0,
        wheel_radius_m: Any = 0.028,
        wheel_separation_m: Any = 0.118,
        constraint: Any = "diamond",
        weights: Any = None,
        shape_priority: Any = 4.0,
        terminal_weight: Any = 10.0,
        heading_weight: Any = 0.1,
        rate_weight: Any = (0.2, 0.002),
        input_weight: Any = 0.0,
        trust_weight: Any = (0.05, 0.0005),
        k: Any = DEFAULT_K,
        k_min: Any = DEFAULT_K_MIN,
        k_max: Any = DEFAULT_K_MAX,
        kinematic_weights: Any = None,
        min_turn_speed_mps: Any = DEFAULT_MIN_TURN_SPEED_MPS,
        max_iter: Any = 400,
        tolerance: Any = 1e-4,
        time_limit_s: Any = None,
        **unknown: Any,
    ) -> None:
        if unknown:
            raise ConfigError(
                "unknown MPC gain(s) %s; known: %s"
                % (", ".join(sorted(unknown)), ", ".join(_FIELDS))
            )
        if mode not in MODES:
            raise ConfigError("mode must be one of %s, got %r" % (", ".join(MODES), mode))
        if constraint not in CONSTRAINTS:
            raise ConfigError(
                "constraint must be one of %s, got %r" % (", ".join(CONSTRAINTS), constraint)
            )
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)):
            raise ConfigError("horizon must be an integer 1..%d, got %r" % (MAX_HORIZON, horizon))
        if not 1 <= int(horizon) <= MAX_HORIZON:
            raise ConfigError("horizon must be an integer 1..%d, got %r" % (MAX_HORIZON, horizon))
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)):
            raise ConfigError("max_iter must be an integer >= 1, got %r" % (max_iter,))
        if int(max_iter) < 1:
            raise ConfigError("max_iter must be an integer >= 1, got %r" % (max_iter,))
        if weights is not None:
            weights = _numbers(weights, "weights")
            if not any(w > 0.0 for w in weights):
                raise ConfigError("weights must not all be zero, got %r" % (weights,))
        kin = _kinematic_gains(k=k, weights=kinematic_weights, floor=min_turn_speed_mps)
        k_lo = _kinematic_gains(k_min=k_min).k
        k_hi = _kinematic_gains(k_max=k_max).k
        if len(k_lo) != len(k_hi) or any(lo > hi for lo, hi in zip(k_lo, k_hi)):
            raise ConfigError(
                "k_min and k_max must have the same length with k_min <= k_max, got %r, %r"
                % (k_lo, k_hi)
            )
        values = {
            "mode": mode,
            "horizon": int(horizon),
            "dt_s": None if dt_s is None else _number(dt_s, "dt_s"),
            "max_wheel_speed_radps": _number(max_wheel_speed_radps, "max_wheel_speed_radps"),
            "wheel_radius_m": _number(wheel_radius_m, "wheel_radius_m"),
            "wheel_separation_m": _number(wheel_separation_m, "wheel_separation_m"),
            "constraint": constraint,
            "weights": weights,
            "shape_priority": _number(shape_priority, "shape_priority"),
            "terminal_weight": _number(terminal_weight, "terminal_weight"),
            "heading_weight": _number(heading_weight, "heading_weight", strict=False),
            "rate_weight": _pair(rate_weight, "rate_weight"),
            "input_weight": _pair(input_weight, "input_weight"),
            "trust_weight": _pair(trust_weight, "trust_weight"),
            "k": kin.k,
            "k_min": k_lo,
            "k_max": k_hi,
            "kinematic_weights": kin.weights,
            "min_turn_speed_mps": kin.min_turn_speed_mps,
            "max_iter": int(max_iter),
            "tolerance": _number(tolerance, "tolerance"),
            "time_limit_s": None if time_limit_s is None else _number(time_limit_s, "time_limit_s"),
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @property
    def rim_speed_limit_mps(self) -> float:
        """``alpha`` of eq. 6.2 (erratum 5): the wheel-rim speed limit, m/s."""
        return self.max_wheel_speed_radps * self.wheel_radius_m

    @property
    def half_separation_m(self) -> float:
        """``theta`` of eq. 6.2: half the wheel separation, m."""
        return 0.5 * self.wheel_separation_m


def _read_only(value: np.ndarray | None) -> np.ndarray | None:
    if value is None:
        return None
    out = np.array(value, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class MPCMemory:
    """Controller state between steps (immutable; arrays are read-only copies).

    * ``command`` - the previous command ``(n, 2)`` (the rate penalty's reference) or None;
    * ``solution`` - the previous planned twists ``(N, n, 2)`` (``"horizon"``) or None;
    * ``dual`` - the previous QP's dual solution (warm start) or None;
    * ``gains`` - the previous chosen gains ``(n, 3)`` (``"gains"``) or None.
    """

    command: np.ndarray | None = None
    solution: np.ndarray | None = None
    dual: np.ndarray | None = None
    gains: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("command", "solution", "dual", "gains"):
            object.__setattr__(self, name, _read_only(getattr(self, name)))


def wheel_speeds_radps(
    command: Any, wheel_radius_m: float = 0.028, wheel_separation_m: float = 0.118
) -> np.ndarray:
    """``(n, 2)`` wheel speeds ``[left, right]`` (rad/s) of twists ``(n, 2)`` ``[v, w]``."""
    command = np.asarray(command, dtype=float)
    half = 0.5 * wheel_separation_m * command[:, 1]
    return np.column_stack((command[:, 0] - half, command[:, 0] + half)) / wheel_radius_m


def _constraint_rows(gains: MPCGains) -> tuple[np.ndarray, np.ndarray]:
    """``(rows (m, 2), bound (m,))``: the twist set ``|rows @ [v, w]| <= bound`` per robot."""
    alpha = gains.rim_speed_limit_mps
    theta = gains.half_separation_m
    if gains.constraint == "diamond":
        return np.array([[1.0, theta], [1.0, -theta]]), np.array([alpha, alpha])
    a_v = alpha / math.sqrt(2.0)
    a_w = alpha / (math.sqrt(2.0) * theta)
    half = ELLIPSE_SIDES // 2
    normal = (np.arange(half) + 0.5) * (2.0 * math.pi / ELLIPSE_SIDES)
    rows = np.column_stack((np.cos(normal) / a_v, np.sin(normal) / a_w))
    return rows, np.full(half, math.cos(math.pi / ELLIPSE_SIDES))


def _saturate(u: np.ndarray, rows: np.ndarray, bound: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scale each twist of ``u`` (``(..., 2)``) onto the set; ``(scaled, was_scaled)``."""
    load = np.max(np.abs(u @ rows.T) / bound, axis=-1)
    over = load > 1.0
    scale = np.where(over, 1.0 / np.where(over, load, 1.0), 1.0)
    return u * scale[..., None], over


def _csc(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]):
    """A CSC pattern for COO entries (no duplicates) and the order mapping COO -> CSC data."""
    order = np.lexsort((rows, cols))
    indptr = np.zeros(shape[1] + 1, dtype=np.int64)
    np.add.at(indptr, cols + 1, 1)
    indptr = np.cumsum(indptr)
    data = np.ones(rows.size)
    matrix = sparse.csc_matrix((data, rows[order], indptr), shape=shape)
    return matrix, order


class MPCController:
    """Cluster MPC: ``MPCController(gains, cluster)``; see the module docstring.

    :meth:`step` returns ``(command (n, 2) [v_mps, w_radps], MPCMemory, info)`` with ``info``:
    ``cluster``, ``error`` (E_c), ``mode``, ``solver_status`` (OSQP's status string, or the
    reason for a fallback), ``fallback`` (bool), ``solve_time_s`` (diagnostic, OSQP's own
    measurement; 0 when no QP ran), ``iterations``, ``predicted_cost`` (the true nonlinear
    predicted cost of the applied plan in ``"horizon"``, the QP's model cost in ``"gains"``),
    ``command_unsaturated`` and ``command`` (before/after scaling onto the constraint set),
    ``saturated`` ``(n,)`` bool, ``wheel_speeds_radps`` ``(n, 2)`` [left, right] of the
    command; ``"gains"`` adds ``gains`` ``(n, 3)`` (the chosen ``k_i1..k_i3``), ``"horizon"``
    adds ``plan`` ``(N, n, 2)``, ``nominal`` (``"shifted"`` or ``"kinematic"``),
    ``nominal_cost``, ``step_accepted`` and ``step_size`` (1 for the QP's plan, 1/2..1/8
    after the line search, 0 when the nominal was kept).
    """

    output = "twist"

    def __init__(self, gains: MPCGains | None = None, cluster: ClusterDefinition | None = None):
        from coordinator.cluster import TwoRobotCluster

        self.gains = MPCGains() if gains is None else gains
        self.cluster = TwoRobotCluster() if cluster is None else cluster
        if not isinstance(self.gains, MPCGains):
            raise TypeError("gains must be an MPCGains, got %r" % (type(self.gains).__name__,))
        g = self.gains
        n, n_pose = self.cluster.n_robots, self.cluster.n_pose
        self._n = n
        self._kinematic = KinematicController(
            KinematicGains(
                k=g.k, weights=g.kinematic_weights, min_turn_speed_mps=g.min_turn_speed_mps
            ),
            self.cluster,
        )
        self._k_nominal = self._per_robot(g.k, "k")
        self._k_min = self._per_robot(g.k_min, "k_min")
        self._k_max = self._per_robot(g.k_max, "k_max")
        if g.weights is None:
            mask = np.asarray(self.cluster.angle_mask[:n_pose], dtype=bool)
            q = np.where(mask, g.shape_priority * ANGLE_LENGTH_M**2, g.shape_priority)
            q[:2] = 1.0
        else:
            if len(g.weights) != n_pose:
                raise ConfigError(
                    "weights has %d values; the cluster has %d pose variables %s"
                    % (len(g.weights), n_pose, self.cluster.names[:n_pose])
                )
            q = np.array(g.weights)
        self._q = q
        self._angle = np.asarray(self.cluster.angle_mask[:n_pose], dtype=bool)
        self._rows, self._bound = _constraint_rows(g)
        self._settings = {
            "verbose": False,
            "warm_starting": True,
            "polishing": False,
            "scaling": 0,  # OSQP re-equilibrates on every matrix update from its previous
            # scaling, so a scaled step would depend on the steps before it (purity)
            "rho": _RHO,
            "adaptive_rho": 1,
            "adaptive_rho_interval": 25,
            "max_iter": g.max_iter,
            "eps_abs": g.tolerance,
            "eps_rel": g.tolerance,
            "eps_prim_inf": 1e-5,
            "eps_dual_inf": 1e-5,
            "check_termination": 5,
        }
        if g.time_limit_s is not None:
            self._settings["time_limit"] = g.time_limit_s
        if g.mode == "horizon":
            self._setup_horizon()
        else:
            self._setup_gains()

    def __repr__(self) -> str:
        return "MPCController(%r, %r)" % (self.gains, self.cluster)

    def _per_robot(self, values: tuple[float, ...], name: str) -> np.ndarray:
        k = np.array(values)
        if k.size == 3:
            k = np.tile(k, self._n)
        if k.size != 3 * self._n:
            raise ConfigError(
                "%s has %d values; a cluster of %d robots needs 3 or %d"
                % (name, k.size, self._n, 3 * self._n)
            )
        return k.reshape(self._n, 3)

    def initial_memory(self) -> MPCMemory:
        """Memory for the first step: no previous command, plan or dual solution."""
        return MPCMemory()

    # ---------------------------------------------------------------------------------
    # shared pieces
    def _saturate(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _saturate(u, self._rows, self._bound)

    def _reference_horizon(self, reference: tuple, h: float, steps: int) -> np.ndarray:
        """``c_d`` at ``t + k h``, ``k = 1..steps`` (Taylor), shape ``(steps, n_pose)``."""
        c_d, c_dot, c_ddot = reference
        tau = h * np.arange(1, steps + 1)[:, None]
        return c_d + tau * c_dot + 0.5 * tau * tau * c_ddot

    def _errors(self, c_d: np.ndarray, clusters: np.ndarray) -> np.ndarray:
        """``c_d - c[:n_pose]`` row by row, angles wrapped."""
        err = c_d - clusters[:, : self.cluster.n_pose]
        err[:, self._angle] = wrap_to_pi(err[:, self._angle])
        return err

    def _fallback(self, u_kin_raw, kin_info, status, memory, extra):
        command, over = self._saturate(u_kin_raw)
        info = self._info(kin_info, status, True, 0.0, 0, math.nan, u_kin_raw, command, over)
        info.update(extra)
        new_memory = MPCMemory(command=command, gains=memory.gains)
        return command, new_memory, info

    def _info(self, kin_info, status, fallback, solve_time, iters, cost, raw, command, over):
        return {
            "cluster": kin_info["cluster"],
            "error": kin_info["error"],
            "mode": self.gains.mode,
            "solver_status": status,
            "fallback": fallback,
            "solve_time_s": solve_time,
            "iterations": iters,
            "predicted_cost": cost,
            "command_unsaturated": raw,
            "command": command,
            "saturated": over,
            "wheel_speeds_radps": wheel_speeds_radps(
                command, self.gains.wheel_radius_m, self.gains.wheel_separation_m
            ),
        }

    @staticmethod
    def _load(solver, p_values: np.ndarray, a_values: np.ndarray) -> None:
        """New matrix values (same pattern), loaded before the vectors: were OSQP's scaling
        on, a matrix update would rescale the vectors already loaded (purity)."""
        solver.update(Px=p_values, Ax=a_values)

    def _solve(self, solver, x0, y0):
        solver.update_settings(rho=_RHO)
        solver.warm_start(x=x0, y=y0)
        result = solver.solve(raise_error=False)
        return result, str(result.info.status)

    # ---------------------------------------------------------------------------------
    def step(
        self, memory: MPCMemory, measurement: Any, reference: Any, dt_s: float
    ) -> tuple[np.ndarray, MPCMemory, dict[str, Any]]:
        """One control period: ``(command, memory, info)`` (see the class docstring)."""
        dt = float(dt_s)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError("dt_s must be finite and > 0, got %r" % (dt_s,))
        if not isinstance(memory, MPCMemory):
            raise TypeError("memory must be an MPCMemory, got %r" % (type(memory).__name__,))
        n = self._n
        if memory.command is not None and memory.command.shape != (n, 2):
            raise ValueError("memory.command must have shape (%d, 2)" % n)
        r = as_measurement(measurement, n).r
        ref = reference_arrays(reference, self.cluster.n_pose)
        h = dt if self.gains.dt_s is None else self.gains.dt_s
        u_kin_raw, kin_info = self._kinematic.velocity_command(r, ref)
        if self.gains.mode == "horizon":
            return self._step_horizon(memory, r, ref, h, dt, u_kin_raw, kin_info)
        return self._step_gains(memory, r, ref, h, u_kin_raw, kin_info)

    # ---------------------------------------------------------------------------------
    # mode "gains": the thesis's eq. 6.6 over the kinematic gains
    def _setup_gains(self) -> None:
        n = self._n
        nk = 3 * n
        m_c = self._rows.shape[0]
        iu = np.triu_indices(nk)
        self._g_p_index = iu
        p_pattern, self._g_p_order = _csc(iu[0], iu[1], (nk, nk))
        # constraints: box on the scaled gains (identity), then the twist set per robot
        rows = [np.arange(nk)]
        cols = [np.arange(nk)]
        for i in range(n):
            rr, cc = np.meshgrid(np.arange(m_c), np.arange(3), indexing="ij")
            rows.append(nk + i * m_c + rr.ravel())
            cols.append(3 * i + cc.ravel())
        a_rows, a_cols = np.concatenate(rows), np.concatenate(cols)
        a_pattern, self._g_a_order = _csc(a_rows, a_cols, (nk + n * m_c, nk))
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

    def _step_gains(self, memory, r, ref, h, u_kin_raw, kin_info):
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
        rows_c, bound = self._rows, self._bound
        blocks = np.empty((n, rows_c.shape[0], 3))
        offsets = np.empty((n, rows_c.shape[0]))
        for i in range(n):
            blocks[i] = rows_c @ gs[2 * i : 2 * i + 2, 3 * i : 3 * i + 3]
            offsets[i] = rows_c @ u_lo[2 * i : 2 * i + 2]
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
        if status not in _ACCEPTED:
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

    # ---------------------------------------------------------------------------------
    # mode "horizon": N-step linearised MPC over the twists (one QP per step)
    def _setup_horizon(self) -> None:
        """The horizon QP's sparsity pattern and workspace.

        Variables ``[dr_1 .. dr_N, u_0 .. u_{N-1}]`` (``dr_k = r_k - rbar_k``, 3n each; ``u_k``
        the twists, 2n each).  Rows: the linearised dynamics ``dr_{k+1} - A_k dr_k - B_k u_k
        = -B_k ubar_k`` (equalities, 3n per step), then the twist set per step and robot.
        """
        g = self.gains
        n, steps = self._n, g.horizon
        nr, nu = 3 * n, 2 * n
        m_c = self._rows.shape[0]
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
        p_pattern, self._p_order = _csc(p_rows_a, p_cols_a, (n_var, n_var))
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
        rows, cols, self._a_groups = [], [], []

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
        a_pattern, self._a_order = _csc(a_rows, a_cols, (self._m, n_var))
        self._a_pattern = a_pattern  # the sparsity pattern (its data is overwritten per step)
        self._n_dyn = n_dyn
        self._a_set = np.broadcast_to(self._rows, (steps, n, m_c, 2)).ravel()
        self._bound_all = np.tile(self._bound, steps * n)
        self._n_var = n_var

        # ---- set up once; a representative problem (robots on a 0.25 m circle heading +y,
        # driving at half the limit) fills the pattern: every step replaces all the values
        angle = 2.0 * math.pi * np.arange(n) / n
        r0 = np.zeros(nr)
        r0[0::3] = 0.25 * np.cos(angle)
        r0[1::3] = 0.25 * np.sin(angle)
        r0[2::3] = 0.5 * math.pi
        u_bar = np.tile([0.5 * g.rim_speed_limit_mps, 0.0], (steps, n)).reshape(steps, n, 2)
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
        if q_curv is not None:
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

    def _step_horizon(self, memory, r, ref, h, dt, u_kin_raw, kin_info):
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
        if status not in _ACCEPTED:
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


def build(gains: dict[str, Any], cluster: ClusterDefinition) -> MPCController:
    """Registry builder: ``MPCController(MPCGains(**gains), cluster)`` (ConfigError on bad keys)."""
    return MPCController(MPCGains(**gains), cluster)
