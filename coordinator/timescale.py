"""Time scaling: slow the reference's clock so that no robot's wheels are asked for more than
they can give.

A reference ``c(tau)`` followed on a slowed clock ``tau(t)`` with ``d tau/dt = s`` (the *time
scale*, in (0, 1]) gives the sample::

    c,   s c',   s^2 c'' + s_dot c'             (c' = dc/dtau, s_dot = ds/dt)

(:func:`scaled_sample`).  Each robot follows its point of the reference formation driving
forward with ``v_i = |p_i'|`` and turning at ``w_i = (p_i' x p_i'') / |p_i'|^2``
(:func:`~coordinator.controllers.base.desired_robot_velocities`); on the slowed clock both
are multiplied by ``s`` (the ``s_dot`` term of the acceleration is parallel to the velocity:
it does not turn), so the fastest wheel of robot ``i``, ``(|v_i| + b_i |w_i| / 2) / rho_i``,
is linear in ``s``.  The scale robot ``i`` allows at a reference time is therefore::

    s_i = headroom * max_wheel_speed_i / ((|v_i| + b_i |w_i| / 2) / rho_i)     (capped at 1)

with ``headroom`` (0.85) leaving the rest of the wheel speed to the controllers' feedback.

:class:`TimeScaler` looks ahead ``horizon_s`` along the reference (on a fixed grid of
reference times ``k * sample_period_s``, each grid point computed once and kept in the
memory, plus the current reference time) and keeps the scale below every ramp
``s_k + max_rate_per_s * (tau_k - tau)``: since the reference advances by at most one
reference second per second, a scale that falls at ``max_rate_per_s`` reaches ``s_k`` by the
time the reference reaches ``tau_k``.  Rising, the scale is rate-limited too: it is
continuous (no jump) with ``|s_dot| <= max_rate_per_s``, except at the first step, which
starts at the scale the look-ahead allows (rate 0: before it nothing followed the reference,
so there is nothing to jump from), and exactly 1.0 (with rate 0.0)
whenever no robot needs less, so runs where nothing would saturate are bit-identical to runs
without the scaler (:func:`scaled_sample` returns its argument itself at scale 1, rate 0).

Pure: no clock, no I/O; time is an argument.  The look-ahead needs ``max_rate_per_s *
horizon_s >= 1 - min_scale`` (checked) so that a demand entering the horizon never needs a
faster fall than the rate limit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from coordinator.cluster import ClusterDefinition, SingularConfigurationError
from coordinator.controllers.base import desired_robot_velocity_values
from coordinator.reference import PathHeadingError, Reference, ReferenceSample
from coordinator.safety import RobotGeometry
from protocol.config import FLOAT, Field, Schema

__all__ = [
    "TIME_SCALE",
    "TimeScaleMemory",
    "TimeScaler",
    "allowed_scale",
    "scaled_sample",
]


def _check(settings: Any) -> str | None:
    if settings.max_rate_per_s * settings.horizon_s < 1.0 - settings.min_scale:
        return (
            "max_rate_per_s * horizon_s must be >= 1 - min_scale (the look-ahead must see a "
            "demand early enough to slow down at the rate limit), got %g * %g < %g"
            % (settings.max_rate_per_s, settings.horizon_s, 1.0 - settings.min_scale)
        )
    if settings.sample_period_s > settings.horizon_s:
        return "sample_period_s must be <= horizon_s, got %g > %g" % (
            settings.sample_period_s,
            settings.horizon_s,
        )
    return None


#: the time scaler's settings (the coordinator's ``time_scaling`` bool switches it on)
TIME_SCALE = Schema(
    "TimeScaleSettings",
    [
        Field(
            "headroom",
            FLOAT,
            0.85,
            "share of each robot's top wheel speed the reference's feed-forward may use "
            "(the rest is the feedback's)",
            greater_than=0.0,
            maximum=1.0,
        ),
        Field(
            "max_rate_per_s",
            FLOAT,
            0.5,
            "fastest change of the time scale",
            unit="1/s",
            greater_than=0.0,
        ),
        Field(
            "horizon_s",
            FLOAT,
            2.0,
            "look-ahead along the reference (reference time)",
            unit="s",
            greater_than=0.0,
        ),
        Field(
            "sample_period_s",
            FLOAT,
            0.05,
            "spacing of the look-ahead's samples (reference time)",
            unit="s",
            greater_than=0.0,
        ),
        Field(
            "min_scale",
            FLOAT,
            0.05,
            "the lowest time scale (a reference that needs less still saturates)",
            greater_than=0.0,
            maximum=1.0,
        ),
    ],
    where="[time_scaling]",
    check=_check,
)


class TimeScaleMemory(NamedTuple):
    """The scaler's state between steps: ``scale`` (in (0, 1]) and ``rate`` (1/s) of the
    last step, ``started`` (False until the first step); the look-ahead cache ``first``
    (index ``k`` of the first cached grid point, reference time ``k * sample_period_s``)
    and ``allowed`` (the scale allowed at each cached grid point, in order), valid for
    the reference ``reference`` and the cluster ``cluster`` (compared by identity) and the
    robot limits ``limits`` (compared by value).  A memory carries over to the scaler of
    another cluster (a re-formed formation): the scale stays continuous, the cache is
    rebuilt."""

    scale: float = 1.0
    rate: float = 0.0
    first: int = 0
    allowed: tuple[float, ...] = ()
    reference: Any = None
    limits: tuple[tuple[float, float], ...] = ()
    started: bool = False
    cluster: Any = None


def _limits(geometry: Sequence[RobotGeometry], headroom: float) -> tuple[tuple[float, float], ...]:
    """Per robot ``(1 / (headroom * max_wheel_speed * rho), b / 2)``: the fastest wheel over
    its allowed speed is ``(|v| + b |w| / 2) * first``."""
    out = []
    for g in geometry:
        top = headroom * float(g.max_wheel_speed_radps) * float(g.wheel_radius_m)
        out.append((1.0 / top if top > 0.0 else math.inf, 0.5 * float(g.wheel_separation_m)))
    return tuple(out)


def allowed_scale(
    cluster: ClusterDefinition,
    sample: ReferenceSample,
    geometry: Sequence[RobotGeometry],
    headroom: float = 0.85,
) -> float:
    """The largest time scale in (0, 1] at which the reference sample ``(c, c', c'')``
    asks no robot's wheel for more than ``headroom`` times its top speed (rad/s):
    ``min(1, min_i headroom * max_wheel_speed_i / peak_i)`` with ``peak_i`` robot i's
    fastest wheel (rad/s) at scale 1; 1.0 when no robot's reference point moves.  Raises
    like :func:`~coordinator.controllers.base.desired_robot_velocities`."""
    return _allowed(cluster, sample, _limits(geometry, headroom))


#: from this many robots on, the allowed scale is computed on arrays (one numpy pass over
#: the robots instead of a loop of floats: 1000 robots, ~1.4 ms -> ~0.2 ms per point)
ARRAY_ROBOTS = 64
#: central-difference step along the reference (as the controllers' feed-forward), s
_STEP_S = 1e-3


def _allowed_arrays(
    cluster: ClusterDefinition, sample: ReferenceSample, limits: tuple[tuple[float, float], ...]
) -> float:
    """:func:`_allowed` on arrays (the same formulas: the robots' reference point velocity,
    its central difference along the reference's Taylor expansion, forward speed and turn
    rate, the fastest wheel over its allowed speed)."""
    c, c_dot, c_ddot = (np.asarray(x, dtype=np.float64) for x in sample)
    pad = np.zeros(cluster.size - cluster.n_pose)
    h, hh = _STEP_S, 0.5 * _STEP_S * _STEP_S

    def points(values: np.ndarray, rates: np.ndarray) -> np.ndarray:
        return np.asarray(cluster.point_velocities(np.concatenate([values, pad]), rates))

    p_dot = points(c, c_dot)
    ahead = points(c + h * c_dot + hh * c_ddot, c_dot + h * c_ddot)
    behind = points(c - h * c_dot + hh * c_ddot, c_dot - h * c_ddot)
    p_ddot = (ahead - behind) / (2.0 * h)
    speed = np.hypot(p_dot[:, 0], p_dot[:, 1])
    moving = speed >= 1e-6
    cross = p_dot[:, 0] * p_ddot[:, 1] - p_dot[:, 1] * p_ddot[:, 0]
    turn = np.where(moving, cross / np.where(moving, speed * speed, 1.0), 0.0)
    table = np.asarray(limits, dtype=np.float64)
    ratio = (np.where(moving, speed, 0.0) + table[:, 1] * np.abs(turn)) * table[:, 0]
    worst = float(ratio.max()) if len(ratio) else 0.0
    if worst <= 1.0:
        return 1.0
    return 1.0 / worst


def _allowed(
    cluster: ClusterDefinition, sample: ReferenceSample, limits: tuple[tuple[float, float], ...]
) -> float:
    if cluster.n_robots >= ARRAY_ROBOTS:
        return _allowed_arrays(cluster, sample, limits)
    c, c_dot, c_ddot = sample
    v_d, w_d, _ = desired_robot_velocity_values(
        cluster, c.tolist(), c_dot.tolist(), c_ddot.tolist(), 1e-6
    )
    worst = 0.0
    for v, w, (inv_top, half_b) in zip(v_d, w_d, limits):
        ratio = (abs(v) + half_b * abs(w)) * inv_top
        if ratio > worst:
            worst = ratio
    if worst <= 1.0:
        return 1.0
    return 1.0 / worst


class TimeScaler:
    """``TimeScaler(cluster, settings=None)``: the time scale of a reference for the robots
    of ``cluster`` (see the module docstring).  ``settings`` a :data:`TIME_SCALE` config
    (``TIME_SCALE.parse({...})``), None for the defaults."""

    def __init__(self, cluster: ClusterDefinition, settings: Any = None) -> None:
        self.cluster = cluster
        self.settings = TIME_SCALE.defaults() if settings is None else settings
        problem = _check(self.settings)
        if problem:
            raise ValueError(problem)
        self._headroom = float(self.settings.headroom)
        self._rate = float(self.settings.max_rate_per_s)
        self._horizon = float(self.settings.horizon_s)
        self._period = float(self.settings.sample_period_s)
        self._min = float(self.settings.min_scale)

    def __repr__(self) -> str:
        return "TimeScaler(%r, %r)" % (self.cluster, self.settings)

    def initial_memory(self) -> TimeScaleMemory:
        """Memory for the first step: scale 1.0, rate 0.0, not started, nothing looked at."""
        return TimeScaleMemory()

    def _allowed_at(
        self, reference: Reference, t_s: float, limits: tuple[tuple[float, float], ...]
    ) -> float:
        """The scale allowed at reference time ``t_s``, floored at ``min_scale``.  A time
        where the reference cannot be followed at all (a path heading at rest, a singular
        formation) does not constrain: the controllers meet it when they get there."""
        try:
            allowed = _allowed(self.cluster, reference.evaluate(t_s), limits)
        except (PathHeadingError, SingularConfigurationError):
            return 1.0
        return max(self._min, allowed)

    def step(
        self,
        memory: TimeScaleMemory,
        reference: Reference,
        t_ref_s: float,
        geometry: Sequence[RobotGeometry],
        dt_s: float,
    ) -> tuple[float, float, TimeScaleMemory]:
        """One step of ``dt_s`` (s, > 0) at reference time ``t_ref_s`` (s) for the robots'
        ``geometry`` (one :class:`~coordinator.safety.RobotGeometry` per robot of the
        cluster, in order).  Returns ``(scale, rate, memory)``: the time scale to use now, in
        [min_scale, 1], its rate of change over this step (1/s, ``(scale - previous) /
        dt_s``) and the memory for the next step."""
        if len(geometry) != self.cluster.n_robots:
            raise ValueError(
                "geometry has %d robots, the cluster %d" % (len(geometry), self.cluster.n_robots)
            )
        dt = float(dt_s)
        if not dt > 0.0 or not math.isfinite(dt):
            raise ValueError("dt_s must be finite and > 0, got %r" % (dt_s,))
        tau = float(t_ref_s)
        limits = _limits(geometry, self._headroom)
        period, rate_limit = self._period, self._rate
        first = int(math.ceil(tau / period))
        last = int(math.floor((tau + self._horizon) / period))
        allowed: list[float] = []
        if (
            memory.reference is reference
            and memory.cluster is self.cluster
            and memory.limits == limits
        ):
            skip = first - memory.first
            if 0 <= skip <= len(memory.allowed):
                allowed = list(memory.allowed[skip:])
        for k in range(first + len(allowed), last + 1):
            allowed.append(self._allowed_at(reference, k * period, limits))
        target = min(1.0, self._allowed_at(reference, tau, limits))
        for j, s_k in enumerate(allowed):
            if s_k < 1.0:
                ramp = s_k + rate_limit * ((first + j) * period - tau)
                if ramp < target:
                    target = ramp
        if not memory.started:  # nothing followed the reference yet: start where allowed
            scale, rate = max(self._min, target), 0.0
        else:
            previous = memory.scale
            step = rate_limit * dt
            scale = min(previous + step, target)
            if scale < previous - step:
                scale = previous - step  # a demand seen late: fall at the rate limit, no jump
            if scale > 1.0:
                scale = 1.0
            if scale < self._min:
                scale = self._min
            rate = (scale - previous) / dt
        return (
            scale,
            rate,
            TimeScaleMemory(
                scale, rate, first, tuple(allowed), reference, limits, True, self.cluster
            ),
        )


def scaled_sample(sample: ReferenceSample, scale: float, scale_rate: float) -> ReferenceSample:
    """The reference sample ``(c, c', c'')`` (derivatives per reference second) on a clock
    slowed by ``scale`` (d tau/dt, in (0, 1]) changing at ``scale_rate`` (1/s):
    ``(c, s c', s^2 c'' + s_dot c')`` (per second).  At scale 1.0 and rate 0.0 it returns
    ``sample`` itself (bit-identical)."""
    if scale == 1.0 and scale_rate == 0.0:
        return sample
    c, c_dot, c_ddot = sample
    return c, scale * c_dot, (scale * scale) * c_ddot + scale_rate * c_dot
