"""Cluster-space kinematics: the map between robot space and cluster space.

A *cluster definition* turns the stacked robot vector ``r`` (``x_i, y_i, q_i`` per robot,
metres and radians, REP-103: x forward, y left, angles counter-clockwise positive) into the
cluster vector ``c`` (formation pose and shape variables, then one heading per robot) and
back, together with the velocity Jacobian ``c_dot = J(r) r_dot``, its closed-form inverse and
its time derivative.  The controllers only use the interface of :class:`ClusterDefinition`,
so a three-robot or n-robot definition plugs in without touching them.

Layout used by every definition::

    r = [x_1, y_1, q_1, ..., x_n, y_n, q_n]                  shape (3 n,)
    c = [p_1, ..., p_{n_pose}, q_1, ..., q_n]                  shape (3 n,)

``p`` are the ``n_pose = 2 n`` cluster pose/shape variables (the controlled ones: position,
heading and shape); the robot headings are carried unchanged at the end, so ``J`` is square
and the heading rows/columns are identity.

Pure math: no clock, no I/O, no logging.  Configurations where the map is not invertible
(robots on top of each other) raise :class:`SingularConfigurationError` instead of dividing
by a number close to zero.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from protocol.mathutil import wrap_to_pi

__all__ = [
    "ClusterDefinition",
    "SingularConfigurationError",
    "TwoRobotCluster",
    "make_cluster",
]

#: Default guard on the robot spacing, metres (1 mm): closer than this is singular.
DEFAULT_MIN_SPACING_M = 1e-3


class SingularConfigurationError(ValueError):
    """The robot configuration is (numerically) singular for the cluster definition.

    Raised, for the two-robot cluster, when the robots are closer than the cluster's
    ``min_spacing_m``: the cluster heading ``Q_c`` is then undefined and the Jacobian would
    divide by ~0.
    """


def _as_vector(value: Any, size: int, name: str) -> np.ndarray:
    """Return ``value`` as a finite float64 vector of shape ``(size,)`` or raise ValueError."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise ValueError("%s must have shape (%d,), got %s" % (name, size, arr.shape))
    if not np.all(np.isfinite(arr)):
        raise ValueError("%s must be finite, got %r" % (name, arr.tolist()))
    return arr


class ClusterDefinition(ABC):
    """Interface of a cluster definition (two, three or n robots).

    Attributes every definition provides:

    * ``n_robots`` - number of robots ``n``;
    * ``n_pose`` - number of cluster pose/shape variables before the per-robot headings
      (``2 n``); the controllers act on ``c[:n_pose]``;
    * ``names`` - the names of the ``3 n`` cluster variables, in order;
    * ``angle_mask`` - read-only bool array of shape ``(3 n,)``, True where the cluster
      variable is an angle (differences of those must be wrapped to (-pi, pi]);
    * ``min_spacing_m`` - the singularity guard, metres.
    """

    n_robots: int
    n_pose: int
    names: tuple[str, ...]
    angle_mask: np.ndarray
    min_spacing_m: float

    @property
    def size(self) -> int:
        """Length ``3 n`` of the robot vector and of the cluster vector."""
        return 3 * self.n_robots

    # -- maps ---------------------------------------------------------------------------
    @abstractmethod
    def forward(self, r: Any) -> np.ndarray:
        """Cluster vector ``c = f(r)`` of the robot vector ``r`` (m, rad)."""

    @abstractmethod
    def inverse(self, c: Any) -> np.ndarray:
        """Robot vector ``r = f^-1(c)`` of the cluster vector ``c`` (m, rad)."""

    @abstractmethod
    def jacobian(self, r: Any) -> np.ndarray:
        """Jacobian ``J(r)`` with ``c_dot = J r_dot``, shape ``(3 n, 3 n)``."""

    @abstractmethod
    def jacobian_inverse(self, r: Any) -> np.ndarray:
        """Closed-form ``J(r)^-1`` with ``r_dot = J^-1 c_dot``, shape ``(3 n, 3 n)``."""

    @abstractmethod
    def jacobian_dot(self, r: Any, r_dot: Any) -> np.ndarray:
        """Time derivative ``dJ/dt`` along the robot velocity ``r_dot``, shape ``(3 n, 3 n)``."""

    @abstractmethod
    def is_singular(self, r: Any, min_spacing_m: float | None = None) -> bool:
        """True when ``r`` is too close to a singular configuration to be mapped."""

    # -- shared helpers -----------------------------------------------------------------
    def point_velocities(self, c: Any, c_dot_pose: Any) -> np.ndarray:
        """Planar velocities ``[x_dot_i, y_dot_i]`` (m/s) of every robot, shape ``(n, 2)``.

        ``c`` is the current cluster vector, ``c_dot_pose`` the commanded rates of the
        ``n_pose`` pose/shape variables (SI: m/s, rad/s).  Generic version: the position rows
        of ``J^-1`` evaluated at ``inverse(c)``; subclasses give closed forms.  The heading
        columns of ``J^-1`` do not enter the position rows, so the robot headings' rates do
        not matter.
        """
        c = _as_vector(c, self.size, "c")
        c_dot_pose = _as_vector(c_dot_pose, self.n_pose, "c_dot_pose")
        j_inv = self.jacobian_inverse(self.inverse(c))
        pos_rows = [3 * i + k for i in range(self.n_robots) for k in (0, 1)]
        return (j_inv[pos_rows, : self.n_pose] @ c_dot_pose).reshape(self.n_robots, 2)

    def difference(self, c_a: Any, c_b: Any) -> np.ndarray:
        """``c_a - c_b`` for full cluster vectors, angle entries wrapped to (-pi, pi]."""
        c_a = _as_vector(c_a, self.size, "c_a")
        c_b = _as_vector(c_b, self.size, "c_b")
        diff = c_a - c_b
        diff[self.angle_mask] = wrap_to_pi(diff[self.angle_mask])
        return diff

    def pose_error(self, c_pose_desired: Any, c: Any) -> np.ndarray:
        """Pose error ``E_c = c_d - c[:n_pose]`` (thesis eq. 3.1), angles wrapped to (-pi, pi]."""
        c_d = _as_vector(c_pose_desired, self.n_pose, "c_pose_desired")
        c = _as_vector(c, self.size, "c")
        err = c_d - c[: self.n_pose]
        mask = self.angle_mask[: self.n_pose]
        err[mask] = wrap_to_pi(err[mask])
        return err


class TwoRobotCluster(ClusterDefinition):
    """Two-robot cluster of thesis eq. 2.2 (with ``d_c`` the half spacing).

    Robot vector ``r = [x1, y1, q1, x2, y2, q2]`` (m, m, rad, m, m, rad); cluster vector
    ``c = [x_c, y_c, Q_c, d_c, q1, q2]`` with::

        x_c = (x1 + x2) / 2,   y_c = (y1 + y2) / 2                      midpoint, m
        Q_c = wrap(atan2(y1 - y2, x1 - x2) + pi/2)                       heading, rad
        d_c = |r1 - r2| / 2                                              HALF the spacing, m

    so robot 1 sits at ``(x_c, y_c) + d_c (cos phi, sin phi)`` and robot 2 at
    ``(x_c, y_c) - d_c (cos phi, sin phi)`` with ``phi = Q_c - pi/2``: looking along the
    cluster heading, robot 1 is on the right and robot 2 on the left.

    ``min_spacing_m`` (default 1 mm): robots closer than this are a singular configuration
    (``forward``, ``jacobian``, ``jacobian_inverse`` and ``jacobian_dot`` raise
    :class:`SingularConfigurationError`; ``inverse`` raises it for ``2 d_c`` below it).
    """

    n_robots = 2
    n_pose = 4
    names = ("x_c", "y_c", "Q_c", "d_c", "q1", "q2")

    def __init__(self, min_spacing_m: float = DEFAULT_MIN_SPACING_M) -> None:
        min_spacing_m = float(min_spacing_m)
        if not (math.isfinite(min_spacing_m) and min_spacing_m > 0.0):
            raise ValueError("min_spacing_m must be a finite number > 0, got %r" % min_spacing_m)
        self.min_spacing_m = min_spacing_m
        mask = np.array([False, False, True, False, True, True])
        mask.setflags(write=False)
        self.angle_mask = mask

    def __repr__(self) -> str:
        return "TwoRobotCluster(min_spacing_m=%r)" % self.min_spacing_m

    # -- helpers ------------------------------------------------------------------------
    def _relative(self, r: Any, name: str = "r") -> tuple[np.ndarray, float, float, float]:
        """Validate ``r``; return it with ``dx = x1 - x2``, ``dy = y1 - y2`` and ``s = |r1 r2|``."""
        r = _as_vector(r, 6, name)
        dx = float(r[0] - r[3])
        dy = float(r[1] - r[4])
        s = math.hypot(dx, dy)
        if s < self.min_spacing_m:
            raise SingularConfigurationError(
                "robots are %.3g m apart, closer than min_spacing_m=%.3g m: the two-robot "
                "cluster heading is undefined" % (s, self.min_spacing_m)
            )
        return r, dx, dy, s

    def is_singular(self, r: Any, min_spacing_m: float | None = None) -> bool:
        """True if the robots in ``r`` (shape (6,)) are closer than ``min_spacing_m`` metres.

        ``min_spacing_m`` defaults to the cluster's own guard (1 mm unless configured).
        """
        r = _as_vector(r, 6, "r")
        limit = self.min_spacing_m if min_spacing_m is None else float(min_spacing_m)
        return math.hypot(r[0] - r[3], r[1] - r[4]) < limit

    # -- maps ---------------------------------------------------------------------------
    def forward(self, r: Any) -> np.ndarray:
        """Cluster vector ``[x_c, y_c, Q_c, d_c, q1, q2]`` (m, m, rad, m, rad, rad) of ``r``.

        Headings are returned wrapped to (-pi, pi].  Raises SingularConfigurationError when
        the robots are closer than ``min_spacing_m``.
        """
        r, dx, dy, s = self._relative(r)
        return np.array(
            [
                0.5 * (r[0] + r[3]),
                0.5 * (r[1] + r[4]),
                wrap_to_pi(math.atan2(dy, dx) + 0.5 * math.pi),
                0.5 * s,
                wrap_to_pi(r[2]),
                wrap_to_pi(r[5]),
            ]
        )

    def inverse(self, c: Any) -> np.ndarray:
        """Robot vector ``[x1, y1, q1, x2, y2, q2]`` (m, rad) of the cluster vector ``c``.

        Closed form: ``r1,2 = (x_c, y_c) +/- d_c (sin Q_c, -cos Q_c)``.  Raises
        SingularConfigurationError when ``2 d_c < min_spacing_m`` (that includes negative
        ``d_c``, which is not a valid cluster: it would swap the robots).
        """
        c = _as_vector(c, 6, "c")
        x_c, y_c, q_c, d_c, q1, q2 = c
        if 2.0 * d_c < self.min_spacing_m:
            raise SingularConfigurationError(
                "d_c = %.3g m: the robots would be closer than min_spacing_m=%.3g m"
                % (d_c, self.min_spacing_m)
            )
        cos_phi = math.sin(q_c)  # phi = Q_c - pi/2
        sin_phi = -math.cos(q_c)
        return np.array(
            [
                x_c + d_c * cos_phi,
                y_c + d_c * sin_phi,
                q1,
                x_c - d_c * cos_phi,
                y_c - d_c * sin_phi,
                q2,
            ]
        )

    def jacobian(self, r: Any) -> np.ndarray:
        """Velocity Jacobian ``J(r)`` (6x6), ``c_dot = J r_dot``.

        Thesis ch. 2 Jacobian with ``eps1 = s**2`` and ``eps2 = 2 s`` (``s`` the spacing),
        which is the right scaling for ``d_c`` = half the spacing (checked against finite
        differences in the tests).
        """
        _, dx, dy, s = self._relative(r)
        e1 = s * s
        e2 = 2.0 * s
        return np.array(
            [
                [0.5, 0.0, 0.0, 0.5, 0.0, 0.0],
                [0.0, 0.5, 0.0, 0.0, 0.5, 0.0],
                [-dy / e1, dx / e1, 0.0, dy / e1, -dx / e1, 0.0],
                [dx / e2, dy / e2, 0.0, -dx / e2, -dy / e2, 0.0],
                [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            ]
        )

    def jacobian_inverse(self, r: Any) -> np.ndarray:
        """Closed-form ``J(r)^-1`` (6x6), ``r_dot = J^-1 c_dot``.

        Columns act on ``[x_c_dot, y_c_dot, Q_c_dot, d_c_dot, q1_dot, q2_dot]``; with
        ``phi = Q_c - pi/2`` and ``d_c`` the half spacing the position rows are the corrected
        thesis eq. 3.6 (erratum 1)::

            x1_dot = x_c_dot + d_c_dot cos phi - d_c Q_c_dot sin phi
            y1_dot = y_c_dot + d_c_dot sin phi + d_c Q_c_dot cos phi
            x2_dot = x_c_dot - d_c_dot cos phi + d_c Q_c_dot sin phi
            y2_dot = y_c_dot - d_c_dot sin phi - d_c Q_c_dot cos phi
        """
        _, dx, dy, s = self._relative(r)
        cos_phi = dx / s
        sin_phi = dy / s
        hx = 0.5 * dx  # d_c cos(phi)
        hy = 0.5 * dy  # d_c sin(phi)
        return np.array(
            [
                [1.0, 0.0, -hy, cos_phi, 0.0, 0.0],
                [0.0, 1.0, hx, sin_phi, 0.0, 0.0],
                [0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
                [1.0, 0.0, hy, -cos_phi, 0.0, 0.0],
                [0.0, 1.0, -hx, -sin_phi, 0.0, 0.0],
                [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            ]
        )

    def jacobian_dot(self, r: Any, r_dot: Any) -> np.ndarray:
        """``dJ/dt`` (6x6) at ``r`` along the robot velocity ``r_dot`` (m/s, rad/s).

        Used by the cluster dynamics (``c_ddot = J r_ddot + J_dot r_dot``).
        """
        _, dx, dy, s = self._relative(r)
        r_dot = _as_vector(r_dot, 6, "r_dot")
        ddx = float(r_dot[0] - r_dot[3])
        ddy = float(r_dot[1] - r_dot[4])
        s2 = s * s
        p = (dx * ddx + dy * ddy) / s2  # s_dot / s
        # Q_c row = [-dy, dx, 0, dy, -dx, 0] / s**2
        qa = (-ddy + 2.0 * dy * p) / s2  # d/dt(-dy / s**2)
        qb = (ddx - 2.0 * dx * p) / s2  # d/dt( dx / s**2)
        # d_c row = [dx, dy, 0, -dx, -dy, 0] / (2 s)
        da = (ddx - dx * p) / (2.0 * s)  # d/dt(dx / (2 s))
        db = (ddy - dy * p) / (2.0 * s)  # d/dt(dy / (2 s))
        out = np.zeros((6, 6))
        out[2] = [qa, qb, 0.0, -qa, -qb, 0.0]
        out[3] = [da, db, 0.0, -da, -db, 0.0]
        return out

    def point_velocities(self, c: Any, c_dot_pose: Any) -> np.ndarray:
        """Planar velocity ``[x_dot_i, y_dot_i]`` (m/s) of each robot, shape (2, 2).

        ``c`` is the cluster vector (only ``Q_c`` and ``d_c`` are used) and ``c_dot_pose``
        the commanded ``[x_c_dot, y_c_dot, Q_c_dot, d_c_dot]`` (m/s, m/s, rad/s, m/s).
        Thesis eq. 3.6 with erratum 1 applied (robot 2's ``d_c Q_c_dot`` terms have the
        signs of the paper's eqs 13-14); see :meth:`jacobian_inverse`.
        """
        c = _as_vector(c, 6, "c")
        vx, vy, wq, vd = _as_vector(c_dot_pose, 4, "c_dot_pose")
        d_c = c[3]
        cos_phi = math.sin(c[2])  # phi = Q_c - pi/2
        sin_phi = -math.cos(c[2])
        rx = vd * cos_phi - d_c * wq * sin_phi
        ry = vd * sin_phi + d_c * wq * cos_phi
        return np.array([[vx + rx, vy + ry], [vx - rx, vy - ry]])


def make_cluster(kind: Any, **options: Any) -> ClusterDefinition:
    """Build a cluster definition from its kind.

    ``"two"`` gives :class:`TwoRobotCluster` (``options`` are passed to it, e.g.
    ``min_spacing_m``).  ``"three"`` and ``("n", n)`` are planned but not implemented yet
    and raise ValueError saying so; any other kind raises ValueError naming it.
    """
    if isinstance(kind, str):
        if kind == "two":
            return TwoRobotCluster(**options)
        if kind == "three":
            raise ValueError("cluster kind 'three' is not implemented yet")
    elif isinstance(kind, tuple) and len(kind) == 2 and kind[0] == "n":
        raise ValueError("cluster kind %r is not implemented yet" % (kind,))
    raise ValueError("unknown cluster kind %r (expected 'two', 'three' or ('n', n))" % (kind,))
