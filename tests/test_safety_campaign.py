"""The safety campaign (benchmarks/safety_campaign.py): its cases, its measures, the
runner's ``controller=`` seam it uses, and its quick mode end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from benchmarks import safety_campaign as sc
from coordinator.cluster import make_cluster_for
from coordinator.controllers import CONTROLLER_KINDS
from sim.runner import run_scenario
from sim.scenario import parse_scenario


def _two_robot_swap(safety_enabled: bool, duration_s: float = 6.0) -> dict:
    """Two robots 0.8 m apart, facing each other, told to trade places (n cluster)."""
    cluster = make_cluster_for("n", 2)
    starts = [(-0.4, 0.0, 0.0), (0.4, 0.0, math.pi)]
    pose = cluster.forward([0.4, 0.0, 0.0, -0.4, 0.0, 0.0])[: cluster.n_pose]
    return {
        "duration_s": duration_s,
        "seed": 0,
        "cluster": {"kind": "n", "control_period_s": 0.025},
        "robots": sc._robots(starts),
        "controller": {"kind": "pd"},
        "reference": {"kind": "constant", "pose": [float(v) for v in pose]},
        "safety": {"enabled": safety_enabled},
    }


class _Still:
    """A controller that commands every robot to stand still."""

    def __init__(self, cluster):
        self.cluster = cluster

    def initial_memory(self):
        return None

    def step(self, memory, measurement, reference, dt_s):
        r = np.asarray(measurement.r, dtype=float)
        c = self.cluster.forward(r)
        error = self.cluster.pose_error(reference[0], c)
        return np.zeros((self.cluster.n_robots, 2)), None, {"cluster": c, "error": error}


def test_run_scenario_controller_replaces_the_scenarios_controller():
    scenario = parse_scenario(_two_robot_swap(safety_enabled=True, duration_s=2.0))
    still = run_scenario(scenario, controller=_Still(make_cluster_for("n", 2)))
    moved = np.hypot(*(still.trace.truth[-1, :, :2] - still.trace.truth[0, :, :2]).T)
    assert moved.max() < 1e-3  # the scenario's PD would have driven them 0.2 m by now
    default = run_scenario(scenario)
    moved = np.hypot(*(default.trace.truth[-1, :, :2] - default.trace.truth[0, :, :2]).T)
    assert moved.max() > 0.05


def test_runner_survives_robots_passing_a_singular_configuration():
    # with the filter off the two robots drive through each other (no body contact in the
    # simulator): robot 1 passes the centroid, where the n cluster map is singular; the
    # runner used to end such a run in SingularConfigurationError
    scenario = parse_scenario(_two_robot_swap(safety_enabled=False))
    cluster = make_cluster_for("n", 2)
    result = run_scenario(scenario, controller=sc.GoToGoal(cluster))
    singular = [cluster.is_singular(r.reshape(-1)) for r in result.trace.truth]
    assert any(singular)
    rows = np.isnan(result.trace.cluster).all(axis=1)
    assert rows.tolist() == singular
    facts = sc.contact_facts(result.trace, scenario.world, np.array([0.1, 0.1]), scenario.robot_ids)
    assert facts["collisions"] == 1 and facts["min_separation_m"] < -0.19
    goals = np.array([[0.4, 0.0], [-0.4, 0.0]])
    done_s = sc.completion_time(result.trace.t_s, result.trace.truth[:, :, :2], goals)
    assert done_s is not None and 0.8 / sc.GOTO_SPEED_MPS <= done_s < 6.0


def test_go_to_goal_drives_each_point_straight_at_its_goal_at_most_0_2_mps():
    cluster = make_cluster_for("n", 3)
    goals = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]])
    pose = cluster.forward(np.column_stack([goals, np.zeros(3)]).reshape(-1))[: cluster.n_pose]
    controller = sc.GoToGoal(cluster, lookahead_m=0.03)
    np.testing.assert_allclose(controller.goals(pose), goals, atol=1e-12)
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.98, 0.5], [2.0, 2.0, -2.0]])
    reference = (pose, np.zeros_like(pose), np.zeros_like(pose))
    command, memory, info = controller.step(None, poses.reshape(-1), reference, 0.025)
    assert command.shape == (3, 2) and set(info) >= {"cluster", "error"}
    # the look-ahead point's velocity, back from the twist
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    u = np.stack(
        [
            c * command[:, 0] - 0.03 * s * command[:, 1],
            s * command[:, 0] + 0.03 * c * command[:, 1],
        ],
        axis=1,
    )
    p = poses[:, :2] + 0.03 * np.stack([c, s], axis=1)
    to_goal = goals - p
    speed = np.hypot(u[:, 0], u[:, 1])
    np.testing.assert_allclose(speed[[0, 2]], 0.2, rtol=1e-12)  # far: saturated
    np.testing.assert_allclose(u[1], to_goal[1], atol=1e-12)  # near: gain 1 / s
    cross = u[:, 0] * to_goal[:, 1] - u[:, 1] * to_goal[:, 0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-12)
    assert np.all((u * to_goal).sum(axis=1) > 0)


def test_completion_time_is_the_first_time_after_which_all_stay_within_tolerance():
    t = np.arange(6) * 1.0
    goals = np.zeros((2, 2))
    xy = np.zeros((6, 2, 2))
    xy[:, 0, 0] = [0.5, 0.04, 0.06, 0.03, 0.01, 0.0]  # robot 1 leaves once, at t = 2
    xy[:, 1, 1] = [0.5, 0.3, 0.1, 0.0, 0.0, 0.0]
    assert sc.completion_time(t, xy, goals) == 3.0
    xy[-1, 1, 1] = 0.2
    assert sc.completion_time(t, xy, goals) is None


def test_contact_events_count_rising_edges_per_column():
    below = np.array([[1, 0], [1, 0], [0, 1], [1, 1], [0, 0]], dtype=bool)
    assert sc._events(below) == 3


def test_cases_cover_the_issue_targets_and_are_reproducible():
    ids = sc.case_ids(sc.FULL_COUNTS)
    assert len(ids) == len(set(ids))
    by = {}
    for case_id in ids:
        by.setdefault(case_id.split("-")[0], []).append(case_id)
    assert len(by["random"]) >= 500 and len(by["swap"]) >= 100 and len(by["obstacles"]) >= 100
    assert len(by["faults"]) >= 100
    kinds = {(k, int(n)) for _, k, n, _ in (i.split("-") for i in by["kinds"])}
    assert kinds == {(k, n) for k in CONTROLLER_KINDS for n in (2, 3)}
    sizes = {sc.build_case(i)["n"] for i in by["random"][:14]}
    assert sizes == {2, 3, 5, 10}
    assert {sc.build_case(i)["n"] for i in by["swap"][:10]} == set(range(4, 11))
    assert sc.build_case("random-0007") == sc.build_case("random-0007")
    assert sc.build_case("random-0007") != sc.build_case("random-0008")
    faulted = sc.build_case("faults-swap-0005")
    assert faulted["category"] == "faults" and faulted["base_category"] == "swap"
    for table, robot in zip(faulted["scenario"]["faults"], faulted["scenario"]["robots"]):
        assert table["robot"] == robot["id"] and table["start_s"] == 0.0
        assert table["end_s"] == faulted["scenario"]["duration_s"]
        assert {k: table[k] for k in sc.FAULTS} == sc.FAULTS
    with pytest.raises(ValueError, match="unknown case id"):
        sc.build_case("random-x")


def test_every_case_kind_parses_with_bodies_apart_and_goals_reachable():
    for case_id in (
        "random-0000",
        "random-0003",
        "random-0004",
        "random-0005",
        "swap-0006",
        "obstacles-0001",
        "obstacles-0002",
        "kinds-mpc-3-line",
    ):
        case = sc.build_case(case_id)
        scenario = parse_scenario(case["scenario"])  # starts checked against the world
        assert all(r.body_radius_m == sc.BODY_RADIUS_M for r in scenario.robots)
        if case["goals"] is not None:
            goals = np.asarray(case["goals"])
            gaps = [
                np.hypot(*(goals[i] - goals[j]))
                for i in range(len(goals))
                for j in range(i + 1, len(goals))
            ]
            assert min(gaps) >= 0.40  # look-ahead points may come within 0.33 m at the least
    obstacles = sc.build_case("obstacles-0002")["scenario"]
    assert obstacles["arena"]["bounds"] and any(
        o["kind"] == "polygon" for o in obstacles["obstacles"]
    )


@pytest.fixture(scope="module")
def quick_summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign") / "campaign.json"
    sc.main(["--quick", "--jobs", "2", "--out", str(out)])
    return json.loads(out.read_text())


@pytest.mark.slow
def test_quick_campaign_json_shape(quick_summary):
    summary = quick_summary
    for key in ("overall", "categories", "swap_ratio", "failing", "cases", "cpu_model", "targets"):
        assert key in summary
    assert set(summary["categories"]) == {"random", "swap", "obstacles", "kinds", "faults"}
    for block in [summary["overall"], *summary["categories"].values()]:
        for key in ("runs", "contacts", "min_separation_m", "goal", "unresolved_deadlocks"):
            assert key in block
        assert block["runs"] > 0 and block["errors"] == 0
    assert summary["categories"]["kinds"]["goal"]["runs_with_goal"] == 0
    assert summary["categories"]["kinds"]["controller_kinds"] == sorted(CONTROLLER_KINDS)
    assert summary["swap_ratio"]["by_robots"]
    assert len(summary["cases"]) == summary["overall"]["runs"]
    for failing in summary["failing"]:
        assert failing["failed"] and failing["rerun"].endswith("--case " + failing["id"])


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="the filter lets bodies touch from a start inside its margin (random-0001: r1 "
    "and r3 start 3.7 cm apart, r1 turns on the spot into r3 under the filter's "
    "recovery mode); remove this mark when the filter is fixed",
)
def test_quick_campaign_zero_contacts(quick_summary):
    assert quick_summary["overall"]["contacts"]["total"] == 0, quick_summary["failing"]


@pytest.mark.slow
def test_one_case_reruns_alone_and_its_records_summarise_again(tmp_path, capsys):
    records = tmp_path / "records.jsonl"
    code = sc.main(["--case", "kinds-pd-2-const", "--jobs", "1", "--records", str(records)])
    first = json.loads(capsys.readouterr().out)
    assert first["overall"]["runs"] == 1 and first["records"][0]["id"] == "kinds-pd-2-const"
    assert first["records"][0]["goal"] is None  # a squeeze below the bodies has no goal
    assert code == (0 if first["targets"]["all_met"] else 1)
    out = tmp_path / "again.json"
    sc.main(["--from-records", str(records), "--out", str(out)])
    again = json.loads(out.read_text())
    assert again["overall"] == first["overall"] and again["cases"] == first["cases"]
