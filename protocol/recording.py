"""Record clusterspace traffic to an MCAP file that Foxglove Studio can open, and read it back.

File layout (one MCAP file per recording, written by :class:`McapRecorder`):

* **Topics** are the zenoh key expressions of the live system, built with
  :mod:`protocol.keys` so they match it exactly::

      cs/<cluster>/robot/<id>/state     State  (odometry, agent -> all)
      cs/<cluster>/robot/<id>/truth     State  (sim ground truth; pose = true pose)
      cs/<cluster>/robot/<id>/cmd       Cmd
      cs/<cluster>/robot/<id>/info      Info   (the reply of the info queryable)
      cs/<cluster>/robot/<id>/fault     Fault
      cs/<cluster>/status               Status

  plus two recorder-only topics that do not exist on the network:
  ``cs/<cluster>/rejected`` (one record per frame that was not recorded, with the reason)
  and ``cs/<cluster>/events`` (liveliness, fault and mode changes reported by the host).
  A topic's channel is registered the first time it is used, with channel metadata
  ``cluster``, ``channel`` and (robot topics) ``robot``.
* **Encodings**: every message is one UTF-8 JSON object (message encoding ``"json"``).
  A protocol message is its decoded namedtuple as a map of its field names plus
  ``"kind"`` (``"state"``, ``"cmd"``, ...) and the kind's optional fields
  (``codec.OPTIONAL_DEFAULTS``: a command's ``state_seq``), values as on the wire (SI
  units, see ``docs/protocol.md``).  A rejection is ``{"kind": "rejected", "channel", "robot",
  "reason", "error", "size_bytes"}``; an event is ``{"kind": "event", "name", "robot",
  "data"}``.
* **Schemas**: schema encoding ``"jsonschema"``, one schema per message kind named after
  the kind (``title`` = kind), generated from the message fields, plus ``"rejected"`` and
  ``"event"``.  All seven are registered when the file is created.
* **Time base**: ``log_time`` and ``publish_time`` are the recorder's clock ``t_s``
  (seconds, never negative) as integer nanoseconds, exactly as given.  Which clock it is
  is the recorder's ``time_base`` (see :data:`TIME_BASES`), named in the metadata:

  - ``"recorder"`` (default; ``cluster sim run --record``): any monotonic or virtual
    clock, e.g. simulated seconds from 0; *not* Unix time;
  - ``"unix"`` (``cluster record`` of a live cluster): Unix time (s since 1970-01-01
    UTC) of the recording host when the frame arrived there, so Foxglove shows wall
    time.  The senders' own clocks stay in each message's ``t`` field.

  Both are read the same way; tools that plot time axes should use times relative to
  the first record.  Messages may be written out of time order; readers sort by
  ``log_time``.  The MCAP ``sequence`` is a per-topic write counter (the message's own
  ``seq`` is in the JSON).
* File-level metadata record ``"clusterspace"``: ``cluster``, ``schema_version``,
  ``clock`` (the time base: ``"recorder"`` or ``"unix"``; files written before it existed
  lack it and use ``"recorder"``) and ``time_base`` (a sentence saying the same).
  Chunks are zstd-compressed; a recording is complete only after
  :meth:`McapRecorder.close` (a crashed recorder leaves a file without summary, which
  :func:`read_recording` refuses; ``mcap recover`` can salvage its complete chunks).

:func:`read_recording` returns the records of such a file as :class:`RecordedMessage`
tuples in time order, for tests, plots and ``cluster plot``; :func:`read_metadata` its
``"clusterspace"`` metadata.

Host-side module (Python >= 3.10; needs the ``mcap`` package), not for the EV3 brick.
"""

from __future__ import annotations

import json
import math
import os
import threading
from dataclasses import dataclass
from typing import Any

from mcap.reader import make_reader
from mcap.writer import Writer

from protocol import codec, keys
from protocol.errors import DecodeError, InvalidIdError
from protocol.link import CMD, FAULT, INFO, STATE, STATUS, TRUTH
from protocol.messages import MESSAGE_TYPES, SCHEMA_VERSION

__all__ = [
    "MESSAGE_ENCODING",
    "SCHEMA_ENCODING",
    "EVENTS_TOPIC_SUFFIX",
    "REJECTED_TOPIC_SUFFIX",
    "CHANNEL_KINDS",
    "SCHEMAS",
    "TIME_BASES",
    "McapRecorder",
    "RecordedMessage",
    "read_metadata",
    "read_recording",
    "message_schema",
]

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
#: ``cs/<cluster>`` + this: frames that were not recorded (recorder-only topic).
REJECTED_TOPIC_SUFFIX = "/rejected"
#: ``cs/<cluster>`` + this: host events (recorder-only topic).
EVENTS_TOPIC_SUFFIX = "/events"
REJECTED_KIND = "rejected"
EVENT_KIND = "event"
#: Metadata record name of the file-level clusterspace metadata.
METADATA_NAME = "clusterspace"

#: time base -> the ``time_base`` sentence written into the metadata (see the module doc).
TIME_BASES = {
    "recorder": "log_time = recorder clock t_s * 1e9 (ns), not Unix time",
    "unix": "log_time = Unix time t_s * 1e9 (ns, UTC) of the recording host at arrival",
}

#: Robot channel -> the message kind its frames carry (``truth`` carries ``state`` frames).
ROBOT_CHANNEL_KINDS = {STATE: "state", TRUTH: "state", CMD: "cmd", INFO: "info", FAULT: "fault"}
#: Every recordable channel -> kind; ``status`` is the only cluster-level one.
CHANNEL_KINDS = dict(ROBOT_CHANNEL_KINDS, **{STATUS: "status"})

_NS_PER_S = 1_000_000_000
_SEQUENCE_MOD = 2**32  # the MCAP message ``sequence`` is a uint32
_TIME_LIMIT_NS = 2**64  # MCAP times are uint64 nanoseconds

# ------------------------------------------------------------------------ JSON schemas

_NUMBER = {"type": "number"}
_SCALAR = {"type": ["number", "boolean", "string", "null"]}


def _vector(n, description):
    return {
        "type": "array",
        "items": _NUMBER,
        "minItems": n,
        "maxItems": n,
        "description": description,
    }


def _numbers(description):
    return {"type": "array", "items": _NUMBER, "description": description}


def _text(description):
    return {"type": "string", "description": description}


def _positive(description):
    return {"type": "number", "exclusiveMinimum": 0, "description": description}


_SPEC = {
    "type": "object",
    "additionalProperties": _SCALAR,
    "description": "fault spec: key -> number, bool, str or null; {} = no fault",
}

_COMMON_FIELDS = {
    "id": {
        "type": "string",
        "pattern": "^" + keys.ID_PATTERN + "$",
        "description": "sender id (robot id; status: coordinator id)",
    },
    "seq": {"type": "integer", "minimum": 0, "description": "per-sender, per-kind counter"},
    "t": {"type": "number", "description": "sender's monotonic clock (s)"},
}

# kind -> field -> JSON schema of the field (common fields above).  Every field of every
# message type must be listed: building SCHEMAS fails at import time otherwise.
_KIND_FIELDS = {
    "state": {
        "pose": _vector(3, "[x_m, y_m, theta_rad] odometry pose (m, m, rad), REP-103"),
        "twist": _vector(2, "[v_mps, w_radps] measured forward speed (m/s), yaw rate (rad/s)"),
        "wheel_speeds": _vector(2, "[left_radps, right_radps] measured wheel speeds (rad/s)"),
        "cmd_seq": {
            "type": "integer",
            "minimum": -1,
            "description": "seq of the last applied command, -1 if none",
        },
        "flags": {
            "type": "array",
            "items": {"type": "string"},
            "description": 'state flags, e.g. "watchdog", "saturated"',
        },
    },
    "cmd": {
        "id": _text("id of the robot the command is for"),
        "twist": _vector(2, "[v_mps, w_radps] commanded forward speed (m/s), yaw rate (rad/s)"),
        "ttl_s": _positive("validity after local receive time (s)"),
    },
    "info": {
        "backend": _text('hardware backend, e.g. "ev3dev", "sim"'),
        "version": _text("agent software version"),
        "wheel_radius_m": _positive("wheel radius (m)"),
        "wheel_separation_m": _positive("track width (m)"),
        "max_wheel_speed_radps": _positive("wheel speed limit (rad/s)"),
        "fault": _SPEC,
    },
    "fault": {
        "id": _text("id of the robot whose link gets the fault"),
        "spec": _SPEC,
    },
    "status": {
        "id": _text("coordinator id"),
        "mode": _text('e.g. "waiting", "running", "degraded", "stopped"'),
        "names": {
            "type": "array",
            "items": {"type": "string"},
            "description": "names of the cluster-space variables",
        },
        "cluster": _numbers("cluster state, one per name (m or rad)"),
        "reference": _numbers("cluster reference, one per name (m or rad)"),
        "error": _numbers("tracking error, one per name (m or rad)"),
        "robots": {
            "type": "object",
            "additionalProperties": {
                "type": "object",
                "additionalProperties": {
                    "type": ["number", "boolean", "string", "null", "array"],
                    "items": _SCALAR,
                },
            },
            "description": "robot id -> per-robot status map",
        },
    },
    "formation_request": {
        "id": _text("operator name"),
        "set": {
            "type": "object",
            "additionalProperties": _NUMBER,
            "description": "variable name -> its new final value (m or rad); {} = show",
        },
        "over_s": {"type": "number", "minimum": 0, "description": "duration of the change (s)"},
    },
    "formation_reply": {
        "id": _text("coordinator id"),
        "seq": {"type": "integer", "minimum": 0, "description": "seq of the request answered"},
        "ok": {"type": "boolean", "description": "the change was accepted"},
        "reason": _text("why it was refused, empty when ok"),
        "mode": _text("coordinator mode"),
        "names": {
            "type": "array",
            "items": {"type": "string"},
            "description": "names of the cluster's pose and shape variables",
        },
        "reference": _numbers("reference now, one per name (m or rad)"),
        "targets": _numbers("values when the transitions end, one per name (m or rad)"),
        "members": {
            "type": "array",
            "items": {"type": "string"},
            "description": "robot ids of the formation in slot order",
        },
        "time_scale": {"type": "number", "minimum": 0, "description": "reference time scale"},
    },
}


#: Optional fields (codec.OPTIONAL_DEFAULTS) per kind: recorded with the value the frame
#: carried, or the default a frame without one means; not required by the schema (older
#: recordings lack them).
_OPTIONAL_FIELDS = {
    "cmd": {
        "state_seq": {
            "type": "integer",
            "minimum": -1,
            "description": "seq of the robot's state the command was computed from, -1 if "
            "unknown (the agent times the loop with it)",
        },
        "epoch": {
            "type": "integer",
            "minimum": -1,
            "description": "the coordinator's start time, microseconds: orders its "
            "incarnations (-1: an older coordinator that sends none)",
        },
    },
    "status": {
        "time_scale": {
            "type": ["number", "null"],
            "exclusiveMinimum": 0,
            "description": "how fast the reference's clock runs against the coordinator's, "
            "in (0, 1] (time scaling; absent or null: an older coordinator)",
        },
    },
    "info": {
        "body_radius_m": {
            "type": ["number", "null"],
            "exclusiveMinimum": 0,
            "description": "radius of the disc round the axle that holds the robot, m "
            "(the safety filter's; absent or null: not reported)",
        },
        "fault_seq": {
            "type": "integer",
            "minimum": -1,
            "description": "seq of the fault frame whose spec is in fault (a tool confirms "
            "its own request by it); -1: none applied, or an older agent",
        },
    },
}


def _object_schema(kind, description, properties, optional=None):
    props = {"kind": {"type": "string", "const": kind, "description": "record kind"}}
    props.update(properties)
    required = list(props)
    props.update(optional or {})
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": kind,
        "description": description,
        "type": "object",
        "properties": props,
        "required": required,
    }


def message_schema(kind: str) -> dict:
    """The JSON schema (a dict) of protocol message ``kind`` (one of ``messages.KINDS``).

    Properties are ``"kind"`` and the message's fields in namedtuple order, all required,
    then the kind's optional fields (not required).  Raises ``KeyError`` for an unknown kind
    or a field (optional ones included) without a schema entry.
    """
    cls = MESSAGE_TYPES[kind]
    own = _KIND_FIELDS[kind]
    fields = {}
    for name in cls._fields:
        fields[name] = own[name] if name in own else _COMMON_FIELDS[name]
    summary = (cls.__doc__ or kind).strip().splitlines()[0]
    optional = _OPTIONAL_FIELDS.get(kind, {})
    if set(optional) != set(codec.OPTIONAL_DEFAULTS.get(kind, {})):
        raise KeyError("%s: optional fields %s need a schema entry" % (kind, sorted(optional)))
    return _object_schema(kind, f"clusterspace v{SCHEMA_VERSION} {summary}", fields, optional)


_NULLABLE_TEXT = {"type": ["string", "null"]}

#: Schema name -> JSON schema, for every record kind the recorder writes.
SCHEMAS = {kind: message_schema(kind) for kind in MESSAGE_TYPES}
SCHEMAS[REJECTED_KIND] = _object_schema(
    REJECTED_KIND,
    "a frame that was not recorded (bad frame or bad key)",
    {
        "channel": dict(_NULLABLE_TEXT, description="channel the frame came on"),
        "robot": dict(_NULLABLE_TEXT, description="robot id of its key, null for status"),
        "reason": _text('"decode", "wrong_id", "channel" or "robot_id"'),
        "error": _text("what was wrong"),
        "size_bytes": {"type": ["integer", "null"], "description": "frame size (bytes)"},
    },
)
SCHEMAS[EVENT_KIND] = _object_schema(
    EVENT_KIND,
    "host event: liveliness, fault or mode change",
    {
        "name": _text('event name, e.g. "alive", "mode"'),
        "robot": dict(_NULLABLE_TEXT, description="robot concerned, null for the cluster"),
        "data": {"type": "object", "description": "event details"},
    },
)


def _dumps(obj):
    return json.dumps(obj, separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode(
        "utf-8"
    )


def _time_ns(t_s):
    """``t_s`` (s, finite, >= 0) as integer nanoseconds; ValueError otherwise."""
    if isinstance(t_s, bool) or not isinstance(t_s, (int, float)):
        raise TypeError(f"t_s: expected a number of seconds, got {type(t_s).__name__}")
    if not math.isfinite(t_s) or t_s < 0:
        raise ValueError(f"t_s: expected finite seconds >= 0, got {t_s!r}")
    t_ns = round(t_s * _NS_PER_S)
    if t_ns >= _TIME_LIMIT_NS:
        raise ValueError(f"t_s: {t_s!r} s does not fit MCAP's uint64 nanoseconds")
    return t_ns


# --------------------------------------------------------------------------- recorder


class McapRecorder:
    """Writes the traffic of one cluster to the MCAP file ``path`` (see the module doc).

    ``path`` (str or path-like) is created or truncated; an unwritable path raises the
    builtin ``OSError`` of ``open`` unchanged.  ``cluster`` is the cluster id (invalid:
    :class:`~protocol.errors.InvalidIdError`, before the file is touched).

    ``time_base`` is ``"recorder"`` (default: ``t_s`` is any monotonic or virtual clock)
    or ``"unix"`` (``t_s`` is Unix time, for live recordings); it only changes what the
    metadata says, never how times are written.  Another value raises ``ValueError``
    before the file is touched.

    Counters: ``messages`` (protocol messages written), ``events`` (events written),
    ``rejected`` (reason -> number of frames not recorded; reasons ``"decode"``,
    ``"wrong_id"``, ``"channel"``, ``"robot_id"`` as in the runtimes) and ``topics``
    (topic -> records written on it, including the events and rejected topics).

    Safe to call from several threads (one lock); use as a context manager or call
    :meth:`close`, without which the file is incomplete.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        cluster: str = keys.DEFAULT_CLUSTER,
        time_base: str = "recorder",
    ):
        self.cluster = keys.validate_id(cluster, "cluster id")
        if time_base not in TIME_BASES:
            raise ValueError(
                f"time_base: expected one of {', '.join(TIME_BASES)}, got {time_base!r}"
            )
        self.time_base = time_base
        self.path = os.fspath(path)
        self.messages = 0
        self.events = 0
        self.rejected: dict[str, int] = {}
        self.topics: dict[str, int] = {}
        self._prefix = keys.cluster_prefix(self.cluster)
        self._channels: dict[str, int] = {}  # topic -> channel id
        self._sequence: dict[int, int] = {}  # channel id -> next MCAP sequence
        self._lock = threading.Lock()
        self._closed = False
        self._stream = open(self.path, "wb")  # OSError propagates unchanged
        try:
            self._writer = Writer(self._stream)
            self._writer.start(profile="", library="clusterspace protocol.recording")
            self._schema_ids = {
                name: self._writer.register_schema(
                    name=name, encoding=SCHEMA_ENCODING, data=_dumps(schema)
                )
                for name, schema in SCHEMAS.items()
            }
            self._writer.add_metadata(
                METADATA_NAME,
                {
                    "cluster": self.cluster,
                    "schema_version": str(SCHEMA_VERSION),
                    "clock": time_base,
                    "time_base": TIME_BASES[time_base],
                },
            )
        except BaseException:
            self._stream.close()
            raise

    # -- writing ----------------------------------------------------------------
    def _channel_id(self, topic, schema_name, metadata):
        channel_id = self._channels.get(topic)
        if channel_id is None:
            channel_id = self._writer.register_channel(
                topic=topic,
                message_encoding=MESSAGE_ENCODING,
                schema_id=self._schema_ids[schema_name],
                metadata=metadata,
            )
            self._channels[topic] = channel_id
            self._sequence[channel_id] = 0
        return channel_id

    def _write(self, topic, schema_name, metadata, t_ns, obj):
        channel_id = self._channel_id(topic, schema_name, metadata)
        sequence = self._sequence[channel_id]
        self._sequence[channel_id] = (sequence + 1) % _SEQUENCE_MOD
        self._writer.add_message(
            channel_id=channel_id,
            log_time=t_ns,
            data=_dumps(obj),
            publish_time=t_ns,
            sequence=sequence,
        )
        self.topics[topic] = self.topics.get(topic, 0) + 1

    def _check_open(self):
        if self._closed:
            raise ValueError(f"McapRecorder({self.path!r}) is closed")

    def _reject(self, t_ns, robot_id, channel, reason, error, payload):
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        size = len(payload) if isinstance(payload, (bytes, bytearray)) else None
        if isinstance(payload, memoryview):
            size = payload.nbytes
        record = {
            "kind": REJECTED_KIND,
            "channel": channel if isinstance(channel, str) else _show(channel),
            "robot": robot_id if isinstance(robot_id, str) or robot_id is None else _show(robot_id),
            "reason": reason,
            "error": error,
            "size_bytes": size,
        }
        self._write(
            self._prefix + REJECTED_TOPIC_SUFFIX,
            REJECTED_KIND,
            {"cluster": self.cluster, "channel": "rejected"},
            t_ns,
            record,
        )

    def frame(self, t_s: float, robot_id: str | None, channel: str, payload: bytes) -> bool:
        """Record one received frame; return True if it was written as a message.

        ``t_s`` (s): recorder clock, becomes log/publish time (ns).  ``robot_id``: the
        robot of the key the frame came on, ``None`` for the cluster-level ``status``.
        ``channel``: one of ``state``, ``truth``, ``cmd``, ``info``, ``fault`` (robot)
        or ``status`` (cluster).  ``payload``: the msgpack frame (bytes).

        A frame that does not decode as the channel's kind, whose ``id`` differs from
        the key's robot (robot channels), or that comes on an unknown channel or robot id
        is not written as a message: it is counted in :attr:`rejected` and described on
        ``cs/<cluster>/rejected``; the method then returns False.  Only a bad ``t_s``
        (TypeError/ValueError) or a closed recorder (ValueError) raise.
        """
        t_ns = _time_ns(t_s)
        with self._lock:
            self._check_open()
            kind = CHANNEL_KINDS.get(channel) if isinstance(channel, str) else None
            if kind is None or (robot_id is None) != (channel == STATUS):
                where = "cluster-level" if robot_id is None else "robot"
                self._reject(
                    t_ns,
                    robot_id,
                    channel,
                    "channel",
                    f"not a recordable {where} channel: {_show(channel)}",
                    payload,
                )
                return False
            if robot_id is None:
                topic = keys.status_key(self.cluster)
                metadata = {"cluster": self.cluster, "channel": channel}
            else:
                try:
                    topic = keys.robot_key(self.cluster, robot_id, channel)
                except InvalidIdError as exc:
                    self._reject(t_ns, robot_id, channel, "robot_id", str(exc), payload)
                    return False
                metadata = {"cluster": self.cluster, "channel": channel, "robot": robot_id}
            extras: dict[str, Any] = {}
            try:
                msg = codec.decode(payload, expected_kind=kind, extras=extras)
            except DecodeError as exc:
                self._reject(t_ns, robot_id, channel, "decode", str(exc), payload)
                return False
            if robot_id is not None and msg.id != robot_id:
                error = f"{kind} on the key of {robot_id} names {msg.id!r}"
                self._reject(t_ns, robot_id, channel, "wrong_id", error, payload)
                return False
            record = {"kind": kind}
            record.update(zip(msg._fields, msg))
            record.update(extras)
            self._write(topic, kind, metadata, t_ns, record)
            self.messages += 1
            return True

    def event(
        self, t_s: float, name: str, data: dict | None = None, robot_id: str | None = None
    ) -> None:
        """Write a host event on ``cs/<cluster>/events``.

        ``t_s`` (s): recorder clock.  ``name`` (non-empty str): e.g. ``"alive"``,
        ``"fault"``, ``"mode"``.  ``data``: a JSON-serializable dict (finite numbers),
        ``{}`` if None.  ``robot_id``: the robot concerned, None for the cluster.
        Raises TypeError/ValueError for bad arguments (nothing is written then) and
        ValueError if the recorder is closed.
        """
        t_ns = _time_ns(t_s)
        if not isinstance(name, str) or not name:
            raise ValueError(f"event name: expected a non-empty str, got {name!r}")
        if robot_id is not None:
            keys.validate_id(robot_id)
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise TypeError(f"event data: expected a dict, got {type(data).__name__}")
        record = {"kind": EVENT_KIND, "name": name, "robot": robot_id, "data": data}
        try:
            _dumps(record)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"event {name!r}: data is not JSON-serializable: {exc}") from exc
        with self._lock:
            self._check_open()
            self._write(
                self._prefix + EVENTS_TOPIC_SUFFIX,
                EVENT_KIND,
                {"cluster": self.cluster, "channel": "events"},
                t_ns,
                record,
            )
            self.events += 1

    # -- closing ----------------------------------------------------------------
    def close(self) -> None:
        """Write the MCAP summary and footer and close the file (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._stream.close()

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run."""
        return self._closed

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return (
            f"McapRecorder({self.path!r}, cluster={self.cluster!r}, "
            f"time_base={self.time_base!r}, {state}, "
            f"messages={self.messages}, rejected={sum(self.rejected.values())})"
        )


def _show(value):
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


# ---------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class RecordedMessage:
    """One record of a recording.

    * ``t_s`` (float, s): log time (the recorder clock).
    * ``topic`` (str): e.g. ``cs/demo/robot/r1/state``.
    * ``kind`` (str): ``"state"``, ``"cmd"``, ``"info"``, ``"fault"``, ``"status"``,
      ``"rejected"`` or ``"event"`` (``truth`` topics carry ``"state"``).
    * ``robot_id`` (str or None): the robot of the topic (rejections and events: the
      robot they name), None for cluster-level records.
    * ``data`` (dict): the JSON object as written, including ``"kind"``.
    """

    t_s: float
    topic: str
    kind: str
    robot_id: str | None
    data: dict[str, Any]


# Smallest possible MCAP file: magic, footer record (1 + 8 + 20 bytes), magic.
_MIN_MCAP_BYTES = 8 + 29 + 8
_MAGIC = b"\x89MCAP0\r\n"


def read_recording(path: str | os.PathLike) -> list[RecordedMessage]:
    """Read every record of the MCAP file ``path``; return them in log-time order.

    A file that cannot be opened or read raises the builtin ``OSError`` unchanged; a file
    that is not a complete MCAP recording of JSON messages (not MCAP, truncated,
    unfinished, corrupt, or a message that is not a JSON object) raises
    :class:`~protocol.errors.DecodeError` naming the file, with the parser's exception
    as ``__cause__``.
    """
    return _checked(path, _read)


def read_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The ``"clusterspace"`` metadata of the MCAP recording ``path`` as a dict of str.

    Keys as written by :class:`McapRecorder` (``cluster``, ``schema_version``,
    ``time_base`` and, since it exists, ``clock``); a file without that record gives
    ``{}``.  Errors exactly as :func:`read_recording`.
    """
    return _checked(path, _read_metadata)


def _checked(path, read):
    """Open ``path`` and return ``read(stream)``, mapping a damaged file to DecodeError."""
    path = os.fspath(path)
    with open(path, "rb") as stream:  # OSError propagates unchanged
        size = os.fstat(stream.fileno()).st_size
        try:
            if size < _MIN_MCAP_BYTES:
                raise DecodeError(f"{size} bytes is too short for an MCAP file")
            return read(stream)
        except OSError:
            raise  # a real I/O error, not a damaged file
        except Exception as exc:  # mcap, struct, json, zstd, lz4 ... errors: a bad file
            detail = str(exc) if isinstance(exc, DecodeError) else f"{type(exc).__name__}: {exc}"
            raise DecodeError(f"{path}: not a readable MCAP recording ({detail})") from exc


def _complete_reader(stream):
    head = stream.read(len(_MAGIC))
    stream.seek(-len(_MAGIC), os.SEEK_END)
    tail = stream.read(len(_MAGIC))
    stream.seek(0)
    if head == _MAGIC and tail != _MAGIC:
        raise DecodeError(
            "no footer: the recording was not closed or is truncated "
            "(`mcap recover` may salvage it)"
        )
    reader = make_reader(stream)
    if reader.get_summary() is None:
        raise DecodeError("MCAP file has no summary (recorder not closed?)")
    return reader


def _read_metadata(stream):
    reader = _complete_reader(stream)
    for record in reader.iter_metadata():
        if record.name == METADATA_NAME:
            return {str(k): str(v) for k, v in record.metadata.items()}
    return {}


def _read(stream):
    reader = _complete_reader(stream)
    out = []
    for schema, channel, message in reader.iter_messages(log_time_order=True):
        if channel.message_encoding != MESSAGE_ENCODING:
            raise DecodeError(
                f"topic {channel.topic!r}: message encoding "
                f"{channel.message_encoding!r}, expected {MESSAGE_ENCODING!r}"
            )
        data = json.loads(message.data.decode("utf-8"))
        if not isinstance(data, dict):
            raise DecodeError(f"topic {channel.topic!r}: message is not a JSON object")
        kind = data.get("kind")
        if not isinstance(kind, str):
            kind = schema.name if schema is not None else ""
        robot_id = channel.metadata.get("robot")
        if robot_id is None and kind in (REJECTED_KIND, EVENT_KIND):
            robot_id = data.get("robot") if isinstance(data.get("robot"), str) else None
        out.append(
            RecordedMessage(
                t_s=message.log_time / _NS_PER_S,
                topic=channel.topic,
                kind=kind,
                robot_id=robot_id,
                data=data,
            )
        )
    return out
