"""Behaviour-based adaptive fuzzy PD controller, BAFC (thesis §3.1-3.3, tables 3.1-3.3).

The cluster PD of :mod:`coordinator.controllers.pd` whose gains a Mamdani fuzzy tuner adapts
every period (eqs 3.3-3.4), with a *priority* input that lets the formation-shape variables
take the actuators first (Fig 3.5)::

    controller = BAFCController(BAFCGains(), TwoRobotCluster())
    memory = controller.initial_memory()
    command, memory, info = controller.step(memory, r, reference.evaluate(t_s), dt_s)

One step, for the measured robots ``r`` and the reference sample ``(c_d, c_dot_d, c_ddot_d)``:

1. ``E_c = c_d - c`` (eq. 3.1, angles wrapped) and ``E_dot`` (eq. 3.2): the (low-pass
   filtered) finite difference, zero on the first step - exactly as :class:`ClusterPD`.
2. Normalisation (the "small triangles" of Fig 3.5): ``e_i = E_i / error_scale_i`` and
   ``r_i = E_dot_i / error_rate_scale_i``, clipped to ``[-1, 1]`` by the fuzzy engine.
3. Priority input (Fig 3.5, max function): every pose variable has a priority *rank*
   (``priority``; 0 = most important).  ``P_i = max |e_j|`` over the variables ``j`` of a
   strictly smaller rank (clipped to 1; ``P_i = 0`` for the top rank).  So while a
   more important variable is far from its reference, ``P_i`` is High for the less important
   ones and table 3.3 drives their ``Delta K`` to NB: their gains drop and the shape is
   restored first.
4. Fuzzy tuning (eqs 3.3-3.4, :mod:`coordinator.controllers.fuzzy`): inputs ``(P_i, e_i, r_i)``;
   ``Delta Kp_i = delta_kp_scale_i * F_3.1(P_i, e_i, r_i)`` and ``Delta Kd_i = delta_kd_scale_i
   * F_3.2(P_i, e_i, r_i)`` with ``F`` in ``[-1, 1]`` (Mamdani min/max, centroid; P Low ->
   table 3.1/3.2, P High -> NB).  Then ``Kp = max(kp_bar + Delta Kp, kp_min)`` and
   ``Kd = clip(kd_bar + Delta Kd, kd_limits)``: Remark 3's stability condition ``Kp > 0``,
   ``I + Kd > 0`` holds by construction (``kp_min > 0``, ``kd_limits`` inside ``(-1, 1)``;
   the default ``kd_limits = (0, 0.9)`` keeps ``Kd`` in the range :class:`PDGains` accepts,
   where the sampled loop is known to be stable).
5. ``c_dot_cmd = [c_dot_d +] Kp E_c + Kd E_dot`` (eq. 3.5, elementwise gains), then the
   thesis's low level, eqs 3.6-3.9 with errata 1 and 7, identical to :class:`ClusterPD`
   (``v_i`` as the projection of the point velocity on the heading, ``Q_id`` falling back to
   ``Q_c`` below ``min_speed_for_heading_mps``).

Steps 1 and 5 are the PD's own code: the step is :func:`coordinator.controllers.pd.pd_law`
given this step's tuned gains (steps 2-4).  With ``delta_kp_scale = delta_kd_scale = 0`` the
controller *is* ClusterPD with ``kp = kp_bar``, ``kd = kd_bar`` (tested bit for bit).  At
zero error and zero error rate the tuner's output is the table's (Z, Z) cell: Z for ``Delta
Kp`` (``Kp = kp_bar``) but NS for ``Delta Kd`` (table 3.2), so ``Kd = kd_bar - delta_kd_scale
/ 3`` at rest (clipped to ``kd_limits``).

How the tables act here.  In this kinematic loop the ideal closed loop is ``(1 + Kd) E' = -Kp
E``, so while an error decays ``E`` and ``E_dot`` have opposite signs: the anti-diagonal of
table 3.1, which is all Z - the tuner leaves ``Kp`` alone on a normal transient.  Table 3.1 is
monotone non-increasing in both ``E`` and ``E_dot`` but *not* sign-symmetric: a growing error
(same signs) raises ``Kp`` for negative errors (``(NB, NB) = PB``) and lowers it for positive
ones (``(PB, PB) = NB``), and a large positive error at rest lowers it (``(PB, Z) = NM``), so
the adaptation depends on the sign convention ``E_c = c_d - c`` (eq. 3.1), which we keep.  The
priority input is what changes the behaviour most: it lowers the target-following gains while
the shape is off, which lowers the peak commands (see :class:`BAFCGains`).

Remark 2 (the fuzzy tuner may run slower than the loop) is not modelled: the gains are
re-tuned every period.  The controller is pure: no clock, no I/O, no logging, no saturation
(the agents scale wheel speeds).  A singular measurement raises
:class:`coordinator.cluster.SingularConfigurationError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from coordinator.cluster import ClusterDefinition, ThreeRobotCluster, TwoRobotCluster
from coordinator.controllers.base import gain_values
from coordinator.controllers.fuzzy import (
    TABLE_3_1,
    TABLE_3_2,
    delta_gain_engine,
    priority_variable,
)
from coordinator.controllers.pd import GAINS as PD_GAINS
from coordinator.controllers.pd import (
    pd_law,
)
from protocol.config import FLOAT, FLOATS, INTS, Field, Schema
from protocol.errors import ConfigError

__all__ = ["GAINS", "BAFCController", "BAFCGains", "BAFCMemory", "build", "default_gains"]

# Defaults for a two-robot cluster (x_c, y_c, Q_c, d_c); see BAFCGains and default_gains.
DEFAULT_KP_BAR = 0.8
DEFAULT_KD_BAR = 0.05
DEFAULT_LENGTH_ERROR_SCALE_M = 0.1
DEFAULT_ANGLE_ERROR_SCALE_RAD = 0.5
DEFAULT_LENGTH_RATE_SCALE_MPS = 0.1
DEFAULT_ANGLE_RATE_SCALE_RADPS = 0.5
DEFAULT_DELTA_KP_FRACTION = 0.5
DEFAULT_DELTA_KD = 0.05
DEFAULT_KP_MIN = 0.05
DEFAULT_KD_LIMITS = (0.0, 0.9)
DEFAULT_PRIORITY_BREAKPOINTS = (0.0, 1.0)


def _two_robot_ranks() -> tuple[int, ...]:
    return default_priority(TwoRobotCluster())


def default_priority(cluster: ClusterDefinition) -> tuple[int, ...]:
    """Priority ranks of the cluster's pose variables (0 = most important).

    Thesis §3.5: the formation shape first, then the cluster heading, then the position
    ("q_c, p_c ... the highest priority among the system states followed by beta_c, Q_c, X_c
    and Y_c sequentially").  Two robots ``(x_c, y_c, Q_c, d_c)``: ``(2, 3, 1, 0)``.  Three
    robots ``(x_c, y_c, Q_c, beta_c, q_c, p_c)``: ``(3, 4, 2, 1, 0, 0)``.  Any other cluster
    (n robots): every shape variable (after ``Q_c``) rank 0, ``Q_c`` 1, ``x_c`` 2, ``y_c`` 3.
    """
    if isinstance(cluster, ThreeRobotCluster):
        return (3, 4, 2, 1, 0, 0)
    return (2, 3, 1) + (0,) * (cluster.n_pose - 3)


def _breakpoints_problem(value: tuple[float, ...]) -> str | None:
    """``priority_breakpoints = (p0, p1)`` needs ``p0 < p1``."""
    p0, p1 = value
    return None if p0 < p1 else "p0 must be < p1, got %r" % ((p0, p1),)


def _kd_limits_problem(value: tuple[float, ...]) -> str | None:
    """``kd_limits = (kd_min, kd_max)`` needs ``kd_min <= kd_max``."""
    lo, hi = value
    return None if lo <= hi else "kd_min must be <= kd_max, got %r" % ((lo, hi),)


def _two_robot_vector(value: float) -> tuple[float, ...]:
    """A per-variable default for the two-robot cluster's 4 pose variables."""
    return (value,) * 4


#: The BAFC's gains, declared once (validation, ``--help``, docs/scenarios.md).  The
#: per-variable defaults here are the two-robot cluster's; :func:`default_gains` is the rule
#: that sizes them (and ``priority``) to a cluster.  The low level is the PD's (its fields).
GAINS = Schema(
    "bafc",
    [
        Field(
            "kp_bar",
            FLOATS,
            _two_robot_vector(DEFAULT_KP_BAR),
            "base proportional gains, one per pose variable (default 0.8 each)",
            unit="1/s",
            greater_than=0.0,
            min_length=1,
        ),
        Field(
            "kd_bar",
            FLOATS,
            _two_robot_vector(DEFAULT_KD_BAR),
            "base derivative gains, inside kd_limits (default 0.05 each)",
            min_length=1,
        ),
        Field(
            "error_scale",
            FLOATS,
            (
                DEFAULT_LENGTH_ERROR_SCALE_M,
                DEFAULT_LENGTH_ERROR_SCALE_M,
                DEFAULT_ANGLE_ERROR_SCALE_RAD,
                DEFAULT_LENGTH_ERROR_SCALE_M,
            ),
            "error counted as 'big' by the tuner, per variable (default 0.1 m, 0.5 rad)",
            unit="m or rad",
            greater_than=0.0,
            min_length=1,
        ),
        Field(
            "error_rate_scale",
            FLOATS,
            (
                DEFAULT_LENGTH_RATE_SCALE_MPS,
                DEFAULT_LENGTH_RATE_SCALE_MPS,
                DEFAULT_ANGLE_RATE_SCALE_RADPS,
                DEFAULT_LENGTH_RATE_SCALE_MPS,
            ),
            "error rate counted as 'big', per variable (default 0.1 m/s, 0.5 rad/s)",
            unit="m/s or rad/s",
            greater_than=0.0,
            min_length=1,
        ),
        Field(
            "delta_kp_scale",
            FLOATS,
            _two_robot_vector(DEFAULT_DELTA_KP_FRACTION * DEFAULT_KP_BAR),
            "largest change of Kp the tuner makes, per variable (default kp_bar / 2)",
            unit="1/s",
            minimum=0.0,
            min_length=1,
        ),
        Field(
            "delta_kd_scale",
            FLOATS,
            _two_robot_vector(DEFAULT_DELTA_KD),
            "largest change of Kd the tuner makes, per variable (default 0.05)",
            minimum=0.0,
            min_length=1,
        ),
        Field(
            "priority",
            INTS,
            None,
            "rank per pose variable, 0 = most important (unset: default_priority)",
            minimum=0,
            min_length=1,
            nullable=True,
        ),
        Field(
            "priority_breakpoints",
            FLOATS,
            DEFAULT_PRIORITY_BREAKPOINTS,
            "(p0, p1) of the P membership functions: Low is 1 up to p0, 0 from p1",
            minimum=0.0,
            maximum=1.0,
            length=2,
            check=_breakpoints_problem,
        ),
        Field(
            "kp_min",
            FLOAT,
            DEFAULT_KP_MIN,
            "floor of the adapted Kp",
            unit="1/s",
            greater_than=0.0,
        ),
        Field(
            "kd_limits",
            FLOATS,
            DEFAULT_KD_LIMITS,
            "(kd_min, kd_max): clip of the adapted Kd, -1 < kd_min <= kd_max < 1",
            greater_than=-1.0,
            less_than=1.0,
            length=2,
            check=_kd_limits_problem,
        ),
        *(
            PD_GAINS.fields[name]
            for name in ("k_low", "feedforward", "derivative_filter_s", "min_speed_for_heading_mps")
        ),
    ],
)

#: the per-variable gains (as many values as ``kp_bar``)
_PER_VARIABLE = (
    "kd_bar",
    "error_scale",
    "error_rate_scale",
    "delta_kp_scale",
    "delta_kd_scale",
    "priority",
)


@dataclass(frozen=True, init=False)
class BAFCGains:
    """Frozen gains of :class:`BAFCController`, validated by the declaration :data:`GAINS`.

    Keyword-only; an unknown keyword or a bad value raises ConfigError naming the key.

    Per pose variable (``n_pose`` values each; the defaults are for two robots, use
    :func:`default_gains` / :func:`build` for other clusters):

    * ``kp_bar`` - base proportional gains ``K_bar_p`` (1/s), > 0.  Default 0.8 (PD's default).
    * ``kd_bar`` - base derivative gains ``K_bar_d``, in ``kd_limits``.  Default 0.05.
    * ``error_scale`` - normalising constants of ``E_c`` (m or rad), > 0: an error of this size
      is fully "big" (NB/PB).  Default 0.1 m for lengths, 0.5 rad for angles.
    * ``error_rate_scale`` - normalising constants of ``E_dot`` (m/s or rad/s), > 0.  Default
      0.1 m/s, 0.5 rad/s (about ``kp_bar * error_scale``: the rate a "big" error decays at).
    * ``delta_kp_scale`` - ``Delta Kp`` at the output's extreme (PB = +1), >= 0 (1/s).
      Default ``0.5 kp_bar`` (0.4): ``Kp`` adapts within ``[0.4, 1.2]``.
    * ``delta_kd_scale`` - the same for ``Delta Kd``, >= 0.  Default 0.05: ``Kd`` within
      ``[0, 0.1]`` (clipped at 0).
    * ``priority`` - integer rank per variable, 0 = most important (see
      :func:`default_priority`).  Equal ranks do not suppress each other; all equal disables
      the priority behaviour.

    Scalars:

    * ``priority_breakpoints = (p0, p1)`` - the P membership functions (Fig 3.4): Low is 1 up
      to ``p0`` and 0 from ``p1``, High the complement; ``0 <= p0 < p1 <= 1``.  Default (0, 1).
    * ``kp_min`` - floor of the adapted ``Kp`` (1/s), > 0.  Default 0.05.
    * ``kd_limits = (kd_min, kd_max)`` - clip of the adapted ``Kd``, ``-1 < kd_min <= kd_max <
      1`` (Remark 3 needs ``1 + Kd > 0``; ``kd < 1`` is PD's sampled-loop bound).  Default
      (0, 0.9).
    * ``k_low``, ``feedforward``, ``derivative_filter_s``, ``min_speed_for_heading_mps`` - as in
      :class:`~coordinator.controllers.pd.PDGains` (same defaults and checks).

    How the defaults were chosen (ideal unicycles at 25 ms, tests/coordinator/test_bafc.py):
    ``kp_bar``, ``kd_bar`` and the low level equal PD's defaults, so that BAFC and PD differ
    only by the tuner.  The error scales make the thesis start's errors (0.2 m in ``x_c``,
    0.15 m in ``d_c``) "big" and a 3.3 cm error NS; the rate scales are about
    ``kp_bar * error_scale``.  ``delta_kp_scale = kp_bar / 2`` keeps ``Kp`` within +-50 % of
    ``kp_bar``, well away from 0 (``kp_bar / 4`` and ``3 kp_bar / 4`` were also tried: the
    peak-command reduction grows with it, and so does the slowdown of ``x_c``, ``y_c``);
    halving or doubling the error scales changed the thesis start's peak by less than 2 %.
    Measured from the thesis start on the line ``x_c = 0.3, y_c = 0.1 t, d_c = 0.25`` with
    robot 2 held still over 1-3 s: peak wheel speed 9.0 rad/s (PD 10.7), ``d_c`` and ``Q_c``
    IAE 0.27 / 1.29 (PD 0.24 / 1.41); three robots, robots 2 and 3 held over 4-8 s: peak
    12.7 rad/s (PD 16.3), ``q_c``, ``p_c`` IAE 0.91, 0.94 (PD 1.31, 1.34), at the cost of
    slower ``x_c``, ``y_c``.  From other starts (robots facing the wrong way, ahead of the
    reference) the peak can be higher than PD's.
    """

    kp_bar: tuple[float, ...]
    kd_bar: tuple[float, ...]
    error_scale: tuple[float, ...]
    error_rate_scale: tuple[float, ...]
    delta_kp_scale: tuple[float, ...]
    delta_kd_scale: tuple[float, ...]
    priority: tuple[int, ...]
    priority_breakpoints: tuple[float, float]
    kp_min: float
    kd_limits: tuple[float, float]
    k_low: tuple[float, float]
    feedforward: bool
    derivative_filter_s: float
    min_speed_for_heading_mps: float

    def __init__(self, **gains: Any) -> None:
        values = gain_values(GAINS, gains)
        n = len(values["kp_bar"])
        if values["priority"] is None:
            if n != 4:
                raise ConfigError(
                    "priority has no default for %d pose variables: give it (or use "
                    "coordinator.controllers.bafc.default_gains(cluster))" % n
                )
            values["priority"] = _two_robot_ranks()
        for name in _PER_VARIABLE:
            if len(values[name]) != n:
                raise ConfigError(
                    "%s must have as many values as kp_bar (%d, one per pose variable), got %d"
                    % (name, n, len(values[name]))
                )
        kd_lo, kd_hi = values["kd_limits"]
        if not all(kd_lo <= v <= kd_hi for v in values["kd_bar"]):
            raise ConfigError(
                "kd_bar must lie in kd_limits %r, got %r" % ((kd_lo, kd_hi), values["kd_bar"])
            )
        for name, value in values.items():
            object.__setattr__(self, name, value)


def default_gains(cluster: ClusterDefinition) -> dict[str, Any]:
    """The per-variable defaults of :class:`BAFCGains` sized to ``cluster`` (a dict of keywords).

    Lengths get the length scales (m, m/s), angles (``cluster.angle_mask``) the angle scales
    (rad, rad/s); ``priority`` is :func:`default_priority`.
    """
    n = cluster.n_pose
    angles = np.asarray(cluster.angle_mask[:n], dtype=bool)
    error_scale = np.where(angles, DEFAULT_ANGLE_ERROR_SCALE_RAD, DEFAULT_LENGTH_ERROR_SCALE_M)
    rate_scale = np.where(angles, DEFAULT_ANGLE_RATE_SCALE_RADPS, DEFAULT_LENGTH_RATE_SCALE_MPS)
    return {
        "kp_bar": (DEFAULT_KP_BAR,) * n,
        "kd_bar": (DEFAULT_KD_BAR,) * n,
        "error_scale": tuple(error_scale.tolist()),
        "error_rate_scale": tuple(rate_scale.tolist()),
        "delta_kp_scale": (DEFAULT_DELTA_KP_FRACTION * DEFAULT_KP_BAR,) * n,
        "delta_kd_scale": (DEFAULT_DELTA_KD,) * n,
        "priority": default_priority(cluster),
    }


@dataclass(frozen=True)
class BAFCMemory:
    """Controller state between steps (immutable): the previous ``E_c`` and filtered ``E_dot``.

    Tuples of ``n_pose`` floats; both None before the first step.
    """

    error: tuple[float, ...] | None = None
    error_rate: tuple[float, ...] | None = None


class BAFCController:
    """Thesis §3.1-3.3 behaviour-based adaptive fuzzy PD + the low-level unicycle controller.

    ``output = "twist"``: commands are ``[v_mps, w_radps]`` per robot.

    ``BAFCController(gains, cluster)``: ``gains`` a :class:`BAFCGains` (default
    ``BAFCGains()``), ``cluster`` a :class:`coordinator.cluster.ClusterDefinition` (default
    ``TwoRobotCluster()``); the gains must have ``cluster.n_pose`` values per variable.  See
    the module docstring for the algorithm.
    """

    output = "twist"

    def __init__(self, gains: BAFCGains | None = None, cluster: ClusterDefinition | None = None):
        self.gains = BAFCGains() if gains is None else gains
        self.cluster = TwoRobotCluster() if cluster is None else cluster
        if not isinstance(self.gains, BAFCGains):
            raise TypeError("gains must be a BAFCGains, got %r" % (type(self.gains).__name__,))
        n_pose = self.cluster.n_pose
        if len(self.gains.kp_bar) != n_pose:
            raise ValueError(
                "kp_bar has %d values but the cluster has %d pose variables %s"
                % (len(self.gains.kp_bar), n_pose, self.cluster.names[:n_pose])
            )
        g = self.gains
        self._kp_bar = np.array(g.kp_bar)
        self._kd_bar = np.array(g.kd_bar)
        self._inv_error_scale = 1.0 / np.array(g.error_scale)
        self._inv_rate_scale = 1.0 / np.array(g.error_rate_scale)
        self._delta_kp_scale = np.array(g.delta_kp_scale)
        self._delta_kd_scale = np.array(g.delta_kd_scale)
        ranks = np.array(g.priority)
        #: higher[i, j]: variable j has priority over variable i
        self._higher = ranks[None, :] < ranks[:, None]
        self._pose_angles = np.array(self.cluster.angle_mask[:n_pose], dtype=bool)
        p_var = priority_variable(*g.priority_breakpoints)
        self._kp_engine = delta_gain_engine(TABLE_3_1, p_var)
        # same input variables (P, E, E_dot) in both: one fuzzify serves both infers
        self._kd_engine = delta_gain_engine(TABLE_3_2, p_var)

    def __repr__(self) -> str:
        return "BAFCController(%r, %r)" % (self.gains, self.cluster)

    def initial_memory(self) -> BAFCMemory:
        """Memory for the first step (no previous error: ``E_dot`` starts at zero)."""
        return BAFCMemory()

    def priority_input(self, normalised_error: np.ndarray) -> np.ndarray:
        """``P_i = min(1, max |e_j|)`` over the variables ``j`` ranked above ``i`` (0 if none)."""
        magnitude = np.minimum(np.abs(np.asarray(normalised_error, dtype=float)), 1.0)
        return np.where(self._higher, magnitude[None, :], 0.0).max(axis=1)

    def adapted_gains(
        self, error: np.ndarray, error_rate: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(kp, kd, delta_kp, delta_kd, priority)`` for ``E_c`` and ``E_dot`` (eqs 3.3-3.4)."""
        e_n = np.asarray(error, dtype=float) * self._inv_error_scale
        r_n = np.asarray(error_rate, dtype=float) * self._inv_rate_scale
        priority = self.priority_input(e_n)
        fuzzified = self._kp_engine.fuzzify(priority, e_n, r_n)
        delta_kp = self._delta_kp_scale * self._kp_engine.infer(fuzzified)
        delta_kd = self._delta_kd_scale * self._kd_engine.infer(fuzzified)
        kp = np.maximum(self._kp_bar + delta_kp, self.gains.kp_min)
        kd = np.clip(self._kd_bar + delta_kd, *self.gains.kd_limits)
        return kp, kd, delta_kp, delta_kd, priority

    def step(
        self, memory: BAFCMemory, measurement: Any, reference: Any, dt_s: float
    ) -> tuple[np.ndarray, BAFCMemory, dict[str, Any]]:
        """One control period (same arguments and command as :meth:`ClusterPD.step`): the PD's
        law, :func:`coordinator.controllers.pd.pd_law`, with this step's fuzzy-tuned gains.

        Returns ``(command, memory, info)``: ``command`` ``(n_robots, 2)`` of ``[v_mps,
        w_radps]``; ``info`` with ``cluster`` (c), ``error`` (E_c), ``error_rate`` (E_dot),
        ``kp``, ``kd`` (the adapted gains), ``delta_kp``, ``delta_kd``, ``priority`` (P),
        ``c_dot_cmd``, and the low-level values of ClusterPD: ``point_velocity`` ``(n, 2)``,
        ``q_desired``, ``heading_fallback``, ``e3``, ``e4`` ``(n,)``.
        """
        return pd_law(
            self.cluster,
            self.gains,
            self._pose_angles,
            self._tuned_gains,
            BAFCMemory,
            memory,
            measurement,
            reference,
            dt_s,
        )

    def _tuned_gains(
        self, error: np.ndarray, error_rate: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """This step's fuzzy-tuned ``(kp, kd, info)`` for :func:`~.pd.pd_law` (eqs 3.3-3.4)."""
        kp, kd, delta_kp, delta_kd, priority = self.adapted_gains(error, error_rate)
        info = {"kp": kp, "kd": kd, "delta_kp": delta_kp, "delta_kd": delta_kd}
        info["priority"] = priority
        return kp, kd, info


def build(gains: dict[str, Any], cluster: ClusterDefinition) -> BAFCController:
    """Registry builder: :class:`BAFCController` from keyword gains, defaults sized to ``cluster``.

    Keys not in ``gains`` take :func:`default_gains` ``(cluster)``; ``gains`` is not modified.
    Raises ConfigError for unknown keys or bad values (ValueError for a size mismatch).
    """
    merged = {**default_gains(cluster), **dict(gains)}
    return BAFCController(BAFCGains(**merged), cluster)
