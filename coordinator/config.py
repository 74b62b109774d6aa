"""The coordinator's configuration schema (one frozen config per coordinator).

:func:`load_coordinator_config` is :func:`protocol.config.load` plus the controller's gains:
``--set controller.KEY=VALUE`` (a TOML value, like a scenario's ``--set``) sets one gain
of the chosen controller into ``controller_gains``; the old spelling, an inline TOML table
string ``controller_gains='{kp = [...]}'``, still works and logs one deprecation warning.
"""

import logging
import re
import sys
from collections.abc import Mapping, Sequence
from typing import Any

from coordinator.controllers import CONTROLLER_KINDS
from coordinator.controllers.pd import GAINS as PD_GAINS
from coordinator.safety import SAFETY
from protocol import defaults
from protocol.config import (
    BOOL,
    FLOAT,
    FLOATS,
    INT,
    STR,
    STRS,
    TABLE,
    Field,
    Schema,
    load,
    parse_value,
)
from protocol.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

log = logging.getLogger(__name__)

#: ``--set`` keys with this prefix are gains of the controller (``controller.kp=[...]``)
GAIN_PREFIX = "controller."
#: ``--set`` keys with this prefix are safety filter settings (``safety.enabled=false``)
SAFETY_PREFIX = "safety."
_deprecation_logged: list[bool] = []
_alias_logged: list[bool] = []


def parse_inline_gains(text: str) -> dict[str, Any]:
    """The deprecated ``controller_gains`` string (a TOML inline table) as a dict.

    ``""`` gives ``{}``; anything else logs (once per process) that the spelling is
    deprecated.  Raises ConfigError naming ``controller_gains`` for a string that is not an
    inline table.
    """
    if not text.strip():
        return {}
    if not _deprecation_logged:
        _deprecation_logged.append(True)
        log.warning(
            "config key 'controller_gains' as an inline table is deprecated: "
            "use --set controller.KEY=VALUE, e.g. --set controller.kp=[1,1,1,1]"
        )
    try:
        table = tomllib.loads("gains = " + text)["gains"]
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(
            "config key 'controller_gains': not a TOML inline table (%s): %r" % (exc, text)
        ) from exc
    if not isinstance(table, dict):
        raise ConfigError(
            "config key 'controller_gains': expected a table like "
            "'{k = [1.0, 20.0, 4.0]}', got %r" % (text,)
        )
    return table


class _GainsField(Field):
    """``controller_gains``: a table; a string is the deprecated inline-TOML spelling."""

    def coerce(self, value: Any, label: str | None = None, strict: bool = False) -> Any:
        if isinstance(value, str) and not strict:
            value = parse_inline_gains(value)
        return Field.coerce(self, value, label, strict)


def split_table_overrides(
    pairs: Sequence[str] | None, prefix: str, example: str
) -> tuple[list[str], dict[str, Any]]:
    """``--set`` pairs split into the plain config keys and the ``<prefix>KEY`` ones.

    Returns ``(plain_pairs, {key: typed value})``; a value is a TOML value
    (:func:`protocol.config.parse_value`).  Raises ConfigError (showing ``example``) for
    the prefix without a key or with a nested one.
    """
    plain: list[str] = []
    table: dict[str, Any] = {}
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not key.startswith(prefix):
            plain.append(pair)
            continue
        name = key[len(prefix) :]
        if not sep or not name or "." in name:
            raise ConfigError(
                "--set %r: expected %sKEY=VALUE with one key name, e.g. %s"
                % (pair, prefix, example)
            )
        table[name] = parse_value(value.strip())
    return plain, table


def split_gain_overrides(pairs: Sequence[str] | None) -> tuple[list[str], dict[str, Any]]:
    """``--set`` pairs split into the plain config keys and the ``controller.KEY`` gains
    (:func:`split_table_overrides`).  ``controller=pd`` (the kind) stays plain."""
    return split_table_overrides(pairs, GAIN_PREFIX, "controller.kp=[1,1,1,1]")


def load_coordinator_config(
    flags: Mapping[str, Any] | None = None,
    path: str | None = None,
    overrides: Sequence[str] | None = None,
    defaults: Mapping[str, Any] | None = None,
) -> Any:
    """The coordinator's frozen config: :func:`protocol.config.load` with ``controller.KEY``.

    Layers as :func:`~protocol.config.load` (defaults, file, flags, ``--set``); every
    ``--set controller.KEY=VALUE`` is merged into ``controller_gains`` last (over a
    deprecated inline table).  The gains are checked against the controller when it is
    built (``clusterspace.services.check_coordinator_config``).
    """
    plain, gains = split_gain_overrides(overrides)
    plain, safety = split_table_overrides(plain, SAFETY_PREFIX, "safety.enabled=false")
    config = load(COORDINATOR_SCHEMA, flags=flags, path=path, overrides=plain, defaults=defaults)
    if gains:
        merged = dict(config.controller_gains)
        merged.update(gains)
        config = COORDINATOR_SCHEMA.update(config, {"controller_gains": merged})
    if safety:
        merged = dict(config.safety)
        merged.update(safety)
        config = COORDINATOR_SCHEMA.update(config, {"safety": merged})
    SAFETY.parse(config.safety, "safety")  # a bad key or value: one line naming it
    return config


#: PD gains the coordinator config still takes as flat ``pd_<gain>`` keys (deprecated
#: spellings of ``--set controller.<gain>=...``; declared from the PD's own GAINS)
PD_ALIAS_GAINS = ("kp", "kd", "k_low", "feedforward")


def _pd_alias(gain: str) -> Field:
    """The deprecated ``pd_<gain>`` key: the PD's declaration of ``gain`` (kind, unit,
    bounds) under another name, unset (None) by default so the controller's default
    applies."""
    source = PD_GAINS.fields[gain]
    return Field(
        "pd_" + gain,
        source.kind,
        None,
        "deprecated spelling of --set controller.%s=...: %s" % (gain, source.doc),
        unit=source.unit,
        minimum=source.minimum,
        maximum=source.maximum,
        greater_than=source.greater_than,
        less_than=source.less_than,
        length=source.length,
        min_length=source.min_length,
        max_length=source.max_length,
        check=source.check,
        nullable=True,
    )


def pd_alias_gains(config: Any) -> dict[str, Any]:
    """The PD gains set through the deprecated ``pd_<gain>`` keys of ``config``, as
    ``{gain: value}``; logs once per process that the spelling is deprecated."""
    gains = {}
    for gain in PD_ALIAS_GAINS:
        value = getattr(config, "pd_" + gain)
        if value is not None:
            gains[gain] = value
    if gains and not _alias_logged:
        _alias_logged.append(True)
        log.warning(
            "config keys %s are deprecated: use %s",
            ", ".join("pd_" + g for g in gains),
            " ".join("--set controller.%s=..." % g for g in gains),
        )
    return gains


_ID = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


def _valid_id(value):
    return None if _ID.match(value) else "%r is not a valid id" % (value,)


def _valid_ids(values):
    if tuple(values) == ("auto",):
        return None  # robots = auto: they join as they appear (kind = n, max_robots)
    if len(values) < 2:
        return "a cluster needs at least two robots (or auto: they join as they appear)"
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
            "robot ids in cluster order (robot 1 first); auto: the robots join an n "
            "formation of max_robots places as their liveliness tokens appear",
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
            "control loop period (thesis: 25 ms)",
            unit="s",
            minimum=0.001,
            maximum=1.0,
        ),
        Field("controller", STR, "pd", "cluster controller", choices=CONTROLLER_KINDS),
        Field(
            "state_timeout_s",
            FLOAT,
            0.3,
            "a robot whose newest state is older than this makes the cluster degraded",
            unit="s",
            minimum=0.01,
            maximum=10.0,
        ),
        Field(
            "degraded_mode",
            STR,
            "hold",
            "while a robot is stale or gone: hold (the others keep the formation against the "
            "paused reference), stop (every robot is commanded to stop) or reform (hold, "
            "then after reform_after_s the others form the same kind of formation without "
            "it and go on: docs/formations.md)",
            choices=("hold", "stop", "reform"),
        ),
        Field(
            "reform_after_s",
            FLOAT,
            2.0,
            "degraded_mode = reform: how long a robot is missing before the others re-form "
            "without it",
            unit="s",
            minimum=0.0,
            maximum=600.0,
        ),
        Field(
            "reform_over_s",
            FLOAT,
            0.0,
            "how long a re-forming (or a robot taken in) moves the robots to their new "
            "slots along the quintic; 0: from the farthest robot's straight-line time at "
            "its top speed (docs/formations.md)",
            unit="s",
            minimum=0.0,
            maximum=600.0,
        ),
        Field(
            "max_robots",
            INT,
            0,
            "robots = auto: the most robots that join the formation as their liveliness "
            "tokens appear (0: no limit below the codec's)",
            minimum=0,
            maximum=10000,
        ),
        Field(
            "time_scaling",
            BOOL,
            True,
            "slow the reference's clock (time scale in (0, 1], changed smoothly) when it asks "
            "for more than the slowest robot's wheels can give, instead of saturating them",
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
            "status publishing period (0: every control tick; mode changes always publish)",
            unit="s",
            minimum=0.0,
            maximum=10.0,
        ),
        Field(
            "cmd_ttl_s",
            FLOAT,
            0.25,
            "validity carried by every command (ttl_s)",
            unit="s",
            minimum=0.01,
            maximum=10.0,
        ),
        Field("reference_kind", STR, "line", "reference path", choices=("line", "constant")),
        Field(
            "reference_origin_m",
            FLOATS,
            (0.3, 0.0),
            "line: cluster centre x_c, y_c at t = 0; constant: the held centre",
            unit="m",
            length=2,
        ),
        Field(
            "reference_velocity_mps",
            FLOATS,
            (0.0, 0.1),
            "line: centre velocity",
            unit="m/s",
            length=2,
        ),
        Field(
            "reference_heading_rad", FLOAT, 1.5707963267948966, "cluster heading Q_c", unit="rad"
        ),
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
            "shape variables; two robots: d_c (half the spacing, m); three: beta_c (rad), "
            "q_c (m), p_c (m)",
            min_length=1,
        ),
        _GainsField(
            "controller_gains",
            TABLE,
            {},
            "gains of the controller, one per --set controller.KEY=VALUE (e.g. "
            "controller.kp=[1,1,1,1]; keys: docs/scenarios.md, [controller]); for pd they "
            "override the pd_* keys.  In a TOML config file: controller_gains = {kp = [...]}.  "
            "Deprecated: the same table as a string, --set controller_gains='{kp = [...]}'",
        ),
        *(_pd_alias(gain) for gain in PD_ALIAS_GAINS),
        Field(
            "safety",
            TABLE,
            {},
            "safety filter settings, one per --set safety.KEY=VALUE (keys: enabled, "
            "margin_m, gain, lookahead_m, ...: docs/safety.md); in a TOML config file: "
            "safety = {margin_m = 0.08}",
        ),
        Field(
            "world_file",
            STR,
            "",
            "TOML file of the obstacles and the arena the safety filter keeps the robots "
            "clear of ([[obstacles]], [arena]: docs/safety.md); empty: none",
        ),
    ],
)
