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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from protocol.errors import ConfigError
from protocol.mathutil import wrap_to_pi

__all__ = ["ConstantReference", "LineReference", "Reference", "ReferenceSample"]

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


def _finite_tuple(value: Any, name: str, size: int | None = None) -> tuple[float, ...]:
    """``value`` as a tuple of finite floats (of length ``size`` if given) or ConfigError."""
    try:
        items = tuple(float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ConfigError("%s must be a sequence of numbers, got %r" % (name, value)) from exc
    if size is not None and len(items) != size:
        raise ConfigError("%s must have %d values, got %d" % (name, size, len(items)))
    if not all(math.isfinite(v) for v in items):
        raise ConfigError("%s must be finite, got %r" % (name, items))
    return items


def _check_time(t_s: Any) -> float:
    t = float(t_s)
    if not math.isfinite(t):
        raise ValueError("t_s must be finite, got %r" % (t_s,))
    return t


def _check_shape(shape: Any) -> tuple[float, ...]:
    items = _finite_tuple(shape, "shape")
    if not items:
        raise ConfigError("shape must have at least one value (d_c for two robots)")
    return items


@dataclass(frozen=True, kw_only=True)
class LineReference:
    """Straight-line motion of the cluster centre at constant velocity, fixed shape.

    Keyword-only arguments:

    * ``origin_m`` - ``(x0, y0)``, centre position at ``t = 0``, m;
    * ``velocity_mps`` - ``(vx, vy)``, centre velocity, m/s;
    * ``heading_rad`` - constant cluster heading ``Q_c`` (rad, stored wrapped to (-pi, pi]),
      or ``"path"`` for the heading of motion ``atan2(vy, vx)`` (design erratum 10), which
      needs a non-zero velocity;
    * ``shape`` - the cluster shape variables after ``Q_c`` (two robots: ``(d_c,)``, the
      half spacing in m).

    ``evaluate(t_s)`` returns ``c_d = [x0 + vx t, y0 + vy t, Q_c, *shape]``,
    ``c_dot_d = [vx, vy, 0, 0...]`` and ``c_ddot_d = 0``.
    """

    origin_m: tuple[float, float]
    velocity_mps: tuple[float, float]
    shape: tuple[float, ...]
    heading_rad: float | str = "path"

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin_m", _finite_tuple(self.origin_m, "origin_m", 2))
        velocity = _finite_tuple(self.velocity_mps, "velocity_mps", 2)
        object.__setattr__(self, "velocity_mps", velocity)
        heading = self.heading_rad
        if isinstance(heading, str):
            if heading != "path":
                raise ConfigError(
                    "heading_rad must be a number (rad) or 'path', got %r" % (heading,)
                )
            if velocity == (0.0, 0.0):
                raise ConfigError("heading_rad='path' needs a non-zero velocity_mps")
        else:
            try:
                value = float(heading)
            except (TypeError, ValueError) as exc:
                raise ConfigError(
                    "heading_rad must be a number (rad) or 'path', got %r" % (heading,)
                ) from exc
            if not math.isfinite(value):
                raise ConfigError("heading_rad must be finite, got %r" % (heading,))
            object.__setattr__(self, "heading_rad", float(wrap_to_pi(value)))
        object.__setattr__(self, "shape", _check_shape(self.shape))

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


@dataclass(frozen=True)
class ConstantReference:
    """A fixed cluster pose: ``pose = (x_c, y_c, Q_c, *shape)`` (m, m, rad, shape units).

    ``Q_c`` is stored wrapped to (-pi, pi]; both derivatives are zero.
    """

    pose: tuple[float, ...]

    def __post_init__(self) -> None:
        pose = _finite_tuple(self.pose, "pose")
        if len(pose) < 4:
            raise ConfigError(
                "pose must be (x_c, y_c, Q_c, *shape) with at least one shape value, got %d "
                "values" % len(pose)
            )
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
