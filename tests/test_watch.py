"""``cluster watch``: rate, loss, age, fault re-query and rendering on a fake clock."""

import json

import pytest

from clusterspace import watch
from clusterspace.cli import build_parser
from clusterspace.watch import WatchModel, render_json, render_table
from protocol.errors import ConfigError
from protocol.messages import State, Status

PERIOD = 0.025  # 40 Hz, the agents' state period


def state(rid, seq, flags=()):
    return State(
        id=rid,
        seq=seq,
        t=0.0,
        pose=[0.0, 0.0, 0.0],
        twist=[0.0, 0.0],
        wheel_speeds=[0.0, 0.0],
        cmd_seq=-1,
        flags=list(flags),
    )


def feed(model, rid, seqs, t0=0.0, period=PERIOD, flags=()):
    """States with these seqs, one per period from t0; returns the time after the last."""
    t = t0
    for seq in seqs:
        model.on_state(state(rid, seq, flags), t)
        t += period
    return t


def test_steady_40_hz_without_loss():
    m = WatchModel("t")
    t = feed(m, "r1", range(1, 161))  # 4 s
    fig = m.robot_figures("r1", t)
    assert fig["rate_hz"] == pytest.approx(40.0, rel=0.02)
    assert fig["loss"] == 0.0 and fig["lost"] == 0
    assert fig["age_s"] == pytest.approx(PERIOD)
    assert fig["received"] == 160


def test_loss_from_seq_gaps_over_the_last_window():
    m = WatchModel("t")
    # seq 1..80 all arrive (first 2 s), then every 4th of 81..240 is lost (next 4 s)
    t = feed(m, "r1", range(1, 81))
    sent = range(81, 241)
    for seq in sent:
        if seq % 4:
            m.on_state(state("r1", seq), t)
        t += PERIOD
    fig = m.robot_figures("r1", t)
    assert fig["loss"] == pytest.approx(0.25, abs=0.02)  # the old, loss-free part aged out
    assert fig["rate_hz"] == pytest.approx(30.0, rel=0.03)


def test_duplicates_and_reordering_are_not_loss():
    m = WatchModel("t")
    seqs = []
    for seq in range(1, 40, 2):  # 60 frames, 1.5 s: all inside the window
        seqs += [seq + 1, seq, seq]  # swapped pair, one duplicated
    t = feed(m, "r1", seqs)
    fig = m.robot_figures("r1", t)
    assert fig["loss"] == 0.0 and fig["lost"] == 0


def test_age_grows_rate_decays_and_loss_becomes_unknown_when_states_stop():
    m = WatchModel("t")
    t = feed(m, "r1", range(1, 81))
    fig = m.robot_figures("r1", t + 1.0)
    assert fig["age_s"] == pytest.approx(1.0 + PERIOD)
    assert fig["rate_hz"] == pytest.approx(20.0, rel=0.05)  # half the window is silent
    fig = m.robot_figures("r1", t + 2.5)
    assert fig["rate_hz"] == 0.0
    assert fig["loss"] is None and fig["lost"] is None


def test_states_lost_during_a_silence_count_once_they_resume():
    m = WatchModel("t")
    t = feed(m, "r1", range(1, 81))  # 0 .. 2 s
    # 0.5 s of silence (seqs 81..100 lost), then 101..120 arrive
    t2 = feed(m, "r1", range(101, 121), t0=t + 0.5)
    fig = m.robot_figures("r1", t2)
    assert fig["lost"] == 20  # window (t2 - 2 s, t2]: seqs 41..80 and 101..120 arrived
    assert fig["loss"] == pytest.approx(20 / 80.0)
    assert fig["age_s"] == pytest.approx(PERIOD)


def test_rate_is_unknown_until_the_robot_was_watched_long_enough():
    m = WatchModel("t")
    m.on_state(state("r1", 1), 10.0)
    assert m.robot_figures("r1", 10.05)["rate_hz"] is None
    assert m.robot_figures("r1", 10.05)["loss"] == 0.0
    feed(m, "r1", range(2, 10), t0=10.025)
    assert m.robot_figures("r1", 10.25)["rate_hz"] == pytest.approx(9 / 0.25)


def test_an_agent_restart_starts_the_window_afresh():
    m = WatchModel("t")
    t = feed(m, "r1", range(500, 580))
    t = feed(m, "r1", range(1, 21), t0=t)
    fig = m.robot_figures("r1", t)
    assert fig["restarts"] == 1
    assert fig["loss"] == 0.0
    assert fig["rate_hz"] == pytest.approx(40.0, rel=0.05)


def test_flags_come_from_the_newest_state():
    m = WatchModel("t")
    m.on_state(state("r1", 2, ["watchdog"]), 1.0)
    m.on_state(state("r1", 1, []), 0.9)  # arrives late (older receive time): not newest
    assert m.robot_figures("r1", 1.1)["flags"] == ["watchdog"]
    m.on_state(state("r1", 3, ["saturated", "fault"]), 1.2)
    fig = m.robot_figures("r1", 1.3)
    assert fig["flags"] == ["saturated", "fault"] and fig["fault_flag"] is True


def test_fault_queries_are_due_when_first_seen_on_flag_change_and_periodically():
    m = WatchModel("t", fault_requery_s=3.0)
    assert m.due_fault_queries(0.0) == []
    m.on_presence("r2", False, 0.0)
    assert m.due_fault_queries(0.0) == []  # gone and silent: nothing to ask
    m.on_presence("r1", True, 0.0)
    assert m.due_fault_queries(0.0) == ["r1"]
    m.set_fault("r1", {}, 0.1)
    assert m.due_fault_queries(0.2) == []
    m.on_state(state("r1", 1, ["fault"]), 0.3)
    assert m.due_fault_queries(0.3) == ["r1"]  # the fault flag appeared
    m.set_fault("r1", {"loss": 0.3}, 0.35)
    m.on_state(state("r1", 2, ["fault"]), 0.4)
    assert m.due_fault_queries(0.4) == []
    assert m.due_fault_queries(3.35) == ["r1"]  # periodic
    m.set_fault("r1", {"loss": 0.3}, 3.4)
    m.on_state(state("r1", 3, []), 3.5)
    assert m.due_fault_queries(3.5) == ["r1"]  # the flag went away
    m.set_fault("r1", None, 3.6)
    assert m.robot_figures("r1", 3.6)["fault"] is None  # no reply: unknown


def test_a_fault_query_is_due_when_states_stop_and_when_they_resume():
    m = WatchModel("t", fault_requery_s=30.0)
    t = feed(m, "r1", range(1, 11)) - PERIOD  # the newest state's receive time
    m.set_fault("r1", {}, t)
    assert m.due_fault_queries(t + watch.STALE_S - 0.01) == []
    assert m.due_fault_queries(t + watch.STALE_S + 0.01) == ["r1"]  # a partition?
    m.set_fault("r1", {"partition": True}, t + 0.6)
    assert m.due_fault_queries(t + 1.0) == []
    m.on_state(state("r1", 50), t + 1.1)
    assert m.due_fault_queries(t + 1.1) == ["r1"]  # resumed


def status(robots, mode="running"):
    return Status(
        id="coordinator",
        seq=1,
        t=0.0,
        mode=mode,
        names=["x_c", "y_c"],
        cluster=[0.0, 0.0],
        reference=[0.0, 0.0],
        error=[0.01, -0.002],
        robots=robots,
    )


def test_snapshot_has_stable_keys_and_the_coordinators_figures_when_present():
    m = WatchModel("t")
    snap = m.snapshot(0.0)
    assert snap == {
        "cluster": "t",
        "mode": None,
        "errors": {},
        "status_age_s": None,
        "coordinator_present": None,
        "rejected": {},
        "robots": {},
    }
    m.on_status(
        status(
            {
                "r1": {"age_s": 0.02, "rate_hz": 39.5, "loss": 0.1, "flags": []},
                "r2": {"age_s": 0.03},
            }
        ),
        1.0,
    )
    m.on_presence("r1", True, 0.5)
    t = feed(m, "r1", range(1, 41), t0=0.0)
    snap = m.snapshot(t)
    assert snap["mode"] == "running"
    assert snap["errors"] == {"x_c": 0.01, "y_c": -0.002}
    assert snap["status_age_s"] == pytest.approx(0.0)
    assert sorted(snap["robots"]) == ["r1", "r2"]
    r1, r2 = snap["robots"]["r1"], snap["robots"]["r2"]
    keys = {
        "age_s",
        "rate_hz",
        "loss",
        "lost",
        "received",
        "restarts",
        "present",
        "flags",
        "fault",
        "fault_flag",
        "coordinator",
    }
    assert set(r1) == keys and set(r2) == keys
    assert r1["coordinator"] == {"age_s": 0.02, "rate_hz": 39.5, "loss": 0.1}
    assert r1["present"] is True and r1["rate_hz"] == pytest.approx(40.0, rel=0.05)
    assert r2["age_s"] is None and r2["present"] is None and r2["coordinator"] == {"age_s": 0.03}
    json.loads(render_json(snap))


def test_render_table():
    m = WatchModel("demo")
    m.on_status(status({"r1": {"age_s": 0.02, "rate_hz": 40.0}}), 0.0)
    m.on_presence("r1", True, 0.0)
    m.on_presence("r2", False, 0.0)
    feed(m, "r1", [1, 2, 4, 5], t0=0.0, flags=["fault"])
    m.set_fault("r1", {"direction": "both", "loss": 0.3}, 0.1)
    m.set_fault("r2", {}, 0.1)
    m.rejected.reject("bad_state", "x")
    text = render_table(m.snapshot(0.3))
    lines = text.splitlines()
    assert lines[0].startswith("cluster demo  mode running")
    assert "e_x_c=+0.010" in lines[1]
    r1 = [ln for ln in lines if ln.startswith("r1")][0]
    assert "yes" in r1 and "20.0%" in r1 and "fault" in r1 and "both: loss 30%" in r1
    assert "[coordinator: age_s=0.02 rate_hz=40]" in r1
    r2 = [ln for ln in lines if ln.startswith("r2")][0]
    assert r2.split()[:3] == ["r2", "NO", "-"]
    assert lines[-1] == "ignored frames: bad_state 1"
    assert "no robot seen yet" in render_table(WatchModel("x").snapshot(0.0))


def test_the_safety_column_shows_whether_the_filter_acts_on_each_robot():
    from protocol import codec

    m = WatchModel("demo")
    robots = {"r1": {"age_s": 0.02, "safety": True}, "r2": {"safety": False}, "r3": {}}
    # as a live watch gets it: through the codec
    m.on_status(codec.decode(codec.encode(status(robots)), expected_kind="status"), 0.0)
    lines = render_table(m.snapshot(0.1)).splitlines()
    header = [ln for ln in lines if ln.startswith("robot")][0]
    column = header.index("safety")
    cells = dict((ln.split()[0], ln[column : column + 6].strip()) for ln in lines[3:])
    assert cells == {"r1": "ACTING", "r2": "-", "r3": "?"}
    snap = m.snapshot(0.1)
    assert snap["robots"]["r1"]["coordinator"]["safety"] is True
    assert json.loads(render_json(snap))["robots"]["r2"]["coordinator"] == {"safety": False}
    # an older coordinator's status has no such key; no status at all: unknown too
    m = WatchModel("demo")
    feed(m, "r1", [1, 2])
    r1 = [ln for ln in render_table(m.snapshot(0.1)).splitlines() if ln.startswith("r1")][0]
    assert r1[column : column + 6].strip() == "?"


def test_render_json_has_no_nan():
    snap = WatchModel("t").snapshot(0.0)
    snap["mode"] = float("nan")
    assert json.loads(render_json(snap))["mode"] is None


def test_bad_frames_are_counted_and_logged_once(caplog):
    m = WatchModel("t")
    for _ in range(3):
        m.rejected.reject("bad_state", "junk")
    assert m.rejected == {"bad_state": 3}
    assert len([r for r in caplog.records if r.name == "clusterspace.watch"]) == 1


class Stop:
    def __call__(self):
        return False

    def wait(self, timeout_s):
        return False


@pytest.mark.parametrize("flag", ["--interval", "--collect"])
@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_bad_periods_are_config_errors(flag, value):
    args = build_parser().parse_args(["watch", flag, value])
    with pytest.raises(ConfigError, match=flag):
        watch.run(args, Stop())


def test_watch_parser_defaults():
    args = build_parser().parse_args(["watch"])
    assert args.router is None and args.cluster is None
    assert args.interval == watch.DEFAULT_INTERVAL_S and not args.json and not args.once
