"""Coordinator runtime: presence, info discovery, rate/loss/round-trip tracking, the two
degraded modes, and delay compensation (virtual clock, in-process bus)."""

import gc
import math

import numpy as np
import pytest

from coordinator.modes import Mode
from coordinator.track import RobotTrack
from protocol import codec
from protocol.messages import Info, State
from tests.coordinator.test_runtime import TICK_S, Lockstep


def state(seq, cmd_seq=-1, pose=(0.0, 0.0, 0.0), twist=(0.0, 0.0), flags=()):
    return State(
        id="r1",
        seq=seq,
        t=0.0,
        pose=list(pose),
        twist=list(twist),
        wheel_speeds=[0.0, 0.0],
        cmd_seq=cmd_seq,
        flags=list(flags),
    )


# ---------------------------------------------------------------- RobotTrack arithmetic
def test_rate_and_loss_from_seq_gaps_over_the_window():
    """The status's rate and loss are the SeqWindow's (protocol/seq_window.py), ``lost``
    is cumulative."""
    track = RobotTrack("r1")
    assert track.rate_hz(0.0) is None and track.loss(0.0) is None  # nothing heard yet
    # 40 Hz for 2 s, every 4th state lost: seq 0..79, 60 received
    received = [seq for seq in range(80) if seq % 4 != 3]
    for seq in received:
        track.accept(state(seq), seq * 0.025)
    now = 79 * 0.025
    # window (now - 2 s, now] holds every state so far, heard for 1.975 s: 60 of 0..78
    assert track.rate_hz(now) == pytest.approx(60 / 1.975)  # 30.4 Hz
    assert track.loss(now) == pytest.approx(1.0 - 60 / 79.0)  # 0..78 sent, 60 received
    assert track.lost == 19  # one gap of 1 after every third state: seqs 3, 7, ..., 75
    # silence: the window empties, nothing arrives (0 Hz) and the loss is unknown
    assert track.rate_hz(now + 2.1) == 0.0 and track.loss(now + 2.1) is None
    assert track.lost == 19  # (cumulative: the silence is counted once states resume)
    track.accept(state(200), now + 2.2)
    assert track.lost == 19 + 200 - 78 - 1
    # the window's loss counts the silence too: 79..199 missing since 78, the newest
    # state before the window (it used to say 0.0 -- a partition longer than the window
    # hidden, issue 20.4)
    assert track.loss(now + 2.2) == pytest.approx(121 / 122.0)


def test_a_track_keeps_no_containers_a_garbage_collection_walks():
    """What a track keeps per state and per command (the 2 s window, the 128 commands
    sent) must not be containers the cyclic collector traverses: with 1000 robots those
    made every full collection ~16 ms (11 ms of it these), a 25 ms p99 tick.  An array
    holds raw numbers (the collector sees no elements in it); a plain dict of numbers is
    untracked by the first collection."""
    track = RobotTrack("r1")
    for seq in range(200):
        track.sent(seq, seq * 0.025)
        track.accept(state(seq, cmd_seq=seq - 1), seq * 0.025 + 0.01)
    gc.collect()
    assert len(track._sent) == 128  # SENT_MEMORY, the newest
    assert min(track._sent) == 200 - 128
    assert not gc.is_tracked(track._sent)
    window = track.window
    for numbers in (window._times, window._seqs):
        assert all(isinstance(ref, type) for ref in gc.get_referents(numbers))
    assert not hasattr(window, "__dict__")  # (slots: no dict to track either)
    kept = len(window._times)
    assert kept == len(window._seqs) and 79 <= kept <= 80  # 2 s at 40 Hz
    assert list(window._seqs) == list(range(200 - kept, 200))
    assert track.rate_hz(199 * 0.025 + 0.01) == pytest.approx(kept / 2.0)
    assert track.loss(199 * 0.025 + 0.01) == 0.0


def test_round_trip_is_the_median_time_from_a_command_to_its_first_echo():
    track = RobotTrack("r1")
    for k, delay in enumerate((0.10, 0.12, 0.30, 0.11, 0.13)):
        t_sent = float(k)
        track.sent(100 + k, t_sent)
        track.accept(state(2 * k, cmd_seq=100 + k), t_sent + delay)
        track.accept(state(2 * k + 1, cmd_seq=100 + k), t_sent + delay + 0.025)  # echo again
    # samples 0.10, 0.12, 0.30, 0.11, 0.13 (repeated echoes do not count): median 0.12
    assert track.rtt_s == pytest.approx(0.12)


def test_prediction_moves_the_pose_along_an_arc_by_age_plus_half_the_round_trip():
    track = RobotTrack("r1")
    track.sent(7, 0.0)
    track.accept(state(1, cmd_seq=7, pose=(1.0, 2.0, 0.0), twist=(0.2, 0.0)), 0.1)
    # rtt = 0.1 s; at now = 0.15 the state is 0.05 s old: horizon 0.05 + 0.05 = 0.1 s
    # straight: x = 1.0 + 0.2 * 0.1 = 1.02
    assert track.predicted_pose(0.15) == pytest.approx((1.02, 2.0, 0.0))
    track.accept(state(2, cmd_seq=7, pose=(0.0, 0.0, 0.0), twist=(0.1, 1.0)), 0.2)
    # turning: horizon 0 + 0.05; ds = 0.005 m, dq = 0.05 rad, radius 0.1 m
    # x = 0.1 sin(0.05) = 0.0049979, y = 0.1 (1 - cos(0.05)) = 0.000124974
    x, y, q = track.predicted_pose(0.2)
    assert (x, y, q) == pytest.approx((0.1 * math.sin(0.05), 0.1 * (1 - math.cos(0.05)), 0.05))
    # the horizon is capped at 0.5 s: 10 s old, 0.1 m/s -> 0.05 m, not 1 m
    track.accept(state(3, cmd_seq=7, pose=(0.0, 0.0, 0.0), twist=(0.1, 0.0)), 1.0)
    assert track.predicted_pose(11.0)[0] == pytest.approx(0.05)


# ------------------------------------------------------------- discovery and presence
def test_info_is_requested_when_a_robot_appears_and_shows_in_status():
    sim = Lockstep()
    sim.run(0.5)
    track = sim.coordinator.tracks["r1"]
    assert track.present and track.info is not None
    assert track.info.backend == "ideal"
    entry = sim.status().robots["r1"]
    assert entry["present"] and entry["ok"] and entry["backend"] == "ideal"
    assert entry["fault"] == ""
    assert entry["rate_hz"] > 0 and entry["loss"] == 0.0 and entry["lost"] == 0
    assert entry["rtt_s"] is not None and 0.0 < entry["rtt_s"] < 0.1


def test_a_fault_flag_change_triggers_a_new_info_request():
    sim = Lockstep()
    sim.run(1.0)
    fault = {"direction": "both", "delay_s": 0.02}
    # what the agent publishes while a fault is active: the flag, and the spec in info
    sim.bus._info["r1"] = codec.encode(
        Info(
            id="r1",
            seq=0,
            t=0.0,
            backend="ideal",
            version="x",
            wheel_radius_m=0.028,
            wheel_separation_m=0.118,
            max_wheel_speed_radps=15.0,
            fault=fault,
        )
    )
    good = sim.coordinator.tracks["r1"].state
    sim.bus._to_coordinator.append(
        ("r1", "state", codec.encode(good._replace(seq=good.seq + 1000, flags=["fault"])))
    )
    sim.coordinator.step(sim.now)  # takes the flagged state, asks for info
    sim.coordinator.step(sim.now + TICK_S)  # takes the reply
    assert sim.coordinator.tracks["r1"].fault_text == "delay_s=0.02 direction=both"
    assert sim.status().robots["r1"]["fault"] == "delay_s=0.02 direction=both"


def test_a_robot_whose_token_disappears_degrades_the_cluster_at_once():
    sim = Lockstep()
    sim.run(5.0)
    assert sim.coordinator.mode == Mode.RUNNING
    sim.agents["r2"].link.close()  # the token goes with the link (a killed process)
    sim.frozen = {"r2"}
    sim.run(2 * 0.025)  # within two coordinator ticks, long before state_timeout_s
    assert sim.coordinator.mode == Mode.DEGRADED
    assert "r2: no liveliness token" in sim.coordinator.degraded_reason
    entry = sim.status().robots["r2"]
    assert entry["present"] is False and entry["ok"] is False


def test_waiting_needs_every_robot_present():
    sim = Lockstep()
    sim.agents["r2"].link.close()
    sim.frozen = {"r2"}
    sim.run(1.0)
    assert sim.coordinator.mode == Mode.WAITING


# ------------------------------------------------------------------ the degraded modes
def hold_run(mode, away_s=3.0):
    sim = Lockstep(state_timeout_s=0.3, degraded_mode=mode)
    sim.run(10.0)
    sim.frozen = {"r2"}
    sim.run(0.3 + 2 * 0.025)
    assert sim.coordinator.mode == Mode.DEGRADED
    r1_start = np.array(sim.agents["r1"].core.pose)
    sim.run(away_s)
    return sim, np.array(sim.agents["r1"].core.pose) - r1_start


@pytest.mark.parametrize("mode", ["hold", "stop"])
def test_the_others_wait_in_shape_while_a_robot_is_missing(mode):
    sim, moved = hold_run(mode)
    assert np.hypot(moved[0], moved[1]) < 0.005  # r1 stays put (ideal plant: < 5 mm)
    assert abs(moved[2]) < 0.1  # and barely turns
    # the missing robot is told to stop in both modes
    commands = sim.bus._to_agent["r2"]
    last = codec.decode(commands[-1][1], expected_kind="cmd")
    assert last.twist == [0.0, 0.0]
    sim.frozen = set()
    sim.run(10.0)
    status = sim.status()
    assert status.mode == Mode.RUNNING
    err = dict(zip(status.names, status.error))
    assert abs(err["d_c"]) < 0.01 and abs(err["Q_c"]) < 0.05


def test_hold_keeps_controlling_the_present_robot_and_stop_does_not():
    """In hold the present robot is still commanded by the controller (it returns to its
    place when moved); in stop it only ever gets zero commands."""
    for mode, expect_active in (("hold", True), ("stop", False)):
        sim, _ = hold_run(mode, away_s=0.5)
        # r1's odometry says it slid 5 cm sideways (as after a push with wheel slip)
        sim.agents["r1"].core.odometry.x_m += 0.05
        twists = []
        for _ in range(40):  # 1 s of coordinator ticks
            sim.run(0.025)
            twists.append(tuple(sim.coordinator.last_command[0]))
        moving = any(abs(v) > 1e-6 or abs(w) > 1e-6 for v, w in twists)
        assert moving == expect_active, (mode, twists[-5:])


# ----------------------------------------------------------------- delay compensation
def test_delay_compensation_changes_only_what_the_controller_sees():
    on, off = Lockstep(delay_compensation=True), Lockstep(delay_compensation=False)
    for sim in (on, off):
        sim.run(12.0)  # converged: both drive north along the line
        sim.coordinator._ingest(sim.now)
    now = on.now + 0.02
    assert np.allclose(off.coordinator.measurement(now).r, off.coordinator.robot_vector())
    predicted = on.coordinator.measurement(now).r
    reported = on.coordinator.robot_vector()
    ahead = predicted - reported
    # both robots drive north (+y) at about 0.1 m/s: the prediction is ahead in y only
    for i in range(2):
        assert ahead[3 * i + 1] > 0.0 and abs(ahead[3 * i]) < 0.5 * ahead[3 * i + 1]


def test_a_robot_that_stops_hearing_commands_degrades_the_cluster():
    """A one-way partition (commands lost, states still arriving): the robot's watchdog
    trips, its states say so, and the coordinator treats it as missing until a command
    gets through again."""
    sim = Lockstep(state_timeout_s=0.3)
    sim.run(10.0)
    agent = sim.agents["r1"]
    inbox = agent.link.receive  # the commands sent to r1 are lost from now on
    agent.link.receive = lambda now_s: (inbox(now_s), [])[1]
    sim.run(0.25 + 0.05 + 0.025)  # cmd_timeout_s + an agent period + a coordinator period
    assert "watchdog" in agent.core.flags
    assert sim.coordinator.mode == Mode.DEGRADED
    assert "r1: its command watchdog tripped" in sim.coordinator.degraded_reason
    agent.link.receive = inbox  # commands get through again
    sim.run(0.2)
    assert sim.coordinator.mode == Mode.RUNNING and "watchdog" not in agent.core.flags


def test_a_restarted_agent_is_taken_back_although_its_seq_starts_again():
    from agents.runtime import AgentRuntime

    sim = Lockstep()
    sim.run(5.0)
    old = sim.agents["r2"]
    old_seq = sim.coordinator.tracks["r2"].state.seq
    assert old_seq > 100
    old.link.close()  # killed: the token goes
    sim.frozen = {"r2"}
    sim.run(0.5)
    assert sim.coordinator.mode == Mode.DEGRADED
    # the same robot, a new agent process: its states count from 1 again
    sim.agents["r2"] = AgentRuntime(old.config, old.core, sim.bus.agent_link("r2"))
    sim.frozen = set()
    sim.run(1.0)
    track = sim.coordinator.tracks["r2"]
    assert track.state.seq < 100 and sim.coordinator.mode == Mode.RUNNING
    assert track.loss(sim.now) == 0.0  # the numbering of the old incarnation is gone
    # outside the rejoin window (2 s) a seq going back is a stale frame again
    sim.run(1.5)
    before = sim.coordinator.rejected.get("stale_seq", 0)
    newest = track.state.seq
    sim.bus._to_coordinator.append(("r2", "state", codec.encode(track.state._replace(seq=1))))
    sim.run(0.1)
    assert sim.coordinator.rejected["stale_seq"] == before + 1
    assert track.state.seq > newest  # the live numbering goes on


def test_a_restarted_live_agent_numbering_from_its_start_time_is_a_new_incarnation():
    """A live agent seeds its state seq from the wall clock (microseconds): restarted, its
    seq jumps *up* by ~10^6 per second of its life; that is a new incarnation, not
    millions of lost states."""
    from agents.runtime import AgentRuntime

    sim = Lockstep()
    sim.run(2.0)
    old = sim.agents["r2"]
    track = sim.coordinator.tracks["r2"]
    lost_before = track.lost
    old.link.close()
    sim.frozen = {"r2"}
    sim.run(0.5)
    seed = 1_766_200_000_000_000  # a start time in microseconds
    sim.agents["r2"] = AgentRuntime(
        old.config, old.core, sim.bus.agent_link("r2"), first_state_seq=seed
    )
    sim.frozen = set()
    sim.run(1.0)
    assert track.state.seq > seed and sim.coordinator.mode == Mode.RUNNING
    assert track.lost == lost_before and track.loss(sim.now) == 0.0
    assert "seq_jump" not in sim.coordinator.rejected


def test_a_duplicated_state_in_the_rejoin_window_is_a_duplicate_not_a_new_incarnation():
    """A state delivered twice (the fault layer's ``duplicate``) right after the robot's
    token appeared -- the start, a restarted coordinator or router -- is refused as stale:
    taken as a new incarnation it was counted as one more state received (found by
    benchmarks/soak.py: the coordinator accounted for more states than were published)."""
    sim = Lockstep()
    sim.run(0.5)  # within the rejoin window of the start
    track = sim.coordinator.tracks["r2"]
    assert sim.now <= track.rejoined_until_s
    states, lost, newest = track.states, track.lost, track.state.seq
    # (first in the queue: right behind the original, as the duplicate arrives)
    sim.bus._to_coordinator.appendleft(("r2", "state", codec.encode(track.state)))
    sim.run(0.025)  # (one coordinator tick)
    assert sim.coordinator.rejected["stale_seq"] == 1
    assert track.states - states == track.state.seq - newest  # each new state once
    assert track.lost == lost


def test_a_forged_state_far_ahead_is_refused_and_one_near_ahead_locks_out_briefly():
    """One forged state frame cannot lock a robot's states out: far ahead (more states
    than the agent can have published since its last) it is refused as ``seq_jump``;
    a forged one close ahead is accepted, the real states are then stale, and after
    REJOIN_WINDOW_S without an accepted state the real numbering is taken again."""
    from coordinator.runtime import REJOIN_WINDOW_S

    sim = Lockstep()
    sim.run(REJOIN_WINDOW_S + 0.5)  # past the start's rejoin window
    track = sim.coordinator.tracks["r2"]
    real = track.state.seq
    forged = codec.encode(track.state._replace(seq=2**53 - 2))
    sim.bus._to_coordinator.append(("r2", "state", forged))
    sim.run(0.1)
    assert sim.coordinator.rejected["seq_jump"] == 1
    assert real < track.state.seq < real + 100  # the real numbering goes on
    assert track.lost == 0

    near = codec.encode(track.state._replace(seq=track.state.seq + 500))
    sim.bus._to_coordinator.append(("r2", "state", near))
    sim.run(0.1)
    assert sim.coordinator.rejected.get("stale_seq", 0) > 0  # the real ones, for now
    sim.run(REJOIN_WINDOW_S + 0.1)
    newest = track.state.seq
    sim.run(0.2)
    assert track.state.seq > newest and track.state.seq < real + 500  # the real again
    assert sim.coordinator.mode == Mode.RUNNING


def test_the_prediction_leaves_out_one_control_period_of_the_round_trip():
    track = RobotTrack("r1")
    track.sent(7, 0.0)
    track.accept(state(1, cmd_seq=7, pose=(0.0, 0.0, 0.0), twist=(0.2, 0.0)), 0.1)
    # rtt 0.1 s, loop 0.025 s: horizon = age 0 + (0.1 - 0.025) / 2 = 0.0375 s
    # x = 0.2 m/s * 0.0375 s = 0.0075 m
    assert track.predicted_pose(0.1, loop_s=0.025)[0] == pytest.approx(0.0075)
    # a round trip shorter than the loop predicts by the age alone (never backwards)
    assert track.predicted_pose(0.1, loop_s=0.5)[0] == 0.0
