"""Unit tests of ``cluster deploy ev3`` above the SSH seam: quoting, the unit, validation,
and how each brick-side failure is reported.  The real SSH path is in
tests/integration/test_deploy.py."""

import subprocess

import pytest

from clusterspace.deploy import (
    DeployError,
    DeployOptions,
    deploy,
    load_deployment,
    parse_gateway,
    render_unit,
    systemd_quote,
)
from clusterspace.linkkeys import new_keys
from protocol.errors import ConfigError


def options(tmp_path, **overrides):
    keys = tmp_path / "keys"
    if not (keys / "r1.key").exists():
        new_keys(["r1"], str(keys))
    bundle = tmp_path / "agent.pyz"
    bundle.write_bytes(b"PK fake bundle bytes")
    fields = dict(
        host="ev3-1.local",
        robot_id="r1",
        gateway=("192.168.1.10", 7448),
        keys_dir=str(keys),
        bundle=str(bundle),
        settle_s=0.0,
    )
    fields.update(overrides)
    return DeployOptions(**fields)


# ----------------------------------------------------------------------- systemd quoting
@pytest.mark.parametrize(
    "word, quoted",
    [
        ("/usr/bin/python3", "/usr/bin/python3"),
        ("udp://10.0.0.5:7448", "udp://10.0.0.5:7448"),
        ("a b", '"a b"'),
        ("50%", '"50%%"'),  # % starts a specifier: doubled
        ("$HOME", '"$$HOME"'),  # $ starts a variable: doubled
        ('say "hi"\\', '"say \\"hi\\"\\\\"'),
        ("", '""'),
    ],
)
def test_systemd_quote(word, quoted):
    assert systemd_quote(word) == quoted


def test_systemd_quote_refuses_control_characters():
    with pytest.raises(ConfigError, match="control characters"):
        systemd_quote("a\nExecStart=/bin/sh")


# ------------------------------------------------------------------------------ the unit
def test_the_default_unit(tmp_path):
    unit = render_unit(options(tmp_path))
    lines = unit.splitlines()
    assert "User=robot" in lines
    assert "WorkingDirectory=/home/robot/clusterspace" in lines
    assert (
        "ExecStart=/usr/bin/python3 /home/robot/clusterspace/agent.pyz --robot-id r1 "
        "--link udp://192.168.1.10:7448 --key-file /home/robot/clusterspace/r1.key "
        "--log-level INFO"
    ) in lines
    assert "ExecStopPost=/usr/bin/python3 /home/robot/clusterspace/agent.pyz --stop-all" in lines
    assert {
        "Restart=on-failure",
        "RestartSec=3",
        "KillSignal=SIGTERM",
        "TimeoutStopSec=5",
        "StartLimitIntervalSec=0",
        "WantedBy=multi-user.target",
        "After=network-online.target",
    } <= set(lines)
    assert lines.index("[Unit]") < lines.index("[Service]") < lines.index("[Install]")


def test_the_unit_carries_config_sysfs_root_and_ipv6_gateways(tmp_path):
    config = tmp_path / "robot.json"
    config.write_text('{"wheel_radius_m": 0.028}')
    opts = options(
        tmp_path,
        user="root",
        config_file=str(config),
        sysfs_root="/mnt/sys",
        gateway=("fd00::1", 7448),
        log_level="DEBUG",
    )
    lines = render_unit(opts).splitlines()
    assert "WorkingDirectory=/root/clusterspace" in lines
    assert (
        "ExecStart=/usr/bin/python3 /root/clusterspace/agent.pyz --robot-id r1 --link "
        "udp://[fd00::1]:7448 --key-file /root/clusterspace/r1.key --config "
        "/root/clusterspace/agent.json --sysfs-root /mnt/sys --log-level DEBUG"
    ) in lines
    assert (
        "ExecStopPost=/usr/bin/python3 /root/clusterspace/agent.pyz --stop-all "
        "--sysfs-root /mnt/sys"
    ) in lines


# ---------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "field, value, message",
    [
        ("host", "-oProxyCommand=evil", "host"),
        ("host", "two words", "host"),
        ("robot_id", "r 1", "--robot-id"),
        ("user", "Robot;rm", "--user"),
        ("port", 0, "--port"),
        ("remote_dir", "clusterspace", "--remote-dir"),
        ("remote_dir", "/home/robot/my robots", "--remote-dir"),
        ("python", "python3", "--python"),
        ("ssh_options", ("-oProxyCommand=x",), "--ssh-option"),
        ("ssh_options", ("Compression",), "--ssh-option"),
        ("settle_s", float("nan"), "--settle"),
        ("identity", "/no/such/key", "--identity"),
        ("config_file", "/no/such/robot.toml", "--config"),
    ],
)
def test_bad_options_are_config_errors(tmp_path, field, value, message):
    with pytest.raises(ConfigError, match=message):
        options(tmp_path, **{field: value})


def test_unknown_options_are_refused(tmp_path):
    with pytest.raises(TypeError):
        options(tmp_path, hostname="x")


@pytest.mark.parametrize(
    "text, expected",
    [
        ("10.0.0.5:7448", ("10.0.0.5", 7448)),
        ("udp://pc.local:9000", ("pc.local", 9000)),
    ],
)
def test_parse_gateway(text, expected):
    assert parse_gateway(text) == expected


@pytest.mark.parametrize("text", ["10.0.0.5", "pc:0", "pc:http", ""])
def test_parse_gateway_rejects(text):
    with pytest.raises(ConfigError, match="--gateway"):
        parse_gateway(text)


def test_a_missing_key_says_how_to_make_one(tmp_path):
    opts = options(tmp_path, robot_id="r2")
    with pytest.raises(ConfigError, match="cluster keys new r2 -o"):
        load_deployment(opts)


def test_a_config_typo_fails_before_the_brick(tmp_path):
    config = tmp_path / "robot.toml"
    config.write_text("wheel_radius = 0.028\n")
    with pytest.raises(ConfigError, match="wheel_radius"):
        load_deployment(options(tmp_path, config_file=str(config)))


def test_a_toml_config_is_installed_as_json_the_bricks_python_reads(tmp_path, monkeypatch):
    """The brick's Python 3.5 has no TOML parser: a TOML file installed as is made the
    agent exit ("TOML config files need Python >= 3.11 or tomli") and systemd restart it
    every 3 s forever.  The deploy checks it on the PC and installs it as JSON."""
    import protocol.config
    from agents.config import AGENT_SCHEMA
    from protocol.config import load

    config = tmp_path / "robot.toml"
    config.write_text("wheel_radius_m = 0.03\ninitial_pose = [0.5, 0.0, 1.5708]\n")
    opts = options(tmp_path, config_file=str(config))
    deployment = load_deployment(opts)
    assert opts.remote_config.endswith("/agent.json")
    installed = tmp_path / "agent.json"
    installed.write_bytes(deployment.config_bytes)
    monkeypatch.setattr(protocol.config, "_toml", lambda: None)  # the brick: no TOML
    on_brick = load(AGENT_SCHEMA, path=str(installed))
    assert on_brick.wheel_radius_m == 0.03
    assert tuple(on_brick.initial_pose) == (0.5, 0.0, 1.5708)
    with pytest.raises(ConfigError, match="TOML config files need"):
        load(AGENT_SCHEMA, path=str(config))  # what the brick said before


# ------------------------------------------------------------------- steps over the seam
class Brick:
    """A scripted ``subprocess.run`` for :class:`clusterspace.deploy.Ssh`: answers each
    remote command by the first rule whose text it contains (default: exit 0)."""

    def __init__(self, rules=(), master=(0, "")):
        self.rules = list(rules)
        self.master = master
        self.commands = []  # (remote command, stdin)
        self.closed = False

    def __call__(self, argv, **kwargs):
        if "-M" in argv:
            code, message = self.master
            kwargs["stderr"].write(message.encode())
            return subprocess.CompletedProcess(argv, code)
        if "-O" in argv:
            self.closed = True
            return subprocess.CompletedProcess(argv, 0)
        command = argv[-1]
        self.commands.append((command, kwargs.get("input")))
        for text, code, out, err in self.rules:
            if text in command:
                return subprocess.CompletedProcess(argv, code, out.encode(), err.encode())
        if "sys.version_info" in command:
            return subprocess.CompletedProcess(argv, 0, b"3.5.3\n", b"")
        if "is-active" in command:
            return subprocess.CompletedProcess(argv, 0, b"active\n", b"")
        return subprocess.CompletedProcess(argv, 0, b"", b"")

    def ran(self, text):
        return any(text in command for command, _ in self.commands)


def run(opts, brick):
    lines = []
    try:
        code = deploy(opts, out=lines.append, runner=brick, sleep=lambda s: None)
    finally:
        assert brick.closed or brick.master[0] != 0  # the master is always ended
    return code, lines


def test_a_good_deploy_runs_every_step_in_order(tmp_path):
    brick = Brick()
    code, lines = run(options(tmp_path), brick)
    assert code == 0
    order = [
        "sys.version_info",
        "import msgpack",
        "mkdir -p",
        "agent.pyz.part",
        "r1.key.part",
        "--version",
        ".service.part",
        "install -m 0644",
        "daemon-reload",
        "enable",
        "restart",
        "is-active",
    ]
    positions = [next(i for i, (c, _) in enumerate(brick.commands) if text in c) for text in order]
    assert positions == sorted(positions)
    bundle_stdin = next(s for c, s in brick.commands if "agent.pyz.part" in c)
    assert bundle_stdin == b"PK fake bundle bytes"
    assert lines[-1].startswith("deployed r1 to ev3-1.local")


@pytest.mark.parametrize(
    "reply, message",
    [
        ((0, "3.4.2\n", ""), "is Python 3.4.2; the agent needs 3.5 or newer"),
        ((127, "", "sh: 1: /usr/bin/python3: not found"), "no Python at /usr/bin/python3"),
        ((0, "garbage\n", ""), "not a version"),
    ],
)
def test_python_problems_stop_before_anything_is_copied(tmp_path, reply, message):
    brick = Brick([("sys.version_info",) + reply])
    with pytest.raises(DeployError, match=message):
        run(options(tmp_path), brick)
    assert not brick.ran("mkdir")


def test_a_sudo_that_wants_a_password_says_what_to_do(tmp_path):
    brick = Brick([("sudo -n install", 1, "", "sudo: a password is required\n")])
    with pytest.raises(DeployError, match="--ask-sudo-password"):
        run(options(tmp_path), brick)
    assert not brick.ran("daemon-reload")


def test_the_sudo_password_goes_to_every_sudo_step_on_stdin(tmp_path):
    brick = Brick()
    run(options(tmp_path, sudo_password="maker"), brick)
    sudo_steps = [(c, s) for c, s in brick.commands if c.startswith("sudo ")]
    assert [c.split()[4] for c, _ in sudo_steps] == [
        "install",
        "systemctl",
        "systemctl",
        "systemctl",
    ]
    assert all(c.startswith("sudo -S -p '' ") and s == b"maker\n" for c, s in sudo_steps)


def test_no_sudo_at_all(tmp_path):
    brick = Brick()
    run(options(tmp_path, sudo=""), brick)
    assert not brick.ran("sudo")


def test_an_agent_that_does_not_stay_up_shows_its_journal(tmp_path):
    brick = Brick(
        [
            ("is-active", 3, "activating\n", ""),
            ("journalctl", 0, "agent: error: motor on port outB disconnected\n", ""),
        ]
    )
    with pytest.raises(DeployError, match="the agent is activating, not active"):
        run(options(tmp_path), brick)
    assert brick.ran("journalctl -u clusterspace-agent-r1.service -n 30 --no-pager")


def test_a_corrupted_copy_is_not_installed(tmp_path):
    brick = Brick([("agent.pyz.part", 3, "", "")])
    with pytest.raises(DeployError, match="does not match"):
        run(options(tmp_path), brick)
    assert not brick.ran("r1.key")


def test_a_dropped_connection_names_the_step(tmp_path):
    brick = Brick([("mkdir", 255, "", "Connection to ev3-1.local closed by remote host.")])
    with pytest.raises(DeployError, match="create /home/robot/clusterspace.*SSH connection"):
        run(options(tmp_path), brick)


def test_a_refused_login_is_reported_with_ssh_words(tmp_path):
    brick = Brick(master=(255, "robot@ev3-1.local: Permission denied (publickey,password).\n"))
    with pytest.raises(
        DeployError,
        match=r"cannot connect to robot@ev3-1.local port 22: "
        r"robot@ev3-1.local: Permission denied",
    ):
        run(options(tmp_path), brick)
    assert brick.commands == []


def test_no_start_installs_and_enables_only(tmp_path):
    brick = Brick()
    run(options(tmp_path, start=False), brick)
    assert brick.ran("enable") and not brick.ran("restart") and not brick.ran("is-active")
