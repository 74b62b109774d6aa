"""The coordinator's mode machine, as pure functions over the observed facts.

Modes (:class:`Mode`; the member values are the status message's ``mode`` texts):

* ``waiting`` -- until every configured robot is ok (present, reported a state, fresh);
* ``running`` -- every robot ok: the controller runs and the reference clock advances;
* ``degraded`` -- some robot not ok (its liveliness token gone, its newest state older
  than ``state_timeout_s``, or -- after applying our commands -- its command watchdog
  tripped); back to ``running`` on its own once all are ok again;
* ``stopped`` -- every robot was told to stop at shutdown; final.

:func:`transition` is the whole table (current mode, the robots that are not ok) -> (new
mode, why degraded); :func:`tick_action` what a tick in a mode does, by ``degraded_mode``.
A singular cluster configuration changes no mode: the tick moves the robots apart and
the status reports ``singular`` instead of the mode
(:attr:`~coordinator.runtime.CoordinatorRuntime.status_mode`).  No clock, no I/O: the facts
are taken by the caller (:class:`~coordinator.runtime.CoordinatorRuntime`).
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum
from typing import NamedTuple


class Mode(str, Enum):
    """A coordinator mode; a ``str`` equal to its wire text (``Mode.RUNNING == "running"``,
    ``str()`` and ``%s`` give the text too)."""

    WAITING = "waiting"
    RUNNING = "running"
    DEGRADED = "degraded"
    #: every robot of the formation is ok, but the formation runs without one or more of
    #: the cluster's robots (``degraded_mode = "reform"``: docs/formations.md)
    REFORMED = "reformed"
    STOPPED = "stopped"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


class Action(str, Enum):
    """What one tick does with the robots."""

    #: controller step against the advancing reference, one command per robot
    CONTROL = "control"
    #: controller step against the cluster pose held when a robot went missing, zero
    #: reference velocity, no turning; the robots that are not ok are told to stop
    HOLD = "hold"
    #: every robot is told to stop
    STOP = "stop"
    #: no command at all (waiting for the robots, or stopped for good)
    IDLE = "idle"


class NotOk(NamedTuple):
    """Why one robot is not ok at a tick (the facts, in the order they are judged)."""

    robot_id: str
    #: its liveliness token is alive
    present: bool
    #: it has reported a state
    reported: bool
    #: its newest state is older than ``state_timeout_s``
    stale: bool
    #: age of its newest state, s (inf before the first)
    age_s: float
    #: its state reports the command watchdog tripped after one of our commands
    watchdog: bool

    def reason(self) -> str:
        """One line: ``"<id>: no liveliness token"``, ``"<id>: no state yet"``,
        ``"<id>: no state for <age> s"`` or ``"<id>: its command watchdog tripped"``."""
        if not self.present:
            return "%s: no liveliness token" % self.robot_id
        if not self.reported:
            return "%s: no state yet" % self.robot_id
        if self.stale:
            return "%s: no state for %.2f s" % (self.robot_id, self.age_s)
        if self.watchdog:
            return "%s: its command watchdog tripped" % self.robot_id
        return "%s: not ok" % self.robot_id


class Transition(NamedTuple):
    """The result of :func:`transition`."""

    #: the mode after this tick's facts
    mode: Mode
    #: why the cluster became degraded (``"; "``-joined :meth:`NotOk.reason` of every
    #: robot that is not ok) when this transition enters ``degraded``, else ``""``
    reason: str


def transition(mode: Mode, not_ok: Sequence[NotOk]) -> Transition:
    """The mode after a tick in ``mode`` at which the robots ``not_ok`` (cluster order;
    empty: every robot ok) are not ok.

    ========  ============  ==========
    mode      all ok        some not ok
    ========  ============  ==========
    waiting   running       waiting
    running   running       degraded
    degraded  running       degraded
    stopped   stopped       stopped
    ========  ============  ==========
    """
    all_ok = not not_ok
    if mode is Mode.WAITING:
        new = Mode.RUNNING if all_ok else Mode.WAITING
    elif mode is Mode.RUNNING or mode is Mode.DEGRADED:
        new = Mode.RUNNING if all_ok else Mode.DEGRADED
    else:
        new = Mode.STOPPED
    if new is Mode.DEGRADED and mode is not Mode.DEGRADED:
        return Transition(new, "; ".join(robot.reason() for robot in not_ok))
    return Transition(new, "")


def tick_action(mode: Mode, degraded_mode: str) -> Action:
    """What a tick in ``mode`` does, ``degraded_mode`` being the coordinator config's
    ``"hold"``, ``"stop"`` or ``"reform"``: ``running`` and ``reformed`` ->
    :attr:`Action.CONTROL`; ``degraded`` -> :attr:`Action.HOLD` (``hold``, and ``reform``
    until the formation re-forms) or :attr:`Action.STOP` (``stop``); ``waiting`` and
    ``stopped`` -> :attr:`Action.IDLE`."""
    if mode is Mode.RUNNING or mode is Mode.REFORMED:
        return Action.CONTROL
    if mode is Mode.DEGRADED:
        return Action.STOP if degraded_mode == "stop" else Action.HOLD
    return Action.IDLE
