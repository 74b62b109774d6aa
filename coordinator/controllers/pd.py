"""Cluster-space PD controller with the thesis's low-level robot controller (thesis §3.1).

The thesis's classical controller (eqs 3.1-3.9, with errata 1 and 7 of docs/architecture.md
§16 applied), and the reference implementation of the controller interface every
clusterspace controller follows::

    controller = ClusterPD(PDGains(), TwoRobotCluster())
    memory = controller.initial_memory()
    command, memory, info = controller.step(memory, r, reference.evaluate(t_s), dt_s)

One step, for the measured robot vector ``r`` and the reference sample
``(c_d, c_dot_d, c_ddot_d)``:

1. ``c = f(r)``; ``E_c = c_d - c[:n_pose]`` with angle errors wrapped to (-pi, pi] (eq. 3.1).
2. ``E_dot``: finite difference of ``E_c`` over ``dt_s`` (angle differences wrapped), through a
   first-order low-pass filter of time constant ``derivative_filter_s``; zero on the first step
   (eq. 3.2).
3. ``c_dot_cmd = [c_dot_d +] Kp E_c + Kd E_dot`` (eq. 3.5; the feed-forward ``c_dot_d`` is our
   addition, on by default - see :class:`PDGains`).
4. Robot point velocities ``[dx_i, dy_i] = J^-1 c_dot_cmd`` (eq. 3.6 with erratum 1:
   :meth:`coordinator.cluster.ClusterDefinition.point_velocities`).
5. Low level (eqs 3.7-3.9, with ``atan2`` for eq. 3.8, erratum 7)::

       E_i1 = dx_i,  E_i2 = dy_i
       Q_id = atan2(E_i2, E_i1)      (= Q_c when |(dx_i, dy_i)| < min_speed_for_heading_mps)
       E_i3 = wrap(Q_c - Q_id),  E_i4 = wrap(Q_id - q_i)
       v_i  = sqrt(E_i1**2 + E_i2**2) cos(E_i4)               [m/s]
       w_i  = k1 E_i3 + k2 E_i4                               [rad/s]

   ``v_i`` is computed as ``E_i1 cos q_i + E_i2 sin q_i`` (the point velocity projected on the
   robot heading), which equals eq. 3.9 whenever ``Q_id = atan2(E_i2, E_i1)``; in the fallback
   (``Q_id = Q_c``) the literal ``|E| cos(Q_c - q_i)`` would always drive forward, whatever the
   sign of the error, and hover at ``|E_c| ~ min_speed_for_heading_mps / Kp``.

How we read eq. 3.9's ``k1 E_i3`` term: ``E_i3 = Q_c - Q_id`` does not contain the robot's
heading, so it is not a feedback term but a *bias* on the turn rate.  For a fixed ``Q_id`` the
heading loop ``q_i' = k1 (Q_c - Q_id) + k2 (Q_id - q_i)`` settles at
``q_i = Q_id + (k1/k2)(Q_c - Q_id)``: the robot heading is pulled from the direction it must
move in (``Q_id``) toward the cluster heading ``Q_c`` by the fraction ``k1/k2``.  It vanishes
when the robot moves along the cluster heading (every straight-line reference in steady
state), and otherwise costs tracking (``v`` shrinks by ``cos`` of the offset and the robot
moves off ``Q_id``, which the cluster loop then corrects).  For ``k1/k2 >= 1/2`` the offset can
reach 90 degrees (``Q_id`` opposite to ``Q_c``) and the robot stalls, so
:class:`PDGains` requires ``0 <= k1 < k2 / 2``.  (The paper's version, eq. 21 ``u_i2 = k_i E_i3``
alone, never looks at ``q_i`` and cannot steer a robot; the thesis's added ``k2 E_i4`` term is
the actual heading feedback.)  ``E_i3`` wraps at ``Q_id = Q_c + pi`` (jump of ``2 pi k1`` in
``w``), one more reason to keep ``k1`` small.  ``Q_c`` here is the *measured* cluster heading,
as in the thesis.

The controller is a pure function of its arguments: no clock, no I/O.  No saturation is
applied: the agent scales the wheel speeds (diamond limit).  A singular measurement (robots
closer than the cluster's ``min_spacing_m``) raises
:class:`coordinator.cluster.SingularConfigurationError`; the runtime must stop the robots.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from coordinator.cluster import ClusterDefinition, TwoRobotCluster
from coordinator.controllers.base import as_measurement, gain_values, reference_arrays
from protocol.config import BOOL, FLOAT, FLOATS, Field, Schema
from protocol.errors import ConfigError
from protocol.mathutil import wrap_to_pi

__all__ = [
    "GAINS",
    "ClusterPD",
    "GainsForStep",
    "PDGains",
    "PDMemory",
    "build",
    "default_gains",
    "pd_law",
]

#: Index of the cluster heading ``Q_c`` in every cluster vector (``[x_c, y_c, Q_c, ...]``).
_HEADING_INDEX = 2

# Defaults (see PDGains for why).
DEFAULT_KP = (0.8, 0.8, 0.8, 0.8)
DEFAULT_KD = (0.05, 0.05, 0.05, 0.05)
DEFAULT_K_LOW = (0.3, 2.0)
DEFAULT_DERIVATIVE_FILTER_S = 0.1
DEFAULT_MIN_SPEED_FOR_HEADING_MPS = 0.002


def _k_low_problem(value: tuple[float, ...]) -> str | None:
    """The rule on ``k_low = (k1, k2)``: ``k2 > 0`` and ``0 <= k1 < k2 / 2`` (module docstring)."""
    k1, k2 = value
    if not k2 > 0.0:
        return "k2 must be > 0, got %r" % (k2,)
    if not k1 < 0.5 * k2:
        return "k1 must satisfy 0 <= k1 < k2/2 = %r, got %r" % (0.5 * k2, k1)
    return None


#: The PD's gains, declared once (validation, ``--help``, docs/scenarios.md).  ``kp`` and
#: ``kd`` have one value per cluster pose variable: their defaults here are the two-robot
#: cluster's; :func:`default_gains` sizes them to a cluster (the registry's rule).
GAINS = Schema(
    "pd",
    [
        Field(
            "kp",
            FLOATS,
            DEFAULT_KP,
            "proportional gains on the pose variables (one each; default 0.8 each)",
            unit="1/s",
            greater_than=0.0,
            min_length=1,
        ),
        Field(
            "kd",
            FLOATS,
            DEFAULT_KD,
            "derivative gains on the pose variables (as many as kp; default 0.05 each)",
            minimum=0.0,
            less_than=1.0,
            min_length=1,
        ),
        Field(
            "k_low",
            FLOATS,
            DEFAULT_K_LOW,
            "eq. 3.9 turn-rate gains (k1, k2) on Q_c - Q_id and Q_id - q_i; 0 <= k1 < k2/2",
            unit="1/s",
            minimum=0.0,
            length=2,
            check=_k_low_problem,
        ),
        Field("feedforward", BOOL, True, "add the reference rate c_dot_d to eq. 3.5"),
        Field(
            "derivative_filter_s",
            FLOAT,
            DEFAULT_DERIVATIVE_FILTER_S,
            "time constant of the low-pass filter on E_dot (0: none)",
            unit="s",
            minimum=0.0,
        ),
        Field(
            "min_speed_for_heading_mps",
            FLOAT,
            DEFAULT_MIN_SPEED_FOR_HEADING_MPS,
            "point speed below which Q_id falls back to the cluster heading Q_c",
            unit="m/s",
            minimum=0.0,
        ),
    ],
)


def default_gains(cluster: ClusterDefinition) -> dict[str, Any]:
    """The default rule of the per-variable gains: ``kp``, ``kd`` sized to ``cluster``.

    One :data:`DEFAULT_KP` / :data:`DEFAULT_KD` value per pose variable (``cluster.n_pose``);
    returns a dict of keywords for :class:`PDGains`.
    """
    return {"kp": (DEFAULT_KP[0],) * cluster.n_pose, "kd": (DEFAULT_KD[0],) * cluster.n_pose}


@dataclass(frozen=True, init=False)
class PDGains:
    """Frozen gains of :class:`ClusterPD`, validated by the declaration :data:`GAINS`.

    Keyword-only; an unknown keyword or a bad value raises ConfigError naming the key.

    * ``kp`` - proportional gains on ``[x_c, y_c, Q_c, d_c]`` (1/s), each > 0.
      One value per cluster pose variable (``n_pose``; 4 for two robots).
    * ``kd`` - derivative gains on the same variables (dimensionless), each in [0, 1).  In this
      kinematic loop the ideal closed loop is ``(1 + Kd) E' = -Kp E``, so ``Kd`` only slows the
      response.  With an unfiltered one-step difference the sampled loop
      ``E[k+1] = (1 - dt Kp - Kd) E[k] + Kd E[k-1]`` has a pole at -1 for
      ``Kd = 1 - dt Kp / 2``, hence the bound below 1.
    * ``k_low = (k1, k2)`` - eq. 3.9 turn-rate gains (1/s): ``k1`` on ``E_i3 = Q_c - Q_id``
      (heading bias toward the cluster heading), ``k2`` on ``E_i4 = Q_id - q_i`` (heading
      feedback); ``k2 > 0`` and ``0 <= k1 < k2 / 2`` (see the module docstring).
    * ``feedforward`` - add the reference velocity ``c_dot_d`` to eq. 3.5.  Default **True**.
      The thesis has no feed-forward, which leaves a steady-state lag ``c_dot_d / Kp`` on a
      moving reference (12.5 cm in y_c for the thesis's 0.1 m/s line at ``Kp = 0.8``).
    * ``derivative_filter_s`` - time constant (s, >= 0) of the first-order low-pass filter on
      the finite-difference ``E_dot``; 0 disables it.
    * ``min_speed_for_heading_mps`` - below this commanded point speed (m/s, >= 0) the desired
      heading ``Q_id`` falls back to the measured cluster heading ``Q_c`` instead of the
      ``atan2`` of a near-zero (noise) vector.

    Defaults, chosen by simulating ideal unicycles at 25 ms (tests/coordinator/test_pd.py)
    from the thesis start (robots at (0.2, 0, pi/2), (0, 0, pi/2); line x_c = 0.3,
    y_c = 0.1 t, Q_c = pi/2, d_c = 0.25) and from offset / wrong-way / swapped starts:

    * ``kp = 0.8`` on every variable: time constant ~1.3 s, converged (< 1 mm) well inside 30 s,
      and the initial 20-25 cm errors command point speeds of ~0.25 m/s, inside the EV3's
      ~0.45 m/s wheel-rim limit (16 rad/s x 0.028 m).
    * ``kd = 0.05`` with a 0.1 s filter: a token derivative action (the thesis's controller is a
      PD) that does not slow the loop noticeably nor amplify 1-degree encoder steps.
    * ``k_low = (0.3, 2.0)``: ``k2 = 2`` turns a robot by 90 degrees in ~1.5 s and keeps the
      pure-turn wheel speed at most ``2 * pi * 0.059 / 0.028 = 13 rad/s`` even for a robot facing
      the wrong way; ``k1 = 0.15 k2`` keeps the thesis's heading bias small.
    * ``min_speed_for_heading_mps = 0.002``: 2 % of the thesis's 0.1 m/s reference, above the
      ~0.5 mm/s ripple that 1-degree encoder quantisation gives at ``Kp = 0.8``.
    """

    kp: tuple[float, ...]
    kd: tuple[float, ...]
    k_low: tuple[float, float]
    feedforward: bool
    derivative_filter_s: float
    min_speed_for_heading_mps: float

    def __init__(self, **gains: Any) -> None:
        values = gain_values(GAINS, gains)
        if len(values["kd"]) != len(values["kp"]):
            raise ConfigError(
                "kd must have as many values as kp (%d), got %d"
                % (len(values["kp"]), len(values["kd"]))
            )
        for name, value in values.items():
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class PDMemory:
    """Controller state between steps (immutable).

    ``error`` is the previous ``E_c`` and ``error_rate`` the previous (filtered) ``E_dot``, as
    tuples of ``n_pose`` floats; both None before the first step.
    """

    error: tuple[float, ...] | None = None
    error_rate: tuple[float, ...] | None = None


def error_rate(
    error: np.ndarray, memory: Any, pose_angles: np.ndarray, dt: float, filter_s: float
) -> np.ndarray:
    """Eq. 3.2: ``E_dot`` as the finite difference of ``error`` against ``memory.error``.

    Angle differences (``pose_angles`` mask) are wrapped; the raw rate passes through a
    first-order low-pass of time constant ``filter_s`` (s, 0 = none) seeded by
    ``memory.error_rate``; zero on the first step (``memory.error`` None).  ``memory`` is any
    object with ``error`` and ``error_rate`` (PDMemory, BAFCMemory).
    """
    n_pose = error.shape[0]
    if memory.error is None:
        return np.zeros(n_pose)
    prev = np.asarray(memory.error, dtype=float)
    if prev.shape != (n_pose,):
        raise ValueError("memory.error must have %d values" % n_pose)
    diff = error - prev
    diff[pose_angles] = wrap_to_pi(diff[pose_angles])
    raw = diff / dt
    if filter_s > 0.0 and memory.error_rate is not None:
        alpha = dt / (filter_s + dt)
        prev_rate = np.asarray(memory.error_rate, dtype=float)
        return prev_rate + alpha * (raw - prev_rate)
    return raw


def low_level_commands(
    cluster: ClusterDefinition,
    c: np.ndarray,
    r: np.ndarray,
    c_dot_cmd: np.ndarray,
    k_low: tuple[float, float],
    min_speed_for_heading_mps: float,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Eqs 3.6-3.9 (errata 1 and 7): robot twists for the cluster-rate command ``c_dot_cmd``.

    Returns ``(command (n, 2) [v_mps, w_radps], info)`` with ``point_velocity`` ``(n, 2)``,
    ``q_desired``, ``heading_fallback``, ``e3``, ``e4`` ``(n,)`` (see the module docstring).
    """
    # eq. 3.6 (erratum 1)
    point_velocity = cluster.point_velocities(c, c_dot_cmd)
    # eqs 3.7-3.9 (erratum 7)
    e1 = point_velocity[:, 0]
    e2 = point_velocity[:, 1]
    speed = np.hypot(e1, e2)
    q_c = c[_HEADING_INDEX]
    fallback = speed < min_speed_for_heading_mps
    q_desired = np.where(fallback, q_c, np.arctan2(e2, e1))
    q_robots = r[2::3]
    e3 = wrap_to_pi(q_c - q_desired)
    e4 = wrap_to_pi(q_desired - q_robots)
    k1, k2 = k_low
    # v_i = |(E_i1, E_i2)| cos(E_i4) written as the projection of the point velocity on the
    # robot heading: identical when Q_id = atan2(E_i2, E_i1), and still right in the fallback
    # (Q_id = Q_c), where |.| cos(.) would always drive forward.
    v = e1 * np.cos(q_robots) + e2 * np.sin(q_robots)
    command = np.column_stack((v, k1 * e3 + k2 * e4))
    info = {
        "point_velocity": point_velocity,
        "q_desired": q_desired,
        "heading_fallback": fallback,
        "e3": e3,
        "e4": e4,
    }
    return command, info


#: ``gains_for(error, error_rate) -> (kp, kd, info)``: this step's gains (``(n_pose,)`` each,
#: 1/s and dimensionless) for ``E_c`` and ``E_dot``, and the diagnostics to add to the step's
#: info (``{}`` for fixed gains).
GainsForStep = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, dict[str, Any]]]


def pd_law(
    cluster: ClusterDefinition,
    settings: Any,
    pose_angles: np.ndarray,
    gains_for: GainsForStep,
    memory_type: type,
    memory: Any,
    measurement: Any,
    reference: Any,
    dt_s: float,
) -> tuple[np.ndarray, Any, dict[str, Any]]:
    """One step of the thesis's cluster PD, eqs 3.1-3.9 (errata 1 and 7), for any gains.

    The law of :class:`ClusterPD` (fixed gains) and of the BAFC (fuzzy-tuned gains,
    :mod:`coordinator.controllers.bafc`): ``E_c`` (eq. 3.1) and ``E_dot`` (eq. 3.2), this
    step's ``kp, kd = gains_for(E_c, E_dot)``, ``c_dot_cmd = [c_dot_d +] kp E_c + kd E_dot``
    (eq. 3.5) and the low level (eqs 3.6-3.9, :func:`low_level_commands`).

    ``settings`` has ``feedforward``, ``derivative_filter_s`` (s), ``k_low`` (1/s) and
    ``min_speed_for_heading_mps`` (a :class:`PDGains` or a ``BAFCGains``); ``pose_angles`` the
    boolean mask of the angle variables among the ``n_pose`` pose variables; ``memory`` an
    instance of ``memory_type`` (a frozen type with ``error`` and ``error_rate``, built with
    them as keywords); ``measurement``, ``reference`` and ``dt_s`` (s, > 0) as in
    :meth:`ClusterPD.step`.  Returns ``(command (n, 2) [v_mps, w_radps], memory_type(...),
    info)``; ``info`` has ``cluster``, ``error``, ``error_rate``, then ``gains_for``'s
    diagnostics, ``c_dot_cmd`` and those of :func:`low_level_commands`.  Raises ValueError for
    a bad period, measurement or reference, TypeError for a memory of another type.
    """
    dt = float(dt_s)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError("dt_s must be finite and > 0, got %r" % (dt_s,))
    if not isinstance(memory, memory_type):
        raise TypeError(
            "memory must be a %s, got %r" % (memory_type.__name__, type(memory).__name__)
        )
    c_d, c_dot_d, _ = reference_arrays(reference, cluster.n_pose)
    r = as_measurement(measurement, cluster.n_robots).r

    # eq. 3.1
    c = cluster.forward(r)
    error = cluster.pose_error(c_d, c)

    # eq. 3.2: (filtered) finite difference, zero on the first step
    rate = error_rate(error, memory, pose_angles, dt, settings.derivative_filter_s)

    # this step's gains (fixed for the PD; eqs 3.3-3.4 for the BAFC)
    kp, kd, gain_info = gains_for(error, rate)

    # eq. 3.5 (+ feed-forward)
    c_dot_cmd = kp * error + kd * rate
    if settings.feedforward:
        c_dot_cmd = c_dot_cmd + c_dot_d

    # eqs 3.6-3.9 (errata 1 and 7)
    command, low = low_level_commands(
        cluster, c, r, c_dot_cmd, settings.k_low, settings.min_speed_for_heading_mps
    )

    new_memory = memory_type(error=tuple(error.tolist()), error_rate=tuple(rate.tolist()))
    info = {
        "cluster": c,
        "error": error,
        "error_rate": rate,
        **gain_info,
        "c_dot_cmd": c_dot_cmd,
        **low,
    }
    return command, new_memory, info


class ClusterPD:
    """Thesis §3.1 cluster PD controller + low-level unicycle controller.

    ``output = "twist"``: commands are ``[v_mps, w_radps]`` per robot.

    ``ClusterPD(gains, cluster)``: ``gains`` a :class:`PDGains` (default ``PDGains()``),
    ``cluster`` a :class:`coordinator.cluster.ClusterDefinition` (default
    ``TwoRobotCluster()``); ``len(gains.kp)`` must equal ``cluster.n_pose``.  See the module
    docstring for the algorithm.
    """

    output = "twist"

    def __init__(self, gains: PDGains | None = None, cluster: ClusterDefinition | None = None):
        self.gains = PDGains() if gains is None else gains
        self.cluster = TwoRobotCluster() if cluster is None else cluster
        if not isinstance(self.gains, PDGains):
            raise TypeError("gains must be a PDGains, got %r" % (type(self.gains).__name__,))
        n_pose = self.cluster.n_pose
        if len(self.gains.kp) != n_pose:
            raise ValueError(
                "kp has %d values but the cluster has %d pose variables %s"
                % (len(self.gains.kp), n_pose, self.cluster.names[:n_pose])
            )
        self._kp = np.array(self.gains.kp)
        self._kd = np.array(self.gains.kd)
        self._pose_angles = np.array(self.cluster.angle_mask[:n_pose], dtype=bool)

    def __repr__(self) -> str:
        return "ClusterPD(%r, %r)" % (self.gains, self.cluster)

    def initial_memory(self) -> PDMemory:
        """Memory for the first step (no previous error: ``E_dot`` starts at zero)."""
        return PDMemory()

    def step(
        self, memory: PDMemory, measurement: Any, reference: Any, dt_s: float
    ) -> tuple[np.ndarray, PDMemory, dict[str, Any]]:
        """One control period.

        Takes ``memory`` (from :meth:`initial_memory` or the previous step), ``measurement``
        the robot vector ``r`` (shape ``(3 n,)``, m and rad), ``reference`` the tuple
        ``(c_d, c_dot_d, c_ddot_d)`` of a reference (length ``n_pose`` each) and ``dt_s`` the
        period (s, > 0).  Returns ``(command, memory, info)``: ``command`` an array
        ``(n_robots, 2)`` of ``[v_mps, w_radps]`` per robot, the new memory, and ``info`` with
        ``cluster`` (c), ``error`` (E_c), ``error_rate`` (E_dot), ``c_dot_cmd``,
        ``point_velocity`` ``(n, 2)`` m/s, ``q_desired`` ``(n,)`` rad (Q_id),
        ``heading_fallback`` ``(n,)`` bool (Q_id fell back to Q_c), ``e3`` and ``e4`` ``(n,)``
        rad.
        """
        return pd_law(
            self.cluster,
            self.gains,
            self._pose_angles,
            self._fixed_gains,
            PDMemory,
            memory,
            measurement,
            reference,
            dt_s,
        )

    def _fixed_gains(
        self, error: np.ndarray, error_rate: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """The PD's gains for every step: ``(kp, kd, {})``."""
        return self._kp, self._kd, {}


def build(gains: dict[str, Any], cluster: ClusterDefinition) -> ClusterPD:
    """Registry builder: :class:`ClusterPD` from keyword gains, defaults sized to ``cluster``.

    Keys not in ``gains`` take :func:`default_gains` ``(cluster)`` or the declared defaults;
    ``gains`` is not modified.  Raises ConfigError for unknown keys or bad values (ValueError
    for a size mismatch with the cluster).
    """
    merged = {**default_gains(cluster), **dict(gains)}
    kp = gains.get("kp")
    if "kd" not in gains and isinstance(kp, (list, tuple)):
        # kd's default follows a given kp, so a kp of the wrong size is reported as such
        # (against the cluster), not as a kd/kp mismatch the user never wrote
        merged["kd"] = (DEFAULT_KD[0],) * len(kp)
    return ClusterPD(PDGains(**merged), cluster)
