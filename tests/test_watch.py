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
    assert fig["loss"] is None  # nothing in the window
    assert fig["lost"] == 0  # cumulative: none went missing
    assert WatchModel("t").snapshot(0.0)["robots"] == {}
    m.on_presence("r2", True, 0.0)
    assert m.robot_figures("r2", 0.0)["lost"] is None  # no state yet: unknown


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
        "status": "none",
        "mode": None,
        "last_mode": None,
        "errors": {},
        "status_age_s": None,
        "status_stale_s": watch.STATUS_STALE_MIN_S,
        "coordinator_present": None,
        "rejected": {},
        "clusters_seen": None,
        "robots": {},
    }
    m.on_status(
        status(
            {
                "r1": {"age_s": 0.02, "rate_hz": 39.5, "loss": 0.1, "lost": 7, "flags": []},
                "r2": {"age_s": 0.03},
            }
        ),
        1.0,
    )
    m.on_presence("r1", True, 0.5)
    t = feed(m, "r1", range(1, 41), t0=0.0)
    snap = m.snapshot(t)
    assert snap["status"] == "fresh" and snap["mode"] == "running"
    assert snap["errors"] == {"x_c": 0.01, "y_c": -0.002}
    assert snap["status_age_s"] == pytest.approx(0.0)
    assert sorted(snap["robots"]) == ["r1", "r2"]
    r1, r2 = snap["robots"]["r1"], snap["robots"]["r2"]
    keys = {
        "source",
        "age_s",
        "rate_hz",
        "loss",
        "lost",
        "watch",
        "received",
        "restarts",
        "present",
        "flags",
        "fault",
        "fault_flag",
        "coordinator",
    }
    assert set(r1) == keys and set(r2) == keys
    assert r1["coordinator"] == {"age_s": 0.02, "rate_hz": 39.5, "loss": 0.1, "lost": 7}
    # one set: the coordinator's; the own receive view kept apart
    assert r1["source"] == "coordinator"
    assert (r1["rate_hz"], r1["loss"], r1["lost"]) == (39.5, 0.1, 7)
    assert r1["watch"]["rate_hz"] == pytest.approx(40.0, rel=0.05)
    assert r1["watch"]["loss"] == 0.0 and r1["watch"]["lost"] == 0
    assert r1["present"] is True and r1["age_s"] == pytest.approx(PERIOD)
    # an entry without the figures (an older coordinator's): the watch's own
    assert r2["source"] == "watch" and r2["rate_hz"] is None and r2["lost"] is None
    assert r2["age_s"] is None and r2["present"] is None and r2["coordinator"] == {"age_s": 0.03}
    json.loads(render_json(snap))


def row(text, rid):
    return [ln for ln in text.splitlines() if ln.split()[:1] == [rid]][0]


def test_render_table():
    m = WatchModel("demo")
    m.on_status(status({"r1": {"age_s": 0.02, "rate_hz": 40.0, "loss": 0.0, "lost": 3}}), 0.0)
    m.on_presence("r1", True, 0.0)
    m.on_presence("r2", False, 0.0)
    feed(m, "r1", [1, 2, 4, 5], t0=0.0, flags=["fault"])
    m.set_fault("r1", {"direction": "both", "loss": 0.3}, 0.1)
    m.set_fault("r2", {}, 0.1)
    m.rejected.reject("bad_state", "x")
    m.rejected.reject("wrong_id", "x")
    text = render_table(m.snapshot(0.3), width=120)
    lines = text.splitlines()
    assert lines[0].startswith("cluster demo  mode running  status 300 ms old")
    assert lines[1] == "e_x_c=+0.010 m  e_y_c=-0.002 m"  # units on every number
    assert lines[2].split() == [
        "robot",
        "present",
        "age",
        "rate",
        "loss",
        "2s",
        "lost",
        "src",
        "ok",
        "safety",
        "flags",
        "fault",
    ]
    r1 = row(text, "r1")
    assert r1.split()[:8] == ["r1", "yes", "225", "ms", "40.0", "Hz", "0.0%", "3"]
    assert "coord" in r1 and "fault" in r1 and "both: loss 30%" in r1
    r2 = row(text, "r2")
    assert r2.split()[:5] == ["r2", "NO", "-", "-", "-"]
    assert lines[-1] == "ignored frames: bad_state 1, wrong_id 1"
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


# ------------------------------------------------ issue 20.4: what a new user saw


def test_a_partition_longer_than_the_window_still_counts_as_lost():
    # the watch's 2 s window alone hid a 2.5 s partition's lost states entirely
    m = WatchModel("t")
    t = feed(m, "r1", range(1, 81))  # 2 s of states
    t = feed(m, "r1", range(181, 201), t0=t + 2.5)  # 2.5 s partition: seqs 81..180 lost
    fig = m.robot_figures("r1", t)
    assert fig["source"] == "watch" and fig["lost"] == 100
    assert fig["restarts"] == 0


def test_the_lost_of_a_1_s_partition_stays_when_the_states_before_it_leave_the_window():
    m = WatchModel("t")
    t = feed(m, "r1", range(1, 81))
    t = feed(m, "r1", range(121, 141), t0=t + 1.0)  # 1 s partition: 81..120 lost
    assert m.robot_figures("r1", t)["lost"] == 40
    t = feed(m, "r1", range(141, 201), t0=t)  # 1.5 s later: 1..80 left the window
    fig = m.robot_figures("r1", t)
    assert fig["lost"] == 40
    assert fig["loss"] == 0.0  # the window's fraction: none missing in the last 2 s


def test_a_restart_after_a_long_silence_is_not_counted_as_lost():
    m = WatchModel("t")
    t = feed(m, "r1", range(1, 81))
    # restarted while silent: its seq numbers from its start time in microseconds
    t = feed(m, "r1", range(5_000_000, 5_000_020), t0=t + 3.0)
    fig = m.robot_figures("r1", t)
    assert fig["restarts"] == 1 and fig["lost"] == 0


def test_the_table_shows_one_set_of_figures_the_coordinators():
    m = WatchModel("demo")
    t = feed(m, "r1", range(1, 81))
    t = feed(m, "r1", range(187, 207), t0=t + 2.5)  # 106 lost, out of the watch's window
    entry = {"age_s": 0.02, "rate_hz": 10.0, "loss": 0.0, "lost": 106, "ok": True}
    m.on_status(status({"r1": entry}), t)
    text = render_table(m.snapshot(t), width=200)
    r1 = row(text, "r1")
    assert r1.split()[1:8] == ["?", "25", "ms", "10.0", "Hz", "0.0%", "106"]
    assert "coord" in r1 and "coordinator:" not in r1 and "lost_total" not in text
    assert text.count("%") == 1  # one loss figure, no second column to contradict it
    assert text.splitlines()[2].count("loss") == 1 and text.splitlines()[2].count("lost") == 1


def test_without_a_fresh_status_the_watchs_own_figures_are_shown_and_say_so():
    m = WatchModel("demo")
    m.on_status(status({"r1": {"rate_hz": 40.0, "loss": 0.5, "lost": 9}}), 0.0)
    t = feed(m, "r1", [1, 2, 4, 5])
    assert m.robot_figures("r1", t)["source"] == "coordinator"
    later = 15.1
    t = feed(m, "r1", [6, 7, 8, 9], t0=later - 0.1)
    fig = m.robot_figures("r1", later)
    assert fig["source"] == "watch" and fig["lost"] == 1 and fig["coordinator"] is None
    r1 = row(render_table(m.snapshot(later)), "r1")
    assert "watch" in r1 and "9" not in r1.split()[5:7]


def test_a_stale_status_shows_as_stale_not_as_the_last_mode():
    m = WatchModel("demo")
    assert "no status" in render_table(m.snapshot(0.0)).splitlines()[0]
    m.on_status(status({}), 0.0)
    fresh = render_table(m.snapshot(0.5)).splitlines()
    assert fresh[0] == "cluster demo  mode running  status 500 ms old" and "e_x_c" in fresh[1]
    snap = m.snapshot(15.1)
    assert snap["status"] == "stale" and snap["mode"] is None and snap["errors"] == {}
    assert snap["last_mode"] == "running"
    head = render_table(snap).splitlines()
    assert head[0] == "cluster demo  status STALE: 15.1 s old (last mode running)"
    assert not any("mode running " in ln or "e_x_c" in ln for ln in head)
    json.loads(render_json(snap))


def test_a_status_from_before_the_coordinator_went_away_is_stale_at_once():
    m = WatchModel("demo")
    m.on_coordinator_presence(True, 0.0)
    m.on_status(status({}), 0.1)
    m.on_coordinator_presence(False, 0.2)
    snap = m.snapshot(0.3)
    assert snap["status"] == "stale" and snap["mode"] is None
    assert render_table(snap).splitlines()[0] == (
        "cluster demo  status STALE: 200 ms old (last mode running)  coordinator gone"
    )
    m.on_status(status({}), 0.4)  # it publishes again (its token comes back, too)
    assert m.status_state(0.5) == "fresh"


def test_the_stale_bound_follows_a_slow_status_period():
    m = WatchModel("demo")
    m.on_status(status({}), 0.0)
    assert m.status_state(watch.STATUS_STALE_MIN_S + 0.01) == "stale"
    m.on_status(status({}), 0.5)  # one status every 0.5 s: stale after 1.5 s
    m.on_status(status({}), 1.0)
    assert m.status_state(1.0 + 1.4) == "fresh"
    assert m.status_state(1.0 + 1.6) == "stale"


def test_two_agents_with_one_id_give_one_notice_per_period_not_one_per_state(caplog):
    caplog.set_level("INFO", logger="clusterspace.watch")
    m = WatchModel("t")
    t = 0.0
    for i in range(400):  # 10 s at 40 Hz, the two agents' states interleaved
        m.on_state(state("r1", (1000 if i % 2 else 5_000_000) + i), t)
        t += PERIOD
        if i % 10 == 0:
            m.flush_notices(t)  # as the watch loop does
    m.flush_notices(t + watch.RESTART_NOTICE_S)
    notices = [r.getMessage() for r in caplog.records if "restart" in r.getMessage()]
    assert m.robots["r1"].restarts == 399
    assert 2 <= len(notices) <= 4, notices
    assert notices[0].startswith("robot r1 restarted")
    counted = [n for n in notices if "restarts in the last" in n]
    assert counted and "two agents with one id?" in counted[0]
    assert sum(int(n.split(": ")[1].split()[0]) for n in counted) == 398


def test_a_single_restart_is_logged_at_once(caplog):
    caplog.set_level("INFO", logger="clusterspace.watch")
    m = WatchModel("t")
    t = feed(m, "r1", range(500, 580))
    feed(m, "r1", range(1, 21), t0=t)
    m.flush_notices(t + 60.0)
    notices = [r.getMessage() for r in caplog.records if "restart" in r.getMessage()]
    assert notices == ["robot r1 restarted (state seq 1 after 579): rate and loss start afresh"]


def wide_model():
    m = WatchModel("demo")
    long_fault = {
        "direction": "both",
        "loss": 0.3,
        "delay_s": 0.05,
        "jitter_s": 0.01,
        "duplicate": 0.05,
        "reorder": 0.05,
        "burst_len": 3,
        "for_s": 10.0,
    }
    for i in range(1, 4):
        rid = "robot-with-a-long-id-%d" % i
        m.on_presence(rid, True, 0.0)
        feed(m, rid, range(1, 41), flags=["watchdog", "saturated", "fault"])
        m.set_fault(rid, long_fault, 0.5)
    m.on_status(status({}), 0.9)
    return m


@pytest.mark.parametrize("width", [40, 60, 80, 100, 160])
def test_the_table_fits_the_width_and_never_wraps(width):
    snap = wide_model().snapshot(1.0)
    assert len(render_table(snap, width=2000).splitlines()[3]) > 160  # would wrap
    lines = render_table(snap, width=width).splitlines()
    assert max(len(ln) for ln in lines) <= width, lines
    header = lines[2].split()
    assert header[:1] == ["robot"] and "age" in header and "loss" in header
    assert len([ln for ln in lines if ln.startswith("robot-with")]) == 3


def test_the_lowest_priority_columns_go_first():
    snap = wide_model().snapshot(1.0)
    full = render_table(snap, width=2000).splitlines()[2].split()
    narrow = render_table(snap, width=80).splitlines()[2].split()
    assert "fault" in full and "safety" in full
    assert "safety" not in narrow and "src" not in narrow
    assert "rate" in narrow and "lost" in narrow


def test_an_unknown_cluster_lists_the_clusters_seen():
    m = WatchModel("other")
    assert not m.seen_anything()
    m.clusters_seen = ["demo", "lab"]
    lines = render_table(m.snapshot(1.0)).splitlines()
    assert lines[-2:] == ["(no robot seen yet)", "clusters seen on this router: demo, lab"]
    assert json.loads(render_json(m.snapshot(1.0)))["clusters_seen"] == ["demo", "lab"]
    msg = watch.not_seen_message("other", ["demo", "lab", "other"], 1.0)
    assert msg == (
        "cluster 'other': no robot, coordinator or status seen in 1 s "
        "(clusters seen on this router: demo, lab)"
    )
    assert watch.not_seen_message("x", [], 2.0).endswith("(no cluster seen on this router)")
    m.on_coordinator_presence(True, 1.0)
    assert m.seen_anything()


def test_the_table_width_is_the_terminals_or_100_columns(monkeypatch):
    import io

    monkeypatch.delenv("COLUMNS", raising=False)
    assert watch.table_width(io.StringIO()) == watch.DEFAULT_WIDTH == 100
    monkeypatch.setenv("COLUMNS", "132")
    assert watch.table_width(io.StringIO()) == 132


def test_up_status_line_says_no_state_yet_instead_of_a_fake_age():
    from clusterspace.up import status_line

    robots = {"r1": {"age_s": 0.02, "flags": []}, "r2": {"age_s": 1e9}, "r3": {}}
    line = status_line(status(robots), 1.0)
    assert "r1[- age=20ms]" in line
    assert "r2[no state yet]" in line and "r3[no state yet]" in line
    assert "99000" not in line
