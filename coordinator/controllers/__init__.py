"""Cluster-space controllers.

Every controller follows one interface (:class:`Controller`): it is constructed from frozen
gains (and the cluster definition), then driven by::

    memory = controller.initial_memory()
    command, memory, info = controller.step(memory, measurement, reference, dt_s)

* ``memory`` - an immutable value carrying the controller's state between steps;
* ``measurement`` - the robot vector ``r`` (``x_i, y_i, q_i`` per robot; m, rad);
* ``reference`` - ``(c_d, c_dot_d, c_ddot_d)`` from :mod:`coordinator.reference`;
* ``dt_s`` - the control period, s;
* ``command`` - array ``(n_robots, 2)`` of ``[v_mps, w_radps]`` per robot (unsaturated);
* ``info`` - dict of diagnostics (errors, intermediate commands, ...) for logs and plots.

Controllers are pure: no clock, no I/O, no logging.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from coordinator.controllers.pd import ClusterPD, PDGains, PDMemory

__all__ = ["ClusterPD", "Controller", "PDGains", "PDMemory"]


@runtime_checkable
class Controller(Protocol):
    """The interface every cluster-space controller implements (see the package docstring)."""

    def initial_memory(self) -> Any:
        """Memory value for the first step."""
        ...

    def step(
        self, memory: Any, measurement: Any, reference: Any, dt_s: float
    ) -> tuple[np.ndarray, Any, dict[str, Any]]:
        """One control period: ``(command, memory, info)``."""
        ...
