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

msgpack 0.4.x (Debian stretch, EV3 brick) through 1.x are supported; the unpack API is
selected once, by feature probing, in :func:`make_unpacker`.  The unpacker always runs
with hard size limits (``MAX_*`` below) and ``use_list=True``.

Brick-side module: Python 3.5 compatible, standard library plus msgpack.
"""

import functools
import math

import msgpack

from protocol.errors import ClusterspaceError, DecodeError
from protocol.keys import _ID_MATCH, ID_PATTERN
from protocol.messages import (
    MAX_FLAG_LEN,
    MAX_FLAGS,
    MAX_ROBOT_ENTRIES,
    MAX_ROBOT_LIST_LEN,
    MAX_SPEC_ENTRIES,
    MAX_SPEC_KEY_LEN,
    MAX_SPEC_STR_LEN,
    MAX_STATUS_DIMS,
    MAX_STATUS_ROBOTS,
    MAX_TEXT_LEN,
    SCHEMA_VERSION,
    SEQ_LIMIT,
    Cmd,
    Fault,
    Info,
    State,
    Status,
)

__all__ = [
    "MAX_FRAME_BYTES", "MAX_STR_BYTES", "MAX_BIN_BYTES", "MAX_EXT_BYTES",
    "MAX_ARRAY_LEN", "MAX_MAP_LEN", "MSGPACK_API",
    "EncodeError", "encode", "decode", "validate", "make_unpacker",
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


# --------------------------------------------------------------------------- msgpack API

_LIMITS = {
    "use_list": True,
    "max_str_len": MAX_STR_BYTES,
    "max_bin_len": MAX_BIN_BYTES,
    "max_ext_len": MAX_EXT_BYTES,
    "max_array_len": MAX_ARRAY_LEN,
    "max_map_len": MAX_MAP_LEN,
}

# Tried in order; the first keyword set the unpackb accepts (and that yields str keys)
# wins.  0.4.x knows neither ``raw`` nor ``strict_map_key``; ``raw`` exists from 0.5.2,
# ``strict_map_key`` from 0.6.1; ``encoding`` was removed in 1.0.
_API_CANDIDATES = (
    ("raw+strict_map_key", {"raw": False, "strict_map_key": True}),
    ("raw", {"raw": False}),
    ("encoding", {"encoding": "utf-8"}),
)
_PROBE_FRAME = b"\x81\xa1k\x91\xa1v"  # {"k": ["v"]}


def make_unpacker(unpackb):
    """Select the keyword API of a msgpack ``unpackb`` function by probing it.

    Returns ``(api_name, unpack)`` where ``unpack(data)`` calls ``unpackb`` with the
    size limits, ``use_list=True`` and UTF-8 strings.  Raises ``ImportError`` if no
    known keyword set is accepted (a msgpack without the ``max_*_len`` limits is
    refused rather than run unsafely).
    """
    for name, extra in _API_CANDIDATES:
        kwargs = dict(_LIMITS)
        kwargs.update(extra)
        try:
            probe = unpackb(_PROBE_FRAME, **kwargs)
        except TypeError:
            continue
        if probe == {"k": ["v"]}:
            return name, functools.partial(unpackb, **kwargs)
    raise ImportError("protocol.codec: msgpack %r has no supported unpackb API "
                      "(need 0.4.x or newer with max_*_len limits)"
                      % (getattr(msgpack, "version", None),))


MSGPACK_API, _unpack = make_unpacker(msgpack.unpackb)
_packb = functools.partial(msgpack.packb, use_bin_type=True)


# ------------------------------------------------------------------------ field checks
# Every check takes (field_name, value) and returns the normalized value (floats as
# float, sequences as list) or raises DecodeError naming the field.  They are shared by
# encode (errors re-raised as EncodeError) and decode.

_isfinite = math.isfinite
_SCALAR_TYPES = (str, int, float, bool, type(None))


def _show(v):
    """Short description of a bad value for an error message (never recursive)."""
    if isinstance(v, _SCALAR_TYPES):
        text = repr(v)
        return text if len(text) <= 40 else text[:37] + "..."
    return type(v).__name__


def _bad(field, text):
    raise DecodeError("field %r: %s" % (field, text), field)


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
        _bad(field, "expected a finite number, got %s" % _show(v))
    return r


def _positive(field, v):
    r = _number(v)
    if r is None or not r > 0.0:
        _bad(field, "expected a finite number > 0, got %s" % _show(v))
    return r


def _vector(field, v, n):
    if not isinstance(v, (list, tuple)):
        _bad(field, "expected %d numbers, got %s" % (n, _show(v)))
    if len(v) != n:
        _bad(field, "expected %d numbers, got %d" % (n, len(v)))
    out = []
    for i, x in enumerate(v):
        r = _number(x)
        if r is None:
            _bad(field, "expected %d numbers, item %d is %s" % (n, i, _show(x)))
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
            _bad(field, "expected finite numbers, item %d is %s" % (i, _show(x)))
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
            _bad(field, "item %d: expected a string of 1..%d characters, got %s"
                 % (i, max_len, _show(s)))
        out.append(str(s))
    return out


def _id(field, v):
    if type(v) is not str or _ID_MATCH(v) is None:
        _bad(field, "invalid id %s: must match %s" % (_show(v), ID_PATTERN))
    return v


def _int_range(field, v, lo):
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v < SEQ_LIMIT:
        _bad(field, "expected an int in [%d, 2**63), got %s" % (lo, _show(v)))
    return int(v)


def _scalar(v):
    """``(True, normalized)`` if ``v`` is None, bool, str, int or finite float."""
    if v is None or v is True or v is False:
        return True, v
    if isinstance(v, str):
        return True, str(v)
    if isinstance(v, int):
        if -SEQ_LIMIT <= v < 2 * SEQ_LIMIT:  # what msgpack can carry (int64 / uint64)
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
            _bad(field, "keys must be strings of 1..%d characters, got %s"
                 % (MAX_SPEC_KEY_LEN, _show(key)))
        ok, value = _scalar(value)
        if not ok or (isinstance(value, str) and len(value) > MAX_SPEC_STR_LEN):
            _bad(field, "entry %r: expected a finite number, bool, None or a string of "
                        "at most %d characters" % (key, MAX_SPEC_STR_LEN))
        out[str(key)] = value
    return out


def _robot_map(field, rid, v):
    if not isinstance(v, dict):
        _bad(field, "entry %r: expected a map, got %s" % (rid, _show(v)))
    if len(v) > MAX_ROBOT_ENTRIES:
        _bad(field, "entry %r: expected at most %d entries, got %d"
             % (rid, MAX_ROBOT_ENTRIES, len(v)))
    out = {}
    for key, value in v.items():
        if not isinstance(key, str) or not 0 < len(key) <= MAX_SPEC_KEY_LEN:
            _bad(field, "entry %r: keys must be strings of 1..%d characters, got %s"
                 % (rid, MAX_SPEC_KEY_LEN, _show(key)))
        if isinstance(value, (list, tuple)):
            if len(value) > MAX_ROBOT_LIST_LEN:
                _bad(field, "entry %r.%s: expected at most %d items"
                     % (rid, key, MAX_ROBOT_LIST_LEN))
            items = []
            for item in value:
                ok, item = _scalar(item)
                if not ok:
                    _bad(field, "entry %r.%s: list items must be finite numbers, bools, "
                                "strings or None" % (rid, key))
                items.append(item)
            value = items
        else:
            ok, value = _scalar(value)
            if not ok:
                _bad(field, "entry %r.%s: expected a finite number, bool, string, None "
                            "or a list of those" % (rid, key))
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


def _vec3(field, v):
    return _vector(field, v, 3)


def _vec2(field, v):
    return _vector(field, v, 2)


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


_COMMON = (("id", _id), ("seq", _seq), ("t", _finite))

# kind -> (class, ((field, check), ...) in namedtuple order, cross-field check or None)
_SCHEMAS = {
    "state": (State, _COMMON + (
        ("pose", _vec3), ("twist", _vec2), ("wheel_speeds", _vec2),
        ("cmd_seq", _cmd_seq), ("flags", _flags)), None),
    "cmd": (Cmd, _COMMON + (("twist", _vec2), ("ttl_s", _positive)), None),
    "info": (Info, _COMMON + (
        ("backend", _short_text), ("version", _short_text),
        ("wheel_radius_m", _positive), ("wheel_separation_m", _positive),
        ("max_wheel_speed_radps", _positive), ("fault", _spec)), None),
    "fault": (Fault, _COMMON + (("spec", _spec),), None),
    "status": (Status, _COMMON + (
        ("mode", _short_text), ("names", _names), ("cluster", _dims),
        ("reference", _dims), ("error", _dims), ("robots", _robots)), _check_status),
}
_BY_CLASS = dict((schema[0], (kind, schema)) for kind, schema in _SCHEMAS.items())
_MISSING = object()


# ------------------------------------------------------------------------- public API

def _validated(msg):
    """``(kind, normalized field list)``; raises TypeError / DecodeError."""
    entry = _BY_CLASS.get(type(msg))
    if entry is None:
        raise TypeError("expected a protocol message (State, Cmd, Info, Fault, Status), "
                        "got %s" % type(msg).__name__)
    kind, (_cls, fields, post) = entry
    args = [check(name, value) for (name, check), value in zip(fields, msg)]
    if post is not None:
        post(args)
    return kind, fields, args


def validate(msg):
    """Return a normalized copy of ``msg`` (floats, lists) or raise :class:`EncodeError`."""
    try:
        _kind, _fields, args = _validated(msg)
    except DecodeError as exc:
        raise EncodeError("invalid %s message: %s" % (type(msg).__name__, exc),
                          exc.field) from None
    return type(msg)(*args)


def encode(msg):
    """Validate ``msg`` and encode it into one msgpack frame (bytes).

    Raises :class:`EncodeError` (``ValueError``) naming the field if the message is
    invalid or the frame would exceed ``MAX_FRAME_BYTES``; ``TypeError`` if ``msg`` is
    not one of the message types.
    """
    try:
        kind, fields, args = _validated(msg)
    except DecodeError as exc:
        raise EncodeError("invalid %s message: %s" % (type(msg).__name__, exc),
                          exc.field) from None
    frame = {"v": SCHEMA_VERSION, "kind": kind}
    for (name, _check), value in zip(fields, args):
        frame[name] = value
    try:
        data = _packb(frame)
    except Exception as exc:  # validated input should always pack; map anything else
        raise EncodeError("cannot pack %s message: %s" % (kind, exc)) from exc
    if len(data) > MAX_FRAME_BYTES:
        raise EncodeError("%s frame of %d bytes exceeds MAX_FRAME_BYTES=%d"
                          % (kind, len(data), MAX_FRAME_BYTES))
    return data


def decode(data, expected_kind=None, max_frame_bytes=MAX_FRAME_BYTES):
    """Decode and validate one frame; return a message of the kind it declares.

    ``data`` is bytes, bytearray or memoryview of at most ``max_frame_bytes`` bytes.
    With ``expected_kind`` (one of :data:`~protocol.messages.KINDS`) a frame of any other
    kind is rejected.  Raises only :class:`~protocol.errors.DecodeError`.
    """
    if isinstance(data, (bytes, bytearray)):
        size = len(data)
    elif isinstance(data, memoryview):
        size = data.nbytes
    else:
        raise DecodeError("frame: expected bytes, got %s" % type(data).__name__)
    if size > max_frame_bytes:
        raise DecodeError("frame: %d bytes exceeds the limit of %d"
                          % (size, max_frame_bytes))
    try:
        obj = _unpack(data)
    except Exception as exc:
        text = str(exc)
        if len(text) > 80:
            text = text[:77] + "..."
        raise DecodeError("frame: not valid msgpack (%s: %s)"
                          % (type(exc).__name__, text)) from exc
    if type(obj) is not dict:
        raise DecodeError("frame: expected a msgpack map, got %s" % type(obj).__name__)

    version = obj.get("v", _MISSING)
    if version is _MISSING:
        raise DecodeError("field 'v': missing", "v")
    if type(version) is not int or version != SCHEMA_VERSION:
        raise DecodeError("field 'v': unsupported schema version %s (expected %d)"
                          % (_show(version), SCHEMA_VERSION), "v")
    kind = obj.get("kind", _MISSING)
    if kind is _MISSING:
        raise DecodeError("field 'kind': missing", "kind")
    schema = _SCHEMAS.get(kind) if type(kind) is str else None
    if schema is None:
        raise DecodeError("field 'kind': unknown kind %s" % _show(kind), "kind")
    if expected_kind is not None and kind != expected_kind:
        raise DecodeError("field 'kind': expected %r, got %r" % (expected_kind, kind),
                          "kind")

    cls, fields, post = schema
    try:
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
    return cls(*args)
