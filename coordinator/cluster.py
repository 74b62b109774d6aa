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

from coordinator.arrays import as_finite_vector as _as_vector
from protocol.errors import ConfigError
from protocol.mathutil import wrap_to_pi

__all__ = [
    "ClusterDefinition",
    "NRobotCluster",
    "SingularConfigurationError",
    "ThreeRobotCluster",
    "TwoRobotCluster",
    "make_cluster",
]

#: Default guard on the robot spacing, metres (1 mm): closer than this is singular.
DEFAULT_MIN_SPACING_M = 1e-3

#: Default collinearity guard of the three-robot cluster (dimensionless): a triangle with
#: ``|sin beta_c|`` below this (within ~0.57 deg of a straight line at robot 1) is singular.
DEFAULT_MIN_SIN_BETA = 1e-2


class SingularConfigurationError(ValueError):
    """The robot configuration is (numerically) singular for the cluster definition.

    Raised, for the two-robot cluster, when the robots are closer than the cluster's
    ``min_spacing_m``: the cluster heading ``Q_c`` is then undefined and the Jacobian would
    divide by ~0.  The three-robot cluster also raises it for a (nearly) collinear triangle
    and the n-robot cluster when robot 1 is (nearly) at the centroid; see their docstrings.
    """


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

    # -- matrix-free products (generic dense versions; subclasses give O(n) ones) ---------
    def jacobian_apply(self, r: Any, r_dot: Any) -> np.ndarray:
        """Cluster velocity ``c_dot = J(r) r_dot`` (m/s, rad/s), shape ``(3 n,)``.

        Generic version: the dense product.  :class:`NRobotCluster` computes it in O(n).
        """
        r_dot = _as_vector(r_dot, self.size, "r_dot")
        return self.jacobian(r) @ r_dot

    def jacobian_inverse_apply(self, r: Any, c_dot: Any) -> np.ndarray:
        """Robot velocity ``r_dot = J(r)^-1 c_dot`` (m/s, rad/s), shape ``(3 n,)``.

        Generic version: the dense product.  :class:`NRobotCluster` computes it in O(n).
        """
        c_dot = _as_vector(c_dot, self.size, "c_dot")
        return self.jacobian_inverse(r) @ c_dot

    def jacobian_dot_apply(self, r: Any, r_dot: Any, v: Any = None) -> np.ndarray:
        """``J_dot(r, r_dot) v``, shape ``(3 n,)``; ``v`` defaults to ``r_dot``.

        ``J_dot r_dot`` is the velocity-product term of ``c_ddot = J r_ddot + J_dot r_dot``
        (m/s^2, rad/s^2).  Generic version: the dense product.
        """
        v = _as_vector(r_dot if v is None else v, self.size, "v")
        return self.jacobian_dot(r, r_dot) @ v

    # -- float-level forms (for the per-period controller loop) --------------------------
    #
    # The controllers of a small cluster evaluate a handful of scalar formulas per period,
    # where numpy's per-call overhead dominates.  These methods take and return lists of
    # Python floats and do not validate: the caller passes the right lengths and finite
    # values (the public methods above are the validating versions).  They raise
    # SingularConfigurationError exactly like their public counterparts.  Generic versions
    # go through the public methods; TwoRobotCluster and ThreeRobotCluster give closed
    # forms, which their public methods use too (one copy of each formula).
    def forward_values(self, r: list[float]) -> list[float]:
        """:meth:`forward` of a finite robot vector given as ``3 n`` floats, as a list."""
        return self.forward(r).tolist()

    def point_velocity_values(self, c_pose: list[float], c_dot_pose: list[float]) -> list[float]:
        """:meth:`point_velocities` as the flat list ``[x1_dot, y1_dot, x2_dot, ...]``.

        ``c_pose`` the ``n_pose`` (or more) leading cluster values, ``c_dot_pose`` the
        ``n_pose`` pose/shape rates, all finite floats (m, rad, m/s, rad/s).
        """
        c_full = list(c_pose[: self.n_pose]) + [0.0] * (self.size - self.n_pose)
        return self.point_velocities(c_full, c_dot_pose).ravel().tolist()

    def pose_error_values(self, c_pose_desired: list[float], c: list[float]) -> list[float]:
        """:meth:`pose_error` on lists of finite floats (``c`` needs only its ``n_pose``
        leading values): ``c_d - c``, angle entries wrapped to (-pi, pi]."""
        mask = self.angle_mask.tolist()
        return [
            wrap_to_pi(d - v) if angle else d - v
            for d, v, angle in zip(c_pose_desired, c[: self.n_pose], mask)
        ]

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
        return np.array(self.pose_error_values(c_d.tolist(), c.tolist()))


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
        return (r, dx, dy, self._spacing(dx, dy))

    def _spacing(self, dx: float, dy: float) -> float:
        """``s = hypot(dx, dy)``; raises SingularConfigurationError below ``min_spacing_m``."""
        s = math.hypot(dx, dy)
        if s < self.min_spacing_m:
            raise SingularConfigurationError(
                "robots are %.3g m apart, closer than min_spacing_m=%.3g m: the two-robot "
                "cluster heading is undefined" % (s, self.min_spacing_m)
            )
        return s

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
        return np.array(self.forward_values(_as_vector(r, 6, "r").tolist()))

    def forward_values(self, r: list[float]) -> list[float]:
        """:meth:`forward` on six finite floats (no validation), as a list."""
        x1, y1, q1, x2, y2, q2 = r
        dx, dy = x1 - x2, y1 - y2
        s = self._spacing(dx, dy)
        return [
            0.5 * (x1 + x2),
            0.5 * (y1 + y2),
            wrap_to_pi(math.atan2(dy, dx) + 0.5 * math.pi),
            0.5 * s,
            wrap_to_pi(q1),
            wrap_to_pi(q2),
        ]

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
        c = _as_vector(c, 6, "c").tolist()
        c_dot_pose = _as_vector(c_dot_pose, 4, "c_dot_pose").tolist()
        return np.array(self.point_velocity_values(c, c_dot_pose)).reshape(2, 2)

    def point_velocity_values(self, c_pose: list[float], c_dot_pose: list[float]) -> list[float]:
        """:meth:`point_velocities` on finite floats (no validation), as the flat list
        ``[x1_dot, y1_dot, x2_dot, y2_dot]``; ``c_pose`` needs only ``Q_c`` and ``d_c``."""
        q_c, d_c = c_pose[2], c_pose[3]
        vx, vy, wq, vd = c_dot_pose
        cos_phi = math.sin(q_c)  # phi = Q_c - pi/2
        sin_phi = -math.cos(q_c)
        rx = vd * cos_phi - d_c * wq * sin_phi
        ry = vd * sin_phi + d_c * wq * cos_phi
        return [vx + rx, vy + ry, vx - rx, vy - ry]


def _check_positive(value: Any, name: str) -> float:
    """``value`` as a finite float > 0, or ValueError naming ``name``."""
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError("%s must be a finite number > 0, got %r" % (name, value))
    return value


def _read_only(mask: list[bool]) -> np.ndarray:
    arr = np.array(mask, dtype=bool)
    arr.setflags(write=False)
    return arr


class ThreeRobotCluster(ClusterDefinition):
    """Three-robot cluster of Mas, Petrovic & Kitts (ICRA 2008), in the REP-103 frame.

    Robot vector ``r = [x1, y1, q1, x2, y2, q2, x3, y3, q3]`` (m, m, rad per robot); cluster
    vector ``c = [x_c, y_c, Q_c, beta_c, q_c, p_c, q1, q2, q3]`` with::

        (x_c, y_c) = (r1 + r2 + r3) / 3                      centroid, m
        Q_c    = atan2(y1 - y_c, x1 - x_c)                   centroid -> robot 1, rad
        beta_c = atan2(u x v, u . v)                         SIGNED angle at robot 1, rad
        q_c    = |u|,  p_c = |v|,  u = r2 - r1, v = r3 - r1  side lengths, m

    ``beta_c`` is the counter-clockwise angle from r1->r2 to r1->r3 in (-pi, pi]: positive
    when robot 3 is to the left of the ray r1->r2 (robots 1, 2, 3 counter-clockwise), negative
    for the mirror image.  (Kitts & Mas's ``theta_c``, measured from +y, is ``pi/2 - Q_c``.)

    Inverse map: place the triangle in a local frame (robot 1 at the origin, robot 2 at
    ``(q_c, 0)``, robot 3 at ``p_c (cos beta_c, sin beta_c)``), take its centroid there, rotate
    so that centroid -> robot 1 has the angle ``Q_c`` and translate the centroid to
    ``(x_c, y_c)``.  The median from robot 1 bisects ``beta_c`` only for ``q_c = p_c``; this
    map does not assume it.

    Singular configurations (SingularConfigurationError from ``forward``, ``inverse``,
    ``jacobian``, ``jacobian_inverse``, ``jacobian_dot``; ``is_singular`` True):

    * any two robots closer than ``min_spacing_m`` (default 1 mm);
    * a (nearly) collinear triangle: ``|sin beta_c| < min_sin_beta`` (default 0.01, i.e.
      within ~0.57 deg of a straight line at robot 1; dimensionless so that it does not
      depend on the formation's size);
    * robot 1 closer than ``min_spacing_m`` to the centroid (``Q_c`` undefined).  That only
      happens for degenerate triangles: ``|r1 - centroid| >= max(q_c, p_c) |sin beta_c| / 3``,
      so with the first two guards it is at least ``min_spacing_m * min_sin_beta / 3``; the
      explicit guard bounds the ``Q_c`` row of ``J`` by ``1 / min_spacing_m``.
    """

    n_robots = 3
    n_pose = 6
    names = ("x_c", "y_c", "Q_c", "beta_c", "q_c", "p_c", "q1", "q2", "q3")

    def __init__(
        self,
        min_spacing_m: float = DEFAULT_MIN_SPACING_M,
        min_sin_beta: float = DEFAULT_MIN_SIN_BETA,
    ) -> None:
        self.min_spacing_m = _check_positive(min_spacing_m, "min_spacing_m")
        min_sin_beta = float(min_sin_beta)
        if not (math.isfinite(min_sin_beta) and 0.0 <= min_sin_beta < 1.0):
            raise ValueError("min_sin_beta must be a number in [0, 1), got %r" % min_sin_beta)
        self.min_sin_beta = min_sin_beta
        self.angle_mask = _read_only([False, False, True, True, False, False, True, True, True])

    def __repr__(self) -> str:
        return "ThreeRobotCluster(min_spacing_m=%r, min_sin_beta=%r)" % (
            self.min_spacing_m,
            self.min_sin_beta,
        )

    # -- helpers ------------------------------------------------------------------------
    def _problem(
        self,
        q: float,
        p: float,
        s23: float,
        dist1: float,
        cross: float,
        min_spacing_m: float | None = None,
        min_sin_beta: float | None = None,
    ) -> str | None:
        """Why the triangle (sides q = |r1r2|, p = |r1r3|, s23 = |r2r3|, robot 1 at ``dist1``
        from the centroid, ``cross = q p sin beta``) is singular, or None when it is not."""
        limit = self.min_spacing_m if min_spacing_m is None else float(min_spacing_m)
        min_sin = self.min_sin_beta if min_sin_beta is None else float(min_sin_beta)
        for dist, pair in ((q, "1 and 2"), (p, "1 and 3"), (s23, "2 and 3")):
            if not dist >= limit:
                return (
                    "robots %s are %.3g m apart, closer than min_spacing_m=%.3g m: the "
                    "three-robot cluster is singular" % (pair, dist, limit)
                )
        sin_beta = cross / (q * p)
        if not abs(sin_beta) >= min_sin:
            return "collinear triangle: |sin beta_c| = %.3g is below min_sin_beta=%.3g" % (
                abs(sin_beta),
                min_sin,
            )
        if not dist1 >= limit:
            return (
                "robot 1 is %.3g m from the centroid, closer than min_spacing_m=%.3g m: the "
                "cluster heading Q_c is undefined" % (dist1, limit)
            )
        return None

    def _local_triangle(
        self, heading: float, beta: float, q: float, p: float
    ) -> tuple[float, float, float, float, float, float, float]:
        """The triangle of the pose/shape values (see :meth:`inverse`): ``(dist1, cos Q_c,
        sin Q_c, cos psi, sin psi, v_x, v_y)`` with robot 3 at ``(v_x, v_y)`` in the local
        frame, ``dist1 = |r1 - centroid|`` and ``psi`` the local frame's rotation.  Raises
        SingularConfigurationError for a singular triangle."""
        if not (q >= self.min_spacing_m and p >= self.min_spacing_m):
            raise SingularConfigurationError(
                "q_c = %.3g m, p_c = %.3g m: both must be at least min_spacing_m=%.3g m"
                % (q, p, self.min_spacing_m)
            )
        cos_b, sin_b = math.cos(beta), math.sin(beta)
        v_x, v_y = p * cos_b, p * sin_b  # robot 3 in the local frame
        a_x, a_y = -(q + v_x) / 3.0, -v_y / 3.0  # robot 1 - centroid, local frame
        dist1 = math.hypot(a_x, a_y)
        problem = self._problem(q, p, math.hypot(v_x - q, v_y), dist1, q * v_y)
        if problem is not None:
            raise SingularConfigurationError(problem)
        cos_q, sin_q = math.cos(heading), math.sin(heading)
        cos_a, sin_a = a_x / dist1, a_y / dist1
        cos_psi = cos_q * cos_a + sin_q * sin_a  # psi = Q_c - angle(a')
        sin_psi = sin_q * cos_a - cos_q * sin_a
        return dist1, cos_q, sin_q, cos_psi, sin_psi, v_x, v_y

    @staticmethod
    def _measure(r: Any) -> tuple[float, ...]:
        """``(ux, uy, vx, vy, ax, ay, q, p, s23, dist1, cross, dot)`` of a robot vector:
        ``u = r2 - r1``, ``v = r3 - r1``, ``a = r1 - centroid`` (m), their lengths and
        ``u x v``, ``u . v`` (m^2)."""
        x1, y1 = float(r[0]), float(r[1])
        ux, uy = float(r[3]) - x1, float(r[4]) - y1
        vx, vy = float(r[6]) - x1, float(r[7]) - y1
        ax, ay = -(ux + vx) / 3.0, -(uy + vy) / 3.0
        return (
            ux,
            uy,
            vx,
            vy,
            ax,
            ay,
            math.hypot(ux, uy),
            math.hypot(vx, vy),
            math.hypot(vx - ux, vy - uy),
            math.hypot(ax, ay),
            ux * vy - uy * vx,
            ux * vx + uy * vy,
        )

    def _geometry(self, r: Any, name: str = "r") -> tuple[np.ndarray, tuple[float, ...]]:
        """Validated ``r`` and its :meth:`_measure`; raises on a singular triangle."""
        r = _as_vector(r, 9, name)
        m = self._measure(r)
        problem = self._problem(m[6], m[7], m[8], m[9], m[10])
        if problem is not None:
            raise SingularConfigurationError(problem)
        return r, m

    def is_singular(
        self, r: Any, min_spacing_m: float | None = None, min_sin_beta: float | None = None
    ) -> bool:
        """True if ``r`` (shape (9,)) is a singular triangle (see the class docstring).

        ``min_spacing_m`` (m) and ``min_sin_beta`` default to the cluster's own guards.
        """
        r = _as_vector(r, 9, "r")
        m = self._measure(r)
        return self._problem(m[6], m[7], m[8], m[9], m[10], min_spacing_m, min_sin_beta) is not None

    @staticmethod
    def _position_block(
        out: np.ndarray,
        ga: tuple[float, float],
        gu: tuple[float, float],
        gv: tuple[float, float],
        eu: tuple[float, float],
        ev: tuple[float, float],
    ) -> np.ndarray:
        """Fill the ``Q_c, beta_c, q_c, p_c`` rows (2-5) of a 9x9 ``J``-shaped matrix.

        ``ga = J2 a / |a|^2``, ``gu = J2 u / q^2``, ``gv = J2 v / p^2`` (the gradients of the
        angles of ``a``, ``u``, ``v``), ``eu = u / q``, ``ev = v / p`` (of their lengths), or
        the time derivatives of all five for ``J_dot``.  ``J2`` is the +90 deg rotation.
        """
        gax, gay = ga
        gux, guy = gu
        gvx, gvy = gv
        # Q_c = angle(a), a = (2 r1 - r2 - r3) / 3
        out[2, [0, 1, 3, 4, 6, 7]] = [
            2.0 * gax / 3.0,
            2.0 * gay / 3.0,
            -gax / 3.0,
            -gay / 3.0,
            -gax / 3.0,
            -gay / 3.0,
        ]
        # beta_c = angle(v) - angle(u), u = r2 - r1, v = r3 - r1
        out[3, [0, 1, 3, 4, 6, 7]] = [gux - gvx, guy - gvy, -gux, -guy, gvx, gvy]
        out[4, [0, 1, 3, 4]] = [-eu[0], -eu[1], eu[0], eu[1]]  # q_c = |u|
        out[5, [0, 1, 6, 7]] = [-ev[0], -ev[1], ev[0], ev[1]]  # p_c = |v|
        return out

    # -- maps ---------------------------------------------------------------------------
    def forward(self, r: Any) -> np.ndarray:
        """Cluster vector ``[x_c, y_c, Q_c, beta_c, q_c, p_c, q1, q2, q3]`` of ``r``.

        Units m, m, rad, rad, m, m, rad, rad, rad; ``Q_c``, ``beta_c`` and the headings are
        wrapped to (-pi, pi].  Raises SingularConfigurationError for a singular triangle.
        """
        return np.array(self.forward_values(_as_vector(r, 9, "r").tolist()))

    def forward_values(self, r: list[float]) -> list[float]:
        """:meth:`forward` on nine finite floats (no validation), as a list."""
        ux, uy, vx, vy, ax, ay, q, p, s23, dist1, cross, dot = self._measure(r)
        problem = self._problem(q, p, s23, dist1, cross)
        if problem is not None:
            raise SingularConfigurationError(problem)
        return [
            r[0] - ax,
            r[1] - ay,
            math.atan2(ay, ax),
            math.atan2(cross, dot),
            q,
            p,
            wrap_to_pi(r[2]),
            wrap_to_pi(r[5]),
            wrap_to_pi(r[8]),
        ]

    def inverse(self, c: Any) -> np.ndarray:
        """Robot vector ``[x1, y1, q1, x2, y2, q2, x3, y3, q3]`` (m, rad) of ``c``.

        Local triangle ``r1' = 0``, ``r2' = (q_c, 0)``, ``r3' = p_c (cos beta_c, sin beta_c)``
        with centroid ``m'``; rotated by ``psi = Q_c - angle(r1' - m')`` and translated so
        that the centroid lands on ``(x_c, y_c)``.  The headings are passed through.  Raises
        SingularConfigurationError when the triangle would be singular (that includes
        ``q_c`` or ``p_c`` below ``min_spacing_m`` or negative).
        """
        c = _as_vector(c, 9, "c")
        x_c, y_c, heading, beta, q, p = (float(v) for v in c[:6])
        dist1, cos_q, sin_q, cos_psi, sin_psi, v_x, v_y = self._local_triangle(heading, beta, q, p)
        x1, y1 = x_c + dist1 * cos_q, y_c + dist1 * sin_q
        return np.array(
            [
                x1,
                y1,
                c[6],
                x1 + q * cos_psi,
                y1 + q * sin_psi,
                c[7],
                x1 + cos_psi * v_x - sin_psi * v_y,
                y1 + sin_psi * v_x + cos_psi * v_y,
                c[8],
            ]
        )

    def jacobian(self, r: Any) -> np.ndarray:
        """Velocity Jacobian ``J(r)`` (9x9), ``c_dot = J r_dot``; analytic partials.

        With ``u = r2 - r1``, ``v = r3 - r1``, ``a = r1 - centroid``, ``J2`` the +90 deg
        rotation: ``dQ_c = J2 a . da / |a|^2``, ``dbeta_c = J2 v . dv / p^2 - J2 u . du / q^2``,
        ``dq_c = u . du / q``, ``dp_c = v . dv / p``.
        """
        _, (ux, uy, vx, vy, ax, ay, q, p, _, dist1, _, _) = self._geometry(r)
        jac = np.zeros((9, 9))
        jac[0, [0, 3, 6]] = 1.0 / 3.0
        jac[1, [1, 4, 7]] = 1.0 / 3.0
        jac[6, 2] = jac[7, 5] = jac[8, 8] = 1.0
        a2, q2, p2 = dist1 * dist1, q * q, p * p
        return self._position_block(
            jac,
            (-ay / a2, ax / a2),
            (-uy / q2, ux / q2),
            (-vy / p2, vx / p2),
            (ux / q, uy / q),
            (vx / p, vy / p),
        )

    def jacobian_inverse(self, r: Any) -> np.ndarray:
        """Closed-form ``J(r)^-1`` (9x9), ``r_dot = J^-1 c_dot``; no numerical inversion.

        Column by column, with ``o_i = r_i - centroid`` and ``J2`` the +90 deg rotation:

        * ``x_c``, ``y_c``: every robot translates;
        * ``Q_c``: rigid rotation about the centroid, ``r_i_dot = J2 o_i``;
        * ``beta_c``, ``q_c``, ``p_c``: a deformation ``d_i`` with robot 1 and the direction
          of r1->r2 held (``beta_c``: ``d_3 = J2 v``; ``q_c``: ``d_2 = u / q``; ``p_c``:
          ``d_3 = v / p``), minus the centroid motion ``m = (d_2 + d_3) / 3`` and minus the
          rigid rotation ``w = -J2 a . m / |a|^2`` it induces in ``Q_c``:
          ``r_i_dot = d_i - m - w J2 o_i``;
        * headings: identity.
        """
        r, (ux, uy, vx, vy, ax, ay, q, p, _, dist1, _, _) = self._geometry(r)
        a2 = dist1 * dist1
        gax, gay = -ay / a2, ax / a2
        xc, yc = float(r[0]) - ax, float(r[1]) - ay
        offsets = [(float(r[3 * i]) - xc, float(r[3 * i + 1]) - yc) for i in range(3)]
        inv = np.zeros((9, 9))
        inv[[0, 3, 6], 0] = 1.0
        inv[[1, 4, 7], 1] = 1.0
        inv[2, 6] = inv[5, 7] = inv[8, 8] = 1.0
        for i, (ox, oy) in enumerate(offsets):
            inv[3 * i, 2] = -oy
            inv[3 * i + 1, 2] = ox
        for col, robot, (dx, dy) in (
            (3, 2, (-vy, vx)),
            (4, 1, (ux / q, uy / q)),
            (5, 2, (vx / p, vy / p)),
        ):
            mx, my = dx / 3.0, dy / 3.0
            w = -(gax * mx + gay * my)
            for i, (ox, oy) in enumerate(offsets):
                inv[3 * i, col] = (dx if i == robot else 0.0) - mx + w * oy
                inv[3 * i + 1, col] = (dy if i == robot else 0.0) - my - w * ox
        return inv

    def jacobian_dot(self, r: Any, r_dot: Any) -> np.ndarray:
        """``dJ/dt`` (9x9) at ``r`` along the robot velocity ``r_dot`` (m/s, rad/s); analytic.

        Same sparsity as :meth:`jacobian`, with the time derivatives of its building blocks:
        ``d/dt (J2 w / |w|^2) = (J2 w_dot - 2 (w . w_dot) J2 w / |w|^2) / |w|^2`` and
        ``d/dt (w / |w|) = (w_dot - (e . w_dot) e) / |w|``, ``e = w / |w|``.
        """
        _, (ux, uy, vx, vy, ax, ay, q, p, _, dist1, _, _) = self._geometry(r)
        r_dot = _as_vector(r_dot, 9, "r_dot")
        dux, duy = float(r_dot[3] - r_dot[0]), float(r_dot[4] - r_dot[1])
        dvx, dvy = float(r_dot[6] - r_dot[0]), float(r_dot[7] - r_dot[1])
        dax, day = -(dux + dvx) / 3.0, -(duy + dvy) / 3.0

        def perp_sq_dot(wx: float, wy: float, dwx: float, dwy: float) -> tuple[float, float]:
            n2 = wx * wx + wy * wy
            k = 2.0 * (wx * dwx + wy * dwy) / n2
            return ((-dwy + k * wy) / n2, (dwx - k * wx) / n2)

        def unit_dot(wx: float, wy: float, dwx: float, dwy: float, n: float) -> tuple[float, float]:
            ex, ey = wx / n, wy / n
            k = ex * dwx + ey * dwy
            return ((dwx - k * ex) / n, (dwy - k * ey) / n)

        return self._position_block(
            np.zeros((9, 9)),
            perp_sq_dot(ax, ay, dax, day),
            perp_sq_dot(ux, uy, dux, duy),
            perp_sq_dot(vx, vy, dvx, dvy),
            unit_dot(ux, uy, dux, duy, q),
            unit_dot(vx, vy, dvx, dvy, p),
        )

    def point_velocities(self, c: Any, c_dot_pose: Any) -> np.ndarray:
        """Planar velocities ``[x_dot_i, y_dot_i]`` (m/s) of the robots, shape (3, 2).

        ``c`` the cluster vector (its pose/shape values are used), ``c_dot_pose`` the rates
        ``[x_c, y_c, Q_c, beta_c, q_c, p_c]_dot`` (m/s, rad/s).  Closed form of the position
        rows of ``jacobian_inverse(inverse(c))`` (see :meth:`point_velocity_values`).
        Raises SingularConfigurationError like :meth:`inverse`.
        """
        c = _as_vector(c, 9, "c").tolist()
        c_dot_pose = _as_vector(c_dot_pose, 6, "c_dot_pose").tolist()
        return np.array(self.point_velocity_values(c, c_dot_pose)).reshape(3, 2)

    def point_velocity_values(self, c_pose: list[float], c_dot_pose: list[float]) -> list[float]:
        """:meth:`point_velocities` on finite floats (no validation), as the flat list
        ``[x1_dot, y1_dot, x2_dot, y2_dot, x3_dot, y3_dot]``.

        The columns of :meth:`jacobian_inverse` summed with the rates as weights: with
        ``o_i = r_i - centroid``, the deformation ``d_2 = q_c_dot u / q``, ``d_3 = beta_c_dot
        J2 v + p_c_dot v / p`` (``d_1 = 0``), its centroid motion ``m = (d_2 + d_3) / 3`` and
        the rotation ``w = -J2 a . m / |a|^2`` it induces in ``Q_c``:
        ``r_i_dot = (x_c_dot, y_c_dot) + (Q_c_dot - w) J2 o_i + d_i - m``.
        ``u``, ``v``, ``a`` come straight from the local triangle of :meth:`inverse`.
        """
        _, _, heading, beta, q, p = c_pose[:6]
        vx_c, vy_c, w_q, w_b, w_qc, w_pc = c_dot_pose
        dist1, cos_q, sin_q, cos_psi, sin_psi, v_x, v_y = self._local_triangle(heading, beta, q, p)
        ux, uy = q * cos_psi, q * sin_psi  # r2 - r1
        vx, vy = cos_psi * v_x - sin_psi * v_y, sin_psi * v_x + cos_psi * v_y  # r3 - r1
        ax, ay = dist1 * cos_q, dist1 * sin_q  # r1 - centroid
        d2x, d2y = w_qc * ux / q, w_qc * uy / q
        d3x, d3y = -w_b * vy + w_pc * vx / p, w_b * vx + w_pc * vy / p
        mx, my = (d2x + d3x) / 3.0, (d2y + d3y) / 3.0
        a2 = dist1 * dist1
        omega = w_q + (-ay * mx + ax * my) / a2  # Q_c_dot - w
        tx, ty = vx_c - mx, vy_c - my
        o2x, o2y = ax + ux, ay + uy
        o3x, o3y = ax + vx, ay + vy
        return [
            tx - omega * ay,
            ty + omega * ax,
            tx - omega * o2y + d2x,
            ty + omega * o2x + d2y,
            tx - omega * o3y + d3x,
            ty + omega * o3x + d3y,
        ]


class NRobotCluster(ClusterDefinition):
    """Cluster of ``n >= 2`` robots: centroid, heading, body-frame shape, headings.

    Robot vector ``r = [x_1, y_1, q_1, ..., x_n, y_n, q_n]``; cluster vector::

        c = [x_c, y_c, Q_c, u_2, w_2, u_3, w_3, ..., u_{n-1}, w_{n-1}, u_n, q_1, ..., q_n]

    * ``(x_c, y_c) = mean(r_i)`` - the centroid, m;
    * ``Q_c = atan2(y_1 - y_c, x_1 - x_c)`` - the heading points from the centroid at robot 1
      (as in :class:`ThreeRobotCluster`), rad;
    * ``(u_i, w_i) = R(Q_c)^T (r_i - centroid)`` - the Cartesian coordinates of robot ``i`` in
      the *body frame* (origin at the centroid, +x towards robot 1), m.

    The body coordinates of all ``n`` robots obey three identities: ``w_1 = 0`` (robot 1 lies
    on the body +x axis), ``sum u_i = 0`` and ``sum w_i = 0`` (the origin is the centroid).
    So ``u_1 = -(u_2 + ... + u_n)`` and ``w_n = -(w_2 + ... + w_{n-1})`` are implied, and the
    ``2 n - 3`` independent shape variables are ``u_2..u_n`` and ``w_2..w_{n-1}``
    (interleaved per robot as above; the names are ``"u2", "w2", ...``).  ``n_pose = 2 n``.

    Bijective on ``u_1 = |r_1 - centroid| > 0``; ``inverse`` is ``r_i = centroid + R(Q_c)
    (u_i, w_i)``.  The velocity maps are O(n) (:meth:`jacobian_apply`,
    :meth:`jacobian_inverse_apply`, :meth:`jacobian_dot_apply`); with the body-frame
    velocities ``nu_i = R^T (r_i_dot - centroid_dot)``::

        Q_c_dot = nu_1y / u_1,   u_i_dot = nu_ix + Q_c_dot w_i,   w_i_dot = nu_iy - Q_c_dot u_i
        r_i_dot = centroid_dot + R (u_i_dot - Q_c_dot w_i,  w_i_dot + Q_c_dot u_i)

    ``J^-1`` has no division at all and O(n) non-zeros; ``J`` divides only by ``u_1``.

    Singular (SingularConfigurationError; ``is_singular`` True): robot 1 closer than
    ``min_spacing_m`` (default 1 mm) to the centroid, where ``Q_c`` is undefined.  Coincident
    or collinear robots are *not* singular for this map (collision avoidance is not its job;
    an O(n^2) pair check would break the linear cost).  For ``n = 2`` this means spacing below
    ``2 min_spacing_m``.

    Relation to the thesis's variables: ``n = 2``: ``Q_c = Q_c(two) - pi/2`` and
    ``u_2 = -d_c``.  ``n = 3``: ``Q_c`` is that of :class:`ThreeRobotCluster`, and with
    ``b_1 = (-(u_2 + u_3), 0)``, ``b_2 = (u_2, w_2)``, ``b_3 = (u_3, -w_2)``:
    ``q_c = |b_2 - b_1|``, ``p_c = |b_3 - b_1|``, ``beta_c = angle(b_3 - b_1) - angle(b_2 - b_1)``.
    """

    def __init__(self, n: Any, min_spacing_m: float = DEFAULT_MIN_SPACING_M) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise ValueError("n (number of robots) must be an integer >= 2, got %r" % (n,))
        n = int(n)
        self.n_robots = n
        self.n_pose = 2 * n
        self.min_spacing_m = _check_positive(min_spacing_m, "min_spacing_m")
        shape_names = []
        for k in range(2, n):
            shape_names += ["u%d" % k, "w%d" % k]
        shape_names.append("u%d" % n)
        self.names = ("x_c", "y_c", "Q_c", *shape_names, *("q%d" % k for k in range(1, n + 1)))
        self.angle_mask = _read_only([False, False, True] + [False] * (2 * n - 3) + [True] * n)
        # index maps (0-based robot k): u_k at c[2k + 1] (k = 1..n-1), w_k at c[2k + 2]
        # (k = 1..n-2); robot k's x, y, q at r[3k], r[3k + 1], r[3k + 2]
        self._u_rows = 2 * np.arange(1, n) + 1
        self._w_rows = 2 * np.arange(1, n - 1) + 2
        self._px = 3 * np.arange(n)
        self._py = self._px + 1
        self._ph = self._px + 2

    def __repr__(self) -> str:
        return "NRobotCluster(%d, min_spacing_m=%r)" % (self.n_robots, self.min_spacing_m)

    # -- helpers ------------------------------------------------------------------------
    def _pack(self, out: np.ndarray, u: np.ndarray, w: np.ndarray) -> None:
        """Write the independent body coordinates (or rates) of ``u, w`` (shape (n,)) into
        the shape slots of the cluster vector ``out``."""
        out[self._u_rows] = u[1:]
        out[self._w_rows] = w[1:-1]

    def _unpack(self, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Full body coordinates (or rates) ``u, w`` (shape (n,)) of a cluster vector, with
        the implied ``u_1 = -sum(u_2..u_n)``, ``w_1 = 0``, ``w_n = -sum(w_2..w_{n-1})``."""
        n = self.n_robots
        u = np.empty(n)
        w = np.zeros(n)
        u[1:] = c[self._u_rows]
        u[0] = -u[1:].sum()
        w[1:-1] = c[self._w_rows]
        w[-1] -= w[1:-1].sum()
        return u, w

    def _frame(
        self, r: Any, name: str = "r"
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, float, np.ndarray, np.ndarray]:
        """``(r, centroid, d, dist1, cos Q_c, sin Q_c, u, w)``: validated robot vector,
        centroid (2,), offsets ``d = r_i - centroid`` (n, 2), ``|d_1|`` and the body
        coordinates; raises SingularConfigurationError when ``|d_1| < min_spacing_m``."""
        r = _as_vector(r, 3 * self.n_robots, name)
        pos = r.reshape(self.n_robots, 3)[:, :2]
        centroid = pos.mean(axis=0)
        d = pos - centroid
        dist1 = math.hypot(d[0, 0], d[0, 1])
        if not dist1 >= self.min_spacing_m:
            raise SingularConfigurationError(
                "robot 1 is %.3g m from the centroid, closer than min_spacing_m=%.3g m: the "
                "n-robot cluster heading Q_c is undefined" % (dist1, self.min_spacing_m)
            )
        cos_q, sin_q = d[0, 0] / dist1, d[0, 1] / dist1
        u = d[:, 0] * cos_q + d[:, 1] * sin_q
        w = d[:, 1] * cos_q - d[:, 0] * sin_q
        return r, centroid, d, dist1, cos_q, sin_q, u, w

    def _body_rates(
        self, r_dot: Any, cos_q: float, sin_q: float, dist1: float, u: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
        """``(r_dot, centroid_dot, nu_x, nu_y, Q_c_dot, u_dot, w_dot)`` for all robots."""
        r_dot = _as_vector(r_dot, 3 * self.n_robots, "r_dot")
        vel = r_dot.reshape(self.n_robots, 3)[:, :2]
        centroid_dot = vel.mean(axis=0)
        rel = vel - centroid_dot
        nu_x = rel[:, 0] * cos_q + rel[:, 1] * sin_q
        nu_y = rel[:, 1] * cos_q - rel[:, 0] * sin_q
        q_dot = nu_y[0] / dist1
        return r_dot, centroid_dot, nu_x, nu_y, q_dot, nu_x + q_dot * w, nu_y - q_dot * u

    def is_singular(self, r: Any, min_spacing_m: float | None = None) -> bool:
        """True if robot 1 is closer than ``min_spacing_m`` (m; default the cluster's guard)
        to the centroid of ``r`` (shape (3 n,))."""
        r = _as_vector(r, 3 * self.n_robots, "r")
        limit = self.min_spacing_m if min_spacing_m is None else float(min_spacing_m)
        pos = r.reshape(self.n_robots, 3)[:, :2]
        d1 = pos[0] - pos.mean(axis=0)
        return not math.hypot(d1[0], d1[1]) >= limit

    def body_coordinates(self, c: Any) -> np.ndarray:
        """Body-frame positions ``(u_i, w_i)`` (m) of all robots for the cluster vector ``c``,
        shape ``(n, 2)``, including the implied ``u_1``, ``w_1 = 0`` and ``w_n``."""
        u, w = self._unpack(_as_vector(c, 3 * self.n_robots, "c"))
        return np.column_stack([u, w])

    # -- maps ---------------------------------------------------------------------------
    def forward(self, r: Any) -> np.ndarray:
        """Cluster vector (m, rad; ``Q_c`` and headings wrapped to (-pi, pi]) of ``r``. O(n)."""
        r, centroid, d, _, _, _, u, w = self._frame(r)
        out = np.empty(3 * self.n_robots)
        out[0:2] = centroid
        out[2] = math.atan2(d[0, 1], d[0, 0])
        self._pack(out, u, w)
        out[2 * self.n_robots :] = wrap_to_pi(r[self._ph])
        return out

    def inverse(self, c: Any) -> np.ndarray:
        """Robot vector of ``c``: ``r_i = centroid + R(Q_c) (u_i, w_i)``, headings passed
        through.  O(n).  Raises SingularConfigurationError when the implied
        ``u_1 = -(u_2 + ... + u_n)`` is below ``min_spacing_m`` (robot 1 would not be on the
        +x body axis at least that far from the centroid)."""
        c = _as_vector(c, 3 * self.n_robots, "c")
        u, w = self._unpack(c)
        if not u[0] >= self.min_spacing_m:
            raise SingularConfigurationError(
                "u_1 = -(u_2 + ... + u_n) = %.3g m: robot 1 must be at least min_spacing_m="
                "%.3g m from the centroid on the body +x axis" % (u[0], self.min_spacing_m)
            )
        cos_q, sin_q = math.cos(c[2]), math.sin(c[2])
        out = np.empty(3 * self.n_robots)
        out[self._px] = c[0] + cos_q * u - sin_q * w
        out[self._py] = c[1] + sin_q * u + cos_q * w
        out[self._ph] = c[2 * self.n_robots :]
        return out

    def jacobian_apply(self, r: Any, r_dot: Any) -> np.ndarray:
        """``c_dot = J(r) r_dot`` (m/s, rad/s) in O(n), without forming ``J``."""
        _, _, _, dist1, cos_q, sin_q, u, w = self._frame(r)
        r_dot, centroid_dot, _, _, q_dot, u_dot, w_dot = self._body_rates(
            r_dot, cos_q, sin_q, dist1, u, w
        )
        out = np.empty(3 * self.n_robots)
        out[0:2] = centroid_dot
        out[2] = q_dot
        self._pack(out, u_dot, w_dot)
        out[2 * self.n_robots :] = r_dot[self._ph]
        return out

    def _velocities(
        self,
        centroid_dot: np.ndarray,
        q_dot: float,
        c_dot: np.ndarray,
        cos_q: float,
        sin_q: float,
        u: np.ndarray,
        w: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """World velocities ``(x_dot, y_dot)`` (m/s, shape (n,)) of all robots."""
        u_dot, w_dot = self._unpack(c_dot)
        bx = u_dot - q_dot * w
        by = w_dot + q_dot * u
        return (
            centroid_dot[0] + cos_q * bx - sin_q * by,
            centroid_dot[1] + sin_q * bx + cos_q * by,
        )

    def jacobian_inverse_apply(self, r: Any, c_dot: Any) -> np.ndarray:
        """``r_dot = J(r)^-1 c_dot`` (m/s, rad/s) in O(n), without forming ``J^-1``."""
        _, _, _, _, cos_q, sin_q, u, w = self._frame(r)
        c_dot = _as_vector(c_dot, 3 * self.n_robots, "c_dot")
        x_dot, y_dot = self._velocities(c_dot[0:2], c_dot[2], c_dot, cos_q, sin_q, u, w)
        out = np.empty(3 * self.n_robots)
        out[self._px] = x_dot
        out[self._py] = y_dot
        out[self._ph] = c_dot[2 * self.n_robots :]
        return out

    def jacobian_dot_apply(self, r: Any, r_dot: Any, v: Any = None) -> np.ndarray:
        """``J_dot(r, r_dot) v`` in O(n) (``v`` defaults to ``r_dot``), without forming
        ``J_dot``."""
        _, _, _, dist1, cos_q, sin_q, u, w = self._frame(r)
        r_dot, _, _, _, q_dot, u_dot, w_dot = self._body_rates(r_dot, cos_q, sin_q, dist1, u, w)
        v = _as_vector(r_dot if v is None else v, 3 * self.n_robots, "v")
        vel = v.reshape(self.n_robots, 3)[:, :2]
        rel = vel - vel.mean(axis=0)
        bx = rel[:, 0] * cos_q + rel[:, 1] * sin_q
        by = rel[:, 1] * cos_q - rel[:, 0] * sin_q
        g_v = by[0] / dist1  # (Q_c row of J) . v
        g_dot_v = -(q_dot * bx[0] + u_dot[0] * by[0] / dist1) / dist1  # (its rate) . v
        out = np.zeros(3 * self.n_robots)
        out[2] = g_dot_v
        self._pack(
            out,
            w_dot * g_v + w * g_dot_v + q_dot * by,
            -u_dot * g_v - u * g_dot_v - q_dot * bx,
        )
        return out

    def jacobian(self, r: Any) -> np.ndarray:
        """Dense ``J(r)`` (3n x 3n), built in O(n^2) from the closed form of
        :meth:`jacobian_apply` (prefer that for products)."""
        n = self.n_robots
        _, _, _, dist1, cos_q, sin_q, u, w = self._frame(r)
        jac = np.zeros((3 * n, 3 * n))
        jac[0, self._px] = 1.0 / n
        jac[1, self._py] = 1.0 / n
        jac[2 * n + np.arange(n), self._ph] = 1.0
        delta = np.full(n, -1.0 / n)
        delta[0] += 1.0
        gx, gy = -sin_q * delta / dist1, cos_q * delta / dist1  # dQ_c / d(x_j, y_j)
        jac[2, self._px] = gx
        jac[2, self._py] = gy
        centre = np.eye(n) - 1.0 / n  # d(r_i - centroid) / d r_j
        ui, wi = np.arange(1, n), np.arange(1, n - 1)
        rows = self._u_rows[:, None]
        jac[rows, self._px] = np.outer(w[ui], gx) + cos_q * centre[ui]
        jac[rows, self._py] = np.outer(w[ui], gy) + sin_q * centre[ui]
        rows = self._w_rows[:, None]
        jac[rows, self._px] = -np.outer(u[wi], gx) - sin_q * centre[wi]
        jac[rows, self._py] = -np.outer(u[wi], gy) + cos_q * centre[wi]
        return jac

    def jacobian_inverse(self, r: Any) -> np.ndarray:
        """Dense closed-form ``J(r)^-1`` (3n x 3n) with O(n) non-zeros; no inversion.

        Columns: ``x_c, y_c`` translate every robot; ``Q_c`` rotates it about the centroid
        (``J2 (r_i - centroid)``); ``u_k`` moves robot ``k`` along the body x axis and robot
        1 the opposite way; ``w_k`` moves robot ``k`` along the body y axis and robot ``n``
        the opposite way; headings: identity.
        """
        n = self.n_robots
        _, _, d, _, cos_q, sin_q, _, _ = self._frame(r)
        inv = np.zeros((3 * n, 3 * n))
        inv[self._px, 0] = 1.0
        inv[self._py, 1] = 1.0
        inv[self._px, 2] = -d[:, 1]
        inv[self._py, 2] = d[:, 0]
        ui, wi = np.arange(1, n), np.arange(1, n - 1)
        inv[self._px[ui], self._u_rows] = cos_q
        inv[self._py[ui], self._u_rows] = sin_q
        inv[self._px[0], self._u_rows] = -cos_q
        inv[self._py[0], self._u_rows] = -sin_q
        inv[self._px[wi], self._w_rows] = -sin_q
        inv[self._py[wi], self._w_rows] = cos_q
        inv[self._px[n - 1], self._w_rows] = sin_q
        inv[self._py[n - 1], self._w_rows] = -cos_q
        inv[self._ph, 2 * n + np.arange(n)] = 1.0
        return inv

    def jacobian_dot(self, r: Any, r_dot: Any) -> np.ndarray:
        """Dense analytic ``dJ/dt`` (3n x 3n) along ``r_dot`` (m/s, rad/s), O(n^2)."""
        n = self.n_robots
        _, _, _, dist1, cos_q, sin_q, u, w = self._frame(r)
        _, _, _, _, q_dot, u_dot, w_dot = self._body_rates(r_dot, cos_q, sin_q, dist1, u, w)
        delta = np.full(n, -1.0 / n)
        delta[0] += 1.0
        gx, gy = -sin_q * delta / dist1, cos_q * delta / dist1
        d1_dot = u_dot[0]  # d|r_1 - centroid|/dt
        gx_dot = (-q_dot * cos_q / dist1 + sin_q * d1_dot / dist1**2) * delta
        gy_dot = (-q_dot * sin_q / dist1 - cos_q * d1_dot / dist1**2) * delta
        out = np.zeros((3 * n, 3 * n))
        out[2, self._px] = gx_dot
        out[2, self._py] = gy_dot
        centre = np.eye(n) - 1.0 / n
        ui, wi = np.arange(1, n), np.arange(1, n - 1)
        rows = self._u_rows[:, None]
        out[rows, self._px] = (
            np.outer(w_dot[ui], gx) + np.outer(w[ui], gx_dot) - q_dot * sin_q * centre[ui]
        )
        out[rows, self._py] = (
            np.outer(w_dot[ui], gy) + np.outer(w[ui], gy_dot) + q_dot * cos_q * centre[ui]
        )
        rows = self._w_rows[:, None]
        out[rows, self._px] = (
            -np.outer(u_dot[wi], gx) - np.outer(u[wi], gx_dot) - q_dot * cos_q * centre[wi]
        )
        out[rows, self._py] = (
            -np.outer(u_dot[wi], gy) - np.outer(u[wi], gy_dot) - q_dot * sin_q * centre[wi]
        )
        return out

    def point_velocities(self, c: Any, c_dot_pose: Any) -> np.ndarray:
        """Planar velocities ``[x_dot_i, y_dot_i]`` (m/s) of every robot, shape ``(n, 2)``, in
        O(n): the position rows of ``J^-1`` at ``inverse(c)`` applied to the commanded
        ``c_dot_pose`` (shape ``(2 n,)``, m/s and rad/s).  Raises like :meth:`inverse`."""
        c = _as_vector(c, 3 * self.n_robots, "c")
        c_dot_pose = _as_vector(c_dot_pose, self.n_pose, "c_dot_pose")
        u, w = self._unpack(c)
        if not u[0] >= self.min_spacing_m:
            self.inverse(c)  # raises with the message
        x_dot, y_dot = self._velocities(
            c_dot_pose[0:2], c_dot_pose[2], c_dot_pose, math.cos(c[2]), math.sin(c[2]), u, w
        )
        return np.column_stack([x_dot, y_dot])


def make_cluster(kind: Any, **options: Any) -> ClusterDefinition:
    """Build a cluster definition from its kind.

    ``"two"`` gives :class:`TwoRobotCluster`, ``"three"`` :class:`ThreeRobotCluster` and
    ``("n", n)`` :class:`NRobotCluster` of ``n >= 2`` robots; ``options`` are passed to the
    class (e.g. ``min_spacing_m``).  Any other kind, or a bad ``n``, raises ValueError naming
    it.
    """
    if isinstance(kind, str):
        if kind == "two":
            return TwoRobotCluster(**options)
        if kind == "three":
            return ThreeRobotCluster(**options)
    elif isinstance(kind, tuple) and len(kind) == 2 and kind[0] == "n":
        n = kind[1]
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise ValueError(
                "cluster kind %r: n (number of robots) must be an integer >= 2, got %r" % (kind, n)
            )
        return NRobotCluster(n, **options)
    raise ValueError("unknown cluster kind %r (expected 'two', 'three' or ('n', n))" % (kind,))


#: Cluster kinds by name, as configs and scenario files spell them.
CLUSTER_KINDS = ("two", "three", "n")
_ROBOTS_OF_KIND = {"two": 2, "three": 3}


def make_cluster_for(kind: str, n_robots: int, **options: Any) -> ClusterDefinition:
    """Cluster definition for ``n_robots`` robots named by ``kind`` (``"two" | "three" | "n"``).

    ``"two"`` and ``"three"`` need exactly 2 and 3 robots; ``"n"`` takes any ``n >= 2``.
    Raises ConfigError (a ValueError) naming the mismatch.
    """
    if kind not in CLUSTER_KINDS:
        raise ConfigError(
            "unknown cluster kind %r (expected one of %s)" % (kind, ", ".join(CLUSTER_KINDS))
        )
    wanted = _ROBOTS_OF_KIND.get(kind)
    if wanted is not None and n_robots != wanted:
        raise ConfigError(
            "cluster kind %r needs exactly %d robots, got %d" % (kind, wanted, n_robots)
        )
    if kind == "n":
        if n_robots < 2:
            raise ConfigError("cluster kind 'n' needs at least 2 robots, got %d" % n_robots)
        return make_cluster(("n", n_robots), **options)
    return make_cluster(kind, **options)
