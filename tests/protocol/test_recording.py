"""MCAP recording and reading back (protocol/recording.py), on real files under tmp_path."""

import json
import math
import re

import pytest
from mcap.reader import make_reader

from protocol import codec, keys
from protocol.errors import DecodeError, InvalidIdError
from protocol.link import CMD, FAULT, INFO, STATE, STATUS, TRUTH
from protocol.messages import KINDS, MESSAGE_TYPES, Cmd, Fault, Info, State, Status
from protocol.recording import (
    SCHEMAS,
    McapRecorder,
    RecordedMessage,
    message_schema,
    read_metadata,
    read_recording,
)

STATE_MSG = State(
    "r1", 41, 1234.5, [0.5, -0.25, 3.0], [0.1, 0.2], [1.5, -2.5], 40, ["watchdog", "saturated"]
)
TRUTH_MSG = State("r1", 41, 1234.5, [0.52, -0.24, 2.99], [0.1, 0.2], [1.5, -2.5], 40, [])
CMD_MSG = Cmd("r1", 7, 12.5, [0.1, -0.2], 0.2)
INFO_MSG = Info(
    "ev3-a",
    0,
    3.25,
    "ev3dev",
    "0.1.0",
    0.028,
    0.12,
    15.0,
    {"delay_s": 0.05, "loss_pct": 10, "burst": True, "mode": "ge", "seed": None},
)
FAULT_MSG = Fault("r2", 3, -5.0, {"partition": "rx", "rate_hz": 20.0})
STATUS_MSG = Status(
    "coord",
    99,
    77.0,
    "running",
    ["x_c", "y_c", "theta_c"],
    [1.0, 2.0, 0.5],
    [1.5, 2.0, 0.0],
    [0.5, 0.0, -0.5],
    {"r1": {"age_s": 0.02, "flags": ["watchdog"], "ok": True, "note": None}, "r2": {}},
)

# (t_s, robot_id, channel, message, expected topic); times look like a monotonic clock
# with sub-microsecond digits, so the ns conversion is exercised.
TRAFFIC = [
    (5400.000_123_4, "r1", STATE, STATE_MSG, keys.state_key("demo", "r1")),
    (5400.000_223_4, "r1", TRUTH, TRUTH_MSG, keys.truth_key("demo", "r1")),
    (5400.001_5, "r1", CMD, CMD_MSG, keys.cmd_key("demo", "r1")),
    (5400.002, "ev3-a", INFO, INFO_MSG, keys.info_key("demo", "ev3-a")),
    (5400.010_000_7, "r2", FAULT, FAULT_MSG, keys.fault_key("demo", "r2")),
    (5400.020_5, None, STATUS, STATUS_MSG, keys.status_key("demo")),
]


def as_record(msg, **extras):
    """What the recorder writes for ``msg``: its fields plus ``kind`` and the kind's optional
    fields (``extras``, else the value a frame without them means)."""
    record = {"kind": msg.KIND}
    record.update(zip(msg._fields, codec.validate(msg)))
    record.update(codec.OPTIONAL_DEFAULTS.get(msg.KIND, {}))
    record.update(extras)
    return record


def record_traffic(path, traffic=TRAFFIC, cluster="demo"):
    with McapRecorder(path, cluster=cluster) as rec:
        for t_s, robot_id, channel, msg, _topic in traffic:
            assert rec.frame(t_s, robot_id, channel, codec.encode(msg)) is True
    return rec


def raw_messages(path):
    """``[(schema, channel, message), ...]`` straight from the mcap reader."""
    with open(path, "rb") as stream:
        return list(make_reader(stream).iter_messages())


def summary(path):
    with open(path, "rb") as stream:
        return make_reader(stream).get_summary()


# ---------------------------------------------------------------- mini JSON schema check
# Just the keywords the recorder's schemas use (test_schema_keywords_are_all_checked
# guarantees that), so the records can be checked without a jsonschema dependency.

CHECKED_KEYWORDS = {
    "$schema",
    "title",
    "description",
    "type",
    "const",
    "properties",
    "required",
    "additionalProperties",
    "items",
    "minItems",
    "maxItems",
    "minimum",
    "exclusiveMinimum",
    "pattern",
}
JSON_TYPES = {"number", "integer", "string", "boolean", "null", "array", "object"}


def is_type(value, name):
    if name == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if name == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, {"string": str, "boolean": bool, "null": type(None),
                              "array": list, "object": dict}[name])  # fmt: skip


def schema_errors(schema, value, where="$"):
    """List of ways ``value`` violates ``schema`` (empty if it conforms)."""
    errors = []
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        if not any(is_type(value, t) for t in types):
            return [f"{where}: {value!r} is not {types}"]
    if "const" in schema and value != schema["const"]:
        errors.append(f"{where}: {value!r} != {schema['const']!r}")
    if "pattern" in schema and isinstance(value, str):
        if not re.search(schema["pattern"], value):
            errors.append(f"{where}: {value!r} does not match {schema['pattern']}")
    if is_type(value, "number"):
        if "minimum" in schema and value < schema["minimum"]:
            errors.append(f"{where}: {value} < {schema['minimum']}")
        if "exclusiveMinimum" in schema and value <= schema["exclusiveMinimum"]:
            errors.append(f"{where}: {value} <= {schema['exclusiveMinimum']}")
    if isinstance(value, dict):
        errors += [f"{where}: missing {k!r}" for k in schema.get("required", ()) if k not in value]
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties", True)
        for k, v in value.items():
            if k in props:
                errors += schema_errors(props[k], v, f"{where}.{k}")
            elif extra is False:
                errors.append(f"{where}: unexpected {k!r}")
            elif isinstance(extra, dict):
                errors += schema_errors(extra, v, f"{where}.{k}")
    if isinstance(value, list):
        if len(value) < schema.get("minItems", 0) or len(value) > schema.get("maxItems", 1e9):
            errors.append(f"{where}: wrong length {len(value)}")
        if "items" in schema:
            for i, item in enumerate(value):
                errors += schema_errors(schema["items"], item, f"{where}[{i}]")
    return errors


def all_keywords(schema):
    found = set()
    for key, value in schema.items():
        found.add(key)
        if key == "properties":
            for sub in value.values():
                found |= all_keywords(sub)
        elif isinstance(value, dict) and key != "const":
            found |= all_keywords(value)
    return found


# --------------------------------------------------------------------------- round trip


def test_round_trip_of_every_channel(tmp_path):
    path = tmp_path / "run.mcap"
    rec = record_traffic(path)
    assert rec.messages == len(TRAFFIC)
    assert rec.rejected == {}
    assert rec.closed

    records = read_recording(path)
    assert len(records) == len(TRAFFIC)
    for got, (t_s, robot_id, channel, msg, topic) in zip(records, TRAFFIC):
        assert isinstance(got, RecordedMessage)
        assert got.topic == topic
        assert got.topic.endswith("/" + channel)
        assert got.kind == msg.KIND  # truth frames are "state" messages
        assert got.robot_id == robot_id
        assert got.data == as_record(msg)
        assert abs(got.t_s - t_s) < 1e-6
    assert [r.topic for r in records if r.kind == "state"] == [
        "cs/demo/robot/r1/state",
        "cs/demo/robot/r1/truth",
    ]


def test_times_are_integer_nanoseconds_in_log_and_publish_time(tmp_path):
    path = tmp_path / "run.mcap"
    record_traffic(path)
    raw = raw_messages(path)
    assert [m.log_time for _s, _c, m in raw] == [round(t * 1e9) for t, *_ in TRAFFIC]
    for (t_s, *_rest), (_schema, _channel, message) in zip(TRAFFIC, raw):
        assert message.publish_time == message.log_time
        assert abs(message.log_time - t_s * 1e9) < 1e3  # the microsecond, with margin


def test_messages_can_be_rebuilt_and_reencoded(tmp_path):
    path = tmp_path / "run.mcap"
    record_traffic(path)
    for got, (_t, _r, _c, msg, _topic) in zip(read_recording(path), TRAFFIC):
        optional = codec.OPTIONAL_DEFAULTS.get(got.kind, {})
        fields = {k: v for k, v in got.data.items() if k != "kind" and k not in optional}
        extras = {k: v for k, v in got.data.items() if k in optional}
        rebuilt = MESSAGE_TYPES[got.kind](**fields)
        assert codec.decode(codec.encode(rebuilt, extras)) == codec.validate(msg)


def test_a_commands_state_seq_is_recorded(tmp_path):
    """The optional ``state_seq`` of a command (the state it was computed from) is kept,
    and a command without one records the default -1; the schema knows the field but
    does not require it (recordings made before it existed stay valid)."""
    path = tmp_path / "run.mcap"
    with McapRecorder(path) as rec:
        rec.frame(1.0, "r1", CMD, codec.encode(CMD_MSG, {"state_seq": 41}))
        rec.frame(1.1, "r1", CMD, codec.encode(CMD_MSG._replace(seq=8)))
    first, second = read_recording(path)
    assert first.data == as_record(CMD_MSG, state_seq=41)
    assert second.data["state_seq"] == -1
    for _schema, _channel, message in raw_messages(path):
        assert schema_errors(SCHEMAS["cmd"], json.loads(message.data)) == []
    old = {k: v for k, v in first.data.items() if k != "state_seq"}
    assert schema_errors(SCHEMAS["cmd"], old) == []
    assert schema_errors(SCHEMAS["cmd"], dict(first.data, state_seq=-2))


def test_out_of_order_times_are_kept_and_read_sorted(tmp_path):
    path = tmp_path / "run.mcap"
    with McapRecorder(path) as rec:
        for seq, t_s in enumerate([2.0, 1.0, 3.0, 0.0]):
            rec.frame(t_s, "r1", STATE, codec.encode(STATE_MSG._replace(seq=seq)))
    assert [m.log_time for _s, _c, m in raw_messages(path)] == [0, 10**9, 2 * 10**9, 3 * 10**9]
    assert [(r.t_s, r.data["seq"]) for r in read_recording(path)] == [
        (0.0, 3),
        (1.0, 1),
        (2.0, 0),
        (3.0, 2),
    ]


def test_other_cluster_and_several_robots(tmp_path):
    path = tmp_path / "lab.mcap"
    with McapRecorder(str(path), cluster="lab-2") as rec:
        for k in range(3):
            for rid in ("r1", "r2", "r3"):
                state = STATE_MSG._replace(id=rid, seq=k, t=0.02 * k)
                rec.frame(100.0 + 0.02 * k, rid, STATE, codec.encode(state))
        rec.frame(100.05, None, STATUS, codec.encode(STATUS_MSG))
    records = read_recording(path)
    assert {r.topic for r in records} == {
        keys.state_key("lab-2", "r1"),
        keys.state_key("lab-2", "r2"),
        keys.state_key("lab-2", "r3"),
        keys.status_key("lab-2"),
    }
    for r in records:
        if r.kind == "state":
            assert keys.parse_robot_key(r.topic) == ("lab-2", r.robot_id, "state")
            assert r.data["id"] == r.robot_id
    channels = {c.topic: c for c in summary(path).channels.values()}
    assert channels["cs/lab-2/robot/r2/state"].metadata == {
        "cluster": "lab-2",
        "channel": "state",
        "robot": "r2",
    }
    assert channels["cs/lab-2/status"].metadata == {"cluster": "lab-2", "channel": "status"}


def test_a_long_recording_spans_several_chunks(tmp_path):
    path = tmp_path / "long.mcap"
    n = 6000
    with McapRecorder(path) as rec:
        for seq in range(n):
            state = STATE_MSG._replace(seq=seq, t=seq * 0.02, pose=[seq * 1e-3, 0.0, 0.1])
            rec.frame(seq * 0.02, "r1", STATE, codec.encode(state))
    assert len(summary(path).chunk_indexes) > 1
    records = read_recording(path)
    assert [r.data["seq"] for r in records] == list(range(n))
    assert records[-1].data["pose"] == [(n - 1) * 1e-3, 0.0, 0.1]


# ------------------------------------------------------------------------------ schemas


def test_one_jsonschema_per_kind_in_the_summary(tmp_path):
    path = tmp_path / "run.mcap"
    record_traffic(path)
    info = summary(path)
    schemas = {s.name: s for s in info.schemas.values()}
    assert len(schemas) == len(info.schemas)  # names are unique
    assert set(schemas) == set(KINDS) | {"rejected", "event"}
    for name, schema in schemas.items():
        assert schema.encoding == "jsonschema"
        doc = json.loads(schema.data)
        assert doc == SCHEMAS[name]
        assert doc["title"] == name
        assert doc["type"] == "object"
        assert doc["properties"]["kind"]["const"] == name
        optional = codec.OPTIONAL_DEFAULTS.get(name, {})
        assert set(doc["required"]) == set(doc["properties"]) - set(optional)
    for kind, cls in MESSAGE_TYPES.items():
        doc = json.loads(schemas[kind].data)
        optional = list(codec.OPTIONAL_DEFAULTS.get(kind, {}))
        assert list(doc["properties"]) == ["kind", *cls._fields, *optional]
        assert all(doc["properties"][f].get("description") for f in cls._fields + tuple(optional))

    by_id = {s.id: s.name for s in info.schemas.values()}
    for channel in info.channels.values():
        assert channel.message_encoding == "json"
        expected = {STATE: "state", TRUTH: "state", CMD: "cmd", INFO: "info", FAULT: "fault",
                    STATUS: "status"}[channel.metadata["channel"]]  # fmt: skip
        assert by_id[channel.schema_id] == expected


def test_schema_keywords_and_types_are_plain_json_schema():
    for name, schema in SCHEMAS.items():
        assert all_keywords(schema) <= CHECKED_KEYWORDS, name
        for field in schema["properties"].values():
            types = field["type"] if isinstance(field["type"], list) else [field["type"]]
            assert set(types) <= JSON_TYPES, (name, field)
    assert SCHEMAS["state"]["properties"]["pose"]["minItems"] == 3
    assert SCHEMAS["cmd"]["properties"]["ttl_s"]["exclusiveMinimum"] == 0
    with pytest.raises(KeyError):
        message_schema("nope")


def test_every_written_record_conforms_to_its_schema(tmp_path):
    path = tmp_path / "run.mcap"
    with McapRecorder(path) as rec:
        for t_s, robot_id, channel, msg, _topic in TRAFFIC:
            rec.frame(t_s, robot_id, channel, codec.encode(msg))
        rec.frame(5401.0, "r1", STATE, b"\xc1")
        rec.frame(5401.1, None, STATUS, None)
        rec.event(5401.2, "alive", {"alive": False}, robot_id="r2")
        rec.event(5401.3, "mode", {"from": "running", "to": "degraded"})
    raw = raw_messages(path)
    assert len(raw) == len(TRAFFIC) + 4
    for schema, channel, message in raw:
        doc = json.loads(schema.data)
        value = json.loads(message.data)
        assert schema_errors(doc, value) == [], channel.topic


def test_schema_check_is_not_vacuous():
    good = as_record(STATE_MSG)
    assert schema_errors(SCHEMAS["state"], good) == []
    assert schema_errors(SCHEMAS["state"], dict(good, pose=[1.0, 2.0]))
    assert schema_errors(SCHEMAS["state"], dict(good, id="a/b"))
    assert schema_errors(SCHEMAS["state"], dict(good, cmd_seq=-2))
    assert schema_errors(SCHEMAS["state"], {k: v for k, v in good.items() if k != "flags"})
    assert schema_errors(SCHEMAS["cmd"], dict(as_record(CMD_MSG), ttl_s=0.0))
    assert schema_errors(SCHEMAS["status"], dict(as_record(STATUS_MSG), robots={"r1": 3}))


# ---------------------------------------------------------------------------- rejection


def test_bad_frames_are_counted_and_shown_on_the_rejected_channel(tmp_path):
    path = tmp_path / "run.mcap"
    good = codec.encode(STATE_MSG)
    with McapRecorder(path) as rec:
        assert rec.frame(1.0, "r1", STATE, good)
        bad = [
            (1.1, "r1", STATE, b"\x00junk", "decode"),
            (1.2, "r1", STATE, codec.encode(CMD_MSG), "decode"),  # a cmd on the state key
            (1.3, None, STATUS, None, "decode"),
            (1.4, "r2", STATE, good, "wrong_id"),  # names r1 on the key of r2
            (1.5, "r1", "alive", good, "channel"),
            (1.6, None, STATE, good, "channel"),
            (1.7, "r1", STATUS, codec.encode(STATUS_MSG), "channel"),
            (1.8, "a/b", STATE, good, "robot_id"),
        ]
        for t_s, robot_id, channel, payload, _reason in bad:
            assert rec.frame(t_s, robot_id, channel, payload) is False
        assert rec.frame(2.0, "r1", STATE, codec.encode(STATE_MSG._replace(seq=42)))
    assert rec.messages == 2
    assert rec.rejected == {"decode": 3, "wrong_id": 1, "channel": 3, "robot_id": 1}

    records = read_recording(path)
    assert [r.data["seq"] for r in records if r.kind == "state"] == [41, 42]
    assert {r.topic for r in records} == {"cs/demo/robot/r1/state", "cs/demo/rejected"}
    rejected = [r for r in records if r.kind == "rejected"]
    assert len(rejected) == len(bad)
    for got, (t_s, robot_id, channel, payload, reason) in zip(rejected, bad):
        assert got.topic == "cs/demo/rejected"
        assert got.t_s == pytest.approx(t_s, abs=1e-9)
        assert got.robot_id == robot_id
        assert got.data["channel"] == channel
        assert got.data["robot"] == robot_id
        assert got.data["reason"] == reason
        assert got.data["error"]
        assert got.data["size_bytes"] == (None if payload is None else len(payload))
    assert "not valid msgpack" in rejected[0].data["error"]
    assert "expected 'state', got 'cmd'" in rejected[1].data["error"]
    assert "names 'r1'" in rejected[3].data["error"]


def test_bad_time_raises_and_writes_nothing(tmp_path):
    path = tmp_path / "run.mcap"
    frame = codec.encode(STATE_MSG)
    with McapRecorder(path) as rec:
        for t_s, error in [(-0.001, ValueError), (math.nan, ValueError), (math.inf, ValueError),
                           (1e11, ValueError), (True, TypeError), ("1.0", TypeError)]:  # fmt: skip
            with pytest.raises(error, match="t_s"):
                rec.frame(t_s, "r1", STATE, frame)
            with pytest.raises(error, match="t_s"):
                rec.event(t_s, "mode", {})
        assert rec.frame(0, "r1", STATE, frame)  # an int of seconds is fine
    assert rec.messages == 1 and rec.events == 0 and rec.rejected == {}
    assert [r.t_s for r in read_recording(path)] == [0.0]


# ------------------------------------------------------------------------------- events


def test_event_round_trip(tmp_path):
    path = tmp_path / "run.mcap"
    with McapRecorder(path) as rec:
        rec.event(10.5, "alive", {"alive": False, "age_s": 0.31}, robot_id="r2")
        rec.event(10.75, "mode", {"from": "running", "to": "degraded", "missing": ["r2"]})
        rec.event(11.0, "fault", {"spec": {"loss_pct": 10, "burst": True, "seed": None}}, "r1")
        rec.event(12.0, "stop")
    assert rec.events == 4 and rec.messages == 0
    records = read_recording(path)
    assert [r.topic for r in records] == ["cs/demo/events"] * 4
    assert [r.kind for r in records] == ["event"] * 4
    assert [r.t_s for r in records] == [10.5, 10.75, 11.0, 12.0]
    assert [r.robot_id for r in records] == ["r2", None, "r1", None]
    assert records[0].data == {
        "kind": "event",
        "name": "alive",
        "robot": "r2",
        "data": {"alive": False, "age_s": 0.31},
    }
    assert records[1].data["data"] == {"from": "running", "to": "degraded", "missing": ["r2"]}
    assert records[2].data["data"]["spec"] == {"loss_pct": 10, "burst": True, "seed": None}
    assert records[3].data == {"kind": "event", "name": "stop", "robot": None, "data": {}}


def test_bad_events_raise_and_write_nothing(tmp_path):
    path = tmp_path / "run.mcap"
    with McapRecorder(path) as rec:
        with pytest.raises(ValueError, match="event name"):
            rec.event(1.0, "", {})
        with pytest.raises(TypeError, match="event data"):
            rec.event(1.0, "mode", ["running"])
        with pytest.raises(ValueError, match="not JSON-serializable"):
            rec.event(1.0, "mode", {"x": math.nan})
        with pytest.raises(TypeError, match="not JSON-serializable"):
            rec.event(1.0, "mode", {"x": object()})
        with pytest.raises(InvalidIdError):
            rec.event(1.0, "alive", {}, robot_id="r 1")
        rec.event(2.0, "mode", {"to": "running"})
    assert rec.events == 1
    assert [r.data["name"] for r in read_recording(path)] == ["mode"]


# ------------------------------------------------------------------- open / close / errors


def test_close_is_idempotent_and_a_closed_recorder_refuses_writes(tmp_path):
    path = tmp_path / "run.mcap"
    rec = McapRecorder(path)
    rec.frame(1.0, "r1", STATE, codec.encode(STATE_MSG))
    assert not rec.closed
    rec.close()
    size = path.stat().st_size
    rec.close()
    with rec:  # entering and leaving a closed recorder is harmless too
        pass
    assert rec.closed and path.stat().st_size == size
    assert "closed" in repr(rec)
    with pytest.raises(ValueError, match="closed"):
        rec.frame(2.0, "r1", STATE, codec.encode(STATE_MSG))
    with pytest.raises(ValueError, match="closed"):
        rec.event(2.0, "mode", {})
    assert rec.messages == 1
    assert len(read_recording(path)) == 1


def test_context_manager_finishes_the_file_when_the_body_raises(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(RuntimeError, match="boom"):
        with McapRecorder(path) as rec:
            rec.frame(1.0, "r1", CMD, codec.encode(CMD_MSG))
            raise RuntimeError("boom")
    assert rec.closed
    assert [r.kind for r in read_recording(path)] == ["cmd"]


def test_file_metadata_names_cluster_and_time_base(tmp_path):
    path = tmp_path / "run.mcap"
    McapRecorder(path, cluster="lab").close()
    with open(path, "rb") as stream:
        metadata = list(make_reader(stream).iter_metadata())
    assert [m.name for m in metadata] == ["clusterspace"]
    assert metadata[0].metadata["cluster"] == "lab"
    assert metadata[0].metadata["schema_version"] == "1"
    assert "ns" in metadata[0].metadata["time_base"]
    assert read_recording(path) == []


def test_unwritable_path_raises_the_builtin_oserror(tmp_path):
    with pytest.raises(FileNotFoundError, match="no-such-dir"):
        McapRecorder(tmp_path / "no-such-dir" / "run.mcap")
    with pytest.raises(IsADirectoryError):
        McapRecorder(tmp_path)


def test_invalid_cluster_is_refused_before_the_file_is_created(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(InvalidIdError, match="cluster id"):
        McapRecorder(path, cluster="a/b")
    assert not path.exists()


def test_missing_file_raises_the_builtin_oserror(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_recording(tmp_path / "missing.mcap")


def _complete_recording(tmp_path):
    path = tmp_path / "good.mcap"
    with McapRecorder(path) as rec:
        for seq in range(200):
            rec.frame(seq * 0.02, "r1", STATE, codec.encode(STATE_MSG._replace(seq=seq)))
    return path.read_bytes()


def _flip(data, start, stop):
    return data[:start] + bytes(b ^ 0xFF for b in data[start:stop]) + data[stop:]


@pytest.mark.parametrize(
    "damage, fragment",
    [
        (lambda good: b"", "too short"),
        (lambda good: b"hello, this is not an MCAP file at all\n" * 4, "invalid magic"),
        (lambda good: json.dumps({"kind": "state"}).encode() * 10, "invalid magic"),
        (lambda good: good[: len(good) // 2], "not closed or is truncated"),
        (lambda good: good[:-1], "not closed or is truncated"),
        (lambda good: _flip(good, 200, 600), None),  # inside the compressed chunk
    ],
    ids=["empty", "text", "json", "half", "last-byte-missing", "corrupt-chunk"],
)
def test_reading_a_non_mcap_or_damaged_file_raises_decode_error(tmp_path, damage, fragment):
    path = tmp_path / "bad.mcap"
    path.write_bytes(damage(_complete_recording(tmp_path)))
    with pytest.raises(DecodeError, match=fragment and re.escape(fragment)) as info:
        read_recording(path)
    assert isinstance(info.value, ValueError)
    assert str(path) in str(info.value)
    assert "not a readable MCAP recording" in str(info.value)


def test_reading_a_recording_that_is_still_being_written_raises_decode_error(tmp_path):
    path = tmp_path / "live.mcap"
    with McapRecorder(path) as rec:
        rec.frame(1.0, "r1", STATE, codec.encode(STATE_MSG))
        with pytest.raises(DecodeError):
            read_recording(path)
    assert len(read_recording(path)) == 1


def test_time_base_is_named_in_the_metadata(tmp_path):
    live, sim = tmp_path / "live.mcap", tmp_path / "sim.mcap"
    with McapRecorder(live, cluster="lab", time_base="unix") as rec:
        rec.frame(1_765_000_000.25, "r1", STATE, codec.encode(STATE_MSG))
    McapRecorder(sim).close()
    meta = read_metadata(live)
    assert meta["clock"] == "unix" and meta["cluster"] == "lab"
    assert "Unix time" in meta["time_base"] and "ns" in meta["time_base"]
    assert read_metadata(sim)["clock"] == "recorder"
    assert "not Unix time" in read_metadata(sim)["time_base"]
    # the time base changes the metadata only: times are written as given
    assert read_recording(live)[0].t_s == pytest.approx(1_765_000_000.25, abs=1e-6)


def test_unknown_time_base_is_refused_before_the_file_is_created(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(ValueError, match="time_base"):
        McapRecorder(path, time_base="gps")
    assert not path.exists()


def test_read_metadata_of_a_bad_file_raises_like_read_recording(tmp_path):
    path = tmp_path / "bad.mcap"
    path.write_bytes(_complete_recording(tmp_path)[:-1])
    with pytest.raises(DecodeError, match="not closed or is truncated"):
        read_metadata(path)
    with pytest.raises(FileNotFoundError):
        read_metadata(tmp_path / "missing.mcap")


def test_records_are_counted_per_topic(tmp_path):
    with McapRecorder(tmp_path / "run.mcap") as rec:
        rec.frame(1.0, "r1", STATE, codec.encode(STATE_MSG))
        rec.frame(1.1, "r1", STATE, codec.encode(STATE_MSG))
        rec.frame(1.2, None, STATUS, codec.encode(STATUS_MSG))
        rec.frame(1.3, "r1", STATE, b"junk")
        rec.event(1.4, "alive", {"alive": True})
    assert rec.topics == {
        "cs/demo/robot/r1/state": 2,
        "cs/demo/status": 1,
        "cs/demo/rejected": 1,
        "cs/demo/events": 1,
    }
