"""Formation operations: shape changes over time, and re-forming for another set of robots.

Pure core (no clock, no I/O, no logging): time is an argument everywhere, in seconds of the
*reference* clock the coordinator tracks.

Shape changes.  A :class:`ScheduledChange` (one ``[[schedule]]`` entry of a scenario, or one
live ``cluster formation set`` request) moves some shape variables (``d_c``; ``beta_c, q_c,
p_c``; ``u2, w2, ...``) and/or the cluster heading ``Q_c`` to new values over ``over_s``
seconds.  :class:`FormationReference` is the reference a coordinator tracks: the path's pose
(``x_c, y_c, Q_c`` of a base :class:`~coordinator.reference.Reference`), a permanent heading
offset, the formation's shape, plus the sum of its :class:`Transition` offsets, each a
quintic time-scaling ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (:func:`quintic`) with zero
rate and zero acceleration at both ends.  The reference's rates and accelerations (every
controller's feed-forward) include the transitions'.

Re-forming.  When robots are lost or taken in, :func:`plan_reform` re-spaces the configured
formation over the robots there are (:func:`respace`), assigns the slots to the robots by a
minimum sum of squared distances (:func:`assign_slots`), and rebases the reference
(:meth:`FormationReference.rebased`): it starts at the robots' measured cluster values and
moves to the new formation along one quintic.  :func:`check_change` refuses a change that
cannot be made (unknown name, singular or too tight a formation); :func:`resize_gains` sizes
a ``[controller]`` spec's per-variable gains to the new cluster.

Errors: :class:`FormationError` (a ValueError) with a one-line reason for a change that
cannot be made; :class:`~protocol.errors.ConfigError` naming the key for a bad
``[[schedule]]`` table (:func:`parse_schedule`).
"""

from __future__ import annotations

import functools
import math
import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from coordinator.cluster import (
    DEFAULT_MIN_SPACING_M,
    ClusterDefinition,
    SingularConfigurationError,
    make_cluster_for,
)
from protocol.config import FLOAT, FLOATS, TABLE, Field, Schema
from protocol.errors import ClusterspaceError, ConfigError
from protocol.mathutil import wrap_to_pi

if TYPE_CHECKING:
    from coordinator.reference import Reference, ReferenceSample

__all__ = [
    "FormationError",
    "FormationReference",
    "LENGTH_NAMES",
    "ReformPlan",
    "SCHEDULE_SCHEMA",
    "ScheduledChange",
    "SlotPlan",
    "Transition",
    "assign_slots",
    "body_points",
    "check_change",
    "parse_schedule",
    "plan_reform",
    "quintic",
    "resize_gains",
    "respace",
    "settable_names",
]

#: shape variables that are lengths (must stay > 0): the two- and three-robot clusters'
LENGTH_NAMES = ("d_c", "q_c", "p_c")
#: the quintic's peak rate over its mean rate (ds/dtau at tau = 1/2)
QUINTIC_PEAK = 1.875
#: fraction of a robot's top speed a re-forming transition may ask for at its peak (the
#: rest is headroom for the feedback)
REFORM_SPEED_FRACTION = 0.8
#: shortest automatic re-forming transition, s
MIN_REFORM_S = 1.0
#: :func:`respace`: the outline is a closed polygon when its closing edge is at most this
#: many times its longest other edge
CLOSE_RATIO = 1.5


class FormationError(ClusterspaceError, ValueError):
    """A formation change cannot be made; the message is the one-line reason."""


# -- the quintic --------------------------------------------------------------------------
def quintic(tau: float) -> tuple[float, float, float]:
    """``(s, ds/dtau, d2s/dtau2)`` of ``s = 10 tau^3 - 15 tau^4 + 6 tau^5``.

    ``tau`` (dimensionless) is clamped to [0, 1]: ``(0, 0, 0)`` before, ``(1, 0, 0)`` after.
    ``s`` rises from 0 to 1 with zero first and second derivatives at both ends; its peak
    rate is ``1.875`` at ``tau = 1/2``.
    """
    t = float(tau)
    if not t > 0.0:  # also NaN: the caller validates times
        return 0.0, 0.0, 0.0
    if t >= 1.0:
        return 1.0, 0.0, 0.0
    u = 1.0 - t
    return (
        t * t * t * (10.0 + t * (6.0 * t - 15.0)),
        30.0 * t * t * u * u,
        60.0 * t * u * (1.0 - 2.0 * t),
    )


def _finite(value: Any, name: str) -> float:
    """``value`` as a finite float, or FormationError naming ``name``."""
    if isinstance(value, bool):
        raise FormationError("%s must be a number, got %r" % (name, value))
    try:
        out = float(value)
    except (TypeError, ValueError, OverflowError):
        raise FormationError("%s must be a number, got %r" % (name, value)) from None
    if not math.isfinite(out):
        raise FormationError("%s must be finite, got %r" % (name, value))
    return out


def _vector(value: Any, size: int, name: str) -> np.ndarray:
    """``value`` as a read-only finite float64 vector of length ``size`` (FormationError)."""
    try:
        arr = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise FormationError("%s must be %d numbers, got %r" % (name, size, value)) from None
    if arr.shape != (size,):
        raise FormationError("%s must have %d values, got %d" % (name, size, arr.size))
    if not np.isfinite(arr).all():
        raise FormationError("%s must be finite, got %r" % (name, arr.tolist()))
    arr.setflags(write=False)
    return arr


def _wrap(angle_rad: float) -> float:
    """``angle_rad`` wrapped to (-pi, pi]; a value already inside is kept bit-exact."""
    if -math.pi < angle_rad <= math.pi:
        return float(angle_rad)
    return float(wrap_to_pi(angle_rad))


@dataclass(frozen=True, eq=False)
class Transition:
    """One smooth move of the reference's pose/shape offset.

    * ``start_s`` - reference time the move starts, s;
    * ``duration_s`` - how long it takes, s (> 0);
    * ``start`` - ``(n_pose,)`` offset before and at ``start_s`` (m, rad per variable);
    * ``end`` - ``(n_pose,)`` offset at and after :attr:`end_s`.

    Between the two the offset follows ``start + s(tau) (end - start)``,
    ``tau = (t - start_s) / duration_s`` (:func:`quintic`).  ``start`` and ``end`` are
    stored as read-only float64 arrays.
    """

    start_s: float
    duration_s: float
    start: np.ndarray
    end: np.ndarray
    _delta: np.ndarray = field(init=False, repr=False)
    _moves_at_start: bool = field(init=False, repr=False)

    def __post_init__(self) -> None:
        start_s = _finite(self.start_s, "start_s")
        duration_s = _finite(self.duration_s, "duration_s")
        if not duration_s > 0.0:
            raise FormationError("duration_s must be > 0, got %r" % (self.duration_s,))
        start = np.array(self.start, dtype=np.float64).reshape(-1)
        start = _vector(start, start.size, "start")
        end = _vector(self.end, start.size, "end")
        self._fill(start_s, duration_s, start, end)

    def _fill(self, start_s: float, duration_s: float, start: np.ndarray, end: np.ndarray) -> None:
        """Set the (frozen) fields from checked values; the vectors become read-only."""
        delta = end - start
        for arr in (start, end, delta):
            arr.setflags(write=False)
        for name, value in (
            ("start_s", start_s),
            ("duration_s", duration_s),
            ("start", start),
            ("end", end),
            ("_delta", delta),
            ("_moves_at_start", bool(start.any())),
        ):
            object.__setattr__(self, name, value)

    @classmethod
    def _trusted(
        cls, start_s: float, duration_s: float, start: np.ndarray, end: np.ndarray
    ) -> Transition:
        """A transition from values the caller has validated (finite floats, ``duration_s
        > 0``, float64 vectors of one length it no longer writes to): the planner's path."""
        obj = object.__new__(cls)
        obj._fill(start_s, duration_s, start, end)
        return obj

    @property
    def end_s(self) -> float:
        """Reference time the move ends, s (``start_s + duration_s``)."""
        return self.start_s + self.duration_s

    def offset(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(value, rate, acceleration)`` of the offset at reference time ``t_s`` (s).

        Each a new ``(n_pose,)`` float64 array: the offset (m, rad), its rate (per s) and
        acceleration (per s^2); ``start`` with zero rates before the move, ``end`` after.
        """
        d = self.duration_s
        s, ds, dds = quintic((float(t_s) - self.start_s) / d)
        if s == 0.0:
            value = self.start.copy()
        elif s == 1.0:
            value = self.end.copy()
        else:
            value = self.start + s * self._delta
        return value, (ds / d) * self._delta, (dds / (d * d)) * self._delta


# -- changes and the [[schedule]] tables --------------------------------------------------
@dataclass(frozen=True)
class ScheduledChange:
    """One formation change: a ``[[schedule]]`` entry, or one live request.

    * ``at_s`` - reference time it starts, s (live: the current reference time);
    * ``over_s`` - its duration, s (>= 0 here; a change with ``over_s = 0`` would be a step
      and is refused by :meth:`FormationReference.changed` and :func:`check_change`: give at
      least one control period);
    * ``targets`` - variable name -> final value (shape variables and ``Q_c`` only; m or
      rad), stored as a read-only mapping of floats.
    """

    at_s: float
    over_s: float
    targets: Mapping[str, float]

    def __post_init__(self) -> None:
        at_s = _finite(self.at_s, "at_s")
        over_s = _finite(self.over_s, "over_s")
        if over_s < 0.0:
            raise FormationError("over_s must be >= 0, got %r" % (self.over_s,))
        if not isinstance(self.targets, Mapping):
            raise FormationError(
                "targets must be a mapping name -> value, got %r" % (self.targets,)
            )
        targets = {}
        for name, value in self.targets.items():
            if not isinstance(name, str):
                raise FormationError("target names must be strings, got %r" % (name,))
            targets[name] = _finite(value, name)
        object.__setattr__(self, "at_s", at_s)
        object.__setattr__(self, "over_s", over_s)
        object.__setattr__(self, "targets", types.MappingProxyType(targets))


def _name_list(names: Sequence[str]) -> str:
    """``names`` joined for a message, shortened in the middle when there are many."""
    names = list(names)
    if len(names) > 8:
        names = names[:4] + ["..."] + names[-2:]
    return ", ".join(names) if names else "none"


def _problem_of_name(name: str, names: Sequence[str], n_pose: int) -> str | None:
    """Why ``name`` is not a settable variable of a cluster with ``names`` (None if it is)."""
    shape_names = tuple(names[3:n_pose])
    if name in shape_names or name == "Q_c":
        return None
    if name in ("x_c", "y_c"):
        return "%s is the path's: a formation change sets shape variables and Q_c" % name
    if name in names[n_pose:] or (name[:1] == "q" and name[1:].isdigit()):
        return "%s is a robot's own heading: a formation change sets shape variables and Q_c" % name
    return "unknown variable (shape variables: %s; heading: Q_c)" % _name_list(shape_names)


def settable_names(cluster: ClusterDefinition) -> tuple[str, ...]:
    """The names a formation change may set: the cluster's shape variables, then ``Q_c``."""
    return tuple(cluster.names[3 : cluster.n_pose]) + ("Q_c",)


def _check_targets(
    targets: Mapping[str, float],
    names: Sequence[str],
    n_pose: int,
    error: type,
    labels: Mapping[str, str] | None = None,
) -> None:
    """Raise ``error("LABEL: reason")`` for the first target that cannot be set: an unknown
    or non-settable name, or a length (d_c, q_c, p_c) that is not > 0.  ``LABEL`` is
    ``labels[name]``, or the name itself."""
    for name, value in targets.items():
        problem = _problem_of_name(name, names, n_pose)
        if problem is None and name in LENGTH_NAMES and not value > 0.0:
            problem = "must be > 0 (a length), got %r" % (value,)
        if problem is not None:
            label = name if labels is None else labels[name]
            raise error("%s: %s" % (label, problem))


#: One ``[[schedule]]`` table of a scenario (declared once: validation and docs).
SCHEDULE_SCHEMA = Schema(
    "ScheduleEntry",
    [
        Field("at_s", FLOAT, None, "reference time the change starts", unit="s", minimum=0.0),
        Field("over_s", FLOAT, None, "how long the change takes", unit="s", greater_than=0.0),
        Field(
            "shape",
            FLOATS,
            None,
            "the new shape: every shape variable of the cluster, in cluster order (or give set)",
            unit="m or rad",
            min_length=1,
            nullable=True,
        ),
        Field(
            "set",
            TABLE,
            None,
            "some variables only: name = value (shape variables and Q_c; or give shape)",
            unit="m or rad",
            nullable=True,
        ),
    ],
    where="[[schedule]]",
)
_SET_VALUE = Field("value", FLOAT, None, "a shape variable's or Q_c's new value")


def parse_schedule(
    tables: Sequence[Mapping[str, Any]],
    names: Sequence[str],
    n_pose: int,
    where: str = "[[schedule]]",
) -> tuple[ScheduledChange, ...]:
    """The :class:`ScheduledChange` of each ``[[schedule]]`` table, sorted by ``at_s``.

    ``tables`` the tables as read (TOML-typed values); ``names`` the cluster's variable names
    (``cluster.names``, or at least its first ``n_pose``); ``n_pose`` the number of pose and
    shape variables; ``where`` how messages name the array.  Each table takes ``at_s`` (s,
    >= 0), ``over_s`` (s, > 0) and exactly one of ``shape`` (a list of every shape variable,
    in cluster order) or ``set`` (a table name -> value, shape variables and ``Q_c``).
    Raises ConfigError naming the key, e.g. ``[[schedule]][1].set.d_x: unknown variable
    (shape variables: d_c; heading: Q_c)``.  Entries with equal ``at_s`` keep their order.
    """
    if isinstance(tables, Mapping) or not isinstance(tables, Sequence):
        raise ConfigError("%s must be an array of tables, got %r" % (where, tables))
    names = tuple(names)
    shape_names = names[3:n_pose]
    out = []
    for k, table in enumerate(tables):
        label = "%s[%d]" % (where, k)
        entry = SCHEDULE_SCHEMA.parse(table, where=label)
        if (entry.shape is None) == (entry.set is None):
            if entry.shape is None:
                raise ConfigError(
                    "%s: give shape (every shape variable) or set (some of them)" % label
                )
            raise ConfigError("%s: give shape or set, not both" % label)
        if entry.shape is not None:
            if len(entry.shape) != len(shape_names):
                raise ConfigError(
                    "%s.shape must have %d value%s (%s), got %d"
                    % (
                        label,
                        len(shape_names),
                        "" if len(shape_names) == 1 else "s",
                        _name_list(shape_names),
                        len(entry.shape),
                    )
                )
            targets = dict(zip(shape_names, entry.shape))
            labels = {name: "%s.shape" % label for name in targets}
            _check_targets(targets, names, n_pose, ConfigError, labels)
        else:
            if not entry.set:
                raise ConfigError("%s.set: name at least one variable" % label)
            targets = {}
            for name, value in entry.set.items():
                key = "%s.set.%s" % (label, name)
                problem = _problem_of_name(str(name), names, n_pose)
                if problem is not None:
                    raise ConfigError("%s: %s" % (key, problem))
                targets[name] = _SET_VALUE.coerce(value, key, strict=True)
            labels = {name: "%s.set.%s" % (label, name) for name in targets}
            _check_targets(targets, names, n_pose, ConfigError, labels)
        out.append(ScheduledChange(entry.at_s, entry.over_s, targets))
    return tuple(sorted(out, key=lambda change: change.at_s))


# -- the reference ------------------------------------------------------------------------
@functools.lru_cache(maxsize=64)
def _angle_indices(cluster: ClusterDefinition) -> tuple[int, ...]:
    """Indices of the angle entries among the cluster's ``n_pose`` values (cached)."""
    return tuple(np.flatnonzero(cluster.angle_mask[: cluster.n_pose]).tolist())


class FormationReference:
    """The reference a coordinator tracks: the path's pose plus the formation.

    ``evaluate(t_s)`` gives ``(c, c_dot, c_ddot)`` (each ``(n_pose,)``, laid out like
    ``cluster.names[:n_pose]``): the pose ``x_c, y_c, Q_c`` of ``base`` (any
    :class:`~coordinator.reference.Reference`) with ``heading_offset_rad`` added to ``Q_c``,
    the shape ``shape`` (constant; ``None``: the base's own shape entries, which needs
    ``base.n_pose == cluster.n_pose``), plus the sum of the ``transitions``' offsets, rates
    and accelerations.  Angle entries (``cluster.angle_mask``) are wrapped to (-pi, pi].

    An unchanged formation (``shape`` None, offset 0, no transition) returns the base's
    sample itself: bit-identical to tracking ``base`` directly.

    Immutable: :meth:`changed`, :meth:`rebased` and :meth:`folded` return new objects.
    :meth:`changed` keeps every transition (a whole ``[[schedule]]`` may be applied up
    front and evaluated from ``t = 0``); an ended transition adds its constant end offset,
    until :meth:`folded` moves it into ``shape`` and ``heading_offset_rad``.

    Attributes: ``base``, ``cluster``, ``shape`` (tuple of floats, or None),
    ``heading_offset_rad`` (wrapped to (-pi, pi]), ``transitions`` (tuple of
    :class:`Transition`).
    """

    __slots__ = (
        "base",
        "cluster",
        "shape",
        "heading_offset_rad",
        "transitions",
        "_plain",
        "_shape",
        "_angles",
    )
    base: Reference
    cluster: ClusterDefinition
    shape: tuple[float, ...] | None
    heading_offset_rad: float
    transitions: tuple[Transition, ...]
    _plain: bool
    _shape: np.ndarray | None
    _angles: tuple[int, ...]

    def __init__(
        self,
        base: Reference,
        cluster: ClusterDefinition,
        shape: Sequence[float] | None = None,
        heading_offset_rad: float = 0.0,
        transitions: Sequence[Transition] = (),
    ) -> None:
        n_pose = cluster.n_pose
        if shape is None:
            if base.n_pose != n_pose:
                raise FormationError(
                    "the reference gives %d pose and shape values, the %d-robot cluster has "
                    "%d: give the shape" % (base.n_pose, cluster.n_robots, n_pose)
                )
            shape_arr = None
        else:
            shape_arr = _vector(shape, n_pose - 3, "shape")
            shape = tuple(shape_arr.tolist())
        offset = _wrap(_finite(heading_offset_rad, "heading_offset_rad"))
        transitions = tuple(transitions)
        for tr in transitions:
            if not isinstance(tr, Transition):
                raise FormationError("transitions must be Transition objects, got %r" % (tr,))
            if tr.start.size != n_pose:
                raise FormationError(
                    "a transition has %d values, the cluster %d" % (tr.start.size, n_pose)
                )
        set_ = object.__setattr__
        set_(self, "base", base)
        set_(self, "cluster", cluster)
        set_(self, "shape", shape)
        set_(self, "heading_offset_rad", offset)
        set_(self, "transitions", transitions)
        set_(self, "_plain", shape is None and offset == 0.0 and not transitions)
        set_(self, "_shape", shape_arr)
        set_(self, "_angles", _angle_indices(cluster))

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("FormationReference is immutable: use changed() or rebased()")

    def __repr__(self) -> str:
        return "FormationReference(%r, %r, shape=%r, heading_offset_rad=%r, %d transitions)" % (
            self.base,
            self.cluster,
            self.shape,
            self.heading_offset_rad,
            len(self.transitions),
        )

    @property
    def n_pose(self) -> int:
        """Number of pose and shape values (``cluster.n_pose``)."""
        return self.cluster.n_pose

    @property
    def names(self) -> tuple[str, ...]:
        """Their names (``cluster.names[:n_pose]``)."""
        return tuple(self.cluster.names[: self.cluster.n_pose])

    # -- evaluation -------------------------------------------------------------------------
    def _static(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Base pose at ``t_s`` with the heading offset, the shape, no transitions: fresh
        float64 arrays ``(c, c_dot, c_ddot)`` of length ``n_pose``."""
        c, c_dot, c_ddot = self.base.evaluate(t_s)
        if self._shape is None:
            c = np.array(c, dtype=np.float64)
            c_dot = np.array(c_dot, dtype=np.float64)
            c_ddot = np.array(c_ddot, dtype=np.float64)
        else:
            zeros = np.zeros(self.n_pose - 3)
            c = np.concatenate((np.asarray(c[:3], dtype=np.float64), self._shape))
            c_dot = np.concatenate((np.asarray(c_dot[:3], dtype=np.float64), zeros))
            c_ddot = np.concatenate((np.asarray(c_ddot[:3], dtype=np.float64), zeros))
        if self.heading_offset_rad != 0.0:
            c[2] += self.heading_offset_rad
        return c, c_dot, c_ddot

    def _wrapped(self, c: np.ndarray) -> np.ndarray:
        for k in self._angles:
            value = c[k]
            if not -math.pi < value <= math.pi:
                c[k] = wrap_to_pi(value)
        return c

    def evaluate(self, t_s: float) -> ReferenceSample:
        """``(c, c_dot, c_ddot)`` at reference time ``t_s`` (s); see the class docstring."""
        if self._plain:
            return self.base.evaluate(t_s)
        c, c_dot, c_ddot = self._static(t_s)
        t = float(t_s)
        for tr in self.transitions:
            if t <= tr.start_s:
                if tr._moves_at_start:
                    c += tr.start
            elif t >= tr.end_s:
                c += tr.end
            else:
                value, rate, accel = tr.offset(t)
                c += value
                c_dot += rate
                c_ddot += accel
        return self._wrapped(c), c_dot, c_ddot

    def settled_s(self) -> float:
        """Reference time the last transition ends, s (``-inf`` without transitions)."""
        return max((tr.end_s for tr in self.transitions), default=-math.inf)

    def final(self, t_s: float | None = None) -> np.ndarray:
        """``(n_pose,)`` values once every transition has ended (m, rad).

        The shape part and the heading offset are those reached at :meth:`settled_s`; the
        pose part is the base's at :meth:`settled_s`, or at ``t_s`` (s) when that is later
        (``final(now)``: the targets a status reports).  Without transitions and without
        ``t_s`` the pose part is the base's at ``t = 0``.
        """
        t = self.settled_s()
        if t_s is not None:
            t = max(t, float(t_s))
        if not math.isfinite(t):
            t = 0.0
        return self._final_at(t)

    def _final_at(self, t_s: float) -> np.ndarray:
        """Base pose at ``t_s`` plus every transition at its end value (wrapped)."""
        c = self._static(t_s)[0]
        for tr in self.transitions:
            c += tr.end
        return self._wrapped(c)

    # -- changes --------------------------------------------------------------------------
    def _folded(self, t_s: float) -> tuple[tuple[float, ...] | None, float, tuple[Transition, ...]]:
        """``(shape, heading_offset_rad, transitions)`` with every transition that ended by
        ``t_s`` and moves only the heading and the shape folded into the first two."""
        ended = [
            tr
            for tr in self.transitions
            if tr.end_s <= t_s and tr.end[0] == 0.0 and tr.end[1] == 0.0
        ]
        if not ended:
            return self.shape, self.heading_offset_rad, self.transitions
        if self._shape is None:
            shape = np.array(self.base.evaluate(t_s)[0][3 : self.n_pose], dtype=np.float64)
        else:
            shape = self._shape.copy()
        offset = self.heading_offset_rad
        for tr in ended:
            shape += tr.end[3:]
            offset += tr.end[2]
        for k in self._angles:
            if k >= 3:
                shape[k - 3] = _wrap(shape[k - 3])
        kept = tuple(tr for tr in self.transitions if not any(tr is e for e in ended))
        return tuple(shape.tolist()), _wrap(offset), kept

    def folded(self, t_s: float) -> FormationReference:
        """The same formation for reference times ``>= t_s`` (s), with every transition
        that has ended by ``t_s`` (and moves only the heading and the shape) folded into
        ``shape`` and ``heading_offset_rad``: evaluating it costs no more than the
        transitions still to come.  Before ``t_s`` it is not this formation (the ended
        transitions count from the start): call it with the current reference time, e.g.
        before applying a live change (``reference.folded(now).changed(change)``); this
        object itself when nothing has ended."""
        shape, offset, kept = self._folded(float(t_s))
        if kept is self.transitions:
            return self
        return FormationReference(self.base, self.cluster, shape, offset, kept)

    def changed(self, change: ScheduledChange) -> FormationReference:
        """This formation with ``change`` applied: one more :class:`Transition` from
        ``change.at_s`` over ``change.over_s`` seconds.

        Each target's delta is taken from the value the variable reaches once every
        transition has ended (:meth:`final`); angles take the shortest wrapped delta.
        ``Q_c``'s target is absolute: its delta is relative to the reference heading at the
        change's end (``at_s + over_s``) with every other transition ended, so ``Q_c``
        reaches the target there.  Raises FormationError for a name that cannot be set, a
        length (d_c, q_c, p_c) that is not > 0, or ``over_s <= 0``.
        """
        cluster = self.cluster
        _check_targets(change.targets, cluster.names, self.n_pose, FormationError)
        if not change.over_s > 0.0:
            raise FormationError(
                "over_s = %r is a step: give at least one control period" % (change.over_s,)
            )
        at_s = change.at_s
        final = self._final_at(at_s + change.over_s)
        names = self.names
        mask = cluster.angle_mask
        delta = np.zeros(self.n_pose)
        for name, value in change.targets.items():
            k = names.index(name)
            delta[k] = wrap_to_pi(value - final[k]) if mask[k] else value - final[k]
        tr = Transition(at_s, change.over_s, np.zeros(self.n_pose), delta)
        return FormationReference(
            self.base, cluster, self.shape, self.heading_offset_rad, self.transitions + (tr,)
        )

    def rebased(
        self,
        cluster: ClusterDefinition,
        c_now: Any,
        shape: Sequence[float],
        heading_offset_rad: float,
        t_s: float,
        duration_s: float,
    ) -> FormationReference:
        """A formation of another cluster (a robot lost or taken in) on the same path.

        ``cluster`` the new cluster; ``c_now`` its measured values (the first
        ``cluster.n_pose`` are used: m, rad); ``shape`` and ``heading_offset_rad`` the new
        formation (its shape variables, and its ``Q_c`` minus the path's, rad); ``t_s`` the
        reference time (s); ``duration_s`` (s, > 0).  The result's ``evaluate(t_s)`` is
        ``c_now`` (to rounding; angles wrapped), and it moves along one quintic to the
        base's pose plus ``heading_offset_rad`` on ``Q_c`` and ``shape``, reached at
        ``t_s + duration_s``.  This formation's pending transitions are dropped: their
        targets are for the caller to put in ``shape`` (from :meth:`final`).
        """
        n_pose = cluster.n_pose
        c_arr = np.array(c_now, dtype=np.float64).reshape(-1)
        if c_arr.size not in (n_pose, cluster.size):
            raise FormationError(
                "c_now must have %d (or %d) values, got %d" % (n_pose, cluster.size, c_arr.size)
            )
        c_arr = np.array(_vector(c_arr[:n_pose], n_pose, "c_now"))
        shape_arr = _vector(shape, n_pose - 3, "shape")
        offset = _wrap(_finite(heading_offset_rad, "heading_offset_rad"))
        duration_s = _finite(duration_s, "duration_s")
        if not duration_s > 0.0:
            raise FormationError("duration_s must be > 0, got %r" % (duration_s,))
        return self._rebase(cluster, c_arr, shape_arr, offset, _finite(t_s, "t_s"), duration_s)

    def _rebase(
        self,
        cluster: ClusterDefinition,
        c_now: np.ndarray,
        shape: np.ndarray,
        offset: float,
        t_s: float,
        duration_s: float,
        base_pose: Sequence[float] | None = None,
    ) -> FormationReference:
        """:meth:`rebased` on validated values: ``c_now`` a float64 ``(n_pose,)`` array the
        result takes over, ``shape`` a read-only float64 array, ``offset`` wrapped (rad);
        ``base_pose`` the base's ``[x_c, y_c, Q_c]`` at ``t_s`` when the caller has it."""
        n_pose = cluster.n_pose
        goal = np.empty(n_pose)  # the new formation at t_s, as _static builds it
        goal[:3] = self.base.evaluate(t_s)[0][:3] if base_pose is None else base_pose
        if offset != 0.0:
            goal[2] += offset
        goal[3:] = shape
        start = np.subtract(c_now, goal, out=c_now)
        for k in _angle_indices(cluster):
            start[k] = wrap_to_pi(start[k])
        tr = Transition._trusted(t_s, duration_s, start, np.zeros(n_pose))
        return FormationReference._trusted(self.base, cluster, shape, offset, (tr,))

    @classmethod
    def _trusted(
        cls,
        base: Reference,
        cluster: ClusterDefinition,
        shape: np.ndarray,
        offset: float,
        transitions: tuple[Transition, ...],
    ) -> FormationReference:
        """A reference from validated parts (``shape`` a read-only float64 array of
        ``n_pose - 3`` values, ``offset`` wrapped, transitions of ``n_pose`` values)."""
        obj = object.__new__(cls)
        set_ = object.__setattr__
        set_(obj, "base", base)
        set_(obj, "cluster", cluster)
        set_(obj, "shape", tuple(shape.tolist()))
        set_(obj, "heading_offset_rad", offset)
        set_(obj, "transitions", transitions)
        set_(obj, "_plain", False)
        set_(obj, "_shape", shape)
        set_(obj, "_angles", _angle_indices(cluster))
        return obj


# -- geometry of a formation --------------------------------------------------------------
def body_points(cluster: ClusterDefinition, shape: Sequence[float] | np.ndarray) -> np.ndarray:
    """Robot positions ``(n, 2)`` (m) in the cluster frame of ``shape``.

    The frame's origin is the cluster's centre and its +x axis points along ``Q_c`` (the
    cluster map at ``x_c = y_c = Q_c = 0``); rows in cluster order.  ``shape`` the
    ``cluster.n_pose - 3`` shape values (m, rad).  Raises
    :class:`~coordinator.cluster.SingularConfigurationError` (a ValueError) for a shape the
    cluster cannot map (a collinear triangle, robot 1 at the centroid).
    """
    c = np.zeros(cluster.size)
    c[3 : cluster.n_pose] = _vector(shape, cluster.n_pose - 3, "shape")
    return cluster.inverse(c).reshape(cluster.n_robots, 3)[:, :2].copy()


@dataclass(frozen=True, eq=False)
class SlotPlan:
    """A formation for ``k`` robots, as :func:`respace` builds it.

    * ``kind`` - ``"two" | "three" | "n"``, the new cluster's kind;
    * ``cluster`` - the new cluster (``k`` robots);
    * ``shape`` - its shape values (m, rad);
    * ``heading_offset_rad`` - the new cluster's ``Q_c`` minus the old frame's ``Q_c``;
    * ``points`` - ``(k, 2)`` slot positions (m) in the OLD cluster frame, slot order
      (slot 1 is robot 1 of the new cluster); read-only.
    """

    kind: str
    cluster: ClusterDefinition
    shape: tuple[float, ...]
    heading_offset_rad: float
    points: np.ndarray


@functools.lru_cache(maxsize=64)
def _cluster(kind: str, k: int, min_spacing_m: float) -> ClusterDefinition:
    """The ``kind`` cluster of ``k`` robots (cached: cluster definitions hold no state)."""
    return make_cluster_for(kind, k, min_spacing_m=min_spacing_m)


# The planner works on lists of float pairs: with a few robots, numpy's per-call cost would
# dominate (the target is 0.1 ms for a whole plan at n <= 10).
Points = list  # of [x, y] (or (x, y)) float pairs, m


def _n_pose_values(xy: Points, min_spacing_m: float) -> list[float]:
    """``[x_c, y_c, Q_c, u2, w2, ..., u_{k-1}, w_{k-1}, u_k]`` of an
    :class:`~coordinator.cluster.NRobotCluster` whose robots stand at ``xy`` (m): the
    centroid, the angle of robot 1 seen from it and the robots' body-frame coordinates (the
    cluster map's pose part, on plain floats).  Raises SingularConfigurationError when
    robot 1 is within ``min_spacing_m`` of the centroid, as the map does."""
    k = len(xy)
    cx = sum(p[0] for p in xy) / k
    cy = sum(p[1] for p in xy) / k
    dx1, dy1 = xy[0][0] - cx, xy[0][1] - cy
    dist1 = math.hypot(dx1, dy1)
    if not dist1 >= min_spacing_m:
        raise SingularConfigurationError(
            "robot 1 is %.3g m from the centroid, closer than min_spacing_m=%.3g m: the "
            "n-robot cluster heading Q_c is undefined" % (dist1, min_spacing_m)
        )
    cos_q, sin_q = dx1 / dist1, dy1 / dist1
    out = [cx, cy, math.atan2(dy1, dx1)]
    for x, y in xy[1:-1]:
        dx, dy = x - cx, y - cy
        out.append(dx * cos_q + dy * sin_q)
        out.append(dy * cos_q - dx * sin_q)
    x, y = xy[-1]
    out.append((x - cx) * cos_q + (y - cy) * sin_q)
    return out


def _pose_values(
    cluster: ClusterDefinition, kind: str, xy: Points, headings: Sequence[float] | None = None
) -> list[float]:
    """The ``n_pose`` pose and shape values of robots at ``xy`` (m) for ``cluster`` (of
    kind ``kind``); ``headings`` (rad, default 0) only enter a two- or three-robot map.
    Raises SingularConfigurationError where the cluster map is singular."""
    if kind == "n":
        return _n_pose_values(xy, cluster.min_spacing_m)
    if headings is None:
        headings = [0.0] * len(xy)
    r = [v for (x, y), q in zip(xy, headings) for v in (x, y, q)]
    return cluster.forward_values(r)[: cluster.n_pose]


def _outline(template: Points, k: int, shift: float = 0.0) -> Points | None:
    """``k`` points at equal arc length along the outline of ``template`` (``n0 >= 2``
    points), from its point 1: around the closed polygon when ``n0 >= 3`` and the closing
    edge is at most :data:`CLOSE_RATIO` times the longest other edge, else along the open
    polyline with both ends kept.  ``shift`` in [0, 1) (a fraction of the spacing) moves
    the points along the outline: around a closed one, every point that far on; along an
    open one (shift > 0) the points are spaced ``length / k`` from ``shift`` of that spacing
    (the ends no longer kept).  None for an outline of zero length."""
    edges = [
        math.hypot(bx - ax, by - ay) for (ax, ay), (bx, by) in zip(template[:-1], template[1:])
    ]
    (ax, ay), (bx, by) = template[-1], template[0]
    closing = math.hypot(bx - ax, by - ay)
    closed = len(template) >= 3 and closing <= CLOSE_RATIO * max(edges)
    path = template
    if closed:
        edges.append(closing)
        path = template + [template[0]]
    total = sum(edges)
    if not total > 0.0:
        return None
    spread = shift > 0.0 and not closed
    step = total / k if closed or spread else total / (k - 1)
    start = shift * step
    out = []
    seg, seg_start, last = 0, 0.0, len(edges) - 1
    for j in range(k):
        s = min(start + j * step, total)
        while seg < last and seg_start + edges[seg] < s:
            seg_start += edges[seg]
            seg += 1
        length = edges[seg]
        f = min(max((s - seg_start) / length, 0.0), 1.0) if length > 0.0 else 0.0
        (ax, ay), (bx, by) = path[seg], path[seg + 1]
        out.append((ax + f * (bx - ax), ay + f * (by - ay)))
    if not closed and not spread:
        out[-1] = path[-1]  # the end kept exactly
    return out


def _recentred(points: Points) -> Points:
    k = len(points)
    mx = sum(p[0] for p in points) / k
    my = sum(p[1] for p in points) / k
    return [(x - mx, y - my) for x, y in points]


def _slots(
    kind: str, points: Points, min_spacing_m: float
) -> tuple[str, ClusterDefinition, list[float], float, Points] | None:
    """``(kind, cluster, shape, heading_offset_rad, points)`` of slot ``points`` for a
    ``kind`` cluster (shape and heading from the cluster map); None where it is singular."""
    cluster = _cluster(kind, len(points), float(min_spacing_m))
    try:
        values = _pose_values(cluster, kind, points)
    except SingularConfigurationError:
        return None
    return kind, cluster, values[3:], values[2], points


def _respaced(
    kind: str, template: Points, k: int, min_spacing_m: float
) -> tuple[str, ClusterDefinition, list[float], float, Points] | None:
    """:func:`respace` on plain floats: the tuple of :func:`_slots`, or None."""
    n0 = len(template)
    if k < 2 or kind not in ("two", "three", "n"):
        return None
    if k == n0:
        return _slots(kind, template, min_spacing_m)
    if kind == "three" and k == 2 and n0 == 3:
        (ax, ay), (bx, by), (cx, cy) = template
        sides = math.hypot(bx - ax, by - ay) + math.hypot(cx - bx, cy - by)
        d_c = (sides + math.hypot(ax - cx, ay - cy)) / 6.0
        return _slots("two", [(0.0, -d_c), (0.0, d_c)], min_spacing_m)
    if kind != "n" or n0 < 2:
        return None
    points = _outline(template, k)
    return None if points is None else _slots("n", _recentred(points), min_spacing_m)


#: how many placements along the outline a re-forming tries to keep its slots clear of
#: the robots left out (:func:`plan_reform`'s ``avoid_xy``)
SLOT_SHIFTS = 8


def _shifted_points(template: Points, k: int) -> np.ndarray | None:
    """The other placements of an ``n`` formation's ``k`` slots along ``template``'s
    outline (:func:`_outline` with a shift of ``j / SLOT_SHIFTS`` of the spacing, ``j = 1
    .. SLOT_SHIFTS - 1``), recentred: an array ``(SLOT_SHIFTS - 1, k, 2)``, m; None for an
    outline of zero length."""
    pts = np.asarray(template, dtype=np.float64)
    edges = np.hypot(*np.diff(pts, axis=0).T)
    closing = float(np.hypot(*(pts[0] - pts[-1])))
    closed = len(pts) >= 3 and closing <= CLOSE_RATIO * float(edges.max())
    if closed:
        pts = np.vstack([pts, pts[:1]])
        edges = np.append(edges, closing)
    arc = np.concatenate([[0.0], np.cumsum(edges)])
    total = float(arc[-1])
    if not total > 0.0:
        return None
    step = total / k
    shifts = np.arange(1, SLOT_SHIFTS) / SLOT_SHIFTS
    at = np.minimum((shifts[:, None] + np.arange(k)[None, :]) * step, total)
    out = np.stack([np.interp(at, arc, pts[:, 0]), np.interp(at, arc, pts[:, 1])], axis=-1)
    return out - out.mean(axis=1, keepdims=True)


def _template_points(template: Any) -> Points | None:
    """``template`` as a list of ``[x, y]`` float pairs; None when not finite."""
    arr = np.asarray(template, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(arr).all():
        return None
    return arr.tolist()


def _slot_plan(parts: tuple[str, ClusterDefinition, list[float], float, Points]) -> SlotPlan:
    kind, cluster, shape, heading, points = parts
    arr = np.array(points, dtype=np.float64).reshape(-1, 2)
    arr.setflags(write=False)
    return SlotPlan(kind, cluster, tuple(shape), heading, arr)


def respace(
    kind: str, template: Any, k: int, min_spacing_m: float = DEFAULT_MIN_SPACING_M
) -> SlotPlan | None:
    """The configured formation ``template`` made for ``k`` robots.

    ``kind`` the configured cluster kind (``"two" | "three" | "n"``); ``template`` its
    ``(n0, 2)`` body points (m; :func:`body_points` of the ORIGINAL cluster and the current
    target shape); ``k`` the number of robots there are; ``min_spacing_m`` the new cluster's
    singularity guard (m).

    * ``k == n0``: the template itself (same kind, its shape, heading offset ~0);
    * ``"two"``: only ``k == 2``;
    * ``"three"``, ``k == 2``: a two-robot cluster side by side across the old heading
      (heading offset 0), ``d_c`` = the triangle's mean side length / 2, centred at the old
      centre; ``"three"`` takes no other ``k``;
    * ``"n"``, any ``k >= 2``: the same outline re-spaced over ``k`` slots: the closed
      polygon (point 1 .. n0 and back to 1) when its closing edge is at most 1.5 times its
      longest other edge, else the open polyline 1 .. n0 (a line stays a line, its ends
      kept); ``k`` points at equal arc length from point 1, recentred (mean 0); the heading
      offset is the angle of slot 1 (an ``n`` cluster's ``Q_c`` points at robot 1).
      ``k > n0`` works the same (robots taken in beyond the configured ones).

    Returns None when no formation exists for ``k`` (``k < 2``: the caller holds; a kind
    that takes no such ``k``; slot 1 at the centroid).
    """
    points = _template_points(template)
    if points is None:
        return None
    parts = _respaced(kind, points, int(k), min_spacing_m)
    return None if parts is None else _slot_plan(parts)


def assign_slots(slots_xy: Any, robots_xy: Any) -> np.ndarray:
    """``perm`` (int array, ``(k,)``) with ``perm[j]`` the index of the robot that takes
    slot ``j``: the assignment of minimum sum of squared distances.

    ``slots_xy`` and ``robots_xy`` ``(k, 2)`` positions (m) in one frame.  Uses
    ``scipy.optimize.linear_sum_assignment`` (imported here: agents never import this
    module, and the coordinator only needs scipy when it re-forms).  Raises ValueError for
    different counts.
    """
    from scipy.optimize import linear_sum_assignment

    slots = np.asarray(slots_xy, dtype=np.float64).reshape(-1, 2)
    robots = np.asarray(robots_xy, dtype=np.float64).reshape(-1, 2)
    if slots.shape != robots.shape:
        raise ValueError("%d slots for %d robots" % (slots.shape[0], robots.shape[0]))
    dx = slots[:, 0:1] - robots[:, 0]
    dy = slots[:, 1:2] - robots[:, 1]
    rows, cols = linear_sum_assignment(dx * dx + dy * dy)
    perm = np.empty(slots.shape[0], dtype=np.intp)
    perm[rows] = cols
    return perm


@dataclass(frozen=True, eq=False)
class ReformPlan:
    """A re-forming as :func:`plan_reform` plans it.

    * ``members`` - the robot ids in slot order (robot 1 of the new cluster first);
    * ``slots`` - the :class:`SlotPlan` (its ``cluster`` is the cluster to control now);
    * ``reference`` - the rebased :class:`FormationReference` to track from now on;
    * ``duration_s`` - the transition's duration, s;
    * ``straight_time_s`` - the largest over the robots of its straight distance to its slot
      over its top speed, s (what the issue's re-forming time target compares with).
    """

    members: tuple[str, ...]
    slots: SlotPlan
    reference: FormationReference
    duration_s: float
    straight_time_s: float


def _final_frame(
    reference: FormationReference, t_s: float
) -> tuple[list[float], tuple[float, float, float]]:
    """The base's pose ``[x_c, y_c, Q_c]`` at ``t_s`` and the frame ``(x_c, y_c, Q_c)``
    the reference's formation has there once its transitions have ended (every
    transition's end offset and the heading offset added; m, m, rad)."""
    pose = reference.base.evaluate(t_s)[0][:3].tolist()
    x_c, y_c, q_c = pose
    q_c += reference.heading_offset_rad
    for tr in reference.transitions:
        dx, dy, dq = tr.end[:3].tolist()
        x_c, y_c, q_c = x_c + dx, y_c + dy, q_c + dq
    return pose, (x_c, y_c, q_c)


def plan_reform(
    reference: FormationReference,
    t_s: float,
    kind: str,
    template: Any,
    robot_ids: Sequence[str],
    poses: Any,
    top_speed_mps: Sequence[float],
    over_s: float = 0.0,
    min_spacing_m: float = DEFAULT_MIN_SPACING_M,
    avoid_xy: Any = (),
    clearance_m: float = 0.0,
) -> ReformPlan | None:
    """Plan a re-forming at reference time ``t_s`` (s) for the robots ``robot_ids``.

    ``reference`` the formation tracked now; ``kind`` and ``template`` the configured
    cluster kind and its body points (see :func:`respace`); ``poses`` ``(k, 3)`` the robots'
    measured ``[x_m, y_m, theta_rad]`` in ``robot_ids`` order; ``top_speed_mps`` each one's
    top speed (m/s, > 0); ``over_s`` the transition's duration (s; 0: automatic);
    ``min_spacing_m`` the new cluster's singularity guard (m).

    The slots (:func:`respace`) are placed in the world in the frame the reference's
    formation has at ``t_s`` once its transitions have ended (the base's centre at ``t_s``
    and its ``Q_c`` with the final heading offset: ``evaluate(t_s)``'s when no transition is
    running), assigned to the robots (:func:`assign_slots`), and the reference is rebased
    (:meth:`FormationReference.rebased`) from the robots' measured cluster values in slot
    order to the new formation.  ``avoid_xy`` ``(m, 2)`` positions (m) of robots left out
    (a lost robot at its last pose: an obstacle to the safety filter): when a slot of an
    ``n`` formation re-spaced over other than its configured count lies closer than
    ``clearance_m`` (m) to one of them, the slots are moved along the outline
    (:data:`SLOT_SHIFTS` placements) to the placement that keeps the most clearance
    (the first one that keeps ``clearance_m``).  Duration: ``over_s`` if > 0, else
    ``max(1 s, 1.875 * distance / (0.8 * top speed))``, the largest over the robots (1.875:
    the quintic's peak rate over its mean; 0.8: headroom for the feedback).

    When the robots' measured positions are singular for the new cluster in that slot order,
    an ``n`` cluster tries the other slots as slot 1 (the same outline and assignment,
    numbered from another slot; the next-best order); a two- or three-robot cluster (robots
    too close, a collinear triangle) returns None: the caller holds and may plan again
    later.  None too when :func:`respace` has no formation for the robots.
    """
    ids = tuple(str(i) for i in robot_ids)
    k = len(ids)
    pose_arr = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if pose_arr.shape[0] != k or not np.isfinite(pose_arr).all():
        raise ValueError("poses must be %d finite [x, y, theta] rows" % k)
    speeds = [float(v) for v in top_speed_mps]
    if len(speeds) != k or not all(math.isfinite(v) and v > 0.0 for v in speeds):
        raise ValueError("top_speed_mps must be %d finite speeds > 0, got %r" % (k, speeds))
    over_s = float(over_s)
    if not (math.isfinite(over_s) and over_s >= 0.0):
        raise ValueError("over_s must be finite and >= 0, got %r" % over_s)
    points = _template_points(template)
    parts = None if points is None else _respaced(kind, points, k, min_spacing_m)
    if parts is None:
        return None
    base_pose, (x_c, y_c, q_c) = _final_frame(reference, float(t_s))
    cos_q, sin_q = math.cos(q_c), math.sin(q_c)

    def placed(slot_points: Points) -> Points:
        return [
            (x_c + cos_q * px - sin_q * py, y_c + sin_q * px + cos_q * py) for px, py in slot_points
        ]

    rows = pose_arr.tolist()

    def assigned(slot_world: Points) -> tuple[list[int], float]:
        """The assignment to ``slot_world`` and its straight-line time (s)."""
        order = assign_slots(slot_world, pose_arr[:, :2]).tolist()
        return order, max(
            math.hypot(wx - rows[i][0], wy - rows[i][1]) / speeds[i]
            for (wx, wy), i in zip(slot_world, order)
        )

    world = placed(parts[4])
    perm, straight = assigned(world)
    avoid = np.asarray(avoid_xy, dtype=np.float64).reshape(-1, 2).tolist()
    if avoid and parts[0] == "n" and points is not None and k != len(points):
        # the frames the slots pass through over the transition (the path moves on): now,
        # half-way and at the end of the first placement's transition
        ahead_s = over_s if over_s > 0.0 else QUINTIC_PEAK * straight / REFORM_SPEED_FRACTION
        frames = []
        for f in (0.0, 0.5, 1.0):
            _, (fx, fy, fq) = _final_frame(reference, float(t_s) + f * ahead_s)
            frames.append((fx, fy, math.cos(fq), math.sin(fq)))

        frame = np.array(frames)  # (3, 4): x, y, cos, sin
        gone = np.array(avoid)  # (m, 2)

        def clearances(slot_points: np.ndarray) -> np.ndarray:
            """Smallest slot-to-avoided distance (m) of each placement ``(p, k, 2)``."""
            px, py = slot_points[..., 0][:, None], slot_points[..., 1][:, None]
            fx, fy, c, sn = (frame[:, i][None, :, None] for i in range(4))
            wx = (fx + c * px - sn * py)[..., None]  # (p, frames, k, 1)
            wy = (fy + sn * px + c * py)[..., None]
            gap = np.hypot(wx - gone[:, 0], wy - gone[:, 1])
            return gap.reshape(gap.shape[0], -1).min(axis=1)

        best = float(clearances(np.array([parts[4]]))[0])
        if best < clearance_m:
            others = _shifted_points(points, k)
            if others is not None:
                gaps = clearances(others)
                good = np.flatnonzero(gaps >= clearance_m)
                pick = int(good[0]) if len(good) else int(np.argmax(gaps))
                if gaps[pick] > best:
                    shifted = _slots("n", others[pick].tolist(), min_spacing_m)
                    if shifted is not None:  # (None: slot 1 at the centroid, keep the first)
                        parts = shifted
                        world = placed(parts[4])
                        perm, straight = assigned(world)
    c_now = None
    for shift in range(k if parts[0] == "n" else 1):
        if shift:  # robot 1 at the centroid: number the same slots from the next one
            rolled = _slots("n", parts[4][shift:] + parts[4][:shift], min_spacing_m)
            if rolled is None:
                continue
            order = perm[shift:] + perm[:shift]
        else:
            rolled, order = parts, perm
        try:
            c_now = _pose_values(
                rolled[1], rolled[0], [rows[i][:2] for i in order], [rows[i][2] for i in order]
            )
        except SingularConfigurationError:
            continue
        parts, perm = rolled, order
        break
    if c_now is None:
        return None
    slots = _slot_plan(parts)
    if over_s > 0.0:
        duration = over_s
    else:
        duration = max(MIN_REFORM_S, QUINTIC_PEAK * straight / REFORM_SPEED_FRACTION)
    offset = q_c - base_pose[2]  # the final heading offset
    shape = np.array(slots.shape)
    shape.setflags(write=False)
    rebased = reference._rebase(
        slots.cluster,
        np.array(c_now),
        shape,
        _wrap(offset + slots.heading_offset_rad),
        float(t_s),
        duration,
        base_pose,
    )
    return ReformPlan(tuple(ids[j] for j in perm), slots, rebased, duration, straight)


# -- checks -------------------------------------------------------------------------------
def _pair_distances(
    reference: FormationReference, t_s: float, i: np.ndarray, j: np.ndarray
) -> np.ndarray:
    """Distances (m) of the robot pairs ``(i, j)`` in ``reference``'s formation at ``t_s``;
    ``inf`` for every pair when that formation is singular."""
    try:
        pts = body_points(reference.cluster, reference.evaluate(t_s)[0][3 : reference.n_pose])
    except SingularConfigurationError:
        return np.full(i.shape, np.inf)
    return np.hypot(pts[i, 0] - pts[j, 0], pts[i, 1] - pts[j, 1])


def check_change(
    reference: FormationReference,
    change: ScheduledChange,
    t_s: float,
    body_radii_m: Sequence[float],
    margin_m: float,
    samples: int = 11,
) -> None:
    """Raise FormationError with the reason when ``change`` cannot be made on ``reference``.

    ``t_s`` the current reference time (s); ``body_radii_m`` each robot's body radius (m,
    cluster order); ``margin_m`` the clearance kept between bodies (m, >= 0); ``samples``
    (>= 2) the points of the quintic checked.  Refused: a name that cannot be set (the
    message lists the settable ones), ``x_c``/``y_c``/``qK``, a non-finite value, a length
    (d_c, q_c, p_c) that is not > 0, ``over_s = 0``, a formation the cluster cannot map at
    any checked point (a collinear triangle: the message says so), and two bodies closer
    than ``r_i + r_j + margin_m`` at any checked point (robots named by cluster position,
    with the distance).  The points are ``samples`` times evenly spread over the change
    (from ``max(at_s, t_s)`` to its end) plus the end of every transition it overlaps.  A
    pair already closer than that before the change is refused only where the change
    brings it closer still (a heading change on a tight formation stays possible).
    """
    cluster = reference.cluster
    new = reference.changed(change)  # names, values and over_s
    n = cluster.n_robots
    radii = np.asarray(body_radii_m, dtype=np.float64).reshape(-1)
    if radii.shape != (n,) or not (np.isfinite(radii).all() and (radii >= 0.0).all()):
        raise ValueError("body_radii_m must be %d finite radii >= 0, got %r" % (n, radii))
    margin_m = float(margin_m)
    if not (math.isfinite(margin_m) and margin_m >= 0.0):
        raise ValueError("margin_m must be finite and >= 0, got %r" % margin_m)
    samples = int(samples)
    if samples < 2:
        raise ValueError("samples must be >= 2, got %r" % samples)
    start = max(change.at_s, float(t_s))
    end = max(change.at_s + change.over_s, start)
    times = list(np.linspace(start, end, samples))
    times += sorted({tr.end_s for tr in new.transitions if start < tr.end_s and tr.end_s != end})
    i, j = np.triu_indices(n, 1)
    need = radii[i] + radii[j] + margin_m
    before = _pair_distances(reference, start, i, j)
    worst = None  # (slack, t, pair index, distance)
    for t in times:
        shape = new.evaluate(t)[0][3 : cluster.n_pose]
        try:
            pts = body_points(cluster, shape)
        except SingularConfigurationError as exc:
            raise FormationError(
                "the formation would be singular at t = %.3f s: %s" % (t, exc)
            ) from None
        dist = np.hypot(pts[i, 0] - pts[j, 0], pts[i, 1] - pts[j, 1])
        slack = np.where(dist < before - 1e-9, dist - need, np.inf)
        k = int(np.argmin(slack))
        if slack[k] < 0.0 and (worst is None or slack[k] < worst[0]):
            worst = (float(slack[k]), t, k, float(dist[k]))
    if worst is not None:
        _, t, k, dist_k = worst
        raise FormationError(
            "robots %d and %d would be %.3f m apart at t = %.3f s, closer than their bodies "
            "and the margin allow (%.3f + %.3f + %.3f = %.3f m)"
            % (
                i[k] + 1,
                j[k] + 1,
                dist_k,
                t,
                radii[i[k]],
                radii[j[k]],
                margin_m,
                need[k],
            )
        )


def resize_gains(spec: Mapping[str, Any], old: ClusterDefinition, new: ClusterDefinition) -> dict:
    """A ``[controller]`` spec for the cluster ``new`` from one for ``old``.

    Every list gain of ``old.n_pose`` numbers becomes ``new.n_pose`` numbers: the three
    pose entries (``x_c, y_c, Q_c``) kept, every shape entry the mean of the old shape
    entries (rounded for a list of integers, e.g. ``priority``).  Everything else (the kind,
    scalars, lists of other lengths) is unchanged.  Returns a new dict (lists stay lists,
    tuples tuples).
    """
    out = dict(spec)
    if old.n_pose == new.n_pose:
        return out
    for key, value in spec.items():
        if not isinstance(value, (list, tuple)) or len(value) != old.n_pose:
            continue
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            continue
        shape = [float(v) for v in value[3:]]
        mean = sum(shape) / len(shape)
        if all(isinstance(v, int) for v in value):
            fill: Any = int(round(mean))
        else:
            fill = mean
        out[key] = type(value)(list(value[:3]) + [fill] * (new.n_pose - 3))
    return out
