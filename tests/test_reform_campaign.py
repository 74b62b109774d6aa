"""The re-forming campaign (benchmarks/reform_campaign.py): its cases, its measures, and its
quick mode end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from benchmarks import reform_campaign as rc
from coordinator.cluster import make_cluster_for
from sim.scenario import parse_scenario


def test_cases_cover_the_issue_target_and_are_reproducible():
    ids = rc.case_ids(rc.FULL_COUNTS)
    assert len(ids) == len(set(ids)) >= 100  # >= 100 seeded losses
    cases = [rc.build_case(i) for i in ids]
    n_sizes = {c["n"] for c in cases if c["kind"] == "n"}
    assert n_sizes == set(range(3, 11))
    assert {c["shape"] for c in cases} == {"ring", "line", "V", "triangle"}
    # every size meets every shape
    pairs = {(c["n"], c["shape"]) for c in cases if c["kind"] == "n"}
    assert pairs == {(n, s) for n in range(3, 11) for s in rc.SHAPES}
    assert sum(1 for c in cases if c["back_s"] is not None) == rc.FULL_COUNTS["return"]
    # a random robot, not always the same one
    assert len({c["lost"] for c in cases if c["n"] == 10}) > 1
    # seeded from the id alone: the same dict again, and another seed gives another case
    assert rc.build_case("loss-0042") == rc.build_case("loss-0042")
    assert rc.build_case("loss-0042")["scenario"] != rc.build_case("loss-0042", 5)["scenario"]
    with pytest.raises(ValueError, match="unknown case id"):
        rc.build_case("loss-42")


@pytest.mark.parametrize("case_id", ["loss-0000", "loss-0013", "loss-0023", "three-0004"])
def test_a_case_starts_in_shape_and_loses_its_robot_for_good(case_id):
    case = rc.build_case(case_id)
    scenario = parse_scenario(case["scenario"])
    assert scenario.cluster_kind == case["kind"]
    (fault,) = case["scenario"]["faults"]
    assert fault["partition"] is True and fault["robot"] == case["lost"]
    assert fault["end_s"] == case["scenario"]["duration_s"]  # permanent
    cluster = make_cluster_for(case["kind"], case["n"])
    r = np.array([robot["pose"] for robot in case["scenario"]["robots"]]).reshape(-1)
    shape = np.asarray(cluster.forward(r), dtype=float)[3 : cluster.n_pose]
    assert shape == pytest.approx(case["scenario"]["reference"]["shape"], abs=1e-5)
    xy = r.reshape(-1, 3)[:, :2]
    gaps = [math.dist(p, q) for i, p in enumerate(xy) for q in xy[i + 1 :]]
    assert min(gaps) >= 0.45 - 1e-9  # bodies (0.2 m across) well apart
    if case["shape"] == "line":  # abreast: across the direction of travel
        psi = r[2]  # (the robots face the direction of travel)
        along = xy @ np.array([math.cos(psi), math.sin(psi)])
        assert np.ptp(along) < 1e-5


def test_one_case_reruns_alone_with_its_record(capsys):
    code = rc.main(["--case", "three-0001", "--jobs", "1"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["mode"] == "cases"
    (record,) = summary["records"]
    loss = record["loss"]
    assert record["reforms"] == 1 and loss["robots"] == 2  # three robots became two
    # the automatic duration rule: 1.875 / 0.8 x the straight time (at least 1 s)
    assert loss["duration_s"] == pytest.approx(
        max(1.0, rc.QUINTIC_FACTOR * loss["straight_time_s"]), rel=1e-3
    )
    # settled after its transition ended; the ratio is settle / straight
    assert loss["settle_after_reform_s"] >= loss["duration_s"] - 0.025
    assert loss["ratio"] == pytest.approx(
        loss["settle_after_reform_s"] / loss["straight_time_s"], abs=1e-3
    )
    assert record["contacts"]["collisions"] == 0


def test_without_time_scaling_the_transition_takes_its_planned_duration():
    case = rc.build_case("three-0001", time_scaling=False)
    assert case["scenario"]["cluster"]["time_scaling"] is False
    assert "time_scaling" not in rc.build_case("three-0001")["scenario"]["cluster"]
    record = rc.run_case("three-0001", time_scaling=False)
    loss = record["loss"]
    assert record["time_scaling"] is False and loss["time_scale_min"] == 1.0
    # on an unscaled clock the transition ends duration_s after it began (to a tick)
    assert loss["transition_wall_s"] == pytest.approx(loss["duration_s"], abs=0.026)
    scaled = rc.run_case("three-0001")["loss"]
    assert scaled["time_scale_min"] < 1.0  # (this case's scaler slows the transition)
    assert scaled["transition_wall_s"] > scaled["duration_s"] + 0.026


@pytest.fixture(scope="module")
def quick_summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("reform") / "quick.json"
    rc.main(["--quick", "--jobs", "2", "--out", str(out)])
    return json.loads(out.read_text())


def test_quick_campaign_json_shape(quick_summary):
    summary = quick_summary
    assert summary["mode"] == "quick"
    assert summary["overall"]["runs"] == sum(rc.QUICK_COUNTS.values())
    for key in ("ratio", "ratio_to_duration", "settle_after_reform_s", "reform_time_s"):
        assert "count" in summary["overall"][key]
    assert summary["categories"]["return"]["take_in"]["events"] == rc.QUICK_COUNTS["return"]
    assert set(summary["by_obstruction"]) == {"slot_obstructed", "slot_clear"}
    assert summary["cpu_model"] and len(summary["cases"]) == summary["overall"]["runs"]


def test_quick_campaign_zero_contacts_and_every_loss_re_formed(quick_summary):
    met = quick_summary["targets"]["met"]
    assert met["zero_contacts"], quick_summary["failing"]
    assert met["every_loss_re_formed"], quick_summary["failing"]
    assert quick_summary["overall"]["errors"] == 0


def test_the_ratio_figure_draws_every_loss_of_a_summary(quick_summary):
    from benchmarks.reform_figures import ratios_figure

    fig = ratios_figure(quick_summary)
    try:
        left = fig.axes[0]
        legend = " ".join(t.get_text() for t in left.get_legend().get_texts())
        never = quick_summary["overall"]["never_settled"]
        settled = quick_summary["overall"]["ratio"]["count"]
        assert settled + never == quick_summary["overall"]["events"]
        clear = quick_summary["by_obstruction"]["slot_clear"]
        assert (
            "slot clear (%d, %d never settled)"
            % (
                clear["ratio"]["count"],
                clear["never_settled"],
            )
            in legend
        )
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
