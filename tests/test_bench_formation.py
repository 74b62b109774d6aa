"""``cluster bench``'s re-forming part (clusterspace/bench/formation.py): the scene really
lost a robot and the timed call plans a valid re-forming there (checked against the cluster
map, not the planner's own numbers), and the part gives the keys BENCHMARKS.md reads."""

import numpy as np
import pytest

from clusterspace.bench import formation as bench_formation
from clusterspace.bench import suite
from coordinator.formation import plan_reform


@pytest.mark.parametrize("n", bench_formation.COUNTS)
def test_scene_loses_one_robot_and_plans_a_valid_reform(n):
    scene = bench_formation.lost_robot_scene(n, seed=7)
    lost = scene.pop("lost")
    assert len(scene["robot_ids"]) == n - 1 and lost not in scene["robot_ids"]
    plan = plan_reform(**scene)
    assert plan is not None
    assert sorted(plan.members) == sorted(scene["robot_ids"])
    cluster = plan.slots.cluster
    assert cluster.n_robots == n - 1
    assert plan.slots.kind == ("two" if n == 3 else "n")
    # the rebased reference starts where the robots stand, in slot order
    index = {rid: i for i, rid in enumerate(scene["robot_ids"])}
    r = np.asarray(scene["poses"])[[index[m] for m in plan.members]].reshape(-1)
    start = plan.reference.evaluate(scene["t_s"])[0]
    np.testing.assert_allclose(start, cluster.forward(r)[: cluster.n_pose], atol=1e-9)
    # the robots stand near the ring, so each one's slot is near it: a short, real move
    assert 0.0 < plan.straight_time_s < 5.0
    assert plan.duration_s >= 1.0


def test_quick_part_gives_every_key():
    out = suite.reform_plan_us(True)
    assert set(out) == {"3", "10", "100"}
    for n, row in out.items():
        assert 0 < row["p50"] <= row["p99"], row
        scenes, repeats = bench_formation.plan(True)[int(n)]
        assert row["plans"] == scenes * repeats
    assert "reform_plan_us" in suite.KEYS and "reform_plan_us" in dict(suite.PARTS)
    lines = suite._reform_lines({"reform_plan_us": out}, lambda key: None)
    assert len(lines) == 1 + len(bench_formation.COUNTS) and "100 robots" in lines[-1]
    error = {"reform_plan_us": {"error": "boom"}}
    assert suite._reform_lines(error, lambda key: "boom")[-1] == "  error: boom"
