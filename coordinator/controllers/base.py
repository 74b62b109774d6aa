"""Pieces every cluster-space controller shares: measurements, robot-frame errors, references.

* :class:`Measurement` - what a controller receives each period: the robot vector ``r`` and,
  when known, the measured robot twists ``V = [v1, w1, v2, w2, ...]``.
* :func:`robot_frame_errors` - thesis §4.1.1 (and §5.2.1, §6.3.1): the weighted cluster error
  ``Delta c = W (c_d - c)``, mapped to robot point displacements ``J^-1 Delta c``, with the
  heading error replaced by the direction of that displacement (``theta_ie = atan2(dy, dx) -
  q_i``, erratum 7's ``atan2``) and rotated into each robot's frame: ``(x_ie, y_ie, theta_ie)``.
* :func:`desired_robot_velocities` - ``v_id, w_id``: the forward speed and turn rate a
  non-holonomic robot needs to follow its point of the reference formation, from
  ``(c_d, c_dot_d, c_ddot_d)``.

Pure functions of their arguments (numpy), no clock, no I/O.  The per-period arithmetic runs
on Python floats (numpy's per-call overhead dominates for a few robots); every piece of
cluster math comes from the cluster itself, through the float-level methods of
:class:`~coordinator.cluster.ClusterDefinition` (``forward_values``, ``pose_error_values``,
``point_velocity_values``: closed forms for the two- and three-robot clusters).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from coordinator.arrays import as_finite_vector
from coordinator.cluster import ClusterDefinition
from protocol.config import Field, Schema
from protocol.mathutil import wrap_to_pi

__all__ = [
    "Measurement",
    "gain_values",
    "renamed",
    "RobotFrameErrors",
    "as_measurement",
    "desired_robot_velocities",
    "desired_robot_velocity_values",
    "reference_arrays",
    "robot_frame_error_values",
    "robot_frame_errors",
]

#: central-difference step along the reference's Taylor expansion, s (see
#: :func:`desired_robot_velocities`)
_REFERENCE_STEP_S = 1e-3


class Measurement(NamedTuple):
    """One period's measurement of the cluster.

    ``r``: ``(3n,)`` robot poses ``[x1, y1, q1, ...]`` (m, rad); ``twist``: ``(2n,)`` measured
    ``[v1, w1, ...]`` (m/s, rad/s) or None when the caller has none.
    """

    r: np.ndarray
    twist: np.ndarray | None = None


def as_measurement(value: Any, n_robots: int, need_twist: bool = False) -> Measurement:
    """Normalise a controller's ``measurement`` argument (a Measurement or a bare ``r``).

    Raises ValueError for a wrong shape or non-finite values, or if ``need_twist`` and no
    twist was given.
    """
    if isinstance(value, Measurement):
        r, twist = value.r, value.twist
    else:
        r, twist = value, None
    r = np.asarray(r, dtype=float)
    if r.shape != (3 * n_robots,):
        raise ValueError("measurement r must have shape (%d,), got %s" % (3 * n_robots, r.shape))
    if not all(map(math.isfinite, r.tolist())):
        raise ValueError("measurement r must be finite, got %r" % (r.tolist(),))
    if twist is not None:
        twist = np.asarray(twist, dtype=float)
        if twist.shape != (2 * n_robots,):
            raise ValueError(
                "measurement twist must have shape (%d,), got %s" % (2 * n_robots, twist.shape)
            )
        if not all(map(math.isfinite, twist.tolist())):
            raise ValueError("measurement twist must be finite, got %r" % (twist.tolist(),))
    elif need_twist:
        raise ValueError("this controller needs the measured robot twists (Measurement.twist)")
    return Measurement(r, twist)


def reference_arrays(reference: Any, n_pose: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(c_d, c_dot_d, c_ddot_d)`` as finite float arrays of shape ``(n_pose,)`` (ValueError)."""
    try:
        c_d, c_dot_d, c_ddot_d = reference
    except (TypeError, ValueError) as exc:
        raise ValueError(
            "reference must be the tuple (c_d, c_dot_d, c_ddot_d) from Reference.evaluate"
        ) from exc
    out = []
    for name, value in (("c_d", c_d), ("c_dot_d", c_dot_d), ("c_ddot_d", c_ddot_d)):
        arr = np.asarray(value, dtype=float)
        if arr.shape != (n_pose,):
            raise ValueError(
                "reference %s must have shape (%d,), got %s" % (name, n_pose, arr.shape)
            )
        if not all(map(math.isfinite, arr.tolist())):
            raise ValueError("reference %s must be finite, got %r" % (name, arr.tolist()))
        out.append(arr)
    return out[0], out[1], out[2]


def _plain(value: Any) -> Any:
    """numpy arrays and scalars as the Python values a gains table holds (lists, floats)."""
    if isinstance(value, (np.ndarray, np.generic)):
        return value.tolist()
    return value


def gain_values(
    schema: Schema,
    given: Mapping[str, Any],
    defaults: Mapping[str, Any] | None = None,
    scalars: tuple[str, ...] = (),
) -> dict[str, Any]:
    """The validated gains of a controller: ``given`` checked against its declaration.

    ``schema`` the controller kind's declaration (``GAINS`` of its module); ``given`` the
    keys set (keyword arguments or a scenario's ``[controller]`` table, numpy values
    accepted); missing keys take ``defaults[key]`` if given (a default rule sized to the
    cluster), else the declared default.  ``scalars`` names list fields that also take one
    number (turned into a one-value list).  Returns ``{name: value}`` for every declared
    gain; raises ConfigError naming the key for an unknown key or a bad value.
    """
    plain = {}
    for key, value in given.items():
        value = _plain(value)
        if key in scalars and isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value]
        plain[key] = value
    return schema.parse(plain, None, True, defaults)._asdict()


def renamed(field: Field, name: str, **changes: Any) -> Field:
    """``field`` declared under another key ``name``: same kind, doc, unit and rules, except
    the keyword arguments of :class:`~protocol.config.Field` given in ``changes`` (e.g. another
    ``default`` and ``doc``)."""
    rules = dict(
        minimum=field.minimum,
        maximum=field.maximum,
        choices=field.choices,
        length=field.length,
        check=field.check,
        nullable=field.nullable,
        unit=field.unit,
        greater_than=field.greater_than,
        less_than=field.less_than,
        min_length=field.min_length,
        max_length=field.max_length,
    )
    default = changes.pop("default", field.default)
    doc = changes.pop("doc", field.doc)
    rules.update(changes)
    return Field(name, field.kind, default, doc, **rules)


class RobotFrameErrors(NamedTuple):
    """Result of :func:`robot_frame_errors` (arrays of shape ``(n,)`` unless noted).

    ``cluster`` the measured cluster vector ``c``; ``error`` ``E_c = c_d - c`` (``n_pose``,
    angles wrapped); ``displacement`` ``(n, 2)`` the robot point displacements
    ``J^-1 W E_c`` (m); ``x_e``, ``y_e`` (m) that displacement in each robot's frame;
    ``theta_e`` (rad) ``atan2(dy, dx) - q_i`` wrapped to (-pi, pi].
    """

    cluster: np.ndarray
    error: np.ndarray
    displacement: np.ndarray
    x_e: np.ndarray
    y_e: np.ndarray
    theta_e: np.ndarray


def robot_frame_errors(
    cluster: ClusterDefinition, r: np.ndarray, c_d: np.ndarray, weights: np.ndarray
) -> RobotFrameErrors:
    """Thesis §4.1.1: per-robot errors ``(x_ie, y_ie, theta_ie)`` of the formation.

    ``r`` the robot vector, ``c_d`` the desired pose/shape (``n_pose``), ``weights`` the
    diagonal of ``W`` (``n_pose``, > 0).  A robot whose displacement is exactly zero gets
    ``theta_e = 0`` (``atan2(0, 0) - q_i`` would point it at the world's x axis).  Raises
    ValueError for malformed inputs and SingularConfigurationError like ``cluster.forward``.
    """
    c, error, disp, x_e, y_e, theta_e = robot_frame_error_values(cluster, r, c_d, weights)
    return RobotFrameErrors(
        np.array(c),
        np.array(error),
        np.array(disp).reshape(cluster.n_robots, 2),
        np.array(x_e),
        np.array(y_e),
        np.array(theta_e),
    )


def desired_robot_velocities(
    cluster: ClusterDefinition,
    c_d: np.ndarray,
    c_dot_d: np.ndarray,
    c_ddot_d: np.ndarray,
    min_speed_mps: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(v_d, w_d, heading_d)`` per robot for the reference sample ``(c_d, c_dot_d, c_ddot_d)``.

    Each robot's reference point moves with ``p_dot = J^-1(c_d) c_dot_d`` (its position rows);
    a non-holonomic robot follows it driving forward with ``v_d = |p_dot|`` (m/s) along
    ``heading_d = atan2(p_dot)`` (rad) and turning at ``w_d = (p_dot x p_ddot) / |p_dot|^2``
    (rad/s).  ``p_ddot`` is the central difference of ``p_dot`` along the reference's own
    second-order Taylor expansion (step 1 ms: exact for references whose ``c_ddot_d`` is
    constant over it, and otherwise O(1e-6) relative).  Where ``|p_dot| < min_speed_mps`` the
    robot's reference is at rest: ``v_d = w_d = 0`` and ``heading_d`` is NaN.  Raises
    SingularConfigurationError like ``cluster.point_velocities``.
    """
    v_d, w_d, heading = desired_robot_velocity_values(
        cluster,
        np.asarray(c_d, dtype=float).tolist(),
        np.asarray(c_dot_d, dtype=float).tolist(),
        np.asarray(c_ddot_d, dtype=float).tolist(),
        min_speed_mps,
    )
    return np.array(v_d), np.array(w_d), np.array(heading)


# -- the float-level implementation ---------------------------------------------------------
#
# Shared by the functions above and the kinematic controller's loop (which keeps the lists:
# coordinator/controllers/kinematic.py).  Inputs are validated with the checks (and
# messages) of the cluster's public methods; the cluster math is the cluster's.


def _finite(values: list[float]) -> bool:
    return all(map(math.isfinite, values))


def _floats(value: Any, size: int, name: str) -> list[float]:
    """``as_finite_vector(value, size, name).tolist()``, with its errors (cheaper)."""
    arr = np.asarray(value, dtype=float)
    if arr.shape == (size,):
        items = arr.tolist()
        if _finite(items):
            return items
    return as_finite_vector(value, size, name).tolist()  # raises


def _point_values(
    cluster: ClusterDefinition, c_pose: list[float], c_dot_pose: list[float]
) -> list[float]:
    """``cluster.point_velocity_values`` for the pose/shape values ``c_pose`` (headings 0);
    malformed or non-finite input raises the error of ``cluster.point_velocities``."""
    n_pose = cluster.n_pose
    if len(c_pose) == n_pose == len(c_dot_pose) and _finite(c_pose) and _finite(c_dot_pose):
        return cluster.point_velocity_values(c_pose, c_dot_pose)
    c_full = np.concatenate([c_pose, np.zeros(cluster.size - n_pose)])
    return cluster.point_velocities(c_full, c_dot_pose).ravel().tolist()


def robot_frame_error_values(
    cluster: ClusterDefinition, r: Any, c_d: Any, weights: Any
) -> tuple[list[float], ...]:
    """:func:`robot_frame_errors` as lists of floats: ``(c, error, displacement (flat,
    2 n), x_e, y_e, theta_e)``.  Raises like :func:`robot_frame_errors`."""
    n_pose = cluster.n_pose
    rl = _floats(r, cluster.size, "r")
    c = cluster.forward_values(rl)
    cdl = _floats(c_d, n_pose, "c_pose_desired")
    error = cluster.pose_error_values(cdl, c)
    if isinstance(weights, np.ndarray) and weights.shape == (n_pose,):
        we = [w * e for w, e in zip(weights.tolist(), error)]
    else:  # whatever broadcasts against the error, as W E_c in numpy
        we = (weights * np.array(error)).tolist()
    if not (len(we) == n_pose and _finite(we)):
        as_finite_vector(we, n_pose, "c_dot_pose")  # raises point_velocities' error
    disp = cluster.point_velocity_values(c, we)
    dxs, dys = disp[0::2], disp[1::2]
    # numpy's arctan2 (math.atan2 may differ in the last bit), elementwise
    angles = np.arctan2(dys, dxs).tolist()
    x_e, y_e, theta_e = [], [], []
    for q_i, dx_i, dy_i, angle in zip(rl[2::3], dxs, dys, angles):
        cos_q, sin_q = math.cos(q_i), math.sin(q_i)
        x_e.append(cos_q * dx_i + sin_q * dy_i)
        y_e.append(-sin_q * dx_i + cos_q * dy_i)
        theta_e.append(0.0 if dx_i == 0.0 and dy_i == 0.0 else wrap_to_pi(angle - q_i))
    return c, error, disp, x_e, y_e, theta_e


def desired_robot_velocity_values(
    cluster: ClusterDefinition,
    c_d: list[float],
    c_dot_d: list[float],
    c_ddot_d: list[float],
    min_speed_mps: float,
) -> tuple[list[float], list[float], list[float]]:
    """:func:`desired_robot_velocities` on lists of floats: ``(v_d, w_d, heading_d)``
    lists.  Raises like :func:`desired_robot_velocities`."""
    h = _REFERENCE_STEP_S
    hh = 0.5 * h * h
    c_a = [c + h * cd + hh * cdd for c, cd, cdd in zip(c_d, c_dot_d, c_ddot_d)]
    c_b = [c - h * cd + hh * cdd for c, cd, cdd in zip(c_d, c_dot_d, c_ddot_d)]
    dot_a = [cd + h * cdd for cd, cdd in zip(c_dot_d, c_ddot_d)]
    dot_b = [cd - h * cdd for cd, cdd in zip(c_dot_d, c_ddot_d)]
    p_dot = _point_values(cluster, c_d, c_dot_d)
    ahead = _point_values(cluster, c_a, dot_a)
    behind = _point_values(cluster, c_b, dot_b)
    two_h = 2.0 * h
    p_ddot = [(a - b) / two_h for a, b in zip(ahead, behind)]
    px, py = p_dot[0::2], p_dot[1::2]
    # numpy's hypot / arctan2 (math's may differ in the last bit), elementwise
    speeds = np.hypot(px, py).tolist()
    angles = np.arctan2(py, px).tolist()
    v_d, w_d, heading = [], [], []
    for i, speed in enumerate(speeds):
        if speed >= min_speed_mps:
            cross = px[i] * p_ddot[2 * i + 1] - py[i] * p_ddot[2 * i]
            v_d.append(speed)
            w_d.append(cross / (speed * speed))
            heading.append(angles[i])
        else:
            v_d.append(0.0)
            w_d.append(0.0)
            heading.append(math.nan)
    return v_d, w_d, heading
