"""The coordinator's configuration schema (one frozen config per coordinator)."""

import re

from coordinator.controllers import CONTROLLER_KINDS
from protocol import defaults
from protocol.config import BOOL, FLOAT, FLOATS, STR, STRS, Field, Schema

_ID = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


def _valid_id(value):
    return None if _ID.match(value) else "%r is not a valid id" % (value,)


def _valid_ids(values):
    if len(values) < 2:
        return "a cluster needs at least two robots"
    if len(set(values)) != len(values):
        return "robot ids must be unique"
    for v in values:
        if not _ID.match(v):
            return "%r is not a valid robot id" % (v,)
    return None


COORDINATOR_SCHEMA = Schema(
    "CoordinatorConfig",
    [
        Field(
            "cluster",
            STR,
            defaults.CLUSTER,
            "cluster name (key prefix cs/<cluster>/...)",
            check=_valid_id,
        ),
        Field(
            "coordinator_id", STR, "coordinator", "id carried in status messages", check=_valid_id
        ),
        Field("router", STR, defaults.ROUTER, "zenoh router endpoint to connect to"),
        Field(
            "certs",
            STR,
            "",
            "folder of cluster certs init (ca.pem, coordinator.pem/.key): mutual TLS to a "
            "tls/ router; empty: plain, unauthenticated",
        ),
        Field(
            "robots",
            STRS,
            ("r1", "r2"),
            "robot ids in cluster order (robot 1 first)",
            check=_valid_ids,
        ),
        Field(
            "kind",
            STR,
            "two",
            "cluster kind: two, three or n (any number of robots)",
            choices=("two", "three", "n"),
        ),
        Field(
            "control_period_s",
            FLOAT,
            0.025,
            "control loop period, s (thesis: 25 ms)",
            minimum=0.001,
            maximum=1.0,
        ),
        Field("controller", STR, "pd", "cluster controller", choices=CONTROLLER_KINDS),
        Field(
            "state_timeout_s",
            FLOAT,
            0.3,
            "a robot whose newest state is older than this makes the cluster degraded, s",
            minimum=0.01,
            maximum=10.0,
        ),
        Field(
            "degraded_mode",
            STR,
            "hold",
            "while a robot is stale or gone: hold (the others keep the formation against the "
            "paused reference) or stop (every robot is commanded to stop)",
            choices=("hold", "stop"),
        ),
        Field(
            "delay_compensation",
            BOOL,
            False,
            "predict each robot's pose forward by its state age plus half the measured "
            "command round trip, with its measured twist, before the controller step (for "
            "slow links: on loopback it costs a little, docs/resilience.md)",
        ),
        Field(
            "status_period_s",
            FLOAT,
            0.0,
            "status publishing period, s (0: every control tick; mode changes always publish)",
            minimum=0.0,
            maximum=10.0,
        ),
        Field(
            "cmd_ttl_s",
            FLOAT,
            0.25,
            "validity carried by every command (ttl_s), s",
            minimum=0.01,
            maximum=10.0,
        ),
        Field("reference_kind", STR, "line", "reference path", choices=("line", "constant")),
        Field(
            "reference_origin_m",
            FLOATS,
            (0.3, 0.0),
            "line: cluster centre x_c, y_c at t = 0, m; constant: the held centre",
            length=2,
        ),
        Field("reference_velocity_mps", FLOATS, (0.0, 0.1), "line: centre velocity, m/s", length=2),
        Field("reference_heading_rad", FLOAT, 1.5707963267948966, "cluster heading Q_c, rad"),
        Field(
            "reference_heading_follows_path",
            BOOL,
            False,
            "line: heading = direction of motion atan2(vy, vx) instead of reference_heading_rad",
        ),
        Field(
            "reference_shape",
            FLOATS,
            (0.25,),
            "shape variables; two robots: d_c (half the "
            "spacing), m; three: beta_c rad, q_c m, p_c m",
            check=lambda v: None if v else "needs at least one shape variable",
        ),
        Field(
            "controller_gains",
            STR,
            "",
            "gains of the controller as a TOML inline table, e.g. '{k = [1.0, 20.0, 4.0]}' "
            "(keys: docs/scenarios.md, [controller]); for pd they override the pd_* keys",
        ),
        Field(
            "pd_kp",
            FLOATS,
            None,
            "PD proportional gains for x_c, y_c, Q_c, d_c, 1/s (default: the controller's)",
            length=4,
            nullable=True,
        ),
        Field(
            "pd_kd",
            FLOATS,
            None,
            "PD derivative gains for x_c, y_c, Q_c, d_c (default: the controller's)",
            length=4,
            nullable=True,
        ),
        Field(
            "pd_k_low",
            FLOATS,
            None,
            "low-level heading gains k1, k2 of thesis eq. 3.9, 1/s (default: the controller's)",
            length=2,
            nullable=True,
        ),
        Field(
            "pd_feedforward",
            BOOL,
            True,
            "add the reference velocity to the PD command (the thesis has none)",
        ),
    ],
)
