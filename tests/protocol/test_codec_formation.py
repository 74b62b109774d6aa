"""FormationRequest / FormationReply: round trips, every refusal naming its field, the
limits (protocol/messages.py, protocol/codec.py), the formation_wire helpers and the
in-process bus's formation requests."""

import math

import msgpack
import pytest

from protocol import codec, keys
from protocol.codec import EncodeError, OutOfRangeError, decode, encode
from protocol.errors import DecodeError, InvalidIdError
from protocol.formation_wire import (
    FormationView,
    read_reply,
    read_request,
    reply_payload,
    request_payload,
)
from protocol.inproc import InProcBus
from protocol.messages import (
    KINDS,
    MAX_FORMATION_ENTRIES,
    MAX_FORMATION_OVER_S,
    MAX_REASON_LEN,
    MAX_TIME_SCALE,
    FormationReply,
    FormationRequest,
)

NAN, INF = float("nan"), float("inf")
REQUEST = FormationRequest("operator", 5, 12.5, {"d_c": 0.4, "Q_c": -1.0}, 5.0)
REPLY = FormationReply(
    "coordinator",
    5,
    99.0,
    False,
    "d_x: unknown variable (shape variables: d_c; heading: Q_c)",
    "running",
    ["x_c", "y_c", "Q_c", "d_c"],
    [1.0, 2.0, 0.5, 0.3],
    [1.0, 2.0, 0.5, 0.4],
    ["r2", "r1"],
    0.75,
)
VIEW = FormationView("running", ("x_c", "y_c", "Q_c", "d_c"), (1.0, 2.0, 0.5, 0.3),
                     (1.0, 2.0, 0.5, 0.4), ("r1", "r2"), 1.0)  # fmt: skip


def frame(msg):
    return msgpack.unpackb(encode(msg), raw=False)


def pack(obj):
    return msgpack.packb(obj, use_bin_type=True)


def test_the_key_and_the_kinds():
    assert keys.formation_key("demo") == "cs/demo/formation"
    with pytest.raises(InvalidIdError):
        keys.formation_key("a/b")
    assert KINDS[-2:] == ("formation_request", "formation_reply")
    assert (MAX_FORMATION_ENTRIES, MAX_FORMATION_OVER_S, MAX_REASON_LEN, MAX_TIME_SCALE) == (
        64,
        600.0,
        256,
        1.0,
    )


@pytest.mark.parametrize("msg", [REQUEST, REPLY], ids=["request", "reply"])
def test_round_trip(msg):
    got = decode(encode(msg))
    assert got == msg and type(got) is type(msg)
    assert frame(msg)["kind"] == msg.KIND
    assert decode(encode(msg), expected_kind=msg.KIND) == msg
    with pytest.raises(DecodeError, match="expected 'status'"):
        decode(encode(msg), expected_kind="status")


def test_ints_become_floats_and_an_empty_set_is_show():
    got = decode(encode(FormationRequest("op", 0, 0, {"d_c": 1}, 0)))
    assert got.set == {"d_c": 1.0} and type(got.set["d_c"]) is float
    assert got.over_s == 0.0 and type(got.over_s) is float
    assert decode(encode(REQUEST._replace(set={}))).set == {}
    ok = REPLY._replace(ok=True, reason="", members=[], names=[], reference=[], targets=[])
    assert decode(encode(ok)) == ok


def test_the_limits_are_accepted():
    many = dict(("v%d" % i, float(i)) for i in range(MAX_FORMATION_ENTRIES))
    long_name = {"n" * 64: 1.0}
    for msg in (
        REQUEST._replace(set=many),
        REQUEST._replace(set=long_name),
        REQUEST._replace(over_s=MAX_FORMATION_OVER_S),
        REPLY._replace(reason="r" * MAX_REASON_LEN),
        REPLY._replace(time_scale=0.0),
        REPLY._replace(time_scale=1.0),
    ):
        assert decode(encode(msg)) == msg


@pytest.mark.parametrize(
    "msg,field,value,fragment,out_of_range",
    [
        (REQUEST, "id", "a/b", "invalid id", False),
        (REQUEST, "seq", -1, "[0, 2**53)", True),
        (REQUEST, "t", NAN, "finite", True),
        (REQUEST, "set", [1.0], "expected a map", False),
        (REQUEST, "set", {"d_c": NAN}, "entry 'd_c': expected a finite number", True),
        (REQUEST, "set", {"d_c": INF}, "entry 'd_c'", True),
        (REQUEST, "set", {"d_c": True}, "entry 'd_c'", False),
        (REQUEST, "set", {"d_c": "0.4"}, "entry 'd_c'", False),
        (REQUEST, "set", {"d_c": None}, "entry 'd_c'", False),
        (REQUEST, "set", {"": 1.0}, "names must be strings of 1..64", False),
        (REQUEST, "set", {"n" * 65: 1.0}, "names must be strings of 1..64", False),
        (REQUEST, "set", dict(("v%d" % i, 0.0) for i in range(65)), "at most 64 entries", False),
        (REQUEST, "over_s", -0.1, ">= 0 and <= 600 s", True),
        (REQUEST, "over_s", 600.5, ">= 0 and <= 600 s", True),
        (REQUEST, "over_s", NAN, ">= 0", True),
        (REQUEST, "over_s", "5s", ">= 0", False),
        (REPLY, "id", "", "invalid id", False),
        (REPLY, "ok", 1, "expected true or false", False),
        (REPLY, "ok", None, "expected true or false", False),
        (REPLY, "reason", None, "expected a string", False),
        (REPLY, "reason", "r" * 257, "at most 256 characters", False),
        (REPLY, "mode", "", "1..64 characters", False),
        (REPLY, "names", ["x_c", ""], "item 1", False),
        (REPLY, "names", "x_c", "expected a list of strings", False),
        (REPLY, "reference", [1.0, 2.0, NAN, 0.3], "item 2", True),
        (REPLY, "reference", [1.0, 2.0, 0.5], "one per name", False),
        (REPLY, "targets", [1.0, 2.0, 0.5, 0.3, 9.0], "one per name", False),
        (REPLY, "members", ["r1", "a b"], "item 1: invalid robot id", False),
        (REPLY, "members", ["r%d" % i for i in range(257)], "at most 256", False),
        (REPLY, "members", "r1", "expected a list of robot ids", False),
        (REPLY, "time_scale", 1.5, ">= 0 and <= 1", True),
        (REPLY, "time_scale", -0.01, ">= 0 and <= 1", True),
        (REPLY, "time_scale", INF, ">= 0", True),
        (REPLY, "time_scale", True, ">= 0", False),
    ],
)
def test_every_refusal_names_its_field(msg, field, value, fragment, out_of_range):
    bad = msg._replace(**{field: value})
    with pytest.raises(EncodeError) as info:
        encode(bad)
    assert info.value.field == field and fragment in str(info.value), str(info.value)
    data = frame(msg)
    data[field] = value
    with pytest.raises(DecodeError) as info:
        decode(pack(data))
    assert info.value.field == field and fragment in str(info.value), str(info.value)
    assert isinstance(info.value, OutOfRangeError) is out_of_range


@pytest.mark.parametrize("msg", [REQUEST, REPLY], ids=["request", "reply"])
def test_a_missing_field_is_named(msg):
    for name in msg._fields:
        data = frame(msg)
        del data[name]
        with pytest.raises(DecodeError, match="field %r: missing" % name):
            decode(pack(data))


def test_an_unknown_extra_field_is_ignored_and_extras_are_refused():
    data = frame(REQUEST)
    data["future"] = [1, 2]
    assert decode(pack(data)) == REQUEST
    with pytest.raises(EncodeError, match="no optional field"):
        encode(REQUEST, extras={"state_seq": 3})


# ------------------------------------------------------------------ formation_wire


def test_read_request_never_raises_and_gives_the_reason():
    assert read_request(encode(REQUEST)) == (REQUEST, "")
    for junk in (b"", b"\xc1", encode(REPLY), pack({"v": 1, "kind": "formation_request"})):
        request, reason = read_request(junk)
        assert request is None and reason.startswith("bad formation request: ")
    assert "field 'kind'" in read_request(encode(REPLY))[1]


def test_reply_payload_answers_the_request_with_the_view():
    got = read_reply(reply_payload("coord", 3.0, REQUEST, True, "", VIEW))
    assert (got.id, got.seq, got.t, got.ok, got.reason) == ("coord", 5, 3.0, True, "")
    assert (got.mode, got.names, got.members) == ("running", list(VIEW.names), ["r1", "r2"])
    assert got.reference == list(VIEW.reference) and got.targets == list(VIEW.targets)
    # numpy-like numbers and an undecodable request (seq 0); a long reason is one line, cut
    import numpy as np

    view = VIEW._replace(reference=np.array(VIEW.reference), time_scale=np.float64(1.0000001))
    got = read_reply(reply_payload("coord", 3.0, None, False, "a\nb " * 200, view))
    assert got.seq == 0 and not got.ok and got.time_scale == 1.0
    assert len(got.reason) == MAX_REASON_LEN and "\n" not in got.reason
    assert got.reason.endswith("...")
    with pytest.raises(EncodeError, match="one per name"):
        reply_payload("coord", 3.0, REQUEST, True, "", VIEW._replace(targets=(1.0,)))
    with pytest.raises(EncodeError, match="time_scale"):
        reply_payload("coord", 3.0, REQUEST, True, "", VIEW._replace(time_scale=math.nan))


def test_request_payload_and_its_limits():
    got = decode(request_payload("operator", 9, 1.5, {"d_c": 0.5}, 2.0))
    assert got == FormationRequest("operator", 9, 1.5, {"d_c": 0.5}, 2.0)
    assert decode(request_payload("operator", 1, 0.0)).set == {}
    with pytest.raises(EncodeError, match="over_s"):
        request_payload("operator", 1, 0.0, {"d_c": 1.0}, 601.0)
    with pytest.raises(EncodeError, match="set"):
        request_payload("operator", 1, 0.0, {"d_c": math.inf})
    with pytest.raises(DecodeError):
        read_reply(encode(REQUEST))


# ------------------------------------------------------------------ in-process bus


def test_the_inproc_bus_hands_requests_to_the_coordinator_and_returns_the_reply():
    bus = InProcBus()
    link = bus.coordinator_link()
    assert link.formation_requests() == []
    call = bus.submit_formation(encode(REQUEST))
    assert call.reply is None and not call.answered
    ((payload, reply),) = link.formation_requests()
    assert payload == encode(REQUEST)
    assert link.formation_requests() == []  # handed out once
    reply(reply_payload("coord", 1.0, read_request(payload)[0], True, "", VIEW))
    reply(b"second")  # ignored: one reply per request
    assert call.answered and read_reply(call.reply).seq == REQUEST.seq


def test_links_without_formation_requests_return_none():
    from protocol.link import CoordinatorLink

    class Minimal(CoordinatorLink):
        def send(self, robot_id, channel, payload, now_s):
            pass

        def publish_status(self, payload, now_s):
            pass

        def receive(self, now_s):
            return []

        def present_robots(self):
            return frozenset()

    assert Minimal().formation_requests() == []
    assert codec.OPTIONAL_DEFAULTS.get("formation_request") is None
