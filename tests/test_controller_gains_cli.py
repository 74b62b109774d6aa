"""Controller gains on the command line: ``--set controller.KEY=VALUE`` (issue 15).

The inline-TOML ``controller_gains='{...}'`` spelling still works and logs one deprecation
line; every path validates the gains against the chosen controller.
"""

import logging
import os
import subprocess
import sys

import pytest

import coordinator.config as coordinator_config
from clusterspace.services import build_controller, check_coordinator_config
from coordinator.cluster import make_cluster_for
from coordinator.config import load_coordinator_config, split_gain_overrides
from protocol.config import parse_value
from protocol.errors import ConfigError

TWO = make_cluster_for("two", 2)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def fresh_deprecation(monkeypatch):
    monkeypatch.setattr(coordinator_config, "_deprecation_logged", [])


def test_parse_value_is_a_toml_value_or_the_text():
    assert parse_value("[1, 2.5]") == [1, 2.5]
    assert parse_value("0.5") == 0.5 and parse_value("true") is True
    assert parse_value('"x"') == "x" and parse_value("path") == "path"


def test_split_keeps_plain_keys_and_types_the_gains():
    plain, gains = split_gain_overrides(
        ["controller=kinematic", "controller.k=[1, 20, 4]", "cmd_ttl_s=0.5", "controller.x=on"]
    )
    assert plain == ["controller=kinematic", "cmd_ttl_s=0.5"]
    assert gains == {"k": [1, 20, 4], "x": "on"}
    for bad in ("controller.=1", "controller.a.b=1", "controller.k"):
        with pytest.raises(ConfigError, match="controller.KEY=VALUE"):
            split_gain_overrides([bad])


def test_dotted_gains_reach_the_controller(caplog):
    config = load_coordinator_config(
        overrides=["controller=kinematic", "controller.k=[1.0, 20.0, 4.0]"]
    )
    assert config.controller_gains == {"k": [1.0, 20.0, 4.0]}
    assert build_controller(config, TWO).gains.k == (1.0, 20.0, 4.0)
    assert "deprecated" not in caplog.text
    pd = load_coordinator_config(overrides=["pd_kp=1,1,1,1", "controller.kd=[0, 0, 0, 0]"])
    controller = build_controller(pd, TWO)
    assert controller.gains.kp == (1.0,) * 4 and controller.gains.kd == (0.0,) * 4


def test_the_inline_table_still_works_logs_once_and_dotted_gains_win(caplog, fresh_deprecation):
    caplog.set_level(logging.WARNING, logger="coordinator.config")
    overrides = [
        "controller=kinematic",
        "controller_gains={k = [2.0, 20.0, 4.0], min_turn_speed_mps = 0.01}",
        "controller.k=[3.0, 20.0, 4.0]",
    ]
    config = load_coordinator_config(overrides=overrides)
    assert config.controller_gains == {"k": [3.0, 20.0, 4.0], "min_turn_speed_mps": 0.01}
    load_coordinator_config(overrides=overrides)
    lines = [r for r in caplog.records if "deprecated" in r.getMessage()]
    assert len(lines) == 1, lines
    assert "controller.KEY=VALUE" in lines[0].getMessage()


@pytest.mark.parametrize(
    "overrides,named",
    [
        (["controller.kq=[1, 1, 1, 1]"], "kq"),
        (["controller.kp=[1, 1]"], "kp"),
        (["controller=mpc", 'controller.mode="psychic"'], "mode"),
        (["controller=smc", 'controller.actuation="torque"'], "lockstep"),
        (["controller.kind=smc"], "controller=smc"),
    ],
)
def test_bad_gains_name_the_gain(overrides, named):
    config = load_coordinator_config(overrides=overrides)
    with pytest.raises(ConfigError, match=named):
        check_coordinator_config(config)


def _cluster(*args):
    env = dict(os.environ, PYTHONPATH=ROOT)
    return subprocess.run(
        [sys.executable, "-m", "clusterspace", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env=env,
    )


@pytest.mark.slow
def test_cli_coordinator_dry_run_takes_dotted_gains():
    run = _cluster("coordinator", "--set", "controller.kp=[1,2,3,4]", "--dry-run")
    assert run.returncode == 0, run.stderr
    assert "controller_gains = {'kp': [1, 2, 3, 4]}" in run.stdout
    assert "deprecated" not in run.stderr
    bad = _cluster("coordinator", "--set", "controller.kq=[1,2,3,4]", "--dry-run")
    assert bad.returncode == 2 and "kq" in bad.stderr, bad.stderr
    old = _cluster("coordinator", "--set", "controller_gains={kd = [0, 0, 0, 0]}", "--dry-run")
    assert old.returncode == 0, old.stderr
    assert old.stderr.count("deprecated") == 1, old.stderr
    helped = _cluster("coordinator", "--help")
    assert "controller.KEY=VALUE" in helped.stdout


def test_cli_up_checks_the_coordinator_gains_before_starting_anything():
    run = _cluster("up", "--coordinator-set", "controller.kq=1", "--duration", "1")
    assert run.returncode == 2, (run.stdout, run.stderr)
    assert "kq" in run.stderr
    assert "router" not in run.stdout.lower()


def test_a_toml_config_file_takes_the_gains_as_a_table(tmp_path, caplog, fresh_deprecation):
    path = tmp_path / "coordinator.toml"
    path.write_text('controller = "kinematic"\ncontroller_gains = {k = [1.0, 20.0, 4.0]}\n')
    config = load_coordinator_config(path=str(path), overrides=["controller.k=[2, 20, 4]"])
    assert config.controller_gains == {"k": [2, 20, 4]}
    assert "deprecated" not in caplog.text
    nested = tmp_path / "nested.toml"
    nested.write_text("[reference]\nkind = 1\n")
    with pytest.raises(ConfigError, match="nested tables are not supported"):
        load_coordinator_config(path=str(nested))
