"""Desired cluster trajectories (references).

A reference gives the desired cluster pose/shape variables over time.  Every reference
provides ``n_pose`` and ``evaluate(t_s) -> (c_d, c_dot_d, c_ddot_d)``: three float64 arrays of
length ``n_pose`` laid out like ``c[:n_pose]`` of the cluster definition, i.e.
``[x_c, y_c, Q_c, *shape]`` (for two robots ``[x_c (m), y_c (m), Q_c (rad), d_c (m)]``), their
first and second time derivatives (per second, per second squared).  ``Q_c`` is wrapped to
(-pi, pi].  ``t_s`` is the time in seconds on whatever clock the caller uses (references are
pure functions of it: no clock is read here).

References are frozen, validated dataclasses; a bad argument raises
:class:`protocol.errors.ConfigError` (a ValueError) naming it.

The thesis line experiment (SMC family, ch. 4) is::

    LineReference(origin_m=(0.3, 0.0), velocity_mps=(0.0, 0.1), heading_rad=math.pi / 2,
                  shape=(0.25,))            # x_c = 0.3, y_c = 0.1 t, Q_c = pi/2, d_c = 0.25

and its sinusoid simulations (§4.2 and the FASMC chapter; ch. 6 for the MPC) are
``SinusoidReference.thesis_smc(shape=...)`` (``x_cd = 5 cos(0.3 t)``, ``y_cd = 15 sin(0.1 t)``)
and ``SinusoidReference.thesis_mpc(shape=...)`` (``x_cd = 10 cos(0.03 t)``,
``y_cd = 30 sin(0.01 t)``).

Kinds: :class:`ConstantReference`, :class:`LineReference`, :class:`SinusoidReference`,
:class:`CircleReference`, :class:`WaypointsReference`; :func:`make_reference` builds any of
them from a scenario-style dict.

Heading.  ``heading_rad`` is either a fixed angle (rad) or ``"path"``: the cluster heading
follows the direction of motion of the centre, ``Q_c = atan2(y_dot, x_dot)`` (erratum 10 of
docs/architecture.md §16: the thesis writes ``Q_cd = tan^-1(x_dot_cd / y_dot_cd)``, which
contradicts its own ``Q_c`` convention -- its experiments move along +y with ``Q_c = pi/2``,
while ``tan^-1(x_dot/y_dot)`` would give 0 there).  Its derivatives are exact (see
:func:`path_heading`).  The direction of motion is undefined where the centre is at rest;
what each kind does there is documented on the kind (a pure function cannot "hold the last
heading": it has no memory).

Shape.  The shape variables (``d_c`` for two robots; ``beta_c, q_c, p_c`` for three; 2n - 3
values for n robots) are constant in every reference here, as in the thesis: their
derivatives are zero.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # scipy is imported where a spline is built: an agent never needs it
    from scipy.interpolate import CubicSpline

from protocol.config import BOOL, FLOATS, POINTS, Schema
from protocol.errors import ClusterspaceError, ConfigError
from protocol.mathutil import wrap_to_pi
from protocol.params import declared, param, parse, validate

__all__ = [
    "CircleReference",
    "ConstantReference",
    "DEFAULT_REST_SPEED_MPS",
    "LineReference",
    "PathHeadingError",
    "Reference",
    "ReferenceSample",
    "SinusoidReference",
    "WaypointsReference",
    "make_reference",
    "path_heading",
]

#: Below this centre speed (m/s) the direction of motion counts as undefined (``"path"``
#: heading).  1 um/s is far below any commanded robot speed and far above rounding noise.
DEFAULT_REST_SPEED_MPS = 1e-6

#: ``(c_d, c_dot_d, c_ddot_d)``, each a float64 array of length ``n_pose``.
ReferenceSample = tuple[np.ndarray, np.ndarray, np.ndarray]


@runtime_checkable
class Reference(Protocol):
    """Interface of every reference (see the module docstring)."""

    @property
    def n_pose(self) -> int:
        """Number of cluster pose/shape variables the reference gives."""
        ...

    def evaluate(self, t_s: float) -> ReferenceSample:
        """``(c_d, c_dot_d, c_ddot_d)`` at time ``t_s`` (s)."""
        ...


def _check_time(t_s: Any) -> float:
    t = float(t_s)
    if not math.isfinite(t):
        raise ValueError("t_s must be finite, got %r" % (t_s,))
    return t


def _wrapped(angle_rad: float) -> float:
    """``angle_rad`` wrapped to (-pi, pi]; values already inside are kept bit-exact."""
    if -math.pi < angle_rad <= math.pi:
        return float(angle_rad)
    return float(wrap_to_pi(angle_rad))


# -- the parameters every kind shares, declared once -----------------------------------------
def _shape() -> Any:
    return param(
        doc="the constant cluster shape variables (two robots: [d_c], half the spacing, m; "
        "three: [beta_c rad, q_c m, p_c m])",
        kind=FLOATS,
        min_length=1,
    )


def _heading(default: Any = "path") -> Any:
    return param(
        default,
        'fixed cluster heading Q_c (stored wrapped to (-pi, pi]), or "path": the direction '
        "of motion",
        unit="rad",
        choices=("path",),
    )


def _rest_speed() -> Any:
    return param(
        DEFAULT_REST_SPEED_MPS,
        "centre speed below which the direction of motion counts as undefined",
        unit="m/s",
        minimum=0.0,
    )


def _pair(default: Any, doc: str, unit: str) -> Any:
    return param(default, doc, kind=FLOATS, unit=unit, length=2)


def _wrap_heading(obj: Any) -> float | str:
    """Store ``obj.heading_rad`` wrapped (``"path"`` as is) and return it."""
    heading = obj.heading_rad
    if not isinstance(heading, str):
        heading = _wrapped(heading)
        object.__setattr__(obj, "heading_rad", heading)
    return heading


def _check_heading_at_rest(obj: Any, heading: float | str) -> None:
    """The fallback heading wrapped to (-pi, pi], or None; only valid with ``"path"``."""
    if obj.heading_at_rest_rad is None:
        return
    if heading != "path":
        raise ConfigError("heading_at_rest_rad only applies to heading_rad='path'")
    object.__setattr__(obj, "heading_at_rest_rad", _wrapped(obj.heading_at_rest_rad))


class PathHeadingError(ClusterspaceError, ValueError):
    """``heading_rad="path"`` was evaluated where the centre is (almost) at rest.

    The direction of motion ``atan2(y_dot, x_dot)`` is undefined there.  Raised by
    ``evaluate`` of a reference without a ``heading_at_rest_rad`` fallback; the message names
    ``t_s`` and the speed.
    """


def path_heading(
    velocity_mps: Any, acceleration_mps2: Any, jerk_mps3: Any
) -> tuple[float, float, float]:
    """Heading of motion of a planar point and its exact first two time derivatives.

    From the centre velocity ``(x', y')`` (m/s), acceleration ``(x'', y'')`` (m/s^2) and jerk
    ``(x''', y''')`` (m/s^3), with ``s2 = x'^2 + y'^2`` and ``N = x' y'' - y' x''``::

        Q   = atan2(y', x')                                      rad, wrapped to (-pi, pi]
        Q'  = N / s2                                             rad/s
        Q'' = (x' y''' - y' x''') / s2 - 2 N (x' x'' + y' y'') / s2^2       rad/s^2

    (``N' = x' y''' - y' x'''`` because the ``x'' y''`` terms cancel, and
    ``s2' = 2 (x' x'' + y' y'')``.)  Raises :class:`PathHeadingError` at zero velocity.
    """
    vx, vy = (float(v) for v in velocity_mps)
    ax, ay = (float(v) for v in acceleration_mps2)
    jx, jy = (float(v) for v in jerk_mps3)
    s2 = vx * vx + vy * vy
    if s2 == 0.0:
        raise PathHeadingError("the direction of motion is undefined at zero velocity")
    cross = vx * ay - vy * ax
    q_dot = cross / s2
    q_ddot = (vx * jy - vy * jx) / s2 - 2.0 * cross * (vx * ax + vy * ay) / (s2 * s2)
    return float(wrap_to_pi(math.atan2(vy, vx))), q_dot, q_ddot


def _guarded_path_heading(
    t: float,
    velocity: Any,
    acceleration: Any,
    jerk: Any,
    heading_at_rest_rad: float | None,
    rest_speed_mps: float,
) -> tuple[float, float, float]:
    """:func:`path_heading`, or at rest the fallback (zero rates) / :class:`PathHeadingError`."""
    speed = math.hypot(float(velocity[0]), float(velocity[1]))
    if speed <= rest_speed_mps or speed == 0.0:
        if heading_at_rest_rad is None:
            raise PathHeadingError(
                "heading_rad='path' is undefined at t_s=%r: the centre speed %.3g m/s is <= "
                "rest_speed_mps=%.3g (set heading_at_rest_rad, or use a fixed heading_rad)"
                % (t, speed, rest_speed_mps)
            )
        return heading_at_rest_rad, 0.0, 0.0
    return path_heading(velocity, acceleration, jerk)


def _planar_sample(
    position: Any,
    velocity: Any,
    acceleration: Any,
    heading: tuple[float, float, float],
    shape: tuple[float, ...],
) -> ReferenceSample:
    """``(c_d, c_dot_d, c_ddot_d)`` from centre motion, ``(Q, Q', Q'')`` and constant shape."""
    zeros = [0.0] * len(shape)
    q, q_dot, q_ddot = heading
    c_d = np.array([float(position[0]), float(position[1]), q, *shape], dtype=np.float64)
    c_dot = np.array([float(velocity[0]), float(velocity[1]), q_dot, *zeros], dtype=np.float64)
    c_ddot = np.array(
        [float(acceleration[0]), float(acceleration[1]), q_ddot, *zeros], dtype=np.float64
    )
    return c_d, c_dot, c_ddot


@declared()
@dataclass(frozen=True, kw_only=True)
class LineReference:
    """Straight-line motion of the cluster centre at constant velocity, fixed shape.

    Keyword-only arguments:

    * ``origin_m`` - ``(x0, y0)``, centre position at ``t = 0``, m;
    * ``velocity_mps`` - ``(vx, vy)``, centre velocity, m/s;
    * ``heading_rad`` - constant cluster heading ``Q_c`` (rad, stored wrapped to (-pi, pi]),
      or ``"path"`` for the heading of motion ``atan2(vy, vx)`` (erratum 10 of
      docs/architecture.md §16), which needs a non-zero velocity;
    * ``shape`` - the cluster shape variables after ``Q_c`` (two robots: ``(d_c,)``, the
      half spacing in m).

    ``evaluate(t_s)`` returns ``c_d = [x0 + vx t, y0 + vy t, Q_c, *shape]``,
    ``c_dot_d = [vx, vy, 0, 0...]`` and ``c_ddot_d = 0``.
    """

    if TYPE_CHECKING:  # set by @declared (no annotation at run time: not a dataclass field)
        SCHEMA: ClassVar[Schema]

    origin_m: tuple[float, float] = _pair(dataclasses.MISSING, "centre x_c, y_c at t = 0", "m")
    velocity_mps: tuple[float, float] = _pair(dataclasses.MISSING, "centre velocity", "m/s")
    shape: tuple[float, ...] = _shape()
    heading_rad: float | str = _heading()

    def __post_init__(self) -> None:
        validate(self)
        heading = _wrap_heading(self)
        if heading == "path" and self.velocity_mps == (0.0, 0.0):
            raise ConfigError("heading_rad='path' needs a non-zero velocity_mps")

    @property
    def n_pose(self) -> int:
        """``3 + len(shape)`` (4 for two robots)."""
        return 3 + len(self.shape)

    @property
    def heading_value_rad(self) -> float:
        """The cluster heading in rad, (-pi, pi] (resolves ``"path"``)."""
        if isinstance(self.heading_rad, str):
            vx, vy = self.velocity_mps
            return float(wrap_to_pi(math.atan2(vy, vx)))  # atan2(-0.0, -1) is -pi
        return self.heading_rad

    def evaluate(self, t_s: float) -> ReferenceSample:
        """``(c_d, c_dot_d, c_ddot_d)`` at time ``t_s`` (s); see the class docstring."""
        t = _check_time(t_s)
        (x0, y0), (vx, vy) = self.origin_m, self.velocity_mps
        n_shape = len(self.shape)
        c_d = np.array([x0 + vx * t, y0 + vy * t, self.heading_value_rad, *self.shape])
        c_dot = np.array([vx, vy, 0.0] + [0.0] * n_shape)
        return c_d, c_dot, np.zeros(self.n_pose)


@declared()
@dataclass(frozen=True)
class ConstantReference:
    """A fixed cluster pose: ``pose = (x_c, y_c, Q_c, *shape)`` (m, m, rad, shape units).

    ``Q_c`` is stored wrapped to (-pi, pi]; both derivatives are zero.
    """

    if TYPE_CHECKING:  # set by @declared (no annotation at run time: not a dataclass field)
        SCHEMA: ClassVar[Schema]

    pose: tuple[float, ...] = param(
        doc="the whole cluster pose [x_c m, y_c m, Q_c rad, shape...]", kind=FLOATS, min_length=4
    )

    def __post_init__(self) -> None:
        validate(self)
        pose = self.pose
        pose = (pose[0], pose[1], float(wrap_to_pi(pose[2]))) + pose[3:]
        object.__setattr__(self, "pose", pose)

    @property
    def n_pose(self) -> int:
        """``len(pose)`` (4 for two robots)."""
        return len(self.pose)

    def evaluate(self, t_s: float) -> ReferenceSample:
        """``(pose, 0, 0)`` whatever the time ``t_s`` (s, must be finite)."""
        _check_time(t_s)
        return np.array(self.pose), np.zeros(self.n_pose), np.zeros(self.n_pose)


@declared()
@dataclass(frozen=True, kw_only=True)
class SinusoidReference:
    """The thesis's sinusoidal centre path, fixed shape.

    ``x_c = ox + ax cos(wx t + phix)``, ``y_c = oy + ay sin(wy t + phiy)`` (m, ``t`` in s).

    Keyword-only arguments:

    * ``amplitude_m`` - ``(ax, ay)``, m;
    * ``angular_rate_radps`` - ``(wx, wy)``, rad/s;
    * ``phase_rad`` - ``(phix, phiy)``, rad, default ``(0, 0)``;
    * ``offset_m`` - ``(ox, oy)``, m, default ``(0, 0)``;
    * ``shape`` - the constant shape variables (two robots: ``(d_c,)``, m);
    * ``heading_rad`` - fixed ``Q_c`` (rad, stored wrapped) or ``"path"`` (default): the
      heading of motion ``atan2(y_dot, x_dot)`` with the exact derivatives of
      :func:`path_heading`.  The thesis's ``Q_cd = tan^-1(x_dot_cd / y_dot_cd)`` is design
      erratum 10: at ``t = 0`` the thesis path moves along +y, which its own convention calls
      ``Q_c = pi/2``, whereas ``tan^-1(0 / 1.5) = 0``;
    * ``heading_at_rest_rad`` - only with ``"path"``: where the centre speed is
      ``<= rest_speed_mps`` (a sinusoid can stop, e.g. when one axis is still), ``evaluate``
      returns this heading with zero rates; ``None`` (default) makes ``evaluate`` raise
      :class:`PathHeadingError` there instead.  Near such points ``Q_c'`` grows like
      ``|accel| / speed``: prefer a fixed heading for paths that stop;
    * ``rest_speed_mps`` - that speed threshold, m/s (default :data:`DEFAULT_REST_SPEED_MPS`).

    ``heading_rad="path"`` with ``ax wx = ay wy = 0`` (a path that never moves) is rejected.
    The thesis presets are :meth:`thesis_smc` and :meth:`thesis_mpc`; neither thesis path
    ever stops (its minimum speeds are about 0.72 and 0.14 m/s).
    """

    if TYPE_CHECKING:  # set by @declared (no annotation at run time: not a dataclass field)
        SCHEMA: ClassVar[Schema]

    #: The thesis's sinusoids: §4.2/§5 (SMC family) and ch. 6 (MPC).
    PRESETS: ClassVar[dict[str, dict[str, tuple[float, float]]]] = {
        "thesis_smc": {"amplitude_m": (5.0, 15.0), "angular_rate_radps": (0.3, 0.1)},
        "thesis_mpc": {"amplitude_m": (10.0, 30.0), "angular_rate_radps": (0.03, 0.01)},
    }

    amplitude_m: tuple[float, float] = _pair(dataclasses.MISSING, "amplitudes a_x, a_y", "m")
    angular_rate_radps: tuple[float, float] = _pair(
        dataclasses.MISSING, "angular rates w_x, w_y", "rad/s"
    )
    shape: tuple[float, ...] = _shape()
    phase_rad: tuple[float, float] = _pair((0.0, 0.0), "phases phi_x, phi_y", "rad")
    offset_m: tuple[float, float] = _pair((0.0, 0.0), "centre offsets o_x, o_y", "m")
    heading_rad: float | str = _heading()
    heading_at_rest_rad: float | None = param(
        None,
        "path heading only: the heading where the centre is at rest (unset: evaluate raises there)",
        unit="rad",
        nullable=True,
    )
    rest_speed_mps: float = _rest_speed()

    def __post_init__(self) -> None:
        validate(self)
        amplitude, rate = self.amplitude_m, self.angular_rate_radps
        heading = _wrap_heading(self)
        if heading == "path" and amplitude[0] * rate[0] == 0 and amplitude[1] * rate[1] == 0:
            raise ConfigError(
                "heading_rad='path' needs a moving path, but amplitude_m * angular_rate_radps "
                "is zero on both axes"
            )
        _check_heading_at_rest(self, heading)

    @classmethod
    def thesis_smc(cls, *, shape: Any, **overrides: Any) -> SinusoidReference:
        """``x_cd = 5 cos(0.3 t)``, ``y_cd = 15 sin(0.1 t)`` (m), path heading (thesis §4.2).

        Starts at (5, 0) m moving along +y (``Q_c = pi/2``).  ``overrides`` are further
        keyword arguments of the class (e.g. ``heading_rad``).
        """
        return cls(**{**cls.PRESETS["thesis_smc"], "shape": shape, **overrides})

    @classmethod
    def thesis_mpc(cls, *, shape: Any, **overrides: Any) -> SinusoidReference:
        """``x_cd = 10 cos(0.03 t)``, ``y_cd = 30 sin(0.01 t)`` (m), path heading (thesis ch. 6)."""
        return cls(**{**cls.PRESETS["thesis_mpc"], "shape": shape, **overrides})

    @property
    def n_pose(self) -> int:
        """``3 + len(shape)`` (4 for two robots)."""
        return 3 + len(self.shape)

    def evaluate(self, t_s: float) -> ReferenceSample:
        """``(c_d, c_dot_d, c_ddot_d)`` at time ``t_s`` (s); see the class docstring."""
        t = _check_time(t_s)
        (ax, ay), (wx, wy) = self.amplitude_m, self.angular_rate_radps
        (px, py), (ox, oy) = self.phase_rad, self.offset_m
        cx, sx = math.cos(wx * t + px), math.sin(wx * t + px)
        cy, sy = math.cos(wy * t + py), math.sin(wy * t + py)
        position = (ox + ax * cx, oy + ay * sy)
        velocity = (-ax * wx * sx, ay * wy * cy)
        acceleration = (-ax * wx * wx * cx, -ay * wy * wy * sy)
        if isinstance(self.heading_rad, str):
            jerk = (ax * wx**3 * sx, -ay * wy**3 * cy)
            heading = _guarded_path_heading(
                t, velocity, acceleration, jerk, self.heading_at_rest_rad, self.rest_speed_mps
            )
        else:
            heading = (self.heading_rad, 0.0, 0.0)
        return _planar_sample(position, velocity, acceleration, heading, self.shape)


@declared()
@dataclass(frozen=True, kw_only=True)
class CircleReference:
    """Uniform circular motion of the centre, fixed shape.

    ``theta = w t + phi``; ``x_c = cx + r cos(theta)``, ``y_c = cy + r sin(theta)`` (m).

    Keyword-only arguments: ``center_m`` ``(cx, cy)`` (m), ``radius_m`` ``r > 0`` (m),
    ``angular_rate_radps`` ``w`` (rad/s; positive = counter-clockwise), ``phase_rad`` ``phi``
    (rad, default 0), ``shape`` (constant), ``heading_rad`` fixed (rad, stored wrapped) or
    ``"path"`` (default; needs ``w != 0``).  The centre speed is ``r |w|``.  With ``"path"``
    the heading is the tangent, ``Q_c = theta + sign(w) pi/2`` (wrapped), ``Q_c' = w``,
    ``Q_c'' = 0`` (exactly what :func:`path_heading` gives on a circle).
    """

    if TYPE_CHECKING:  # set by @declared (no annotation at run time: not a dataclass field)
        SCHEMA: ClassVar[Schema]

    center_m: tuple[float, float] = _pair(dataclasses.MISSING, "circle centre c_x, c_y", "m")
    radius_m: float = param(doc="circle radius", unit="m", greater_than=0.0)
    angular_rate_radps: float = param(
        doc="angular rate w (positive: counter-clockwise)", unit="rad/s"
    )
    shape: tuple[float, ...] = _shape()
    phase_rad: float = param(0.0, "phase phi at t = 0", unit="rad")
    heading_rad: float | str = _heading()

    def __post_init__(self) -> None:
        validate(self)
        heading = _wrap_heading(self)
        if heading == "path" and self.angular_rate_radps == 0.0:
            raise ConfigError("heading_rad='path' needs a non-zero angular_rate_radps")

    @property
    def n_pose(self) -> int:
        """``3 + len(shape)`` (4 for two robots)."""
        return 3 + len(self.shape)

    @property
    def speed_mps(self) -> float:
        """The (constant) centre speed ``r |w|``, m/s."""
        return self.radius_m * abs(self.angular_rate_radps)

    def evaluate(self, t_s: float) -> ReferenceSample:
        """``(c_d, c_dot_d, c_ddot_d)`` at time ``t_s`` (s); see the class docstring."""
        t = _check_time(t_s)
        (cx, cy), r, w = self.center_m, self.radius_m, self.angular_rate_radps
        theta = w * t + self.phase_rad
        cos_t, sin_t = math.cos(theta), math.sin(theta)
        position = (cx + r * cos_t, cy + r * sin_t)
        velocity = (-r * w * sin_t, r * w * cos_t)
        acceleration = (-r * w * w * cos_t, -r * w * w * sin_t)
        if isinstance(self.heading_rad, str):
            heading = (float(wrap_to_pi(theta + math.copysign(math.pi / 2, w))), w, 0.0)
        else:
            heading = (self.heading_rad, 0.0, 0.0)
        return _planar_sample(position, velocity, acceleration, heading, self.shape)


def _spline_stop(
    spline: CubicSpline, skip_ends: bool, rest_speed_mps: float
) -> tuple[float, float] | None:
    """``(t_s, speed_mps)`` of the first local speed minimum or knot with speed <= rest speed.

    Exact per segment: the velocity of a cubic is quadratic, so the squared speed is a
    quartic whose extrema are the real roots of a cubic.  ``skip_ends`` ignores the rest
    points at the two ends of a clamped (open) spline.
    """
    knots, coeffs = spline.x, spline.c  # coeffs[:, k, axis]: c0 tau^3 + c1 tau^2 + c2 tau + c3
    n_seg = len(knots) - 1
    poly = np.polynomial.Polynomial
    for k in range(n_seg):
        h = float(knots[k + 1] - knots[k])
        vel = [
            poly([coeffs[2, k, d], 2.0 * coeffs[1, k, d], 3.0 * coeffs[0, k, d]]) for d in (0, 1)
        ]
        extrema = (vel[0] ** 2 + vel[1] ** 2).deriv().roots()
        candidates = [0.0, h] + [
            float(root.real)
            for root in np.atleast_1d(extrema)
            if abs(root.imag) <= 1e-9 * h and 0.0 <= root.real <= h
        ]
        tol = 1e-6 * h
        for tau in sorted(candidates):
            if skip_ends and ((k == 0 and tau <= tol) or (k == n_seg - 1 and tau >= h - tol)):
                continue
            speed = math.hypot(float(vel[0](tau)), float(vel[1](tau)))
            if speed <= rest_speed_mps:
                return float(knots[k]) + tau, speed
    return None


def _limit_heading(
    acceleration: np.ndarray, jerk: np.ndarray, h: float, sign: float
) -> float | None:
    """Direction of motion as an end of a clamped spline is approached (``v(end) = 0``).

    Near the end ``v = a tau + j tau^2 / 2`` exactly (``tau = t - t_end``, of sign ``sign``),
    so the direction tends to that of ``sign * a``, or of ``j`` if ``a`` vanishes.
    """
    a_norm, j_norm = float(np.hypot(*acceleration)), float(np.hypot(*jerk))
    if a_norm > 0.0 and a_norm > 1e-9 * j_norm * h:
        direction = sign * acceleration
    elif j_norm > 0.0:
        direction = jerk
    else:
        return None
    return float(wrap_to_pi(math.atan2(direction[1], direction[0])))


@declared()
@dataclass(frozen=True, kw_only=True)
class WaypointsReference:
    """A smooth centre path through waypoints: one cubic spline in time per axis, fixed shape.

    Keyword-only arguments:

    * ``waypoints_m`` - ``[(x, y), ...]`` (m), at least 2 (3 if ``closed``);
    * exactly one of ``speed_mps`` (the knot times are ``t_0 = 0`` and then the cumulative
      chord length / speed, so the *average* chord speed is ``speed_mps``; consecutive
      waypoints must differ) and ``times_s`` (strictly increasing knot times, s; one per
      waypoint, plus one for the return to the first waypoint if ``closed``).  The knot
      times are :attr:`knot_times_s`;
    * ``shape`` - the constant shape variables;
    * ``heading_rad`` - fixed (rad, stored wrapped) or ``"path"`` (default);
    * ``closed`` - ``False`` (default): a **clamped** spline (zero velocity at both ends), so
      the centre starts and ends at rest, and ``evaluate`` holds the first waypoint for
      ``t <= t_0`` and the last for ``t >= t_end`` with zero derivatives (the hold joins
      with continuous position and velocity; the acceleration jumps there).  ``True``: the
      path returns to the first waypoint through a **periodic** spline (continuous up to the
      second derivative through the closing point) and repeats with period
      ``t_end - t_0`` for every ``t`` (no hold);
    * ``rest_speed_mps`` - the speed (m/s) below which the centre counts as at rest.

    Like any interpolating cubic spline, the path can bulge beyond the polygon through the
    waypoints at sharp turns.

    Heading ``"path"``: :func:`path_heading` along the spline (``Q_c''`` jumps at the knots,
    where the spline's jerk does).  An open spline is at rest at its ends; there, in the
    short windows next to them where the speed is ``<= rest_speed_mps``, and in the holds,
    the heading is the limit of the direction of motion at that end (computed from the
    spline's acceleration/jerk at the end) with zero rates.  A spline that stops anywhere
    else (e.g. waypoints that reverse along a line) has no defined heading there and is
    rejected when built (ConfigError): use a fixed ``heading_rad`` for such paths.
    """

    if TYPE_CHECKING:  # set by @declared (no annotation at run time: not a dataclass field)
        SCHEMA: ClassVar[Schema]

    waypoints_m: tuple[tuple[float, float], ...] = param(
        doc="the waypoints [[x, y], ...] (at least 2; 3 if closed)",
        kind=POINTS,
        unit="m",
        min_length=2,
    )
    shape: tuple[float, ...] = _shape()
    speed_mps: float | None = param(
        None,
        "average chord speed that sets the knot times (give this or times_s)",
        unit="m/s",
        greater_than=0.0,
        nullable=True,
    )
    times_s: tuple[float, ...] | None = param(
        None,
        "strictly increasing knot times, one per waypoint (+1 if closed; give this or speed_mps)",
        kind=FLOATS,
        unit="s",
        nullable=True,
    )
    heading_rad: float | str = _heading()
    closed: bool = param(
        False,
        "true: a periodic spline back to the first waypoint; false: clamped, at rest at both ends",
        kind=BOOL,
    )
    rest_speed_mps: float = _rest_speed()
    _spline: CubicSpline = field(init=False, repr=False, compare=False)
    _knots: np.ndarray = field(init=False, repr=False, compare=False)
    _end_headings: tuple[float, float] | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        validate(self)
        points = self.waypoints_m
        if self.closed and len(points) < 3:
            raise ConfigError(
                "waypoints_m needs at least 3 waypoints for a closed path, got %d" % len(points)
            )
        heading = _wrap_heading(self)
        rest_speed = self.rest_speed_mps

        knot_points = np.array(points + ((points[0],) if self.closed else ()), dtype=np.float64)
        knots = self._knot_times(knot_points)
        from scipy.interpolate import CubicSpline

        spline = CubicSpline(
            knots,
            knot_points,
            axis=0,
            bc_type="periodic" if self.closed else "clamped",
            extrapolate="periodic" if self.closed else False,
        )
        end_headings = None
        if heading == "path":
            stop = _spline_stop(spline, not self.closed, rest_speed)
            if stop is not None:
                raise ConfigError(
                    "heading_rad='path' is undefined: the spline through waypoints_m stops "
                    "(speed %.3g m/s) at t = %.6g s; move the waypoints/times_s or use a "
                    "fixed heading_rad" % (stop[1], stop[0])
                )
            if not self.closed:
                h_first, h_last = knots[1] - knots[0], knots[-1] - knots[-2]
                start = _limit_heading(spline(knots[0], 2), spline(knots[0], 3), h_first, 1.0)
                end = _limit_heading(spline(knots[-1], 2), spline(knots[-1], 3), h_last, -1.0)
                if start is None or end is None:
                    raise ConfigError(
                        "heading_rad='path' needs a moving path, but the waypoints_m coincide"
                    )
                end_headings = (start, end)
        object.__setattr__(self, "_knots", knots)
        object.__setattr__(self, "_spline", spline)
        object.__setattr__(self, "_end_headings", end_headings)

    def _knot_times(self, knot_points: np.ndarray) -> np.ndarray:
        """Validate ``speed_mps`` / ``times_s`` (normalising them) and return the knot times."""
        if (self.speed_mps is None) == (self.times_s is None):
            raise ConfigError("give exactly one of speed_mps and times_s")
        if self.speed_mps is not None:
            speed = self.speed_mps
            chords = np.hypot(*np.diff(knot_points, axis=0).T)
            if np.any(chords == 0.0):
                k = int(np.argmax(chords == 0.0))
                raise ConfigError(
                    "waypoints_m %d and %d coincide: speed_mps timing needs distinct "
                    "consecutive waypoints (or give times_s)" % (k, (k + 1) % len(self.waypoints_m))
                )
            return np.concatenate(([0.0], np.cumsum(chords) / speed))
        times = tuple(self.times_s or ())
        if len(times) != len(knot_points):
            raise ConfigError(
                "times_s must have %d values (one per waypoint%s), got %d"
                % (len(knot_points), " and the return" if self.closed else "", len(times))
            )
        if not all(b > a for a, b in zip(times, times[1:])):
            raise ConfigError("times_s must be strictly increasing, got %r" % (times,))
        return np.array(times, dtype=np.float64)

    @property
    def n_pose(self) -> int:
        """``3 + len(shape)`` (4 for two robots)."""
        return 3 + len(self.shape)

    @property
    def knot_times_s(self) -> tuple[float, ...]:
        """Time (s) at each waypoint, plus the return to the first one if ``closed``."""
        return tuple(float(t) for t in self._knots)

    def evaluate(self, t_s: float) -> ReferenceSample:
        """``(c_d, c_dot_d, c_ddot_d)`` at time ``t_s`` (s); see the class docstring."""
        t = _check_time(t_s)
        knots = self._knots
        t0, t_end = float(knots[0]), float(knots[-1])
        if not self.closed and (t <= t0 or t >= t_end):
            at_start = t <= t0
            rest_position = self.waypoints_m[0 if at_start else -1]
            if self._end_headings is None:
                heading = (float(self.heading_rad), 0.0, 0.0)
            else:
                heading = (self._end_headings[0 if at_start else 1], 0.0, 0.0)
            return _planar_sample(rest_position, (0.0, 0.0), (0.0, 0.0), heading, self.shape)
        spline = self._spline
        position, velocity, acceleration = spline(t), spline(t, 1), spline(t, 2)
        if isinstance(self.heading_rad, str):
            speed = float(np.hypot(*velocity))
            if speed <= self.rest_speed_mps and self._end_headings is not None:
                # only in the windows at the rest ends (interior stops are rejected when built)
                nearer_end = 0 if t - t0 <= t_end - t else 1
                heading = (self._end_headings[nearer_end], 0.0, 0.0)
            else:
                heading = _guarded_path_heading(
                    t, velocity, acceleration, spline(t, 3), None, self.rest_speed_mps
                )
        else:
            heading = (self.heading_rad, 0.0, 0.0)
        return _planar_sample(position, velocity, acceleration, heading, self.shape)


#: ``make_reference`` kinds.
_KINDS: dict[str, Any] = {
    "constant": ConstantReference,
    "line": LineReference,
    "sinusoid": SinusoidReference,
    "circle": CircleReference,
    "waypoints": WaypointsReference,
}


def make_reference(spec: Mapping[str, Any], n_pose: int, where: str | None = None) -> Reference:
    """Build a reference from a scenario-style mapping (e.g. a TOML table).

    ``spec["kind"]`` is one of ``"constant"``, ``"line"``, ``"sinusoid"``, ``"circle"``,
    ``"waypoints"``; every other key is a parameter of that class, declared in its
    ``SCHEMA`` (:class:`ConstantReference`: ``pose``; :class:`LineReference`: ``origin_m``,
    ``velocity_mps``, ``heading_rad``, ``shape``; ...), e.g.
    ``{"kind": "circle", "center_m": [0, 0], "radius_m": 1.0, "angular_rate_radps": 0.1,
    "shape": [0.25]}``.  A ``"sinusoid"`` may name ``"preset": "thesis_smc"`` or
    ``"thesis_mpc"``, which supplies ``amplitude_m`` and ``angular_rate_radps``; keys given
    explicitly override the preset.  ``n_pose`` is the cluster's number of pose/shape
    variables (4 for two robots, 6 for three); the reference must match it.  ``where``
    names the table in error texts (``[reference].radius_m must be > 0, got -1``).

    Raises ConfigError naming the offending key: unknown or missing keys, an unknown kind or
    preset, bad values (the classes' declarations and rules), or a shape of the wrong length.
    """
    at = "%s: " % where if where else ""
    if not isinstance(spec, Mapping):
        raise ConfigError(
            "%sreference spec must be a mapping (dict or TOML table) with a 'kind', got %r"
            % (at, spec)
        )
    if isinstance(n_pose, bool) or not isinstance(n_pose, int) or n_pose < 4:
        raise ConfigError("n_pose must be an integer >= 4, got %r" % (n_pose,))
    kinds = ", ".join(sorted(_KINDS))
    if "kind" not in spec:
        raise ConfigError("%sreference spec needs the key 'kind' (one of %s)" % (at, kinds))
    kind = spec["kind"]
    if not isinstance(kind, str) or kind not in _KINDS:
        raise ConfigError("%sunknown reference kind %r: kind must be one of %s" % (at, kind, kinds))
    cls = _KINDS[kind]
    schema = cls.SCHEMA
    allowed = set(schema.keys()) | {"kind"}
    if cls is SinusoidReference:
        allowed.add("preset")
    for key in spec:
        if key not in allowed:
            raise ConfigError(
                "%sunknown key %r in a %r reference spec (allowed: %s)"
                % (at, key, kind, ", ".join(sorted(allowed)))
            )
    kwargs = {key: value for key, value in spec.items() if key not in ("kind", "preset")}
    if "preset" in spec:
        preset = spec["preset"]
        if not isinstance(preset, str) or preset not in SinusoidReference.PRESETS:
            raise ConfigError(
                "%sunknown sinusoid preset %r: preset must be one of %s"
                % (at, preset, ", ".join(sorted(SinusoidReference.PRESETS)))
            )
        kwargs = {**SinusoidReference.PRESETS[preset], **kwargs}
    for name, f in schema.fields.items():
        if f.required and name not in kwargs:
            raise ConfigError("%sa %r reference spec needs the key %r" % (at, kind, name))
    reference: Reference = parse(cls, kwargs, where)
    if reference.n_pose != n_pose:
        key = "pose" if cls is ConstantReference else "shape"
        raise ConfigError(
            "%s%s gives %d cluster pose/shape variables but the cluster has n_pose = %d (%s "
            "must have %d values)"
            % (at, key, reference.n_pose, n_pose, key, n_pose if key == "pose" else n_pose - 3)
        )
    return reference


def reference_schemas() -> dict[str, Any]:
    """``{kind: Schema}`` of every reference kind (for ``--help`` and the doc tables)."""
    return {kind: cls.SCHEMA for kind, cls in sorted(_KINDS.items())}
