"""coordinator.status: the per-robot ``safety`` flag of the status (issue 17), from the
track to the wire and back, and a status without it (an older coordinator's) still decodes."""

import math

from coordinator.status import robot_entry, status_message, status_robots
from coordinator.track import RobotTrack
from protocol import codec
from protocol.messages import MAX_ROBOT_ENTRIES, STATUS_SUMMARY_KEY, Info, State, Status

FIGURES = (["x_c", "y_c"], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], None)


def track(rid, safety=None):
    t = RobotTrack(rid)
    t.info = Info(rid, 0, 0.0, "sim", "1", 0.028, 0.12, 15.0, {})
    t.accept(State(rid, 3, 0.0, [0.1, 0.2, 0.3], [0.0, 0.0], [0.0, 0.0], 2, []), 1.0)
    t.truth = (0.1, 0.2, 0.3)
    t.present = True
    if safety is not None:
        t.safety_active = safety
    return t


def decoded_robots(robots):
    status = status_message("coord", 1, 2.0, "running", FIGURES, robots)
    return codec.decode(codec.encode(status), expected_kind="status").robots


def test_a_track_starts_with_the_filter_not_acting():
    assert RobotTrack("r1").safety_active is False
    assert robot_entry(track("r1"), 1.0, True)["safety"] is False


def test_the_safety_flag_goes_over_the_wire_per_robot():
    tracks = {"r1": track("r1", True), "r2": track("r2", False)}
    robots = decoded_robots(status_robots(tracks, ["r1", "r2"], lambda t: True, 1.5))
    assert robots["r1"]["safety"] is True and robots["r2"]["safety"] is False


def test_a_full_entry_stays_within_the_entry_limit():
    entry = robot_entry(track("r1", True), 1.5, True)
    assert len(entry) <= MAX_ROBOT_ENTRIES


def test_a_status_without_the_flag_still_decodes():
    old = Status("coord", 1, 0.0, "running", [], [], [], [], {"r1": {"age_s": 0.02, "ok": True}})
    robots = codec.decode(codec.encode(old), expected_kind="status").robots
    assert "safety" not in robots["r1"] and robots["r1"]["ok"] is True


def test_a_big_cluster_summary_counts_the_robots_the_filter_acts_on():
    ids = ["r%d" % i for i in range(1, 8)]
    tracks = dict((rid, track(rid, rid in ("r2", "r5", "r7"))) for rid in ids)
    robots = decoded_robots(status_robots(tracks, ids, lambda t: True, 1.5, limit=4))
    summary = robots[STATUS_SUMMARY_KEY]
    assert summary["safety"] == 3 and summary["listed"] == 4
    assert [robots[rid]["safety"] for rid in ("r1", "r2", "r3", "r4")] == [
        False,
        True,
        False,
        False,
    ]
    assert math.isfinite(summary["age_max_s"])
