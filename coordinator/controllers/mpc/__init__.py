"""Model predictive control of the cluster under wheel-speed saturation (thesis ch. 6).

Two controllers, one scenario table (``kind = "mpc"``; its ``mode`` key picks the controller):

* ``mode = "gains"`` - :class:`GainTuningMPC` (:mod:`.gains`): the thesis's MPC (eq. 6.6), a
  QP over the kinematic controller's gains, one step ahead in the thesis's experiment;
* ``mode = "horizon"`` (default) - :class:`HorizonMPC` (:mod:`.horizon`): an N-step MPC over
  the robot twists, one linearised QP per period (beyond the thesis).

What they share (:mod:`.base`): the settings :class:`MPCGains`, the memory :class:`MPCMemory`,
the wheel-speed constraint set and the scaling onto it, the OSQP settings and solve, the
kinematic fallback.  :func:`make_mpc` builds the controller of ``gains.mode``; :func:`build` is
the registry's builder (:func:`coordinator.controllers.make_controller`).
"""

from __future__ import annotations

from typing import Any

from coordinator.cluster import ClusterDefinition
from coordinator.controllers.mpc.base import (
    GAINS,
    MODES,
    MPCController,
    MPCGains,
    MPCMemory,
    wheel_speeds_radps,
)
from coordinator.controllers.mpc.gains import GainTuningMPC
from coordinator.controllers.mpc.horizon import HorizonMPC

__all__ = [
    "GAINS",
    "MODES",
    "GainTuningMPC",
    "HorizonMPC",
    "MPCController",
    "MPCGains",
    "MPCMemory",
    "build",
    "make_mpc",
    "wheel_speeds_radps",
]

#: the controller class of each ``mode``
CONTROLLERS: dict[str, type[MPCController]] = {"gains": GainTuningMPC, "horizon": HorizonMPC}


def make_mpc(
    gains: MPCGains | None = None, cluster: ClusterDefinition | None = None
) -> MPCController:
    """The MPC of ``gains.mode`` (:class:`GainTuningMPC` or :class:`HorizonMPC`).

    ``gains`` an :class:`MPCGains` (default ``MPCGains()``: mode ``"horizon"``), ``cluster`` a
    cluster definition (default ``TwoRobotCluster()``).  Raises ConfigError for gains that do
    not fit the cluster.
    """
    gains = MPCGains() if gains is None else gains
    if not isinstance(gains, MPCGains):
        raise TypeError("gains must be an MPCGains, got %r" % (type(gains).__name__,))
    return CONTROLLERS[gains.mode](gains, cluster)


def build(gains: dict[str, Any], cluster: ClusterDefinition) -> MPCController:
    """Registry builder: ``make_mpc(MPCGains(**gains), cluster)`` (ConfigError on bad keys)."""
    return make_mpc(MPCGains(**gains), cluster)
