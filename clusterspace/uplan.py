"""What ``cluster up`` starts: robots, coordinator and agent settings, scheduled faults.

:func:`plan_from_robots` builds the embedded default for ``--robots N`` (the thesis's
two-robot line for N = 2; for N >= 3 an n-robot cluster that keeps the shape it starts
in and drives it along its start heading at 0.1 m/s); :func:`plan_from_scenario` maps a
scenario file (docs/scenarios.md) onto the live processes: robots and start poses,
cluster kind, controller and gains, line or constant reference, the ``[cluster]`` keys,
the ``[agent]`` table and per-robot ``[plant]`` parameters (simulated agents), and its
``[[faults]]`` as a schedule of ``fault`` frames sent while the cluster runs (time 0 is
the moment the coordinator first reports ``running``).  Disturbances exist only in the
lockstep simulator: a plan says so in ``notes`` instead of pretending to apply them.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

from coordinator.safety import DEFAULT_BODY_RADIUS_M
from protocol.errors import ConfigError


@dataclass(frozen=True)
class ScheduledFault:
    """Send ``spec`` (wire form, with ``for_s``) to ``robot`` at ``at_s`` after start."""

    at_s: float
    robot: str
    spec: dict


@dataclass
class UpPlan:
    """Everything ``cluster up`` needs to start: see the module docstring.

    ``robots`` ``[(id, (x_m, y_m, theta_rad))]``; ``coordinator_set``/``agent_set``
    ``KEY=VALUE`` strings (config layer ``--set``); ``robot_set`` per-robot extra
    settings; ``faults`` the schedule; ``duration_s`` None = until Ctrl-C.
    """

    robots: list
    coordinator_set: list = field(default_factory=list)
    agent_set: list = field(default_factory=list)
    robot_set: dict = field(default_factory=dict)
    faults: list = field(default_factory=list)
    duration_s: float | None = None
    notes: list = field(default_factory=list)


def toml_value(value) -> str:
    """``value`` (number, bool, str, list, dict) as a TOML inline value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            raise ConfigError("%r cannot be written as a TOML value" % (value,))
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join("%s = %s" % (k, toml_value(v)) for k, v in value.items()) + "}"
    raise ConfigError("%r cannot be written as a TOML value" % (value,))


def write_world_file(world, path: str) -> None:
    """Write ``world`` (a :class:`coordinator.world.World`) as a world file at ``path``."""
    lines = []
    for item in list(world.circles) + list(world.polygons):
        lines.append("[[obstacles]]")
        if hasattr(item, "radius_m"):
            lines.append('kind = "circle"')
            lines.append("center = %s" % toml_value([float(v) for v in item.center_m]))
            lines.append("radius_m = %r" % float(item.radius_m))
        else:
            lines.append('kind = "polygon"')
            points = [[float(x), float(y)] for x, y in item.points_m]
            lines.append("points = %s" % toml_value(points))
    if world.arena is not None:
        lines.append("[arena]")
        lines.append("bounds = %s" % toml_value([float(v) for v in world.arena]))
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def _set(key, value) -> str:
    if isinstance(value, (list, tuple)):
        return "%s=%s" % (key, ",".join(repr(float(v)) for v in value))
    if isinstance(value, bool):
        return "%s=%s" % (key, "true" if value else "false")
    return "%s=%s" % (key, value)


def plan_from_robots(n_robots: int, controller: str | None = None) -> UpPlan:
    """The embedded default for ``n_robots`` simulated robots (ConfigError if < 2)."""
    from clusterspace.up import default_poses

    if n_robots < 2:
        raise ConfigError("--robots: a cluster needs at least two robots, got %d" % n_robots)
    poses = default_poses(n_robots)
    robots = [("r%d" % (i + 1), pose) for i, pose in enumerate(poses)]
    coordinator_set = []
    if n_robots >= 3:
        import numpy as np

        from coordinator.cluster import make_cluster_for

        cluster = make_cluster_for("n", n_robots)
        c = cluster.forward(np.array([v for _, pose in robots for v in pose]))
        heading = float(c[2])
        coordinator_set += [
            "kind=n",
            _set("reference_origin_m", (float(c[0]), float(c[1]))),
            _set("reference_heading_rad", heading),
            _set("reference_velocity_mps", (0.1 * math.cos(heading), 0.1 * math.sin(heading))),
            _set("reference_shape", [float(v) for v in c[3 : cluster.n_pose]]),
        ]
    if controller:
        coordinator_set.append("controller=" + controller)
    return UpPlan(robots=robots, coordinator_set=coordinator_set)


def plan_from_scenario(
    path: str, overrides=(), controller: str | None = None, plant_dir: str | None = None
) -> UpPlan:
    """The live counterpart of the scenario file at ``path`` (ConfigError if it uses what
    the live processes cannot do: another reference than line/constant, torque
    actuation).  Per-robot plant parameters are written as plant files into
    ``plant_dir`` (needed when a robot's plant differs from the defaults)."""
    from sim.plant import PlantParams
    from sim.scenario import load_scenario

    scenario = load_scenario(path, overrides=overrides)
    robots = [(spec.id, tuple(spec.pose)) for spec in scenario.robots]
    spec = dict(scenario.controller)
    kind = controller or spec.pop("kind")
    if controller:
        spec.pop("kind", None)
    if spec.get("actuation", "velocity") != "velocity":
        raise ConfigError(
            "%s: [controller].actuation = %r: live agents are driven in "
            "velocity; torque actuation exists only in `cluster sim run`"
            % (path, spec["actuation"])
        )
    coordinator_set = [
        "kind=" + scenario.cluster_kind,
        "controller=" + kind,
        _set("control_period_s", scenario.control_period_s),
        _set("state_timeout_s", scenario.state_timeout_s),
        _set("cmd_ttl_s", scenario.cmd_ttl_s),
        "degraded_mode=" + scenario.degraded_mode,
        _set("reform_after_s", scenario.reform_after_s),
        _set("reform_over_s", scenario.reform_over_s),
        _set("time_scaling", scenario.time_scaling),
        _set("delay_compensation", scenario.delay_compensation),
    ]
    if spec and not controller:
        coordinator_set += ["controller.%s=%s" % (k, toml_value(v)) for k, v in spec.items()]
    from coordinator.cluster import make_cluster_for
    from coordinator.reference import ConstantReference, LineReference, make_reference

    n_pose = make_cluster_for(scenario.cluster_kind, len(robots)).n_pose
    reference = make_reference(dict(scenario.reference), n_pose)
    if isinstance(reference, LineReference):
        coordinator_set += [
            "reference_kind=line",
            _set("reference_origin_m", reference.origin_m),
            _set("reference_velocity_mps", reference.velocity_mps),
            _set("reference_shape", reference.shape),
        ]
        if reference.heading_rad == "path":
            coordinator_set.append("reference_heading_follows_path=true")
        else:
            coordinator_set.append(_set("reference_heading_rad", reference.heading_value_rad))
    elif isinstance(reference, ConstantReference):
        pose = list(reference.pose)
        coordinator_set += [
            "reference_kind=constant",
            _set("reference_origin_m", pose[:2]),
            _set("reference_heading_rad", pose[2]),
            _set("reference_shape", pose[3:]),
        ]
    else:
        raise ConfigError(
            "%s: [reference].kind = %r: the live coordinator follows line and "
            "constant references (the others run in `cluster sim run`)"
            % (path, scenario.reference.get("kind"))
        )
    coordinator_set += ["safety.%s=%s" % (k, toml_value(v)) for k, v in scenario.safety.items()]
    agent_set = ["%s=%s" % (k, toml_value(v)) for k, v in scenario.agent.items()]
    robot_set: dict[str, list[str]] = {}
    if not scenario.world.empty:
        if plant_dir is None:
            raise ConfigError(
                "%s has obstacles or an arena: a folder for its world file is needed" % path
            )
        os.makedirs(plant_dir, exist_ok=True)
        world_path = os.path.join(plant_dir, "world.toml")
        write_world_file(scenario.world, world_path)
        coordinator_set.append("world_file=" + world_path)
    shared_radius_m = scenario.agent.get("body_radius_m")
    for spec_robot in scenario.robots:
        if (
            spec_robot.body_radius_m != shared_radius_m
            and spec_robot.body_radius_m != DEFAULT_BODY_RADIUS_M
        ):
            robot_set.setdefault(spec_robot.id, []).append(
                _set("body_radius_m", spec_robot.body_radius_m)
            )
        for key, value in spec_robot.agent.items():  # its own agent keys ([[robots]] agent)
            if key != "body_radius_m":  # (in spec_robot.body_radius_m, above)
                robot_set.setdefault(spec_robot.id, []).append("%s=%s" % (key, toml_value(value)))
    default_plant = PlantParams()
    for spec_robot in scenario.robots:
        if spec_robot.plant != default_plant:
            if plant_dir is None:
                raise ConfigError(
                    "robot %s has its own plant: a folder for its plant file "
                    "is needed" % spec_robot.id
                )
            os.makedirs(plant_dir, exist_ok=True)
            plant_path = os.path.join(plant_dir, "plant-%s.toml" % spec_robot.id)
            with open(plant_path, "w") as fh:
                for key in PlantParams.keys():
                    fh.write("%s = %s\n" % (key, toml_value(getattr(spec_robot.plant, key))))
            robot_set.setdefault(spec_robot.id, []).append("plant_file=" + plant_path)
    faults = [
        ScheduledFault(w.start_s, w.robot, dict(w.faults, for_s=round(w.end_s - w.start_s, 9)))
        for w in sorted(scenario.faults, key=lambda w: w.start_s)
    ]
    notes = []
    if scenario.disturbances:
        notes.append(
            "%d disturbance(s) of %s are not applied: pushes and holds exist only "
            "in the lockstep simulator (cluster sim run)" % (len(scenario.disturbances), path)
        )
    return UpPlan(
        robots=robots,
        coordinator_set=coordinator_set,
        agent_set=agent_set,
        robot_set=robot_set,
        faults=faults,
        duration_s=scenario.duration_s,
        notes=notes,
    )
