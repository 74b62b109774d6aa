"""Codec round trips and validation (protocol/codec.py, protocol/messages.py)."""

import math
import pathlib
import re

import msgpack
import pytest

from protocol import codec
from protocol.codec import EncodeError, decode, encode, make_unpacker, validate
from protocol.errors import DecodeError
from protocol.messages import (
    KINDS,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    Cmd,
    Fault,
    Info,
    State,
    Status,
)

DOC = pathlib.Path(__file__).resolve().parents[2] / "docs" / "protocol.md"

STATE = State(
    "r1",
    41,
    1234.5,
    [0.5, -0.25, 3.0],
    [0.1, 0.2],
    [1.5, -2.5],
    40,
    ["watchdog", "saturated", "custom-flag"],
)
CMD = Cmd("r1", 7, 12.5, [0.1, -0.2], 0.2)
INFO = Info(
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
FAULT = Fault("r2", 3, -5.0, {"partition": "rx", "rate_hz": 20.0})
STATUS = Status(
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
SAMPLES = [STATE, CMD, INFO, FAULT, STATUS]


def raw(msg):
    """The frame of ``msg`` as a plain dict, to be mutated and re-packed."""
    return msgpack.unpackb(encode(msg), raw=False)


def pack(frame):
    return msgpack.packb(frame, use_bin_type=True)


def expect_field_error(frame_or_bytes, field, fragment=None, **kwargs):
    data = frame_or_bytes if isinstance(frame_or_bytes, bytes) else pack(frame_or_bytes)
    with pytest.raises(DecodeError) as info:
        decode(data, **kwargs)
    assert info.value.field == field, str(info.value)
    if field is not None:
        assert ("field %r" % field) in str(info.value)
    if fragment is not None:
        assert fragment in str(info.value)
    return info.value


# ------------------------------------------------------------------------ messages


def test_kinds_and_classes():
    assert KINDS == (
        "state",
        "cmd",
        "info",
        "fault",
        "status",
        "formation_request",
        "formation_reply",
    )
    assert SCHEMA_VERSION == 1
    for kind, cls in MESSAGE_TYPES.items():
        assert cls.KIND == kind
        assert cls.__doc__


def test_messages_are_immutable_namedtuples():
    with pytest.raises(AttributeError):
        CMD.ttl_s = 1.0
    assert CMD._replace(seq=8).seq == 8
    assert not hasattr(CMD, "__dict__")


# ---------------------------------------------------------------------- round trips


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: m.KIND)
def test_round_trip_every_kind(msg):
    data = encode(msg)
    assert isinstance(data, bytes)
    out = decode(data)
    assert type(out) is type(msg)
    assert out == msg
    assert decode(data, expected_kind=msg.KIND) == msg
    assert encode(out) == data


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: m.KIND)
def test_frame_layout_has_version_kind_and_fields(msg):
    frame = raw(msg)
    assert frame["v"] == SCHEMA_VERSION
    assert frame["kind"] == msg.KIND
    assert set(frame) == {"v", "kind"} | set(msg._fields)


def test_ints_and_tuples_are_normalized_to_float64_lists():
    msg = State("r1", 1, 2, (1, 2, 3), (0, 0), [1, -1], -1, ())
    data = encode(msg)
    assert data.count(b"\xcb") == 1 + 3 + 2 + 2  # every float field is a float64
    out = decode(data)
    assert out == State("r1", 1, 2.0, [1.0, 2.0, 3.0], [0.0, 0.0], [1.0, -1.0], -1, [])
    assert all(type(x) is float for x in [out.t] + out.pose + out.twist + out.wheel_speeds)
    assert validate(msg) == out


def test_numpy_floats_are_accepted_by_encode():
    np = pytest.importorskip("numpy")
    twist = np.array([0.25, -0.5])
    out = decode(encode(Cmd("r1", 1, np.float64(3.0), list(twist), np.float64(0.1))))
    assert out == Cmd("r1", 1, 3.0, [0.25, -0.5], 0.1)
    assert type(out.twist[0]) is float


def test_decode_accepts_bytearray_and_memoryview():
    data = encode(CMD)
    assert decode(bytearray(data)) == CMD
    assert decode(memoryview(data)) == CMD


def test_unknown_extra_fields_are_ignored():
    frame = raw(STATE)
    frame["battery_v"] = 7.9
    frame["future"] = {"nested": [1, 2, {"x": None}]}
    assert decode(pack(frame)) == STATE


def test_boundary_values_are_accepted():
    big = 2**53 - 1
    assert (
        decode(
            encode(State("x" * 32, big, -1e300, [0, 0, 0], [0, 0], [0, 0], big, ["f" * 32] * 16))
        ).seq
        == big
    )
    assert decode(encode(Cmd("_", 0, 0.0, [0.0, 0.0], 5e-324))).ttl_s == 5e-324
    assert decode(encode(Cmd("_", 0, 0.0, [-100.0, 1000.0], 10.0))).ttl_s == 10.0
    assert (
        decode(
            encode(State("r1", 0, 0.0, [1e6, -1e6, -math.pi], [100, -1000], [1000, -1000], -1, []))
        ).pose[2]
        == -math.pi
    )
    assert decode(encode(Status("c", 0, 0.0, "m", [], [], [], [], {}))).names == []
    assert decode(encode(Fault("r1", 0, 0.0, {}))).spec == {}


# -------------------------------------------------------------- frame-level failures


@pytest.mark.parametrize("data", ["text", None, 42, [1, 2], {"v": 1}])
def test_not_bytes_is_rejected(data):
    with pytest.raises(DecodeError, match="frame: expected bytes") as info:
        decode(data)
    assert info.value.field is None


def test_oversized_frame_is_rejected_before_unpacking():
    with pytest.raises(DecodeError, match="exceeds the limit of 65536") as info:
        decode(b"\xc0" * (codec.MAX_FRAME_BYTES + 1))
    assert info.value.field is None
    data = encode(STATUS)
    with pytest.raises(DecodeError, match="exceeds the limit"):
        decode(data, max_frame_bytes=len(data) - 1)
    assert decode(data, max_frame_bytes=len(data)) == STATUS


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xc1",
        b"\x81",
        b"\x82\xa1v\x01",
        encode(CMD) + b"\x00",
        encode(CMD)[:-1],
        b"\x81\xa2\xff\xfe\x01",  # map key that is not UTF-8
        b"\x91" * 5000 + b"\xc0",  # nesting far beyond the stack limit
        b"\xdd\xff\xff\xff\xff",  # array header claiming 2**32-1 items
        b"\xdf\x00\x01\x00\x00" + b"\xc0" * 200,  # map header above MAX_MAP_LEN
        b"\xdb\x00\x01\x00\x00" + b"a" * 100,  # str header above MAX_STR_BYTES
        b"\x81\x91\x01\x02",  # array as a map key
        b"\x81\x01\x02",  # int map key (strict_map_key)
    ],
    ids=lambda d: d[:12].hex() or "empty",
)
def test_malformed_msgpack_is_a_decode_error_from_the_cause(data):
    with pytest.raises(DecodeError, match="^frame: ") as info:
        decode(data)
    assert info.value.field is None
    assert info.value.__cause__ is not None
    assert not isinstance(info.value.__cause__, DecodeError)


@pytest.mark.parametrize("obj", [[1, 2], "cmd", 1, None, 1.5, b"\x01"])
def test_frame_that_is_not_a_map_is_rejected(obj):
    with pytest.raises(DecodeError, match="expected a msgpack map") as info:
        decode(pack(obj))
    assert info.value.field is None


@pytest.mark.parametrize("version", [0, 2, "1", 1.0, True, None, [1]])
def test_wrong_version_is_rejected(version):
    frame = raw(CMD)
    frame["v"] = version
    expect_field_error(frame, "v", "unsupported schema version")


def test_missing_version_and_kind_are_rejected():
    frame = raw(CMD)
    del frame["v"]
    expect_field_error(frame, "v", "missing")
    frame = raw(CMD)
    del frame["kind"]
    expect_field_error(frame, "kind", "missing")


@pytest.mark.parametrize("kind", ["truth", "CMD", "", 1, None, ["cmd"], b"cmd"])
def test_unknown_kind_is_rejected(kind):
    frame = raw(CMD)
    frame["kind"] = kind
    expect_field_error(frame, "kind", "unknown kind")


def test_expected_kind_mismatch_is_rejected():
    err = expect_field_error(
        encode(STATE), "kind", "expected 'cmd', got 'state'", expected_kind="cmd"
    )
    assert isinstance(err, ValueError)


# -------------------------------------------------------------- field-level failures


@pytest.mark.parametrize(
    "msg, field",
    [(msg, field) for msg in SAMPLES for field in msg._fields],
    ids=lambda x: x if isinstance(x, str) else x.KIND,
)
def test_every_missing_field_is_named(msg, field):
    frame = raw(msg)
    del frame[field]
    expect_field_error(frame, field, "missing")


NAN, INF = float("nan"), float("inf")

BAD_FIELDS = [
    # (message, field, bad value, fragment of the message)
    (CMD, "id", "", "invalid id"),
    (CMD, "id", "x" * 33, "invalid id"),
    (CMD, "id", "a/b", "invalid id"),
    (CMD, "id", "*", "invalid id"),
    (CMD, "id", "r 1", "invalid id"),
    (CMD, "id", "r\u00e9", "invalid id"),
    (CMD, "id", 5, "invalid id"),
    (CMD, "seq", -1, "expected an int"),
    (CMD, "seq", 2**63, "expected an int"),
    (CMD, "seq", 2**53, "expected an int in [0, 2**53)"),
    (CMD, "seq", 1.0, "expected an int"),
    (CMD, "seq", True, "expected an int"),
    (CMD, "seq", "1", "expected an int"),
    (CMD, "t", NAN, "finite number"),
    (CMD, "t", INF, "finite number"),
    (CMD, "t", -INF, "finite number"),
    (CMD, "t", True, "finite number"),
    (CMD, "t", "1.0", "finite number"),
    (CMD, "t", None, "finite number"),
    (CMD, "twist", [0.1], "expected 2 numbers"),
    (CMD, "twist", [0.1, 0.2, 0.3], "expected 2 numbers"),
    (CMD, "twist", [0.1, NAN], "item 1"),
    (CMD, "twist", [INF, 0.0], "item 0"),
    (CMD, "twist", [True, 0.0], "item 0"),
    (CMD, "twist", [None, 0.0], "item 0"),
    (CMD, "twist", {"v": 0.1}, "expected 2 numbers"),
    (CMD, "twist", 0.1, "expected 2 numbers"),
    (CMD, "ttl_s", 0.0, "> 0"),
    (CMD, "ttl_s", 10.000001, "<= 10 s"),
    (CMD, "twist", [100.5, 0.0], "item 0 is 100.5, outside"),
    (CMD, "twist", [0.0, -1e4], "item 1 is -10000.0, outside"),
    (CMD, "ttl_s", -0.1, "> 0"),
    (CMD, "ttl_s", NAN, "> 0"),
    (CMD, "ttl_s", INF, "> 0"),
    (CMD, "ttl_s", False, "> 0"),
    (STATE, "pose", [0.0, 0.0], "expected 3 numbers"),
    (STATE, "pose", [0.0, 0.0, 0.0, 0.0], "expected 3 numbers"),
    (STATE, "pose", [0.0, 0.0, NAN], "item 2"),
    (STATE, "pose", [0.0, False, 0.0], "item 1"),
    (STATE, "pose", "xyz", "expected 3 numbers"),
    (STATE, "wheel_speeds", [1.0], "expected 2 numbers"),
    (STATE, "wheel_speeds", [1.0, -INF], "item 1"),
    (STATE, "cmd_seq", -2, "expected an int in [-1"),
    (STATE, "cmd_seq", 2**63, "expected an int"),
    (STATE, "cmd_seq", 2**53, "expected an int"),
    (STATE, "pose", [0.0, 0.0, 3.2], "item 2 is 3.2, outside"),
    (STATE, "pose", [1e7, 0.0, 0.0], "item 0 is 10000000.0, outside"),
    (STATE, "twist", [0.0, 1001.0], "item 1"),
    (STATE, "wheel_speeds", [2000.0, 0.0], "item 0 is 2000.0"),
    (STATE, "cmd_seq", None, "expected an int"),
    (STATE, "flags", "watchdog", "list of strings"),
    (STATE, "flags", ["ok"] * 17, "at most 16"),
    (STATE, "flags", ["x" * 33], "item 0"),
    (STATE, "flags", [""], "item 0"),
    (STATE, "flags", ["ok", 3], "item 1"),
    (STATE, "flags", [["nested"]], "item 0"),
    (INFO, "backend", "", "1..64 characters"),
    (INFO, "backend", "b" * 65, "1..64 characters"),
    (INFO, "backend", None, "expected a string"),
    (INFO, "version", 1, "expected a string"),
    (INFO, "wheel_radius_m", 0.0, "> 0"),
    (INFO, "wheel_radius_m", -0.028, "> 0"),
    (INFO, "wheel_separation_m", NAN, "> 0"),
    (INFO, "max_wheel_speed_radps", INF, "> 0"),
    (INFO, "max_wheel_speed_radps", 1e4, "<= 1000 rad/s"),
    (INFO, "wheel_radius_m", 11.0, "<= 10 m"),
    (INFO, "wheel_separation_m", 101, "<= 100 m"),
    (INFO, "max_wheel_speed_radps", True, "> 0"),
    (INFO, "fault", None, "expected a map"),
    (INFO, "fault", [], "expected a map"),
    (INFO, "fault", {"delay_s": NAN}, "entry 'delay_s'"),
    (FAULT, "spec", {"k%d" % i: i for i in range(33)}, "at most 32 entries"),
    (FAULT, "spec", {"": 1}, "keys must be strings"),
    (FAULT, "spec", {"k" * 65: 1}, "keys must be strings"),
    (FAULT, "spec", {"delay_s": INF}, "entry 'delay_s'"),
    (FAULT, "spec", {"delay_s": [0.1]}, "entry 'delay_s'"),
    (FAULT, "spec", {"delay_s": {"a": 1}}, "entry 'delay_s'"),
    (FAULT, "spec", {"name": "x" * 257}, "entry 'name'"),
    (FAULT, "spec", {"blob": b"\x00"}, "entry 'blob'"),
    (FAULT, "spec", "loss=10", "expected a map"),
    (STATUS, "id", "coord/1", "invalid id"),
    (STATUS, "mode", "", "1..64 characters"),
    (STATUS, "mode", 3, "expected a string"),
    (STATUS, "names", ["x_c", 1, "theta_c"], "item 1"),
    (STATUS, "names", "x_c", "list of strings"),
    (STATUS, "names", ["n"] * 257, "at most 256"),
    (STATUS, "cluster", [1.0, 2.0], "expected 3 numbers (one per name)"),
    (STATUS, "cluster", [1.0, 2.0, NAN], "item 2"),
    (STATUS, "reference", [1.0, 2.0, 3.0, 4.0], "expected 3 numbers (one per name)"),
    (STATUS, "error", None, "list of numbers"),
    (STATUS, "error", [0.0, True, 0.0], "item 1"),
    (STATUS, "robots", [], "map of robot id"),
    (STATUS, "robots", {"bad id": {}}, "invalid robot id"),
    (STATUS, "robots", {"r1": 1.0}, "entry 'r1': expected a map"),
    (STATUS, "robots", {"r1": {"age_s": NAN}}, "entry 'r1'.age_s"),
    (STATUS, "robots", {"r1": {"deep": [[1]]}}, "entry 'r1'.deep"),
    (STATUS, "robots", {"r1": {"deep": {"a": 1}}}, "entry 'r1'.deep"),
    (STATUS, "robots", {"r1": {"l": [0] * 33}}, "at most 32 items"),
    (STATUS, "robots", {"r%d" % i: {} for i in range(257)}, "at most 256 robots"),
]


def _case_id(case):
    msg, field, value, _ = case
    return "%s.%s=%s" % (msg.KIND, field, repr(value)[:20])


@pytest.mark.parametrize("case", BAD_FIELDS, ids=_case_id)
def test_decode_names_the_bad_field(case):
    msg, field, value, fragment = case
    frame = raw(msg)
    frame[field] = value
    expect_field_error(frame, field, fragment)


@pytest.mark.parametrize("case", BAD_FIELDS, ids=_case_id)
def test_encode_refuses_the_same_bad_field(case):
    msg, field, value, fragment = case
    bad = msg._replace(**{field: value})
    for call in (encode, validate):
        with pytest.raises(EncodeError) as info:
            call(bad)
        assert info.value.field == field
        assert isinstance(info.value, ValueError)
        assert not isinstance(info.value, DecodeError)
        assert ("field %r" % field) in str(info.value)
        assert fragment in str(info.value)


def test_encode_rejects_numbers_msgpack_cannot_carry():
    with pytest.raises(EncodeError, match="'t'"):
        encode(CMD._replace(t=10**400))
    with pytest.raises(EncodeError, match="'spec'"):
        encode(FAULT._replace(spec={"seed": 2**64}))


def test_encode_rejects_non_messages():
    for thing in (None, {"kind": "cmd"}, tuple(CMD), "cmd"):
        with pytest.raises(TypeError, match="expected a protocol message"):
            encode(thing)


def test_encode_never_emits_an_oversized_frame():
    names = ["n%03d_%s" % (i, "x" * 59) for i in range(256)]
    zeros = [0.0] * 256
    robots = {
        "r%03d" % i: {"k%02d_%s" % (j, "y" * 60): "z" * 20 for j in range(32)} for i in range(256)
    }
    huge = Status("coord", 1, 0.0, "running", names, zeros, zeros, zeros, robots)
    with pytest.raises(EncodeError, match="exceeds MAX_FRAME_BYTES"):
        encode(huge)


def test_decode_error_is_a_value_error_with_readable_text():
    frame = raw(STATE)
    frame["pose"] = [0.0, 0.0]
    err = expect_field_error(frame, "pose")
    assert isinstance(err, ValueError)
    assert str(err) == "field 'pose': expected 3 numbers, got 2"


def test_bad_values_are_described_without_recursing():
    frame = raw(STATE)
    value = []
    for _ in range(200):  # deeply nested but within msgpack's own limits
        value = [value]
    frame["flags"] = value
    expect_field_error(frame, "flags", "got list")


@pytest.mark.parametrize(
    "exc",
    [
        RecursionError("maximum recursion depth"),
        MemoryError(),
        OverflowError("int"),
        UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"),
        TypeError("unhashable"),
        msgpack.ExtraData({}, b"x"),
        msgpack.StackError(),
        KeyError("internal"),
        RuntimeError("anything else"),
    ],
    ids=lambda e: type(e).__name__,
)
def test_any_unpacker_exception_becomes_decode_error(monkeypatch, exc):
    def failing_unpack(data):
        raise exc

    monkeypatch.setattr(codec, "_unpack", failing_unpack)
    with pytest.raises(DecodeError, match="^frame: not valid msgpack") as info:
        decode(b"\x80")
    assert info.value.__cause__ is exc


def test_checker_bug_still_surfaces_as_decode_error(monkeypatch):
    def broken(field, value):
        raise ZeroDivisionError("bug")

    cls, fields, post = codec._SCHEMAS["cmd"]
    fields = tuple((name, broken if name == "ttl_s" else check) for name, check in fields)
    monkeypatch.setitem(codec._SCHEMAS, "cmd", (cls, fields, post))
    with pytest.raises(DecodeError, match="validation failed") as info:
        decode(encode(CMD))
    assert isinstance(info.value.__cause__, ZeroDivisionError)


# ------------------------------------------------------------------- msgpack API seam


def _real_unpackb_as(version_kwargs):
    """A fake ``unpackb`` accepting only the given keyword names (like an old msgpack)."""
    calls = []

    def fake_unpackb(packed, **kwargs):
        unknown = set(kwargs) - version_kwargs
        if unknown:
            raise TypeError("unpackb() got an unexpected keyword argument %r" % unknown.pop())
        calls.append(kwargs)
        real = dict(kwargs)
        encoding = real.pop("encoding", None)
        if "raw" not in real:  # 0.4: bytes unless an encoding is given; any map keys
            real["raw"] = encoding is None
            real["strict_map_key"] = False
        return msgpack.unpackb(packed, **real)

    return fake_unpackb, calls


LIMIT_KWARGS = {
    "use_list",
    "max_str_len",
    "max_bin_len",
    "max_array_len",
    "max_map_len",
    "max_ext_len",
    "object_hook",
    "list_hook",
    "unicode_errors",
    "object_pairs_hook",
    "ext_hook",
}
MSGPACK_04 = LIMIT_KWARGS | {"encoding"}
MSGPACK_05 = LIMIT_KWARGS | {"encoding", "raw"}


def test_current_msgpack_uses_raw_and_strict_map_key():
    assert msgpack.version >= (1, 0, 0)
    assert codec.MSGPACK_API == "raw+strict_map_key"


def test_msgpack_04_api_is_selected_and_used(monkeypatch):
    fake, calls = _real_unpackb_as(MSGPACK_04)
    name, unpack = make_unpacker(fake)
    assert name == "encoding"
    monkeypatch.setattr(codec, "_unpack", unpack)
    for msg in SAMPLES:
        assert decode(encode(msg)) == msg
    kwargs = calls[-1]
    assert kwargs["encoding"] == "utf-8"
    assert "raw" not in kwargs and "strict_map_key" not in kwargs
    assert kwargs["use_list"] is True
    assert kwargs["max_str_len"] == codec.MAX_STR_BYTES
    assert kwargs["max_bin_len"] == codec.MAX_BIN_BYTES
    assert kwargs["max_ext_len"] == codec.MAX_EXT_BYTES
    assert kwargs["max_array_len"] == codec.MAX_ARRAY_LEN
    assert kwargs["max_map_len"] == codec.MAX_MAP_LEN


def test_msgpack_04_path_maps_its_errors(monkeypatch):
    fake, _calls = _real_unpackb_as(MSGPACK_04)
    monkeypatch.setattr(codec, "_unpack", make_unpacker(fake)[1])
    frame = raw(CMD)
    frame[7] = "int keys are legal in 0.4 and ignored"
    assert decode(pack(frame)) == CMD
    for data in (
        b"\x81\xa2\xff\xfe\x01",
        b"\x91" * 5000 + b"\xc0",
        b"\xdd\xff\xff\xff\xff",
        encode(CMD)[:-3],
        b"\x81\x91\x01\x02",
    ):
        with pytest.raises(DecodeError, match="^frame: "):
            decode(data)


def test_msgpack_05_api_is_selected(monkeypatch):
    fake, calls = _real_unpackb_as(MSGPACK_05)
    name, unpack = make_unpacker(fake)
    assert name == "raw"
    monkeypatch.setattr(codec, "_unpack", unpack)
    assert decode(encode(STATUS)) == STATUS
    assert calls[-1]["raw"] is False and "encoding" not in calls[-1]


def test_unpackb_without_limits_is_refused():
    fake, _calls = _real_unpackb_as({"use_list", "encoding", "raw"})
    with pytest.raises(ImportError, match="no supported unpackb API"):
        make_unpacker(fake)


def test_unpackb_returning_bytes_keys_is_skipped():
    def bytes_keys_unpackb(packed, **kwargs):
        if "raw" in kwargs or "encoding" in kwargs:
            return {b"k": [b"v"]}
        raise TypeError("unexpected")

    with pytest.raises(ImportError):
        make_unpacker(bytes_keys_unpackb)


@pytest.mark.parametrize("name, extra", [(name, extra) for name, extra, _ in codec._API_CANDIDATES])
def test_selected_unpack_passes_exactly_the_probed_keywords(name, extra):
    accepted = set(codec._LIMITS) | set(extra)
    fake, calls = _real_unpackb_as(accepted)
    selected, unpack = make_unpacker(fake)
    assert selected == name
    probe_kwargs = calls[-1]
    assert probe_kwargs == dict(codec._LIMITS, **extra)
    assert unpack(encode(CMD)) is not None
    assert calls[-1] == probe_kwargs


# ------------------------------------------------------------------------ docs example


def test_docs_hex_example_is_the_encoding_of_the_documented_cmd():
    text = DOC.read_text(encoding="utf-8")
    match = re.search(r"<!-- cmd-example -->\s*```\s*\n(.*?)```", text, re.S)
    assert match, "docs/protocol.md lost its cmd hex example"
    data = bytes.fromhex("".join(match.group(1).split()))
    assert decode(data, expected_kind="cmd") == CMD
    assert encode(CMD) == data
    assert math.isclose(decode(data).ttl_s, 0.2)


# -------------------------------------------------------------------------- fast paths
# encode and decode take a fast path for plain state, cmd and status messages and fall
# back to the general checks for anything else; both must give the same answer.


class _Str(str):
    pass


class _Float(float):
    pass


ROBOTS_EDGES = {
    "r1": {
        "max": 2**64 - 1,
        "min": -(2**63),
        "yes": True,
        "no": False,
        "none": None,
        "text": "x" * 256,
        "mixed": [1, "a", None, False, 0.5],
        "empty": [],
        "long": [0.0] * 32,
        "k" * 64: 1.0,
    },
    "r-2_X": {},
}
PLAIN_EDGES = [
    CMD._replace(ttl_s=5e-324),
    CMD._replace(t=-1e308, twist=[-100.0, 1000.0]),
    CMD._replace(ttl_s=10.0, twist=[100.0, -1000.0]),
    STATE._replace(
        pose=[-1e6, 1e6, math.pi], twist=[-100.0, 1000.0], wheel_speeds=[1000.0, -1000.0]
    ),
    STATE._replace(pose=[0.0, 0.0, -math.pi]),
    CMD._replace(id="x" * 32, seq=2**53 - 1),
    STATE._replace(cmd_seq=-1, flags=[]),
    STATE._replace(flags=["f" * 32] * 16),
    STATUS._replace(robots=ROBOTS_EDGES),
    STATUS._replace(
        names=["n" * 64] * 256, cluster=[0.5] * 256, reference=[0.5] * 256, error=[0.5] * 256
    ),
]
NON_PLAIN_VALID = [  # accepted by the general checks only, normalized on the way
    CMD._replace(t=12),
    CMD._replace(twist=(0.1, -0.2)),
    CMD._replace(ttl_s=_Float(0.2)),
    CMD._replace(twist=[1, 2]),
    STATE._replace(pose=[0, _Float(1.0), 2.5]),
    STATE._replace(flags=("watchdog",)),
    STATE._replace(flags=[_Str("watchdog")]),
    STATUS._replace(mode=_Str("running")),
    STATUS._replace(cluster=(1, 2, 3)),
    STATUS._replace(robots={"r1": {_Str("age_s"): _Float(0.5), "l": (1, _Str("a"))}}),
]


@pytest.fixture
def general_only(monkeypatch):
    """Switch the fast paths off: every message takes the general checks."""
    monkeypatch.setattr(codec, "_HOT", {})
    monkeypatch.setattr(
        codec,
        "_BY_CLASS",
        {cls: entry[:4] + (None, None) for cls, entry in codec._BY_CLASS.items()},
    )


def _outcome(call, *args, **kwargs):
    try:
        result = call(*args, **kwargs)
    except (DecodeError, EncodeError, TypeError) as exc:
        return type(exc), str(exc), getattr(exc, "field", None)
    return result


def _typed(value):
    """``value`` with the type of every nested item, to compare normalized output."""
    if isinstance(value, dict):
        return [(_typed(k), _typed(v)) for k, v in value.items()]
    if isinstance(value, (list, tuple)):
        return (type(value).__name__, [_typed(v) for v in value])
    return type(value).__name__, repr(value)


@pytest.mark.parametrize("msg", PLAIN_EDGES + NON_PLAIN_VALID, ids=lambda m: m.KIND)
def test_fast_path_agrees_with_the_general_checks(msg, request):
    fast = (encode(msg), _typed(validate(msg)))
    fast_decoded = _typed(decode(fast[0]))
    request.getfixturevalue("general_only")
    assert (encode(msg), _typed(validate(msg))) == fast
    assert _typed(decode(fast[0])) == fast_decoded
    assert _typed(decode(fast[0])) == _typed(validate(msg))


NAN, INF = float("nan"), float("inf")
REJECTED = [  # (message, field): all plain-looking, so the fast path must decline them
    (CMD._replace(id=_Str("r1")), "id"),  # "r1" is a known, valid id
    (CMD._replace(twist=[0.1, -INF]), "twist"),
    (CMD._replace(ttl_s=-0.0), "ttl_s"),
    (CMD._replace(t=NAN), "t"),
    (CMD._replace(seq=True), "seq"),
    (STATE._replace(pose=[0.0, NAN, 0.0]), "pose"),
    (STATE._replace(cmd_seq=False), "cmd_seq"),
    (STATE._replace(wheel_speeds=[True, 0.0]), "wheel_speeds"),
    (STATUS._replace(robots={"r1": {"big": 2**64}}), "robots"),
    (STATUS._replace(robots={"r1": {"small": -(2**63) - 1}}), "robots"),
    (STATUS._replace(robots={"r1": {"l": [2**64]}}), "robots"),
    (STATUS._replace(robots={"r1": {"l": [NAN]}}), "robots"),
    (STATUS._replace(robots={"r1": {"l": [b"x"]}}), "robots"),
    (STATUS._replace(robots={"r1": {"b": b"x"}}), "robots"),
    (STATUS._replace(robots={"r1": {"": 1}}), "robots"),
    (STATUS._replace(robots={"r1": {"l": [0.0] * 33}}), "robots"),
    (STATUS._replace(robots={"r1": {"k%d" % i: 0 for i in range(33)}}), "robots"),
    (STATUS._replace(robots={_Str("r1"): {}}), "robots"),
    (STATUS._replace(names=["x_c", "y_c", ""]), "names"),
    (STATUS._replace(error=[0.0, 0.0, INF]), "error"),
]


@pytest.mark.parametrize("msg, field", REJECTED, ids=lambda x: x if isinstance(x, str) else "")
def test_fast_path_rejects_like_the_general_checks(msg, field, request):
    frame = dict(zip(("v", "kind") + msg._fields, (SCHEMA_VERSION, msg.KIND) + tuple(msg)))
    try:
        data = msgpack.packb(frame, use_bin_type=True)
    except OverflowError:  # an int beyond 64 bits cannot even reach decode
        data = None
    fast = [_outcome(encode, msg), _outcome(validate, msg), data and _outcome(decode, data)]
    assert [fast[0][2], fast[1][2]] == [field] * 2  # (on the wire a str subclass is a str)
    request.getfixturevalue("general_only")
    general = [_outcome(encode, msg), _outcome(validate, msg), data and _outcome(decode, data)]
    assert general == fast


def test_encode_from_several_threads_uses_separate_packers():
    import threading

    expected = {msg.KIND: encode(msg) for msg in SAMPLES}
    failures = []

    def worker():
        for _ in range(300):
            for msg in SAMPLES:
                if encode(msg) != expected[msg.KIND]:
                    failures.append(msg.KIND)

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert failures == []
    assert len(codec._idle_packers) <= codec._MAX_IDLE_PACKERS


def test_a_failed_pack_does_not_leak_into_the_next_frame():
    with pytest.raises(TypeError):
        codec._packb({"v": 1, "x": object()})
    assert encode(CMD) == msgpack.packb(raw(CMD), use_bin_type=True)


def test_frame_keys_are_version_kind_then_the_fields_in_order():
    for msg in SAMPLES + PLAIN_EDGES + NON_PLAIN_VALID:
        assert list(raw(msg)) == ["v", "kind"] + list(msg._fields)
