"""The coordinator rejects, counts (per reason and per robot) and logs once what it cannot
decode or what does not belong -- states, truths and infos -- and never lets a frame, or
a controller's nonsense, stop its loop."""

import json
import logging
import math

import msgpack
import numpy as np
import pytest

from coordinator.modes import Mode
from coordinator.realtime import run_realtime
from protocol import codec
from protocol.messages import Info, State
from tests.coordinator.test_runtime import Lockstep

LOGGER = "coordinator.runtime"


def running():
    """A converging two-robot cluster, its inputs taken in: returns the Lockstep."""
    sim = Lockstep()
    sim.run(3.0)
    sim.coordinator._ingest(sim.now)
    assert sim.coordinator.mode == Mode.RUNNING
    return sim


def raw_state(state, **fields):
    """``state`` packed without validation, ``fields`` overriding its values."""
    frame = msgpack.unpackb(codec.encode(state), raw=False)
    frame.update(fields)
    return msgpack.packb(frame, use_bin_type=True)


def inject(sim, *items):
    sim.bus._to_coordinator.extend(items)
    sim.coordinator._ingest(sim.now)


@pytest.mark.parametrize(
    "fields",
    [
        {"pose": [0.0, 0.0, 3.5]},
        {"pose": [0.0, 0.0, -math.pi - 0.01]},
        {"pose": [2e6, 0.0, 0.0]},
        {"pose": [float("nan"), 0.0, 0.0]},
        {"twist": [500.0, 0.0]},
        {"twist": [0.0, float("-inf")]},
        {"wheel_speeds": [0.0, 1e5]},
        {"cmd_seq": -2},
        {"cmd_seq": 2**53},
        {"seq": 2**53},
        {"t": float("inf")},
    ],
)
def test_out_of_range_states_are_rejected_and_change_nothing(fields):
    sim = running()
    track = sim.coordinator.tracks["r1"]
    before = sim.coordinator.robot_vector().copy()
    good = track.state
    rejected = track.rejected
    values = {"seq": good.seq + 1, "pose": [9.0, 9.0, 0.0]}  # fresh, and far away...
    values.update(fields)  # ...but one value out of range
    inject(sim, ("r1", "state", raw_state(good, **values)))
    assert sim.coordinator.rejected == {"out_of_range": 1}
    assert track.rejected == rejected + 1
    assert track.state is good
    np.testing.assert_allclose(sim.coordinator.robot_vector(), before)
    sim.run(0.5)
    assert sim.coordinator.mode == Mode.RUNNING
    assert sim.status().robots["r1"]["rejected"] == rejected + 1


def test_truth_frames_are_checked_like_states():
    sim = running()
    track = sim.coordinator.tracks["r1"]
    truth = track.truth
    assert truth is not None and track.truth_seq is not None
    seq = track.truth_seq
    good = track.state
    frames = [
        ("r1", "truth", b"\xc1"),  # decode
        ("r1", "truth", raw_state(good, seq=seq + 1, pose=[0.0, 0.0, 4.0])),  # range
        (
            "r1",
            "truth",
            codec.encode(
                good._replace(
                    id="r2",
                    seq=seq + 1,  # wrong id
                    pose=[5.0, 5.0, 0.0],
                )
            ),
        ),
        ("r1", "truth", codec.encode(good._replace(seq=seq, pose=[6.0, 6.0, 0.0]))),  # stale
        ("r9", "truth", codec.encode(good._replace(id="r9"))),  # unknown
    ]
    inject(sim, *frames)
    assert sim.coordinator.rejected == {
        "decode": 1,
        "out_of_range": 1,
        "wrong_id": 1,
        "stale_seq": 1,
        "unknown_robot": 1,
    }
    assert track.truth == truth and track.truth_seq == seq
    # a fresh one is taken
    inject(sim, ("r1", "truth", codec.encode(good._replace(seq=seq + 5, pose=[1.0, 2.0, 0.5]))))
    assert track.truth == (1.0, 2.0, 0.5)


def test_truth_seq_may_restart_with_a_rejoining_agent():
    sim = running()
    track = sim.coordinator.tracks["r1"]
    track.rejoined_until_s = sim.now + 1.0  # as when its token came back
    good = track.state
    inject(sim, ("r1", "truth", codec.encode(good._replace(seq=1, pose=[1.0, 1.0, 0.0]))))
    assert sim.coordinator.rejected == {}
    assert track.truth == (1.0, 1.0, 0.0) and track.truth_seq == 1


def test_bad_info_frames_are_counted_per_robot():
    sim = running()
    track = sim.coordinator.tracks["r2"]
    info = track.info
    rejected = track.rejected
    bad_range = msgpack.unpackb(codec.encode(info), raw=False)
    bad_range["wheel_radius_m"] = 50.0
    inject(
        sim,
        ("r2", "info", b"junk"),
        ("r2", "info", msgpack.packb(bad_range, use_bin_type=True)),
        ("r2", "info", codec.encode(info._replace(id="r1"))),
    )
    assert sim.coordinator.rejected == {"decode": 1, "out_of_range": 1, "wrong_id": 1}
    assert track.rejected == rejected + 3
    assert track.info is info


def test_long_fault_texts_are_cut_to_what_a_status_carries():
    sim = running()
    spec = dict(("key_%02d" % i, "v" * 200) for i in range(10))
    info = Info("r1", 0, 0.0, "sim", "x", 0.028, 0.118, 15.0, spec)
    inject(sim, ("r1", "info", codec.encode(info)))
    assert len(sim.coordinator.tracks["r1"].fault_text) == 256
    sim.run(0.2)
    assert len(sim.status().robots["r1"]["fault"]) == 256


def test_other_channels_and_odd_robot_ids_are_counted():
    sim = running()
    good = sim.coordinator.tracks["r1"].state
    inject(
        sim,
        ("r1", "cmd", b"x"),
        ("r1", "status", b"x"),
        (None, "state", codec.encode(good)),
        (("r1",), "state", b"x"),
        ("r1/x", "state", b"x"),
        ("", "state", b"x"),
    )
    assert sim.coordinator.rejected == {"channel": 2, "unknown_robot": 4}
    assert sim.coordinator.tracks["r1"].rejected == 2


def test_an_unexpected_error_in_one_frame_is_counted_and_the_loop_goes_on(caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    sim = running()

    def broken(*_args):
        raise RuntimeError("boom")

    sim.coordinator._take_state = broken
    sim.run(0.2)
    assert sim.coordinator.rejected["error"] >= 2
    warnings = [r for r in caplog.records if r.name == LOGGER and "(error)" in r.getMessage()]
    assert len(warnings) == 1 and warnings[0].exc_info is not None
    del sim.coordinator._take_state
    sim.run(0.5)
    assert sim.coordinator.mode == Mode.RUNNING


def test_each_reason_is_logged_once(caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    sim = running()
    good = sim.coordinator.tracks["r1"].state
    for _ in range(20):
        inject(
            sim,
            ("r1", "state", b"\xc1"),
            ("zz", "state", b""),
            ("r1", "state", raw_state(good, twist=[1e9, 0.0])),
        )
    assert sim.coordinator.rejected == {"decode": 20, "unknown_robot": 20, "out_of_range": 20}
    assert len([r for r in caplog.records if r.name == LOGGER]) == 3


class NonsenseController:
    """Gives NaN for robot 1 and an absurd speed for robot 2."""

    output = "twist"

    def __init__(self, inner):
        self.inner = inner

    def initial_memory(self):
        return self.inner.initial_memory()

    def step(self, memory, measurement, sample, dt):
        command, memory, info = self.inner.step(memory, measurement, sample, dt)
        return np.array([[float("nan"), 0.0], [1e6, -1e6]]), memory, info


def test_nonsense_commands_are_stopped_or_clipped_never_crash():
    sim = running()
    sim.coordinator.controller = NonsenseController(sim.coordinator.controller)
    sim.run(0.5)
    assert sim.coordinator.rejected["bad_command"] > 0
    assert sim.agents["r1"].core.watchdog.twist == (0.0, 0.0)
    assert sim.agents["r2"].core.watchdog.twist == (100.0, -1000.0)
    assert sim.agents["r1"].rejected == {} and sim.agents["r2"].rejected == {}


def test_a_status_the_codec_refuses_is_counted_not_raised():
    sim = running()
    sim.coordinator.names = ("x_c", "y_c", "bad name that is far too long" * 4, "d_c")
    sim.run(0.2)
    assert sim.coordinator.rejected["encode_failed"] > 0


def test_counters_are_logged_at_exit(caplog):
    caplog.set_level(logging.INFO, logger="coordinator.realtime")
    sim = running()
    sim.bus._to_coordinator.extend([("r1", "state", b"\xc1"), ("r7", "state", b"")])
    clock = iter([sim.now + 0.025 * i for i in range(100)])
    stops = iter([False, True])
    run_realtime(
        sim.coordinator,
        0.025,
        lambda: next(stops),
        clock=lambda: next(clock),
        sleep=lambda _s: None,
    )
    lines = [r.getMessage() for r in caplog.records if "coordinator counters: " in r.getMessage()]
    assert len(lines) == 1
    counters = json.loads(lines[0].split("coordinator counters: ", 1)[1])
    assert counters["rejected"] == {"decode": 1, "unknown_robot": 1}
    assert counters["robots"]["r1"]["rejected"] == 1
    assert counters == sim.coordinator.counters()


def test_valid_state_after_rejections_is_taken():
    sim = running()
    track = sim.coordinator.tracks["r1"]
    good = track.state
    inject(sim, ("r1", "state", raw_state(good, seq=good.seq + 1, pose=[0.0, 0.0, 9.0])))
    fresh = State(
        "r1", good.seq + 2, 0.0, [0.5, 0.5, 0.1], [0.0, 0.0], [0.0, 0.0], good.cmd_seq, []
    )
    inject(sim, ("r1", "state", codec.encode(fresh)))
    assert track.state == fresh
