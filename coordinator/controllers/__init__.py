"""Cluster-space controllers.

Every controller follows one interface (:class:`Controller`): it is constructed from frozen
gains (and the cluster definition), then driven by::

    memory = controller.initial_memory()
    command, memory, info = controller.step(memory, measurement, reference, dt_s)

* ``memory`` - an immutable value carrying the controller's state between steps;
* ``measurement`` - a :class:`~coordinator.controllers.base.Measurement`: the robot vector
  ``r`` (``x_i, y_i, q_i`` per robot; m, rad) and the measured twists ``[v_i, w_i]`` (or a
  bare ``r`` for controllers that need no twists);
* ``reference`` - ``(c_d, c_dot_d, c_ddot_d)`` from :mod:`coordinator.reference`;
* ``dt_s`` - the control period, s;
* ``command`` - array ``(n_robots, 2)`` per robot: ``[v_mps, w_radps]`` for controllers whose
  ``output`` is ``"twist"`` (unsaturated), wheel torques ``[tau_left_nm, tau_right_nm]`` for
  ``"torque"``;
* ``info`` - dict of diagnostics (errors, intermediate commands, ...) for logs and plots;
  always ``cluster`` (c) and ``error`` (E_c).

Controllers are pure: no clock, no I/O, no logging.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from coordinator.cluster import ClusterDefinition
from coordinator.controllers.base import Measurement
from coordinator.controllers.kinematic import KinematicController, KinematicGains
from coordinator.controllers.pd import ClusterPD, PDGains, PDMemory
from coordinator.controllers.pd import build as _build_pd
from protocol.config import STR, Field, Schema
from protocol.errors import ConfigError

__all__ = [
    "ACTUATIONS",
    "CONTROLLER_KINDS",
    "ClusterPD",
    "Controller",
    "KinematicController",
    "KinematicGains",
    "Measurement",
    "PDGains",
    "PDMemory",
    "WIRING",
    "gains_schema",
    "make_controller",
]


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


def _build_kinematic(gains: dict[str, Any], cluster: ClusterDefinition) -> Controller:
    return KinematicController(KinematicGains(**gains), cluster)


def _build_bafc(gains: dict[str, Any], cluster: ClusterDefinition) -> Controller:
    from coordinator.controllers import bafc

    return bafc.build(gains, cluster)


def _build_mpc(gains: dict[str, Any], cluster: ClusterDefinition) -> Controller:
    from coordinator.controllers import mpc

    return mpc.build(gains, cluster)


def _build_sliding(kind: str):
    def build(gains: dict[str, Any], cluster: ClusterDefinition) -> Controller:
        from coordinator.controllers import smc

        return {"smc": smc.build_smc, "asmc": smc.build_asmc, "fasmc": smc.build_fasmc}[kind](
            gains, cluster
        )

    return build


_BUILDERS = {
    "pd": _build_pd,
    "bafc": _build_bafc,
    "kinematic": _build_kinematic,
    "smc": _build_sliding("smc"),
    "asmc": _build_sliding("asmc"),
    "fasmc": _build_sliding("fasmc"),
    "mpc": _build_mpc,
}

#: Controller kinds :func:`make_controller` builds.
CONTROLLER_KINDS = tuple(_BUILDERS)
#: How commands reach the robots: as velocities (over the wire, to the agents' wheel PIDs;
#: torque controllers through their integrator filter) or as wheel torques applied to the
#: plants directly (lockstep simulator only, as the thesis's simulations).
ACTUATIONS = ("velocity", "torque")
#: The keys of a ``[controller]`` table that are not gains: the kind and the actuation here,
#: plus a torque controller's integrator filter keys (``smc.INTEGRATOR``); every other key is
#: a gain of the kind, declared by :func:`gains_schema` ``(kind)``.
WIRING = Schema(
    "controller",
    [
        Field("kind", STR, "pd", "the cluster controller", choices=CONTROLLER_KINDS),
        Field(
            "actuation",
            STR,
            "velocity",
            "commands as velocities (to the agents) or wheel torques (lockstep simulator only)",
            choices=ACTUATIONS,
        ),
    ],
)
_WIRING_KEYS = ("kind", "actuation", "integrator_gain", "wheel_speed_limit_radps")
#: the module declaring each kind's gains (its ``GAINS``)
_GAINS_MODULES = {
    "pd": "pd",
    "bafc": "bafc",
    "kinematic": "kinematic",
    "smc": "smc",
    "asmc": "smc",
    "fasmc": "smc",
    "mpc": "mpc",
}


def gains_schema(kind: str) -> Schema:
    """The declaration of controller ``kind``'s gains: ``GAINS`` of its module.

    ``kind`` one of :data:`CONTROLLER_KINDS` (ConfigError otherwise).  The SMC family (smc,
    asmc, fasmc) shares one declaration.  Per-variable defaults are the two-robot cluster's;
    the builders size them to the cluster.
    """
    kind = WIRING.fields["kind"].coerce(kind, "kind", strict=True)
    return importlib.import_module("coordinator.controllers." + _GAINS_MODULES[kind]).GAINS


def make_controller(spec: Mapping[str, Any], cluster: ClusterDefinition) -> Controller:
    """Build a controller from a scenario-style mapping, e.g. ``{"kind": "pd", "kp": [...]}``.

    ``spec["kind"]`` is one of :data:`CONTROLLER_KINDS` (default ``"pd"``); ``actuation`` one of
    :data:`ACTUATIONS` (default ``"velocity"``: a torque controller comes wrapped in its
    integrator filter, whose gain is ``integrator_gain``, default 1, and whose velocity
    command is scaled so no wheel exceeds ``wheel_speed_limit_radps``, default 15 rad/s as
    the agents' limit: without it a loop made to oscillate by delay winds the command up to
    hundreds of m/s, docs/resilience.md); every other key is
    a gain of that controller, declared by :func:`gains_schema` ``(kind)`` (the keywords of
    its gains class: :class:`PDGains`, :class:`KinematicGains`, ...).  Gains not given take
    the controller's defaults, sized to the cluster (one value per pose variable).  Raises
    ConfigError naming the key for an unknown kind or gain or a bad value.
    """
    if not isinstance(spec, Mapping):
        raise ConfigError("controller spec must be a mapping with a 'kind', got %r" % (spec,))
    kind = WIRING.fields["kind"].coerce(spec.get("kind", "pd"), "kind", strict=True)
    gains = {key: value for key, value in spec.items() if key not in _WIRING_KEYS}
    actuation = WIRING.fields["actuation"].coerce(
        spec.get("actuation", "velocity"), "actuation", strict=True
    )
    try:
        controller = _BUILDERS[kind](gains, cluster)
    except ValueError as exc:  # ConfigError is a ValueError; a size mismatch is too
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError("controller %r: %s" % (kind, exc)) from exc
    output = getattr(controller, "output", "twist")
    if output == "twist":
        if actuation == "torque":
            raise ConfigError(
                "controller %r commands velocities; actuation = 'torque' needs a torque "
                "controller (smc, asmc, fasmc)" % kind
            )
        for key in ("integrator_gain", "wheel_speed_limit_radps"):
            if key in spec:
                raise ConfigError("%s applies to torque controllers only" % key)
        return controller
    if actuation == "velocity":
        from coordinator.controllers.smc import INTEGRATOR, IntegratorFilter

        defaults = INTEGRATOR.defaults()
        return IntegratorFilter(
            controller,
            gain=spec.get("integrator_gain", defaults.integrator_gain),
            wheel_speed_limit_radps=spec.get(
                "wheel_speed_limit_radps", defaults.wheel_speed_limit_radps
            ),
            # a limit the user set holds for every robot; else each robot's own top speed
            limit_from_robots="wheel_speed_limit_radps" not in spec,
        )
    for key in ("integrator_gain", "wheel_speed_limit_radps"):
        if key in spec:
            raise ConfigError("%s applies to actuation = 'velocity' only" % key)
    return controller
