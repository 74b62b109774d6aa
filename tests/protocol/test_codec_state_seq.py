"""``Cmd.state_seq``: an optional field added to ``cmd`` frames (protocol/codec.py)."""

import msgpack
import pytest

from protocol import codec
from protocol.codec import EncodeError, decode, encode
from protocol.errors import DecodeError
from protocol.messages import Cmd

CMD = Cmd("r1", 7, 12.5, [0.1, -0.2], 0.2)


def test_state_seq_round_trip():
    data = encode(CMD, {"state_seq": 41})
    extras = {}
    assert decode(data, expected_kind="cmd", extras=extras) == CMD
    assert extras == {"state_seq": 41, "epoch": -1}
    assert msgpack.unpackb(data, raw=False)["state_seq"] == 41


@pytest.mark.parametrize("value", [0, 2**53 - 1])
def test_state_seq_boundaries(value):
    extras = {}
    decode(encode(CMD, {"state_seq": value}), extras=extras)
    assert extras["state_seq"] == value


def test_a_frame_without_state_seq_decodes_with_the_default():
    extras = {}
    assert decode(encode(CMD), extras=extras) == CMD
    assert extras == {"state_seq": -1, "epoch": -1}
    assert codec.OPTIONAL_DEFAULTS["cmd"] == {"state_seq": -1, "epoch": -1}


def test_the_default_leaves_the_frame_as_before():
    # docs/protocol.md section 6: the 75-byte example frame does not change
    assert encode(CMD, {"state_seq": -1}) == encode(CMD)
    assert len(encode(CMD)) == 75


def test_an_old_decoder_ignores_state_seq(monkeypatch):
    data = encode(CMD, {"state_seq": 41})
    monkeypatch.setattr(codec, "_OPTIONAL", {})  # a decoder from before the field
    assert decode(data, expected_kind="cmd") == CMD
    # and the general path (no fast path) of that decoder
    monkeypatch.setattr(codec, "_HOT", {})
    assert decode(data, expected_kind="cmd") == CMD


@pytest.mark.parametrize(
    "bad, error",
    [
        (-2, codec.OutOfRangeError),
        (2**53, codec.OutOfRangeError),
        (1.0, DecodeError),
        (True, DecodeError),
        ("7", DecodeError),
        (None, DecodeError),
    ],
)
def test_a_bad_state_seq_is_refused_both_ways(bad, error):
    with pytest.raises(EncodeError) as info:
        encode(CMD, {"state_seq": bad})
    assert info.value.field == "state_seq"
    frame = msgpack.unpackb(encode(CMD), raw=False)
    frame["state_seq"] = bad
    with pytest.raises(error) as info:
        decode(msgpack.packb(frame, use_bin_type=True))
    assert info.value.field == "state_seq"


def test_unknown_optional_fields_are_refused_by_encode():
    with pytest.raises(EncodeError) as info:
        encode(CMD, {"battery_v": 7.9})
    assert info.value.field == "battery_v"
    with pytest.raises(EncodeError):
        encode(codec.decode(encode(CMD)), {"state_seq": 1, "x": 1})


def test_other_kinds_have_no_optional_fields():
    from protocol.messages import Fault

    with pytest.raises(EncodeError):
        encode(Fault("r1", 1, 0.0, {}), {"state_seq": 1})
    extras = {}
    decode(encode(Fault("r1", 1, 0.0, {})), extras=extras)
    assert extras == {}


def test_the_agent_decodes_a_command_with_state_seq():
    from agents.backends.ideal import IdealBackend
    from agents.config import AGENT_SCHEMA
    from agents.core import AgentCore
    from agents.runtime import AgentRuntime
    from protocol.inproc import InProcBus

    cfg = AGENT_SCHEMA.defaults()
    bus = InProcBus()
    coord = bus.coordinator_link()
    agent = AgentRuntime(
        cfg,
        AgentCore(cfg, IdealBackend(cfg.wheel_radius_m, cfg.wheel_separation_m)),
        bus.agent_link(cfg.robot_id),
    )
    agent.step(0.0)
    coord.send("r1", "cmd", encode(CMD, {"state_seq": 1}), 0.0)
    agent.step(0.01)
    assert agent.commands_applied == 1 and agent.rejected == {}
    assert agent.core.cmd_seq == 7
