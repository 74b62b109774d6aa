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

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

from protocol.config import FLOATS, STR, Schema
from protocol.params import declared, param, parse, validate

__all__ = ["Disturbance"]

_KINDS = ("force", "hold")


def _window_rules(d: Any) -> str | None:
    """The rules across fields: a non-empty window, and a hold pushes nothing."""
    if not d.start_s < d.end_s:
        return "disturbance on %r: need 0 <= start_s < end_s, got %r, %r" % (
            d.robot,
            d.start_s,
            d.end_s,
        )
    if d.kind == "hold" and (d.force_n or d.torque_nm or any(d.force_world_n)):
        return "disturbance on %r: a 'hold' takes no force or torque" % (d.robot,)
    return None


@declared(where="disturbance", check=_window_rules)
@dataclass(frozen=True)
class Disturbance:
    """One disturbance window on robot ``robot`` (see the module docstring).

    Each field is declared once (``Disturbance.SCHEMA``: validation and the
    ``[[disturbances]]`` table of docs/scenarios.md).
    """

    if TYPE_CHECKING:  # set by @declared (no annotation at run time: not a dataclass field)
        SCHEMA: ClassVar[Schema]

    robot: str = param(doc="id of the robot pushed or held", kind=STR)
    start_s: float = param(
        doc="start of the window (active for start_s <= t < end_s)", unit="s", minimum=0.0
    )
    end_s: float = param(doc="end of the window (> start_s)", unit="s")
    kind: str = param(
        "force",
        "force: push with the forces below; hold: the robot is held still, wheels blocked "
        "(the thesis's BAFC experiment)",
        kind=STR,
        choices=_KINDS,
    )
    force_n: float = param(0.0, "force along the robot's heading (positive forward)", unit="N")
    force_world_n: tuple[float, float] = param(
        (0.0, 0.0), "force f_x, f_y in the world frame", kind=FLOATS, unit="N", length=2
    )
    torque_nm: float = param(0.0, "yaw torque (counter-clockwise positive)", unit="N m")

    def __post_init__(self) -> None:
        validate(self)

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
        """Build from a ``[[disturbances]]`` table; errors name the key and ``where``."""
        return parse(cls, spec, where)
