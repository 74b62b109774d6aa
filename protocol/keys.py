"""Zenoh key-expression builders and parsers: the one place that knows the key layout.

Layout (docs/architecture.md §7)::

    cs/<cluster>/robot/<id>/state      agent -> all         (best effort, newest wins)
    cs/<cluster>/robot/<id>/cmd        coordinator -> one   (reliable, REAL_TIME, express)
    cs/<cluster>/robot/<id>/alive      liveliness token of the agent
    cs/<cluster>/robot/<id>/info       queryable: geometry, limits, backend, version
    cs/<cluster>/robot/<id>/fault      fault spec to apply on that robot's link
    cs/<cluster>/robot/<id>/truth      sim only: ground-truth pose
    cs/<cluster>/status                coordinator -> all
    cs/<cluster>/coordinator/alive     liveliness token of the coordinator
    cs/<cluster>/formation             queryable of the coordinator: formation requests

Cluster and robot ids match ``[A-Za-z0-9_-]{1,32}`` (ASCII only), so an id can never
contain a key separator (``/``) or a zenoh wildcard (``*``, ``$``).

Brick-side module: Python 3.5 compatible, standard library only.
"""

import re

from protocol import defaults
from protocol.errors import InvalidIdError

__all__ = [
    "DEFAULT_CLUSTER",
    "ID_PATTERN",
    "KEY_ROOT",
    "ROBOT_CHANNELS",
    "is_valid_id",
    "validate_id",
    "cluster_prefix",
    "robot_key",
    "robot_wildcard",
    "parse_robot_key",
    "state_key",
    "cmd_key",
    "alive_key",
    "info_key",
    "fault_key",
    "truth_key",
    "status_key",
    "coordinator_alive_key",
    "formation_key",
]

#: the cluster name when none is given (:data:`protocol.defaults.CLUSTER`)
DEFAULT_CLUSTER = defaults.CLUSTER
KEY_ROOT = "cs"
ID_PATTERN = "[A-Za-z0-9_-]{1,32}"
ROBOT_CHANNELS = ("state", "cmd", "alive", "info", "fault", "truth")

# \Z, not $: "$" also matches before a trailing newline.
_ID_RE = re.compile(r"[A-Za-z0-9_-]{1,32}\Z")
_ID_MATCH = _ID_RE.match
_CHANNELS = frozenset(ROBOT_CHANNELS)


def is_valid_id(s):
    """True if ``s`` is a str matching ``[A-Za-z0-9_-]{1,32}``."""
    return type(s) is str and _ID_MATCH(s) is not None


def validate_id(s, what="robot id"):
    """Return ``s`` if it is a valid id, else raise :class:`InvalidIdError`.

    ``what`` names the id in the message (``"robot id"``, ``"cluster id"``, ...).
    """
    if type(s) is str and _ID_MATCH(s) is not None:
        return s
    raise InvalidIdError("invalid %s %r: must match %s" % (what, s, ID_PATTERN))


def _check_channel(channel):
    if channel not in _CHANNELS:
        raise ValueError(
            "unknown robot channel %r: expected one of %s" % (channel, ", ".join(ROBOT_CHANNELS))
        )


def cluster_prefix(cluster):
    """``cs/<cluster>``."""
    return KEY_ROOT + "/" + validate_id(cluster, "cluster id")


def robot_key(cluster, robot_id, channel):
    """``cs/<cluster>/robot/<robot_id>/<channel>``; channel is one of ROBOT_CHANNELS."""
    _check_channel(channel)
    return "%s/%s/robot/%s/%s" % (
        KEY_ROOT,
        validate_id(cluster, "cluster id"),
        validate_id(robot_id, "robot id"),
        channel,
    )


def robot_wildcard(cluster, channel):
    """``cs/<cluster>/robot/*/<channel>``: that channel of every robot of the cluster."""
    _check_channel(channel)
    return "%s/%s/robot/*/%s" % (KEY_ROOT, validate_id(cluster, "cluster id"), channel)


def state_key(cluster, robot_id):
    """``cs/<cluster>/robot/<robot_id>/state``."""
    return robot_key(cluster, robot_id, "state")


def cmd_key(cluster, robot_id):
    """``cs/<cluster>/robot/<robot_id>/cmd``."""
    return robot_key(cluster, robot_id, "cmd")


def alive_key(cluster, robot_id):
    """``cs/<cluster>/robot/<robot_id>/alive`` (liveliness token)."""
    return robot_key(cluster, robot_id, "alive")


def info_key(cluster, robot_id):
    """``cs/<cluster>/robot/<robot_id>/info`` (queryable)."""
    return robot_key(cluster, robot_id, "info")


def fault_key(cluster, robot_id):
    """``cs/<cluster>/robot/<robot_id>/fault``."""
    return robot_key(cluster, robot_id, "fault")


def truth_key(cluster, robot_id):
    """``cs/<cluster>/robot/<robot_id>/truth`` (simulation only)."""
    return robot_key(cluster, robot_id, "truth")


def status_key(cluster):
    """``cs/<cluster>/status``."""
    return cluster_prefix(cluster) + "/status"


def coordinator_alive_key(cluster):
    """``cs/<cluster>/coordinator/alive`` (liveliness token of the coordinator)."""
    return cluster_prefix(cluster) + "/coordinator/alive"


def formation_key(cluster):
    """``cs/<cluster>/formation`` (the coordinator's queryable of formation requests)."""
    return cluster_prefix(cluster) + "/formation"


def parse_robot_key(key):
    """Split ``cs/<cluster>/robot/<id>/<channel>`` into ``(cluster, robot_id, channel)``.

    ``key`` is a str (or anything whose ``str()`` is the key, e.g. a zenoh KeyExpr).
    Raises :class:`InvalidIdError` if the cluster or robot id is invalid and
    ``ValueError`` if the key does not have that layout or the channel is unknown.
    """
    if type(key) is not str:
        key = str(key)
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != KEY_ROOT or parts[2] != "robot":
        raise ValueError(
            "not a robot key %r: expected %s/<cluster>/robot/<id>/<channel>" % (key, KEY_ROOT)
        )
    cluster = validate_id(parts[1], "cluster id")
    robot_id = validate_id(parts[3], "robot id")
    _check_channel(parts[4])
    return cluster, robot_id, parts[4]
