"""External disturbances on a simulated robot, each over a time window.

A :class:`Disturbance` is active for ``start_s <= t < end_s`` (simulation time, s) and either

* pushes: ``force_n`` along the robot's heading (body frame, positive forward),
  ``force_world_n = (f_x, f_y)`` in the world frame (REP-103), and ``torque_nm`` about the
  vertical axis (counter-clockwise positive) - all acting on the axle midpoint, so the
  lateral part of a force is carried by the non-holonomic constraint; or
* holds (``kind = "hold"``): the robot is held still, wheels blocked, as in the thesis's BAFC
  experiment where robot 2 was held for 90 s.  Motors stall against it; the encoders move
  only through the gear play.

Several windows may overlap; forces add, and any active hold wins.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from protocol.errors import ConfigError

__all__ = ["Disturbance"]

_KINDS = ("force", "hold")


def _number(where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError("%s: %s must be a number, got %r" % (where, key, value))
    out = float(value)
    if not math.isfinite(out):
        raise ConfigError("%s: %s must be finite, got %r" % (where, key, value))
    return out


@dataclass(frozen=True)
class Disturbance:
    """One disturbance window on robot ``robot`` (see the module docstring)."""

    robot: str
    start_s: float
    end_s: float
    kind: str = "force"
    force_n: float = 0.0
    force_world_n: tuple[float, float] = (0.0, 0.0)
    torque_nm: float = 0.0

    def __post_init__(self) -> None:
        where = "disturbance on %r" % (self.robot,)
        if self.kind not in _KINDS:
            raise ConfigError(
                "%s: kind must be one of %s, got %r" % (where, ", ".join(_KINDS), self.kind)
            )
        start = _number(where, "start_s", self.start_s)
        end = _number(where, "end_s", self.end_s)
        if not 0.0 <= start < end:
            raise ConfigError("%s: need 0 <= start_s < end_s, got %r, %r" % (where, start, end))
        object.__setattr__(self, "start_s", start)
        object.__setattr__(self, "end_s", end)
        object.__setattr__(self, "force_n", _number(where, "force_n", self.force_n))
        object.__setattr__(self, "torque_nm", _number(where, "torque_nm", self.torque_nm))
        try:
            fx, fy = self.force_world_n
        except (TypeError, ValueError) as exc:
            raise ConfigError(
                "%s: force_world_n must be [f_x, f_y], got %r" % (where, self.force_world_n)
            ) from exc
        object.__setattr__(
            self,
            "force_world_n",
            (_number(where, "force_world_n", fx), _number(where, "force_world_n", fy)),
        )
        if self.kind == "hold" and (self.force_n or self.torque_nm or any(self.force_world_n)):
            raise ConfigError("%s: a 'hold' takes no force or torque" % where)

    @property
    def hold(self) -> bool:
        """True if this window holds the robot still."""
        return self.kind == "hold"

    @property
    def external(self) -> tuple[float, float, float, float]:
        """``(force_body_n, force_x_n, force_y_n, torque_nm)`` for ``plant_rhs``."""
        return (self.force_n, self.force_world_n[0], self.force_world_n[1], self.torque_nm)

    @classmethod
    def from_mapping(cls, spec: Mapping[str, Any], where: str = "disturbance") -> Disturbance:
        """Build from a ``[[disturbances]]`` table; unknown or missing keys raise ConfigError."""
        if not isinstance(spec, Mapping):
            raise ConfigError("%s must be a table, got %r" % (where, spec))
        known = ("robot", "start_s", "end_s", "kind", "force_n", "force_world_n", "torque_nm")
        for key in spec:
            if key not in known:
                raise ConfigError(
                    "unknown key %r in %s (known: %s)" % (key, where, ", ".join(known))
                )
        for key in ("robot", "start_s", "end_s"):
            if key not in spec:
                raise ConfigError("%s needs the key %r" % (where, key))
        return cls(**dict(spec))
