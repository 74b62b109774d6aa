"""``cluster sim run``: a real process, real scenario files, JSON, figures and a recording."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

from clusterspace.cli import build_parser

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCENARIO = str(ROOT / "sim" / "scenarios" / "line-pd.toml")


def cluster(*argv, timeout_s=120, cwd=ROOT):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "clusterspace", "--log-level", "ERROR", *argv],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=str(cwd),
        env=env,
    )


def test_sim_run_help_documents_every_option(capsys):
    parser = build_parser()
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["sim", "run", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for option in ("--json", "--seed", "--set", "--plot", "--record", "SCENARIO", "sim list"):
        assert option in out
    assert "default" in out


@pytest.mark.slow
def test_json_output_is_one_object_with_the_scenario_metrics(tmp_path):
    proc = cluster(
        "sim",
        "run",
        SCENARIO,
        "--json",
        "--seed",
        "5",
        "--set",
        "duration_s=4",
        "--plot",
        str(tmp_path / "fig"),
    )
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout)  # nothing but the JSON on stdout
    assert metrics["scenario"] == "line-pd" and metrics["seed"] == 5
    assert metrics["duration_s"] == 4.0
    assert metrics["network"]["sent"] > 0
    assert metrics["collisions"] == 0 and metrics["min_separation_m"] >= 0.0
    for name in ("paths.png", "errors.png", "commands.png"):
        assert (tmp_path / "fig" / name).stat().st_size > 10_000
    assert "figure:" in proc.stderr


def test_table_output_and_recording(tmp_path):
    from protocol.recording import read_recording

    record = tmp_path / "run.mcap"
    proc = cluster("sim", "run", SCENARIO, "--set", "duration_s=2", "--record", str(record))
    assert proc.returncode == 0, proc.stderr
    assert "line-pd" in proc.stdout and "x_c" in proc.stdout and "network" in proc.stdout
    assert "safety (ground truth):" in proc.stdout and "collisions" in proc.stdout
    messages = read_recording(str(record))
    kinds = {m.kind for m in messages}
    assert {"state", "cmd", "status"} <= kinds
    topics = {m.topic for m in messages}
    assert {
        "cs/sim/robot/r1/state",
        "cs/sim/robot/r1/truth",
        "cs/sim/robot/r2/cmd",
        "cs/sim/status",
    } <= topics
    states = [m for m in messages if m.topic == "cs/sim/robot/r1/state"]
    assert 70 <= len(states) <= 90  # 40 Hz for 2 s
    assert all(a.t_s <= b.t_s for a, b in zip(states, states[1:]))


def test_a_bad_scenario_exits_2_naming_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(pathlib.Path(SCENARIO).read_text().replace("velocity_mps", "velocity"))
    proc = cluster("sim", "run", str(bad))
    assert proc.returncode == 2
    assert "velocity" in proc.stderr and "Traceback" not in proc.stderr


def test_sim_list_prints_every_shipped_name_with_its_description(tmp_path):
    from sim.catalog import describe, list_scenarios

    proc = cluster("sim", "list", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert [line.split()[0] for line in lines] == list_scenarios()
    hold = next(line for line in lines if line.startswith("thesis/line-bafc-hold "))
    assert hold.endswith(describe("thesis/line-bafc-hold")) and describe("thesis/line-bafc-hold")
    assert list(tmp_path.iterdir()) == []


def test_sim_run_takes_a_shipped_name_in_any_folder(tmp_path):
    proc = cluster(
        "sim", "run", "thesis/line-bafc-hold", "--json", "--set", "duration_s=1", cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["scenario"] == "line-bafc-hold"
    assert list(tmp_path.iterdir()) == []


def test_an_existing_file_wins_over_the_shipped_name(tmp_path):
    (tmp_path / "line-pd").write_text(
        pathlib.Path(SCENARIO).read_text().replace('name = "line-pd"', 'name = "mine"')
    )
    proc = cluster("sim", "run", "line-pd", "--json", "--set", "duration_s=1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["scenario"] == "mine"


def test_an_unknown_name_is_one_line_pointing_at_sim_list(tmp_path):
    proc = cluster("sim", "run", "thesis/no-such-run", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "thesis/no-such-run" in proc.stderr and "cluster sim list" in proc.stderr
