"""Scenario files: one TOML file describes a whole lockstep experiment.

The format is documented in ``docs/scenarios.md``.  :func:`load_scenario` reads a file,
applies ``--set key=value`` overrides and returns a validated, frozen :class:`Scenario`;
every unknown key, missing key or bad value raises :class:`~protocol.errors.ConfigError`
naming it (with its table, e.g. ``robots[1].pose`` or ``faults[0].loss``).

Top-level keys: ``name``, ``description``, ``duration_s``, ``seed`` and the tables
``[cluster]``, ``[[robots]]`` (each robot's plant keys, and its own agent keys as
``agent = {...}``), ``[controller]``, ``[reference]``, ``[plant]`` (plant
parameters shared by every robot), ``[agent]`` (agent config shared by every robot),
``[[disturbances]]`` and ``[[faults]]``.
"""

from __future__ import annotations

import copy
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from agents.config import AGENT_SCHEMA
from coordinator.cluster import ClusterDefinition, SingularConfigurationError, make_cluster_for
from coordinator.config import COORDINATOR_SCHEMA
from coordinator.controllers import make_controller
from coordinator.formation import LENGTH_NAMES, ScheduledChange, parse_schedule
from coordinator.reference import make_reference
from coordinator.safety import DEFAULT_BODY_RADIUS_M, SAFETY
from coordinator.world import World, check_starts, parse_world
from protocol.config import FLOAT, FLOATS, INT, STR, TABLE, TABLES, Field, Schema, parse_value
from protocol.errors import ConfigError
from protocol.faults import FAULT_SCHEMA, LINK_SCHEMA, LinkFaults
from protocol.keys import validate_id
from sim.catalog import resolve
from sim.disturbances import Disturbance
from sim.plant import PlantParams

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "AGENT_TABLE_SCHEMA",
    "CLUSTER_SCHEMA",
    "FAULT_WINDOW_SCHEMA",
    "ROBOT_SCHEMA",
    "SCENARIO_SCHEMA",
    "FaultWindow",
    "RobotSpec",
    "Scenario",
    "apply_overrides",
    "load_plant_file",
    "load_scenario",
    "parse_scenario",
    "read_toml",
]


def _valid_robot_id(value: str) -> str | None:
    try:
        validate_id(value)
    except ValueError as exc:
        return str(exc)
    return None


#: The scenario file's top level (the tables have their own schemas below).
SCENARIO_SCHEMA = Schema(
    "Scenario",
    [
        Field(
            "name",
            STR,
            None,
            "scenario name (default: the file name)",
            nullable=True,
            check=lambda v: None if v else "must be a non-empty string",
        ),
        Field("description", STR, "", "one paragraph saying what the scenario shows"),
        Field("duration_s", FLOAT, None, "simulated time", unit="s", greater_than=0.0),
        Field("seed", INT, 0, "seed of every random stream (--seed overrides)", minimum=0),
        Field("cluster", TABLE, {}, "the cluster and the coordinator's loop: [cluster]"),
        Field(
            "robots",
            TABLES,
            None,
            "the robots in cluster order: [[robots]]",
            min_length=2,
        ),
        Field("controller", TABLE, {}, "the controller's kind and gains: [controller]"),
        Field("reference", TABLE, None, "the desired cluster trajectory: [reference]"),
        Field("plant", TABLE, {}, "plant parameters shared by every robot: [plant]"),
        Field("agent", TABLE, {}, "agent config shared by every robot: [agent]"),
        Field("disturbances", TABLES, (), "pushes and holds: [[disturbances]]"),
        Field("faults", TABLES, (), "network fault windows: [[faults]]"),
        Field("safety", TABLE, {}, "the safety filter's settings: [safety]"),
        Field("obstacles", TABLES, (), "circle and convex-polygon obstacles: [[obstacles]]"),
        Field("arena", TABLE, {}, "the rectangle the robots stay inside: [arena]"),
        Field(
            "schedule",
            TABLES,
            (),
            "formation changes at given times: [[schedule]] (docs/formations.md)",
        ),
    ],
    title="the scenario",
)
#: ``[cluster]``: the coordinator config keys a scenario sets, as the coordinator declares them.
CLUSTER_SCHEMA = COORDINATOR_SCHEMA.select(
    "ClusterTable",
    (
        "kind",
        "control_period_s",
        "state_timeout_s",
        "cmd_ttl_s",
        "degraded_mode",
        "reform_after_s",
        "reform_over_s",
        "time_scaling",
        "delay_compensation",
    ),
    where="[cluster]",
)
#: ``[agent]``: the agent config keys a scenario may set (the rest belong to the runner).
AGENT_TABLE_SCHEMA = AGENT_SCHEMA.select(
    "AgentTable",
    [
        f
        for f in AGENT_SCHEMA.fields
        if f
        not in (
            "robot_id",
            "cluster",
            "router",
            "backend",
            "initial_pose",
            "lease_ms",
            "publish_truth",
        )
    ],
    where="[agent]",
)
#: ``[[robots]]``: an id and a pose, then any plant parameter for this robot only.
ROBOT_SCHEMA = Schema(
    "RobotTable",
    [
        Field("id", STR, None, "robot id (also its zenoh key segment)", check=_valid_robot_id),
        Field(
            "pose",
            FLOATS,
            None,
            "initial pose x, y, theta (REP-103)",
            unit="m, m, rad",
            length=3,
        ),
        Field(
            "body_radius_m",
            FLOAT,
            None,
            "radius of the disc round the axle that holds this robot (default: [agent]'s "
            "body_radius_m, the EV3 driving base's 0.10 m)",
            unit="m",
            greater_than=0.0,
            maximum=10.0,
            nullable=True,
        ),
        Field(
            "agent",
            TABLE,
            {},
            "agent config keys for this robot only, over [agent]'s (the keys of [agent], "
            "e.g. agent = { max_wheel_speed_radps = 9.0 }); its info reports them",
        ),
    ],
)
_ROBOT_ENTRY = ROBOT_SCHEMA.extend("RobotEntry", PlantParams.SCHEMA.fields.values())
#: ``[[faults]]``: the window, then the keys of the fault model (protocol.faults).
FAULT_WINDOW_SCHEMA = Schema(
    "FaultWindowTable",
    [
        Field("robot", STR, None, "id of the robot whose link the faults are on"),
        Field("start_s", FLOAT, None, "when the runner sends the faults", unit="s", minimum=0.0),
        Field(
            "end_s",
            FLOAT,
            None,
            "when the agent clears them (for_s = end_s - start_s)",
            unit="s",
        ),
    ],
)
_FAULT_ENTRY = FAULT_WINDOW_SCHEMA.extend(
    "FaultEntry",
    [LINK_SCHEMA.fields["direction"]] + list(FAULT_SCHEMA.fields.values()),
)


@dataclass(frozen=True)
class RobotSpec:
    """One robot: ``id``, initial ``pose`` (x_m, y_m, theta_rad), its ``plant`` parameters,
    ``body_radius_m`` (the disc round its axle that holds it, m) and ``agent``, the agent
    config keys of this robot only (validated; they override the scenario's ``[agent]``)."""

    id: str
    pose: tuple[float, float, float]
    plant: PlantParams
    body_radius_m: float = DEFAULT_BODY_RADIUS_M
    agent: Mapping[str, Any] = field(default_factory=dict)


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
    reform_after_s: float = 2.0
    reform_over_s: float = 0.0
    time_scaling: bool = True
    delay_compensation: bool = False
    description: str = ""
    source: str | None = None
    safety: Mapping[str, Any] = field(default_factory=dict)
    world: World = field(default_factory=World)
    schedule: tuple[ScheduledChange, ...] = ()

    @property
    def robot_ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.robots)

    @property
    def controller_kind(self) -> str:
        return str(self.controller.get("kind", "pd"))


# -- parsing -----------------------------------------------------------------------------------
def _unknown_robot(where: str, robot: str, ids: Sequence[str]) -> ConfigError:
    return ConfigError("%s.robot: unknown robot %r (robots: %s)" % (where, robot, ", ".join(ids)))


def parse_scenario(data: Mapping[str, Any], source: str | None = None) -> Scenario:
    """Validate a scenario mapping (as read from TOML) into a :class:`Scenario`.

    Every table is checked against its declaration (:data:`SCENARIO_SCHEMA`,
    :data:`CLUSTER_SCHEMA`, ``PlantParams.SCHEMA``, :data:`ROBOT_SCHEMA`,
    :data:`AGENT_TABLE_SCHEMA`, ``Disturbance.SCHEMA``, :data:`FAULT_WINDOW_SCHEMA` and the
    fault model's, the reference kinds' and the controller's); a ConfigError names the key
    and its table (``robots[1].mass_kg must be > 0, got -1.0``).
    """
    top = SCENARIO_SCHEMA.parse(data)
    name = top.name
    if name is None:
        name = os.path.splitext(os.path.basename(source))[0] if source else "scenario"

    cluster = CLUSTER_SCHEMA.parse(top.cluster)
    shared_plant = dict(top.plant)
    PlantParams.from_mapping(shared_plant, where="[plant]")
    agent = dict(top.agent)
    AGENT_TABLE_SCHEMA.parse(agent)
    robots = []
    for i, raw in enumerate(top.robots):
        where = "robots[%d]" % i
        entry = _ROBOT_ENTRY.parse(raw, where)
        plant_keys = {k: v for k, v in raw.items() if k not in ROBOT_SCHEMA.fields}
        plant = PlantParams.from_mapping({**shared_plant, **plant_keys}, where=where)
        own_agent = dict(entry.agent)
        radius_m = AGENT_TABLE_SCHEMA.parse(
            {**agent, **own_agent}, where="%s.agent" % where
        ).body_radius_m
        if entry.body_radius_m is not None:
            if "body_radius_m" in own_agent:
                raise ConfigError("%s: give body_radius_m or agent.body_radius_m, not both" % where)
            radius_m = entry.body_radius_m
        robots.append(
            RobotSpec(
                id=entry.id,
                pose=entry.pose,
                plant=plant,
                body_radius_m=radius_m,
                agent=own_agent,
            )
        )
    ids = [r.id for r in robots]
    if len(set(ids)) != len(ids):
        raise ConfigError("robot ids must be unique, got %s" % ", ".join(ids))

    controller = dict(top.controller)
    controller.setdefault("kind", "pd")
    reference = dict(top.reference)
    if "origin" in reference:  # the documented spelling of LineReference's origin_m
        if "origin_m" in reference:
            raise ConfigError("[reference]: give origin or origin_m, not both")
        reference["origin_m"] = reference.pop("origin")

    # build the cluster, controller and reference once, so their errors surface here
    cluster_def = make_cluster_for(cluster.kind, len(robots))
    try:
        make_controller(controller, cluster_def)
    except ConfigError as exc:
        raise ConfigError("[controller]: %s" % exc) from exc
    built = make_reference(reference, cluster_def.n_pose, where="[reference]")
    shape_names = cluster_def.names[3 : cluster_def.n_pose]
    for shape_name, value in zip(shape_names, built.evaluate(0.0)[0][3 : cluster_def.n_pose]):
        if shape_name in LENGTH_NAMES and not float(value) > 0.0:
            raise ConfigError(
                "[reference].shape: %s must be > 0 (a length, m), got %r"
                % (shape_name, float(value))
            )
    schedule = parse_schedule(
        top.schedule, cluster_def.names[: cluster_def.n_pose], cluster_def.n_pose
    )

    safety = dict(top.safety)
    settings = SAFETY.parse(safety)
    world = parse_world({"obstacles": top.obstacles, "arena": top.arena})
    if settings.enabled and controller.get("actuation", "velocity") == "torque":
        raise ConfigError(
            "[safety]: torque actuation cannot run with the safety filter on (it filters "
            "velocity commands): set [safety] enabled = false (docs/safety.md)"
        )
    check_starts(world, ids, [r.pose for r in robots], [r.body_radius_m for r in robots])
    check_regular_start(cluster_def, cluster.kind, robots)

    disturbances = []
    for i, raw in enumerate(top.disturbances):
        where = "disturbances[%d]" % i
        dist = Disturbance.from_mapping(raw, where)
        if dist.robot not in ids:
            raise _unknown_robot(where, dist.robot, ids)
        disturbances.append(dist)

    faults = []
    for i, raw in enumerate(top.faults):
        where = "faults[%d]" % i
        if "for_s" in raw:
            raise ConfigError("%s: for_s is set from start_s and end_s" % where)
        window = _FAULT_ENTRY.parse(raw, where)
        if window.robot not in ids:
            raise _unknown_robot(where, window.robot, ids)
        start, end = window.start_s, window.end_s
        if not end > start:
            raise ConfigError("%s: end_s must be > start_s" % where)
        wire = {k: v for k, v in raw.items() if k not in FAULT_WINDOW_SCHEMA.fields}
        wire["for_s"] = end - start
        try:
            LinkFaults.from_dict(wire)
        except ConfigError as exc:
            raise ConfigError("%s: %s" % (where, exc)) from exc
        faults.append(FaultWindow(robot=window.robot, start_s=start, end_s=end, faults=wire))
    by_robot: dict[str, list[FaultWindow]] = {}
    for fault_window in faults:
        by_robot.setdefault(fault_window.robot, []).append(fault_window)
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
        duration_s=top.duration_s,
        seed=top.seed,
        cluster_kind=cluster.kind,
        control_period_s=cluster.control_period_s,
        robots=tuple(robots),
        controller=controller,
        reference=reference,
        agent=agent,
        disturbances=tuple(disturbances),
        faults=tuple(faults),
        state_timeout_s=cluster.state_timeout_s,
        cmd_ttl_s=cluster.cmd_ttl_s,
        degraded_mode=cluster.degraded_mode,
        reform_after_s=cluster.reform_after_s,
        reform_over_s=cluster.reform_over_s,
        time_scaling=cluster.time_scaling,
        delay_compensation=cluster.delay_compensation,
        description=top.description,
        source=source,
        safety=safety,
        world=world,
        schedule=schedule,
    )


def check_regular_start(
    cluster_def: ClusterDefinition, kind: str, robots: Sequence[RobotSpec]
) -> None:
    """Refuse robots that start in a singular configuration of the cluster map
    (coincident robots, a collinear triangle): ConfigError naming the robots."""
    r = [value for spec in robots for value in spec.pose]
    try:
        cluster_def.forward(r)
    except SingularConfigurationError as exc:
        raise ConfigError(
            "robots %s start in a singular configuration of the %r cluster (%s): move "
            "them apart" % (", ".join(spec.id for spec in robots), kind, exc)
        ) from None


# -- overrides ---------------------------------------------------------------------------------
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
        node[last] = parse_value(text.strip())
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
        return PlantParams.from_mapping(data["plant"], where="plant file %s [plant]" % path)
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
    except UnicodeDecodeError as exc:
        raise ConfigError("%s %s is not UTF-8 text: %s" % (what, path, exc.reason)) from exc


def load_scenario(path: str, overrides: Sequence[str] = (), seed: int | None = None) -> Scenario:
    """Read, override (``--set``), re-seed (``--seed``) and validate a scenario file;
    ``path`` may also name a shipped scenario (:func:`sim.catalog.resolve`)."""
    path = resolve(path)
    data = read_toml(path, "scenario")
    data = apply_overrides(data, overrides)
    if seed is not None:
        data["seed"] = seed
    return parse_scenario(data, source=path)
