"""What both cluster MPCs share (thesis ch. 6): settings, memory, wheel limits, OSQP.

The two controllers of :mod:`coordinator.controllers.mpc` - :class:`~.gains.GainTuningMPC`
(``mode = "gains"``, the thesis's one-step gain-tuning MPC) and :class:`~.horizon.HorizonMPC`
(``mode = "horizon"``, the default, an N-step MPC over the twists) - are subclasses of
:class:`MPCController` here, which holds what they have in common: the settings
(:class:`MPCGains`, one table for both modes), the memory (:class:`MPCMemory`), the wheel-speed
constraint set (the diamond or the polygon inside the ellipse, :func:`constraint_rows`) and the
scaling onto it (:func:`saturate`), the CSC patterns of the QPs (:func:`csc_pattern`), the
OSQP settings and solve, the kinematic controller (fallback, seed and law) and the fallback.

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
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import scipy.sparse as sparse

from coordinator.cluster import ClusterDefinition
from coordinator.controllers.base import as_measurement, gain_values, reference_arrays, renamed
from coordinator.controllers.kinematic import GAINS as KINEMATIC_GAINS
from coordinator.controllers.kinematic import KinematicController, KinematicGains
from coordinator.dynamics import RobotParams
from protocol import ev3
from protocol.config import FLOAT, FLOATS, INT, STR, Field, Schema
from protocol.errors import ConfigError
from protocol.mathutil import wrap_to_pi

if TYPE_CHECKING:
    from coordinator.safety import RobotGeometry

__all__ = [
    "ACCEPTED",
    "GAINS",
    "MPCController",
    "MPCGains",
    "MPCMemory",
    "ROBOT_KEYS",
    "constraint_rows",
    "constraint_set",
    "csc_pattern",
    "saturate",
    "wheel_speeds_radps",
]

MODES = ("gains", "horizon")
CONSTRAINTS = ("diamond", "ellipse")
MAX_HORIZON = 20

#: sides of the polygon imposed for ``constraint="ellipse"`` (inscribed in the ellipse)
ELLIPSE_SIDES = 16
#: length (m) that converts an angle error into a comparable length in the default weights
ANGLE_LENGTH_M = 0.25
#: OSQP's initial penalty, reset every step (purity)
_RHO = 0.1
#: the OSQP statuses whose solution a step uses (any other: the fallback)
ACCEPTED = ("solved",)

#: the gains each robot's own model gives (:meth:`MPCController.with_robots`), unless set
ROBOT_KEYS = ("max_wheel_speed_radps", "wheel_radius_m", "wheel_separation_m")

DEFAULT_K_MIN = (0.05, 1.0, 0.05)
DEFAULT_K_MAX = (10.0, 200.0, 40.0)


def _weights_problem(value: tuple[float, ...] | None) -> str | None:
    if value is not None and not any(w > 0.0 for w in value):
        return "must not all be zero, got %r" % (value,)
    return None


def _twist_weight(name: str, default: tuple[float, ...], doc: str) -> Field:
    """A weight on ``(v, w)``: one number for both or a pair (s^2/m^2, s^2/rad^2), >= 0."""
    return Field(
        name,
        FLOATS,
        default,
        doc + " of (v, w): one number for both or a pair",
        unit="s^2/m^2, s^2/rad^2",
        minimum=0.0,
        min_length=1,
        max_length=2,
    )


#: the weights on ``(v, w)`` that take one number for both
_TWIST_WEIGHTS = ("rate_weight", "input_weight", "trust_weight")
_K = KINEMATIC_GAINS.fields["k"]

#: The MPC's settings (both modes), declared once (validation, ``--help``,
#: docs/scenarios.md); the kinematic ones are the kinematic controller's fields.
GAINS = Schema(
    "mpc",
    [
        Field(
            "mode",
            STR,
            "horizon",
            "the N-step twist MPC (horizon) or the thesis's gain-tuning MPC (gains)",
            choices=MODES,
        ),
        Field("horizon", INT, 20, "N, the prediction steps", minimum=1, maximum=MAX_HORIZON),
        Field(
            "dt_s",
            FLOAT,
            0.1,
            "prediction step (unset: the control period)",
            unit="s",
            greater_than=0.0,
            nullable=True,
        ),
        Field(
            "max_wheel_speed_radps",
            FLOAT,
            ev3.MAX_WHEEL_SPEED_RADPS,
            "wheel-speed limit of the constraint set (set: for every robot; unset: each "
            "robot's own from its info, this default until it reports)",
            unit="rad/s",
            greater_than=0.0,
        ),
        # the geometry: the rigid-body declaration's fields (coordinator.dynamics)
        RobotParams.SCHEMA.fields["wheel_radius_m"],
        RobotParams.SCHEMA.fields["wheel_separation_m"],
        Field(
            "constraint",
            STR,
            "diamond",
            "wheel-limit set: the exact diamond or the polygon inside the ellipse",
            choices=CONSTRAINTS,
        ),
        Field(
            "weights",
            FLOATS,
            None,
            "diagonal of Q on the pose errors, not all 0 (unset: the shape_priority rule)",
            unit="1/m^2 or 1/rad^2",
            minimum=0.0,
            min_length=1,
            nullable=True,
            check=_weights_problem,
        ),
        Field(
            "shape_priority",
            FLOAT,
            4.0,
            "default weight of the formation variables (the centre's is 1)",
            greater_than=0.0,
        ),
        Field(
            "terminal_weight",
            FLOAT,
            10.0,
            "factor on the last stage's cost (horizon mode)",
            greater_than=0.0,
        ),
        Field(
            "heading_weight",
            FLOAT,
            0.1,
            "weight of the heading errors theta_ie (gains mode)",
            unit="1/rad^2",
            minimum=0.0,
        ),
        _twist_weight("rate_weight", (0.2, 0.002), "weights on the change between steps"),
        _twist_weight("input_weight", (0.0, 0.0), "weights on the deviation from the reference"),
        _twist_weight("trust_weight", (0.05, 0.0005), "weights on the deviation from the nominal"),
        renamed(_K, "k", doc="nominal kinematic gains (k_i1, k_i2, k_i3): 3 shared or 3 per robot"),
        renamed(
            _K,
            "k_min",
            default=DEFAULT_K_MIN,
            doc="gains mode: lower bounds of k (3 shared or 3 per robot), <= k_max",
        ),
        renamed(
            _K,
            "k_max",
            default=DEFAULT_K_MAX,
            doc="gains mode: upper bounds of k (3 shared or 3 per robot), >= k_min",
        ),
        renamed(KINEMATIC_GAINS.fields["weights"], "kinematic_weights"),
        KINEMATIC_GAINS.fields["min_turn_speed_mps"],
        Field("max_iter", INT, 400, "OSQP's iteration limit", minimum=1),
        Field("tolerance", FLOAT, 1e-4, "OSQP's absolute and relative tolerance", greater_than=0.0),
        Field(
            "time_limit_s",
            FLOAT,
            None,
            "OSQP's wall-clock limit per solve (unset: none; makes steps machine-dependent)",
            unit="s",
            greater_than=0.0,
            nullable=True,
        ),
    ],
)


@dataclass(frozen=True, init=False)
class MPCGains:
    """Frozen settings of both MPCs, validated by the declaration :data:`GAINS`.

    Keyword-only; an unknown keyword or a bad value raises ConfigError naming the key.

    Problem:

    * ``mode`` - ``"horizon"`` (default; N-step twist MPC, :mod:`.horizon`) or ``"gains"``
      (the thesis's gain-tuning MPC, :mod:`.gains`).
    * ``horizon`` - N, prediction steps, integer 1..20; default 20.  The thesis experiment
      is ``mode="gains", horizon=1``.
    * ``dt_s`` - prediction step (s, > 0), default 0.1 (a 2 s horizon; see
      :mod:`coordinator.controllers.mpc.horizon`), or None: the control period passed to
      :meth:`~MPCController.step`.
    * ``max_wheel_speed_radps`` (default 15, the agents' default), ``wheel_radius_m`` (0.028),
      ``wheel_separation_m`` (0.118): the wheel-speed limit and the EV3 geometry, for every
      robot; :meth:`MPCController.with_robots` takes each robot's own values instead, except
      for those of these three keys that were given (``given``).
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
      (default 0.05) - see :mod:`coordinator.controllers.kinematic`.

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
    #: the keys given to the constructor (not a field: equal gains compare equal)
    given: ClassVar[frozenset[str]] = frozenset()

    def __init__(self, **gains: Any) -> None:
        values = gain_values(GAINS, gains, scalars=_TWIST_WEIGHTS)
        for name in _TWIST_WEIGHTS:
            if len(values[name]) == 1:
                values[name] = values[name] * 2
        k_lo, k_hi = values["k_min"], values["k_max"]
        if len(k_lo) != len(k_hi) or any(lo > hi for lo, hi in zip(k_lo, k_hi)):
            raise ConfigError(
                "k_min and k_max must have the same length with k_min <= k_max, got %r, %r"
                % (k_lo, k_hi)
            )
        for name, value in values.items():
            object.__setattr__(self, name, value)
        object.__setattr__(self, "given", frozenset(gains))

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
    command: Any,
    wheel_radius_m: float = ev3.WHEEL_RADIUS_M,
    wheel_separation_m: float = ev3.WHEEL_SEPARATION_M,
) -> np.ndarray:
    """``(n, 2)`` wheel speeds ``[left, right]`` (rad/s) of twists ``(n, 2)`` ``[v, w]``."""
    command = np.asarray(command, dtype=float)
    half = 0.5 * wheel_separation_m * command[:, 1]
    return np.column_stack((command[:, 0] - half, command[:, 0] + half)) / wheel_radius_m


def constraint_rows(gains: MPCGains) -> tuple[np.ndarray, np.ndarray]:
    """``(rows (m, 2), bound (m,))``: the twist set ``|rows @ [v, w]| <= bound`` per robot."""
    return constraint_set(gains.constraint, gains.rim_speed_limit_mps, gains.half_separation_m)


def constraint_set(constraint: str, alpha: float, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """``(rows (m, 2), bound (m,))`` of the twist set ``|rows @ [v, w]| <= bound`` of a robot
    with rim speed limit ``alpha`` (m/s) and half wheel separation ``theta`` (m):
    ``constraint`` ``"diamond"`` (exact) or ``"ellipse"`` (the inscribed polygon)."""
    if constraint == "diamond":
        return np.array([[1.0, theta], [1.0, -theta]]), np.array([alpha, alpha])
    a_v = alpha / math.sqrt(2.0)
    a_w = alpha / (math.sqrt(2.0) * theta)
    half = ELLIPSE_SIDES // 2
    normal = (np.arange(half) + 0.5) * (2.0 * math.pi / ELLIPSE_SIDES)
    rows = np.column_stack((np.cos(normal) / a_v, np.sin(normal) / a_w))
    return rows, np.full(half, math.cos(math.pi / ELLIPSE_SIDES))


def saturate(u: np.ndarray, rows: np.ndarray, bound: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scale each twist of ``u`` (``(..., 2)``) onto the set; ``(scaled, was_scaled)``.

    ``rows`` ``(m, 2)`` and ``bound`` ``(m,)``: one set for every twist; or ``rows``
    ``(n, m, 2)`` and ``bound`` ``(n, m)``: robot ``i``'s set for ``u[..., i, :]``."""
    if rows.ndim == 3:
        load = np.max(np.abs(np.einsum("...ik,imk->...im", u, rows)) / bound, axis=-1)
    else:
        load = np.max(np.abs(u @ rows.T) / bound, axis=-1)
    over = load > 1.0
    scale = np.where(over, 1.0 / np.where(over, load, 1.0), 1.0)
    return u * scale[..., None], over


def csc_pattern(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]):
    """A CSC pattern for COO entries (no duplicates) and the order mapping COO -> CSC data."""
    order = np.lexsort((rows, cols))
    indptr = np.zeros(shape[1] + 1, dtype=np.int64)
    np.add.at(indptr, cols + 1, 1)
    indptr = np.cumsum(indptr)
    data = np.ones(rows.size)
    matrix = sparse.csc_matrix((data, rows[order], indptr), shape=shape)
    return matrix, order


class MPCController:
    """The base of both cluster MPCs: ``GainTuningMPC(gains, cluster)``, ``HorizonMPC(gains,
    cluster)`` (or ``make_mpc(gains, cluster)``, which picks the class of ``gains.mode``).

    ``gains`` an :class:`MPCGains` whose ``mode`` is the subclass's :attr:`mode` (default: the
    defaults with that mode), ``cluster`` a :class:`~coordinator.cluster.ClusterDefinition`
    (default ``TwoRobotCluster()``).  A subclass sets :attr:`mode` and implements ``_setup``
    (its QP workspace, called once by the constructor) and ``_step`` (the step after the
    shared input checks and the kinematic command).
    """

    output = "twist"
    #: the :attr:`MPCGains.mode` a subclass runs
    mode: ClassVar[str] = ""

    def __init__(
        self,
        gains: MPCGains | None = None,
        cluster: ClusterDefinition | None = None,
        robots: Sequence[RobotGeometry] | None = None,
    ):
        from coordinator.cluster import TwoRobotCluster

        if not self.mode:
            raise TypeError(
                "MPCController is the base of GainTuningMPC and HorizonMPC; "
                "coordinator.controllers.mpc.make_mpc(gains, cluster) builds the one of gains.mode"
            )
        self.gains = MPCGains(mode=self.mode) if gains is None else gains
        self.cluster = TwoRobotCluster() if cluster is None else cluster
        if not isinstance(self.gains, MPCGains):
            raise TypeError("gains must be an MPCGains, got %r" % (type(self.gains).__name__,))
        if self.gains.mode != self.mode:
            raise ValueError(
                "%s runs mode %r, the gains have mode %r (make_mpc picks the class)"
                % (type(self).__name__, self.mode, self.gains.mode)
            )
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
        self.robots = None if robots is None else tuple(robots)
        self._set_robot_limits()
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
        self._setup()

    def __repr__(self) -> str:
        if self.robots is None:
            return "%s(%r, %r)" % (type(self).__name__, self.gains, self.cluster)
        return "%s(%r, %r, robots=%r)" % (
            type(self).__name__,
            self.gains,
            self.cluster,
            self.robots,
        )

    def _set_robot_limits(self) -> None:
        """Each robot's wheel limit and geometry: ``wheel_radius_m``, ``wheel_separation_m``
        and ``max_wheel_speed_radps`` ``(n,)`` arrays, from ``robots`` for the
        :data:`ROBOT_KEYS` the gains were not given, else the gains'; the twist set
        ``_rows``/``_bound``, one ``(m, 2)``/``(m,)`` set when every robot has the same
        (the arithmetic of a controller without robots, bit for bit), else ``(n, m, 2)``/
        ``(n, m)``; ``_rows_n``/``_bound_n`` the per-robot views either way."""
        g, n = self.gains, self._n
        values = {key: [float(getattr(g, key))] * n for key in ROBOT_KEYS}
        if self.robots is not None:
            if len(self.robots) != n:
                raise ValueError(
                    "robots has %d entries; the cluster has %d robots" % (len(self.robots), n)
                )
            for key in ROBOT_KEYS:
                if key not in g.given:
                    values[key] = [float(getattr(robot, key)) for robot in self.robots]
        self.wheel_radius_m = np.array(values["wheel_radius_m"])
        self.wheel_separation_m = np.array(values["wheel_separation_m"])
        self.max_wheel_speed_radps = np.array(values["max_wheel_speed_radps"])
        models = set(zip(*(values[key] for key in ROBOT_KEYS)))
        if len(models) == 1:
            ((speed, radius, separation),) = models
            self._rows, self._bound = constraint_set(g.constraint, speed * radius, 0.5 * separation)
            self._rows_n = np.broadcast_to(self._rows, (n,) + self._rows.shape)
            self._bound_n = np.broadcast_to(self._bound, (n,) + self._bound.shape)
        else:
            sets = [
                constraint_set(g.constraint, speed * radius, 0.5 * separation)
                for speed, radius, separation in zip(*(values[key] for key in ROBOT_KEYS))
            ]
            self._rows = self._rows_n = np.array([rows for rows, _ in sets])
            self._bound = self._bound_n = np.array([bound for _, bound in sets])
        self._uniform_wheels = (
            len({(r, b) for r, b in zip(values["wheel_radius_m"], values["wheel_separation_m"])})
            == 1
        )

    def with_robots(self, robots: Sequence[RobotGeometry]) -> MPCController:
        """The same MPC (gains, cluster) using each robot's own wheel-speed limit, wheel
        radius and separation (``robots``: one :class:`~coordinator.safety.RobotGeometry`
        per robot, in cluster order, e.g. from the robots' infos) for the
        :data:`ROBOT_KEYS` the gains were not given: gains the user set win.  Its memory is
        this controller's (same shapes): a caller may keep stepping with it."""
        return type(self)(self.gains, self.cluster, robots)

    def _setup(self) -> None:
        """Build the mode's QP workspace (once, from the constructor)."""
        raise NotImplementedError

    def _step(
        self,
        memory: MPCMemory,
        r: np.ndarray,
        ref: tuple[np.ndarray, np.ndarray, np.ndarray],
        h: float,
        dt: float,
        u_kin_raw: np.ndarray,
        kin_info: dict[str, Any],
    ) -> tuple[np.ndarray, MPCMemory, dict[str, Any]]:
        """The mode's step: ``memory``, robot vector ``r`` (m, rad), reference sample ``ref``,
        prediction step ``h`` (s), control period ``dt`` (s) and the kinematic controller's
        unsaturated command ``u_kin_raw`` ``(n, 2)`` with its info; returns ``(command,
        memory, info)``."""
        raise NotImplementedError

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
        return saturate(u, self._rows, self._bound)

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
            "wheel_speeds_radps": self._wheel_speeds(command),
        }

    def _wheel_speeds(self, command: np.ndarray) -> np.ndarray:
        """:func:`wheel_speeds_radps` of ``command`` ``(n, 2)`` with each robot's wheels."""
        if self._uniform_wheels:
            return wheel_speeds_radps(
                command, float(self.wheel_radius_m[0]), float(self.wheel_separation_m[0])
            )
        command = np.asarray(command, dtype=float)
        half = 0.5 * self.wheel_separation_m * command[:, 1]
        wheels = np.column_stack((command[:, 0] - half, command[:, 0] + half))
        return wheels / self.wheel_radius_m[:, None]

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
        """One control period: ``(command, memory, info)``.

        ``memory`` from :meth:`initial_memory` or the previous step, ``measurement`` the
        robot vector ``r`` (m, rad; or a Measurement), ``reference`` ``(c_d, c_dot_d,
        c_ddot_d)``, ``dt_s`` the period (s, > 0).  ``command`` ``(n, 2)`` ``[v_mps,
        w_radps]``, inside the wheel limits; ``info``: ``cluster``, ``error`` (E_c),
        ``mode``, ``solver_status`` (OSQP's status string, or the reason for a fallback),
        ``fallback`` (bool), ``solve_time_s`` (diagnostic, OSQP's own measurement; 0 when no
        QP ran), ``iterations``, ``predicted_cost``, ``command_unsaturated`` and ``command``
        (before/after scaling onto the constraint set), ``saturated`` ``(n,)`` bool,
        ``wheel_speeds_radps`` ``(n, 2)`` [left, right] of the command; each mode adds its
        own (see its class).
        """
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
        return self._step(memory, r, ref, h, dt, u_kin_raw, kin_info)
