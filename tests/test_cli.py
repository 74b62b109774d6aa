"""``cluster --help`` and ``cluster <sub> --help`` explain every option."""

import argparse
import re

import pytest

from clusterspace.cli import build_parser

SUBCOMMANDS = (
    "router",
    "coordinator",
    "agent",
    "up",
    "report",
    "gateway",
    "bundle",
    "watch",
    "record",
    "plot",
    "fault",
    "formation",
    "deploy",
    "certs",
    "bench",
    "sim",
)


def help_text(*argv):
    parser = build_parser()
    with pytest.raises(SystemExit) as exc:
        parser.parse_args([*argv, "--help"])
    assert exc.value.code == 0
    return parser


def test_top_level_help_lists_every_subcommand(capsys):
    help_text()
    out = capsys.readouterr().out
    for sub in SUBCOMMANDS:
        assert sub in out


@pytest.mark.parametrize("sub", SUBCOMMANDS)
def test_every_option_has_help_with_its_default(sub, capsys):
    help_text(sub)
    out = capsys.readouterr().out
    parser = build_parser()
    pending = [(sub, parser._subparsers._group_actions[0].choices[sub])]
    while pending:  # nested commands (fault set, deploy ev3) are checked the same way
        name, subparser = pending.pop()
        for action in subparser._actions:
            if action.dest == "help":
                continue
            if isinstance(action, argparse._SubParsersAction):
                pending += [(name + " " + k, p) for k, p in action.choices.items()]
                continue
            assert action.help, "%s %s has no help" % (name, action.option_strings)
            takes_value = (
                action.nargs != 0
                and action.option_strings  # positionals: none
                and not action.required
            )
            if takes_value and action.dest not in (
                "config",
                "overrides",
                "coordinator_set",
                "agent_set",
            ):
                assert re.search(r"default", action.help), (name, action.option_strings)
    if sub in ("coordinator", "agent"):
        # the config keys accepted by --set are listed with their defaults
        assert "config keys (--set KEY=VALUE)" in out
        assert "cmd_timeout_s" in out or "control_period_s" in out


def test_agent_help_shows_units():
    parser = build_parser()
    sub = parser._subparsers._group_actions[0].choices["agent"]
    assert " [s] (default: 0.25" in sub.epilog  # cmd_timeout_s with its unit and default


@pytest.mark.parametrize(
    "argv",
    [
        ("coordinator",),
        ("agent",),
        ("router",),
        ("up",),
        ("watch",),
        ("record",),
        ("fault",),
        ("fault", "set"),
        ("gateway",),
    ],
)
def test_router_and_cluster_defaults_in_the_help_come_from_protocol_defaults(argv, capsys):
    from protocol import defaults

    help_text(*argv)
    out = " ".join(capsys.readouterr().out.split())  # argparse wraps long lines
    assert defaults.ROUTER in out, argv
    assert "(default: %s)" % defaults.CLUSTER in out, argv


def test_an_interrupt_that_an_import_turns_into_another_error_still_exits_130(monkeypatch):
    """A Ctrl-C inside a C extension's import can surface as an ImportError (numpy's
    PyCapsule_Import did, in CI): main() still exits 130, quietly; an error without an
    interrupt is not hidden; the SIGINT handler is the default again afterwards."""
    import signal

    from clusterspace import cli

    def interrupted_import(argv):
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt as exc:
            raise ImportError('PyCapsule_Import could not import module "datetime"') from exc

    # as in a shell-started process (a pytest-xdist worker ignores SIGINT)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        monkeypatch.setattr(cli, "_main", interrupted_import)
        assert cli.main([]) == 130
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)

    def broken(argv):
        raise ImportError("a real one")

    monkeypatch.setattr(cli, "_main", broken)
    with pytest.raises(ImportError, match="a real one"):
        cli.main([])


@pytest.mark.parametrize(
    "option, endpoint",
    [
        ("--connect", "bogus"),
        ("--connect", "tcp/127.0.0.1"),
        ("--connect", "tcp/127.0.0.1:0"),
        ("--connect", "tcp/:7447"),
        ("--connect", "tcp/127.0.0.1:70000"),
        ("--connect", "tls/router.lan:x"),
        ("--listen", "tcp/127.0.0.1:abc"),
        ("--listen", "udp/"),
    ],
)
def test_router_refuses_a_bad_endpoint_in_one_line_naming_the_option(option, endpoint, capsys):
    from clusterspace.cli import main

    assert main(["router", option, endpoint]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cluster router: error: %s %s: " % (option, endpoint)), err
    assert err.count("\n") == 1, err


def test_router_refuses_connect_with_certs_in_one_line(capsys):
    from clusterspace.bench.common import free_port
    from clusterspace.cli import main

    listen = "tls/127.0.0.1:%d" % free_port()
    argv = ["router", "--listen", listen, "--certs", "certs", "--connect", "tls/127.0.0.1:7447"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("cluster router: error: --connect with --certs: "), err
    assert err.count("\n") == 1, err


def test_zenoh_takes_the_router_retry_settings_as_given():
    """The keys of ``router_connect_settings`` exist in the installed zenoh (it refuses
    unknown keys) and land in the router's config with their values."""
    import json

    from clusterspace import services
    from protocol import zenoh_link
    from protocol.zenoh_link import make_config

    cfg = make_config(
        "router",
        connect=["tcp/127.0.0.1:7448"],
        listen=["tcp/127.0.0.1:7447"],
        extra=services.router_connect_settings(),
    )
    connect = json.loads(str(cfg))["connect"]
    assert connect["timeout_ms"] == -1 and connect["exit_on_failure"] is False
    assert connect["retry"] == {  # every session's back-off, the router's too
        "period_init_ms": zenoh_link.RECONNECT_PERIOD_INIT_MS,
        "period_max_ms": zenoh_link.RECONNECT_PERIOD_MAX_MS,
        "period_increase_factor": zenoh_link.RECONNECT_PERIOD_INCREASE_FACTOR,
    }
    assert connect["endpoints"] == ["tcp/127.0.0.1:7448"]


# ------------------------------------------------------------------ default log levels


def _commands(parser, prefix=""):
    """``"COMMAND"`` and ``"COMMAND SUBCOMMAND"`` of every (sub)command of ``parser``."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out.append(prefix + name)
                out += _commands(sub, prefix + name + " ")
    return out


def test_every_command_has_its_default_log_level():
    from clusterspace.cli import DEFAULT_LOG_LEVELS

    commands = _commands(build_parser())
    top = [c for c in commands if " " not in c]
    assert sorted(c for c in DEFAULT_LOG_LEVELS if " " not in c) == sorted(top)
    assert set(DEFAULT_LOG_LEVELS) <= set(commands)  # no entry for a command that is gone


@pytest.mark.parametrize(
    "argv, level",
    [
        (["router"], "INFO"),
        (["coordinator"], "INFO"),
        (["agent"], "INFO"),
        (["gateway"], "INFO"),
        (["up"], "INFO"),
        (["record", "x.mcap"], "INFO"),
        (["watch"], "INFO"),
        (["sim", "ev3fs", "DIR"], "INFO"),
        (["sim", "run", "line-pd"], "WARNING"),
        (["sim", "list"], "WARNING"),
        (["sim", "grid"], "WARNING"),
        (["report", "thesis"], "WARNING"),
        (["plot", "x.mcap"], "WARNING"),
        (["bench"], "WARNING"),
        (["bundle"], "WARNING"),
        (["keys", "new", "r1"], "WARNING"),
        (["certs", "acl", "DIR"], "WARNING"),
        (["--log-level", "DEBUG", "sim", "run", "line-pd"], "DEBUG"),
        (["--log-level", "ERROR", "router"], "ERROR"),
    ],
)
def test_services_log_at_info_and_one_shot_commands_at_warning(argv, level):
    from clusterspace.cli import log_level_of

    assert log_level_of(build_parser().parse_args(argv)) == level


def test_sim_run_logs_no_info_unless_asked(tmp_path):
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=os.getcwd())
    run = [sys.executable, "-m", "clusterspace"]
    scenario = ["sim", "run", "line-pd", "--set", "duration_s=0.5"]
    quiet = subprocess.run(run + scenario, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert quiet.returncode == 0, quiet.stderr
    assert quiet.stderr == "" and "final" in quiet.stdout
    loud = subprocess.run(
        run + ["--log-level", "INFO"] + scenario,
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    assert loud.returncode == 0, loud.stderr
    assert "INFO coordinator.runtime: robot r1 is present" in loud.stderr
