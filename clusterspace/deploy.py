"""``cluster deploy ev3``: install the brick agent on an EV3 under ev3dev, over SSH.

One run, in order (every step printed; ``--dry-run`` prints them and touches nothing):

1. open **one** SSH connection with the system's OpenSSH client (``ControlMaster``) and
   reuse it for every later step, so a password is asked at most once;
2. check the brick's Python (3.5 or newer) and msgpack, and say exactly what to install
   when one is missing (before anything is copied);
3. copy the bundle, the robot's key (mode 0600) and, if given, its agent config (checked
   on the PC, then installed as ``agent.json`` whatever its format: the brick's Python
   3.5 has no TOML parser) into ``--remote-dir`` (default ``/home/USER/clusterspace``,
   mode 0700); every copy goes to a temporary name, is checked against its SHA-256 on the
   brick, then renamed;
4. check the copied bundle runs on the brick (``agent.pyz --version``);
5. render the systemd unit ``clusterspace-agent-ID.service`` (:func:`render_unit`: restart
   on failure, every motor stopped in ``ExecStopPost``), install it into ``--unit-dir``,
   reload systemd, enable it at boot, (re)start it, and watch it stay active for
   ``--settle`` seconds (on failure, the unit's journal is shown).

The remote side needs only a POSIX shell, ``mkdir``/``chmod``/``cat``/``mv``/``install``,
Python and systemd, all on a stock ev3dev image.  Everything the brick runs is built
from :class:`DeployOptions` by quoting each value (``shlex.quote`` for the remote shell,
:func:`systemd_quote` for the unit), so odd paths cannot inject commands.
"""

from __future__ import annotations

import getpass
import hashlib
import json
import os
import re
import shlex
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from protocol.errors import ClusterspaceError, ConfigError
from protocol.keys import is_valid_id

#: minimum Python on the brick (ev3dev-stretch ships 3.5.3)
MIN_BRICK_PYTHON = (3, 5)

#: what to do when the brick has no msgpack (mirrors docs/ev3.md section 2)
MSGPACK_HELP = "\n".join(
    [
        "msgpack is missing on the brick. On ev3dev-stretch (Debian 9, now archived) run on "
        "the brick:",
        "  sudo sed -i 's|http://deb.debian.org/debian|http://archive.debian.org/debian|; "
        "/stretch-updates/d; /security/d' /etc/apt/sources.list",
        "  sudo apt-get -o Acquire::Check-Valid-Until=false update",
        "  sudo apt-get install python3-msgpack",
        "then run this deploy again (docs/ev3.md, section 2).",
    ]
)

_USER_RE = re.compile(r"^[a-z_][a-z0-9_.-]{0,31}$")
_HOST_RE = re.compile(r"^[A-Za-z0-9_.:%\[\]-]+$")
_SYSTEMD_SAFE = re.compile(r"^[A-Za-z0-9_./:=,@+\[\]-]+$")


class DeployError(ClusterspaceError, RuntimeError):
    """A deploy step failed on the brick or on the way there; the message says which and why."""


def systemd_quote(arg: str) -> str:
    """``arg`` as one word of a systemd ``Exec*=`` command line.

    ``%`` and ``$`` are doubled (systemd expands specifiers and variables in command lines);
    words with characters outside ``[A-Za-z0-9_./:=,@+[]-]`` are double-quoted with ``\\``
    and ``"`` escaped.  Control characters raise :class:`ConfigError`.
    """
    if any(ord(ch) < 0x20 or ord(ch) == 0x7F for ch in arg):
        raise ConfigError("%r: control characters cannot go into a systemd unit" % (arg,))
    text = arg.replace("%", "%%").replace("$", "$$")
    if arg and _SYSTEMD_SAFE.match(arg):
        return text
    return '"%s"' % text.replace("\\", "\\\\").replace('"', '\\"')


def parse_gateway(text: str) -> tuple[str, int]:
    """``HOST:PORT`` or ``udp://HOST:PORT`` -> ``(host, port)``; :class:`ConfigError` if bad."""
    from protocol.udp_link import parse_udp_endpoint

    endpoint = text if text.startswith("udp://") else "udp://" + text
    try:
        return parse_udp_endpoint(endpoint)
    except ValueError as exc:
        raise ConfigError("--gateway %r: %s (expected HOST:PORT)" % (text, exc)) from exc


@dataclass(frozen=True)
class DeployOptions:
    """Everything one ``cluster deploy ev3`` run needs; validated on construction.

    ``host``/``user``/``port``/``identity``/``ssh_options`` reach the brick;
    ``remote_dir`` (absolute, default ``/home/USER/clusterspace``, ``/root/...`` for root)
    holds the bundle, key and config; ``unit_dir`` receives the unit; ``python`` is the
    brick's interpreter; ``sudo`` prefixes the commands that need root (empty: none);
    ``settle_s`` is how long the started agent must stay active.
    """

    host: str
    robot_id: str
    gateway: tuple[str, int]
    user: str = "robot"
    port: int = 22
    identity: str | None = None
    ssh_options: tuple[str, ...] = ()
    keys_dir: str = "keys"
    config_file: str | None = None
    bundle: str | None = None
    remote_dir: str | None = None
    unit_dir: str = "/etc/systemd/system"
    python: str = "/usr/bin/python3"
    sudo: str = "sudo -n"
    sudo_password: str | None = field(default=None, repr=False)
    systemctl: str = "systemctl"
    journalctl: str = "journalctl"
    sysfs_root: str | None = None
    log_level: str = "INFO"
    start: bool = True
    settle_s: float = 8.0
    ssh: str = "ssh"

    def __post_init__(self):
        if not self.host or not _HOST_RE.match(self.host) or self.host.startswith("-"):
            raise ConfigError("host %r: expected a host name or address" % (self.host,))
        if not is_valid_id(self.robot_id):
            raise ConfigError("--robot-id %r: not a valid robot id" % (self.robot_id,))
        if not _USER_RE.match(self.user):
            raise ConfigError("--user %r: not a valid user name" % (self.user,))
        if not 1 <= self.port <= 65535:
            raise ConfigError("--port %r: expected 1..65535" % (self.port,))
        if not self.settle_s >= 0.0:
            raise ConfigError("--settle %r: expected seconds >= 0" % (self.settle_s,))
        if self.log_level not in ("DEBUG", "INFO", "WARNING", "ERROR"):
            raise ConfigError(
                "--agent-log-level %r: DEBUG, INFO, WARNING or ERROR" % (self.log_level,)
            )
        for name in ("remote_dir", "unit_dir", "python", "sysfs_root"):
            value = getattr(self, name)
            if value is None:
                continue
            if not value.startswith("/") or re.search(r"\s", value):
                raise ConfigError(
                    "--%s %r: expected an absolute path without spaces"
                    % (name.replace("_", "-"), value)
                )
            systemd_quote(value)  # control characters
        for option in self.ssh_options:
            if not option or option.startswith("-") or "=" not in option:
                raise ConfigError("--ssh-option %r: expected NAME=VALUE" % (option,))
        if self.identity is not None and not os.path.isfile(self.identity):
            raise ConfigError("--identity %r: no such file" % (self.identity,))
        if self.config_file is not None and not os.path.isfile(self.config_file):
            raise ConfigError("--config %r: no such file" % (self.config_file,))

    # ---------------------------------------------------------------- remote layout
    @property
    def brick_dir(self) -> str:
        """The folder on the brick that holds bundle, key and config."""
        if self.remote_dir:
            return self.remote_dir.rstrip("/") or "/"
        home = "/root" if self.user == "root" else "/home/" + self.user
        return home + "/clusterspace"

    @property
    def unit_name(self) -> str:
        return "clusterspace-agent-%s.service" % self.robot_id

    @property
    def key_file(self) -> str:
        return os.path.join(self.keys_dir, self.robot_id + ".key")

    def remote(self, name: str) -> str:
        """The brick path of file ``name`` in :attr:`brick_dir`."""
        return self.brick_dir.rstrip("/") + "/" + name

    @property
    def remote_config(self) -> str | None:
        if self.config_file is None:
            return None
        return self.remote("agent.json")  # always JSON: the brick's Python has no TOML


def agent_command(opts: DeployOptions) -> list[str]:
    """The agent's command line on the brick (the unit's ``ExecStart``), as words."""
    words = [
        opts.python,
        opts.remote("agent.pyz"),
        "--robot-id",
        opts.robot_id,
        "--link",
        "udp://%s:%d" % _bracket(opts.gateway),
        "--key-file",
        opts.remote(opts.robot_id + ".key"),
    ]
    if opts.remote_config:
        words += ["--config", opts.remote_config]
    if opts.sysfs_root:
        words += ["--sysfs-root", opts.sysfs_root]
    return words + ["--log-level", opts.log_level]


def stop_command(opts: DeployOptions) -> list[str]:
    """The command that stops every motor (the unit's ``ExecStopPost``), as words."""
    words = [opts.python, opts.remote("agent.pyz"), "--stop-all"]
    if opts.sysfs_root:
        words += ["--sysfs-root", opts.sysfs_root]
    return words


def _bracket(gateway: tuple[str, int]) -> tuple[str, int]:
    host, port = gateway
    return ("[%s]" % host if ":" in host else host), port


def render_unit(opts: DeployOptions) -> str:
    """The systemd unit that runs this robot's agent on the brick.

    ``Restart=on-failure`` with no start limit (a robot keeps trying until the fault is
    fixed; every attempt is in the journal), SIGTERM then 5 s before SIGKILL (the agent
    stops its motors on SIGTERM), and ``ExecStopPost`` stopping every tacho motor whatever
    way the agent ended.
    """
    host, port = _bracket(opts.gateway)
    return "\n".join(
        [
            "# written by `cluster deploy ev3` -- clusterspace agent of robot %s" % opts.robot_id,
            "[Unit]",
            "Description=clusterspace agent %s (gateway %s:%d)" % (opts.robot_id, host, port),
            "Wants=network-online.target",
            "After=network-online.target",
            "StartLimitIntervalSec=0",
            "",
            "[Service]",
            "Type=simple",
            "User=%s" % opts.user,
            "WorkingDirectory=%s" % opts.brick_dir,
            "Environment=PYTHONUNBUFFERED=1",
            "ExecStart=%s" % " ".join(systemd_quote(w) for w in agent_command(opts)),
            "ExecStopPost=%s" % " ".join(systemd_quote(w) for w in stop_command(opts)),
            "KillSignal=SIGTERM",
            "TimeoutStopSec=5",
            "Restart=on-failure",
            "RestartSec=3",
            "",
            "[Install]",
            "WantedBy=multi-user.target",
            "",
        ]
    )


# -------------------------------------------------------------------------------- SSH
@dataclass
class Result:
    """One remote command's exit status and output (text)."""

    returncode: int
    stdout: str
    stderr: str


class Ssh:
    """The system's OpenSSH client with one reused connection (``ControlMaster``).

    :meth:`open` starts the master connection in the background (``-M -N -f``), every
    :meth:`run` goes through it, :meth:`close` ends it.  ``runner`` is
    :func:`subprocess.run` (a seam for unit tests of the steps above it).
    """

    def __init__(self, opts: DeployOptions, runner: Callable = subprocess.run):
        self.opts = opts
        self.runner = runner
        self.control_dir: str | None = None
        self.connected = False

    def _control_path(self) -> str:
        if self.control_dir is None:
            self.control_dir = tempfile.mkdtemp(prefix="cs-ssh-")
        return os.path.join(self.control_dir, "%C")

    def argv(self, *extra: str) -> list[str]:
        """The ``ssh`` words before the remote command, ``extra`` options included."""
        opts = self.opts
        words = [
            opts.ssh,
            "-p",
            str(opts.port),
            "-o",
            "ControlPath=" + self._control_path(),
            "-o",
            "StrictHostKeyChecking=accept-new",
            "-o",
            "ConnectTimeout=10",
            "-o",
            "ServerAliveInterval=5",
        ]
        if opts.identity:
            words += ["-i", opts.identity, "-o", "IdentitiesOnly=yes"]
        for option in opts.ssh_options:
            words += ["-o", option]
        return words + list(extra) + ["%s@%s" % (opts.user, opts.host)]

    def open(self) -> None:
        """Connect (asking for a password on the terminal if the brick wants one)."""
        with tempfile.TemporaryFile() as err:
            # stderr to a file, not a pipe: the backgrounded master keeps it open
            try:
                proc = self.runner(
                    self.argv("-M", "-N", "-f", "-o", "ControlPersist=300"),
                    stdin=None,
                    stdout=subprocess.DEVNULL,
                    stderr=err,
                    timeout=120,
                )
            except FileNotFoundError as exc:
                raise DeployError(
                    "no OpenSSH client %r on this machine (Debian: "
                    "apt-get install openssh-client)" % self.opts.ssh
                ) from exc
            except subprocess.TimeoutExpired as exc:
                raise DeployError("ssh to %s timed out" % self.opts.host) from exc
            err.seek(0)
            message = err.read().decode("utf-8", "replace").strip()
        self.connected = proc.returncode == 0
        if proc.returncode != 0:
            raise DeployError(
                "cannot connect to %s@%s port %d: %s"
                % (
                    self.opts.user,
                    self.opts.host,
                    self.opts.port,
                    message.splitlines()[-1] if message else "ssh exit %d" % proc.returncode,
                )
            )

    def run(self, command: str, stdin: bytes | None = None, timeout_s: float = 120.0) -> Result:
        """Run the shell ``command`` on the brick through the master connection."""
        try:
            proc = self.runner(
                self.argv("-o", "ControlMaster=no", "-o", "BatchMode=yes") + [command],
                input=stdin if stdin is not None else b"",
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                timeout=timeout_s,
            )
        except subprocess.TimeoutExpired as exc:
            raise DeployError(
                "the brick did not finish %r within %.0f s" % (command, timeout_s)
            ) from exc
        return Result(
            proc.returncode,
            proc.stdout.decode("utf-8", "replace"),
            proc.stderr.decode("utf-8", "replace"),
        )

    def close(self) -> None:
        """End the master connection (if any) and remove its socket folder."""
        if self.control_dir is None:
            return
        if self.connected:
            try:
                self.runner(
                    self.argv("-O", "exit"),
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    timeout=10,
                )
            except (OSError, subprocess.TimeoutExpired):
                pass  # the master ends by itself after ControlPersist
            self.connected = False
        shutil.rmtree(self.control_dir, ignore_errors=True)
        self.control_dir = None


# ------------------------------------------------------------------------------ steps
@dataclass
class Step:
    """One deploy step: a remote shell command, its stdin, and how to judge its result.

    ``check(result)`` returns a short detail for the log or raises :class:`DeployError`.
    """

    title: str
    command: str
    check: Callable[[Result], str]
    stdin: bytes | None = None
    stdin_label: str = ""
    sudo: bool = False
    repeat_s: float = 0.0  # run again every 0.5 s for this long (all must pass)
    journal_on_failure: bool = False  # show the unit's journal when the check fails


def _q(text: str) -> str:
    return shlex.quote(text)


def _sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


_VERIFY = (
    'import hashlib,sys; d=open(sys.argv[1],"rb").read(); '
    "sys.exit(0 if hashlib.sha256(d).hexdigest()==sys.argv[2] else 3)"
)


def _first_line(result: Result) -> str:
    text = (result.stderr.strip() or result.stdout.strip()).splitlines()
    return text[-1] if text else "exit status %d" % result.returncode


def _expect_ok(what: str) -> Callable[[Result], str]:
    def check(result: Result) -> str:
        if result.returncode != 0:
            raise DeployError("%s failed: %s" % (what, _first_line(result)))
        return result.stdout.strip().splitlines()[-1] if result.stdout.strip() else ""

    return check


class Deployment:
    """The steps of one deploy, built from :class:`DeployOptions` and the local files."""

    def __init__(
        self, opts: DeployOptions, bundle_bytes: bytes, key_bytes: bytes, config_bytes: bytes | None
    ):
        self.opts = opts
        self.bundle_bytes = bundle_bytes
        self.key_bytes = key_bytes
        self.config_bytes = config_bytes
        self.unit_text = render_unit(opts)

    def _sudo(self, command: str) -> str:
        opts = self.opts
        if not opts.sudo:
            return command
        prefix = "sudo -S -p ''" if opts.sudo_password is not None else opts.sudo
        return prefix + " " + command

    def _put(self, title: str, data: bytes, remote_path: str, mode: str, label: str) -> Step:
        part = remote_path + ".part"
        command = "umask 077 && cat > %s && %s -c %s %s %s && chmod %s %s && mv -f %s %s" % (
            _q(part),
            _q(self.opts.python),
            _q(_VERIFY),
            _q(part),
            _sha256_hex(data),
            mode,
            _q(part),
            _q(part),
            _q(remote_path),
        )

        def check(result: Result) -> str:
            if result.returncode == 3:
                raise DeployError(
                    "%s: the copy on the brick does not match (SHA-256); "
                    "the link dropped bytes -- run again" % title
                )
            if result.returncode != 0:
                raise DeployError("%s failed: %s" % (title, _first_line(result)))
            return "%d bytes, sha256 %s" % (len(data), _sha256_hex(data)[:12])

        return Step(title, command, check, stdin=data, stdin_label=label)

    def steps(self) -> list[Step]:
        opts = self.opts
        py = _q(opts.python)
        unit = _q(opts.unit_name)
        steps = [
            Step(
                "check the brick's Python (%d.%d or newer)" % MIN_BRICK_PYTHON,
                "%s -c %s" % (py, _q('import sys; print("%d.%d.%d" % sys.version_info[:3])')),
                self._check_python,
            ),
            Step(
                "check msgpack on the brick",
                "%s -c %s" % (py, _q('import msgpack; print(".".join(map(str, msgpack.version)))')),
                self._check_msgpack,
            ),
            Step(
                "create %s (mode 0700)" % opts.brick_dir,
                "mkdir -p %s && chmod 700 %s" % (_q(opts.brick_dir), _q(opts.brick_dir)),
                _expect_ok("creating %s" % opts.brick_dir),
            ),
            self._put(
                "copy the bundle to %s" % opts.remote("agent.pyz"),
                self.bundle_bytes,
                opts.remote("agent.pyz"),
                "0755",
                "agent.pyz",
            ),
            self._put(
                "copy the key of %s (mode 0600)" % opts.robot_id,
                self.key_bytes,
                opts.remote(opts.robot_id + ".key"),
                "0600",
                opts.key_file,
            ),
        ]
        if self.config_bytes is not None:
            steps.append(
                self._put(
                    "copy the agent config to %s" % opts.remote_config,
                    self.config_bytes,
                    opts.remote_config,
                    "0644",
                    str(opts.config_file),
                )
            )
        steps += [
            Step(
                "check the bundle runs on the brick",
                "%s %s --version" % (py, _q(opts.remote("agent.pyz"))),
                _expect_ok("running agent.pyz --version on the brick"),
            ),
            self._put(
                "write the unit %s" % opts.remote(opts.unit_name),
                self.unit_text.encode("utf-8"),
                opts.remote(opts.unit_name),
                "0644",
                "rendered unit",
            ),
            Step(
                "install the unit into %s" % opts.unit_dir,
                self._sudo(
                    "install -m 0644 %s %s"
                    % (_q(opts.remote(opts.unit_name)), _q(opts.unit_dir + "/" + opts.unit_name))
                ),
                self._check_sudo("installing the unit"),
                sudo=True,
            ),
            Step(
                "reload systemd",
                self._sudo("%s daemon-reload" % opts.systemctl),
                self._check_sudo("systemctl daemon-reload"),
                sudo=True,
            ),
            Step(
                "enable %s at boot" % opts.unit_name,
                self._sudo("%s enable %s" % (opts.systemctl, unit)),
                self._check_sudo("systemctl enable"),
                sudo=True,
            ),
        ]
        if opts.start:
            steps += [
                Step(
                    "(re)start the agent",
                    self._sudo("%s restart %s" % (opts.systemctl, unit)),
                    self._check_sudo("systemctl restart"),
                    sudo=True,
                ),
                Step(
                    "check the agent stays active for %g s" % opts.settle_s,
                    "%s is-active %s" % (opts.systemctl, unit),
                    self._check_active,
                    repeat_s=opts.settle_s,
                    journal_on_failure=True,
                ),
            ]
        return steps

    # ------------------------------------------------------------------------ checks
    def _check_python(self, result: Result) -> str:
        opts = self.opts
        if result.returncode == 127:
            raise DeployError(
                "no Python at %s on %s (ev3dev ships /usr/bin/python3; pass "
                "--python PATH if it lives elsewhere)" % (opts.python, opts.host)
            )
        if result.returncode != 0:
            raise DeployError(
                "running %s on %s failed: %s" % (opts.python, opts.host, _first_line(result))
            )
        text = result.stdout.strip()
        try:
            version = tuple(int(part) for part in text.split("."))
        except ValueError:
            raise DeployError(
                "%s on %s printed %r, not a version" % (opts.python, opts.host, text)
            ) from None
        if version[:2] < MIN_BRICK_PYTHON:
            raise DeployError(
                "%s on %s is Python %s; the agent needs %d.%d or newer "
                "(ev3dev-stretch has 3.5.3: flash a current ev3dev image)"
                % ((opts.python, opts.host, text) + MIN_BRICK_PYTHON)
            )
        return "Python " + text

    def _check_msgpack(self, result: Result) -> str:
        if result.returncode != 0:
            if "No module named" in result.stderr or "ImportError" in result.stderr:
                raise DeployError(MSGPACK_HELP)
            raise DeployError("checking msgpack failed: %s" % _first_line(result))
        return "msgpack " + result.stdout.strip()

    def _check_sudo(self, what: str) -> Callable[[Result], str]:
        def check(result: Result) -> str:
            if result.returncode != 0:
                if (
                    "password is required" in result.stderr
                    or "terminal is required" in result.stderr
                ):
                    raise DeployError(
                        "%s: sudo on %s asks for a password; run again with "
                        "--ask-sudo-password (ev3dev's default password is `maker`)"
                        % (what, self.opts.host)
                    )
                if "incorrect password" in result.stderr:
                    raise DeployError(
                        "%s: sudo on %s refused the password" % (what, self.opts.host)
                    )
                raise DeployError("%s failed: %s" % (what, _first_line(result)))
            return result.stdout.strip()

        return check

    def _check_active(self, result: Result) -> str:
        state = result.stdout.strip() or "unknown"
        if result.returncode != 0 or state != "active":
            raise DeployError("the agent is %s, not active" % state)
        return state

    def sudo_stdin(self) -> bytes | None:
        if self.opts.sudo and self.opts.sudo_password is not None:
            return (self.opts.sudo_password + "\n").encode("utf-8")
        return None

    def journal_command(self) -> str:
        return self._sudo(
            "%s -u %s -n 30 --no-pager" % (self.opts.journalctl, _q(self.opts.unit_name))
        )


def load_deployment(opts: DeployOptions) -> Deployment:
    """Read the local files of a deploy (building the bundle unless ``opts.bundle``)."""
    from agents.config import AGENT_SCHEMA
    from agents.main import BRICK_DEFAULTS
    from protocol.config import TABLE, load, read_file
    from protocol.udp_frames import load_key

    if not os.path.isfile(opts.key_file):
        raise ConfigError(
            "no key for %s at %s: make one with `cluster keys new %s -o %s` "
            "(the gateway needs the same folder)"
            % (opts.robot_id, opts.key_file, opts.robot_id, opts.keys_dir)
        )
    load_key(opts.key_file)  # a malformed key fails here, not on the brick
    with open(opts.key_file, "rb") as fh:
        key_bytes = fh.read()
    config_bytes = None
    if opts.config_file is not None:
        load(AGENT_SCHEMA, path=opts.config_file, defaults=BRICK_DEFAULTS)  # typos fail here
        # the brick gets the file's keys as JSON (its Python 3.5 reads no TOML); only the
        # keys the file sets, so the brick's own defaults still apply to the others
        tables = [n for n, f in AGENT_SCHEMA.fields.items() if f.kind == TABLE]
        mapping = read_file(opts.config_file, tables)
        config_bytes = (json.dumps(mapping, indent=2, sort_keys=True) + "\n").encode("utf-8")
    if opts.bundle is not None:
        try:
            with open(opts.bundle, "rb") as fh:
                bundle_bytes = fh.read()
        except OSError as exc:
            raise ConfigError("--bundle %r: %s" % (opts.bundle, exc.strerror)) from exc
    else:
        from clusterspace.bundle import build_bundle

        with tempfile.TemporaryDirectory() as stage:
            path = os.path.join(stage, "agent.pyz")
            build_bundle(path)
            with open(path, "rb") as fh:
                bundle_bytes = fh.read()
    return Deployment(opts, bundle_bytes, key_bytes, config_bytes)


def deploy(
    opts: DeployOptions,
    out: Callable[[str], None] = print,
    dry_run: bool = False,
    runner: Callable = subprocess.run,
    sleep: Callable[[float], None] = time.sleep,
) -> int:
    """Run (or with ``dry_run`` only print) every step of the deploy; return the exit code.

    Raises :class:`DeployError` at the first failing step (later steps are not run), and
    :class:`ConfigError` for bad local input before anything reaches the brick.
    """
    plan = load_deployment(opts)
    ssh = Ssh(opts, runner)
    steps = plan.steps()
    total = len(steps) + 1
    target = "%s@%s:%d" % (opts.user, opts.host, opts.port)
    try:
        if dry_run:
            out("dry run: nothing is sent to %s; these are the steps" % target)
            out("[1/%d] connect to %s (one SSH connection, reused by every step)" % (total, target))
            out("    $ " + shlex.join(ssh.argv("-M", "-N", "-f", "-o", "ControlPersist=300")))
            out("each later step runs its command on the brick through that connection:")
            out(
                "    $ "
                + shlex.join(ssh.argv("-o", "ControlMaster=no", "-o", "BatchMode=yes"))
                + " COMMAND"
            )
            for number, step in enumerate(steps, start=2):
                out("[%d/%d] %s" % (number, total, step.title))
                line = step.command
                if step.stdin is not None:
                    line += "  < %s (%d bytes)" % (step.stdin_label, len(step.stdin))
                elif step.sudo and opts.sudo_password is not None:
                    line += "  < sudo password"
                if step.repeat_s:
                    line += "  (every 0.5 s for %.1f s)" % step.repeat_s
                out("    $ " + line)
            out("the unit %s:" % opts.unit_name)
            for text in plan.unit_text.splitlines():
                out("    " + text)
            return 0
        out("[1/%d] connect to %s" % (total, target))
        ssh.open()
        for number, step in enumerate(steps, start=2):
            stdin = plan.sudo_stdin() if step.sudo else step.stdin
            deadline = time.monotonic() + step.repeat_s
            while True:
                result = ssh.run(step.command, stdin)
                if result.returncode == 255:
                    raise DeployError(
                        "%s: the SSH connection to %s failed: %s"
                        % (step.title, opts.host, _first_line(result))
                    )
                try:
                    detail = step.check(result)
                except DeployError:
                    if step.journal_on_failure:
                        journal = ssh.run(plan.journal_command(), plan.sudo_stdin())
                        out(
                            "the unit's journal on %s:\n%s"
                            % (opts.host, (journal.stdout + journal.stderr).rstrip())
                        )
                    raise
                if time.monotonic() >= deadline:
                    break
                sleep(0.5)
            out(
                "[%d/%d] %s: ok%s" % (number, total, step.title, " (%s)" % detail if detail else "")
            )
        out(
            "deployed %s to %s: logs with `ssh %s@%s journalctl -u %s -f`"
            % (opts.robot_id, opts.host, opts.user, opts.host, opts.unit_name)
        )
        return 0
    finally:
        ssh.close()


def ask_sudo_password(user: str, host: str) -> str:
    """Ask on the terminal for ``user``'s sudo password on ``host``."""
    return getpass.getpass("sudo password of %s on %s: " % (user, host))
