"""The codec's value limits (protocol/messages.py docstring): every number out of its
range is refused by decode with an OutOfRangeError (a DecodeError) naming the field, and by
encode with an EncodeError; values on the limits are accepted; both the fast path and
the general checks agree."""

import math

import msgpack
import pytest

from protocol import codec
from protocol.codec import EncodeError, OutOfRangeError, decode, encode
from protocol.errors import DecodeError
from protocol.messages import (
    MAX_POSITION_M,
    MAX_ROBOT_STR_LEN,
    MAX_SPEED_MPS,
    MAX_TTL_S,
    MAX_WHEEL_SPEED_RADPS,
    MAX_YAW_RATE_RADPS,
    SEQ_LIMIT,
    Cmd,
    Info,
    State,
    Status,
)

NAN, INF = float("nan"), float("inf")
CMD = Cmd("r1", 7, 12.5, [0.1, -0.2], 0.2)
STATE = State("r1", 3, 1.5, [0.1, 0.2, 0.3], [0.05, 0.01], [1.0, 1.2], 6, ["watchdog"])
INFO = Info("r1", 0, 0.0, "sim", "0.1.0", 0.028, 0.118, 15.0, {})
STATUS = Status(
    "coordinator",
    1,
    2.0,
    "running",
    ["x_c"],
    [0.1],
    [0.2],
    [0.1],
    {"r1": {"fault": "", "age_s": 0.02}},
)


def frame_with(msg, field, value):
    """The msgpack bytes of ``msg`` with ``field`` set to ``value`` (no validation)."""
    frame = msgpack.unpackb(encode(msg), raw=False)
    frame[field] = value
    return msgpack.packb(frame, use_bin_type=True)


def test_limits_are_what_the_docstrings_say():
    assert SEQ_LIMIT == 2**53
    assert (MAX_SPEED_MPS, MAX_YAW_RATE_RADPS, MAX_WHEEL_SPEED_RADPS) == (100.0, 1000.0, 1000.0)
    assert (MAX_POSITION_M, MAX_TTL_S, MAX_ROBOT_STR_LEN) == (1e6, 10.0, 256)
    assert issubclass(OutOfRangeError, DecodeError)


OUT_OF_RANGE = [
    # (message, field, value, fragment of the error message)
    (CMD, "twist", [100.000001, 0.0], "item 0 is 100.000001, outside [-100, 100] m/s"),
    (CMD, "twist", [-1e9, 0.0], "item 0"),
    (CMD, "twist", [0.0, 1000.5], "item 1 is 1000.5, outside [-1000, 1000] rad/s"),
    (CMD, "twist", [0.0, -1e300], "item 1"),
    (CMD, "twist", [NAN, 0.0], "item 0 is nan"),
    (CMD, "twist", [0.0, -INF], "item 1 is -inf"),
    (CMD, "twist", [2**63, 0.0], "item 0"),
    (CMD, "ttl_s", 0.0, "> 0 and <= 10 s"),
    (CMD, "ttl_s", -1.0, "> 0 and <= 10 s"),
    (CMD, "ttl_s", 10.5, "> 0 and <= 10 s"),
    (CMD, "ttl_s", 3600, "> 0 and <= 10 s"),
    (CMD, "ttl_s", INF, "> 0"),
    (CMD, "ttl_s", NAN, "> 0"),
    (CMD, "seq", 2**53, "expected an int in [0, 2**53)"),
    (CMD, "seq", 2**64 - 1, "expected an int in [0, 2**53)"),
    (CMD, "seq", -1, "expected an int in [0, 2**53)"),
    (CMD, "seq", -(2**63), "expected an int in [0, 2**53)"),
    (CMD, "t", NAN, "finite number"),
    (CMD, "t", -INF, "finite number"),
    (STATE, "pose", [0.0, 0.0, math.pi + 1e-9], "item 2"),
    (STATE, "pose", [0.0, 0.0, -4.0], "item 2 is -4.0, outside [-3.14159, 3.14159] rad"),
    (STATE, "pose", [0.0, 0.0, 7.0], "item 2"),
    (STATE, "pose", [1e6 + 1, 0.0, 0.0], "item 0"),
    (STATE, "pose", [0.0, -2e6, 0.0], "item 1 is -2000000.0, outside [-1e+06, 1e+06] m"),
    (STATE, "pose", [0.0, NAN, 0.0], "item 1 is nan"),
    (STATE, "twist", [101.0, 0.0], "item 0"),
    (STATE, "twist", [0.0, INF], "item 1"),
    (STATE, "wheel_speeds", [1000.1, 0.0], "item 0"),
    (STATE, "wheel_speeds", [0.0, -5e3], "item 1"),
    (STATE, "cmd_seq", -2, "expected an int in [-1, 2**53)"),
    (STATE, "cmd_seq", -(10**12), "expected an int in [-1, 2**53)"),
    (STATE, "cmd_seq", 2**53, "expected an int in [-1, 2**53)"),
    (STATE, "seq", 2**60, "expected an int in [0, 2**53)"),
    (STATE, "t", INF, "finite number"),
    (INFO, "wheel_radius_m", 0.0, "> 0 and <= 10 m"),
    (INFO, "wheel_radius_m", 10.01, "> 0 and <= 10 m"),
    (INFO, "wheel_separation_m", 1e3, "> 0 and <= 100 m"),
    (INFO, "max_wheel_speed_radps", 1001, "> 0 and <= 1000 rad/s"),
    (INFO, "max_wheel_speed_radps", NAN, "> 0"),
    (STATUS, "cluster", [NAN], "item 0"),
    (STATUS, "error", [INF], "item 0"),
]


@pytest.mark.parametrize("msg, field, value, fragment", OUT_OF_RANGE)
def test_out_of_range_values_are_refused_naming_the_field(msg, field, value, fragment):
    with pytest.raises(OutOfRangeError) as info:
        decode(frame_with(msg, field, value), expected_kind=msg.KIND)
    assert info.value.field == field
    assert str(info.value).startswith("field %r: " % field)
    assert fragment in str(info.value)
    with pytest.raises(EncodeError) as info:
        encode(msg._replace(**{field: value}))
    assert info.value.field == field


WRONG_TYPE = [  # right range, wrong type: a DecodeError, not an OutOfRangeError
    (CMD, "twist", [True, 0.0]),
    (CMD, "twist", ["1", 0.0]),
    (CMD, "ttl_s", None),
    (CMD, "seq", 1.0),
    (CMD, "seq", True),
    (STATE, "pose", [0.0, 0.0, None]),
    (STATE, "cmd_seq", "-1"),
    (INFO, "wheel_radius_m", False),
    (CMD, "twist", [0.1]),
]


@pytest.mark.parametrize("msg, field, value", WRONG_TYPE)
def test_wrong_types_are_decode_errors_not_range_errors(msg, field, value):
    with pytest.raises(DecodeError) as info:
        decode(frame_with(msg, field, value))
    assert not isinstance(info.value, OutOfRangeError)
    assert info.value.field == field


ON_THE_LIMITS = [
    CMD._replace(twist=[100.0, -1000.0], ttl_s=10.0),
    CMD._replace(twist=[-100.0, 1000.0], ttl_s=5e-324),
    CMD._replace(seq=2**53 - 1),
    STATE._replace(
        pose=[1e6, -1e6, math.pi],
        twist=[100.0, -1000.0],
        wheel_speeds=[1000.0, -1000.0],
        cmd_seq=2**53 - 1,
    ),
    STATE._replace(pose=[-1e6, 1e6, -math.pi], cmd_seq=-1, seq=0),
    INFO._replace(wheel_radius_m=10.0, wheel_separation_m=100.0, max_wheel_speed_radps=1000.0),
    STATUS._replace(robots={"r1": {"fault": "x" * 256, "l": ["y" * 256]}}),
]


@pytest.mark.parametrize("msg", ON_THE_LIMITS)
def test_values_on_the_limits_are_accepted(msg):
    assert decode(encode(msg), expected_kind=msg.KIND) == msg


@pytest.mark.parametrize("value", ["x" * 257, ["y" * 257]])
def test_status_robot_strings_are_limited(value):
    bad = STATUS._replace(robots={"r1": {"fault": value}})
    with pytest.raises(EncodeError) as info:
        encode(bad)
    assert info.value.field == "robots"
    frame = frame_with(STATUS, "robots", {"r1": {"fault": value}})
    with pytest.raises(DecodeError, match="at most 256 characters"):
        decode(frame)


@pytest.mark.parametrize("msg, field, value, fragment", OUT_OF_RANGE)
def test_general_path_refuses_the_same(monkeypatch, msg, field, value, fragment):
    """Without the fast paths (the general checks alone) the verdict is the same."""
    monkeypatch.setattr(codec, "_HOT", {})
    with pytest.raises(OutOfRangeError, match=r"field %r" % field):
        decode(frame_with(msg, field, value))


@pytest.mark.parametrize("msg", ON_THE_LIMITS)
def test_general_path_accepts_the_limits(monkeypatch, msg):
    monkeypatch.setattr(codec, "_HOT", {})
    assert decode(encode(msg)) == msg
