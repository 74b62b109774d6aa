"""The thesis report: experiments run for real and the document is generated from them."""

import pathlib

import numpy as np
import pytest

from sim import thesis

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCENARIOS = str(ROOT / "scenarios" / "thesis")


def test_every_experiment_names_existing_scenarios_and_a_judge():
    keys = [e.key for e in thesis.EXPERIMENTS]
    assert len(keys) == len(set(keys))
    for exp in thesis.EXPERIMENTS:
        assert exp.runs and callable(exp.judge)
        for run in exp.runs:
            assert (ROOT / "scenarios" / "thesis" / run.scenario).is_file(), run.scenario


@pytest.mark.slow
def test_the_report_is_generated_from_the_runs(tmp_path, monkeypatch):
    short = tuple(
        thesis.Run(r.label, r.scenario, r.overrides + ("duration_s=3",))
        for r in thesis.EXPERIMENTS[2].runs  # PD vs BAFC, two robots
    )
    exp = thesis.EXPERIMENTS[2].__class__(**{**thesis.EXPERIMENTS[2].__dict__, "runs": short})
    monkeypatch.setattr(thesis, "EXPERIMENTS", (exp,))
    out = tmp_path / "report.md"
    summary = thesis.write_report(SCENARIOS, str(out), str(tmp_path / "fig"))
    text = out.read_text()
    assert summary[0]["key"] == "line-bafc-two" and summary[0]["verdict"] in text
    assert (tmp_path / "fig" / "line-bafc-two.png").stat().st_size > 10_000
    assert "peak \\|command\\| ratio BAFC / PD" in text  # pipes escaped inside cells
    assert "Not given by the thesis, chosen here" in text  # the scenario's own notes
    assert "--set duration_s=3" in text  # the exact commands that reproduce each run


def test_measures():
    class Trace:
        t_s = np.array([0.0, 1.0, 2.0])
        error = np.array([[1.0], [0.5], [0.05]])
        command = np.array([[[0.0, 0.0]], [[0.0, 1.0]], [[0.0, -1.0]]])

    class Result:
        trace = Trace()
        names = ("x_c",)

    assert thesis._time_to(Result(), "x_c", 0.1) == 2.0
    assert thesis._time_to(Result(), "x_c", 0.01) is None
    assert thesis._total_variation_per_s(Result(), 1) == 1.5  # (1 + 2) / 2 s
    assert thesis._cell("a|b") == "a\\|b"
