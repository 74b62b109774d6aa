"""The agent's configuration schema (one frozen config per agent process).

Brick-side module: Python 3.5 compatible, standard library only.
"""

import re

from protocol import defaults, ev3
from protocol.config import BOOL, FLOAT, FLOATS, INT, STR, Field, Schema
from protocol.udp_link import parse_udp_endpoint

_ID = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


def _valid_id(value):
    if not _ID.match(value):
        return "%r is not a valid id ([A-Za-z0-9_-]{1,32})" % (value,)
    return None


def _valid_link(value):
    if value == "zenoh":
        return None
    try:
        parse_udp_endpoint(value)
    except ValueError as exc:
        return str(exc)
    return None


def _motor_port(side, default):
    """The Field ``<side>_port`` (``side`` "left" or "right"): the output port, A-D, of
    that wheel's motor, ``default`` when not given."""
    return Field(
        side + "_port",
        STR,
        default,
        "ev3dev backend: output port of the %s wheel motor (A-D)" % side,
        choices=("A", "B", "C", "D"),
    )


def _one_or_minus_one(value):
    return None if value in (-1, 1) else "must be 1 or -1"


def _motor_polarity(side):
    """The Field ``<side>_polarity`` (``side`` "left" or "right"): +1, or -1 for a motor
    mounted so that it turns backward for a positive duty; default +1."""
    return Field(
        side + "_polarity",
        INT,
        1,
        "ev3dev backend: +1, or -1 if the %s motor turns backward for a positive duty" % side,
        minimum=-1,
        maximum=1,
        check=_one_or_minus_one,
    )


AGENT_SCHEMA = Schema(
    "AgentConfig",
    [
        Field("robot_id", STR, "r1", "robot id, also the zenoh key segment", check=_valid_id),
        Field(
            "cluster",
            STR,
            defaults.CLUSTER,
            "cluster name (key prefix cs/<cluster>/...)",
            check=_valid_id,
        ),
        Field("router", STR, defaults.ROUTER, "zenoh router endpoint to connect to"),
        Field(
            "link",
            STR,
            "zenoh",
            "how the agent reaches the cluster: zenoh (via the router) or udp://HOST:PORT "
            "(via cluster gateway; needs key_file)",
            check=_valid_link,
        ),
        Field("key_file", STR, "", "udp link: this robot's key file (cluster keys new)"),
        Field(
            "certs",
            STR,
            "",
            "zenoh link: folder of cluster certs init (ca.pem, <robot_id>.pem/.key): mutual "
            "TLS to a tls/ router; empty: plain, unauthenticated",
        ),
        Field(
            "backend",
            STR,
            "sim",
            "hardware backend: sim (simulated EV3 robot), ideal (kinematic plant) or ev3dev",
            choices=("ideal", "sim", "ev3dev"),
        ),
        Field(
            "control_period_s",
            FLOAT,
            0.01,
            "inner-loop (PID) period",
            unit="s",
            minimum=0.001,
            maximum=0.1,
        ),
        Field(
            "state_period_s",
            FLOAT,
            0.025,
            "state publishing period",
            unit="s",
            minimum=0.001,
            maximum=1.0,
        ),
        Field(
            "cmd_timeout_s",
            FLOAT,
            0.25,
            "watchdog: a command older than this (local receive time) stops the robot",
            unit="s",
            minimum=0.01,
            maximum=10.0,
        ),
        Field(
            "stop_decel_radps2",
            FLOAT,
            200.0,
            "wheel deceleration while the watchdog ramps the robot to a stop",
            unit="rad/s^2",
            minimum=1.0,
        ),
        Field(
            "body_radius_m",
            FLOAT,
            ev3.BODY_RADIUS_M,
            "radius of the disc round the axle's midpoint that holds the whole robot "
            "(reported in info: the coordinator's safety filter keeps these discs apart)",
            unit="m",
            greater_than=0.0,
            maximum=10.0,
        ),
        Field(
            "wheel_radius_m",
            FLOAT,
            ev3.WHEEL_RADIUS_M,
            "wheel radius (EV3 wheel: 56 mm diameter)",
            unit="m",
            minimum=0.001,
            maximum=1.0,
        ),
        Field(
            "wheel_separation_m",
            FLOAT,
            ev3.WHEEL_SEPARATION_M,
            "distance between the wheel contact points",
            unit="m",
            minimum=0.01,
            maximum=5.0,
        ),
        Field(
            "max_wheel_speed_radps",
            FLOAT,
            ev3.MAX_WHEEL_SPEED_RADPS,
            "wheel speed limit; both wheels are scaled together above it",
            unit="rad/s",
            minimum=0.1,
            maximum=100.0,
        ),
        Field(
            "full_duty_speed_radps",
            FLOAT,
            ev3.NO_LOAD_SPEED_RADPS,
            "no-load wheel speed at 100 % duty (PID feed-forward, ideal plant)",
            unit="rad/s",
            minimum=0.1,
            maximum=200.0,
        ),
        Field("pid_kp", FLOAT, 2.0, "wheel PID proportional gain", unit="%/(rad/s)", minimum=0.0),
        Field("pid_ki", FLOAT, 20.0, "wheel PID integral gain", unit="%/rad", minimum=0.0),
        Field(
            "pid_kd",
            FLOAT,
            0.0,
            "wheel PID derivative gain (on measurement)",
            unit="%/(rad/s^2)",
            minimum=0.0,
        ),
        Field(
            "backlash_rad",
            FLOAT,
            0.0,
            "gear play between encoder and wheel compensated in odometry",
            unit="rad",
            minimum=0.0,
            maximum=1.0,
        ),
        Field(
            "initial_pose",
            FLOATS,
            (0.0, 0.0, 0.0),
            "initial odometry pose x, y, theta (and the simulated robot's start)",
            unit="m, m, rad",
            length=3,
        ),
        Field(
            "lease_ms",
            INT,
            1000,
            "zenoh transport lease announced by the agent: a frozen agent is noticed "
            "after ~3/4 of it",
            unit="ms",
            minimum=100,
            maximum=60000,
        ),
        Field(
            "sysfs_root",
            STR,
            "/sys/class",
            "ev3dev backend: the folder that holds tacho-motor/ (a fake tree in tests)",
        ),
        _motor_port("left", "B"),
        _motor_port("right", "C"),
        _motor_polarity("left"),
        _motor_polarity("right"),
        Field(
            "plant_file",
            STR,
            "",
            "sim backend: TOML file of plant parameters (keys as in a scenario's [plant] "
            "table, docs/scenarios.md); empty: the EV3 robot defaults",
        ),
        Field(
            "publish_truth",
            BOOL,
            True,
            "publish the simulated ground-truth pose on the truth key (sim backends only)",
        ),
    ],
)
