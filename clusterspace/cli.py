"""The ``cluster`` command line.  Argument parsing lives here and only here."""

import importlib
import json
import math
import os
import sys

# argparse, logging and every project module but the two below are imported inside the
# functions: an early Ctrl-C must land inside main()'s try (module import stays ~10 ms)
from protocol.defaults import CLUSTER as DEFAULT_CLUSTER
from protocol.defaults import ROUTER as DEFAULT_ROUTER
from protocol.defaults import SECURE_ROUTER as DEFAULT_SECURE_ROUTER
from protocol.errors import ClusterspaceError, ConfigError


def _positive_seconds(text):
    """argparse type: a finite duration > 0 in seconds (float), else a one-line error."""
    import argparse

    try:
        value = float(text)
    except ValueError:
        value = None
    if value is None or not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(
            "%r is not a duration: a finite number of seconds > 0" % (text,)
        )
    return value


def _formatter(prog):
    import argparse

    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=34, width=100)


def _config_args(parser, schema):
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="TOML or JSON file of flat config keys (layer 2 of 4: defaults, file, flags, --set)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one config key; repeatable; keys are listed below",
    )
    parser.epilog = "config keys (--set KEY=VALUE):\n" + "\n".join(schema.help_lines())


def _common_net(parser, what="connect to", identity=None):
    """``--router`` and ``--cluster``; with ``identity`` (a tool's name) also ``--certs`` and
    ``--identity`` (whose certificate the tool presents)."""
    parser.add_argument(
        "--router",
        metavar="ENDPOINT",
        default=None,
        help="zenoh router endpoint to %s (default: %s; with --certs %s)"
        % (what, DEFAULT_ROUTER, DEFAULT_SECURE_ROUTER),
    )
    parser.add_argument(
        "--cluster",
        metavar="NAME",
        default=None,
        help="cluster name, the key prefix cs/NAME/... (default: %s)" % DEFAULT_CLUSTER,
    )
    if identity is not None:
        _certs_arg(parser)
        parser.add_argument(
            "--identity",
            metavar="NAME",
            default=identity,
            help="with --certs: whose certificate to present, DIR/NAME.pem "
            "(default: %s)" % identity,
        )


def _certs_arg(parser, what="connect to a tls/ router with mutual TLS"):
    parser.add_argument(
        "--certs",
        metavar="DIR",
        default=None,
        help="folder of `cluster certs init`: %s (default: none, plain tcp "
        "without authentication; docs/security.md)" % what,
    )


#: commands whose parser and run() live in their own module:
#: ``add_parser(sub, formatter, common_net)`` and ``run(args, stop) -> exit code``
TOOL_MODULES = {
    "fault": "clusterspace.faultcli",
    "formation": "clusterspace.formationcli",
    "watch": "clusterspace.watch",
    "record": "clusterspace.record",
    "plot": "clusterspace.plotrec",
}


#: the default ``--log-level`` of each command, by ``"COMMAND"`` or ``"COMMAND SUBCOMMAND"``
#: (the longer wins): the services that run until stopped log their life at INFO (robots
#: joining, mode changes, faults, their counters at exit); a one-shot command prints its
#: results on stdout, its progress on stderr, and logs only what went wrong (WARNING).
#: Every command has an entry (tests/test_cli.py checks).
DEFAULT_LOG_LEVELS = {
    "router": "INFO",
    "coordinator": "INFO",
    "agent": "INFO",
    "gateway": "INFO",
    "up": "INFO",
    "record": "INFO",
    "watch": "INFO",
    "sim": "WARNING",  # run, list, grid
    "sim ev3fs": "INFO",  # simulated bricks, in real time until stopped
    "report": "WARNING",
    "plot": "WARNING",
    "bench": "WARNING",
    "bundle": "WARNING",
    "deploy": "WARNING",  # its steps are printed
    "keys": "WARNING",
    "certs": "WARNING",
    "fault": "WARNING",
    "formation": "WARNING",
}


def _services():
    """The commands (words) that log at INFO by default (:data:`DEFAULT_LOG_LEVELS`)."""
    return [name for name, level in DEFAULT_LOG_LEVELS.items() if level == "INFO"]


def log_level_of(args):
    """The logging level name (``"INFO"``...) of the parsed ``args``: ``--log-level`` when
    given, else the command's entry in :data:`DEFAULT_LOG_LEVELS` (``COMMAND SUBCOMMAND``
    before ``COMMAND``; the subcommand is the ``<command>_command`` attribute)."""
    if args.log_level is not None:
        return args.log_level
    sub = getattr(args, "%s_command" % args.command, None)
    if sub is not None and "%s %s" % (args.command, sub) in DEFAULT_LOG_LEVELS:
        return DEFAULT_LOG_LEVELS["%s %s" % (args.command, sub)]
    return DEFAULT_LOG_LEVELS[args.command]


def build_parser():
    import argparse

    from agents.config import AGENT_SCHEMA
    from coordinator.config import COORDINATOR_SCHEMA

    parser = argparse.ArgumentParser(
        prog="cluster",
        formatter_class=_formatter,
        description="clusterspace: drive differential-drive robots as one formation "
        "(cluster-space control over Eclipse Zenoh).",
    )
    parser.add_argument(
        "--log-level",
        default=None,
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="logging level of this process (default: INFO for the services that run until "
        "stopped: %s; WARNING for the one-shot commands, whose results go to stdout and "
        "progress to stderr)" % ", ".join(sorted(_services())),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser(
        "router",
        formatter_class=_formatter,
        help="run a zenoh router (the hub every robot and tool connects to)",
        description="Run a zenoh router in this process until Ctrl-C/SIGTERM.",
    )
    p.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="endpoint to listen on; repeatable (default: %s; with --certs %s)"
        % (DEFAULT_ROUTER, DEFAULT_SECURE_ROUTER),
    )
    _certs_arg(
        p,
        "listen on tls/ only, require client certificates of its CA and enforce "
        "the access-control list of the identities it issued",
    )
    p.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="endpoint of another router to connect to (router to router: clients of "
        "both see each other), retried forever, also after it went away; repeatable "
        "(default: none; not with --certs)",
    )
    p.add_argument(
        "--cluster",
        metavar="NAME",
        default=DEFAULT_CLUSTER,
        help="with --certs: the cluster whose keys the access-control list "
        "covers (default: %s)" % DEFAULT_CLUSTER,
    )

    p = sub.add_parser(
        "coordinator",
        formatter_class=_formatter,
        help="run the cluster controller",
        description="Run the coordinator: every control period take the newest "
        "state of each robot, run the cluster controller, publish "
        "one command per robot and the cluster status.",
    )
    _common_net(p)
    p.add_argument(
        "--robots",
        metavar="ID,ID",
        default=None,
        help="robot ids in cluster order (default: r1,r2)",
    )
    _certs_arg(p, "mutual TLS as `coordinator` (config key certs)")
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="build the config, the reference and the controller with its gains, print the "
        "config and exit (no router needed)",
    )
    _config_args(p, COORDINATOR_SCHEMA)
    p.epilog += (
        "\n  controller.KEY=VALUE: one gain of the chosen controller, a TOML value "
        "(e.g. --set controller.kp=[1,1,1,1]; keys: docs/scenarios.md, [controller])"
    )

    p = sub.add_parser(
        "agent",
        formatter_class=_formatter,
        help="run one robot's agent",
        description="Run one robot: read encoders -> odometry -> command "
        "watchdog -> wheel PID -> motors, publishing its state.",
    )
    p.add_argument(
        "--robot-id",
        metavar="ID",
        default=None,
        help="this robot's id, [A-Za-z0-9_-]{1,32} (default: r1)",
    )
    p.add_argument(
        "--backend",
        choices=("ideal", "sim", "ev3dev"),
        default=None,
        help="hardware backend (default: sim, a simulated EV3 robot)",
    )
    p.add_argument(
        "--link",
        metavar="LINK",
        default=None,
        help="zenoh, or udp://HOST:PORT for a gateway (default: zenoh)",
    )
    p.add_argument(
        "--key-file",
        metavar="FILE",
        default=None,
        help="udp link: this robot's key file (default: none)",
    )
    _common_net(p)
    _certs_arg(p, "zenoh link: mutual TLS as the robot id (config key certs)")
    _config_args(p, AGENT_SCHEMA)

    p = sub.add_parser(
        "up",
        formatter_class=_formatter,
        help="run router, coordinator and simulated agents together",
        description="Start a zenoh router, the coordinator and N simulated "
        "agents as separate processes, print one status line per "
        "second, and stop everything on Ctrl-C or after --duration.",
    )
    p.add_argument(
        "--router",
        metavar="ENDPOINT",
        default=None,
        help="endpoint the embedded router listens on (default: %s; with --secure "
        "%s)" % (DEFAULT_ROUTER, DEFAULT_SECURE_ROUTER),
    )
    p.add_argument(
        "--secure",
        action="store_true",
        help="every process over mutual TLS with the router enforcing the "
        "access-control list (docs/security.md); default: plain tcp",
    )
    p.add_argument(
        "--certs",
        metavar="DIR",
        default=None,
        help="with --secure: the certificate folder; made (cluster certs init) "
        "when it has no ca.pem yet (default: certs); implies --secure",
    )
    p.add_argument(
        "--cluster",
        metavar="NAME",
        default=DEFAULT_CLUSTER,
        help="cluster name (default: %s)" % DEFAULT_CLUSTER,
    )
    p.add_argument(
        "--robots",
        type=int,
        default=None,
        metavar="N",
        help="number of simulated robots (default: 2, the thesis's two-robot "
        "line; 3 or more: an n-robot cluster keeping its start shape)",
    )
    p.add_argument(
        "--scenario",
        metavar="NAME|FILE",
        default=None,
        help="run a scenario live (a shipped name from `cluster sim list`, or a file): "
        "robots, controller, reference, [cluster] and [agent] keys, and its [[faults]] "
        "sent while it runs (default: none, the embedded two-robot line)",
    )
    p.add_argument(
        "--world",
        metavar="FILE",
        default=None,
        help="world file of obstacles and the arena the safety filter keeps the robots "
        "clear of ([[obstacles]], [arena]: docs/safety.md); a scenario's own world "
        "comes with --scenario (default: none)",
    )
    p.add_argument(
        "--controller",
        metavar="KIND",
        default=None,
        help="cluster controller (pd, bafc, kinematic, smc, asmc, fasmc, mpc; "
        "default: the scenario's, else pd)",
    )
    p.add_argument(
        "--duration",
        type=_positive_seconds,
        default=None,
        metavar="S",
        help="stop after this many seconds (default: run until Ctrl-C)",
    )
    p.add_argument(
        "--plot",
        metavar="DIR",
        default=None,
        help="write figures (PNG) of the run into DIR at the end (default: none)",
    )
    p.add_argument(
        "--log-dir",
        metavar="DIR",
        default=None,
        help="write each child process's log to DIR/NAME.log (default: a temporary "
        "folder, removed after a run that went as asked, named at the end of one that did not)",
    )
    p.add_argument(
        "--summary-json",
        metavar="FILE",
        default=None,
        help="also write the end-of-run summary as JSON to FILE (default: none)",
    )
    p.add_argument(
        "--coordinator-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override passed to the coordinator; repeatable",
    )
    p.add_argument(
        "--agent-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override passed to every agent; repeatable",
    )

    p = sub.add_parser(
        "sim",
        formatter_class=_formatter,
        help="lockstep simulation of a scenario file (much faster than real time)",
        description="Simulation tools.",
    )
    sim_sub = p.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    sim_sub.required = True
    p = sim_sub.add_parser(
        "run",
        formatter_class=_formatter,
        help="run a scenario on a virtual clock and print its metrics",
        description="Run a scenario (docs/scenarios.md) in one process on a virtual clock: "
        "the real coordinator and agent loops, the simulated EV3 robots (1 kHz "
        "physics) and the in-process link with its fault layer.  Prints the metrics "
        "(errors against ground truth, control effort, network counters).",
    )
    p.add_argument(
        "scenario",
        metavar="SCENARIO",
        help="a scenario file, or the name of a shipped one (`cluster sim list`, e.g. "
        "thesis/line-bafc-hold); an existing file wins",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the metrics as one JSON object (default: a readable table)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="N",
        help="seed of every random choice (default: the scenario's seed)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key, dotted path, TOML value; repeatable "
        "(e.g. duration_s=60, controller.kp=[1,1,1,1], "
        "robots.r2.speed_noise_radps=0.2)",
    )
    p.add_argument(
        "--plot", metavar="DIR", default=None, help="write figures (PNG) into DIR (default: none)"
    )
    p.add_argument(
        "--record",
        metavar="FILE",
        default=None,
        help="record every frame of the run into FILE (MCAP, JSON messages; opens "
        "in Foxglove) (default: none)",
    )
    sim_sub.add_parser(
        "list",
        formatter_class=_formatter,
        help="list the shipped scenarios (names for `cluster sim run NAME`)",
        description="Print the name and description of every scenario shipped with the "
        "package (sim/scenarios/); `cluster sim run NAME` runs one.",
    )
    p = sim_sub.add_parser(
        "ev3fs",
        formatter_class=_formatter,
        help="simulated EV3 robots behind fake ev3dev sysfs trees (for the brick agent)",
        description="Create DIR/<id>/tacho-motor/... per robot and keep its position and "
        "speed files updated, in real time, from the duty cycles an agent writes.",
    )
    p.add_argument("dir", metavar="DIR", help="folder for the sysfs trees")
    p.add_argument(
        "--robots",
        metavar="ID,ID",
        default="r1,r2",
        help="robot ids (default: r1,r2); start poses as in cluster up",
    )
    importlib.import_module("clusterspace.simgrid").add_parser(sim_sub, _formatter)

    p = sub.add_parser(
        "gateway",
        formatter_class=_formatter,
        help="bridge brick agents on UDP into the cluster's zenoh keys",
        description="Serve the robots whose keys are in --keys on one UDP "
        "port: authenticated frames in, their zenoh presence, "
        "state and info out; their commands back.",
    )
    p.add_argument(
        "--listen",
        metavar="udp://HOST:PORT",
        default="udp://0.0.0.0:7448",
        help="UDP address to serve on (default: udp://0.0.0.0:7448)",
    )
    p.add_argument(
        "--keys", metavar="DIR", default="keys", help="folder of <robot>.key files (default: keys)"
    )
    _common_net(p)
    _certs_arg(p, "mutual TLS as `gateway`, which may act for every robot of the cluster")

    p = sub.add_parser(
        "bundle",
        formatter_class=_formatter,
        help="build the EV3 agent as one zipapp (python3 agent.pyz ...)",
        description="Build a zipapp of exactly the brick-side modules "
        "(Python 3.5, standard library + msgpack).",
    )
    p.add_argument(
        "-o",
        "--out",
        metavar="FILE",
        default="agent.pyz",
        help="the archive to write (default: agent.pyz)",
    )

    p = sub.add_parser(
        "deploy",
        formatter_class=_formatter,
        help="install the agent on a robot over SSH as a systemd service",
        description="Deploy the agent onto a robot.",
    )
    deploy_sub = p.add_subparsers(dest="deploy_command", metavar="TARGET")
    deploy_sub.required = True
    p = deploy_sub.add_parser(
        "ev3",
        formatter_class=_formatter,
        help="an EV3 brick running ev3dev",
        description="Copy the bundle, the robot's key and its config to an EV3 brick over "
        "SSH (one reused OpenSSH connection), check its Python and msgpack, "
        "install and start a systemd unit that restarts the agent on failure "
        "and stops every motor when it ends.  See docs/ev3.md.",
    )
    p.add_argument("host", metavar="HOST", help="the brick's host name or address")
    p.add_argument("--robot-id", metavar="ID", required=True, help="the robot's id")
    p.add_argument(
        "--gateway",
        metavar="HOST:PORT",
        required=True,
        help="the gateway as the brick reaches it (cluster gateway --listen)",
    )
    p.add_argument("--user", default="robot", help="SSH user on the brick (default: robot)")
    p.add_argument("--port", type=int, default=22, help="SSH port (default: 22)")
    p.add_argument(
        "--identity",
        metavar="FILE",
        default=None,
        help="SSH private key (default: ssh's own choice)",
    )
    p.add_argument(
        "--ssh-option",
        metavar="NAME=VALUE",
        action="append",
        default=[],
        help="extra `ssh -o` option; repeatable (default: none)",
    )
    p.add_argument(
        "--keys",
        metavar="DIR",
        default="keys",
        help="folder of <robot>.key files from `cluster keys new` (default: keys)",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        help="agent config file (TOML/JSON) to install with the agent",
    )
    p.add_argument(
        "--bundle",
        metavar="FILE",
        default=None,
        help="a bundle from `cluster bundle` (default: build one now)",
    )
    p.add_argument(
        "--remote-dir",
        metavar="DIR",
        default=None,
        help="folder on the brick for bundle, key and config (default: /home/USER/clusterspace)",
    )
    p.add_argument(
        "--unit-dir",
        metavar="DIR",
        default="/etc/systemd/system",
        help="where the unit goes (default: /etc/systemd/system)",
    )
    p.add_argument(
        "--python",
        metavar="PATH",
        default="/usr/bin/python3",
        help="the brick's Python (default: /usr/bin/python3)",
    )
    p.add_argument(
        "--sysfs-root",
        metavar="DIR",
        default=None,
        help="the folder that holds tacho-motor/ on the brick (default: /sys/class)",
    )
    p.add_argument(
        "--sudo",
        metavar="CMD",
        default="sudo -n",
        help="prefix of the commands that need root; '' for none (default: sudo -n)",
    )
    p.add_argument(
        "--ask-sudo-password",
        action="store_true",
        help="ask for the sudo password once and give it to each sudo step",
    )
    p.add_argument(
        "--systemctl",
        metavar="CMD",
        default="systemctl",
        help="systemctl on the brick (default: systemctl)",
    )
    p.add_argument(
        "--agent-log-level",
        default="INFO",
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="the agent's logging level in the unit (default: INFO)",
    )
    p.add_argument(
        "--settle",
        metavar="S",
        type=float,
        default=8.0,
        help="seconds the started agent must stay active (default: 8)",
    )
    p.add_argument(
        "--no-start",
        action="store_true",
        help="install and enable the unit, but do not (re)start it",
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="print every step and the unit without touching the brick",
    )

    p = sub.add_parser(
        "keys",
        formatter_class=_formatter,
        help="make the per-robot keys of the brick's UDP link",
        description="Key management for the UDP link between brick agents "
        "and the gateway (HMAC-SHA256 per robot).",
    )
    keys_sub = p.add_subparsers(dest="keys_command", metavar="KEYS_COMMAND")
    keys_sub.required = True
    p = keys_sub.add_parser(
        "new",
        formatter_class=_formatter,
        help="write a new random key per robot",
        description="Write DIR/<id>.key (mode 0600) for every robot id; "
        "copy each to its robot and keep DIR for the gateway.",
    )
    p.add_argument("robot_ids", nargs="+", metavar="ID", help="robot ids")
    p.add_argument(
        "-o",
        "--out",
        metavar="DIR",
        default="keys",
        help="folder for the key files (default: keys)",
    )
    p.add_argument(
        "--force", action="store_true", help="replace existing key files (default: refuse)"
    )

    p = sub.add_parser(
        "certs",
        formatter_class=_formatter,
        help="make the TLS certificates of a secure cluster (zenoh side)",
        description="Certificates for `--certs DIR`: a CA and one certificate "
        "per identity (router, coordinator, gateway, each robot, "
        "each tool).  See docs/security.md.",
    )
    certs_sub = p.add_subparsers(dest="certs_command", metavar="CERTS_COMMAND")
    certs_sub.required = True
    p = certs_sub.add_parser(
        "init",
        formatter_class=_formatter,
        help="create a CA and every certificate",
        description="Write DIR/ca.pem+ca.key, router.pem+.key (SANs: --router-host), "
        "coordinator, gateway, one pair per robot (CN = robot id) and per tool "
        "(CN = tool name), and DIR/identities.json, which the router's "
        "access-control list is built from.  Keys are ECDSA P-256, mode 0600; "
        "certificates 0644; DIR 0700.",
    )
    p.add_argument("dir", metavar="DIR", help="folder for the files")
    p.add_argument("--robots", metavar="ID,ID", required=True, help="robot ids")
    p.add_argument(
        "--tools",
        metavar="NAME,NAME",
        default="watch,fault,record,operator",
        help="tool identities; only `fault` may publish faults, only `fault` and "
        "`operator` may send formation requests, the others only read "
        "(default: watch,fault,record,operator)",
    )
    p.add_argument(
        "--router-host",
        metavar="HOST,HOST",
        default="127.0.0.1,localhost",
        help="host names / IP addresses clients use to reach the router, its "
        "certificate's SANs (default: 127.0.0.1,localhost)",
    )
    p.add_argument(
        "--days",
        metavar="N",
        type=int,
        default=365,
        help="validity of every certificate, days (default: 365)",
    )
    p.add_argument("--force", action="store_true", help="replace existing files (default: refuse)")
    p = certs_sub.add_parser(
        "acl",
        formatter_class=_formatter,
        help="print the access-control list the router builds from DIR",
        description="Print one line per grant: identity, flow (ingress: the client sends; "
        "egress: the router delivers to it), messages, key expressions.  "
        "Everything else is denied.",
    )
    p.add_argument("dir", metavar="DIR", help="folder of `cluster certs init`")
    p.add_argument(
        "--cluster",
        metavar="NAME",
        default=DEFAULT_CLUSTER,
        help="cluster name (default: %s)" % DEFAULT_CLUSTER,
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the router's access_control section as JSON instead",
    )

    for module in TOOL_MODULES.values():
        importlib.import_module(module).add_parser(sub, _formatter, _common_net)

    p = sub.add_parser(
        "report",
        formatter_class=_formatter,
        help="reproduce the thesis's experiments and write the document",
        description="Run the thesis's experiments (the shipped thesis/* scenarios) in the "
        "lockstep simulator and write the document with its figures, by default into the "
        "current folder (thesis-reproduction.md, figures/); `make report` in a source "
        "checkout writes docs/thesis-reproduction.md and docs/figures/thesis.",
    )
    p.add_argument("which", choices=("thesis",), help="the report to write")
    p.add_argument(
        "--scenarios",
        metavar="DIR",
        default=None,
        help="folder of the experiment scenario files (default: the shipped thesis/* "
        "scenarios, `cluster sim list`)",
    )
    p.add_argument(
        "-o",
        "--out",
        metavar="FILE",
        default="thesis-reproduction.md",
        help="the document to write; its folder is created (default: thesis-reproduction.md)",
    )
    p.add_argument(
        "--figures",
        metavar="DIR",
        default=None,
        help="folder for the figures, linked from the document relative to it (default: "
        "figures/ next to the document)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario override applied to every run after its own, e.g. duration_s=2 "
        "for a quick check; the document then says it is shortened; repeatable "
        "(default: none, the full experiments)",
    )

    p = sub.add_parser(
        "bench",
        formatter_class=_formatter,
        help="measure every speed figure of BENCHMARKS.md in one run",
        description="Time the controllers, the control-loop latency, the "
        "lockstep simulator (and IR-SIM, when the bench extra is "
        "installed), the coordinator's tick up to 1000 robots and "
        "the agent (tick and memory of a real process); print a "
        "table, or one JSON object.  Progress goes to stderr.",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object instead of the table (default: the table)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="short runs, fewer repeats and a coarser search, under a minute "
        "(default: the full run, about 90 s)",
    )
    return parser


def _cmd_gateway(args, stop):
    from clusterspace.gateway import run_gateway
    from protocol.udp_link import parse_udp_endpoint

    try:
        listen = parse_udp_endpoint(args.listen)
    except ValueError as exc:
        raise ConfigError("--listen: %s" % exc) from exc
    from clusterspace.up import check_port_free

    if listen[1]:  # port 0: the system picks a free one
        check_port_free(
            listen[0], listen[1], "udp", "choose a free one with --listen udp://%s:PORT" % listen[0]
        )
    from clusterspace.certs import secure_router

    run_gateway(
        args.keys,
        listen,
        args.cluster or DEFAULT_CLUSTER,
        secure_router(args.router, args.certs, DEFAULT_ROUTER),
        stop,
        certs=args.certs,
    )
    return 0


def _cmd_certs(args, stop):
    from clusterspace import certs

    if args.certs_command == "init":
        paths = certs.init_certs(
            args.dir, args.robots, args.tools, args.router_host, days=args.days, force=args.force
        )
        for path in paths:
            print("wrote %s" % path)
        print(
            "keep %s offline; copy ca.pem and an identity's .pem/.key to each machine "
            "(docs/security.md)" % certs.key_path(args.dir, certs.CA)
        )
        return 0
    manifest = certs.load_manifest(args.dir)
    if args.json:
        print(
            json.dumps(
                certs.acl_config(args.cluster, manifest["robots"], manifest["tools"]), indent=2
            )
        )
    else:
        print("\n".join(certs.acl_table(args.cluster, manifest["robots"], manifest["tools"])))
    return 0


def _cmd_bundle(args, stop):
    from clusterspace.bundle import build_bundle

    modules = build_bundle(args.out)
    print("bundle: %s (%d modules)" % (args.out, len(modules)))
    return 0


def _cmd_deploy(args, stop):
    from clusterspace.deploy import DeployOptions, ask_sudo_password, deploy, parse_gateway

    opts = DeployOptions(
        host=args.host,
        robot_id=args.robot_id,
        gateway=parse_gateway(args.gateway),
        user=args.user,
        port=args.port,
        identity=args.identity,
        ssh_options=tuple(args.ssh_option),
        keys_dir=args.keys,
        config_file=args.config,
        bundle=args.bundle,
        remote_dir=args.remote_dir,
        unit_dir=args.unit_dir,
        python=args.python,
        sudo=args.sudo,
        systemctl=args.systemctl,
        sysfs_root=args.sysfs_root,
        log_level=args.agent_log_level,
        start=not args.no_start,
        settle_s=args.settle,
    )
    if args.ask_sudo_password:
        from dataclasses import replace

        # a dry run shows where the password would go without asking for it
        opts = replace(
            opts, sudo_password="" if args.dry_run else ask_sudo_password(opts.user, opts.host)
        )
    return deploy(opts, dry_run=args.dry_run)


def _cmd_keys(args, stop):
    from clusterspace.linkkeys import new_keys

    for path in new_keys(args.robot_ids, args.out, force=args.force):
        print("key: %s" % path)
    return 0


def _cmd_report(args, stop):
    from sim.reports.thesis import write_report

    figures = args.figures
    if figures is None:
        figures = os.path.join(os.path.dirname(args.out), "figures")
    summary = write_report(
        args.scenarios,
        args.out,
        figures,
        progress=lambda text: print("running " + text, file=sys.stderr),
        overrides=tuple(args.overrides),
    )
    for entry in summary:
        print("%-20s %s" % (entry["key"], entry["verdict"]))
    print("report: %s (figures: %s)" % (args.out, figures))
    return 0


#: zenoh protocols whose address is HOST:PORT (checked by :func:`_check_router_endpoints`)
_HOST_PORT_PROTOCOLS = ("tcp", "tls", "udp", "quic", "ws")


def _check_router_endpoints(endpoints, option):
    """Raise ConfigError (one line naming ``option``, e.g. ``--connect``) unless every
    endpoint of ``endpoints`` is ``PROTO/ADDRESS`` that zenoh accepts, and for the
    protocols of :data:`_HOST_PORT_PROTOCOLS` ``PROTO/HOST:PORT`` with a port 0..65535
    (``--connect``: 1..65535).  Returns None."""
    from protocol.errors import LinkError
    from protocol.zenoh_link import make_config

    form = "PROTO/HOST:PORT, e.g. %s" % DEFAULT_ROUTER
    for endpoint in endpoints:
        proto, _, address = endpoint.partition("/")
        address = address.split("?", 1)[0].split("#", 1)[0]
        if not proto or not address:
            raise ConfigError("%s %s: not a zenoh endpoint (%s)" % (option, endpoint, form))
        if proto in _HOST_PORT_PROTOCOLS:
            host, _, port = address.rpartition(":")
            lowest = 1 if option == "--connect" else 0
            if not host.strip("[]") or not port.isdigit() or not lowest <= int(port) <= 65535:
                raise ConfigError(
                    "%s %s: not %s/HOST:PORT with a port %d..65535"
                    % (option, endpoint, proto, lowest)
                )
        try:
            make_config("router", connect=[endpoint])
        except LinkError:
            raise ConfigError(
                "%s %s: zenoh does not accept this endpoint (%s)" % (option, endpoint, form)
            ) from None


def _cmd_router(args, stop):
    from clusterspace.services import run_router

    listen = args.listen or [DEFAULT_SECURE_ROUTER if args.certs else DEFAULT_ROUTER]
    connect = args.connect or []
    _check_router_endpoints(listen, "--listen")
    _check_router_endpoints(connect, "--connect")
    from clusterspace.up import check_port_free, endpoint_host_port

    for endpoint in listen:
        try:
            host, port = endpoint_host_port(endpoint)
        except ValueError:
            continue  # another kind of endpoint: zenoh reports its own errors
        check_port_free(
            host, port, hint="choose a free one with --listen %s:PORT" % endpoint.rsplit(":", 1)[0]
        )
    run_router(listen, stop, certs=args.certs, cluster=args.cluster, connect=connect)
    return 0


def _secure_defaults(args):
    """Schema defaults for a process given ``--certs``: the router endpoint becomes tls/."""
    return {"router": DEFAULT_SECURE_ROUTER} if args.certs else None


def _cmd_coordinator(args, stop):
    from clusterspace.services import check_coordinator_config, run_coordinator
    from coordinator.config import load_coordinator_config

    flags = {
        "router": args.router,
        "cluster": args.cluster,
        "certs": args.certs,
        "robots": args.robots.split(",") if args.robots else None,
    }
    config = load_coordinator_config(
        flags=flags,
        path=args.config,
        overrides=args.overrides,
        defaults=_secure_defaults(args),
    )
    if args.dry_run:
        check_coordinator_config(config)
        for key, value in config._asdict().items():
            print("%s = %r" % (key, value))
        return 0
    run_coordinator(config, stop)
    return 0


def _cmd_agent(args, stop):
    from agents.config import AGENT_SCHEMA
    from clusterspace.services import run_agent
    from protocol.config import load

    flags = {
        "robot_id": args.robot_id,
        "backend": args.backend,
        "router": args.router,
        "cluster": args.cluster,
        "link": args.link,
        "key_file": args.key_file,
        "certs": args.certs,
    }
    config = load(
        AGENT_SCHEMA,
        flags=flags,
        path=args.config,
        overrides=args.overrides,
        defaults=_secure_defaults(args),
    )
    run_agent(config, stop)
    return 0


def robot_ids(text, option):
    """The comma-separated robot ids of ``text`` (``--robots r1,r2``), each valid
    (:func:`protocol.keys.validate_id`) and none twice; ConfigError naming ``option``."""
    from protocol import keys

    ids = [word.strip() for word in text.split(",")]
    for rid in ids:
        try:
            keys.validate_id(rid)
        except ValueError as exc:
            raise ConfigError("%s: %s" % (option, exc)) from exc
    twice = sorted(set(rid for rid in ids if ids.count(rid) > 1))
    if twice:
        raise ConfigError("%s: robot id %s given twice" % (option, ", ".join(twice)))
    return ids


def output_folder(path, option):
    """Make folder ``path`` (and its parents) for an output option (``--plot DIR``);
    return it.  ConfigError naming the option when it cannot be (a file in the way, no
    permission), before the command runs rather than after."""
    blocker = _file_in_the_way(path)
    if blocker is not None:
        raise ConfigError("%s %s: a file is in the way: %s" % (option, path, blocker))
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        raise ConfigError("%s %s: cannot make the folder: %s" % (option, path, _why(exc))) from exc
    return path


def _file_in_the_way(path):
    """The first of ``path`` and its parents that exists and is not a folder, or None."""
    here = os.path.abspath(path)
    while True:
        if os.path.exists(here):
            return None if os.path.isdir(here) else os.path.relpath(here)
        parent = os.path.dirname(here)
        if parent == here:
            return None
        here = parent


def output_file(path, option):
    """Make the folder of output file ``path`` (``--record FILE``, ``--summary-json FILE``)
    and check the file can be written there; return ``path``.  ConfigError naming the
    option when not, before the command runs."""
    folder = os.path.dirname(path)
    if folder:
        output_folder(folder, option)
    if os.path.isdir(path):
        raise ConfigError("%s %s: is a folder, not a file" % (option, path))
    if not os.access(folder or ".", os.W_OK):
        raise ConfigError("%s %s: cannot write in %s" % (option, path, folder or "."))
    return path


def _why(exc):
    """The reason of an OSError in words: ``Not a directory: 'a/b'`` (no errno number)."""
    text = exc.strerror or str(exc)
    if exc.filename is not None:
        text += ": %r" % (exc.filename,)
    return text


def _cmd_up(args, stop):
    import shutil
    import signal
    import tempfile

    # a closed terminal or a dropped ssh session stops the cluster like Ctrl-C
    signal.signal(signal.SIGHUP, stop.set)
    if args.log_dir:
        output_folder(args.log_dir, "--log-dir")
    if args.plot:
        output_folder(args.plot, "--plot")
    if args.summary_json:
        output_file(args.summary_json, "--summary-json")
    own_dir = None if args.log_dir else tempfile.mkdtemp(prefix="cluster-up-")
    plant_dir = args.log_dir or own_dir
    try:
        code = _up(args, stop, plant_dir)
    except BaseException:
        if own_dir:
            shutil.rmtree(own_dir, ignore_errors=True)
        raise
    if own_dir and code in (0, 130):  # ran as asked, or interrupted before it ran
        shutil.rmtree(own_dir, ignore_errors=True)
    elif own_dir:
        print("cluster up: the logs of every process are in %s" % own_dir, file=sys.stderr)
    return code


def _up(args, stop, plant_dir):
    """The body of :func:`_cmd_up`, with ``plant_dir`` the folder of the children's logs
    and plant files; returns the exit code (:meth:`clusterspace.up.UpRun.exit_code`)."""
    from agents.config import AGENT_SCHEMA
    from clusterspace.report import summarize, write_figures
    from clusterspace.up import log_tail, run_up
    from clusterspace.uplan import plan_from_robots, plan_from_scenario
    from coordinator.config import load_coordinator_config
    from protocol.config import load

    if args.scenario:
        if args.robots is not None:
            raise ConfigError("--robots and --scenario: the scenario names its robots")
        plan = plan_from_scenario(args.scenario, controller=args.controller, plant_dir=plant_dir)
    else:
        plan = plan_from_robots(2 if args.robots is None else args.robots, args.controller)
    coordinator_set = plan.coordinator_set + list(args.coordinator_set)
    if args.world:
        if any(kv.startswith("world_file=") for kv in plan.coordinator_set):
            raise ConfigError("--world: the scenario has its own [[obstacles]] / [arena]")
        if not os.path.isfile(args.world):
            raise ConfigError("--world %s: no such file" % args.world)
        coordinator_set.append("world_file=" + os.path.abspath(args.world))
    agent_set = plan.agent_set + list(args.agent_set)
    # validate everything here, before any process starts
    ids = [rid for rid, _ in plan.robots]
    from clusterspace.services import build_world, check_coordinator_config
    from clusterspace.up import auto_join
    from coordinator.safety import SAFETY
    from coordinator.world import check_starts

    if auto_join(coordinator_set):  # robots = auto: an n formation of max_robots places
        coordinator_set.append("kind=n")
    coordinator_config = load_coordinator_config(
        overrides=coordinator_set
        + ["robots=" + ("auto" if auto_join(coordinator_set) else ",".join(ids))]
    )
    check_coordinator_config(coordinator_config)
    radii = []
    for rid in ids:
        agent_config = load(AGENT_SCHEMA, overrides=agent_set + plan.robot_set.get(rid, []))
        radii.append(agent_config.body_radius_m)
    check_starts(build_world(coordinator_config), ids, [pose for _, pose in plan.robots], radii)
    if not SAFETY.parse(coordinator_config.safety, "safety").enabled:
        print("note: the safety filter is OFF (safety.enabled = false)")
    for note in plan.notes:
        print("note: " + note)
    duration = args.duration if args.duration is not None else plan.duration_s
    certs_dir = None
    router = args.router or DEFAULT_ROUTER
    if args.secure or args.certs:
        from clusterspace.certs import prepare_up_certs, tls_endpoint

        router = args.router or tls_endpoint(DEFAULT_ROUTER)
        certs_dir = prepare_up_certs(
            args.certs or "certs", ids, router, print_fn=print, faults=bool(plan.faults)
        )
    result = run_up(
        router,
        args.cluster,
        plan.robots,
        duration,
        stop,
        log_dir=plant_dir,
        coordinator_set=coordinator_set,
        agent_set=agent_set,
        robot_set=plan.robot_set,
        faults=plan.faults,
        certs=certs_dir,
    )
    for name, _code, path, reason in result.failed:
        print("cluster up: %s %s" % (name, reason), file=sys.stderr)
        tail = log_tail(path) if path else []
        if tail:
            print("  last lines of %s:" % path, file=sys.stderr)
            for line in tail:
                print("  | " + line, file=sys.stderr)
    if result.failed and not result.ran:
        print("cluster up: the cluster never ran", file=sys.stderr)
        return result.exit_code()
    history = result.history
    summary = summarize(history)
    print()
    print(summary["text"])
    if args.summary_json:
        with open(args.summary_json, "w") as fh:
            json.dump(summary["json"], fh, indent=2, sort_keys=True)
    if args.plot:
        world = build_world(coordinator_config)
        for path in write_figures(history, args.plot, world=world, radii_m=dict(zip(ids, radii))):
            print("figure: %s" % path)
    return result.exit_code()


def _cmd_bench(args, stop):
    from clusterspace.bench.suite import format_table, run_suite

    out = sys.stdout
    if args.json:
        # stdout is the JSON document alone: zenoh's own (Rust) log lines, which it writes
        # to file descriptor 1, go to stderr while the suite runs (one broke the JSON)
        sys.stdout.flush()
        out = os.fdopen(os.dup(1), "w")
        os.dup2(2, 1)
    try:
        result = run_suite(
            args.quick, lambda text: print("bench: " + text, file=sys.stderr, flush=True)
        )
        print(json.dumps(result) if args.json else format_table(result), file=out)
    finally:
        if out is not sys.stdout:
            out.close()
    return 0


def _format_metrics(m):
    """A readable summary of ``cluster sim run`` metrics (each state with its unit)."""
    from clusterspace.report import unit_of
    from sim.metrics import format_formation, format_safety

    lines = [
        "scenario %s: %s controller (%s actuation), %s cluster (%s), %.1f s simulated "
        "in %.2f s (%.0fx real time), seed %d"
        % (
            m["scenario"],
            m["controller"],
            m["actuation"],
            m["cluster"],
            ",".join(m["robots"]),
            m["duration_s"],
            m["wall_time_s"],
            m["realtime_factor"] or 0,
            m["seed"],
        ),
        "%-10s %12s %12s %12s %10s" % ("state", "rms", "max |e|", "final", "settled"),
    ]

    def number(value):  # None: no tick defined it (singular, or another formation)
        return "%12s" % "-" if value is None else "%12.5f" % value

    for name in m["states"]:
        settled = m["settling_time_s"][name]
        lines.append(
            "%-10s %s %s %s %10s"
            % (
                "%s [%s]" % (name, unit_of(name)),
                number(m["rms_error"][name]),
                number(m["max_abs_error"][name]),
                number(m["final_error"][name]),
                "never" if settled is None else "%.2f s" % settled,
            )
        )
    peaks = ", ".join("%s %.3f" % (k, v) for k, v in m["max_abs_control"].items())
    lines.append(
        "max |command|: %s; watchdog trips: %s; saturated: %s"
        % (peaks, m["watchdog_trips"], {k: round(v, 3) for k, v in m["saturated_fraction"].items()})
    )
    lines.append(
        "odometry drift [m]: %s" % {k: round(v, 4) for k, v in m["odometry_drift_m"].items()}
    )
    lines.append("network: %s" % m["network"])
    lines.extend(format_safety(m))
    lines.extend(format_formation(m))
    return "\n".join(lines)


def _cmd_sim(args, stop):
    if args.sim_command == "grid":
        return importlib.import_module("clusterspace.simgrid").run(args, stop)
    if args.sim_command == "list":
        from sim.catalog import describe, list_scenarios

        names = list_scenarios()
        width = max(len(name) for name in names)
        for name in names:
            print("%-*s  %s" % (width, name, describe(name)))
        return 0
    if args.sim_command == "ev3fs":
        from clusterspace.up import default_poses
        from sim.ev3fs import run_ev3fs

        ids = robot_ids(args.robots, "--robots")
        output_folder(args.dir, "DIR")
        run_ev3fs(args.dir, list(zip(ids, default_poses(len(ids)))), stop)
        return 0
    from sim.runner import run_scenario
    from sim.scenario import load_scenario

    scenario = load_scenario(args.scenario, overrides=args.overrides, seed=args.seed)
    if args.plot:
        output_folder(args.plot, "--plot")
    if args.record:
        output_file(args.record, "--record")
    recorder = None
    if args.record:
        from protocol.recording import McapRecorder

        recorder = McapRecorder(args.record, cluster="sim")
    result = run_scenario(scenario, recorder=recorder)
    if args.json:
        print(json.dumps(result.metrics, sort_keys=False))
    else:
        print(_format_metrics(result.metrics))
    if args.plot:
        from sim.plots import write_run_figures

        for path in write_run_figures(result, args.plot):
            print("figure: %s" % path, file=sys.stderr if args.json else sys.stdout)
    if args.record:
        print("recording: %s" % args.record, file=sys.stderr if args.json else sys.stdout)
    return 0


COMMANDS = {
    "router": _cmd_router,
    "coordinator": _cmd_coordinator,
    "agent": _cmd_agent,
    "up": _cmd_up,
    "sim": _cmd_sim,
    "report": _cmd_report,
    "keys": _cmd_keys,
    "certs": _cmd_certs,
    "gateway": _cmd_gateway,
    "bundle": _cmd_bundle,
    "deploy": _cmd_deploy,
    "bench": _cmd_bench,
}


def main(argv=None):
    """Run the ``cluster`` command of ``argv`` (default ``sys.argv[1:]``); return its exit code.

    0 on success, also when a service is stopped by SIGINT, SIGTERM or SIGHUP (its stop
    flag); 2 with a one-line error for a bad configuration or link; 130, quietly, for a
    Ctrl-C that arrives before the stop flag is installed (during the imports) or that a
    command turns into KeyboardInterrupt.  The heavy imports (numpy, zenoh, the configs)
    happen in here, never at module import, so that an early Ctrl-C is caught too.
    """
    import signal

    interrupted = []

    def on_sigint(signum, frame):
        interrupted.append(signum)
        raise KeyboardInterrupt

    # until a command installs its stop flag: an interrupt inside a C extension's import
    # can surface as another error (numpy turns it into an ImportError), so remember it
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, on_sigint)
    try:
        return _main(argv)
    except KeyboardInterrupt:
        return 130
    except Exception:
        if interrupted:
            return 130  # the error is the interrupt's doing: quiet, as for Ctrl-C
        raise
    finally:
        if signal.getsignal(signal.SIGINT) is on_sigint:
            signal.signal(signal.SIGINT, signal.default_int_handler)


#: a command-line word that is a negative number, maybe with a unit ("-5%", "-5ms", "-.5")
_NEGATIVE_VALUE = r"^-\.?[0-9]"


def _value_options(parser):
    """The option strings of ``parser`` and all its sub-parsers that take one value."""
    import argparse

    out = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                out |= _value_options(sub)
        elif action.option_strings and action.nargs is None:
            out.update(action.option_strings)
    return out


def attach_negative_values(parser, argv):
    """``argv`` with every option that takes a value and is followed by a negative number
    with a unit (``--loss -5%``, ``--for -1s``) joined into one word (``--loss=-5%``):
    argparse takes ``-5%`` for an option and says "expected one argument", where the
    option's own check gives the clear range error ("--loss: '-5%' is negative")."""
    import re

    options = _value_options(parser)
    negative = re.compile(_NEGATIVE_VALUE)
    out = []
    i = 0
    while i < len(argv):
        word = argv[i]
        if word in options and i + 1 < len(argv) and negative.match(argv[i + 1]):
            out.append("%s=%s" % (word, argv[i + 1]))
            i += 2
            continue
        out.append(word)
        i += 1
    return out


def _main(argv):
    import logging

    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(attach_negative_values(parser, argv))
    logging.basicConfig(
        level=getattr(logging, log_level_of(args)),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    from protocol.native_log import route_native_stdout

    route_native_stdout()  # zenoh's log lines into ours (stderr), stdout for results
    from agents.main import StopFlag
    from clusterspace.lifeline import watch as watch_lifeline

    stop = StopFlag().install()
    watch_lifeline()  # started by `cluster up`: stop as on SIGTERM once it is gone
    try:
        if args.command in TOOL_MODULES:
            code = importlib.import_module(TOOL_MODULES[args.command]).run(args, stop)
        else:
            code = COMMANDS[args.command](args, stop)
        sys.stdout.flush()  # (here, where a closed pipe is caught, not at the exit)
        return code
    except ClusterspaceError as exc:
        print("cluster %s: error: %s" % (args.command, exc), file=sys.stderr)
        return 2
    except BrokenPipeError:
        # the reader of our output went away (`| head`): quiet, as a Unix tool is; what is
        # still buffered goes nowhere instead of failing again at exit
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 141  # 128 + SIGPIPE, what a shell reports for a tool killed by it
    except OSError as exc:  # a file or folder of the user's the command could not use
        print("cluster %s: error: %s" % (args.command, _why(exc)), file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
