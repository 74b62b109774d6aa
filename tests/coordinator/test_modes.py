"""The coordinator's mode machine: the whole transition and tick-action tables, the
degraded reason texts, and the modes' wire texts."""

import json
import math

import pytest

from coordinator.modes import Action, Mode, NotOk, tick_action, transition
from protocol import codec
from protocol.messages import Status

GONE = NotOk("r1", present=False, reported=True, stale=False, age_s=0.1, watchdog=False)
SILENT = NotOk("r2", present=True, reported=False, stale=True, age_s=math.inf, watchdog=False)
STALE = NotOk("r3", present=True, reported=True, stale=True, age_s=0.4567, watchdog=True)
TRIPPED = NotOk("r4", present=True, reported=True, stale=False, age_s=0.02, watchdog=True)


@pytest.mark.parametrize(
    "mode,all_ok,expected",
    [
        (Mode.WAITING, True, Mode.RUNNING),
        (Mode.WAITING, False, Mode.WAITING),
        (Mode.RUNNING, True, Mode.RUNNING),
        (Mode.RUNNING, False, Mode.DEGRADED),
        (Mode.DEGRADED, True, Mode.RUNNING),
        (Mode.DEGRADED, False, Mode.DEGRADED),
        (Mode.STOPPED, True, Mode.STOPPED),
        (Mode.STOPPED, False, Mode.STOPPED),
    ],
)
def test_transition_table(mode, all_ok, expected):
    result = transition(mode, [] if all_ok else [GONE])
    assert result.mode is expected
    entering_degraded = expected is Mode.DEGRADED and mode is not Mode.DEGRADED
    assert result.reason == ("r1: no liveliness token" if entering_degraded else "")


def test_every_mode_is_in_the_table():
    for mode in Mode:
        assert transition(mode, []).mode in Mode
        assert transition(mode, [TRIPPED]).mode in Mode


def test_the_degraded_reason_names_every_robot_in_order_by_its_first_fault():
    result = transition(Mode.RUNNING, [GONE, SILENT, STALE, TRIPPED])
    assert result.mode is Mode.DEGRADED
    assert result.reason == (
        "r1: no liveliness token; r2: no state yet; r3: no state for 0.46 s; "
        "r4: its command watchdog tripped"
    )


@pytest.mark.parametrize(
    "mode,degraded_mode,expected",
    [
        (Mode.WAITING, "hold", Action.IDLE),
        (Mode.WAITING, "stop", Action.IDLE),
        (Mode.RUNNING, "hold", Action.CONTROL),
        (Mode.RUNNING, "stop", Action.CONTROL),
        (Mode.DEGRADED, "hold", Action.HOLD),
        (Mode.DEGRADED, "stop", Action.STOP),
        (Mode.STOPPED, "hold", Action.IDLE),
        (Mode.STOPPED, "stop", Action.IDLE),
    ],
)
def test_tick_action_table(mode, degraded_mode, expected):
    assert tick_action(mode, degraded_mode) is expected


def test_modes_are_their_wire_texts():
    assert [m.value for m in Mode] == ["waiting", "running", "degraded", "reformed", "stopped"]
    for mode in Mode:
        assert mode == mode.value and str(mode) == mode.value
        assert "%s" % mode == mode.value and f"{mode}" == mode.value
        assert json.dumps(mode) == '"%s"' % mode.value
    assert Mode("degraded") is Mode.DEGRADED


def test_a_status_carries_the_same_bytes_for_a_mode_and_its_text():
    def status(mode):
        return Status(
            id="c", seq=1, t=0.0, mode=mode, names=[], cluster=[], reference=[], error=[], robots={}
        )

    assert codec.encode(status(Mode.RUNNING.value)) == codec.encode(status("running"))
    assert codec.decode(codec.encode(status(Mode.RUNNING.value))).mode == Mode.RUNNING
