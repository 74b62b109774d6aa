"""Property tests of the codec: only DecodeError ever escapes decode(); valid messages
round-trip exactly."""

import math

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import codec
from protocol.codec import decode, encode
from protocol.errors import DecodeError
from protocol.messages import Cmd, Fault, Info, State, Status

FUZZ = settings(deadline=None, max_examples=300, suppress_health_check=[HealthCheck.too_slow])

# ------------------------------------------------------------------ valid messages

ids = st.from_regex(r"[A-Za-z0-9_-]{1,32}", fullmatch=True)
seqs = st.integers(min_value=0, max_value=2**53 - 1)
finite = st.floats(allow_nan=False, allow_infinity=False)


def bounded(limit):
    return st.floats(min_value=-limit, max_value=limit)


def upto(limit):
    return st.floats(min_value=5e-324, max_value=limit)


poses = st.tuples(bounded(1e6), bounded(1e6), bounded(math.pi)).map(list)
twists = st.tuples(bounded(100.0), bounded(1000.0)).map(list)
wheel_speeds = st.tuples(bounded(1000.0), bounded(1000.0)).map(list)
text = st.text(min_size=1, max_size=64)
scalars = st.one_of(
    st.none(),
    st.booleans(),
    finite,
    st.integers(min_value=-(2**63), max_value=2**64 - 1),
    st.text(max_size=64),
)
specs = st.dictionaries(st.text(min_size=1, max_size=64), scalars, max_size=32)


def vec(n):
    return st.lists(finite, min_size=n, max_size=n)


states = st.builds(
    State,
    ids,
    seqs,
    finite,
    poses,
    twists,
    wheel_speeds,
    st.integers(min_value=-1, max_value=2**53 - 1),
    st.lists(st.text(min_size=1, max_size=32), max_size=16),
)
cmds = st.builds(Cmd, ids, seqs, finite, twists, upto(10.0))
infos = st.builds(Info, ids, seqs, finite, text, text, upto(10.0), upto(100.0), upto(1000.0), specs)
faults = st.builds(Fault, ids, seqs, finite, specs)


@st.composite
def statuses(draw):
    names = draw(st.lists(text, max_size=12))
    n = len(names)
    robot_values = st.one_of(scalars, st.lists(scalars, max_size=32))
    robots = draw(
        st.dictionaries(
            ids,
            st.dictionaries(st.text(min_size=1, max_size=64), robot_values, max_size=8),
            max_size=6,
        )
    )
    return Status(
        draw(ids),
        draw(seqs),
        draw(finite),
        draw(text),
        names,
        draw(vec(n)),
        draw(vec(n)),
        draw(vec(n)),
        robots,
    )


messages = st.one_of(states, cmds, infos, faults, statuses())


@FUZZ
@given(messages)
@pytest.mark.slow
def test_valid_messages_round_trip_exactly(msg):
    data = encode(msg)
    out = decode(data, expected_kind=msg.KIND)
    assert out == msg
    assert type(out) is type(msg)
    assert encode(out) == data


# ------------------------------------------------------------------ hostile input


def decode_or_decode_error(data):
    """Decode; the only acceptable failure is DecodeError."""
    try:
        return decode(data)
    except DecodeError:
        return None


@FUZZ
@given(st.binary(max_size=512))
def test_random_bytes_only_raise_decode_error(data):
    decode_or_decode_error(data)


@FUZZ
@given(st.binary(max_size=64))
def test_random_bytes_after_a_map_header_only_raise_decode_error(tail):
    decode_or_decode_error(b"\x83\xa1v\x01\xa4kind\xa5state" + tail)


@FUZZ
@given(messages)
@pytest.mark.slow
def test_every_truncated_frame_is_a_decode_error(msg):
    data = encode(msg)
    for end in range(len(data)):
        with pytest.raises(DecodeError):
            decode(data[:end])


def _pack_frame(frame, deep=None):
    """Pack ``frame``; ``deep=(key, depth)`` adds a value nested ``depth`` arrays deep."""
    packer = msgpack.Packer(use_bin_type=True)
    parts = [packer.pack_map_header(len(frame) + (1 if deep else 0))]
    for key, value in frame.items():
        parts.append(packer.pack(key))
        parts.append(packer.pack(value))
    if deep:
        key, depth = deep
        parts.append(packer.pack(key))
        parts.append(b"\x91" * depth + b"\xc0")
    return b"".join(parts)


msgpack_ints = st.integers(min_value=-(2**63), max_value=2**64 - 1)
hostile_values = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        msgpack_ints,
        st.floats(),
        st.text(max_size=40),
        st.binary(max_size=40),
    ),
    lambda children: st.one_of(
        st.lists(children, max_size=8),
        st.dictionaries(st.one_of(st.text(max_size=8), msgpack_ints), children, max_size=8),
    ),
    max_leaves=40,
)

mutations = st.one_of(
    st.tuples(st.just("delete"), st.integers(min_value=0), st.none()),
    st.tuples(st.just("set"), st.integers(min_value=0), hostile_values),
    st.tuples(st.just("deep"), st.integers(min_value=0), st.integers(min_value=1, max_value=3000)),
    st.tuples(st.just("extra"), st.text(max_size=12), hostile_values),
)


@FUZZ
@given(messages, st.lists(mutations, min_size=1, max_size=4))
@pytest.mark.slow
def test_mutated_frames_only_raise_decode_error(msg, ops):
    frame = msgpack.unpackb(encode(msg), raw=False)
    deep = None
    for op, where, value in ops:
        keys = sorted(frame)
        if op == "delete" and keys:
            del frame[keys[where % len(keys)]]
        elif op == "set" and keys:
            frame[keys[where % len(keys)]] = value
        elif op == "deep":
            key = keys[where % len(keys)] if keys else "pose"
            frame.pop(key, None)
            deep = (key, value)
        elif op == "extra":
            frame[where] = value
    try:
        data = _pack_frame(frame, deep)
    except (ValueError, OverflowError):  # msgpack refuses to pack it; nothing to test
        return
    out = decode_or_decode_error(data)
    if out is not None:  # whatever got through is a fully valid message
        assert type(out) is type(msg)
        assert decode(encode(out)) == out


def _unpackb_04(
    packed,
    use_list=True,
    encoding=None,
    max_str_len=None,
    max_bin_len=None,
    max_array_len=None,
    max_map_len=None,
    max_ext_len=None,
):
    """Stand-in for msgpack 0.4's unpackb: 0.4 keyword names, any map keys."""
    return msgpack.unpackb(
        packed,
        use_list=use_list,
        raw=encoding is None,
        strict_map_key=False,
        max_str_len=max_str_len,
        max_bin_len=max_bin_len,
        max_array_len=max_array_len,
        max_map_len=max_map_len,
        max_ext_len=max_ext_len,
    )


@FUZZ
@given(
    st.one_of(
        st.binary(max_size=256),
        st.builds(
            _pack_frame,
            st.dictionaries(
                st.one_of(
                    st.sampled_from(["v", "kind", "id", "seq", "t", "twist", "ttl_s"]), msgpack_ints
                ),
                hostile_values,
                max_size=8,
            ),
        ),
    )
)
@pytest.mark.slow
def test_msgpack_04_path_only_raises_decode_error(data):
    name, unpack = codec.make_unpacker(_unpackb_04)
    assert name == "encoding"
    original = codec._unpack
    codec._unpack = unpack
    try:
        decode_or_decode_error(data)
    finally:
        codec._unpack = original
