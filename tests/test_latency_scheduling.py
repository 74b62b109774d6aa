"""Loop-latency scheduling on a fake clock (issue 9): the agents' state phase does not
follow a single late command, and the coordinator's event-driven driver answers the
states a late tick went without at once and waits for states a stall delayed together.
No timing assertions: every time here is virtual."""

import pytest

from tests.agents.test_agent_runtime import Rig as AgentRig
from tests.agents.test_agent_runtime import cmd_for_state
from tests.coordinator.test_runtime_woken import PERIOD, Rig, rounds

# ------------------------------------------------------------------ agent state phase


def aligned_agent():
    """An agent whose states go out at 0, 25, 50, 75 ms, each answered 2 ms later."""
    rig = AgentRig()
    runtime = rig.runtime
    runtime.follow_commands = True
    for k in range(4):
        runtime.step(0.025 * k)
        assert rig.runtime._state_seq == k + 1
        cmd_for_state(rig, k + 1, seq=k + 1)
        runtime.ingest(0.025 * k + 0.002)
        assert runtime.next_state_due_s() == pytest.approx(0.025 * (k + 1))
    return rig


def test_one_late_command_does_not_move_the_state_phase():
    rig = aligned_agent()
    runtime = rig.runtime
    runtime.step(0.1)  # state 5
    cmd_for_state(rig, 5, seq=5)
    runtime.ingest(0.108)  # a hiccup: 8 ms instead of 2 (following it: due at 0.131)
    assert runtime.next_state_due_s() == pytest.approx(0.125)
    runtime.step(0.125)  # state 6: on time
    assert runtime._state_seq == 6
    cmd_for_state(rig, 6, seq=6)
    runtime.ingest(0.127)
    assert runtime.next_state_due_s() == pytest.approx(0.150)


def test_a_lasting_shift_of_the_commands_is_followed():
    rig = aligned_agent()
    runtime = rig.runtime
    runtime.step(0.1)
    cmd_for_state(rig, 5, seq=5)
    runtime.ingest(0.108)  # 6 ms later than the phase: one vote
    assert runtime.next_state_due_s() == pytest.approx(0.125)
    runtime.step(0.125)
    cmd_for_state(rig, 6, seq=6)
    runtime.ingest(0.133)  # again: the majority, the phase moves by 6 ms
    assert runtime.next_state_due_s() == pytest.approx(0.156)


def test_a_second_command_for_the_same_state_is_no_second_vote():
    rig = aligned_agent()
    runtime = rig.runtime
    runtime.step(0.1)  # state 5
    cmd_for_state(rig, 5, seq=5)
    runtime.ingest(0.108)  # late by 6 ms: one vote
    cmd_for_state(rig, 5, seq=6)  # the coordinator ticked again on state 5 (catching up)
    runtime.ingest(0.110)
    assert runtime.loop_latency.count == 6  # (recorded: a command computed from it)
    assert runtime.next_state_due_s() == pytest.approx(0.125)


# ------------------------------------------------------- coordinator's woken driver


def test_a_late_tick_is_followed_by_a_catch_up_tick_for_the_state_it_missed():
    arrivals = rounds(12, late=(6,))  # r2's state of round 6 comes 12 ms late
    rig = Rig(arrivals)
    rig.run(0.3)
    late_r2 = 0.001 + 6 * PERIOD + 0.0005 + 0.012
    previous = 0.001 + 5 * PERIOD + 0.0005
    # the late tick at its deadline (without r2), then one the moment r2's state is in
    assert previous + 1.2 * PERIOD == pytest.approx(max(t for t in rig.ticks if t < late_r2 - 1e-9))
    assert any(abs(t - late_r2) < 1e-9 for t in rig.ticks)
    # and the next regular tick keeps the cadence: right after round 7 completes
    after = min(t for t in rig.ticks if t > late_r2 + 1e-9)
    assert after == pytest.approx(0.001 + 7 * PERIOD + 0.0005)


def test_states_delayed_together_get_one_tick_not_a_late_one_before_them():
    stall = 0.012  # every state of round 6 delayed alike (a stall of the host)
    arrivals = sorted(
        (t + (stall if abs(t - (0.001 + 6 * PERIOD)) < 0.002 else 0.0), rid)
        for t, rid in rounds(12)
    )
    rig = Rig(arrivals)
    rig.run(0.3)
    previous = 0.001 + 5 * PERIOD + 0.0005
    bunch_done = 0.001 + 6 * PERIOD + 0.0005 + stall
    between = [t for t in rig.ticks if previous + 1e-9 < t < bunch_done - 1e-9]
    assert between == []  # no tick on the old states at the 1.2-period deadline
    assert any(abs(t - bunch_done) < 1e-9 for t in rig.ticks)


def test_a_silent_round_still_ticks_at_the_quiet_deadline():
    from coordinator.realtime import QUIET_TICK_FRACTION

    arrivals = [a for a in rounds(12) if a[0] < 0.001 + 6 * PERIOD - 0.002]
    rig = Rig(arrivals)  # both robots fall silent after round 5
    rig.run(0.3)
    previous = 0.001 + 5 * PERIOD + 0.0005
    after = min(t for t in rig.ticks if t > previous + 1e-9)
    assert after == pytest.approx(previous + (1.0 + QUIET_TICK_FRACTION) * PERIOD)
