"""msgpack codec for the clusterspace wire messages, with strict validation.

A frame is one msgpack map: ``{"v": SCHEMA_VERSION, "kind": <kind>, <field>: <value>...}``.
Floats are float64, vectors are arrays, ids and texts are msgpack str (UTF-8).

* :func:`encode` validates the message first, so a sender can never put an invalid frame
  on the wire; an invalid message raises :class:`EncodeError` (a ``ValueError``) whose
  ``field`` names the offending field.  Passing something that is not a message raises
  ``TypeError``.
* :func:`decode` raises :class:`~protocol.errors.DecodeError` (a ``ValueError``) and
  nothing else, whatever the input bytes: ``.field`` names the offending field, or is
  ``None`` when the frame as a whole is bad (not bytes, too big, not msgpack, not a map).
  Unknown extra fields are ignored (additive schema evolution).
* Optional fields added after version 1 (``Cmd``'s ``state_seq``) are not namedtuple
  fields: ``encode(msg, extras={...})`` writes them (omitted when at their default),
  ``decode(data, extras={})`` fills the given dict with them (defaults for absent ones);
  see :data:`OPTIONAL_DEFAULTS` and :mod:`protocol.messages`.
* A number of the right type but outside its range -- NaN or +-inf anywhere, a ``seq``
  of 2**53 or more, a ``cmd_seq`` below -1, a twist, wheel speed or position beyond
  physical sense, a heading with ``|theta| > pi``, a ``ttl_s`` outside (0, 10] s, an
  ``Info`` geometry outside its bounds -- raises :class:`OutOfRangeError`, the
  ``DecodeError`` subclass that receivers count as ``out_of_range``.  The limits are
  the ``MAX_*`` constants of :mod:`protocol.messages` (table in its docstring).

Speed: every state, command and status goes through here, so messages of those kinds
whose values are all plain (exact floats, ints, strs, lists of floats) take a fast path
that gives the same result as the field checks in one call; anything else takes the
field checks (see "fast paths" below).  ``benchmarks/bench_codec.py`` times both calls.

msgpack 0.4.x (Debian stretch, EV3 brick) through 1.x are supported; the unpack API is
selected once, by feature probing, in :func:`make_unpacker`.  The unpacker always runs
with hard size limits (``MAX_*`` below) and ``use_list=True``.

Brick-side module: Python 3.5 compatible, standard library plus msgpack.
"""

import math
import operator

import msgpack

from protocol.errors import ClusterspaceError, DecodeError
from protocol.keys import _ID_MATCH, ID_PATTERN
from protocol.messages import (
    MAX_BODY_RADIUS_M,
    MAX_FLAG_LEN,
    MAX_FLAGS,
    MAX_FORMATION_ENTRIES,
    MAX_FORMATION_OVER_S,
    MAX_POSITION_M,
    MAX_REASON_LEN,
    MAX_ROBOT_ENTRIES,
    MAX_ROBOT_LIST_LEN,
    MAX_ROBOT_STR_LEN,
    MAX_SPEC_ENTRIES,
    MAX_SPEC_KEY_LEN,
    MAX_SPEC_STR_LEN,
    MAX_SPEED_MPS,
    MAX_STATUS_DIMS,
    MAX_STATUS_ROBOTS,
    MAX_TEXT_LEN,
    MAX_TIME_SCALE,
    MAX_TTL_S,
    MAX_WHEEL_RADIUS_M,
    MAX_WHEEL_SEPARATION_M,
    MAX_WHEEL_SPEED_RADPS,
    MAX_YAW_RATE_RADPS,
    SCHEMA_VERSION,
    SEQ_LIMIT,
    Cmd,
    Fault,
    FormationReply,
    FormationRequest,
    Info,
    State,
    Status,
)

__all__ = [
    "MAX_FRAME_BYTES",
    "MAX_STR_BYTES",
    "MAX_BIN_BYTES",
    "MAX_EXT_BYTES",
    "MAX_ARRAY_LEN",
    "MAX_MAP_LEN",
    "MSGPACK_API",
    "EncodeError",
    "OutOfRangeError",
    "encode",
    "decode",
    "validate",
    "make_unpacker",
    "OPTIONAL_DEFAULTS",
]

#: Default largest accepted frame (bytes); ``encode`` never produces a bigger one.
MAX_FRAME_BYTES = 65536
#: Unpacker limits: longest msgpack str / bin / ext payload (bytes), longest array / map.
MAX_STR_BYTES = 1024
MAX_BIN_BYTES = 1024
MAX_EXT_BYTES = 1024
MAX_ARRAY_LEN = 1024
MAX_MAP_LEN = 1024


class EncodeError(ClusterspaceError, ValueError):
    """A message given to :func:`encode`/:func:`validate` is invalid (message names the field)."""

    def __init__(self, message, field=None):
        super(EncodeError, self).__init__(message)
        self.field = field


class OutOfRangeError(DecodeError):
    """A field holds a number of the right type outside its range (NaN and +-inf
    included), or an int ``seq`` / ``cmd_seq`` outside ``[0 or -1, 2**53)``.

    A :class:`~protocol.errors.DecodeError` (``.field`` names the field), so everything
    that catches DecodeError catches it; receivers count it as ``out_of_range``.
    """


# --------------------------------------------------------------------------- msgpack API

_LIMITS = {
    "use_list": True,
    "max_str_len": MAX_STR_BYTES,
    "max_bin_len": MAX_BIN_BYTES,
    "max_ext_len": MAX_EXT_BYTES,
    "max_array_len": MAX_ARRAY_LEN,
    "max_map_len": MAX_MAP_LEN,
}


# One ``unpack(data)`` per keyword API, each calling ``unpackb`` with ``_LIMITS`` plus the
# API's keywords spelled out: keywords written at the call site reach msgpack's C
# ``unpackb`` far more cheaply than the keyword dict of ``functools.partial(unpackb,
# **kwargs)`` (about a sixth of the unpack time of a small frame).


def _bind_raw_strict_map_key(unpackb):
    def unpack(data):
        return unpackb(
            data,
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_str_len=MAX_STR_BYTES,
            max_bin_len=MAX_BIN_BYTES,
            max_ext_len=MAX_EXT_BYTES,
            max_array_len=MAX_ARRAY_LEN,
            max_map_len=MAX_MAP_LEN,
        )

    return unpack


def _bind_raw(unpackb):
    def unpack(data):
        return unpackb(
            data,
            raw=False,
            use_list=True,
            max_str_len=MAX_STR_BYTES,
            max_bin_len=MAX_BIN_BYTES,
            max_ext_len=MAX_EXT_BYTES,
            max_array_len=MAX_ARRAY_LEN,
            max_map_len=MAX_MAP_LEN,
        )

    return unpack


def _bind_encoding(unpackb):
    def unpack(data):
        return unpackb(
            data,
            encoding="utf-8",
            use_list=True,
            max_str_len=MAX_STR_BYTES,
            max_bin_len=MAX_BIN_BYTES,
            max_ext_len=MAX_EXT_BYTES,
            max_array_len=MAX_ARRAY_LEN,
            max_map_len=MAX_MAP_LEN,
        )

    return unpack


# Tried in order; the first keyword set the unpackb accepts (and that yields str keys)
# wins.  0.4.x knows neither ``raw`` nor ``strict_map_key``; ``raw`` exists from 0.5.2,
# ``strict_map_key`` from 0.6.1; ``encoding`` was removed in 1.0.  Each entry is
# (name, keywords besides _LIMITS, binder passing exactly _LIMITS and those keywords).
_API_CANDIDATES = (
    ("raw+strict_map_key", {"raw": False, "strict_map_key": True}, _bind_raw_strict_map_key),
    ("raw", {"raw": False}, _bind_raw),
    ("encoding", {"encoding": "utf-8"}, _bind_encoding),
)
_PROBE_FRAME = b"\x81\xa1k\x91\xa1v"  # {"k": ["v"]}


def make_unpacker(unpackb):
    """Select the keyword API of a msgpack ``unpackb`` function by probing it.

    Returns ``(api_name, unpack)`` where ``unpack(data)`` calls ``unpackb`` with the
    size limits, ``use_list=True`` and UTF-8 strings.  Raises ``ImportError`` if no
    known keyword set is accepted (a msgpack without the ``max_*_len`` limits is
    refused rather than run unsafely).
    """
    for name, extra, bind in _API_CANDIDATES:
        kwargs = dict(_LIMITS, **extra)
        try:
            probe = unpackb(_PROBE_FRAME, **kwargs)
        except TypeError:
            continue
        if probe == {"k": ["v"]}:
            return name, bind(unpackb)
    raise ImportError(
        "protocol.codec: msgpack %r has no supported unpackb API "
        "(need 0.4.x or newer with max_*_len limits)" % (getattr(msgpack, "version", None),)
    )


MSGPACK_API, _unpack = make_unpacker(msgpack.unpackb)

# ``msgpack.packb`` makes a new Packer, with a large internal buffer, on every call,
# which costs about as much as the packing itself.  _packb reuses Packers: ``pack`` with
# the default ``autoreset`` returns the bytes and clears the buffer, exactly like
# ``packb``.  One Packer must not serve two calls at once, so each call takes one out of
# this list and puts it back when done (``list.pop`` and ``append`` are atomic): threads
# and re-entrant calls never share one.  A Packer whose ``pack`` raised is not put back
# (msgpack < 0.5.2 keeps the partial output in its buffer).
_idle_packers = []
_MAX_IDLE_PACKERS = 4


def _packb(obj):
    """``msgpack.packb(obj, use_bin_type=True)`` with a reused Packer."""
    try:
        packer = _idle_packers.pop()
    except IndexError:
        packer = msgpack.Packer(use_bin_type=True)
    data = packer.pack(obj)
    if len(_idle_packers) < _MAX_IDLE_PACKERS:
        _idle_packers.append(packer)
    return data


# ------------------------------------------------------------------------ field checks
# Every check takes (field_name, value) and returns the normalized value (floats as
# float, sequences as list) or raises DecodeError naming the field.  They are shared by
# encode (errors re-raised as EncodeError) and decode.

_isfinite = math.isfinite
_SCALAR_TYPES = (str, int, float, bool, type(None))
_PI = math.pi
_INT_MIN = -(2**63)  # the ints msgpack can carry (int64 and uint64)
_INT_END = 2**64


def _show(v):
    """Short description of a bad value for an error message (never recursive)."""
    if isinstance(v, _SCALAR_TYPES):
        text = repr(v)
        return text if len(text) <= 40 else text[:37] + "..."
    return type(v).__name__


def _bad(field, text):
    raise DecodeError("field %r: %s" % (field, text), field)


def _out(field, text):
    raise OutOfRangeError("field %r: %s" % (field, text), field)


def _is_number_type(v):
    """True for an int (not bool) or float, finite or not: a value of the right type."""
    return isinstance(v, float) or (isinstance(v, int) and not isinstance(v, bool))


def _bad_number(field, text, v):
    """Reject ``v`` for a number field: OutOfRangeError if it is a number (of the right
    type but outside the range, NaN, +-inf), else DecodeError."""
    if _is_number_type(v):
        _out(field, text)
    _bad(field, text)


def _number(v):
    """``v`` as a finite float, or None if it is not a finite int/float (bool is not)."""
    if isinstance(v, float):
        return float(v) if _isfinite(v) else None
    if isinstance(v, int) and not isinstance(v, bool):
        try:
            return float(v)
        except OverflowError:
            return None
    return None


def _finite(field, v):
    r = _number(v)
    if r is None:
        _bad_number(field, "expected a finite number, got %s" % _show(v), v)
    return r


def _positive_upto(limit, unit):
    """A check of a number in ``(0, limit]`` (``unit`` for the message)."""

    def check(field, v):
        r = _number(v)
        if r is None or not 0.0 < r <= limit:
            _bad_number(
                field,
                "expected a finite number > 0 and <= %g %s, got %s" % (limit, unit, _show(v)),
                v,
            )
        return r

    return check


def _vector(field, v, n, limits=None, units=None):
    """``v`` as a list of ``n`` floats; item ``i`` within ``[-limits[i], limits[i]]``
    (``units[i]`` for the message) when ``limits`` is given."""
    if not isinstance(v, (list, tuple)):
        _bad(field, "expected %d numbers, got %s" % (n, _show(v)))
    if len(v) != n:
        _bad(field, "expected %d numbers, got %d" % (n, len(v)))
    out = []
    for i, x in enumerate(v):
        r = _number(x)
        if r is None:
            _bad_number(field, "expected %d finite numbers, item %d is %s" % (n, i, _show(x)), x)
        if limits is not None and not -limits[i] <= r <= limits[i]:
            _out(
                field,
                "item %d is %s, outside [-%g, %g] %s"
                % (i, _show(x), limits[i], limits[i], units[i]),
            )
        out.append(r)
    return out


def _floats(field, v, max_len):
    if not isinstance(v, (list, tuple)):
        _bad(field, "expected a list of numbers, got %s" % _show(v))
    if len(v) > max_len:
        _bad(field, "expected at most %d numbers, got %d" % (max_len, len(v)))
    out = []
    for i, x in enumerate(v):
        r = _number(x)
        if r is None:
            _bad_number(field, "expected finite numbers, item %d is %s" % (i, _show(x)), x)
        out.append(r)
    return out


def _text(field, v, max_len):
    if not isinstance(v, str):
        _bad(field, "expected a string, got %s" % _show(v))
    if not 0 < len(v) <= max_len:
        _bad(field, "expected 1..%d characters, got %d" % (max_len, len(v)))
    return str(v)


def _texts(field, v, max_items, max_len):
    if not isinstance(v, (list, tuple)):
        _bad(field, "expected a list of strings, got %s" % _show(v))
    if len(v) > max_items:
        _bad(field, "expected at most %d strings, got %d" % (max_items, len(v)))
    out = []
    for i, s in enumerate(v):
        if not isinstance(s, str) or not 0 < len(s) <= max_len:
            _bad(
                field,
                "item %d: expected a string of 1..%d characters, got %s" % (i, max_len, _show(s)),
            )
        out.append(str(s))
    return out


def _id(field, v):
    if type(v) is not str or _ID_MATCH(v) is None:
        _bad(field, "invalid id %s: must match %s" % (_show(v), ID_PATTERN))
    return v


def _int_range(field, v, lo):
    if not isinstance(v, int) or isinstance(v, bool):
        _bad(field, "expected an int in [%d, 2**53), got %s" % (lo, _show(v)))
    if not lo <= v < SEQ_LIMIT:
        _out(field, "expected an int in [%d, 2**53), got %s" % (lo, _show(v)))
    return int(v)


def _scalar(v):
    """``(True, normalized)`` if ``v`` is None, bool, str, int or finite float."""
    if v is None or v is True or v is False:
        return True, v
    if isinstance(v, str):
        return True, str(v)
    if isinstance(v, int):
        if _INT_MIN <= v < _INT_END:  # what msgpack can carry (int64 / uint64)
            return True, int(v)
        return False, None
    if isinstance(v, float) and _isfinite(v):
        return True, float(v)
    return False, None


def _spec(field, v):
    if not isinstance(v, dict):
        _bad(field, "expected a map, got %s" % _show(v))
    if len(v) > MAX_SPEC_ENTRIES:
        _bad(field, "expected at most %d entries, got %d" % (MAX_SPEC_ENTRIES, len(v)))
    out = {}
    for key, value in v.items():
        if not isinstance(key, str) or not 0 < len(key) <= MAX_SPEC_KEY_LEN:
            _bad(
                field,
                "keys must be strings of 1..%d characters, got %s" % (MAX_SPEC_KEY_LEN, _show(key)),
            )
        ok, value = _scalar(value)
        if not ok or (isinstance(value, str) and len(value) > MAX_SPEC_STR_LEN):
            _bad(
                field,
                "entry %r: expected a finite number, bool, None or a string of "
                "at most %d characters" % (key, MAX_SPEC_STR_LEN),
            )
        out[str(key)] = value
    return out


def _robot_map(field, rid, v):
    if not isinstance(v, dict):
        _bad(field, "entry %r: expected a map, got %s" % (rid, _show(v)))
    if len(v) > MAX_ROBOT_ENTRIES:
        _bad(
            field,
            "entry %r: expected at most %d entries, got %d" % (rid, MAX_ROBOT_ENTRIES, len(v)),
        )
    out = {}
    for key, value in v.items():
        if not isinstance(key, str) or not 0 < len(key) <= MAX_SPEC_KEY_LEN:
            _bad(
                field,
                "entry %r: keys must be strings of 1..%d characters, got %s"
                % (rid, MAX_SPEC_KEY_LEN, _show(key)),
            )
        if isinstance(value, (list, tuple)):
            if len(value) > MAX_ROBOT_LIST_LEN:
                _bad(
                    field, "entry %r.%s: expected at most %d items" % (rid, key, MAX_ROBOT_LIST_LEN)
                )
            items = []
            for item in value:
                ok, item = _scalar(item)
                if not ok or (isinstance(item, str) and len(item) > MAX_ROBOT_STR_LEN):
                    _bad(
                        field,
                        "entry %r.%s: list items must be finite numbers, bools, "
                        "strings of at most %d characters or None" % (rid, key, MAX_ROBOT_STR_LEN),
                    )
                items.append(item)
            value = items
        else:
            ok, value = _scalar(value)
            if not ok or (isinstance(value, str) and len(value) > MAX_ROBOT_STR_LEN):
                _bad(
                    field,
                    "entry %r.%s: expected a finite number, bool, string of at "
                    "most %d characters, None or a list of those" % (rid, key, MAX_ROBOT_STR_LEN),
                )
        out[str(key)] = value
    return out


def _robots(field, v):
    if not isinstance(v, dict):
        _bad(field, "expected a map of robot id to map, got %s" % _show(v))
    if len(v) > MAX_STATUS_ROBOTS:
        _bad(field, "expected at most %d robots, got %d" % (MAX_STATUS_ROBOTS, len(v)))
    out = {}
    for rid, value in v.items():
        if type(rid) is not str or _ID_MATCH(rid) is None:
            _bad(field, "invalid robot id %s: must match %s" % (_show(rid), ID_PATTERN))
        out[rid] = _robot_map(field, rid, value)
    return out


def _flags(field, v):
    return _texts(field, v, MAX_FLAGS, MAX_FLAG_LEN)


def _seq(field, v):
    return _int_range(field, v, 0)


def _cmd_seq(field, v):
    return _int_range(field, v, -1)


_POSE_LIMITS = (MAX_POSITION_M, MAX_POSITION_M, _PI)
_POSE_UNITS = ("m", "m", "rad")
_TWIST_LIMITS = (MAX_SPEED_MPS, MAX_YAW_RATE_RADPS)
_TWIST_UNITS = ("m/s", "rad/s")
_WHEEL_LIMITS = (MAX_WHEEL_SPEED_RADPS, MAX_WHEEL_SPEED_RADPS)
_WHEEL_UNITS = ("rad/s", "rad/s")


def _pose(field, v):
    return _vector(field, v, 3, _POSE_LIMITS, _POSE_UNITS)


def _twist(field, v):
    return _vector(field, v, 2, _TWIST_LIMITS, _TWIST_UNITS)


def _wheel_speeds(field, v):
    return _vector(field, v, 2, _WHEEL_LIMITS, _WHEEL_UNITS)


_ttl = _positive_upto(MAX_TTL_S, "s")
_wheel_radius = _positive_upto(MAX_WHEEL_RADIUS_M, "m")
_body_radius = _positive_upto(MAX_BODY_RADIUS_M, "m")
_wheel_separation = _positive_upto(MAX_WHEEL_SEPARATION_M, "m")
_wheel_speed_limit = _positive_upto(MAX_WHEEL_SPEED_RADPS, "rad/s")


def _short_text(field, v):
    return _text(field, v, MAX_TEXT_LEN)


def _names(field, v):
    return _texts(field, v, MAX_STATUS_DIMS, MAX_TEXT_LEN)


def _dims(field, v):
    return _floats(field, v, MAX_STATUS_DIMS)


def _check_status(args):
    n = len(args[4])  # names
    for index, name in ((5, "cluster"), (6, "reference"), (7, "error")):
        if len(args[index]) != n:
            _bad(name, "expected %d numbers (one per name), got %d" % (n, len(args[index])))


def _formation_set(field, v):
    """``FormationRequest.set``: name (1..64 characters) -> finite number, as floats."""
    if not isinstance(v, dict):
        _bad(field, "expected a map of variable name to number, got %s" % _show(v))
    if len(v) > MAX_FORMATION_ENTRIES:
        _bad(field, "expected at most %d entries, got %d" % (MAX_FORMATION_ENTRIES, len(v)))
    out = {}
    for key, value in v.items():
        if not isinstance(key, str) or not 0 < len(key) <= MAX_TEXT_LEN:
            _bad(
                field,
                "names must be strings of 1..%d characters, got %s" % (MAX_TEXT_LEN, _show(key)),
            )
        r = _number(value)
        if r is None:
            _bad_number(
                field, "entry %r: expected a finite number, got %s" % (key, _show(value)), value
            )
        out[str(key)] = r
    return out


def _upto(limit, unit):
    """A check of a number in ``[0, limit]`` (``unit`` for the message)."""

    def check(field, v):
        r = _number(v)
        if r is None or not 0.0 <= r <= limit:
            _bad_number(
                field,
                "expected a finite number >= 0 and <= %g%s, got %s" % (limit, unit, _show(v)),
                v,
            )
        return r

    return check


_over_s = _upto(MAX_FORMATION_OVER_S, " s")
_formation_time_scale = _upto(MAX_TIME_SCALE, "")


def _bool(field, v):
    if v is not True and v is not False:
        _bad(field, "expected true or false, got %s" % _show(v))
    return v


def _reason(field, v):
    if not isinstance(v, str):
        _bad(field, "expected a string, got %s" % _show(v))
    if len(v) > MAX_REASON_LEN:
        _bad(field, "expected at most %d characters, got %d" % (MAX_REASON_LEN, len(v)))
    return str(v)


def _members(field, v):
    if not isinstance(v, (list, tuple)):
        _bad(field, "expected a list of robot ids, got %s" % _show(v))
    if len(v) > MAX_STATUS_ROBOTS:
        _bad(field, "expected at most %d robot ids, got %d" % (MAX_STATUS_ROBOTS, len(v)))
    for i, rid in enumerate(v):
        if type(rid) is not str or _ID_MATCH(rid) is None:
            _bad(field, "item %d: invalid robot id %s: must match %s" % (i, _show(rid), ID_PATTERN))
    return [str(rid) for rid in v]


def _check_formation_reply(args):
    n = len(args[6])  # names
    for index, name in ((7, "reference"), (8, "targets")):
        if len(args[index]) != n:
            _bad(name, "expected %d numbers (one per name), got %d" % (n, len(args[index])))


_COMMON = (("id", _id), ("seq", _seq), ("t", _finite))


def _schema(cls, fields, post) -> tuple:
    """One entry of :data:`_SCHEMAS`: ``(cls, fields, post)`` as given.  Declared ``tuple``
    so that a type checker does not join the five message classes into their metaclass."""
    return cls, fields, post


# kind -> (class, ((field, check), ...) in namedtuple order, cross-field check or None)
_SCHEMAS = {
    "state": _schema(
        State,
        _COMMON
        + (
            ("pose", _pose),
            ("twist", _twist),
            ("wheel_speeds", _wheel_speeds),
            ("cmd_seq", _cmd_seq),
            ("flags", _flags),
        ),
        None,
    ),
    "cmd": _schema(Cmd, _COMMON + (("twist", _twist), ("ttl_s", _ttl)), None),
    "info": _schema(
        Info,
        _COMMON
        + (
            ("backend", _short_text),
            ("version", _short_text),
            ("wheel_radius_m", _wheel_radius),
            ("wheel_separation_m", _wheel_separation),
            ("max_wheel_speed_radps", _wheel_speed_limit),
            ("fault", _spec),
        ),
        None,
    ),
    "fault": _schema(Fault, _COMMON + (("spec", _spec),), None),
    "status": _schema(
        Status,
        _COMMON
        + (
            ("mode", _short_text),
            ("names", _names),
            ("cluster", _dims),
            ("reference", _dims),
            ("error", _dims),
            ("robots", _robots),
        ),
        _check_status,
    ),
    "formation_request": _schema(
        FormationRequest, _COMMON + (("set", _formation_set), ("over_s", _over_s)), None
    ),
    "formation_reply": _schema(
        FormationReply,
        _COMMON
        + (
            ("ok", _bool),
            ("reason", _reason),
            ("mode", _short_text),
            ("names", _names),
            ("reference", _dims),
            ("targets", _dims),
            ("members", _members),
            ("time_scale", _formation_time_scale),
        ),
        _check_formation_reply,
    ),
}
_MISSING = object()


def _plain_cmd_seq(v):
    return type(v) is int and -1 <= v < SEQ_LIMIT


# kind -> ((field, check, default, plain), ...): optional fields added to a kind after schema
# version 1 (additive evolution, docs/protocol.md section 5).  They are not fields of the
# message's namedtuple (whose fields every frame must carry): ``encode(msg, extras=...)``
# writes them, ``decode(data, extras=...)`` reads them, and a frame without one decodes
# with its default.  A present one must be valid (a new decoder understands it); an old
# decoder ignores it like any unknown field.
def _plain_body_radius(v):
    return type(v) is float and 0.0 < v <= MAX_BODY_RADIUS_M


def _plain_time_scale(v):
    return type(v) is float and 0.0 < v <= 1.0


_time_scale = _positive_upto(1.0, "(a fraction)")

_OPTIONAL = {
    # state_seq: the newest state the command was computed from; epoch: the coordinator's
    # start time (microseconds), which orders its incarnations (docs/protocol.md)
    "cmd": (
        ("state_seq", _cmd_seq, -1, _plain_cmd_seq),
        ("epoch", _cmd_seq, -1, _plain_cmd_seq),
    ),
    # the robot's body radius (the safety filter's); None: not reported (an older agent)
    # fault_seq: the seq of the fault frame whose spec is in ``fault`` (the tool's
    # confirmation is of *its* request); -1: none applied since start (or an older agent)
    "info": (
        ("body_radius_m", _body_radius, None, _plain_body_radius),
        ("fault_seq", _cmd_seq, -1, _plain_cmd_seq),
    ),
    # how fast the reference's clock runs against the coordinator's, in (0, 1] (time
    # scaling, docs/formations.md); None: not reported (an older coordinator)
    "status": (("time_scale", _time_scale, None, _plain_time_scale),),
}
_OPTIONAL_BY_NAME = dict(
    (kind, dict((entry[0], entry[1:]) for entry in fields)) for kind, fields in _OPTIONAL.items()
)
#: kind -> {optional field: the value a frame without it means}
OPTIONAL_DEFAULTS = dict(
    (kind, dict((entry[0], entry[2]) for entry in fields)) for kind, fields in _OPTIONAL.items()
)


# ------------------------------------------------------------------------- fast paths
# encode and decode run for every state, command and status, and nearly every such
# message is plain: exact floats, ints and strs, lists of exact floats.  For these hot
# kinds a "plain" function takes all field values (in namedtuple order) and returns the
# normalized field values if every value is plain and valid, or None otherwise, in one
# call and without building error messages.  On None the general checks above run as
# before: they alone decide what else to accept (ints for floats, tuples, numpy scalars,
# str subclasses...) and word the error.  So a plain function must accept a subset of
# what the checks accept, with the same result, and trust nothing but exact built-in
# types: ``type(x) is float`` is False for bool, int and subclasses such as
# numpy.float64, ``type(x) is int`` is False for bool.  The fast-path tests in
# tests/protocol/test_codec.py run edge cases through both paths and compare.
#
# ``copy``: encode passes True and gets new lists and maps, copied before they are
# checked, so that what it packs is exactly what was checked (as with the general
# checks).  decode passes False and gets ``values`` itself back: the lists and maps of
# a freshly unpacked frame belong to nobody else.

# Ids that matched _ID_MATCH, so that a known id costs a set lookup instead of the
# regex.  Bounded: once full, new ids are only matched (a flood of ids cannot grow it).
_known_ids = set()
_MAX_KNOWN_IDS = 1024


def _new_id(s):
    """True if the str ``s`` is a valid id; remembers it while there is room."""
    if _ID_MATCH(s) is None:
        return False
    if len(_known_ids) < _MAX_KNOWN_IDS:
        _known_ids.add(s)
    return True


def _plain_floats(v, n, copy):
    """``v`` (a copy if ``copy``) if it is a list of ``n`` exact finite floats, else None."""
    if type(v) is not list or len(v) != n:
        return None
    if copy:
        v = v[:]
    for x in v:
        if type(x) is not float or not _isfinite(x):
            return None
    return v


def _plain_texts(v, max_items, max_len, copy):
    """``v`` (a copy if ``copy``) if it is a list of at most ``max_items`` exact strs of
    1..``max_len`` characters, else None."""
    if type(v) is not list or len(v) > max_items:
        return None
    if copy:
        v = v[:]
    for s in v:
        if type(s) is not str or not 0 < len(s) <= max_len:
            return None
    return v


def _plain_robots(v, copy):
    """``v`` (a copy if ``copy``) if it is a ``Status.robots`` map with valid robot ids
    and plain entries (what :func:`_robots` accepts, of exact types), else None."""
    if type(v) is not dict or len(v) > MAX_STATUS_ROBOTS:
        return None
    out = {} if copy else v
    for rid, entry in v.items():
        if (
            type(rid) is not str
            or not (rid in _known_ids or _new_id(rid))
            or type(entry) is not dict
            or len(entry) > MAX_ROBOT_ENTRIES
        ):
            return None
        if copy:
            entry = out[rid] = entry.copy()
        for key, value in entry.items():
            if type(key) is not str or not 0 < len(key) <= MAX_SPEC_KEY_LEN:
                return None
            t = type(value)
            if t is float:
                if not _isfinite(value):
                    return None
            elif t is int:
                if not _INT_MIN <= value < _INT_END:
                    return None
            elif t is str:
                if len(value) > MAX_ROBOT_STR_LEN:
                    return None
            elif t is list:
                if len(value) > MAX_ROBOT_LIST_LEN:
                    return None
                if copy:  # (replacing the value of a key while iterating is allowed)
                    value = entry[key] = value[:]
                for item in value:  # the same tests as for a value
                    t = type(item)
                    if t is float:
                        if not _isfinite(item):
                            return None
                    elif t is int:
                        if not _INT_MIN <= item < _INT_END:
                            return None
                    elif t is str:
                        if len(item) > MAX_ROBOT_STR_LEN:
                            return None
                    elif not (t is bool or item is None):
                        return None
            elif not (t is bool or value is None):
                return None
    return out


def _plain_state(values, copy):
    rid, seq, t, pose, twist, wheel_speeds, cmd_seq, flags = values
    if not (
        type(rid) is str
        and (rid in _known_ids or _new_id(rid))
        and type(seq) is int
        and 0 <= seq < SEQ_LIMIT
        and type(t) is float
        and _isfinite(t)
        and type(cmd_seq) is int
        and -1 <= cmd_seq < SEQ_LIMIT
        and type(pose) is list
        and len(pose) == 3
        and type(twist) is list
        and len(twist) == 2
        and type(wheel_speeds) is list
        and len(wheel_speeds) == 2
        and type(flags) is list
        and len(flags) <= MAX_FLAGS
    ):
        return None
    x, y, theta = pose
    v, w = twist
    left, right = wheel_speeds
    # the range comparisons are False for NaN and cover +-inf: no isfinite needed
    if not (
        type(x) is float
        and type(y) is float
        and type(theta) is float
        and type(v) is float
        and type(w) is float
        and type(left) is float
        and type(right) is float
        and -MAX_POSITION_M <= x <= MAX_POSITION_M
        and -MAX_POSITION_M <= y <= MAX_POSITION_M
        and -_PI <= theta <= _PI
        and -MAX_SPEED_MPS <= v <= MAX_SPEED_MPS
        and -MAX_YAW_RATE_RADPS <= w <= MAX_YAW_RATE_RADPS
        and -MAX_WHEEL_SPEED_RADPS <= left <= MAX_WHEEL_SPEED_RADPS
        and -MAX_WHEEL_SPEED_RADPS <= right <= MAX_WHEEL_SPEED_RADPS
    ):
        return None
    if copy:
        flags = flags[:]
    for flag in flags:
        if type(flag) is not str or not 0 < len(flag) <= MAX_FLAG_LEN:
            return None
    if copy:
        return (rid, seq, t, [x, y, theta], [v, w], [left, right], cmd_seq, flags)
    return values


def _plain_cmd(values, copy):
    rid, seq, t, twist, ttl_s = values
    if not (
        type(rid) is str
        and (rid in _known_ids or _new_id(rid))
        and type(seq) is int
        and 0 <= seq < SEQ_LIMIT
        and type(t) is float
        and _isfinite(t)
        and type(ttl_s) is float
        and 0.0 < ttl_s <= MAX_TTL_S
        and type(twist) is list
        and len(twist) == 2
    ):
        return None
    v, w = twist
    if not (
        type(v) is float
        and type(w) is float
        and -MAX_SPEED_MPS <= v <= MAX_SPEED_MPS
        and -MAX_YAW_RATE_RADPS <= w <= MAX_YAW_RATE_RADPS
    ):
        return None
    return (rid, seq, t, [v, w], ttl_s) if copy else values


def _plain_status(values, copy):
    rid, seq, t, mode, names, cluster, reference, error, robots = values
    if not (
        type(rid) is str
        and (rid in _known_ids or _new_id(rid))
        and type(seq) is int
        and 0 <= seq < SEQ_LIMIT
        and type(t) is float
        and _isfinite(t)
        and type(mode) is str
        and 0 < len(mode) <= MAX_TEXT_LEN
    ):
        return None
    names = _plain_texts(names, MAX_STATUS_DIMS, MAX_TEXT_LEN, copy)
    if names is None:
        return None
    n = len(names)  # one number per name (_check_status)
    cluster = _plain_floats(cluster, n, copy)
    reference = _plain_floats(reference, n, copy)
    error = _plain_floats(error, n, copy)
    robots = _plain_robots(robots, copy)
    if cluster is None or reference is None or error is None or robots is None:
        return None
    if copy:
        return (rid, seq, t, mode, names, cluster, reference, error, robots)
    return values


# The frame of a hot kind as one dict display, several times cheaper than filling it
# from the field names (_frame_of): "v", "kind", then the fields in namedtuple order.


def _state_frame(a):
    return {
        "v": SCHEMA_VERSION,
        "kind": "state",
        "id": a[0],
        "seq": a[1],
        "t": a[2],
        "pose": a[3],
        "twist": a[4],
        "wheel_speeds": a[5],
        "cmd_seq": a[6],
        "flags": a[7],
    }


def _cmd_frame(a):
    return {
        "v": SCHEMA_VERSION,
        "kind": "cmd",
        "id": a[0],
        "seq": a[1],
        "t": a[2],
        "twist": a[3],
        "ttl_s": a[4],
    }


def _status_frame(a):
    return {
        "v": SCHEMA_VERSION,
        "kind": "status",
        "id": a[0],
        "seq": a[1],
        "t": a[2],
        "mode": a[3],
        "names": a[4],
        "cluster": a[5],
        "reference": a[6],
        "error": a[7],
        "robots": a[8],
    }


def _frame_of(kind, names, args):
    """The frame of any kind: "v", "kind", then the fields in namedtuple order."""
    frame = {"v": SCHEMA_VERSION, "kind": kind}
    for name, value in zip(names, args):
        frame[name] = value
    return frame


def _hot(kind, plain, make_frame):
    """A ``_HOT`` entry for ``kind``."""
    schema = _SCHEMAS[kind]
    names = [name for name, _check in schema[1]]
    return schema, operator.itemgetter(*names), plain, make_frame


# kind -> (the schema ``plain`` mirrors, getter of the field values of a decoded map,
# plain, frame maker).  decode takes the fast path only while _SCHEMAS[kind] is still
# that schema (tests replace schemas to reach the general path).
_HOT = {
    "state": _hot("state", _plain_state, _state_frame),
    "cmd": _hot("cmd", _plain_cmd, _cmd_frame),
    "status": _hot("status", _plain_status, _status_frame),
}

# class -> (kind, field checks, field names, cross-field check or None,
#           plain or None, frame maker or None)
_BY_CLASS = dict(
    (
        cls,
        (kind, fields, tuple(name for name, _check in fields), post)
        + (_HOT[kind][2:] if kind in _HOT else (None, None)),
    )
    for kind, (cls, fields, post) in _SCHEMAS.items()
)

# Builds a message from its field list without the namedtuple's Python-level __new__
# (the schema guarantees the length): about half the cost of ``cls(*args)``.
_tuple_new = tuple.__new__


# ------------------------------------------------------------------------- public API


def _not_a_message(msg):
    return TypeError(
        "expected a protocol message (State, Cmd, Info, Fault, Status, FormationRequest, "
        "FormationReply), got %s" % type(msg).__name__
    )


def _checked(msg, fields, post):
    """The general path: the normalized field list of ``msg``; raises DecodeError."""
    args = [check(name, value) for (name, check), value in zip(fields, msg)]
    if post is not None:
        post(args)
    return args


def validate(msg):
    """Return a normalized copy of ``msg`` (floats, lists) or raise :class:`EncodeError`."""
    entry = _BY_CLASS.get(type(msg))
    if entry is None:
        raise _not_a_message(msg)
    try:
        args = _checked(msg, entry[1], entry[3])
    except DecodeError as exc:
        raise EncodeError("invalid %s message: %s" % (type(msg).__name__, exc), exc.field) from None
    return type(msg)(*args)


def _with_extras(kind, frame, extras):
    """``frame`` plus the optional fields ``extras`` (a dict) of ``kind``; a field equal
    to its default is left out (the frame is then the same as before the field existed)."""
    optional = _OPTIONAL_BY_NAME.get(kind, {})
    for name, value in extras.items():
        if name not in optional:
            raise EncodeError("%s has no optional field %r" % (kind, name), name)
        check, default, plain = optional[name]
        if value is None and default is None:
            continue  # "not given" (e.g. Info's body_radius_m of an older agent)
        if not plain(value):
            try:
                value = check(name, value)
            except DecodeError as exc:
                raise EncodeError("invalid %s extra field: %s" % (kind, exc), name) from None
        if value != default:
            frame[name] = value
    return frame


def encode(msg, extras=None):
    """Validate ``msg`` and encode it into one msgpack frame (bytes).

    ``extras`` (dict, optional): optional fields of the message's kind that are not
    namedtuple fields (:data:`OPTIONAL_DEFAULTS`, e.g. ``{"state_seq": 41}`` for a
    ``Cmd``); each is validated, and left out of the frame when it equals its default.

    Raises :class:`EncodeError` (``ValueError``) naming the field if the message is
    invalid or the frame would exceed ``MAX_FRAME_BYTES``; ``TypeError`` if ``msg`` is
    not one of the message types.
    """
    entry = _BY_CLASS.get(type(msg))
    if entry is None:
        raise _not_a_message(msg)
    kind, fields, names, post, plain, make_frame = entry
    args = None
    if plain is not None:
        try:
            args = plain(msg, True)
        except ValueError:  # too few or many values (made by tuple.__new__): general path
            args = None
    if args is not None:
        frame = make_frame(args)
    else:
        try:
            args = _checked(msg, fields, post)
        except DecodeError as exc:
            raise EncodeError(
                "invalid %s message: %s" % (type(msg).__name__, exc), exc.field
            ) from None
        frame = _frame_of(kind, names, args)
    if extras:
        frame = _with_extras(kind, frame, extras)
    try:
        data = _packb(frame)
    except Exception as exc:  # validated input should always pack; map anything else
        raise EncodeError("cannot pack %s message: %s" % (kind, exc)) from exc
    if len(data) > MAX_FRAME_BYTES:
        raise EncodeError(
            "%s frame of %d bytes exceeds MAX_FRAME_BYTES=%d" % (kind, len(data), MAX_FRAME_BYTES)
        )
    return data


def _take_optional(optional, obj, extras):
    """Check the optional fields of a decoded map ``obj``; fill ``extras`` if not None."""
    for name, check, default, plain in optional:
        value = obj.get(name, _MISSING)
        if value is _MISSING:
            value = default
        elif not plain(value):  # the general check words the error (or normalizes)
            value = check(name, value)
        if extras is not None:
            extras[name] = value


def decode(data, expected_kind=None, max_frame_bytes=MAX_FRAME_BYTES, extras=None):
    """Decode and validate one frame; return a message of the kind it declares.

    ``data`` is bytes, bytearray or memoryview of at most ``max_frame_bytes`` bytes.
    With ``expected_kind`` (one of :data:`~protocol.messages.KINDS`) a frame of any other
    kind is rejected.  ``extras`` (a dict, optional) receives the optional fields of the
    frame's kind (:data:`OPTIONAL_DEFAULTS`; the default for one the frame lacks); a
    present optional field is validated whether or not ``extras`` is given.
    Raises only :class:`~protocol.errors.DecodeError`.
    """
    if isinstance(data, (bytes, bytearray)):
        size = len(data)
    elif isinstance(data, memoryview):
        size = data.nbytes
    else:
        raise DecodeError("frame: expected bytes, got %s" % type(data).__name__)
    if size > max_frame_bytes:
        raise DecodeError("frame: %d bytes exceeds the limit of %d" % (size, max_frame_bytes))
    try:
        obj = _unpack(data)
    except Exception as exc:
        text = str(exc)
        if len(text) > 80:
            text = text[:77] + "..."
        raise DecodeError("frame: not valid msgpack (%s: %s)" % (type(exc).__name__, text)) from exc
    if type(obj) is not dict:
        raise DecodeError("frame: expected a msgpack map, got %s" % type(obj).__name__)

    version = obj.get("v", _MISSING)
    if version is _MISSING:
        raise DecodeError("field 'v': missing", "v")
    if type(version) is not int or version != SCHEMA_VERSION:
        raise DecodeError(
            "field 'v': unsupported schema version %s (expected %d)"
            % (_show(version), SCHEMA_VERSION),
            "v",
        )
    kind = obj.get("kind", _MISSING)
    if kind is _MISSING:
        raise DecodeError("field 'kind': missing", "kind")
    schema = _SCHEMAS.get(kind) if type(kind) is str else None
    if schema is None:
        raise DecodeError("field 'kind': unknown kind %s" % _show(kind), "kind")
    if expected_kind is not None and kind != expected_kind:
        raise DecodeError("field 'kind': expected %r, got %r" % (expected_kind, kind), "kind")

    cls, fields, post = schema
    try:
        optional = _OPTIONAL.get(kind)
        if optional is not None:
            _take_optional(optional, obj, extras)
        hot = _HOT.get(kind)
        if hot is not None and hot[0] is schema:  # (tests swap schemas to skip the fast path)
            try:
                values = hot[2](hot[1](obj), False)
            except KeyError:  # a field is missing: the general path names it
                values = None
            if values is not None:
                return _tuple_new(cls, values)
        args = []
        for name, check in fields:
            value = obj.get(name, _MISSING)
            if value is _MISSING:
                raise DecodeError("field %r: missing" % (name,), name)
            args.append(check(name, value))
        if post is not None:
            post(args)
    except DecodeError:
        raise
    except Exception as exc:  # defensive: a checker bug must not escape as another type
        raise DecodeError("frame: validation failed (%s)" % type(exc).__name__) from exc
    return _tuple_new(cls, args)
