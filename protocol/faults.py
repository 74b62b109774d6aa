"""Network fault model: what happens to each frame on one robot's link.

One implementation serves the zenoh link wrapper, the UDP link/gateway and the
in-process bus.  It is pure: it never reads a clock, logs or does I/O -- every time is
an argument (seconds on the caller's monotonic or virtual clock) and every decision
comes from a seeded :class:`random.Random`, so a run is reproducible.

Pieces
------
* :class:`FaultSpec` -- immutable description of the faults on one direction.
* :class:`LinkFaults` -- immutable pair of specs (``to_robot``, ``from_robot``) plus an
  optional duration; this is what travels on ``cs/<cluster>/robot/<id>/fault``.
* :class:`FaultChannel` -- one direction of a link: ``push(payload, now_s)`` frames in,
  ``pop_due(now_s)`` frames out.
* :class:`DuplexFaults` -- two channels plus the expiry of a timed fault; the object a
  link wrapper holds.

Per-frame decisions (in this order, in :meth:`FaultChannel.push`)
------------------------------------------------------------------
1. ``partition``: the frame is dropped.
2. ``rate_limit_hz``: token bucket of depth 1 (one frame), refilled at
   ``rate_limit_hz``; a frame finding the bucket empty is dropped.  With depth 1 this is
   "at least ``1/rate_limit_hz`` between two frames that pass", so arrivals that are
   not a multiple of the period pass at a lower rate (100 Hz in, 30 Hz limit: every
   4th frame passes, 25 Hz).  The limit is never exceeded.
3. loss, ``loss`` being the long-run mean loss probability:

   * ``burst_len`` None: independent Bernoulli loss with probability ``loss``.
   * ``burst_len`` = L >= 1: Gilbert-Elliott two-state chain (Good: deliver, Bad: drop),
     stepped once per frame reaching this stage, with::

         r = P(Bad -> Good) = 1 / L
         p = P(Good -> Bad) = loss * r / (1 - loss)

     so bursts are geometric with mean L frames, gaps geometric with mean 1/p frames,
     and the stationary Bad probability p / (p + r) equals ``loss``.  p <= 1 requires
     ``loss <= L / (L + 1)``; larger values (including ``loss = 1``) are rejected.  The
     chain starts in its stationary distribution.  For comparison, Bernoulli loss at
     rate q has mean burst length 1 / (1 - q).
4. delay: ``delay_s + U(-jitter_s, +jitter_s)``, clipped at 0 (so the mean is exactly
   ``delay_s`` when ``jitter_s <= delay_s`` and slightly above it otherwise).
   **Jitter never reorders by itself**: a frame is never scheduled before the frame
   pushed ahead of it (as on the ordered TCP/zenoh transport), so when frames come
   closer together than ``2 * jitter_s`` the later ones wait for the earlier ones and
   their delay is biased upward (never beyond ``delay_s + jitter_s``).  Reordering is
   only ever the ``reorder`` knob.
5. ``reorder``: with this probability the frame is held back by a further
   ``reorder_delay_s`` so that frames pushed after it overtake it (whether one
   actually does depends on the traffic: at 100 Hz and 20 ms, about two do).
6. ``duplicate``: with this probability a delivered frame is delivered twice (the same
   object, right after itself).

Each knob draws from its own random stream (all derived from the channel seed), so
with the same seed, turning on jitter or duplication does not change which frames are
lost -- useful for A/B comparisons.

Wire shape (a map, msgpack or JSON, on the ``fault`` key; ``cluster fault set ROBOT
--delay 50ms --loss 20% --direction both --for 5s`` sends the first example)::

    {"direction": "both", "delay_s": 0.05, "loss": 0.2, "for_s": 5.0}
    {"direction": "to_robot", "partition": true}
    {}                                            # clear everything

* ``direction``: ``"to_robot"`` | ``"from_robot"`` | ``"both"`` (default ``"both"``).
* any :class:`FaultSpec` field (SI units); missing fields take their defaults.
* ``for_s`` (optional, > 0): the receiver clears all faults ``for_s`` seconds after it
  received the message, measured on its own clock.  It is a duration, never an absolute
  time: clocks are not compared across machines.  Absent or null: until changed.
* The message is the **whole** fault state of that link: the direction it does not
  name is clear, so a newer message replaces an older one.
* Different faults per direction use the nested form
  ``{"to_robot": {spec}, "from_robot": {spec}, "for_s": 5.0}`` (either key may be
  omitted = clear).  :meth:`LinkFaults.to_dict` emits the flat form whenever it can.

Unknown keys, ill-typed values (booleans are not numbers; ints are accepted for
floats) and out-of-range values raise :class:`~protocol.errors.ConfigError` naming
the key.

Brick-side module: Python 3.5 compatible, standard library only.
"""

import heapq
import math
import random

from protocol.config import BOOL, FLOAT, STR, Field, Schema
from protocol.errors import ConfigError

#: False when run; mypy takes any name ``TYPE_CHECKING`` as true, so the blocks below it
#: declare, for the type checker only, the fields the frozen classes set through
#: ``object.__setattr__`` (a class attribute of a ``__slots__`` name is an error when run).
TYPE_CHECKING = False

__all__ = [
    "CLEAR",
    "DEFAULT_REORDER_DELAY_S",
    "DIRECTIONS",
    "FLAG_FAULT",
    "DuplexFaults",
    "FaultChannel",
    "FaultSpec",
    "FaultStats",
    "LinkFaults",
]

DEFAULT_REORDER_DELAY_S = 0.02
TO_ROBOT = "to_robot"
FROM_ROBOT = "from_robot"
BOTH = "both"
DIRECTIONS = (TO_ROBOT, FROM_ROBOT, BOTH)

#: ``State.flags`` entry of a robot whose link has a fault in force (set by whoever holds
#: that robot's fault layer: the agent itself, or the gateway for a UDP robot).
FLAG_FAULT = "fault"

# Float slack for the rate limiter: frames pushed at exactly the limit rate, with
# times computed as i * period, must all pass.
_RATE_EPS_S = 1e-9

#: The fault model's keys, declared once: validation (:class:`FaultSpec`), ``--help`` and the
#: tables of docs/scenarios.md come from these fields.
FAULT_SCHEMA = Schema(
    "FaultSpec",
    [
        Field(
            "delay_s", FLOAT, 0.0, "mean one-way delay added to every frame", unit="s", minimum=0.0
        ),
        Field(
            "jitter_s",
            FLOAT,
            0.0,
            "delay spread: U(-jitter, +jitter) (never reorders)",
            unit="s",
            minimum=0.0,
        ),
        Field(
            "loss",
            FLOAT,
            0.0,
            "long-run mean probability that a frame is lost",
            minimum=0.0,
            maximum=1.0,
        ),
        Field(
            "burst_len",
            FLOAT,
            None,
            "mean loss burst length in frames (Gilbert-Elliott); unset: independent losses",
            minimum=1.0,
            nullable=True,
        ),
        Field(
            "duplicate",
            FLOAT,
            0.0,
            "probability that a delivered frame comes twice",
            minimum=0.0,
            maximum=1.0,
        ),
        Field(
            "reorder",
            FLOAT,
            0.0,
            "probability that a frame is held back by reorder_delay_s so later ones overtake it",
            minimum=0.0,
            maximum=1.0,
        ),
        Field(
            "reorder_delay_s",
            FLOAT,
            DEFAULT_REORDER_DELAY_S,
            "how long a reordered frame is held back",
            unit="s",
            greater_than=0.0,
        ),
        Field("partition", BOOL, False, "true: every frame is dropped (the link is cut)"),
        Field(
            "rate_limit_hz",
            FLOAT,
            None,
            "at most this many frames per second pass (token bucket of depth 1); unset: no limit",
            unit="Hz",
            greater_than=0.0,
            nullable=True,
        ),
    ],
)
#: The keys of a whole link's fault message besides the spec's.
LINK_SCHEMA = Schema(
    "LinkFaultKeys",
    [
        Field("direction", STR, BOTH, "which direction the faults apply to", choices=DIRECTIONS),
        Field(
            "for_s",
            FLOAT,
            None,
            "the receiver clears the faults this long after it "
            "received them (its own clock); unset: until changed",
            unit="s",
            greater_than=0.0,
            nullable=True,
        ),
    ],
)
_FIELDS = FAULT_SCHEMA.keys()
_LINK_KEYS = LINK_SCHEMA.keys()
_D = FAULT_SCHEMA.defaults()

_heappush = heapq.heappush
_heappop = heapq.heappop


def _fail(key, text):
    raise ConfigError("fault key %r: %s" % (key, text))


def _value(field, value):
    """``value`` checked by its declared field; errors read ``fault key 'loss' must be ...``."""
    return field.coerce(value, label="fault key %r" % (field.name,), strict=True)


def _check_mapping(d, what):
    if not isinstance(d, dict):
        raise ConfigError("%s must be a map, got %s" % (what, type(d).__name__))
    for key in d:
        if not isinstance(key, str):
            raise ConfigError("%s: keys must be strings, got key %r" % (what, key))


class _Value(object):
    """Base of the immutable value classes here: a subclass stores its fields with
    ``object.__setattr__`` in ``__init__`` and returns them as a tuple from ``_values()``;
    setting or deleting an attribute raises AttributeError, and equality (with an
    instance of the same class), hashing and pickling are by that tuple."""

    __slots__ = ()

    def _values(self):
        """The instance's fields as a tuple, in ``__init__``'s argument order."""
        raise NotImplementedError

    def __setattr__(self, name, value):
        raise AttributeError("%s is immutable" % type(self).__name__)

    def __delattr__(self, name):
        raise AttributeError("%s is immutable" % type(self).__name__)

    def __eq__(self, other):
        if not isinstance(other, type(self)):
            return NotImplemented
        return self._values() == other._values()

    def __ne__(self, other):
        result = self.__eq__(other)
        return result if result is NotImplemented else not result

    def __hash__(self):
        return hash(self._values())

    def __reduce__(self):
        return (type(self), self._values())


class FaultSpec(_Value):
    """Immutable faults of one link direction (all SI; see the module docstring).

    ``delay_s`` (>= 0), ``jitter_s`` (>= 0), ``loss`` (0..1, long-run mean),
    ``burst_len`` (None = Bernoulli, or mean burst length in frames >= 1),
    ``duplicate`` (0..1), ``reorder`` (0..1), ``reorder_delay_s`` (> 0),
    ``partition`` (bool), ``rate_limit_hz`` (None or > 0).

    Equality, hashing and pickling are by value.  ``FaultSpec(burst_len=3)`` is
    :meth:`is_clear` (it changes nothing) but not ``== CLEAR``.
    """

    __slots__ = _FIELDS
    if TYPE_CHECKING:
        delay_s = 0.0  # type: float
        jitter_s = 0.0  # type: float
        loss = 0.0  # type: float
        burst_len = None  # type: float | None
        duplicate = 0.0  # type: float
        reorder = 0.0  # type: float
        reorder_delay_s = 0.0  # type: float
        partition = False  # type: bool
        rate_limit_hz = None  # type: float | None

    def __init__(
        self,
        delay_s=_D.delay_s,
        jitter_s=_D.jitter_s,
        loss=_D.loss,
        burst_len=_D.burst_len,
        duplicate=_D.duplicate,
        reorder=_D.reorder,
        reorder_delay_s=_D.reorder_delay_s,
        partition=_D.partition,
        rate_limit_hz=_D.rate_limit_hz,
    ):
        f = FAULT_SCHEMA.fields
        delay_s = _value(f["delay_s"], delay_s)
        jitter_s = _value(f["jitter_s"], jitter_s)
        loss = _value(f["loss"], loss)
        burst_len = _value(f["burst_len"], burst_len)
        duplicate = _value(f["duplicate"], duplicate)
        reorder = _value(f["reorder"], reorder)
        reorder_delay_s = _value(f["reorder_delay_s"], reorder_delay_s)
        partition = _value(f["partition"], partition)
        rate_limit_hz = _value(f["rate_limit_hz"], rate_limit_hz)
        if burst_len is not None and loss > burst_len / (burst_len + 1.0):
            _fail(
                "loss",
                "%r is not reachable with burst_len=%r: Gilbert-Elliott bursts "
                "need loss <= burst_len / (burst_len + 1) = %.6g"
                % (loss, burst_len, burst_len / (burst_len + 1.0)),
            )
        setter = object.__setattr__
        setter(self, "delay_s", delay_s)
        setter(self, "jitter_s", jitter_s)
        setter(self, "loss", loss)
        setter(self, "burst_len", burst_len)
        setter(self, "duplicate", duplicate)
        setter(self, "reorder", reorder)
        setter(self, "reorder_delay_s", reorder_delay_s)
        setter(self, "partition", partition)
        setter(self, "rate_limit_hz", rate_limit_hz)

    def __setattr__(self, name, value):
        raise AttributeError("FaultSpec is immutable; use replace()")

    def _values(self):
        return tuple(getattr(self, name) for name in _FIELDS)

    def __repr__(self):
        changed = [
            "%s=%r" % (name, getattr(self, name))
            for name in _FIELDS
            if getattr(self, name) != _DEFAULTS[name]
        ]
        return "FaultSpec(%s)" % ", ".join(changed)

    def replace(self, **changes):
        """Return a copy with some fields changed (validated like the constructor)."""
        values = self.to_dict()
        for key in changes:
            if key not in values:
                raise ConfigError("unknown fault key %r (known: %s)" % (key, ", ".join(_FIELDS)))
        values.update(changes)
        return FaultSpec(**values)

    def is_clear(self):
        """True when the spec changes nothing (frames pass through untouched, at once)."""
        return (
            self.delay_s == 0.0
            and self.jitter_s == 0.0
            and self.loss == 0.0
            and self.duplicate == 0.0
            and self.reorder == 0.0
            and not self.partition
            and self.rate_limit_hz is None
        )

    def to_dict(self):
        """Every field, by name (None for unset optional numbers)."""
        return dict((name, getattr(self, name)) for name in _FIELDS)

    @classmethod
    def from_dict(cls, d):
        """Build from a map of field names (missing = default); raises ConfigError."""
        _check_mapping(d, "fault spec")
        for key in d:
            if key not in _FIELDS:
                raise ConfigError("unknown fault key %r (known: %s)" % (key, ", ".join(_FIELDS)))
        return cls(**d)


CLEAR = FaultSpec()
_DEFAULTS = CLEAR.to_dict()


class LinkFaults(_Value):
    """Immutable fault state of one robot's link: a spec per direction and a duration.

    ``for_s`` None means "until changed"; otherwise the receiver clears the faults
    ``for_s`` seconds after it received them (see :class:`DuplexFaults`).
    """

    __slots__ = ("to_robot", "from_robot", "for_s")
    if TYPE_CHECKING:
        to_robot = CLEAR  # type: FaultSpec
        from_robot = CLEAR  # type: FaultSpec
        for_s = None  # type: float | None

    def __init__(self, to_robot=CLEAR, from_robot=CLEAR, for_s=None):
        for name, spec in ((TO_ROBOT, to_robot), (FROM_ROBOT, from_robot)):
            if not isinstance(spec, FaultSpec):
                raise TypeError(
                    "LinkFaults.%s must be a FaultSpec, got %s" % (name, type(spec).__name__)
                )
        for_s = _value(LINK_SCHEMA.fields["for_s"], for_s)
        object.__setattr__(self, "to_robot", to_robot)
        object.__setattr__(self, "from_robot", from_robot)
        object.__setattr__(self, "for_s", for_s)

    @classmethod
    def on(cls, direction, spec, for_s=None):
        """``spec`` on ``direction`` ("to_robot", "from_robot" or "both"), the other clear."""
        if direction == BOTH:
            return cls(spec, spec, for_s)
        if direction == TO_ROBOT:
            return cls(spec, CLEAR, for_s)
        if direction == FROM_ROBOT:
            return cls(CLEAR, spec, for_s)
        _fail("direction", "expected one of %s, got %r" % (", ".join(DIRECTIONS), direction))

    def _values(self):
        return (self.to_robot, self.from_robot, self.for_s)

    def __repr__(self):
        return "LinkFaults(to_robot=%r, from_robot=%r, for_s=%r)" % self._values()

    def spec(self, direction):
        """The spec of ``"to_robot"`` or ``"from_robot"``."""
        if direction == TO_ROBOT:
            return self.to_robot
        if direction == FROM_ROBOT:
            return self.from_robot
        raise ValueError("direction must be 'to_robot' or 'from_robot', got %r" % (direction,))

    def is_clear(self):
        return self.to_robot.is_clear() and self.from_robot.is_clear()

    def to_dict(self):
        """Flat form when one spec (or the same spec twice) is set, else the nested form."""
        if self.to_robot == self.from_robot:
            out = self.to_robot.to_dict()
            out["direction"] = BOTH
        elif self.from_robot == CLEAR:
            out = self.to_robot.to_dict()
            out["direction"] = TO_ROBOT
        elif self.to_robot == CLEAR:
            out = self.from_robot.to_dict()
            out["direction"] = FROM_ROBOT
        else:
            out = {TO_ROBOT: self.to_robot.to_dict(), FROM_ROBOT: self.from_robot.to_dict()}
        if self.for_s is not None:
            out["for_s"] = self.for_s
        return out

    @classmethod
    def from_dict(cls, d):
        """Parse the wire map (flat or nested form, see the module docstring)."""
        _check_mapping(d, "link faults")
        for_s = d.get("for_s")
        if TO_ROBOT in d or FROM_ROBOT in d:
            for key in d:
                if key not in (TO_ROBOT, FROM_ROBOT, "for_s"):
                    raise ConfigError(
                        "fault key %r: not allowed with the nested form "
                        "(known: to_robot, from_robot, for_s)" % (key,)
                    )
            specs = []
            for name in (TO_ROBOT, FROM_ROBOT):
                sub = d.get(name)
                if sub is None:
                    specs.append(CLEAR)
                    continue
                if not isinstance(sub, dict):
                    _fail(name, "expected a map of fault keys, got %r" % (sub,))
                try:
                    specs.append(FaultSpec.from_dict(sub))
                except ConfigError as exc:
                    raise ConfigError("%s: %s" % (name, exc)) from exc
            return cls(specs[0], specs[1], for_s)
        fields = {}
        for key, value in d.items():
            if key in _LINK_KEYS:
                continue
            if key not in _FIELDS:
                raise ConfigError(
                    "unknown fault key %r (known: %s)" % (key, ", ".join(_LINK_KEYS + _FIELDS))
                )
            fields[key] = value
        direction = d.get("direction", BOTH)
        if direction not in DIRECTIONS:
            _fail("direction", "expected one of %s, got %r" % (", ".join(DIRECTIONS), direction))
        return cls.on(direction, FaultSpec(**fields), for_s)


CLEAR_LINK = LinkFaults()


class FaultStats(object):
    """Counters of one channel.

    ``sent``: frames pushed; ``delivered``: copies popped (duplicates count twice);
    ``dropped``: frames lost, partitioned or rate-limited; ``duplicated``: extra copies
    enqueued; ``reordered``: frames held back by ``reorder_delay_s``.
    Always ``sent - dropped + duplicated == delivered + pending``.
    """

    __slots__ = ("sent", "delivered", "dropped", "duplicated", "reordered")

    def __init__(self):
        self.sent = 0
        self.delivered = 0
        self.dropped = 0
        self.duplicated = 0
        self.reordered = 0

    def as_dict(self):
        return dict((name, getattr(self, name)) for name in self.__slots__)

    def __repr__(self):
        return "FaultStats(%s)" % ", ".join(
            "%s=%d" % (name, getattr(self, name)) for name in self.__slots__
        )


class FaultChannel(object):
    """One direction of one link: frames go in with :meth:`push`, out with :meth:`pop_due`.

    ``seed`` (int, str or bytes; None = from the OS) makes the decisions reproducible.
    Delivery order is by delivery time, ties in push order.  With a clear spec a frame
    pushed at ``now_s`` is due at ``now_s`` (``pop_due(now_s)`` returns it).
    """

    __slots__ = (
        "stats",
        "spec_since_s",
        "_spec",
        "_clear",
        "_heap",
        "_count",
        "_floor_s",
        "_last_pass_s",
        "_bad",
        "_rng_loss",
        "_rng_delay",
        "_rng_reorder",
        "_rng_dup",
        "_loss",
        "_ge",
        "_p_gb",
        "_p_bg",
        "_period_s",
    )

    def __init__(self, spec=CLEAR, seed=None):
        master = random.Random(seed)
        self._rng_loss = random.Random(master.getrandbits(64))
        self._rng_delay = random.Random(master.getrandbits(64))
        self._rng_reorder = random.Random(master.getrandbits(64))
        self._rng_dup = random.Random(master.getrandbits(64))
        self.stats = FaultStats()
        self.spec_since_s = None
        self._heap = []
        self._count = 0
        self._floor_s = -math.inf
        self._last_pass_s = None
        self._bad = False
        self._spec = CLEAR  # the spec in force; _apply below sets the given one
        self._ge = False
        self._apply(spec)

    @property
    def spec(self):
        return self._spec

    def _apply(self, spec):
        if not isinstance(spec, FaultSpec):
            raise TypeError("expected a FaultSpec, got %s" % (type(spec).__name__,))
        was_ge = self._ge
        self._spec = spec
        self._clear = spec.is_clear()
        self._loss = spec.loss
        if spec.burst_len is not None and spec.loss > 0.0:
            self._ge = True
            r = 1.0 / spec.burst_len
            self._p_bg = r
            self._p_gb = spec.loss * r / (1.0 - spec.loss)
            if not was_ge:  # start the chain in its stationary distribution
                self._bad = self._rng_loss.random() < spec.loss
        else:
            self._ge = False
            self._bad = False
        self._period_s = None if spec.rate_limit_hz is None else 1.0 / spec.rate_limit_hz
        self._floor_s = -math.inf

    def set_spec(self, spec, now_s):
        """Change the faults from ``now_s`` on.

        Frames in flight keep their delivery times; dropped frames stay dropped.  The
        no-reordering guarantee of jitter holds among frames pushed under one spec, so
        after a change new frames may overtake old ones still in flight (e.g. clearing
        a 1 s delay delivers new frames at once, the old ones when due).  Setting the
        spec already in force changes nothing.  The rate limiter and the burst state
        carry over.
        """
        if spec == self._spec:
            return
        self._apply(spec)
        self.spec_since_s = now_s

    def push(self, payload, now_s):
        """A frame enters at ``now_s``; returns how many copies were enqueued (0, 1, 2)."""
        stats = self.stats
        stats.sent += 1
        self._count += 1
        if self._clear:
            _heappush(self._heap, (now_s, self._count, payload))
            return 1
        spec = self._spec
        if spec.partition:
            stats.dropped += 1
            return 0
        period = self._period_s
        if period is not None:
            last = self._last_pass_s
            if last is not None and now_s - last < period - _RATE_EPS_S:
                stats.dropped += 1
                return 0
            self._last_pass_s = now_s
        if self._ge:
            lost = self._bad
            if lost:
                if self._rng_loss.random() < self._p_bg:
                    self._bad = False
            elif self._rng_loss.random() < self._p_gb:
                self._bad = True
            if lost:
                stats.dropped += 1
                return 0
        elif self._loss > 0.0 and self._rng_loss.random() < self._loss:
            stats.dropped += 1
            return 0
        delay = spec.delay_s
        if spec.jitter_s > 0.0:
            delay += self._rng_delay.uniform(-spec.jitter_s, spec.jitter_s)
            if delay < 0.0:
                delay = 0.0
        due = now_s + delay
        if due < self._floor_s:
            due = self._floor_s
        if spec.reorder > 0.0 and self._rng_reorder.random() < spec.reorder:
            due += spec.reorder_delay_s  # held back; not a floor for later frames
            stats.reordered += 1
        else:
            self._floor_s = due
        heap = self._heap
        _heappush(heap, (due, self._count, payload))
        if spec.duplicate > 0.0 and self._rng_dup.random() < spec.duplicate:
            self._count += 1
            _heappush(heap, (due, self._count, payload))
            stats.duplicated += 1
            return 2
        return 1

    def pop_due(self, now_s):
        """Payloads due at or before ``now_s``, in delivery order (a new list)."""
        heap = self._heap
        if not heap or heap[0][0] > now_s:
            return []
        if len(heap) == 1:
            out = [heap.pop()[2]]
        else:
            out = []
            while heap and heap[0][0] <= now_s:
                out.append(_heappop(heap)[2])
        self.stats.delivered += len(out)
        return out

    def next_due_s(self):
        """Delivery time of the earliest pending frame, or None."""
        heap = self._heap
        return heap[0][0] if heap else None

    def pending(self):
        """Number of copies in flight."""
        return len(self._heap)


class DuplexFaults(object):
    """Both directions of one robot's link and the expiry of a timed fault.

    ``to_robot`` and ``from_robot`` are :class:`FaultChannel` objects seeded from
    ``seed`` (int or str for reproducible runs).  The driver calls :meth:`apply` when
    a :class:`LinkFaults` arrives and :meth:`expire` from its tick (or at
    :meth:`next_event_s`).
    """

    __slots__ = ("to_robot", "from_robot", "faults", "expires_s")

    def __init__(self, faults=CLEAR_LINK, seed=None, now_s=0.0):
        if seed is None:
            seeds = (None, None)  # type: tuple[str | None, str | None]
        else:
            seeds = ("%r/to_robot" % (seed,), "%r/from_robot" % (seed,))
        self.to_robot = FaultChannel(CLEAR, seeds[0])
        self.from_robot = FaultChannel(CLEAR, seeds[1])
        self.faults = CLEAR_LINK
        self.expires_s = None
        self.apply(faults, now_s)

    def channel(self, direction):
        if direction == TO_ROBOT:
            return self.to_robot
        if direction == FROM_ROBOT:
            return self.from_robot
        raise ValueError("direction must be 'to_robot' or 'from_robot', got %r" % (direction,))

    def apply(self, faults, now_s):
        """Put ``faults`` in force at ``now_s`` (its ``for_s`` counts from ``now_s``)."""
        if not isinstance(faults, LinkFaults):
            raise TypeError("expected LinkFaults, got %s" % (type(faults).__name__,))
        self.faults = faults
        self.expires_s = None if faults.for_s is None else now_s + faults.for_s
        self.to_robot.set_spec(faults.to_robot, now_s)
        self.from_robot.set_spec(faults.from_robot, now_s)

    def expire(self, now_s):
        """Clear a timed fault whose time is up; True if it did."""
        if self.expires_s is not None and now_s >= self.expires_s:
            self.apply(CLEAR_LINK, now_s)
            return True
        return False

    def next_event_s(self):
        """Earliest of the expiry and both channels' next deliveries, or None."""
        times = [
            t
            for t in (self.expires_s, self.to_robot.next_due_s(), self.from_robot.next_due_s())
            if t is not None
        ]
        return min(times) if times else None
