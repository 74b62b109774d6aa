"""Sliding-mode controllers on the reduced robot dynamics (thesis ch. 4 and 5).

Three torque controllers share one sliding surface and one model, and differ only in the gain
of the reaching law:

* :class:`SlidingModeController` (``smc``, eq. 4.8) - a fixed gain ``K``;
* :class:`AdaptiveSlidingModeController` (``asmc``, eqs 4.9-4.10) - an adaptive gain
  ``gamma_hat`` that grows with ``s erf(s)``, **bounded** to ``[0, gamma_max]`` (the thesis's law
  only ever grows; erratum 8 of docs/architecture.md §16);
* :class:`FuzzyAdaptiveSlidingModeController` (``fasmc``, eq. 5.10) - a gain ``gamma(s, s_dot)``
  from the Mamdani rule base of table 5.1 (:func:`coordinator.controllers.fuzzy.fasmc_gain`).

and :class:`IntegratorFilter` (thesis Fig. 4.8) turns any of them into a velocity controller for
velocity-driven agents.

One step, for the measured robots ``r``, their measured twists ``V = [v1, w1, ..., vn, wn]``
(``Measurement.twist``; required) and the reference sample ``(c_d, c_dot_d, c_ddot_d)``:

1. ``v_c`` - the kinematic velocity command of eq. 4.2
   (:meth:`coordinator.controllers.kinematic.KinematicController.velocity_command`), stacked
   like ``V``; ``e_c = v_c - V`` (m/s and rad/s, one *sliding variable* per entry).
2. PI sliding surface (eq. 4.3; the thesis calls its constant ``phi`` there and ``beta``
   everywhere else, erratum 8)::

       s = e_c + beta * I,      I = integral of e_c dt

   ``I`` lives in the memory and is the left Riemann sum ``I_k = sum_{j<k} e_c,j dt_j``: the
   value at ``t_k`` of the integral of the zero-order-held ``e_c``.  With this choice the
   discrete closed loop of an exact model keeps ``s`` constant under the equivalent control
   (``s_{k+1} - s_k`` is only the error of the ``v_c_dot`` estimate), the property eq. 4.4 is
   built on; a right sum would add ``beta dt (e_{k+1} - e_k)`` per step.
3. ``v_c_dot`` - the finite difference of ``v_c`` over ``dt_s`` through a first-order low-pass
   filter of time constant ``vc_dot_filter_s`` (filter state starts at zero; the first step has
   no previous ``v_c`` and uses 0).
4. Control law (eqs 4.5, 4.8, 4.10, 5.10), per robot, with the nominal model
   ``H_i V_dot_i + E_i(V_i) = tau_i`` of :func:`coordinator.dynamics.reduced_robot_dynamics`
   evaluated at the measured twist::

       tau_eq = H [v_c_dot + beta e_c] + E(V)
       tau    = H [v_c_dot + beta e_c + G erf(s / erf_width)] + E(V)

   ``G`` is ``K`` (smc), ``gamma_hat`` (asmc) or ``gamma(s, s_dot)`` (fasmc), one value per
   sliding variable.  ``erf`` replaces the ``sgn`` of eq. 4.6 against chattering (thesis
   eq. 4.8); ``erf_width`` (same units as ``s``) is the width of that smooth switch - the
   thesis writes ``erf(s)``, i.e. a width of 1.  For an exact model the linearised loop
   ``e_c' = -beta e_c - G erf(s / w)`` has the poles ``-beta`` (sliding) and
   ``-2 G / (sqrt(pi) w)`` (reaching).
5. Optional ``torque_limit_nm`` clips each wheel torque (the EV3 stall torque is ~0.4 N m).

Memory (:class:`SMCMemory`, immutable): the integral ``I``, the previous ``v_c`` and filtered
``v_c_dot``, the adaptive gains ``gamma_hat`` (asmc), the previous ``s`` and filtered ``s_dot``
(fasmc).  The command is ``(n, 2)`` wheel torques ``[tau_left_nm, tau_right_nm]``
(``output = "torque"``); the in-process simulator can apply them directly, as the thesis's
simulations did; velocity-driven agents need :class:`IntegratorFilter`.

Readings of the thesis (where it is silent or loose):

* ``phi`` (eq. 4.3) and ``beta`` (eqs 4.4-4.10) are one constant, ``beta`` (erratum 8).
* ``K`` and ``gamma`` are diagonal over the ``2 n`` sliding variables (the thesis's
  ``diag(K_1 .. K_n)`` has one entry per variable, not per robot: its own example has
  ``K = [10, 2, 10, 2]`` for two robots).
* ``v_c_dot`` is not specified: a (filtered) backward difference of ``v_c``.
* ``E`` is evaluated at the measured twist; ``H`` is constant (the reduced model).
* The adaptive law is bounded (it only grows: erratum 8) and integrated explicitly.
* Table 5.1's inputs are normalised by ``s_scale`` / ``s_dot_scale``; ``s_dot`` is the
  (filtered) difference of ``s``.
* Fig. 4.8's "design constant" is :class:`IntegratorFilter`'s ``gain``.

Measured with the defaults (``tests/coordinator/test_smc.py``'s plant: nominal reduced
dynamics, RK4 1 ms, 25 ms period; the sinusoid with ``k = (2, 5, 2)``; a disturbance of
``H^-1 tau_d = (15 m/s^2, 3.5 rad/s^2)`` on robot 1 from t = 20 s, above ``K``):

* line, two robots: all three within 1 cm after ~17 s, peak |tau| 0.009-0.011 N m; after the
  disturbance smc stays ~0.77 m off, asmc peaks at 0.42 m and is back within 1 cm in 3.9 s,
  fasmc peaks at 0.09 m and is back in 3.8 s.
* line, three robots: within 1 cm after ~13.7 s; disturbance: asmc peaks at 1.66 m and
  recovers in 11.8 s, fasmc peaks at 0.16 m and recovers in 3.9 s (67 % faster - the
  thesis claims >= 30 %); smc's triangle collapses (singular).
* thesis sinusoid from 4 m behind: within 5 cm after 2.3 / 1.8 / 1.7 s (smc / asmc / fasmc,
  three robots; 2.4 / 1.9 / 2.1 s for two), ~2-3 cm of sampling lag afterwards; after the
  disturbance smc is 0.46 m (two) / 1.1 m (three) off, both adaptive ones stay within 4 cm
  (their gains adapted to the bounds during the approach, so here the fuzzy one is not
  faster).

Pure math: no clock, no I/O, no logging.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import erf

from coordinator.cluster import ClusterDefinition, TwoRobotCluster
from coordinator.controllers.base import as_measurement, gain_values, renamed
from coordinator.controllers.kinematic import GAINS as KINEMATIC_GAINS
from coordinator.controllers.kinematic import KinematicController, KinematicGains
from coordinator.dynamics import RobotParams
from protocol import ev3
from protocol.config import FLOAT, FLOATS, Field, Schema
from protocol.errors import ConfigError

__all__ = [
    "AdaptiveSlidingModeController",
    "FuzzyAdaptiveSlidingModeController",
    "GAINS",
    "INTEGRATOR",
    "IntegratorFilter",
    "IntegratorMemory",
    "SMCGains",
    "SMCMemory",
    "SlidingModeController",
    "build_asmc",
    "build_fasmc",
    "build_smc",
]

# Defaults (see SMCGains for why).
DEFAULT_BETA = 4.0
DEFAULT_K_REACH = (10.0, 2.0)
DEFAULT_ERF_WIDTH = (1.0,)
DEFAULT_VC_DOT_FILTER_S = 0.0
DEFAULT_ADAPT_RATE = (20.0, 20.0)
DEFAULT_GAMMA_MAX = (50.0, 10.0)
DEFAULT_GAMMA_SMALL = (2.0, 0.4)
DEFAULT_GAMMA_MEDIUM = (10.0, 2.0)
DEFAULT_GAMMA_BIG = (50.0, 10.0)
DEFAULT_S_SCALE = (0.1, 0.5)
DEFAULT_S_DOT_SCALE = (5.0, 20.0)
DEFAULT_S_DOT_FILTER_S = 0.05

_KINEMATIC_FIELDS = ("k", "weights", "min_turn_speed_mps")
_MODEL_FIELDS = ("mass_kg", "inertia_kgm2", "com_offset_m", "wheel_radius_m", "wheel_separation_m")

_ACCEL = "m/s^2, rad/s^2"
_SPEED = "m/s, rad/s"


def _per_sliding_variable(
    name: str, default: Any, doc: str, unit: str, positive: bool = True, nullable: bool = False
) -> Field:
    """A value per sliding variable: one number, ``[v, w]`` or ``2 n`` values (> 0 or >= 0)."""
    bound: dict[str, float] = {"greater_than": 0.0} if positive else {"minimum": 0.0}
    return Field(
        name,
        FLOATS,
        default,
        doc + " (per sliding variable: 1, 2 [v, w] or 2 n values)",
        unit=unit,
        min_length=1,
        nullable=nullable,
        **bound,
    )


#: The SMC family's gains (smc, asmc, fasmc: one table), declared once (validation,
#: ``--help``, docs/scenarios.md); the kinematic loop's are the kinematic controller's fields.
GAINS = Schema(
    "smc",
    [
        *(KINEMATIC_GAINS.fields[name] for name in _KINEMATIC_FIELDS),
        Field(
            "beta",
            FLOAT,
            DEFAULT_BETA,
            "sliding-surface constant of eq. 4.3: the decay rate of e_c on the surface",
            unit="1/s",
            greater_than=0.0,
        ),
        _per_sliding_variable(
            "k_reach", DEFAULT_K_REACH, "reaching-law gain K of eq. 4.8", _ACCEL, positive=False
        ),
        _per_sliding_variable("erf_width", DEFAULT_ERF_WIDTH, "width w in erf(s / w)", _SPEED),
        # the nominal model: the rigid-body declaration's fields (coordinator.dynamics)
        *(
            renamed(f, f.name, doc="nominal model: " + f.doc)
            for name, f in RobotParams.SCHEMA.fields.items()
            if name in _MODEL_FIELDS
        ),
        Field(
            "vc_dot_filter_s",
            FLOAT,
            DEFAULT_VC_DOT_FILTER_S,
            "time constant of the low-pass filter on v_c_dot (0: raw difference)",
            unit="s",
            minimum=0.0,
        ),
        Field(
            "torque_limit_nm",
            FLOAT,
            None,
            "clip of each wheel torque (unset: none)",
            unit="N m",
            greater_than=0.0,
            nullable=True,
        ),
        _per_sliding_variable(
            "adapt_rate", DEFAULT_ADAPT_RATE, "asmc: adaptation rate varrho of eq. 4.9", "1/s^2"
        ),
        _per_sliding_variable(
            "gamma_initial",
            None,
            "asmc: initial gamma_hat (unset: k_reach)",
            _ACCEL,
            positive=False,
            nullable=True,
        ),
        _per_sliding_variable(
            "gamma_max", DEFAULT_GAMMA_MAX, "asmc: bound of gamma_hat, >= gamma_initial", _ACCEL
        ),
        _per_sliding_variable("gamma_small", DEFAULT_GAMMA_SMALL, "fasmc: output level KS", _ACCEL),
        _per_sliding_variable(
            "gamma_medium", DEFAULT_GAMMA_MEDIUM, "fasmc: output level KM", _ACCEL
        ),
        _per_sliding_variable("gamma_big", DEFAULT_GAMMA_BIG, "fasmc: output level KB", _ACCEL),
        _per_sliding_variable("s_scale", DEFAULT_S_SCALE, "fasmc: size of a 'big' s", _SPEED),
        _per_sliding_variable(
            "s_dot_scale", DEFAULT_S_DOT_SCALE, "fasmc: size of a 'big' s_dot", _ACCEL
        ),
        Field(
            "s_dot_filter_s",
            FLOAT,
            DEFAULT_S_DOT_FILTER_S,
            "fasmc: time constant of the low-pass filter on s_dot",
            unit="s",
            minimum=0.0,
        ),
    ],
)

#: the list gains that also take one number
_SCALARS = tuple(
    name for name, f in GAINS.fields.items() if f.kind == FLOATS and name not in _KINEMATIC_FIELDS
)

#: :class:`IntegratorFilter`'s settings: the ``[controller]`` keys of a torque controller
#: driving velocity-controlled robots (``actuation = "velocity"``)
INTEGRATOR = Schema(
    "integrator",
    [
        Field(
            "integrator_gain",
            FLOAT,
            1.0,
            "design constant on the integrated torque (1: the nominal model)",
            greater_than=0.0,
        ),
        Field(
            "wheel_speed_limit_radps",
            FLOAT,
            ev3.MAX_WHEEL_SPEED_RADPS,
            "anti-windup: scale V_cmd so no wheel exceeds this (set: for every robot; unset: "
            "each robot's own top speed from its info, this default until it reports)",
            unit="rad/s",
            greater_than=0.0,
            nullable=True,
        ),
    ],
)


def _broadcast(values: tuple[float, ...], n: int, name: str) -> np.ndarray:
    """``values`` (1 value, 2 values ``[v, w]`` shared by every robot, or ``2 n``) as ``(2n,)``."""
    arr = np.asarray(values, dtype=float)
    if arr.size == 1:
        return np.full(2 * n, arr[0])
    if arr.size == 2:
        return np.tile(arr, n)
    if arr.size == 2 * n:
        return arr.copy()
    raise ConfigError(
        "%s has %d values; a cluster of %d robots needs 1, 2 ([v, w] shared) or %d"
        % (name, arr.size, n, 2 * n)
    )


# -- gains -----------------------------------------------------------------------------------
@dataclass(frozen=True, init=False)
class SMCGains:
    """Frozen gains of the SMC family, validated by the declaration :data:`GAINS`.

    Keyword-only; an unknown keyword or a bad value raises ConfigError naming the key.

    "Per sliding variable" values are a number (shared by all ``2 n`` variables), two values
    ``[v, w]`` shared by every robot (forward-speed row, yaw-rate row), or ``2 n`` values
    ``[v1, w1, v2, w2, ...]``.  Units of a sliding variable: m/s on the ``v`` rows, rad/s on the
    ``w`` rows.

    Kinematic loop (eq. 4.2, passed to :class:`~coordinator.controllers.kinematic.KinematicGains`):

    * ``k``, ``weights``, ``min_turn_speed_mps`` - see that class (defaults ``(1, 20, 4)``,
      ones, 0.05 m/s).

    Sliding surface and reaching law:

    * ``beta`` - the surface constant of eq. 4.3 (``phi`` there, ``beta`` in eqs 4.4-4.10;
      "positive integer" in the thesis means positive constant, erratum 8), 1/s, > 0.
      It is the rate at which ``e_c`` decays on the surface.  Default 4.
    * ``k_reach`` - ``K`` of eq. 4.8, per sliding variable, >= 0 (0 leaves the equivalent
      control alone).  Units of acceleration (m/s^2, rad/s^2).  Default ``(10, 2)``, the
      thesis's ``K = [10, 2, 10, 2]``.
    * ``erf_width`` - ``w`` in ``erf(s / w)``, per sliding variable, > 0, units of ``s`` (m/s,
      rad/s).  Default 1: the thesis's literal ``erf(s)``.  Near the surface the reaching law
      is linear with rate ``2 K / (sqrt(pi) w)``; a sampled loop with period ``dt`` needs
      ``2 K dt / (sqrt(pi) w) < 2`` (monotone below 1): with ``K = 10`` and 25 ms, ``w > 0.28``.
    * ``vc_dot_filter_s`` - time constant (s, >= 0) of the low-pass filter on the finite
      difference ``v_c_dot``; 0 (default) uses the raw difference.
    * ``torque_limit_nm`` - None (default: no clip) or > 0: clip each wheel torque to
      ``[-limit, limit]``.

    Nominal model ``H``, ``E`` (:class:`coordinator.dynamics.RobotParams`; EV3 defaults):
    ``mass_kg`` 0.5, ``inertia_kgm2`` 0.0025, ``com_offset_m`` 0, ``wheel_radius_m`` 0.028,
    ``wheel_separation_m`` 0.118.  One model for every robot.

    Adaptive (asmc, eq. 4.9): ``gamma_hat' = adapt_rate * s * erf(s / w)``, integrated in the
    memory and clipped to ``[0, gamma_max]``:

    * ``adapt_rate`` - ``varrho``, per sliding variable, > 0, 1/s^2 (``gamma`` is an
      acceleration, ``s`` a velocity).  Default ``(20, 20)``.
    * ``gamma_initial`` - ``gamma_hat(0)``, per sliding variable, >= 0; None (default) =
      ``k_reach``, i.e. the adaptive controller starts as the fixed-gain one.
    * ``gamma_max`` - the bound, per sliding variable, > 0 and >= ``gamma_initial``.  The
      thesis's law never decreases (``s erf(s) >= 0``), so under a persistent disturbance or
      measurement noise it would grow without limit.  Default ``(50, 10)``.

    Fuzzy (fasmc, eq. 5.10, table 5.1): ``gamma = fasmc_gain(s, s_dot, ...)``:

    * ``gamma_small``, ``gamma_medium``, ``gamma_big`` - the output levels KS <= KM <= KB, per
      sliding variable, > 0 (acceleration units, like ``K``).  Defaults ``(2, 0.4)``,
      ``(10, 2)`` (= the thesis's ``K``), ``(50, 10)``.
    * ``s_scale``, ``s_dot_scale`` - the input scalings of ``s`` (m/s, rad/s) and ``s_dot``
      (m/s^2, rad/s^2): the magnitudes counted as "big", per sliding variable, > 0.
      Defaults ``(0.1, 0.5)`` and ``(5, 20)``.
    * ``s_dot_filter_s`` - time constant (s, >= 0) of the low-pass filter on the finite
      difference ``s_dot``.  Default 0.05.

    Why these defaults - simulated in ``tests/coordinator/test_smc.py`` (nominal reduced
    dynamics, RK4 at 1 ms, torques held over the 25 ms control period):

    * ``beta = 4`` /s: with an exact model ``e_c`` decays at ``beta`` on the surface; 4x the
      kinematic loop's ``k1 = 1``/s, far inside the sampled limit ``beta dt < 1``, and soft
      enough for an inner wheel-speed loop behind :class:`IntegratorFilter`.  8 and 12 gave
      the same line results and only ~1 cm less lag on the 1.5 m/s sinusoid, with higher
      torque peaks.
    * ``K = (10, 2)``, ``erf_width = 1``: the thesis's values; reaching poles 11 and 2.3 /s.
    * ``vc_dot_filter_s = 0``: the raw backward difference.  It is a feed-forward: any lag
      costs tracking (on the thesis sinusoid a 25 ms filter doubled the late error, 50 ms
      tripled it), while the spikes it would remove (``v_c`` jumps when the kinematic law's
      ``theta_e`` swings near zero displacement) cost only ~0.01 N m on the line and vanish
      behind :class:`IntegratorFilter`, whose integral of ``v_c_dot`` telescopes to ``v_c``.
      Raise it for noisy pose measurements.
    * Torque: on the thesis line experiment from the thesis start (robots at (0.2, 0, pi/2)
      and (0, 0, pi/2); x_c = 0.3, y_c = 0.1 t, Q_c = pi/2, d_c = 0.25) the peak wheel torque
      is ~0.01 N m for all three controllers, far inside the EV3's ~0.4 N m stall torque: the
      rigid 0.5 kg body needs little torque (the motor spends its torque on its own back-EMF,
      not modelled here; hence the thesis's integrator filter).  The thesis's sinusoid (4.5 m
      catch-up at ~1.5 m/s, a MATLAB-only scenario) peaks at 0.3-1.3 N m.
    * Adaptive: ``gamma_initial = K`` (asmc starts as the smc); ``gamma_max = 5 K``;
      ``adapt_rate = 20``/s^2 doubles ``gamma_hat`` within ~0.1 s when ``|s| ~ 1``.
    * Fuzzy: KS = K/5 near the surface (less switching than smc), KM = K, KB = 5 K (=
      ``gamma_max``, so neither adaptive variant has more authority than the other);
      ``s_scale = (0.1 m/s, 0.5 rad/s)``, ``s_dot_scale = (5 m/s^2, 20 rad/s^2)`` (a rate of
      ``s`` of order ``K``); the results were insensitive to 0.5x-5x changes of the scales.
    """

    k: tuple[float, ...]
    weights: tuple[float, ...] | None
    min_turn_speed_mps: float
    beta: float
    k_reach: tuple[float, ...]
    erf_width: tuple[float, ...]
    mass_kg: float
    inertia_kgm2: float
    com_offset_m: float
    wheel_radius_m: float
    wheel_separation_m: float
    vc_dot_filter_s: float
    torque_limit_nm: float | None
    adapt_rate: tuple[float, ...]
    gamma_initial: tuple[float, ...] | None
    gamma_max: tuple[float, ...]
    gamma_small: tuple[float, ...]
    gamma_medium: tuple[float, ...]
    gamma_big: tuple[float, ...]
    s_scale: tuple[float, ...]
    s_dot_scale: tuple[float, ...]
    s_dot_filter_s: float

    def __init__(self, **gains: Any) -> None:
        values = gain_values(GAINS, gains, scalars=_SCALARS)
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @property
    def kinematic_gains(self) -> KinematicGains:
        """The eq. 4.2 gains as a :class:`KinematicGains`."""
        return KinematicGains(
            k=self.k, weights=self.weights, min_turn_speed_mps=self.min_turn_speed_mps
        )

    @property
    def robot_params(self) -> RobotParams:
        """The nominal model parameters as a :class:`coordinator.dynamics.RobotParams`."""
        return RobotParams(**{name: getattr(self, name) for name in _MODEL_FIELDS})


# -- the nominal model, vectorised over robots -----------------------------------------------
class _NominalModel:
    """``H V_dot + E(V) = tau`` for ``n`` identical robots, on stacked ``(2n,)`` vectors.

    The closed forms of :func:`coordinator.dynamics.reduced_robot_dynamics`::

        H = rho [[m/2, -I'/b], [m/2, I'/b]],   E = rho m d [-w^2/2 - v w/b, -w^2/2 + v w/b]
    """

    def __init__(self, p: RobotParams):
        rho, sep = p.wheel_radius_m, p.wheel_separation_m
        self.h_v = 0.5 * rho * p.mass_kg
        self.h_w = rho * p.yaw_inertia_axle_kgm2 / sep
        self._e_a = -0.5 * rho * p.mass_kg * p.com_offset_m
        self._e_c = rho * p.mass_kg * p.com_offset_m / sep

    def torque(self, accel: np.ndarray, V: np.ndarray) -> np.ndarray:
        """``H accel + E(V)``, stacked ``[tau_l1, tau_r1, ...]`` (N m)."""
        v, w = V[0::2], V[1::2]
        a = self._e_a * w * w
        c = self._e_c * v * w
        forward = self.h_v * accel[0::2]
        turn = self.h_w * accel[1::2]
        out = np.empty_like(accel)
        out[0::2] = forward - turn + a - c
        out[1::2] = forward + turn + a + c
        return out

    def acceleration(self, tau: np.ndarray, V: np.ndarray) -> np.ndarray:
        """``H^-1 (tau - E(V))``, stacked ``[v_dot1, w_dot1, ...]`` (m/s^2, rad/s^2)."""
        v, w = V[0::2], V[1::2]
        a = self._e_a * w * w
        c = self._e_c * v * w
        left = tau[0::2] - (a - c)
        right = tau[1::2] - (a + c)
        out = np.empty_like(tau)
        out[0::2] = (left + right) / (2.0 * self.h_v)
        out[1::2] = (right - left) / (2.0 * self.h_w)
        return out


# -- memory ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class SMCMemory:
    """SMC-family state between steps (immutable; tuples of ``2 n`` floats, None at first).

    ``integral`` ``I = sum e_c dt`` (m, rad); ``v_c`` the previous kinematic command;
    ``v_c_dot`` the filtered ``v_c`` derivative; ``gamma`` the adaptive gains ``gamma_hat``
    (asmc only); ``s`` the previous sliding variables and ``s_dot`` their filtered derivative
    (fasmc only).
    """

    integral: tuple[float, ...] | None = None
    v_c: tuple[float, ...] | None = None
    v_c_dot: tuple[float, ...] | None = None
    gamma: tuple[float, ...] | None = None
    s: tuple[float, ...] | None = None
    s_dot: tuple[float, ...] | None = None


def _state(value: tuple[float, ...] | None, size: int, name: str) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise ValueError("memory.%s must have %d values, got %s" % (name, size, arr.shape))
    return arr


def _low_pass(previous: np.ndarray | None, raw: np.ndarray, tau_s: float, dt: float) -> np.ndarray:
    if tau_s <= 0.0:
        return raw
    if previous is None:
        previous = np.zeros_like(raw)
    return previous + (dt / (tau_s + dt)) * (raw - previous)


def _check_dt(dt_s: Any) -> float:
    try:
        dt = float(dt_s)
    except (TypeError, ValueError) as exc:
        raise ValueError("dt_s must be a number, got %r" % (dt_s,)) from exc
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError("dt_s must be finite and > 0, got %r" % (dt_s,))
    return dt


# -- controllers -----------------------------------------------------------------------------
class SlidingModeController:
    """Thesis eq. 4.8: ``tau = H [v_c_dot + beta e_c + K erf(s / w)] + E`` (see the module).

    ``SlidingModeController(gains, cluster)``: ``gains`` an :class:`SMCGains` (default
    ``SMCGains()``), ``cluster`` a :class:`coordinator.cluster.ClusterDefinition` (default
    ``TwoRobotCluster()``).  ``output = "torque"``: commands are ``(n, 2)`` arrays of
    ``[tau_left_nm, tau_right_nm]``.  The measurement must carry the robot twists.

    ``info``: ``cluster`` (c), ``error`` (E_c), ``x_e``, ``y_e``, ``theta_e``, ``v_d``, ``w_d``
    (from the kinematic loop), ``v_c`` ``(n, 2)``, ``v_c_dot``, ``e_c``, ``s``, ``integral``,
    ``gamma`` (the reaching gain used, ``(2n,)``), ``tau_eq`` and ``tau`` ``(n, 2)`` N m,
    ``saturated`` ``(n, 2)`` bool (wheel torque clipped).
    """

    output = "torque"
    kind = "smc"

    def __init__(self, gains: SMCGains | None = None, cluster: ClusterDefinition | None = None):
        self.gains = SMCGains() if gains is None else gains
        self.cluster = TwoRobotCluster() if cluster is None else cluster
        if not isinstance(self.gains, SMCGains):
            raise TypeError("gains must be an SMCGains, got %r" % (type(self.gains).__name__,))
        n = self.cluster.n_robots
        self.kinematic = KinematicController(self.gains.kinematic_gains, self.cluster)
        self.robot_params = self.gains.robot_params
        self.model = _NominalModel(self.robot_params)
        g = self.gains
        self._k_reach = _broadcast(g.k_reach, n, "k_reach")
        self._inv_width = 1.0 / _broadcast(g.erf_width, n, "erf_width")
        self._setup(n)

    def _setup(self, n: int) -> None:
        """Size the variant's own gains (subclasses)."""

    def __repr__(self) -> str:
        return "%s(%r, %r)" % (type(self).__name__, self.gains, self.cluster)

    def initial_memory(self) -> SMCMemory:
        """Memory for the first step: zero integral, no previous ``v_c``."""
        return SMCMemory()

    # the part that differs between smc, asmc and fasmc
    def _reaching_gain(
        self, memory: SMCMemory, s: np.ndarray, dt: float, size: int
    ) -> tuple[np.ndarray, dict[str, Any], dict[str, Any]]:
        """``(gain used this step, memory updates, info updates)``."""
        return self._k_reach, {}, {}

    def step(
        self, memory: SMCMemory, measurement: Any, reference: Any, dt_s: float
    ) -> tuple[np.ndarray, SMCMemory, dict[str, Any]]:
        """One control period: ``(tau (n, 2), memory, info)`` (see the class docstring)."""
        dt = _check_dt(dt_s)
        if not isinstance(memory, SMCMemory):
            raise TypeError("memory must be an SMCMemory, got %r" % (type(memory).__name__,))
        n = self.cluster.n_robots
        size = 2 * n
        m = as_measurement(measurement, n, need_twist=True)
        v_c_2d, info = self.kinematic.velocity_command(m.r, reference)
        v_c = v_c_2d.reshape(size)
        V = m.twist
        assert V is not None  # need_twist=True: as_measurement raised ValueError otherwise
        g = self.gains

        # eq. 4.3: PI surface on e_c = v_c - V, left Riemann sum for the integral
        e_c = v_c - V
        integral = _state(memory.integral, size, "integral")
        if integral is None:
            integral = np.zeros(size)
        s = e_c + g.beta * integral

        # v_c_dot: filtered finite difference (zero raw difference on the first step)
        prev_v_c = _state(memory.v_c, size, "v_c")
        raw = np.zeros(size) if prev_v_c is None else (v_c - prev_v_c) / dt
        v_c_dot = _low_pass(_state(memory.v_c_dot, size, "v_c_dot"), raw, g.vc_dot_filter_s, dt)

        gain, memory_updates, info_updates = self._reaching_gain(memory, s, dt, size)

        # eqs 4.5 / 4.8 / 4.10 / 5.10
        equivalent = v_c_dot + g.beta * e_c
        tau_eq = self.model.torque(equivalent, V)
        tau = self.model.torque(equivalent + gain * erf(s * self._inv_width), V)
        limit = g.torque_limit_nm
        if limit is None:
            saturated = np.zeros(size, dtype=bool)
        else:
            saturated = np.abs(tau) > limit
            tau = np.clip(tau, -limit, limit)

        new_memory = SMCMemory(
            integral=tuple((integral + e_c * dt).tolist()),
            v_c=tuple(v_c.tolist()),
            v_c_dot=tuple(v_c_dot.tolist()),
            **memory_updates,
        )
        info.update(
            v_c=v_c_2d,
            v_c_dot=v_c_dot,
            e_c=e_c,
            s=s,
            integral=integral,
            gamma=np.array(gain, dtype=float),
            tau_eq=tau_eq.reshape(n, 2),
            tau=tau.reshape(n, 2),
            saturated=saturated.reshape(n, 2),
        )
        info.update(info_updates)
        return tau.reshape(n, 2), new_memory, info


class AdaptiveSlidingModeController(SlidingModeController):
    """Thesis eqs 4.9-4.10: ``tau = H [v_c_dot + beta e_c + gamma_hat erf(s / w)] + E``.

    ``gamma_hat' = adapt_rate * s * erf(s / w)`` (per sliding variable), integrated in the
    memory with the left Riemann sum (the gain used at ``t_k`` includes the growth up to
    ``t_{k-1}``) and clipped to ``[0, gamma_max]``.  The thesis's law only grows
    (``s erf(s) >= 0``): without the bound any persistent ``s`` (disturbance, noise) would
    raise it for ever (erratum 8 of docs/architecture.md §16).  ``info`` adds ``gamma_next``
    (the updated ``gamma_hat``) and ``gamma_at_max`` (bool, the bound is active).
    """

    kind = "asmc"

    def _setup(self, n: int) -> None:
        g = self.gains
        self._rate = _broadcast(g.adapt_rate, n, "adapt_rate")
        initial = g.k_reach if g.gamma_initial is None else g.gamma_initial
        self._gamma_initial = _broadcast(initial, n, "gamma_initial")
        self._gamma_max = _broadcast(g.gamma_max, n, "gamma_max")
        if np.any(self._gamma_initial > self._gamma_max):
            raise ConfigError(
                "gamma_initial %r must not exceed gamma_max %r" % (initial, g.gamma_max)
            )

    def initial_memory(self) -> SMCMemory:
        """Zero integral, ``gamma_hat = gamma_initial``."""
        return SMCMemory(gamma=tuple(self._gamma_initial.tolist()))

    def _reaching_gain(self, memory, s, dt, size):
        gamma = _state(memory.gamma, size, "gamma")
        if gamma is None:
            gamma = self._gamma_initial
        growth = self._rate * s * erf(s * self._inv_width)
        gamma_next = np.clip(gamma + dt * growth, 0.0, self._gamma_max)
        return (
            gamma,
            {"gamma": tuple(gamma_next.tolist())},
            {"gamma_next": gamma_next, "gamma_at_max": gamma_next >= self._gamma_max},
        )


class FuzzyAdaptiveSlidingModeController(SlidingModeController):
    """Thesis eq. 5.10: ``tau = H [v_c_dot + beta e_c + gamma(s, s_dot) erf(s / w)] + E``.

    ``gamma`` comes from the Mamdani rule base of table 5.1
    (:func:`coordinator.controllers.fuzzy.fasmc_gain`), evaluated per sliding variable with
    the inputs ``s`` and ``s_dot`` scaled by ``s_scale`` and ``s_dot_scale`` and the output
    levels ``gamma_small``/``gamma_medium``/``gamma_big``.  ``s_dot`` is the finite difference
    of ``s`` over ``dt_s`` through a low-pass filter of time constant ``s_dot_filter_s`` (zero
    on the first step).  ``info`` adds ``s_dot``.
    """

    kind = "fasmc"

    def _setup(self, n: int) -> None:
        g = self.gains
        small = _broadcast(g.gamma_small, n, "gamma_small")
        medium = _broadcast(g.gamma_medium, n, "gamma_medium")
        big = _broadcast(g.gamma_big, n, "gamma_big")
        if np.any(small > medium) or np.any(medium > big):
            raise ConfigError(
                "fuzzy gain levels must satisfy gamma_small <= gamma_medium <= gamma_big, got "
                "%r, %r, %r" % (g.gamma_small, g.gamma_medium, g.gamma_big)
            )
        self._fuzzy_args = (
            _broadcast(g.s_scale, n, "s_scale"),
            _broadcast(g.s_dot_scale, n, "s_dot_scale"),
            small,
            medium,
            big,
        )
        from coordinator.controllers.fuzzy import fasmc_gain  # the table 5.1 rule base

        self._fasmc_gain = fasmc_gain

    def _reaching_gain(self, memory, s, dt, size):
        prev_s = _state(memory.s, size, "s")
        raw = np.zeros(size) if prev_s is None else (s - prev_s) / dt
        s_dot = _low_pass(_state(memory.s_dot, size, "s_dot"), raw, self.gains.s_dot_filter_s, dt)
        gamma = self._fasmc_gain(s, s_dot, *self._fuzzy_args)
        return (
            gamma,
            {"s": tuple(s.tolist()), "s_dot": tuple(s_dot.tolist())},
            {"s_dot": s_dot},
        )


# -- thesis Fig. 4.8: torque -> velocity command ---------------------------------------------
@dataclass(frozen=True)
class IntegratorMemory:
    """:class:`IntegratorFilter` state: the wrapped controller's memory and the commanded
    twists ``velocity`` (``2 n`` floats, ``[v1, w1, ...]``; None before the first step)."""

    inner: Any = None
    velocity: tuple[float, ...] | None = None


class IntegratorFilter:
    """Thesis Fig. 4.8: a torque controller driving velocity-controlled robots.

    ``IntegratorFilter(controller, gain=1.0, params=None, wheel_speed_limit_radps=None,
    robots=None, limit_from_robots=False)`` wraps
    any controller whose ``output`` is ``"torque"`` and presents ``output = "twist"``.  Each
    step it runs the wrapped controller and integrates its torque through the nominal model::

        V_cmd <- V_cmd + gain * dt * H^-1 (tau - E(V_cmd))

    i.e. the integrator filter integrates the nominal model's acceleration, so the inner speed
    loop (the agent's wheel PID) is asked to follow the velocity the torque would produce.
    ``gain`` is the thesis's trial-and-error design constant ("the servo motor will follow a
    torque equal to the sliding mode torque multiplied by some design constant"), > 0,
    default 1 (exactly the nominal model).  ``V_cmd`` starts at the measured twist on the
    first step (the measurement must carry twists).  ``params`` is the model
    (:class:`coordinator.dynamics.RobotParams`); default the wrapped controller's
    ``robot_params`` (or the EV3 defaults).  ``wheel_speed_limit_radps`` (optional, > 0) scales
    each robot's ``V_cmd`` so that neither wheel exceeds the limit (anti-windup for robots
    that cannot follow; the agents apply the diamond limit anyway).

    Each robot's own wheels: ``robots`` (one :class:`~coordinator.safety.RobotGeometry` per
    robot, e.g. from the infos; :meth:`with_robots` makes the filter for them) gives the
    wheel radius and separation the limit is computed with, robot by robot, and, with
    ``limit_from_robots`` (what :func:`~coordinator.controllers.make_controller` sets when
    ``[controller]`` does not give ``wheel_speed_limit_radps``), each robot's
    ``max_wheel_speed_radps`` as its limit: a limit the user set wins.  Without ``robots``
    the limit uses ``params``' wheels for every robot.  The nominal model (``params``)
    stays the controller's either way.

    The command is ``(n, 2)`` twists ``[v_mps, w_radps]`` (the updated ``V_cmd``); ``info`` is
    the wrapped controller's plus ``velocity_command`` ``(n, 2)``.
    """

    output = "twist"

    def __init__(
        self,
        controller: Any,
        gain: float = 1.0,
        params: RobotParams | None = None,
        wheel_speed_limit_radps: float | None = None,
        robots: Sequence[Any] | None = None,
        limit_from_robots: bool = False,
    ):
        if getattr(controller, "output", None) != "torque":
            raise ConfigError(
                "IntegratorFilter wraps a controller with output 'torque', got %r"
                % (getattr(controller, "output", None),)
            )
        self.controller = controller
        self.cluster = controller.cluster
        fields = INTEGRATOR.fields
        self.gain = fields["integrator_gain"].coerce(gain, "integrator_gain", strict=True)
        if params is None:
            params = getattr(controller, "robot_params", None) or RobotParams()
        if not isinstance(params, RobotParams):
            raise TypeError("params must be a RobotParams, got %r" % (type(params).__name__,))
        self.robot_params = params
        self._model = _NominalModel(params)
        self.wheel_speed_limit_radps = fields["wheel_speed_limit_radps"].coerce(
            wheel_speed_limit_radps, "wheel_speed_limit_radps", strict=True
        )
        self.limit_from_robots = bool(limit_from_robots)
        self.robots = None if robots is None else tuple(robots)
        n = self.cluster.n_robots
        #: per robot: the limit (rad/s, inf: none), the wheel radius and separation (m)
        self._limits: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        if self.robots is not None:
            if len(self.robots) != n:
                raise ValueError(
                    "robots has %d entries; the cluster has %d robots" % (len(self.robots), n)
                )
            if self.limit_from_robots:
                limit = [float(robot.max_wheel_speed_radps) for robot in self.robots]
            else:
                fixed = self.wheel_speed_limit_radps
                limit = [math.inf if fixed is None else float(fixed)] * n
            self._limits = (
                np.array(limit),
                np.array([float(robot.wheel_radius_m) for robot in self.robots]),
                np.array([float(robot.wheel_separation_m) for robot in self.robots]),
            )

    def __repr__(self) -> str:
        extra = ""
        if self.robots is not None or self.limit_from_robots:
            extra = ", robots=%r, limit_from_robots=%r" % (self.robots, self.limit_from_robots)
        return "IntegratorFilter(%r, gain=%r, params=%r, wheel_speed_limit_radps=%r%s)" % (
            self.controller,
            self.gain,
            self.robot_params,
            self.wheel_speed_limit_radps,
            extra,
        )

    def with_robots(self, robots: Sequence[Any]) -> IntegratorFilter:
        """The same filter (wrapped controller, gain, model, limit) for the robots'
        own wheels and, with ``limit_from_robots``, their own top wheel speeds: ``robots``
        one :class:`~coordinator.safety.RobotGeometry` per robot, in cluster order.  Its
        memory is this filter's: a caller may keep stepping with it."""
        return IntegratorFilter(
            self.controller,
            gain=self.gain,
            params=self.robot_params,
            wheel_speed_limit_radps=self.wheel_speed_limit_radps,
            robots=robots,
            limit_from_robots=self.limit_from_robots,
        )

    def initial_memory(self) -> IntegratorMemory:
        """The wrapped controller's initial memory; no velocity command yet."""
        return IntegratorMemory(inner=self.controller.initial_memory())

    def _limit(self, V: np.ndarray) -> np.ndarray:
        limit: Any
        radius: Any
        separation: Any
        if self._limits is not None:
            limit, radius, separation = self._limits
        else:
            limit = self.wheel_speed_limit_radps
            if limit is None:
                return V
            radius, separation = (
                self.robot_params.wheel_radius_m,
                self.robot_params.wheel_separation_m,
            )
        v, w = V[0::2], V[1::2]
        half = 0.5 * separation * w
        peak = np.maximum(np.abs(v - half), np.abs(v + half)) / radius
        scale = np.where(peak > limit, limit / np.maximum(peak, 1e-300), 1.0)
        return V * np.repeat(scale, 2)

    def step(
        self, memory: IntegratorMemory, measurement: Any, reference: Any, dt_s: float
    ) -> tuple[np.ndarray, IntegratorMemory, dict[str, Any]]:
        """One period: ``(twist command (n, 2), memory, info)`` (see the class docstring)."""
        dt = _check_dt(dt_s)
        if not isinstance(memory, IntegratorMemory):
            raise TypeError("memory must be an IntegratorMemory, got %r" % (type(memory).__name__,))
        n = self.cluster.n_robots
        m = as_measurement(measurement, n, need_twist=True)
        tau, inner, info = self.controller.step(memory.inner, m, reference, dt)
        V = _state(memory.velocity, 2 * n, "velocity")
        if V is None:
            V = m.twist
            assert V is not None  # need_twist=True: as_measurement raised ValueError otherwise
        accel = self._model.acceleration(np.asarray(tau, dtype=float).reshape(2 * n), V)
        V_next = self._limit(V + self.gain * dt * accel)
        command = V_next.reshape(n, 2)
        info["velocity_command"] = command
        return command, IntegratorMemory(inner=inner, velocity=tuple(V_next.tolist())), info


# -- registry builders -----------------------------------------------------------------------
def build_smc(gains: dict[str, Any], cluster: ClusterDefinition) -> SlidingModeController:
    """``smc`` for :func:`coordinator.controllers.make_controller` (gains: :class:`SMCGains`)."""
    return SlidingModeController(SMCGains(**gains), cluster)


def build_asmc(gains: dict[str, Any], cluster: ClusterDefinition) -> AdaptiveSlidingModeController:
    """``asmc`` for :func:`coordinator.controllers.make_controller` (gains: :class:`SMCGains`)."""
    return AdaptiveSlidingModeController(SMCGains(**gains), cluster)


def build_fasmc(
    gains: dict[str, Any], cluster: ClusterDefinition
) -> FuzzyAdaptiveSlidingModeController:
    """``fasmc`` for :func:`coordinator.controllers.make_controller` (gains: :class:`SMCGains`)."""
    return FuzzyAdaptiveSlidingModeController(SMCGains(**gains), cluster)
