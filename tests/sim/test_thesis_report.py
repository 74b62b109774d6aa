"""The thesis report: experiments run for real and the document is generated from them."""

import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

from sim.reports import thesis

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCENARIOS = str(ROOT / "sim" / "scenarios" / "thesis")


def test_every_experiment_names_existing_scenarios_and_a_judge():
    keys = [e.key for e in thesis.EXPERIMENTS]
    assert len(keys) == len(set(keys))
    for exp in thesis.EXPERIMENTS:
        assert exp.runs and callable(exp.judge)
        for run in exp.runs:
            assert (ROOT / "sim" / "scenarios" / "thesis" / run.scenario).is_file(), run.scenario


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


@pytest.mark.parametrize(
    "figure,out,link",
    [
        ("figures/a.png", "thesis-reproduction.md", "figures/a.png"),
        ("docs/figures/thesis/a.png", "docs/thesis-reproduction.md", "figures/thesis/a.png"),
        ("figs/a.png", "out/report.md", "../figs/a.png"),
    ],
)
def test_figure_links_are_relative_to_the_document(figure, out, link, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert thesis.figure_link(figure, out) == link
    assert thesis.figure_link(str(tmp_path / figure), out) == link  # absolute paths as well


def _cluster(*argv, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "clusterspace", "--log-level", "ERROR", *argv],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=str(cwd),
        env=env,
    )


@pytest.mark.slow
def test_cluster_report_writes_where_it_is_told_with_working_links(tmp_path):
    proc = _cluster(
        "report",
        "thesis",
        "-o",
        "out/r.md",
        "--figures",
        "figs",
        "--set",
        "duration_s=1",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figs", "out"]
    text = (tmp_path / "out" / "r.md").read_text()
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    assert len(links) == len(thesis.EXPERIMENTS)
    for link in links:
        assert link.startswith("../figs/")
        assert (tmp_path / "out" / link).stat().st_size > 10_000
    assert "**Shortened**" in text and "`--set duration_s=1`" in text
    assert (
        "`cluster sim run thesis/line-bafc-hold --set controller.kind=pd --set duration_s=1`"
        in text
    )


@pytest.mark.slow
def test_cluster_report_defaults_to_the_current_folder(tmp_path):
    proc = _cluster("report", "thesis", "--set", "duration_s=0.5", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figures", "thesis-reproduction.md"]
    text = (tmp_path / "thesis-reproduction.md").read_text()
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    assert links and all((tmp_path / link).is_file() for link in links)
    assert all(link.startswith("figures/") for link in links)


def test_cluster_report_fails_in_one_line_when_a_folder_cannot_be_made(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    for argv in (["--figures", "file/figs"], ["-o", "file/out/r.md"]):
        proc = _cluster("report", "thesis", *argv, cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert "cannot create the" in proc.stderr and "file/" in proc.stderr
        assert "running" not in proc.stderr  # before any run


@pytest.mark.slow
def test_a_report_run_gives_the_same_numbers_in_any_process_and_after_other_runs():
    """The report's numbers depend on nothing but the scenario and the seed: not on the
    process's hash seed (set or dict order) and not on what ran before in the same process
    (caches, warm starts).  Issue 20 saw an MPC saturated fraction change between two
    report runs; two full ``make report`` runs at this commit gave identical documents,
    and this checks the two ways it could come back, on the MPC and the filter."""
    import json

    from sim.runner import run_scenario
    from sim.scenario import load_scenario

    mpc = (
        "controller.kind=mpc",
        "controller.mode=gains",
        "controller.max_wheel_speed_radps=12",
        "duration_s=3",
    )
    name = os.path.join(SCENARIOS, "sinusoid-mpc-two.toml")
    wall = ("wall_time_s", "realtime_factor")

    def numbers(metrics):
        return json.dumps({k: v for k, v in metrics.items() if k not in wall}, sort_keys=True)

    fresh = []
    for hash_seed in ("1", "2"):
        proc = subprocess.run(
            [sys.executable, "-m", "clusterspace", "sim", "run", name, "--json"]
            + [w for o in mpc for w in ("--set", o)],
            capture_output=True,
            text=True,
            env={**os.environ, "PYTHONHASHSEED": hash_seed},
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr
        fresh.append(numbers(json.loads(proc.stdout)))
    assert fresh[0] == fresh[1]
    other = load_scenario(os.path.join(SCENARIOS, "line-mpc-two.toml"), ("duration_s=2",))
    run_scenario(other)  # something else first, in this process
    again = run_scenario(load_scenario(name, mpc)).metrics
    assert numbers(again) == fresh[0]
