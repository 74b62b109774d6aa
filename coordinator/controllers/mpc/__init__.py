"""Model predictive control of the cluster under wheel-speed saturation (thesis ch. 6).

The controller lives in :mod:`coordinator.controllers.mpc.base` (moved there unchanged; its
two modes get their own modules next).
"""

from coordinator.controllers.mpc.base import (
    MPCController,
    MPCGains,
    MPCMemory,
    build,
    wheel_speeds_radps,
)

__all__ = ["MPCController", "MPCGains", "MPCMemory", "build", "wheel_speeds_radps"]
