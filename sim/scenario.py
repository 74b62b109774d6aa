"""Scenario files: one TOML file describes a whole lockstep experiment.

The format is documented in ``docs/scenarios.md``.  :func:`load_scenario` reads a file,
applies ``--set key=value`` overrides and returns a validated, frozen :class:`Scenario`;
every unknown key, missing key or bad value raises :class:`~protocol.errors.ConfigError`
naming it (with its table, e.g. ``robots[1].pose`` or ``faults[0].loss``).

Top-level keys: ``name``, ``description``, ``duration_s``, ``seed`` and the tables
``[cluster]``, ``[[robots]]``, ``[controller]``, ``[reference]``, ``[plant]`` (plant
parameters shared by every robot), ``[agent]`` (agent config shared by every robot),
``[[disturbances]]`` and ``[[faults]]``.
"""

from __future__ import annotations

import copy
import math
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from agents.config import AGENT_SCHEMA
from coordinator.cluster import CLUSTER_KINDS, make_cluster_for
from coordinator.controllers import make_controller
from coordinator.reference import make_reference
from protocol.errors import ConfigError
from protocol.faults import LinkFaults
from protocol.keys import validate_id
from sim.catalog import resolve
from sim.disturbances import Disturbance
from sim.plant import PlantParams

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "FaultWindow",
    "RobotSpec",
    "Scenario",
    "apply_overrides",
    "load_plant_file",
    "load_scenario",
    "parse_scenario",
    "read_toml",
]

_TOP_KEYS = (
    "name",
    "description",
    "duration_s",
    "seed",
    "cluster",
    "robots",
    "controller",
    "reference",
    "plant",
    "agent",
    "disturbances",
    "faults",
)
_CLUSTER_KEYS = (
    "kind",
    "control_period_s",
    "state_timeout_s",
    "cmd_ttl_s",
    "degraded_mode",
    "delay_compensation",
)
#: agent config keys a scenario may set (the rest belong to the runner)
_AGENT_KEYS = tuple(
    f
    for f in AGENT_SCHEMA.fields
    if f
    not in ("robot_id", "cluster", "router", "backend", "initial_pose", "lease_ms", "publish_truth")
)
_FAULT_KEYS = ("robot", "start_s", "end_s")


@dataclass(frozen=True)
class RobotSpec:
    """One robot: ``id``, initial ``pose`` (x_m, y_m, theta_rad) and its ``plant`` parameters."""

    id: str
    pose: tuple[float, float, float]
    plant: PlantParams


@dataclass(frozen=True)
class FaultWindow:
    """Network faults on one robot's link from ``start_s`` to ``end_s``.

    ``faults`` is the wire-form map (``protocol.faults``) the runner sends on the robot's
    ``fault`` channel at ``start_s``, with ``for_s = end_s - start_s`` so the agent clears it
    itself.
    """

    robot: str
    start_s: float
    end_s: float
    faults: Mapping[str, Any]


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see ``docs/scenarios.md``)."""

    name: str
    duration_s: float
    seed: int
    cluster_kind: str
    control_period_s: float
    robots: tuple[RobotSpec, ...]
    controller: Mapping[str, Any]
    reference: Mapping[str, Any]
    agent: Mapping[str, Any] = field(default_factory=dict)
    disturbances: tuple[Disturbance, ...] = ()
    faults: tuple[FaultWindow, ...] = ()
    state_timeout_s: float = 0.3
    cmd_ttl_s: float = 0.25
    degraded_mode: str = "hold"
    delay_compensation: bool = False
    description: str = ""
    source: str | None = None

    @property
    def robot_ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.robots)

    @property
    def controller_kind(self) -> str:
        return str(self.controller.get("kind", "pd"))


# -- helpers -----------------------------------------------------------------------------------
def _table(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError("%s must be a table, got %r" % (where, value))
    return value


def _check_keys(table: Mapping[str, Any], known: Sequence[str], where: str) -> None:
    for key in table:
        if key not in known:
            raise ConfigError(
                "unknown key %r in %s (known: %s)" % (key, where, ", ".join(sorted(known)))
            )


def _number(value: Any, where: str, minimum: float | None = None, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError("%s must be a number, got %r" % (where, value))
    out = float(value)
    if not math.isfinite(out):
        raise ConfigError("%s must be finite, got %r" % (where, value))
    if positive and not out > 0.0:
        raise ConfigError("%s must be > 0, got %r" % (where, value))
    if minimum is not None and out < minimum:
        raise ConfigError("%s must be >= %r, got %r" % (where, minimum, value))
    return out


def _pose(value: Any, where: str) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ConfigError("%s must be [x_m, y_m, theta_rad], got %r" % (where, value))
    return tuple(_number(v, where) for v in value)  # type: ignore[return-value]


def _agent_overrides(table: Mapping[str, Any]) -> dict[str, Any]:
    _check_keys(table, _AGENT_KEYS, "[agent]")
    # validate through the agent schema itself (types, ranges)
    try:
        AGENT_SCHEMA.update(AGENT_SCHEMA.defaults(), table)
    except ConfigError as exc:
        raise ConfigError("[agent]: %s" % exc) from exc
    return dict(table)


# -- parsing -----------------------------------------------------------------------------------
def parse_scenario(data: Mapping[str, Any], source: str | None = None) -> Scenario:
    """Validate a scenario mapping (as read from TOML) into a :class:`Scenario`."""
    data = _table(data, "the scenario")
    _check_keys(data, _TOP_KEYS, "the scenario's top level")
    for key in ("duration_s", "robots", "reference"):
        if key not in data:
            raise ConfigError("the scenario needs the key %r" % key)
    name = data.get("name", os.path.splitext(os.path.basename(source))[0] if source else "scenario")
    if not isinstance(name, str) or not name:
        raise ConfigError("name must be a non-empty string, got %r" % (name,))
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError("description must be a string, got %r" % (description,))
    duration_s = _number(data["duration_s"], "duration_s", positive=True)
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError("seed must be an integer >= 0, got %r" % (seed,))

    cluster = _table(data.get("cluster", {}), "[cluster]")
    _check_keys(cluster, _CLUSTER_KEYS, "[cluster]")
    kind = cluster.get("kind", "two")
    if kind not in CLUSTER_KINDS:
        raise ConfigError(
            "[cluster].kind must be one of %s, got %r" % (", ".join(CLUSTER_KINDS), kind)
        )
    control_period_s = _number(
        cluster.get("control_period_s", 0.025), "[cluster].control_period_s", positive=True
    )
    state_timeout_s = _number(
        cluster.get("state_timeout_s", 0.3), "[cluster].state_timeout_s", positive=True
    )
    cmd_ttl_s = _number(cluster.get("cmd_ttl_s", 0.25), "[cluster].cmd_ttl_s", positive=True)
    degraded_mode = cluster.get("degraded_mode", "hold")
    if degraded_mode not in ("hold", "stop"):
        raise ConfigError("[cluster].degraded_mode must be hold or stop, got %r" % (degraded_mode,))
    delay_compensation = cluster.get("delay_compensation", False)
    if not isinstance(delay_compensation, bool):
        raise ConfigError(
            "[cluster].delay_compensation must be true or false, got %r" % (delay_compensation,)
        )

    shared_plant = dict(_table(data.get("plant", {}), "[plant]"))
    _check_keys(shared_plant, PlantParams.keys(), "[plant]")
    robots_raw = data["robots"]
    if not isinstance(robots_raw, list) or len(robots_raw) < 2:
        raise ConfigError("[[robots]] must list at least two robots")
    robots = []
    for i, raw in enumerate(robots_raw):
        where = "robots[%d]" % i
        raw = _table(raw, where)
        for key in ("id", "pose"):
            if key not in raw:
                raise ConfigError("%s needs the key %r" % (where, key))
        rid = raw["id"]
        try:
            validate_id(rid)
        except Exception as exc:
            raise ConfigError("%s.id: %s" % (where, exc)) from exc
        plant_keys = {k: v for k, v in raw.items() if k not in ("id", "pose")}
        _check_keys(plant_keys, PlantParams.keys(), "%s (id, pose and plant parameters)" % where)
        try:
            plant = PlantParams(**{**shared_plant, **plant_keys})
        except ConfigError as exc:
            raise ConfigError("%s: %s" % (where, exc)) from exc
        robots.append(RobotSpec(id=rid, pose=_pose(raw["pose"], where + ".pose"), plant=plant))
    ids = [r.id for r in robots]
    if len(set(ids)) != len(ids):
        raise ConfigError("robot ids must be unique, got %s" % ", ".join(ids))

    controller = dict(_table(data.get("controller", {"kind": "pd"}), "[controller]"))
    controller.setdefault("kind", "pd")
    reference = dict(_table(data["reference"], "[reference]"))
    if "origin" in reference:  # the documented spelling of LineReference's origin_m
        if "origin_m" in reference:
            raise ConfigError("[reference]: give origin or origin_m, not both")
        reference["origin_m"] = reference.pop("origin")

    # build the cluster, controller and reference once, so their errors surface here
    cluster_def = make_cluster_for(kind, len(robots))
    try:
        make_controller(controller, cluster_def)
    except ConfigError as exc:
        raise ConfigError("[controller]: %s" % exc) from exc
    try:
        make_reference(reference, cluster_def.n_pose)
    except ConfigError as exc:
        raise ConfigError("[reference]: %s" % exc) from exc

    agent = _agent_overrides(_table(data.get("agent", {}), "[agent]"))

    disturbances = []
    for i, raw in enumerate(data.get("disturbances", [])):
        where = "disturbances[%d]" % i
        dist = Disturbance.from_mapping(_table(raw, where), where)
        if dist.robot not in ids:
            raise ConfigError(
                "%s.robot: unknown robot %r (robots: %s)" % (where, dist.robot, ", ".join(ids))
            )
        disturbances.append(dist)

    faults = []
    for i, raw in enumerate(data.get("faults", [])):
        where = "faults[%d]" % i
        raw = dict(_table(raw, where))
        for key in _FAULT_KEYS:
            if key not in raw:
                raise ConfigError("%s needs the key %r" % (where, key))
        robot = raw.pop("robot")
        if robot not in ids:
            raise ConfigError(
                "%s.robot: unknown robot %r (robots: %s)" % (where, robot, ", ".join(ids))
            )
        start = _number(raw.pop("start_s"), where + ".start_s", minimum=0.0)
        end = _number(raw.pop("end_s"), where + ".end_s")
        if not end > start:
            raise ConfigError("%s: end_s must be > start_s" % where)
        if "for_s" in raw:
            raise ConfigError("%s: for_s is set from start_s and end_s" % where)
        wire = dict(raw)
        wire["for_s"] = end - start
        try:
            LinkFaults.from_dict(wire)
        except ConfigError as exc:
            raise ConfigError("%s: %s" % (where, exc)) from exc
        faults.append(FaultWindow(robot=robot, start_s=start, end_s=end, faults=wire))
    by_robot: dict[str, list[FaultWindow]] = {}
    for window in faults:
        by_robot.setdefault(window.robot, []).append(window)
    for robot, windows in by_robot.items():
        windows.sort(key=lambda w: w.start_s)
        for a, b in zip(windows, windows[1:]):
            if b.start_s < a.end_s:
                raise ConfigError(
                    "faults on %r overlap (%g-%g s and %g-%g s): a robot's link has one fault "
                    "state at a time" % (robot, a.start_s, a.end_s, b.start_s, b.end_s)
                )
    return Scenario(
        name=name,
        duration_s=duration_s,
        seed=seed,
        cluster_kind=kind,
        control_period_s=control_period_s,
        robots=tuple(robots),
        controller=controller,
        reference=reference,
        agent=agent,
        disturbances=tuple(disturbances),
        faults=tuple(faults),
        state_timeout_s=state_timeout_s,
        cmd_ttl_s=cmd_ttl_s,
        degraded_mode=degraded_mode,
        delay_compensation=delay_compensation,
        description=description,
        source=source,
    )


# -- overrides ---------------------------------------------------------------------------------
def _parse_value(text: str) -> Any:
    """A ``--set`` value: any TOML value (``0.5``, ``[1, 2]``, ``true``, ``"x"``), else a string."""
    try:
        return tomllib.loads("v = " + text)["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: Mapping[str, Any], assignments: Sequence[str]) -> dict[str, Any]:
    """Return a copy of ``data`` with ``key.path=value`` assignments applied.

    Paths use dots: ``duration_s=60``, ``controller.kp=[1, 1, 1, 1]``,
    ``reference.velocity_mps=[0, 0.2]``.  In an array of tables an element is chosen by its
    ``id`` (``robots.r2.speed_noise_radps=0.1``) or its index (``faults.0.loss=0.5``).  Values
    are TOML values; anything that does not parse as one is taken as a string.
    """
    out = copy.deepcopy(dict(data))
    for item in assignments:
        if "=" not in item:
            raise ConfigError("--set expects key=value, got %r" % (item,))
        path, _, text = item.partition("=")
        parts = [p.strip() for p in path.strip().split(".")]
        if not all(parts):
            raise ConfigError("--set %r: empty key in the path" % (item,))
        node: Any = out
        for depth, part in enumerate(parts[:-1]):
            where = ".".join(parts[: depth + 1])
            if isinstance(node, list):
                node = _pick(node, part, where)
            else:
                child = node.get(part)
                if child is None:
                    child = node[part] = {}
                if not isinstance(child, (dict, list)):
                    raise ConfigError("--set %r: %s is not a table" % (item, where))
                node = child
        last = parts[-1]
        if isinstance(node, list):
            raise ConfigError("--set %r: choose an element of %s by id or index" % (item, path))
        node[last] = _parse_value(text.strip())
    return out


def _pick(items: list, part: str, where: str) -> Any:
    for element in items:
        if isinstance(element, dict) and element.get("id") == part:
            return element
    if part.isdigit() and int(part) < len(items):
        return items[int(part)]
    raise ConfigError("--set: no element %r in %s (use a robot id or an index)" % (part, where))


def load_plant_file(path: str) -> PlantParams:
    """Plant parameters from a TOML file: top-level keys, or a ``[plant]`` table."""
    data = read_toml(path, "plant file")
    if set(data) == {"plant"}:
        data = _table(data["plant"], "[plant]")
    return PlantParams.from_mapping(data, where="plant file %s" % path)


def read_toml(path: str, what: str) -> dict[str, Any]:
    """The TOML file at ``path`` as a dict; ConfigError naming ``what`` if unreadable."""
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except OSError as exc:
        raise ConfigError("cannot read %s %s: %s" % (what, path, exc.strerror or exc)) from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("%s %s is not valid TOML: %s" % (what, path, exc)) from exc


def load_scenario(path: str, overrides: Sequence[str] = (), seed: int | None = None) -> Scenario:
    """Read, override (``--set``), re-seed (``--seed``) and validate a scenario file;
    ``path`` may also name a shipped scenario (:func:`sim.catalog.resolve`)."""
    path = resolve(path)
    data = read_toml(path, "scenario")
    data = apply_overrides(data, overrides)
    if seed is not None:
        data["seed"] = seed
    return parse_scenario(data, source=path)
