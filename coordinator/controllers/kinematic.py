"""The thesis's robot-frame kinematic controller (eq. 4.2 = 5.2 = 6.5) in cluster space.

One step, for the measured robots ``r`` and the reference sample ``(c_d, c_dot_d, c_ddot_d)``:

1. Robot-frame errors (thesis §4.1.1, :func:`~coordinator.controllers.base.robot_frame_errors`):
   ``Delta c = W (c_d - c)`` -> robot displacements ``J^-1 Delta c`` -> ``(x_ie, y_ie,
   theta_ie)`` with ``theta_ie = atan2(dy_i, dx_i) - q_i``.
2. Desired robot velocities ``v_id, w_id`` of each robot's reference point
   (:func:`~coordinator.controllers.base.desired_robot_velocities`).
3. Eq. 4.2, per robot::

       v_ic = v_id cos(theta_ie) + k_i1 x_ie
       w_ic = w_id + k_i2 v_turn y_ie + k_i3 v_turn sin(theta_ie)

   with ``v_turn = v_id`` as in the thesis, except that ``v_turn`` never drops below
   ``min_turn_speed_mps``: the thesis's law (Kanayama's) cannot turn a robot whose reference
   is at rest (``v_id = 0`` removes both turn terms), so a formation could never be
   regulated to a fixed pose; with the floor it can (set it to 0 for the literal law).

No saturation is applied here; the agents scale wheel speeds (diamond limit, eq. 6.2).  The
SMC family and the MPC build on :meth:`KinematicController.velocity_command`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from coordinator.cluster import ClusterDefinition
from coordinator.controllers.base import (
    as_measurement,
    desired_robot_velocity_values,
    gain_values,
    reference_arrays,
    robot_frame_error_values,
)
from protocol.config import FLOAT, FLOATS, Field, Schema
from protocol.errors import ConfigError

__all__ = ["GAINS", "KinematicController", "KinematicGains"]

DEFAULT_K = (1.0, 20.0, 4.0)
DEFAULT_MIN_TURN_SPEED_MPS = 0.05


def _k_problem(value: tuple[float, ...]) -> str | None:
    """``k`` holds 3 values (shared by every robot) or 3 per robot."""
    if len(value) % 3:
        return "must have 3 values (shared) or 3 per robot, got %d" % len(value)
    return None


#: The kinematic controller's gains, declared once (validation, ``--help``,
#: docs/scenarios.md); the MPC and the SMC family reuse these fields.
GAINS = Schema(
    "kinematic",
    [
        Field(
            "k",
            FLOATS,
            DEFAULT_K,
            "eq. 4.2 gains (k_i1, k_i2, k_i3): 3 shared by every robot or 3 per robot",
            unit="1/s, 1/m^2, 1/m",
            greater_than=0.0,
            min_length=3,
            check=_k_problem,
        ),
        Field(
            "weights",
            FLOATS,
            None,
            "diagonal of W, one per pose variable (unset: all ones)",
            greater_than=0.0,
            min_length=1,
            nullable=True,
        ),
        Field(
            "min_turn_speed_mps",
            FLOAT,
            DEFAULT_MIN_TURN_SPEED_MPS,
            "floor of v_turn in the turn terms (0: the thesis's literal law)",
            unit="m/s",
            minimum=0.0,
        ),
    ],
)


@dataclass(frozen=True, init=False)
class KinematicGains:
    """Frozen gains of :class:`KinematicController`, validated by the declaration :data:`GAINS`.

    Keyword-only; an unknown keyword or a bad value raises ConfigError naming the key.

    * ``k`` - ``(k_i1, k_i2, k_i3)`` of eq. 4.2, either three values shared by every robot or
      ``3 n`` values, robot by robot (the thesis's MPC experiment:
      ``[0.1, 5, 0.1, 0.1, 5, 0.1]``).  Units: ``k_i1`` 1/s, ``k_i2`` 1/m^2, ``k_i3`` 1/m; each > 0.
      Default ``(1, 20, 4)``: ~1 s to close a forward error; at 0.1 m/s a 5 cm lateral error
      turns the robot at 0.1 rad/s plus the heading term.
    * ``weights`` - diagonal of ``W`` (one value per cluster pose variable, > 0); ``None``
      (default) = all ones.  ``W`` scales how far a cluster error displaces each robot's
      target point.
    * ``min_turn_speed_mps`` - floor of ``v_turn`` (m/s, >= 0), default 0.05 (see the module
      docstring).
    """

    k: tuple[float, ...]
    weights: tuple[float, ...] | None
    min_turn_speed_mps: float

    def __init__(self, **gains: Any) -> None:
        for name, value in gain_values(GAINS, gains).items():
            object.__setattr__(self, name, value)


class KinematicController:
    """Eq. 4.2 in cluster space: ``KinematicController(gains, cluster)``.

    Stateless: :meth:`initial_memory` is None.  :meth:`step` returns ``(command, None, info)``
    with ``command`` ``(n, 2)`` of ``[v_mps, w_radps]`` and ``info`` holding ``cluster``,
    ``error`` (``E_c``), ``x_e``, ``y_e``, ``theta_e``, ``v_d``, ``w_d``.
    """

    output = "twist"

    def __init__(
        self, gains: KinematicGains | None = None, cluster: ClusterDefinition | None = None
    ):
        from coordinator.cluster import TwoRobotCluster

        self.gains = KinematicGains() if gains is None else gains
        self.cluster = TwoRobotCluster() if cluster is None else cluster
        if not isinstance(self.gains, KinematicGains):
            raise TypeError("gains must be a KinematicGains, got %r" % (type(self.gains).__name__,))
        n, n_pose = self.cluster.n_robots, self.cluster.n_pose
        k = np.array(self.gains.k)
        if k.size == 3:
            k = np.tile(k, n)
        if k.size != 3 * n:
            raise ConfigError(
                "k has %d values; a cluster of %d robots needs 3 or %d" % (k.size, n, 3 * n)
            )
        self._k = k.reshape(n, 3)
        w = self.gains.weights
        if w is not None and len(w) != n_pose:
            raise ConfigError(
                "weights has %d values; the cluster has %d pose variables" % (len(w), n_pose)
            )
        self._weights = np.ones(n_pose) if w is None else np.array(w)
        # precomputed for the scalar fast path of the two- and three-robot clusters
        self._k_rows = [tuple(row) for row in self._k.tolist()]

    def __repr__(self) -> str:
        return "KinematicController(%r, %r)" % (self.gains, self.cluster)

    def initial_memory(self) -> None:
        return None

    def velocity_command(self, r: np.ndarray, reference: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """Eq. 4.2: ``(v_c (n, 2), info)`` for robots ``r`` and a reference sample.

        ``r`` the ``(3 n,)`` robot vector (m, rad); ``reference`` the tuple ``(c_d, c_dot_d,
        c_ddot_d)`` of :meth:`Reference.evaluate`.  ``v_c`` rows are ``[v_mps, w_radps]``;
        ``info`` as in the class docstring.  Raises ValueError for malformed inputs and
        SingularConfigurationError for a singular measured or reference formation.

        Computed on Python floats through the cluster's float-level methods (small clusters:
        numpy's per-call overhead would dominate).
        """
        cluster = self.cluster
        c_d, c_dot_d, c_ddot_d = reference_arrays(reference, cluster.n_pose)
        errs = robot_frame_error_values(cluster, r, c_d, self._weights)
        des = desired_robot_velocity_values(
            cluster, c_d.tolist(), c_dot_d.tolist(), c_ddot_d.tolist(), 1e-6
        )
        return self._law(errs, des)

    def _law(
        self, errs: tuple[list[float], ...], des: tuple[list[float], ...]
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Eq. 4.2 on the Python-float lists of the robot-frame errors and reference speeds."""
        c, error, _, x_e, y_e, theta_e = errs
        v_d, w_d, _ = des
        floor = self.gains.min_turn_speed_mps
        rows = []
        for (k1, k2, k3), xe, ye, th, vd, wd in zip(self._k_rows, x_e, y_e, theta_e, v_d, w_d):
            v_turn = vd if vd >= floor else floor  # np.maximum(v_d, floor) for finite values
            rows.append(
                [vd * math.cos(th) + k1 * xe, wd + k2 * v_turn * ye + k3 * v_turn * math.sin(th)]
            )
        info = {
            "cluster": np.array(c),
            "error": np.array(error),
            "x_e": np.array(x_e),
            "y_e": np.array(y_e),
            "theta_e": np.array(theta_e),
            "v_d": np.array(v_d),
            "w_d": np.array(w_d),
        }
        return np.array(rows), info

    def step(self, memory: Any, measurement: Any, reference: Any, dt_s: float):
        """One period: ``(command, memory, info)`` (see the class docstring)."""
        dt = float(dt_s)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError("dt_s must be finite and > 0, got %r" % (dt_s,))
        m = as_measurement(measurement, self.cluster.n_robots)
        command, info = self.velocity_command(m.r, reference)
        return command, memory, info
