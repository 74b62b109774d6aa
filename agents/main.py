"""Run one robot agent: the loop shared by ``cluster agent`` and the brick bundle.

:func:`run` drives an :class:`~agents.runtime.AgentRuntime` in real time until ``stop()``
and stops the motors on every exit path (normal stop, SIGINT/SIGTERM, any exception).
:func:`main` is the entry point of the EV3 bundle (``python3 agent.pyz ...``): it parses
the brick's arguments, loads the layered config (defaults -> ``--config`` file -> flags ->
``--set``), builds the ``ev3dev`` (or ``ideal``) backend and the UDP link to the gateway,
and runs.  Zenoh and the simulator are not available on the brick.

Brick-side module: Python 3.5 compatible, standard library + msgpack only.
"""

import argparse
import logging
import signal
import sys
import threading

from agents.config import AGENT_SCHEMA
from agents.core import AgentCore
from agents.runtime import AgentRuntime, run_realtime
from protocol.config import load
from protocol.errors import ClusterspaceError, ConfigError
from protocol.messages import wall_clock_seq

log = logging.getLogger(__name__)

#: the brick's own defaults (below a config file): a 50 Hz inner loop on the 300 MHz ARM9
BRICK_DEFAULTS = {"control_period_s": 0.02, "backend": "ev3dev"}


class StopFlag(object):
    """Set by SIGINT, SIGTERM or SIGHUP (after :meth:`install`); polled by the loop.

    SIGHUP (a closed terminal, a dropped SSH session) stops the process like SIGTERM
    instead of killing it with its motors running."""

    def __init__(self):
        self._event = threading.Event()

    def __call__(self):
        return self._event.is_set()

    def set(self, *_args):
        self._event.set()

    def wait(self, timeout_s):
        return self._event.wait(timeout_s)

    def install(self):
        signal.signal(signal.SIGINT, self.set)
        signal.signal(signal.SIGTERM, self.set)
        if hasattr(signal, "SIGHUP"):  # POSIX only
            signal.signal(signal.SIGHUP, self.set)
        return self


def run(config, hardware, link, stop):
    """Run the agent of ``config`` on ``hardware`` over ``link`` until ``stop()``."""
    # states numbered from the start time: a restarted agent's are newer than its last
    runtime = AgentRuntime(
        config, AgentCore(config, hardware), link, first_state_seq=wall_clock_seq()
    )
    log.info(
        "[%s] agent up: backend %s, link %s, period %.3f s",
        config.robot_id,
        hardware.name,
        config.link,
        config.control_period_s,
    )
    try:
        run_realtime(runtime, config.control_period_s, stop)
    finally:
        hardware.close()
        link.close()
        log.info("[%s] agent stopped (motors off)", config.robot_id)
    return runtime


def build_brick_hardware(config):
    """The backends a brick has: ``ev3dev`` and ``ideal`` (ConfigError for others)."""
    if config.backend == "ev3dev":
        from agents.backends.ev3dev import Ev3devBackend

        return Ev3devBackend(
            sysfs_root=config.sysfs_root,
            left_port=config.left_port,
            right_port=config.right_port,
            left_polarity=config.left_polarity,
            right_polarity=config.right_polarity,
        )
    if config.backend == "ideal":
        from agents.backends.ideal import IdealBackend

        return IdealBackend(
            config.wheel_radius_m,
            config.wheel_separation_m,
            full_duty_speed_radps=config.full_duty_speed_radps,
            pose=config.initial_pose,
        )
    raise ConfigError(
        "config key 'backend': %r is not available on the brick (ev3dev, ideal)" % (config.backend,)
    )


def build_udp_link(config):
    """The UDP link to the gateway named by ``config.link`` (``udp://HOST:PORT``)."""
    from protocol.udp_frames import load_key
    from protocol.udp_link import UdpAgentLink, parse_udp_endpoint

    if not config.link.startswith("udp://"):
        raise ConfigError("config key 'link': the brick talks to a gateway: udp://HOST:PORT")
    if not config.key_file:
        raise ConfigError("config key 'key_file': the udp link needs this robot's key file")
    return UdpAgentLink(config.robot_id, parse_udp_endpoint(config.link), load_key(config.key_file))


def build_parser():
    parser = argparse.ArgumentParser(
        prog="agent.pyz",
        description="clusterspace robot agent for the EV3 brick (ev3dev): "
        "encoders -> odometry -> command watchdog -> wheel PID -> motors, talking to "
        "`cluster gateway` over authenticated UDP.",
    )
    parser.add_argument(
        "--robot-id", metavar="ID", default=None, help="this robot's id (default: r1)"
    )
    parser.add_argument(
        "--link",
        metavar="udp://HOST:PORT",
        default=None,
        help="the gateway to talk to (required unless set in --config)",
    )
    parser.add_argument(
        "--key-file",
        metavar="FILE",
        default=None,
        help="this robot's key file from `cluster keys new`",
    )
    parser.add_argument(
        "--sysfs-root",
        metavar="DIR",
        default=None,
        help="the folder that holds tacho-motor/ (default: /sys/class)",
    )
    parser.add_argument(
        "--backend",
        choices=("ev3dev", "ideal"),
        default=None,
        help="motor backend (default: ev3dev)",
    )
    parser.add_argument(
        "--config", metavar="FILE", default=None, help="TOML or JSON file of agent config keys"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one config key; repeatable",
    )
    parser.add_argument(
        "--log-level",
        default="INFO",
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="logging level (default: INFO)",
    )
    parser.add_argument(
        "--stop-all",
        action="store_true",
        help="stop every tacho motor under --sysfs-root and exit (the systemd unit's ExecStopPost)",
    )
    parser.add_argument(
        "--version",
        action="store_true",
        help="print the agent, Python and msgpack versions and exit",
    )
    parser.epilog = "config keys (--set KEY=VALUE):\n" + "\n".join(AGENT_SCHEMA.help_lines())
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    return parser


def load_brick_config(args):
    """The agent config of parsed bundle arguments ``args``: the brick's defaults, then the
    ``--config`` file, then the flags, then ``--set``."""
    flags = {
        "robot_id": args.robot_id,
        "link": args.link,
        "key_file": args.key_file,
        "sysfs_root": args.sysfs_root,
        "backend": args.backend,
    }
    return load(
        AGENT_SCHEMA,
        flags=flags,
        path=args.config,
        overrides=args.overrides,
        defaults=BRICK_DEFAULTS,
    )


def version_text():
    """``clusterspace agent X (python A.B.C, msgpack D.E.F)``: what runs this bundle."""
    import msgpack

    from agents.runtime import VERSION

    return "clusterspace agent %s (python %s, msgpack %s)" % (
        VERSION,
        ".".join(str(n) for n in sys.version_info[:3]),
        ".".join(str(n) for n in msgpack.version),
    )


def stop_all(sysfs_root):
    """Stop every tacho motor under ``sysfs_root``; print the ports; return the exit code."""
    from agents.backends.ev3dev import stop_all_motors

    ports = stop_all_motors(sysfs_root or "/sys/class")
    print("stopped: %s" % (", ".join(ports) or "none"))
    return 0


def main(argv=None):
    """Entry point of the brick bundle; returns the exit code."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if args.version:
        print(version_text())
        return 0
    stop = StopFlag().install()
    try:
        if args.stop_all:
            return stop_all(args.sysfs_root)
        config = load_brick_config(args)
        hardware = build_brick_hardware(config)
        try:
            link = build_udp_link(config)
        except Exception:
            hardware.close()
            raise
        run(config, hardware, link, stop)
    except ClusterspaceError as exc:
        print("agent: error: %s" % exc, file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
