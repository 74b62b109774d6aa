"""``cluster bench --quick --json`` emits every key of BENCHMARKS.md's one-command table.

One real run as a subprocess (about 20-40 s); only the shape of the output is checked,
never a timing.
"""

import argparse
import json
import pathlib
import subprocess
import sys

import pytest

from clusterspace.cli import build_parser

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONTROLLERS = (
    "pd",
    "bafc",
    "kinematic",
    "smc",
    "asmc",
    "fasmc",
    "mpc",
    "mpc_n1",
    "mpc_n10",
    "mpc_n20",
)
COUNTS = ("2", "3", "10", "100")


def _pcts(part, where):
    assert isinstance(part, dict), where
    for key in ("p50", "p99"):
        assert isinstance(part.get(key), (int, float)), (where, key, part)


@pytest.fixture(scope="module")
def quick_run():
    proc = subprocess.run(
        [sys.executable, "-m", "clusterspace", "bench", "--quick", "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)  # exactly one JSON object on stdout


@pytest.mark.slow
def test_quick_json_has_every_key(quick_run):
    out = quick_run
    for key in ("cpu", "cores", "python", "numpy", "zenoh"):
        assert key in out["machine"], key
    for name in CONTROLLERS:
        for kind in ("two", "three"):
            _pcts(out["controller_step_us"][name][kind], (name, kind))

    latency = out["loop_latency_ms"]
    for key in ("p50", "p99", "floor_p50", "floor_p99"):
        assert isinstance(latency.get(key), (int, float)), (key, latency)

    for n in COUNTS:
        assert out["sim_rtf"][n]["rtf"] > 0
        assert out["plant_rtf"][n]["rtf"] > 0
    irsim = out["irsim_rtf"]
    if "error" in irsim:  # the bench extra is optional
        assert isinstance(irsim["error"], str) and irsim["error"]
    else:
        for n in COUNTS:
            assert irsim[n]["rtf"] > 0

    tick = out["coordinator_tick_ms"]
    for n in ("10", "100", "1000"):
        _pcts(tick[n], ("tick", n))
    assert isinstance(tick["max_robots_at_40hz"], int) and tick["max_robots_at_40hz"] >= 2

    _pcts(out["agent_tick_us"], "agent tick")
    for n in ("3", "10", "100"):
        _pcts(out["reform_plan_us"][n], ("reform plan", n))
    assert out["agent_rss_mb"].get("rss", 0) > 0, out["agent_rss_mb"]


def test_bench_help_says_every_default(capsys):
    parser = build_parser()
    sub = parser._subparsers._group_actions[0].choices["bench"]
    for action in sub._actions:
        if action.dest == "help" or isinstance(action, argparse._SubParsersAction):
            continue
        assert action.help and "default" in action.help, action.option_strings
    with pytest.raises(SystemExit):
        parser.parse_args(["bench", "--help"])
    assert "--quick" in capsys.readouterr().out


def test_bench_json_stdout_is_the_json_alone_even_when_a_library_writes_to_fd_1(tmp_path):
    """zenoh writes its own (Rust) log lines to file descriptor 1: one such line before the
    JSON broke ``cluster bench --json``'s output (the wheel test's json.loads)."""
    code = (
        "import json, os, sys\n"
        "import clusterspace.bench.suite as suite\n"
        "def fake(quick, progress):\n"
        "    os.write(1, b'ERROR zenoh::api::session: a line on fd 1\\n')\n"
        "    return {'quick': quick}\n"
        "suite.run_suite = fake\n"
        "from clusterspace.cli import main\n"
        "sys.exit(main(['bench', '--quick', '--json']))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=tmp_path
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == {"quick": True}
    assert "a line on fd 1" in done.stderr
