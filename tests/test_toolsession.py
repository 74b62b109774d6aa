"""Tool sessions (clusterspace/toolsession.py): from CLI options to a zenoh session."""

import json
import socket

import pytest

from clusterspace import toolsession
from clusterspace.cli import build_parser
from protocol.errors import ConfigError, InvalidIdError, LinkError


def parse(*argv):
    return build_parser().parse_args(list(argv))


@pytest.mark.parametrize("tool", ["fault show", "watch", "record out.mcap"])
def test_every_tool_gets_the_same_target_from_its_options(tool):
    argv = tool.split()
    plain = toolsession.tool_target(parse(*argv))
    assert plain == ("tcp/127.0.0.1:7447", "demo", None)
    given = toolsession.tool_target(parse(*argv, "--router", "tcp/h:1", "--cluster", "c1"))
    assert given == ("tcp/h:1", "c1", None)


def test_with_certs_the_router_defaults_to_tls_and_the_identity_is_checked(tmp_path):
    args = parse("watch", "--certs", str(tmp_path))
    assert toolsession.tool_router(args) == "tls/127.0.0.1:7447"
    # an empty folder: the certificates are missing, and the error names the first one
    with pytest.raises(ConfigError, match="ca.pem is missing"):
        toolsession.tool_target(args)
    # a tls identity on a plain tcp router is refused before any file is read
    with pytest.raises(ConfigError, match="--router tcp/h:1: with --certs every endpoint"):
        toolsession.tool_target(parse("watch", "--certs", str(tmp_path), "--router", "tcp/h:1"))


def test_a_bad_cluster_name_is_an_invalid_id_error():
    with pytest.raises(InvalidIdError, match="cluster name"):
        toolsession.tool_target(parse("watch", "--cluster", "a/b"))


def connect_setting(config):
    return json.loads(config.get_json("connect"))


def test_the_config_carries_the_connect_timeout_and_the_extra_settings():
    config = toolsession.tool_config("tcp/127.0.0.1:1")
    connect = connect_setting(config)
    assert connect["endpoints"] == ["tcp/127.0.0.1:1"]
    assert connect["timeout_ms"] == toolsession.CONNECT_TIMEOUT_MS == 3000
    assert json.loads(config.get_json("mode")) == "client"
    assert (
        connect_setting(toolsession.tool_config("tcp/h:1", connect_timeout_ms=250))["timeout_ms"]
        == 250
    )
    # None: retry for ever, as the long-running processes (and the benchmarks' clients) do
    assert (
        connect_setting(toolsession.tool_config("tcp/h:1", connect_timeout_ms=None))["timeout_ms"]
        == -1
    )
    extra = {"transport/link/tx/lease": 1500}
    config = toolsession.tool_config("tcp/h:1", zenoh_extra=extra)
    assert json.loads(config.get_json("transport/link/tx/lease")) == 1500


def test_no_router_is_a_link_error_naming_it_and_the_timeout():
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    router = "tcp/127.0.0.1:%d" % port
    with pytest.raises(LinkError, match="no zenoh router reachable at %s within 0.3 s" % router):
        toolsession.open_tool_session(router, connect_timeout_ms=300)


def test_tool_stdout_keeps_stdout_for_results_and_sends_fd1_writers_to_stderr():
    # zenoh's Rust logger writes straight to fd 1; a --json consumer must not see it
    import subprocess
    import sys

    code = (
        "import os\nfrom clusterspace.toolsession import tool_stdout\n"
        "out = tool_stdout()\nos.write(1, b'a zenoh log line\\n')\n"
        "print('{\"result\": 1}', file=out)\nout.flush()\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == '{"result": 1}\n'
    assert "a zenoh log line" in proc.stderr


def test_tool_stdout_is_sys_stdout_when_it_is_captured(capsys):
    import sys

    assert toolsession.tool_stdout() is sys.stdout
