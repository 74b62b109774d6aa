"""Rigid-body dynamics of differential-drive robots, in robot space and in cluster space.

Thesis §2.2 (eqs 2.3-2.8) with errata 2, 3 and 4 of docs/architecture.md §16 applied; the
derivation, the checks of every erratum and the conventions are in ``docs/cluster-space.md``
(section "Cluster dynamics").

Conventions (SI units, REP-103: x forward, y left, angles counter-clockwise positive):

* ``r_i = [x_i, y_i, q_i]`` is the pose of the **wheel-axle midpoint** P of robot ``i``
  (m, m, rad); the centre of mass C sits ``d = com_offset_m`` ahead of P along the heading.
* ``V_i = [v_i, w_i]``: forward speed of P (m/s) and yaw rate (rad/s);
  ``r_dot_i = S(r_i) V_i`` (eq. 2.1).
* Wheel torques ``tau_i = [tau_left, tau_right]`` (N m), the agents' wheel order
  (``agents.drive``: the right wheel is at ``-b/2`` on the robot's y axis, so a positive yaw
  moment comes from ``tau_right > tau_left``).  Stacked vectors interleave the robots:
  ``r = [x1, y1, q1, x2, ...]``, ``V = [v1, w1, v2, w2, ...]``,
  ``tau = [tau_l1, tau_r1, tau_l2, tau_r2, ...]``.

Robot-space model (eq. 2.3, no gravity)::

    M(r) r_ddot + b(r, r_dot) = B(r) tau - A(r)^T lambda,        A(r) r_dot = 0

    M = [[m, 0, -m d sin q], [0, m, m d cos q], [-m d sin q, m d cos q, I + m d^2]]
    b = [-m d q_dot^2 cos q, -m d q_dot^2 sin q, 0]                      (a vector)
    B = (1/rho) [[cos q, cos q], [sin q, sin q], [-b/2, b/2]]             (tau = [l, r])
    A = [-sin q, cos q, 0]

with ``I`` the yaw inertia about the centre of mass.  Reduced model (eq. 2.8) per robot::

    m v_dot - m d w^2 = F = (tau_l + tau_r) / rho
    (I + m d^2) w_dot + m d v w = T = (b/2) (tau_r - tau_l) / rho

or, in wheel-torque units, ``H_i V_dot_i + E_i = tau_i`` with the constant matrix
``H_i = K_i^T diag(m, I + m d^2)`` and ``E_i = K_i^T [-m d w^2, m d v w]``, where
``K_i = [[rho/2, rho/2], [-rho/b, rho/b]]`` maps wheel speeds ``[omega_l, omega_r]`` to
``[v, w]`` (so ``K_i^T = (S^T B)^-1`` maps ``[F, T]`` to wheel torques).  ``H_i`` is
invertible but **not symmetric**; the symmetric positive definite objects are the reduced
inertia ``S^T M S = diag(m, I + m d^2)`` and the wheel-space inertia ``H_i K_i``.

The cluster-space model of any :class:`coordinator.cluster.ClusterDefinition`
(:func:`cluster_dynamics`, eqs 2.5-2.8) reduces to exactly this block-diagonal model: the
cluster Jacobian drops out of ``H`` and ``E``.  Controllers and the simulator should use the
O(n) per-robot form (:func:`reduced_robot_dynamics`, :func:`reduced_dynamics`,
:func:`forward_dynamics`, :func:`inverse_dynamics`, :func:`robot_accelerations`); the
cluster-space version exists to show, and test, that equivalence.

Pure math: numpy/scipy and the standard library; no clock, no I/O, no logging.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from coordinator.arrays import as_finite_vector as _vector
from coordinator.cluster import ClusterDefinition
from protocol import ev3
from protocol.config import Schema
from protocol.params import declared, param, validate

__all__ = [
    "A",
    "B",
    "ClusterDynamics",
    "M",
    "RobotParams",
    "S",
    "b",
    "cluster_dynamics",
    "constrained_forward_dynamics",
    "constraint_matrix",
    "constraint_matrix_dot",
    "coriolis_vector",
    "forward_dynamics",
    "inertia_matrix",
    "input_matrix",
    "inverse_dynamics",
    "kinetic_energy",
    "reduced_dynamics",
    "reduced_robot_dynamics",
    "robot_accelerations",
    "stacked_constraint_matrix",
    "stacked_constraint_matrix_dot",
    "stacked_coriolis_vector",
    "stacked_inertia_matrix",
    "stacked_input_matrix",
    "stacked_velocity_basis",
    "stacked_velocity_basis_dot",
    "velocity_basis",
    "velocity_basis_dot",
    "wheel_jacobian",
]


# -- parameters ------------------------------------------------------------------------------
@declared(where="body")
@dataclass(frozen=True)
class RobotParams:
    """Rigid-body parameters of one differential-drive robot (SI units, validated).

    * ``mass_kg`` - total mass ``m`` (kg), > 0.
    * ``inertia_kgm2`` - yaw moment of inertia ``I`` (kg m^2) **about the centre of mass**,
      > 0.  (The inertia about the axle midpoint is ``I + m d^2``.)
    * ``com_offset_m`` - ``d`` (m), distance from the wheel-axle midpoint to the centre of
      mass along the heading (positive: ahead of the axle; negative: behind).  Default 0.
    * ``wheel_radius_m`` - ``rho`` (m), > 0.
    * ``wheel_separation_m`` - ``b`` (m), distance between the wheel contact points, > 0.

    Defaults: the thesis's EV3 robot (:mod:`protocol.ev3`).  The declaration
    (``RobotParams.SCHEMA``, :mod:`protocol.params`) is extended by the simulated plant's
    :class:`sim.plant.PlantParams`.  Values are converted to float; a non-finite or
    out-of-range value raises :class:`protocol.errors.ConfigError` (a ValueError) naming
    the field.
    """

    if TYPE_CHECKING:  # set by @declared (no annotation at run time: not a dataclass field)
        SCHEMA: ClassVar[Schema]

    mass_kg: float = param(ev3.MASS_KG, "total mass", unit="kg", greater_than=0.0)
    inertia_kgm2: float = param(
        ev3.INERTIA_KGM2,
        "yaw moment of inertia about the centre of mass",
        unit="kg m^2",
        greater_than=0.0,
    )
    com_offset_m: float = param(
        0.0, "centre of mass ahead of the wheel axle (negative: behind)", unit="m"
    )
    wheel_radius_m: float = param(ev3.WHEEL_RADIUS_M, "wheel radius", unit="m", greater_than=0.0)
    wheel_separation_m: float = param(
        ev3.WHEEL_SEPARATION_M,
        "distance between the wheel contact points",
        unit="m",
        greater_than=0.0,
    )

    def __post_init__(self) -> None:
        validate(self)

    @property
    def yaw_inertia_axle_kgm2(self) -> float:
        """Yaw inertia about the wheel-axle midpoint, ``I + m d^2`` (kg m^2)."""
        return self.inertia_kgm2 + self.mass_kg * self.com_offset_m**2


def block_diag(*blocks):
    """``scipy.linalg.block_diag`` of ``blocks``, imported on first use (the agents and the
    simulated plant import this module and never need scipy)."""
    from scipy.linalg import block_diag as scipy_block_diag

    return scipy_block_diag(*blocks)


# -- validation helpers ----------------------------------------------------------------------


def _params(value: Any) -> RobotParams:
    if not isinstance(value, RobotParams):
        raise TypeError("expected RobotParams, got %r" % (value,))
    return value


def _params_list(params_list: Any) -> tuple[RobotParams, ...]:
    out = tuple(_params(p) for p in params_list)
    if not out:
        raise ValueError("params_list must hold one RobotParams per robot, got none")
    return out


# -- one robot, robot space ------------------------------------------------------------------
def inertia_matrix(r: Any, p: RobotParams) -> np.ndarray:
    """Inertia matrix ``M(r)`` (3x3; kg, kg m, kg m^2) of one robot, erratum 2.

    ``r = [x, y, q]`` (m, m, rad) is the axle-midpoint pose.  From the kinetic energy
    ``T = m |v_C|^2 / 2 + I q_dot^2 / 2`` of a body whose centre of mass is ``d`` ahead of the
    axle midpoint; symmetric positive definite for ``m, I > 0``.
    """
    q = _vector(r, 3, "r")[2]
    p = _params(p)
    m, d = p.mass_kg, p.com_offset_m
    s, c = math.sin(q), math.cos(q)
    return np.array(
        [
            [m, 0.0, -m * d * s],
            [0.0, m, m * d * c],
            [-m * d * s, m * d * c, p.yaw_inertia_axle_kgm2],
        ]
    )


def coriolis_vector(r: Any, r_dot: Any, p: RobotParams) -> np.ndarray:
    """Coriolis/centripetal vector ``b(r, r_dot)`` (3,; N, N, N m) of one robot, erratum 3.

    ``b = [-m d q_dot^2 cos q, -m d q_dot^2 sin q, 0]``: the Christoffel terms of
    :func:`inertia_matrix` (the centripetal acceleration of the offset centre of mass).
    ``r_dot = [x_dot, y_dot, q_dot]`` (m/s, m/s, rad/s).
    """
    q = _vector(r, 3, "r")[2]
    qd = _vector(r_dot, 3, "r_dot")[2]
    p = _params(p)
    k = -p.mass_kg * p.com_offset_m * qd * qd
    return np.array([k * math.cos(q), k * math.sin(q), 0.0])


def input_matrix(r: Any, p: RobotParams) -> np.ndarray:
    """Input matrix ``B(r)`` (3x2; 1/m, 1/m, 1) of one robot, erratum 4.

    Maps the wheel torques ``tau = [tau_left, tau_right]`` (N m) to generalised forces
    ``[F_x, F_y, T_z]`` (N, N, N m) at the axle midpoint::

        B = (1/rho) [[cos q, cos q], [sin q, sin q], [-b/2, b/2]]

    i.e. forward force ``(tau_l + tau_r)/rho`` and yaw moment ``(b/2)(tau_r - tau_l)/rho``.
    """
    q = _vector(r, 3, "r")[2]
    p = _params(p)
    inv_rho = 1.0 / p.wheel_radius_m
    s, c = math.sin(q) * inv_rho, math.cos(q) * inv_rho
    h = 0.5 * p.wheel_separation_m * inv_rho
    return np.array([[c, c], [s, s], [-h, h]])


def constraint_matrix(r: Any) -> np.ndarray:
    """Non-holonomic constraint ``A(r) = [[-sin q, cos q, 0]]`` (1x3): ``A r_dot = 0``.

    No lateral slip of the wheel-axle midpoint (the lateral velocity ``A r_dot`` is in m/s).
    """
    q = _vector(r, 3, "r")[2]
    return np.array([[-math.sin(q), math.cos(q), 0.0]])


def constraint_matrix_dot(r: Any, r_dot: Any) -> np.ndarray:
    """Time derivative ``A_dot = [[-q_dot cos q, -q_dot sin q, 0]]`` (1x3, 1/s)."""
    q = _vector(r, 3, "r")[2]
    qd = _vector(r_dot, 3, "r_dot")[2]
    return np.array([[-qd * math.cos(q), -qd * math.sin(q), 0.0]])


def velocity_basis(r: Any) -> np.ndarray:
    """``S(r) = [[cos q, 0], [sin q, 0], [0, 1]]`` (3x2): ``r_dot = S V``, ``A S = 0``."""
    q = _vector(r, 3, "r")[2]
    return np.array([[math.cos(q), 0.0], [math.sin(q), 0.0], [0.0, 1.0]])


def velocity_basis_dot(r: Any, r_dot: Any) -> np.ndarray:
    """``S_dot = [[-q_dot sin q, 0], [q_dot cos q, 0], [0, 0]]`` (3x2, 1/s)."""
    q = _vector(r, 3, "r")[2]
    qd = _vector(r_dot, 3, "r_dot")[2]
    return np.array([[-qd * math.sin(q), 0.0], [qd * math.cos(q), 0.0], [0.0, 0.0]])


def wheel_jacobian(p: RobotParams) -> np.ndarray:
    """``K`` (2x2, m and m/m): ``[v, w] = K [omega_left, omega_right]`` (rad/s -> m/s, rad/s).

    ``K = [[rho/2, rho/2], [-rho/b, rho/b]]`` (the same map as
    ``agents.drive.wheels_to_twist``).  By virtual power ``K^T = (S^T B)^-1``.
    """
    p = _params(p)
    rho, sep = p.wheel_radius_m, p.wheel_separation_m
    return np.array([[0.5 * rho, 0.5 * rho], [-rho / sep, rho / sep]])


#: Thesis symbols (eq. 2.3) as aliases of the descriptive names.
M = inertia_matrix
b = coriolis_vector
B = input_matrix
A = constraint_matrix
S = velocity_basis


def kinetic_energy(V: Any, params_list: Sequence[RobotParams]) -> float:
    """Total kinetic energy ``sum(m v^2 + (I + m d^2) w^2) / 2`` (J) of the robots.

    Equals ``r_dot^T M r_dot / 2`` whenever ``r_dot = S V`` (constraint satisfied).
    """
    ps = _params_list(params_list)
    V = _vector(V, 2 * len(ps), "V")
    return 0.5 * sum(
        p.mass_kg * V[2 * i] ** 2 + p.yaw_inertia_axle_kgm2 * V[2 * i + 1] ** 2
        for i, p in enumerate(ps)
    )


# -- stacked robot-space model (eq. 2.4) -----------------------------------------------------
def _split(r: Any, ps: tuple[RobotParams, ...], name: str) -> list[np.ndarray]:
    arr = _vector(r, 3 * len(ps), name)
    return [arr[3 * i : 3 * i + 3] for i in range(len(ps))]


def stacked_inertia_matrix(r: Any, params_list: Sequence[RobotParams]) -> np.ndarray:
    """Block-diagonal ``M_bar(r)`` (3n x 3n) of the stacked robot vector ``r`` (3n,)."""
    ps = _params_list(params_list)
    return block_diag(*(inertia_matrix(ri, p) for ri, p in zip(_split(r, ps, "r"), ps)))


def stacked_coriolis_vector(r: Any, r_dot: Any, params_list: Sequence[RobotParams]) -> np.ndarray:
    """Stacked ``b_bar(r, r_dot)`` (3n,; N, N, N m per robot)."""
    ps = _params_list(params_list)
    pairs = zip(_split(r, ps, "r"), _split(r_dot, ps, "r_dot"), ps)
    return np.concatenate([coriolis_vector(ri, rdi, p) for ri, rdi, p in pairs])


def stacked_input_matrix(r: Any, params_list: Sequence[RobotParams]) -> np.ndarray:
    """Block-diagonal ``B_bar(r)`` (3n x 2n) acting on ``tau = [tau_l1, tau_r1, ...]``."""
    ps = _params_list(params_list)
    return block_diag(*(input_matrix(ri, p) for ri, p in zip(_split(r, ps, "r"), ps)))


def _n_robots(r: Any, name: str = "r") -> int:
    arr = np.asarray(r, dtype=float)
    if arr.ndim != 1 or arr.size == 0 or arr.size % 3:
        raise ValueError("%s must have shape (3 n,), got %s" % (name, arr.shape))
    return arr.size // 3


def _stack_per_robot(block: Any, r: Any, r_dot: Any = None) -> np.ndarray:
    """Block-diagonal stack of ``block(r_i)`` (or ``block(r_i, r_dot_i)``) over the robots."""
    n = _n_robots(r)
    arr = _vector(r, 3 * n, "r")
    if r_dot is None:
        return block_diag(*(block(arr[3 * i : 3 * i + 3]) for i in range(n)))
    vel = _vector(r_dot, 3 * n, "r_dot")
    return block_diag(*(block(arr[3 * i : 3 * i + 3], vel[3 * i : 3 * i + 3]) for i in range(n)))


def stacked_constraint_matrix(r: Any) -> np.ndarray:
    """Block-diagonal ``A_bar(r)`` (n x 3n): one no-slip row per robot."""
    return _stack_per_robot(constraint_matrix, r)


def stacked_constraint_matrix_dot(r: Any, r_dot: Any) -> np.ndarray:
    """Block-diagonal ``A_bar_dot(r, r_dot)`` (n x 3n)."""
    return _stack_per_robot(constraint_matrix_dot, r, r_dot)


def stacked_velocity_basis(r: Any) -> np.ndarray:
    """Block-diagonal ``S_bar(r)`` (3n x 2n): ``r_dot = S_bar V``."""
    return _stack_per_robot(velocity_basis, r)


def stacked_velocity_basis_dot(r: Any, r_dot: Any) -> np.ndarray:
    """Block-diagonal ``S_bar_dot(r, r_dot)`` (3n x 2n, 1/s)."""
    return _stack_per_robot(velocity_basis_dot, r, r_dot)


def constrained_forward_dynamics(
    r: Any, r_dot: Any, tau: Any, params_list: Sequence[RobotParams]
) -> tuple[np.ndarray, np.ndarray]:
    """Full constrained Lagrangian model: ``(r_ddot, lambda)`` for the stacked robots.

    Solves ``M_bar r_ddot + b_bar = B_bar tau - A_bar^T lambda`` together with the
    differentiated constraint ``A_bar r_ddot + A_bar_dot r_dot = 0`` (one KKT system per
    robot).  ``r_ddot`` (3n,; m/s^2, rad/s^2); ``lambda`` (n,; N): robot ``i`` feels the
    lateral no-slip force ``-lambda_i`` along its body +y axis.  Used to cross-check the
    reduced model; the constraint is only enforced at acceleration level, so an integrator
    drifts off ``A r_dot = 0`` at the level of its tolerance.
    """
    ps = _params_list(params_list)
    n = len(ps)
    rs = _split(r, ps, "r")
    rds = _split(r_dot, ps, "r_dot")
    tau = _vector(tau, 2 * n, "tau")
    r_ddot = np.empty(3 * n)
    lam = np.empty(n)
    kkt = np.zeros((4, 4))
    rhs = np.empty(4)
    for i, p in enumerate(ps):
        a_row = constraint_matrix(rs[i])
        kkt[:3, :3] = inertia_matrix(rs[i], p)
        kkt[:3, 3] = a_row[0]
        kkt[3, :3] = a_row[0]
        rhs[:3] = input_matrix(rs[i], p) @ tau[2 * i : 2 * i + 2] - coriolis_vector(
            rs[i], rds[i], p
        )
        rhs[3] = -(constraint_matrix_dot(rs[i], rds[i]) @ rds[i])[0]
        sol = np.linalg.solve(kkt, rhs)
        r_ddot[3 * i : 3 * i + 3] = sol[:3]
        lam[i] = sol[3]
    return r_ddot, lam


# -- reduced model (eq. 2.8), per robot: what controllers and the simulator use --------------
def reduced_robot_dynamics(V_i: Any, p: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    """``(H_i, E_i)`` of one robot: ``H_i V_dot_i + E_i = tau_i = [tau_left, tau_right]``.

    ``V_i = [v, w]`` (m/s, rad/s).  With ``I' = I + m d^2``::

        H_i = rho [[m/2, -I'/b], [m/2, I'/b]]
        E_i = rho m d [-w^2/2 - v w/b, -w^2/2 + v w/b]

    ``H_i`` is constant (state independent) and not symmetric; ``H_i = K^T diag(m, I')``
    with ``K`` = :func:`wheel_jacobian`.  Units: first column of ``H_i`` N m per m/s^2,
    second column N m per rad/s^2; ``E_i`` in N m.
    """
    v, w = _vector(V_i, 2, "V_i")
    p = _params(p)
    rho, sep = p.wheel_radius_m, p.wheel_separation_m
    m, d, i_ax = p.mass_kg, p.com_offset_m, p.yaw_inertia_axle_kgm2
    h_v = 0.5 * rho * m
    h_w = rho * i_ax / sep
    H = np.array([[h_v, -h_w], [h_v, h_w]])
    a = -0.5 * rho * m * d * w * w
    c = rho * m * d * v * w / sep
    E = np.array([a - c, a + c])
    return H, E


def reduced_dynamics(V: Any, params_list: Sequence[RobotParams]) -> tuple[np.ndarray, np.ndarray]:
    """Block-diagonal ``(H, E)`` (2n x 2n, 2n) of the whole cluster, built per robot in O(n).

    ``V = [v1, w1, ..., vn, wn]``; equals :func:`cluster_dynamics` ``H, E`` for every cluster
    definition (see ``docs/cluster-space.md`` (section "Cluster dynamics")).
    """
    ps = _params_list(params_list)
    V = _vector(V, 2 * len(ps), "V")
    blocks = [reduced_robot_dynamics(V[2 * i : 2 * i + 2], p) for i, p in enumerate(ps)]
    return block_diag(*(h for h, _ in blocks)), np.concatenate([e for _, e in blocks])


def robot_accelerations(
    v_mps: float, w_radps: float, tau_left_nm: float, tau_right_nm: float, p: RobotParams
) -> tuple[float, float]:
    """Scalar reduced model of one robot: ``(v_dot, w_dot)`` in (m/s^2, rad/s^2).

    ``v_dot = d w^2 + F/m`` and ``w_dot = (T - m d v w) / (I + m d^2)`` with
    ``F = (tau_l + tau_r)/rho`` (N) and ``T = (b/2)(tau_r - tau_l)/rho`` (N m).  Plain
    ``math`` (no arrays, no validation of the scalars) for the simulator's inner loop.
    """
    inv_rho = 1.0 / p.wheel_radius_m
    force = (tau_left_nm + tau_right_nm) * inv_rho
    moment = 0.5 * p.wheel_separation_m * (tau_right_nm - tau_left_nm) * inv_rho
    m, d = p.mass_kg, p.com_offset_m
    v_dot = d * w_radps * w_radps + force / m
    w_dot = (moment - m * d * v_mps * w_radps) / (p.inertia_kgm2 + m * d * d)
    return v_dot, w_dot


def forward_dynamics(
    V: Any, tau: Any, params_list: Sequence[RobotParams], tau_d: Any = None
) -> np.ndarray:
    """``V_dot = H^-1 (tau - tau_d - E)`` (2n,; m/s^2, rad/s^2 per robot), O(n).

    ``tau = [tau_l1, tau_r1, ...]`` (N m); ``tau_d`` the optional disturbance of eq. 2.8 in the
    same wheel-torque units (``H V_dot + E + tau_d = tau``), default zero.
    """
    ps = _params_list(params_list)
    n = len(ps)
    V = _vector(V, 2 * n, "V")
    tau = _vector(tau, 2 * n, "tau")
    if tau_d is not None:
        tau = tau - _vector(tau_d, 2 * n, "tau_d")
    out = np.empty(2 * n)
    for i, p in enumerate(ps):
        out[2 * i], out[2 * i + 1] = robot_accelerations(
            V[2 * i], V[2 * i + 1], tau[2 * i], tau[2 * i + 1], p
        )
    return out


def inverse_dynamics(V: Any, V_dot: Any, params_list: Sequence[RobotParams]) -> np.ndarray:
    """Wheel torques ``tau = H V_dot + E`` (2n,; N m, ``[tau_l1, tau_r1, ...]``), O(n)."""
    ps = _params_list(params_list)
    n = len(ps)
    V = _vector(V, 2 * n, "V")
    V_dot = _vector(V_dot, 2 * n, "V_dot")
    out = np.empty(2 * n)
    for i, p in enumerate(ps):
        H, E = reduced_robot_dynamics(V[2 * i : 2 * i + 2], p)
        out[2 * i : 2 * i + 2] = H @ V_dot[2 * i : 2 * i + 2] + E
    return out


# -- cluster-space model (eqs 2.5-2.8) -------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ClusterDynamics:
    """Cluster-space model at one state (thesis eqs 2.6-2.8), all arrays float64.

    ``Lambda c_ddot + mu = beta tau - alpha_T lambda`` with ``c_dot = S_c V`` and the
    reduced ``H V_dot + E = tau``:

    * ``Lambda`` (3n x 3n) ``= J^-T M_bar J^-1``; ``mu`` (3n,) ``= J^-T b_bar - Lambda J_dot
      r_dot``; ``beta`` (3n x 2n) ``= J^-T B_bar``; ``alpha_T`` (3n x n) ``= J^-T A_bar^T``;
    * ``S_c`` (3n x 2n) ``= J S_bar``; ``S_c_dot`` ``= J_dot S_bar + J S_bar_dot``;
    * ``H`` (2n x 2n) ``= (S_c^T beta)^-1 S_c^T Lambda S_c``; ``E`` (2n,) ``= (S_c^T
      beta)^-1 S_c^T (Lambda S_c_dot V + mu)``;
    * ``r_dot = S_bar V`` (3n,), ``J``, ``J_inv``, ``J_dot`` (3n x 3n) as used.

    Cluster-space quantities carry the units of the cluster variables (m, rad).
    """

    H: np.ndarray
    E: np.ndarray
    Lambda: np.ndarray
    mu: np.ndarray
    beta: np.ndarray
    alpha_T: np.ndarray
    S_c: np.ndarray
    S_c_dot: np.ndarray
    r_dot: np.ndarray
    J: np.ndarray
    J_inv: np.ndarray
    J_dot: np.ndarray


def cluster_dynamics(
    cluster: ClusterDefinition, r: Any, V: Any, params_list: Sequence[RobotParams]
) -> ClusterDynamics:
    """Cluster-space model of ``cluster`` at robot state ``r`` (3n,) moving with ``V`` (2n,).

    Uses the cluster's ``jacobian``, ``jacobian_inverse`` and ``jacobian_dot`` (so a
    singular configuration raises the cluster's SingularConfigurationError).  ``H`` and ``E``
    equal :func:`reduced_dynamics` for any valid cluster definition - the transform drops
    out - so this is O(n^3) reference code, not for control loops.
    """
    ps = _params_list(params_list)
    n = len(ps)
    if cluster.n_robots != n:
        raise ValueError(
            "cluster has %d robots but params_list has %d entries" % (cluster.n_robots, n)
        )
    r = _vector(r, 3 * n, "r")
    V = _vector(V, 2 * n, "V")
    S_bar = stacked_velocity_basis(r)
    r_dot = S_bar @ V
    J = np.asarray(cluster.jacobian(r), dtype=float)
    J_inv = np.asarray(cluster.jacobian_inverse(r), dtype=float)
    J_dot = np.asarray(cluster.jacobian_dot(r, r_dot), dtype=float)
    J_inv_T = J_inv.T
    Lam = J_inv_T @ stacked_inertia_matrix(r, ps) @ J_inv
    mu = J_inv_T @ stacked_coriolis_vector(r, r_dot, ps) - Lam @ (J_dot @ r_dot)
    beta = J_inv_T @ stacked_input_matrix(r, ps)
    alpha_T = J_inv_T @ stacked_constraint_matrix(r).T
    S_c = J @ S_bar
    S_c_dot = J_dot @ S_bar + J @ stacked_velocity_basis_dot(r, r_dot)
    input_map = S_c.T @ beta
    H = np.linalg.solve(input_map, S_c.T @ Lam @ S_c)
    E = np.linalg.solve(input_map, S_c.T @ (Lam @ (S_c_dot @ V) + mu))
    return ClusterDynamics(
        H=H,
        E=E,
        Lambda=Lam,
        mu=mu,
        beta=beta,
        alpha_T=alpha_T,
        S_c=S_c,
        S_c_dot=S_c_dot,
        r_dot=r_dot,
        J=J,
        J_inv=J_inv,
        J_dot=J_dot,
    )
