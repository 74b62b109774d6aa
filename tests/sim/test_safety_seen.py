"""What users see of the safety filter, end to end in the lockstep simulator: two robots
told to shrink their spacing below their bodies never touch (ground truth), the status
says the filter acts on them, and a recording of the run plots where it acted."""

import copy

import pytest

from clusterspace import plotrec
from protocol.recording import McapRecorder, read_recording
from sim.runner import run_scenario
from sim.scenario import parse_scenario
from tests.sim.test_runner import LINE

pytestmark = pytest.mark.slow


def squeeze(tmp_path, enabled=True):
    data = copy.deepcopy(LINE)
    data["duration_s"] = 4.0
    data["robots"][0]["pose"][0] = 0.4  # bodies 0.2 m apart at the start
    data["reference"]["shape"] = [0.08]  # centres 8 cm apart: bodies of 0.10 m overlap
    data["safety"] = {"enabled": enabled}
    path = tmp_path / ("on.mcap" if enabled else "off.mcap")
    result = run_scenario(parse_scenario(data), recorder=McapRecorder(str(path), cluster="sim"))
    return result, path


def test_the_filter_keeps_them_apart_and_the_status_and_the_plot_say_so(tmp_path):
    result, path = squeeze(tmp_path)
    m = result.metrics
    assert m["collisions"] == 0 and m["min_separation_m"] >= 0.0
    assert m["safety_active_fraction"] > 0.5 and m["safety_max_correction_mps"] > 0.0
    robots = [rec.data["robots"] for rec in read_recording(str(path)) if rec.kind == "status"]
    late = robots[len(robots) // 2 :]  # the status the coordinator published, as recorded
    assert late and all(r["r1"]["safety"] or r["r2"]["safety"] for r in late)
    data = plotrec.load(str(path))
    assert data.safety  # shaded on every time axis of cluster plot
    assert sum(end - start for start, end in data.safety) > 2.0


def test_without_the_filter_they_overlap_and_nothing_says_it_acted(tmp_path):
    result, path = squeeze(tmp_path, enabled=False)
    m = result.metrics
    assert m["collisions"] >= 1 and m["min_separation_m"] < -0.02
    assert m["safety_active_fraction"] is None and m["safety"]["enabled"] is False
    data = plotrec.load(str(path))
    assert data.safety == []
