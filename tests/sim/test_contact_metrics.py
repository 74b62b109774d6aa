"""sim.metrics.contact_metrics: the safety figures of a run from hand-built ground truth."""

import json
import time

import numpy as np
import pytest

from coordinator.world import Arena, Circle, Polygon, World
from sim.metrics import CONTACT_KEYS, contact_metrics, format_safety

DT_S = 0.1


def two_robots(distances_m, radius_m=0.1):
    """Two robots on the x axis whose centres are ``distances_m`` (one per tick) apart."""
    k = len(distances_m)
    truth = np.zeros((k, 2, 3))
    truth[:, 1, 0] = distances_m
    return np.arange(k) * DT_S, truth, np.array([radius_m, radius_m])


def test_no_contact_gives_the_smallest_gap_and_no_event():
    t, truth, radii = two_robots([1.0, 0.5, 0.3, 0.5])
    m = contact_metrics(t, truth, radii)
    assert m["min_separation_m"] == pytest.approx(0.1)
    assert m["collisions"] == 0
    assert set(m) == set(CONTACT_KEYS)


def test_an_overlap_lasting_several_ticks_is_one_event():
    t, truth, radii = two_robots([0.5, 0.19, 0.15, 0.18, 0.5])
    m = contact_metrics(t, truth, radii)
    assert m["collisions"] == 1
    assert m["min_separation_m"] == pytest.approx(-0.05)  # 0.15 - 0.1 - 0.1


def test_two_separate_overlaps_are_two_events():
    t, truth, radii = two_robots([0.5, 0.15, 0.5, 0.5, 0.19, 0.19, 0.3])
    assert contact_metrics(t, truth, radii)["collisions"] == 2


def test_touching_is_not_a_contact_and_a_start_in_contact_counts_once():
    t, truth, radii = two_robots([0.2, 0.2, 0.5])  # gap exactly 0: touching, not overlapping
    assert contact_metrics(t, truth, radii)["collisions"] == 0
    t, truth, radii = two_robots([0.1, 0.1, 0.5, 0.1])
    assert contact_metrics(t, truth, radii)["collisions"] == 2


def test_each_pair_counts_its_own_events_and_radii_are_per_robot():
    # three robots in a row: r0 at 0, r1 at 0.25, r2 at 0.45; r1 is bigger
    truth = np.zeros((3, 3, 3))
    truth[:, 1, 0] = 0.25
    truth[:, 2, 0] = 0.45
    truth[1, 1, 0] = 0.30  # tick 1: r1 moves off r0 and into r2
    radii = np.array([0.1, 0.16, 0.1])
    m = contact_metrics(np.arange(3) * DT_S, truth, radii)
    # gaps r0-r1: -0.01, 0.04, -0.01 (two events); r1-r2: -0.06, -0.11, -0.06 (one)
    assert m["collisions"] == 3
    assert m["min_separation_m"] == pytest.approx(-0.11)


def test_one_robot_has_no_separation():
    truth = np.zeros((4, 1, 3))
    m = contact_metrics(np.arange(4) * DT_S, truth, [0.1])
    assert m["min_separation_m"] is None and m["collisions"] == 0


def test_without_a_world_there_is_no_clearance():
    t, truth, radii = two_robots([0.5, 0.5])
    m = contact_metrics(t, truth, radii, world=None)
    assert m["min_obstacle_clearance_m"] is None and m["obstacle_penetrations"] == 0
    m = contact_metrics(t, truth, radii, world=World())
    assert m["min_obstacle_clearance_m"] is None and m["obstacle_penetrations"] == 0


def test_arena_exit_is_counted_per_robot_and_episode():
    # r0 drives out of the arena's right edge (x_max 1.0) and back, twice; r1 stays in
    x = [0.5, 0.85, 0.95, 0.85, 0.5, 0.95, 0.5]
    truth = np.zeros((len(x), 2, 3))
    truth[:, 0, 0] = x
    truth[:, 1, 1] = 0.5  # r1 at (0, 0.5)
    world = World(arena=Arena(-1.0, 1.0, -1.0, 1.0))
    m = contact_metrics(np.arange(len(x)) * DT_S, truth, [0.1, 0.1], world=world)
    assert m["obstacle_penetrations"] == 2
    assert m["min_obstacle_clearance_m"] == pytest.approx(-0.05)  # 1.0 - 0.95 - 0.1
    assert m["collisions"] == 0


def test_circle_and_polygon_penetrations_are_separate_columns():
    world = World(
        circles=(Circle((2.0, 0.0), 0.2),),
        polygons=(Polygon(((-1.0, -0.5), (-0.5, -0.5), (-0.5, 0.5), (-1.0, 0.5))),),
    )
    # r0 goes into the circle once; r1 into the polygon twice; at tick 0 both are clear
    truth = np.zeros((5, 2, 3))
    truth[:, 0, 0] = [1.0, 1.75, 1.0, 1.0, 1.0]  # gap to the circle at 1.75: 0.05 - 0.1
    truth[:, 1, 0] = [0.0, -0.45, 0.0, -0.48, 0.0]  # gap to the polygon: -0.05, -0.08
    m = contact_metrics(np.arange(5) * DT_S, truth, [0.1, 0.1], world=world)
    assert m["obstacle_penetrations"] == 3
    assert m["min_obstacle_clearance_m"] == pytest.approx(-0.08)


def test_filter_figures():
    t, truth, radii = two_robots([1.0] * 4)
    active = np.array([[False, False], [True, False], [True, True], [False, False]])
    correction = np.array([[0.0, 0.0], [0.1, 0.0], [0.3, 0.2], [0.0, 0.0]])
    m = contact_metrics(t, truth, radii, None, active, correction, deadlocks=2)
    assert m["safety_active_fraction"] == pytest.approx(0.5)
    assert m["safety_max_correction_mps"] == pytest.approx(0.3)
    assert m["deadlocks"] == 2
    off = contact_metrics(t, truth, radii, None, None, None, deadlocks=None)
    assert off["safety_active_fraction"] is None
    assert off["safety_max_correction_mps"] is None and off["deadlocks"] is None


def test_an_empty_run_and_strict_json():
    m = contact_metrics(np.zeros(0), np.zeros((0, 2, 3)), [0.1, 0.1], None, np.zeros((0, 2)))
    assert m["collisions"] == 0 and m["safety_active_fraction"] == 0.0
    json.dumps(m, allow_nan=False)


def test_shapes_must_agree():
    with pytest.raises(ValueError, match="radii_m"):
        contact_metrics(np.zeros(3), np.zeros((3, 2, 3)), [0.1, 0.1, 0.1])


def test_pair_blocks_give_the_same_answer_as_one_block(monkeypatch):
    import sim.metrics as metrics

    rng = np.random.default_rng(3)
    truth = rng.uniform(0.0, 1.0, size=(50, 6, 3))
    radii = rng.uniform(0.05, 0.15, size=6)
    t = np.arange(50) * DT_S
    whole = contact_metrics(t, truth, radii)
    monkeypatch.setattr(metrics, "_PAIR_BLOCK", 15 * 7)  # 15 pairs: 7 ticks per block
    assert contact_metrics(t, truth, radii) == whole
    # against a plain double loop
    events, smallest = 0, np.inf
    for i in range(6):
        for j in range(i + 1, 6):
            gap = np.hypot(*(truth[:, i, :2] - truth[:, j, :2]).T) - radii[i] - radii[j]
            smallest = min(smallest, gap.min())
            inside = gap < 0
            events += int(inside[0]) + int(np.sum(inside[1:] & ~inside[:-1]))
    assert whole["collisions"] == events
    assert whole["min_separation_m"] == pytest.approx(smallest, abs=1e-12)


def test_a_hundred_robots_for_four_thousand_ticks_is_fast():
    rng = np.random.default_rng(1)
    truth = rng.uniform(-5.0, 5.0, size=(4000, 100, 3))
    world = World(circles=(Circle((0.0, 0.0), 0.3),), arena=Arena(-6.0, 6.0, -6.0, 6.0))
    start = time.perf_counter()
    m = contact_metrics(np.arange(4000) * DT_S, truth, np.full(100, 0.1), world)
    elapsed = time.perf_counter() - start
    assert m["collisions"] > 0 and m["obstacle_penetrations"] > 0
    assert elapsed < 10.0, elapsed  # ~1 s on the developer machine: a loop would take minutes


def test_format_safety_block():
    t, truth, radii = two_robots([0.5, 0.15, 0.5])
    m = contact_metrics(t, truth, radii, World(arena=Arena(-1, 1, -1, 1)), np.zeros((3, 2)))
    text = "\n".join(format_safety(m))
    assert text.startswith("safety")
    assert "min body gap -0.0500 m, 1 collision" in text
    assert "min clearance 0.4000 m" in text and "0 penetrations" in text
    assert "acted in 0.0 % of the ticks" in text
    assert text.endswith("\n             0 deadlocks")
    counters = {"enabled": True, "failures": 1, "recoveries": 2, "singular_escapes": 0}
    text = "\n".join(format_safety({**m, "deadlocks": 1, "safety": counters}))
    assert text.endswith(
        "             1 deadlock, 1 QP failure (braked), 2 recoveries, 0 singular escapes"
    )
    off = contact_metrics(t, truth, radii, None, None, None, None)
    text = "\n".join(format_safety(off))
    assert "filter:    OFF (safety.enabled = false)" in text and "no obstacle" in text
    assert format_safety({"rms_error": {}}) == []


def test_the_sim_run_table_shows_the_safety_block():
    from clusterspace.cli import _format_metrics
    from sim.runner import run_scenario
    from tests.sim.test_runner import scenario

    result = run_scenario(scenario(duration_s=1.0))
    trace = result.trace
    figures = contact_metrics(trace.t_s, trace.truth, [0.1, 0.1], None, None, None, None)
    table = _format_metrics({**result.metrics, **figures})
    assert "network:" in table
    block = table[table.index("safety (ground truth):") :].splitlines()
    assert block[1].startswith("  robots:    min body gap 0.0000 m")  # 0.2 m apart, r 0.1
    assert block[2] == "  obstacles: none (no obstacle, no arena)"
    assert block[3] == "  filter:    OFF (safety.enabled = false)"


def test_the_sim_run_table_gives_every_state_its_unit():
    from clusterspace.cli import _format_metrics
    from sim.runner import run_scenario
    from tests.sim.test_runner import scenario

    table = _format_metrics(run_scenario(scenario(duration_s=0.5)).metrics).splitlines()
    rows = [line.split()[:2] for line in table[2:6]]
    assert rows == [["x_c", "[m]"], ["y_c", "[m]"], ["Q_c", "[rad]"], ["d_c", "[m]"]]
