"""The ``cluster`` command line.  Argument parsing lives here and only here."""

import argparse
import json
import logging
import sys

from agents.config import AGENT_SCHEMA
from coordinator.config import COORDINATOR_SCHEMA
from protocol.config import load
from protocol.errors import ClusterspaceError

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
DEFAULT_CLUSTER = "demo"


def _formatter(prog):
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=34, width=100)


def _config_args(parser, schema):
    parser.add_argument("--config", metavar="FILE",
                        help="TOML or JSON file of flat config keys (layer 2 of 4: defaults, "
                             "file, flags, --set)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE",
                        help="override one config key; repeatable; keys are listed below")
    parser.epilog = "config keys (--set KEY=VALUE):\n" + "\n".join(schema.help_lines())


def _common_net(parser, what="connect to"):
    parser.add_argument("--router", metavar="ENDPOINT", default=None,
                        help="zenoh router endpoint to %s (default: %s)" % (what, DEFAULT_ROUTER))
    parser.add_argument("--cluster", metavar="NAME", default=None,
                        help="cluster name, the key prefix cs/NAME/... (default: %s)"
                             % DEFAULT_CLUSTER)


def build_parser():
    parser = argparse.ArgumentParser(
        prog="cluster", formatter_class=_formatter,
        description="clusterspace: drive differential-drive robots as one formation "
                    "(cluster-space control over Eclipse Zenoh).")
    parser.add_argument("--log-level", default="INFO",
                        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="logging level of this process (default: INFO)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("router", formatter_class=_formatter,
                       help="run a zenoh router (the hub every robot and tool connects to)",
                       description="Run a zenoh router in this process until Ctrl-C/SIGTERM.")
    p.add_argument("--listen", metavar="ENDPOINT", action="append", default=None,
                   help="endpoint to listen on; repeatable (default: %s)" % DEFAULT_ROUTER)

    p = sub.add_parser("coordinator", formatter_class=_formatter,
                       help="run the cluster controller",
                       description="Run the coordinator: every control period take the newest "
                                   "state of each robot, run the cluster controller, publish "
                                   "one command per robot and the cluster status.")
    _common_net(p)
    p.add_argument("--robots", metavar="ID,ID", default=None,
                   help="robot ids in cluster order (default: r1,r2)")
    _config_args(p, COORDINATOR_SCHEMA)

    p = sub.add_parser("agent", formatter_class=_formatter,
                       help="run one robot's agent",
                       description="Run one robot: read encoders -> odometry -> command "
                                   "watchdog -> wheel PID -> motors, publishing its state.")
    p.add_argument("--robot-id", metavar="ID", default=None,
                   help="this robot's id, [A-Za-z0-9_-]{1,32} (default: r1)")
    p.add_argument("--backend", choices=("ideal", "sim", "ev3dev"), default=None,
                   help="hardware backend (default: ideal, a kinematic plant)")
    _common_net(p)
    _config_args(p, AGENT_SCHEMA)

    p = sub.add_parser("up", formatter_class=_formatter,
                       help="run router, coordinator and simulated agents together",
                       description="Start a zenoh router, the coordinator and N simulated "
                                   "agents as separate processes, print one status line per "
                                   "second, and stop everything on Ctrl-C or after --duration.")
    p.add_argument("--router", metavar="ENDPOINT", default=DEFAULT_ROUTER,
                   help="endpoint the embedded router listens on (default: %s)"
                        % DEFAULT_ROUTER)
    p.add_argument("--cluster", metavar="NAME", default=DEFAULT_CLUSTER,
                   help="cluster name (default: %s)" % DEFAULT_CLUSTER)
    p.add_argument("--robots", type=int, default=2, metavar="N",
                   help="number of simulated robots (default: 2; the two-robot cluster)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after this many seconds (default: run until Ctrl-C)")
    p.add_argument("--plot", metavar="DIR", default=None,
                   help="write figures (PNG) of the run into DIR at the end (default: none)")
    p.add_argument("--log-dir", metavar="DIR", default=None,
                   help="write each child process's log to DIR/NAME.log (default: discard)")
    p.add_argument("--summary-json", metavar="FILE", default=None,
                   help="also write the end-of-run summary as JSON to FILE (default: none)")
    p.add_argument("--coordinator-set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override passed to the coordinator; repeatable")
    p.add_argument("--agent-set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override passed to every agent; repeatable")
    return parser


def _cmd_router(args, stop):
    from clusterspace.services import run_router
    run_router(args.listen or [DEFAULT_ROUTER], stop)
    return 0


def _cmd_coordinator(args, stop):
    from clusterspace.services import run_coordinator
    flags = {"router": args.router, "cluster": args.cluster,
             "robots": args.robots.split(",") if args.robots else None}
    config = load(COORDINATOR_SCHEMA, flags=flags, path=args.config, overrides=args.overrides)
    run_coordinator(config, stop)
    return 0


def _cmd_agent(args, stop):
    from clusterspace.services import run_agent
    flags = {"robot_id": args.robot_id, "backend": args.backend, "router": args.router,
             "cluster": args.cluster}
    config = load(AGENT_SCHEMA, flags=flags, path=args.config, overrides=args.overrides)
    run_agent(config, stop)
    return 0


def _cmd_up(args, stop):
    from clusterspace.report import summarize, write_figures
    from clusterspace.up import default_poses, run_up
    if args.robots != 2:
        raise ClusterspaceError("--robots: only the two-robot cluster exists in this build")
    # validate the overrides here, before any process starts
    load(COORDINATOR_SCHEMA, overrides=args.coordinator_set)
    load(AGENT_SCHEMA, overrides=args.agent_set)
    robots = [("r%d" % (i + 1), pose) for i, pose in enumerate(default_poses(args.robots))]
    history = run_up(args.router, args.cluster, robots, args.duration, stop,
                     log_dir=args.log_dir, coordinator_set=args.coordinator_set,
                     agent_set=args.agent_set)
    summary = summarize(history)
    print()
    print(summary["text"])
    if args.summary_json:
        with open(args.summary_json, "w") as fh:
            json.dump(summary["json"], fh, indent=2, sort_keys=True)
    if args.plot:
        for path in write_figures(history, args.plot):
            print("figure: %s" % path)
    return 0


COMMANDS = {"router": _cmd_router, "coordinator": _cmd_coordinator, "agent": _cmd_agent,
            "up": _cmd_up}


def main(argv=None):
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from clusterspace.services import StopFlag
    stop = StopFlag().install()
    try:
        return COMMANDS[args.command](args, stop)
    except ClusterspaceError as exc:
        print("cluster %s: error: %s" % (args.command, exc), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
