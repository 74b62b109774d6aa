"""Property tests: hostile frames fed to an AgentRuntime and a CoordinatorRuntime on an
in-process bus never raise, never change the robot's applied command or the
coordinator's robot vector unless the frame is a valid, fresh, in-range message for that
robot, and every other frame is counted (exactly one rejection per frame).

Frames: random bytes; valid frames of every kind with bit flips, truncations, inserted or
deleted bytes; decoded frames with fields deleted, added, or swapped for values of
another type; valid msgpack of the wrong shape; valid messages with out-of-range values;
wrong robot ids; stale and huge ``seq``.  ``benchmarks/fuzz_campaign.py`` runs the same
kinds of frames against real processes.
"""

import math

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.backends.ideal import IdealBackend
from agents.config import AGENT_SCHEMA
from agents.core import AgentCore
from agents.runtime import AgentRuntime
from agents.watchdog import FAULT_MAX_SEQ_JUMP, FAULT_REPLAY_KEPT, FAULT_REPLAY_SPAN, MAX_SEQ_JUMP
from coordinator.modes import Mode
from coordinator.runtime import REJOIN_WINDOW_S
from protocol import codec
from protocol.errors import ConfigError, DecodeError
from protocol.faults import LinkFaults
from protocol.faulty_link import FaultyAgentLink
from protocol.inproc import InProcBus
from protocol.link import CMD, FAULT
from protocol.messages import Cmd, Fault, Info, State, Status
from protocol.seq_window import MAX_STATE_RATE_HZ, STATE_JUMP_SLACK
from tests.coordinator.test_runtime import Lockstep

pytestmark = pytest.mark.slow

FUZZ = settings(
    deadline=None,
    max_examples=150,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

# ------------------------------------------------------------------------ frames

ids = st.one_of(st.just("r1"), st.sampled_from(["r1", "r2", "r9", "x" * 32, "coordinator"]))
seqs = st.one_of(
    st.integers(min_value=0, max_value=200), st.integers(min_value=0, max_value=2**53 - 1)
)
small = st.floats(min_value=-2.0, max_value=2.0)
angles = st.floats(min_value=-math.pi, max_value=math.pi)
ttls = st.floats(min_value=1e-3, max_value=10.0)

cmds = st.builds(Cmd, ids, seqs, small, st.tuples(small, small).map(list), ttls)
states = st.builds(
    State,
    ids,
    seqs,
    small,
    st.tuples(small, small, angles).map(list),
    st.tuples(small, small).map(list),
    st.tuples(small, small).map(list),
    st.integers(min_value=-1, max_value=2**40),
    st.lists(st.sampled_from(["watchdog", "saturated", "fault", "x"]), max_size=3),
)
fault_specs = st.one_of(
    st.just({}),
    st.fixed_dictionaries({"loss": st.floats(min_value=0.0, max_value=1.0)}),
    st.fixed_dictionaries({"partition": st.booleans()}),
    st.fixed_dictionaries({"bogus": st.integers(min_value=-1000, max_value=1000)}),
    st.fixed_dictionaries({"delay_s": st.floats(min_value=-1.0, max_value=100.0)}),
)
faults = st.builds(Fault, ids, seqs, small, fault_specs)
infos = st.builds(
    Info,
    ids,
    st.just(0),
    small,
    st.just("sim"),
    st.just("0.1.0"),
    st.floats(min_value=0.01, max_value=1.0),
    st.floats(min_value=0.05, max_value=1.0),
    st.floats(min_value=1.0, max_value=50.0),
    st.just({}),
)
statuses = st.builds(
    Status,
    st.just("coordinator"),
    seqs,
    small,
    st.just("running"),
    st.just(["x_c"]),
    st.just([0.0]),
    st.just([0.0]),
    st.just([0.0]),
    st.just({}),
)
messages = st.one_of(cmds, states, faults, infos, statuses)

hostile = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(min_value=-(2**63), max_value=2**64 - 1),
        st.floats(),
        st.text(max_size=20),
        st.binary(max_size=20),
    ),
    lambda children: st.one_of(
        st.lists(children, max_size=4), st.dictionaries(st.text(max_size=6), children, max_size=4)
    ),
    max_leaves=12,
)

# values out of range for one field of a kind
OUT_OF_RANGE = {
    "cmd": [
        ("twist", [150.0, 0.0]),
        ("twist", [0.0, 5e3]),
        ("twist", [float("nan"), 0.0]),
        ("ttl_s", 0.0),
        ("ttl_s", 1e6),
        ("ttl_s", float("inf")),
        ("seq", 2**53),
        ("seq", 2**64 - 1),
        ("seq", -1),
        ("t", float("nan")),
    ],
    "state": [
        ("pose", [0.0, 0.0, 4.0]),
        ("pose", [1e7, 0.0, 0.0]),
        ("pose", [0.0, float("inf"), 0.0]),
        ("twist", [1e3, 0.0]),
        ("wheel_speeds", [1e4, 0.0]),
        ("cmd_seq", -2),
        ("cmd_seq", 2**60),
        ("seq", 2**53),
    ],
    "fault": [("seq", 2**63), ("t", float("-inf"))],
    "info": [("wheel_radius_m", 1e3), ("max_wheel_speed_radps", -1.0)],
    "status": [("seq", 2**53)],
}


def _pack(obj):
    try:
        return msgpack.packb(obj, use_bin_type=True)
    except (OverflowError, ValueError, TypeError):
        return b"\xc1"


@st.composite
def frames(draw, msg_strategy=messages):
    """One hostile (or occasionally valid) frame, as bytes."""
    how = draw(
        st.sampled_from(
            [
                "random",
                "flip",
                "truncate",
                "splice",
                "delete",
                "swap",
                "extra",
                "shape",
                "range",
                "valid",
            ]
        )
    )
    if how == "random":
        return draw(st.binary(max_size=200))
    if how == "shape":  # valid msgpack, not a frame
        return _pack(draw(st.one_of(hostile, st.lists(hostile, max_size=3))))
    msg = draw(msg_strategy)
    data = codec.encode(msg)
    if how == "valid":
        return data
    if how == "flip":
        out = bytearray(data)
        for _ in range(draw(st.integers(min_value=1, max_value=3))):
            i = draw(st.integers(min_value=0, max_value=len(out) - 1))
            out[i] ^= 1 << draw(st.integers(min_value=0, max_value=7))
        return bytes(out)
    if how == "truncate":
        return data[: draw(st.integers(min_value=0, max_value=len(data) - 1))]
    if how == "splice":
        i = draw(st.integers(min_value=0, max_value=len(data)))
        j = draw(st.integers(min_value=i, max_value=min(len(data), i + 4)))
        return data[:i] + draw(st.binary(max_size=4)) + data[j:]
    frame = msgpack.unpackb(data, raw=False)
    keys = sorted(frame)
    if how == "delete":
        del frame[draw(st.sampled_from(keys))]
    elif how == "swap":
        frame[draw(st.sampled_from(keys))] = draw(hostile)
    elif how == "extra":
        frame[draw(st.text(max_size=8))] = draw(hostile)
    elif how == "range":
        field, value = draw(st.sampled_from(OUT_OF_RANGE[frame["kind"]]))
        frame[field] = value
    return _pack(frame)


def decoded(data, kind):
    try:
        return codec.decode(data, expected_kind=kind)
    except DecodeError:
        return None


def total(counts):
    return sum(counts.values())


# ------------------------------------------------------------------------ the agent


def make_agent():
    cfg = AGENT_SCHEMA.defaults()._replace(robot_id="r1", cmd_timeout_s=10.0)
    bus = InProcBus()
    hw = IdealBackend(
        cfg.wheel_radius_m, cfg.wheel_separation_m, cfg.full_duty_speed_radps, (0.0, 0.0, 0.0)
    )
    runtime = AgentRuntime(cfg, AgentCore(cfg, hw), FaultyAgentLink(bus.agent_link("r1")))
    coord = bus.coordinator_link()
    coord.send("r1", CMD, codec.encode(Cmd("r1", 100, 0.0, [0.1, 0.0], 10.0)), 0.0)
    runtime.step(0.0)
    assert runtime.core.watchdog.last_seq == 100
    return runtime, coord


agent_frames = st.tuples(
    st.sampled_from([CMD, FAULT]), frames(st.one_of(cmds, faults, states, messages))
)


@FUZZ
@given(st.lists(agent_frames, min_size=1, max_size=12))
def test_agent_rejects_and_counts_every_frame_that_is_not_a_fresh_valid_command(items):
    runtime, coord = make_agent()
    now = 0.0
    seen = []  # the fault seqs taken (docs/protocol.md "Fault frame order")
    for channel, data in items:
        watchdog = runtime.core.watchdog
        before = (watchdog.last_seq, watchdog.twist)
        faults_before = runtime.link.faults
        rejected = total(runtime.rejected)
        msg = decoded(data, "cmd" if channel == CMD else "fault")
        now += 0.01
        coord.send("r1", channel, data, now)
        runtime.step(now)  # never raises
        ours = msg is not None and msg.id == "r1"
        if channel == CMD and ours and 0 < msg.seq - before[0] <= MAX_SEQ_JUMP:
            assert watchdog.last_seq == msg.seq and watchdog.twist == tuple(msg.twist)
            assert total(runtime.rejected) == rejected
            continue
        if channel == FAULT and ours:
            newest = max(seen) if seen else None
            in_window = newest is None or (
                msg.seq not in seen[-FAULT_REPLAY_KEPT:]
                and msg.seq > newest - FAULT_REPLAY_SPAN
                and msg.seq - newest <= FAULT_MAX_SEQ_JUMP
            )
            try:
                LinkFaults.from_dict(msg.spec)
            except ConfigError:
                pass
            else:
                if in_window:  # a valid, new fault for this robot is applied, not rejected
                    seen.append(msg.seq)
                    assert total(runtime.rejected) == rejected
                    assert (watchdog.last_seq, watchdog.twist) == before
                    # clear it again (a fault in force may rightly drop the next frames)
                    clear = max(seen) + 1
                    seen.append(clear)
                    coord.send("r1", FAULT, codec.encode(Fault("r1", clear, 0.0, {})), now)
                    runtime.step(now)
                    assert total(runtime.rejected) == rejected and not runtime.fault_active
                    continue
        assert total(runtime.rejected) == rejected + 1, (channel, data, runtime.rejected)
        assert (watchdog.last_seq, watchdog.twist) == before
        assert runtime.link.faults == faults_before
    assert "error" not in runtime.rejected


# ------------------------------------------------------------------ the coordinator

_SIM = []


def running_coordinator():
    """One converged two-robot Lockstep, shared by the examples (checks are relative)."""
    if not _SIM:
        sim = Lockstep()
        sim.run(2.0)
        sim.coordinator._ingest(sim.now)
        assert sim.coordinator.mode == Mode.RUNNING
        _SIM.append(sim)
    return _SIM[0]


def state_like(rid_strategy):
    """States whose seq is near the current one of r1/r2 (so some are fresh)."""
    return st.builds(
        State,
        rid_strategy,
        st.integers(min_value=0, max_value=400),
        small,
        st.tuples(small, small, angles).map(list),
        st.tuples(small, small).map(list),
        st.tuples(small, small).map(list),
        st.integers(min_value=-1, max_value=10),
        st.just([]),
    )


coordinator_frames = st.tuples(
    st.sampled_from(["r1", "r2", "r1", "r2", "r9", "bad id", "r1/state"]),
    st.sampled_from(["state", "truth", "info"]),
    frames(st.one_of(state_like(st.sampled_from(["r1", "r2", "r3"])), infos, messages)),
)


@FUZZ
@given(st.lists(coordinator_frames, min_size=1, max_size=12))
def test_coordinator_rejects_and_counts_every_frame_that_is_not_a_fresh_valid_state(items):
    sim = running_coordinator()
    coordinator = sim.coordinator
    for key_id, channel, data in items:
        track = coordinator.tracks.get(key_id)
        vector = coordinator.robot_vector().copy()
        seq = track.state.seq if track is not None else None
        truth_seq = track.truth_seq if track is not None else None
        rejected = total(coordinator.rejected)
        msg = decoded(data, "info" if channel == "info" else "state")
        ours = track is not None and msg is not None and msg.id == key_id
        taken = False
        if ours and channel == "state":
            # docs/protocol.md "State order" (judged before the frame arrives): the next
            # state of this incarnation (ahead, by no more than the agent can have
            # published), or a new incarnation (any other seq) while the token is new or
            # gone or the robot was silent
            age_s = track.age_s(sim.now)
            renew = (
                sim.now <= track.rejoined_until_s or not track.present or age_s >= REJOIN_WINDOW_S
            )
            plausible = msg.seq - seq - 1 <= MAX_STATE_RATE_HZ * age_s + STATE_JUMP_SLACK
            taken = (msg.seq > seq and plausible) or (msg.seq != seq and renew)
        sim.bus._to_coordinator.append((key_id, channel, data))
        coordinator._ingest(sim.now)  # never raises
        if taken:
            assert track.state == msg
            i = coordinator.robot_ids.index(key_id)
            expected = vector.copy()
            expected[3 * i : 3 * i + 3] = msg.pose
            assert list(coordinator.robot_vector()) == list(expected)
            assert total(coordinator.rejected) == rejected
            continue
        assert list(coordinator.robot_vector()) == list(vector)
        if ours and (
            channel == "info" or (channel == "truth" and (truth_seq is None or msg.seq > truth_seq))
        ):
            assert total(coordinator.rejected) == rejected  # taken (never for control)
            continue
        assert total(coordinator.rejected) == rejected + 1, (key_id, channel, data)
    sim.coordinator.step(sim.now)  # and the loop still runs
    sim.k += 5
    assert "error" not in coordinator.rejected
