"""``cluster sim grid`` (clusterspace/simgrid.py): options, the stored command, JSON,
figures and the document, and a bad argument through the real CLI."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

from clusterspace import simgrid
from clusterspace.cli import build_parser
from protocol.errors import ConfigError

ROOT = pathlib.Path(__file__).resolve().parents[1]


def parse(*argv):
    return build_parser().parse_args(["sim", "grid", *argv])


def never():
    return False


@pytest.mark.slow
def test_cli_writes_json_figures_and_doc(tmp_path, capsys):
    out_json, figures, doc = tmp_path / "sweep.json", tmp_path / "fig", tmp_path / "res.md"
    args = parse(
        "--controllers",
        "pd",
        "--loss",
        "0",
        "--delay-ms",
        "0,50",
        "--duration",
        "3",
        "--settle",
        "1",
        "--workers",
        "1",
        "--json",
        str(out_json),
        "--figures",
        str(figures),
        "--doc",
        str(doc),
    )
    assert simgrid.run(args, never) == 0
    out = capsys.readouterr().out
    assert "2 cells" in out and out.count("] pd ") == 2
    data = json.loads(out_json.read_text())
    assert data["config"]["delay_s"] == [0.0, 0.05]
    assert data["command"].startswith("cluster sim grid --controllers pd --loss 0")
    assert sorted(p.name for p in figures.iterdir()) == ["heatmap-pd.png", "summary.png"]
    text = doc.read_text()
    assert "fig/heatmap-pd.png" in text and "fig/summary.png" in text
    assert "`%s`" % data["command"] in text
    assert set(data["code"]) == {"commit", "uncommitted"}
    # --from-json re-renders without running; the document keeps the stored command
    again = tmp_path / "again.md"
    assert simgrid.run(parse("--from-json", str(out_json), "--doc", str(again)), never) == 0
    assert "`%s`" % data["command"] in again.read_text()


def test_the_option_defaults_are_the_sweeps():
    import inspect

    from sim import sweep

    workers = inspect.signature(sweep.run_sweep).parameters["workers"].default
    assert simgrid.DEFAULTS == {
        "scenario": os.path.relpath(sweep.DEFAULT_SCENARIO, str(ROOT)),
        "controllers": sweep.DEFAULT_CONTROLLERS,
        "loss": sweep.DEFAULT_LOSS,
        "delay_s": sweep.DEFAULT_DELAY_S,
        "duration_s": sweep.DEFAULT_DURATION_S,
        "settle_s": sweep.DEFAULT_SETTLE_S,
        "final_window_s": sweep.DEFAULT_FINAL_WINDOW_S,
        "jitter_fraction": sweep.DEFAULT_JITTER_FRACTION,
        "workers": workers,
    }
    args = parse()
    assert args.loss == "0,10,20,30,40" and args.delay_ms == "0,50,100,150,200"


def test_building_the_cli_parser_does_not_import_the_simulator():
    code = (
        "import sys\nfrom clusterspace.cli import build_parser\nbuild_parser()\n"
        "print(sorted(m for m in sys.modules if m.startswith('sim')))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=60,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_the_stored_command_parses_back_to_the_same_options():
    argv = [
        "--scenario",
        "my scenario.toml",
        "--controllers",
        "pd,smc",
        "--loss",
        "0,5",
        "--delay-ms",
        "10",
        "--jitter-fraction",
        "0.1",
        "--duration",
        "5",
        "--settle",
        "1",
        "--final-window",
        "0.5",
        "--keep-disturbances",
        "--workers",
        "3",
        "--compare-delay-compensation",
        "--set",
        "cluster.state_timeout_s=0.5",
        "--set",
        "seed_offset=1",
        "--json",
        "out/s.json",
        "--figures",
        "out/fig",
        "--doc",
        "out/r.md",
    ]
    args = parse(*argv)
    command = simgrid.command_line(args)
    assert command.startswith("cluster sim grid --scenario 'my scenario.toml' --controllers")
    import shlex

    again = parse(*shlex.split(command)[3:])
    assert vars(again) == vars(args)
    # the defaults are left out; --from-json is not part of the grid
    assert simgrid.command_line(parse("--from-json", "x.json")) == "cluster sim grid"
    assert simgrid.command_line(parse("--workers", "2")) == "cluster sim grid"


@pytest.mark.parametrize(
    "argv,message",
    [
        (("--controllers", "pd,nope"), "unknown controller 'nope'"),
        (("--loss", "a,b"), "--loss: expected comma-separated numbers"),
        (("--delay-ms", ","), "--delay-ms: no values"),
        (("--from-json", "/nonexistent/sweep.json"), "--from-json: cannot read"),
    ],
)
def test_bad_arguments_raise_config_error(argv, message):
    with pytest.raises(ConfigError, match=message):
        simgrid.run(parse("--duration", "2", "--settle", "0", *argv), never)


def test_cli_reports_bad_arguments():
    done = subprocess.run(
        [sys.executable, "-m", "clusterspace", "sim", "grid", "--controllers", "pd,nope"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=str(ROOT),
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert done.returncode == 2
    assert "cluster sim: error: unknown controller 'nope'" in done.stderr
