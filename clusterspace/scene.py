"""What Foxglove draws of a cluster: the ``/scene`` and ``/tf`` messages, built from the
coordinator's ``status`` and the robots' ``state`` frames (docs/architecture.md §20).

Pure: time is an argument (``t_s``, seconds, float), nothing is read or sent; the messages
are the ``foxglove-sdk``'s own schema classes (:mod:`foxglove.messages`), which a caller
logs to a channel, serves over the Foxglove WebSocket protocol or writes to MCAP; each
encodes itself as protobuf (``msg.encode()``, schema ``type(msg).get_schema()``).

* :func:`scene_update` -- a ``foxglove.SceneUpdate``: one entity per robot (id = the robot
  id, frame ``world``: a body disc and a heading arrow, coloured by its condition, see
  :func:`robot_condition`), its ground truth when simulated (faint, ``truth/<id>``), its
  path over the last :data:`TRAIL_WINDOW_S` (``trail/<id>``, from a :class:`Trails`), the
  formation reference (``reference/cluster``: the cluster centre and heading the coordinator
  steers to) with each robot's target place (``target/<id>``, when the cluster kind can
  be told from the status's names), the obstacles (``obstacle/<name>``) and the arena
  (``world/arena``) of a world.  Every entity but a robot has a ``/`` in its id, which no
  robot id has, so none can clash with a robot.  Each update deletes every entity it does
  not carry (one ``ALL`` deletion stamped with the update's time), so a robot that goes
  away goes away.
* :func:`frame_transforms` -- a ``foxglove.FrameTransforms``: ``world`` -> each robot
  (child frame = the robot id), ``world`` -> ``cluster`` (the measured cluster centre and
  heading).

Frames and units: SI, REP-103 (x forward, y left, z up, yaw counter-clockwise); a pose
``(x_m, y_m, theta_rad)`` becomes a position at z = 0 and a rotation of ``theta_rad``
about z.  A robot with no pose yet is left out (never drawn at the origin).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)

from coordinator.cluster import (
    ClusterDefinition,
    NRobotCluster,
    SingularConfigurationError,
    ThreeRobotCluster,
    TwoRobotCluster,
)
from coordinator.safety import DEFAULT_BODY_RADIUS_M
from coordinator.world import World
from protocol.messages import FLAG_WATCHDOG, STATUS_SUMMARY_KEY, Status

__all__ = [
    "CLUSTER_FRAME",
    "COLORS",
    "CONDITIONS",
    "TRAIL_INTERVAL_S",
    "TRAIL_WINDOW_S",
    "WORLD_FRAME",
    "Trails",
    "cluster_for_names",
    "formation_targets",
    "frame_transforms",
    "robot_condition",
    "robot_poses",
    "scene_update",
    "timestamp",
    "yaw_quaternion",
]

#: the fixed frame every entity is drawn in
WORLD_FRAME = "world"
#: the frame of the measured cluster (origin at the cluster centre, +x along ``Q_c``)
CLUSTER_FRAME = "cluster"
#: how far back a robot's path is drawn, s
TRAIL_WINDOW_S = 20.0
#: poses kept per robot at most: the bound whatever the state rate and interval
TRAIL_MAX_POINTS = 2000
#: a path keeps a pose per this interval (and always the newest), s: 200 poses per 20 s
#: path, so 100 robots' paths are 20000 points per scene (a 40 Hz path, every pose kept,
#: made the scene of 100 robots 1.7 MB and 78 ms to build and encode)
TRAIL_INTERVAL_S = 0.1
#: a robot's body: a disc of its radius (default :data:`DEFAULT_BODY_RADIUS_M`) this high, m
BODY_HEIGHT_M = 0.04
#: the line width of paths and outlines, m
LINE_WIDTH_M = 0.01
#: a robot's condition -> its colour (r, g, b, a in [0, 1])
COLORS = {
    "ok": (0.13, 0.70, 0.30, 1.0),  # green
    "watchdog": (1.0, 0.55, 0.0, 1.0),  # orange
    "fault": (0.85, 0.10, 0.10, 1.0),  # red
    "missing": (0.55, 0.55, 0.55, 1.0),  # grey
}
#: the conditions of :func:`robot_condition`, in the order they are judged after missing
CONDITIONS = ("ok", "watchdog", "fault", "missing")
#: ground truth, the trails and the target places are drawn with these alphas
TRUTH_ALPHA = 0.3
TRAIL_ALPHA = 0.5
#: the formation reference's colour (blue), its target places are this too
REFERENCE_COLOR = (0.15, 0.40, 0.95, 0.8)
OBSTACLE_COLOR = (0.35, 0.25, 0.20, 0.8)
ARENA_COLOR = (0.2, 0.2, 0.2, 1.0)
#: height of a circle obstacle's cylinder, m
OBSTACLE_HEIGHT_M = 0.1
#: status modes in which the coordinator computed no cluster values and no reference
#: (it sends zeros then: coordinator/status.py ``cluster_figures``)
NO_FIGURES_MODES = ("waiting", "stopped")
#: the mode in which it computed the reference but not the cluster values
NO_CLUSTER_MODES = ("singular",)


def timestamp(t_s: float) -> Timestamp:
    """The foxglove ``Timestamp`` of ``t_s`` (s, finite, >= 0): whole seconds and
    nanoseconds (rounded).  Raises ValueError for a negative or non-finite time."""
    t_s = float(t_s)
    if not (math.isfinite(t_s) and t_s >= 0.0):
        raise ValueError("t_s must be a finite time >= 0 s, got %r" % t_s)
    sec = int(math.floor(t_s))
    nsec = int(round((t_s - sec) * 1e9))
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return Timestamp(sec, nsec)


def yaw_quaternion(theta_rad: float) -> Quaternion:
    """The rotation by ``theta_rad`` (rad, counter-clockwise) about z as a unit quaternion
    ``(x, y, z, w) = (0, 0, sin(theta/2), cos(theta/2))``."""
    half = 0.5 * float(theta_rad)
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def _color(rgba: Sequence[float], alpha: float | None = None) -> Color:
    r, g, b, a = rgba
    return Color(r=r, g=g, b=b, a=a if alpha is None else alpha)


def _pose(x_m: float, y_m: float, z_m: float = 0.0, theta_rad: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x_m, y=y_m, z=z_m), orientation=yaw_quaternion(theta_rad))


def _triple(value: Any) -> tuple[float, float, float] | None:
    """``value`` as a pose ``(x_m, y_m, theta_rad)`` if it is three finite numbers."""
    if value is None or isinstance(value, (str, bytes)):
        return None
    try:
        items = list(value)
    except TypeError:
        return None
    if len(items) != 3:
        return None
    out = []
    for v in items:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return None
        out.append(float(v))
    return out[0], out[1], out[2]


def _entries(status: Status | None) -> dict[str, Mapping[str, Any]]:
    """The status's robot entries by id (the summary entry of a big cluster left out)."""
    if status is None:
        return {}
    return {
        rid: entry
        for rid, entry in status.robots.items()
        if rid != STATUS_SUMMARY_KEY and isinstance(entry, Mapping)
    }


def _robot_ids(robots: Mapping[str, Any], entries: Mapping[str, Any]) -> list[str]:
    """The robots to draw: the status's order first, then those only ``robots`` has."""
    ids = list(entries)
    ids += [rid for rid in robots if rid not in entries]
    return ids


def robot_poses(
    robots: Mapping[str, Any], status: Status | None
) -> dict[str, tuple[float, float, float]]:
    """Each robot's pose ``(x_m, y_m, theta_rad)`` in the world frame: the ``pose`` of its
    newest state in ``robots`` (robot id -> :class:`~protocol.messages.State`, or None for
    none yet), else the ``pose`` of its ``status`` entry; a robot with neither is left out.
    Order: the status's, then the robots only ``robots`` names."""
    entries = _entries(status)
    out = {}
    for rid in _robot_ids(robots, entries):
        state = robots.get(rid)
        pose = _triple(getattr(state, "pose", None)) if state is not None else None
        if pose is None:
            pose = _triple(entries.get(rid, {}).get("pose"))
        if pose is not None:
            out[rid] = pose
    return out


def robot_condition(entry: Mapping[str, Any] | None, state: Any = None) -> str:
    """What colour a robot is drawn in, one of :data:`CONDITIONS`:

    * ``missing`` -- its status ``entry`` says it is not ``present`` (no liveliness
      token), or it is present but not ``ok`` for no reason its flags give (its states
      are not fresh);
    * ``fault`` -- a ``"fault"`` flag, or the entry's ``fault`` text is not empty;
    * ``watchdog`` -- a ``"watchdog"`` flag;
    * ``ok`` -- otherwise: the entry says ``ok`` (or there is no entry: no coordinator
      judges the robot, its own flags alone tell).

    The flags are the entry's ``flags`` when it has them, else the ``state``'s (its
    newest :class:`~protocol.messages.State`); ``ok`` and ``present`` are the entry's
    (docs/protocol.md, ``status``)."""
    entry = entry or {}
    flags = entry.get("flags")
    if not isinstance(flags, (list, tuple)):
        flags = list(getattr(state, "flags", None) or ())
    if entry.get("present") is False:
        return "missing"
    fault_text = entry.get("fault")
    if "fault" in flags or (isinstance(fault_text, str) and fault_text):
        return "fault"
    if FLAG_WATCHDOG in flags:
        return "watchdog"
    if entry and entry.get("ok") is False:
        return "missing"
    return "ok"


class Trails:
    """Each robot's recent path: the poses of the last ``window_s`` (s, default
    :data:`TRAIL_WINDOW_S`), one per ``interval_s`` (s, default :data:`TRAIL_INTERVAL_S`;
    0: every pose) and always the newest, at most ``max_points`` per robot (a bounded
    deque; the oldest go first).  Time ``t_s`` is the caller's clock (s), the one it
    stamps scenes with."""

    def __init__(
        self,
        window_s: float = TRAIL_WINDOW_S,
        max_points: int = TRAIL_MAX_POINTS,
        interval_s: float = TRAIL_INTERVAL_S,
    ):
        window_s = float(window_s)
        if not (math.isfinite(window_s) and window_s > 0.0):
            raise ValueError("window_s must be a finite time > 0 s, got %r" % window_s)
        if isinstance(max_points, bool) or not isinstance(max_points, int) or max_points < 2:
            raise ValueError("max_points must be an integer >= 2, got %r" % (max_points,))
        interval_s = float(interval_s)
        if not (math.isfinite(interval_s) and 0.0 <= interval_s < window_s):
            raise ValueError("interval_s must be a time in [0, window_s) s, got %r" % interval_s)
        self.window_s = window_s
        self.max_points = max_points
        self.interval_s = interval_s
        self._paths: dict[str, deque[tuple[float, float, float, float]]] = {}

    def add(self, t_s: float, robot_id: str, pose: Iterable[float]) -> None:
        """Add ``robot_id``'s ``pose`` ``(x_m, y_m, theta_rad)`` at ``t_s`` (s) as its
        newest and drop its poses older than ``t_s - window_s``.  The newest pose so far is
        replaced by it, not kept, while that pose is less than ``interval_s`` after the
        one before it (so the kept poses are ``interval_s`` apart, the newest ahead).
        A time before the robot's newest one (a replay that went back, a restarted clock)
        starts its path afresh.  A pose that is not three finite numbers raises
        ValueError."""
        p = _triple(pose)
        if p is None:
            raise ValueError(
                "pose must be 3 finite numbers (x_m, y_m, theta_rad), got %r" % (pose,)
            )
        t_s = float(t_s)
        path = self._paths.get(robot_id)
        if path is None:
            path = self._paths[robot_id] = deque(maxlen=self.max_points)
        elif path and t_s < path[-1][0]:
            path.clear()
        point = (t_s, p[0], p[1], p[2])
        if len(path) >= 2 and path[-1][0] - path[-2][0] < self.interval_s - 1e-9:
            path[-1] = point
        else:
            path.append(point)
        self._prune(path, t_s)

    def _prune(self, path: deque[tuple[float, float, float, float]], now_s: float) -> None:
        oldest = now_s - self.window_s
        while path and path[0][0] < oldest:
            path.popleft()

    def robot_ids(self) -> list[str]:
        """The robots with a path, in the order they were first added."""
        return [rid for rid, path in self._paths.items() if path]

    def points(self, robot_id: str, now_s: float | None = None) -> list[tuple[float, ...]]:
        """``robot_id``'s path as ``(t_s, x_m, y_m, theta_rad)`` tuples, oldest first:
        those within ``window_s`` of ``now_s`` (s; None: of its newest pose)."""
        path = self._paths.get(robot_id)
        if not path:
            return []
        oldest = (path[-1][0] if now_s is None else float(now_s)) - self.window_s
        return [p for p in path if p[0] >= oldest]


def cluster_for_names(names: Sequence[str]) -> ClusterDefinition | None:
    """The cluster definition whose pose and shape variables are ``names`` (a status's
    ``names``: ``cluster.names[:n_pose]``): two, three or n robots; None when the names are
    none of them (another kind, or a big n cluster's truncated list)."""
    names = tuple(names)
    if names == TwoRobotCluster.names[: TwoRobotCluster.n_pose]:
        return TwoRobotCluster()
    if names == ThreeRobotCluster.names[: ThreeRobotCluster.n_pose]:
        return ThreeRobotCluster()
    if len(names) >= 4 and len(names) % 2 == 0 and names[:4] == ("x_c", "y_c", "Q_c", "u2"):
        cluster = NRobotCluster(len(names) // 2)
        if names == cluster.names[: cluster.n_pose]:
            return cluster
    return None


def _figures(status: Status | None, which: str) -> dict[str, float]:
    """The status's ``cluster`` or ``reference`` values by name; {} when its mode says
    the coordinator computed none (it sends zeros then)."""
    if status is None or status.mode in NO_FIGURES_MODES:
        return {}
    if which == "cluster" and status.mode in NO_CLUSTER_MODES:
        return {}
    values = status.cluster if which == "cluster" else status.reference
    return dict(zip(status.names, (float(v) for v in values)))


def _centre(figures: Mapping[str, float]) -> tuple[float, float, float] | None:
    """``(x_c, y_c, Q_c)`` (m, m, rad) of named cluster figures, None without them."""
    try:
        return figures["x_c"], figures["y_c"], figures["Q_c"]
    except KeyError:
        return None


def formation_targets(
    status: Status | None, members: Sequence[str] | None = None
) -> dict[str, tuple[float, float]]:
    """Each formation robot's target place ``(x_m, y_m)``: the inverse cluster map
    (:mod:`coordinator.cluster`) of the status's ``reference``.

    ``members``: the formation's robots in slot order (a ``formation_reply``'s
    ``members``); None: the status's robots whose ``member`` is not false, in the
    status's order (the cluster's order, as long as no re-forming reassigned the slots).
    {} -- no targets -- when the cluster kind cannot be told from the status's ``names``,
    the number of members does not fit it, a big cluster's status does not list every
    robot in order (its summary entry is there and no ``members`` given), the mode says
    there is no reference, or the reference is singular."""
    if status is None or status.mode in NO_FIGURES_MODES:
        return {}
    cluster = cluster_for_names(status.names)
    if cluster is None:
        return {}
    if members is None:
        if STATUS_SUMMARY_KEY in status.robots:
            return {}
        entries = _entries(status)
        members = [rid for rid, e in entries.items() if e.get("member", True) is not False]
    members = list(members)
    if len(members) != cluster.n_robots:
        return {}
    c = [float(v) for v in status.reference] + [0.0] * cluster.n_robots  # (headings)
    try:
        r = cluster.inverse(c)
    except SingularConfigurationError:
        return {}
    return {rid: (float(r[3 * k]), float(r[3 * k + 1])) for k, rid in enumerate(members)}


def _robot_entity(
    ts: Timestamp,
    entity_id: str,
    pose: tuple[float, float, float],
    radius_m: float,
    rgba: Sequence[float],
    metadata: Sequence[tuple[str, str]],
    label: str | None,
) -> SceneEntity:
    x, y, theta = pose
    color = _color(rgba)
    texts = []
    if label is not None:
        texts.append(
            TextPrimitive(
                pose=_pose(x, y, BODY_HEIGHT_M + 0.05),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=_color(rgba, 1.0),
                text=label,
            )
        )
    return _entity(
        ts,
        entity_id,
        metadata,
        cylinders=[
            CylinderPrimitive(
                pose=_pose(x, y, 0.5 * BODY_HEIGHT_M, theta),
                size=Vector3(x=2.0 * radius_m, y=2.0 * radius_m, z=BODY_HEIGHT_M),
                bottom_scale=1.0,
                top_scale=1.0,
                color=color,
            )
        ],
        arrows=[
            ArrowPrimitive(
                pose=_pose(x, y, BODY_HEIGHT_M, theta),
                shaft_length=1.2 * radius_m,
                shaft_diameter=0.2 * radius_m,
                head_length=0.5 * radius_m,
                head_diameter=0.5 * radius_m,
                color=_color((1.0, 1.0, 1.0, rgba[3])),
            )
        ],
        texts=texts,
    )


def _ring(x_m: float, y_m: float, radius_m: float, n: int = 32) -> list[Point3]:
    return [
        Point3(
            x=x_m + radius_m * math.cos(2.0 * math.pi * k / n),
            y=y_m + radius_m * math.sin(2.0 * math.pi * k / n),
            z=0.0,
        )
        for k in range(n)
    ]


def _line(points: list[Point3], rgba: Sequence[float], loop: bool = False) -> LinePrimitive:
    return LinePrimitive(
        type=LinePrimitiveLineType.LineLoop if loop else LinePrimitiveLineType.LineStrip,
        pose=_pose(0.0, 0.0),
        thickness=LINE_WIDTH_M,
        scale_invariant=False,
        points=points,
        color=_color(rgba),
    )


def _entity(ts: Timestamp, entity_id: str, metadata, **primitives) -> SceneEntity:
    """A ``SceneEntity`` ``entity_id`` in the world frame at ``ts`` with ``metadata`` (pairs
    of str) and its primitives (``cylinders=[...]``, ``lines=[...]``, ...)."""
    return SceneEntity(
        timestamp=ts,
        frame_id=WORLD_FRAME,
        id=entity_id,
        metadata=[KeyValuePair(key=k, value=v) for k, v in metadata],
        **primitives,
    )


def _world_entities(ts: Timestamp, world: World) -> list[SceneEntity]:
    out = []
    for circle in world.circles:
        cx, cy = circle.center_m
        out.append(
            _entity(
                ts,
                "obstacle/" + circle.name,
                [("kind", "obstacle")],
                cylinders=[
                    CylinderPrimitive(
                        pose=_pose(cx, cy, 0.5 * OBSTACLE_HEIGHT_M),
                        size=Vector3(
                            x=2.0 * circle.radius_m, y=2.0 * circle.radius_m, z=OBSTACLE_HEIGHT_M
                        ),
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=_color(OBSTACLE_COLOR),
                    )
                ],
            )
        )
    for polygon in world.polygons:
        corners = [Point3(x=x, y=y, z=0.0) for x, y in polygon.points_m]
        fan = []  # (convex: a fan from the first corner covers it)
        for k in range(1, len(corners) - 1):
            fan += [corners[0], corners[k], corners[k + 1]]
        out.append(
            _entity(
                ts,
                "obstacle/" + polygon.name,
                [("kind", "obstacle")],
                triangles=[
                    TriangleListPrimitive(
                        pose=_pose(0.0, 0.0), points=fan, color=_color(OBSTACLE_COLOR)
                    )
                ],
                lines=[_line(corners, OBSTACLE_COLOR, loop=True)],
            )
        )
    if world.arena is not None:
        a = world.arena
        corners = [
            Point3(x=a.x_min_m, y=a.y_min_m, z=0.0),
            Point3(x=a.x_max_m, y=a.y_min_m, z=0.0),
            Point3(x=a.x_max_m, y=a.y_max_m, z=0.0),
            Point3(x=a.x_min_m, y=a.y_max_m, z=0.0),
        ]
        out.append(
            _entity(
                ts,
                "world/arena",
                [("kind", "arena")],
                lines=[_line(corners, ARENA_COLOR, loop=True)],
            )
        )
    return out


def scene_update(
    t_s: float,
    robots: Mapping[str, Any],
    status: Status | None,
    trails: Trails | None,
    world: World | None = None,
    *,
    body_radius_m: Mapping[str, float] | None = None,
    truths: Mapping[str, Any] | None = None,
    members: Sequence[str] | None = None,
) -> SceneUpdate:
    """The ``foxglove.SceneUpdate`` of the cluster at ``t_s`` (s; every entity's
    timestamp), in the ``world`` frame.

    * ``robots``: robot id -> its newest :class:`~protocol.messages.State` (or None);
      ``status``: the coordinator's newest :class:`~protocol.messages.Status` (or None).
      A robot is drawn at :func:`robot_poses`'s pose, coloured by :func:`robot_condition`
      (entity id = the robot id, metadata ``condition``, ``flags``, ``ok``, ``present``,
      ``safety``, ``member``): a disc of ``body_radius_m[id]`` (m; default
      :data:`DEFAULT_BODY_RADIUS_M`, as the safety filter assumes) and a heading arrow.
    * Ground truth (``truth/<id>``, alpha :data:`TRUTH_ALPHA`): the pose of ``truths[id]``
      (a ``State`` from the ``truth`` key) or else the entry's ``truth``.
    * Paths (``trail/<id>``): a line strip of ``trails``'s poses within its window of
      ``t_s``, for every robot with two or more.
    * The formation reference (``reference/cluster``): a sphere at ``(x_c, y_c)`` of the status's
      ``reference`` and an arrow along ``Q_c``; the target places (``target/<id>``, rings
      of the body radius) of :func:`formation_targets` (``members`` passed on).
    * ``world``: its circles (cylinders), convex polygons (filled, outlined) and arena
      (outline).

    The update first deletes every entity published before ``t_s`` on its channel, so it
    is the whole scene."""
    ts = timestamp(t_s)
    radii = body_radius_m or {}
    entries = _entries(status)
    poses = robot_poses(robots, status)
    conditions = {
        rid: robot_condition(entries.get(rid), robots.get(rid))
        for rid in _robot_ids(robots, entries)
    }
    entities: list[SceneEntity] = []
    for rid, pose in poses.items():
        entry = entries.get(rid, {})
        condition = conditions[rid]
        flags = entry.get("flags")
        if not isinstance(flags, (list, tuple)):
            flags = list(getattr(robots.get(rid), "flags", None) or ())
        metadata = [
            ("kind", "robot"),
            ("condition", condition),
            ("flags", ",".join(str(f) for f in flags)),
        ]
        for key in ("ok", "present", "safety", "member"):
            if key in entry:
                metadata.append((key, str(entry[key]).lower()))
        radius = float(radii.get(rid) or DEFAULT_BODY_RADIUS_M)
        entities.append(
            _robot_entity(ts, rid, pose, radius, COLORS[condition], metadata, label=rid)
        )
    truth_states = truths or {}
    for rid in _robot_ids(truth_states, entries):
        truth = _triple(getattr(truth_states.get(rid), "pose", None))
        if truth is None:
            truth = _triple(entries.get(rid, {}).get("truth"))
        if truth is None:
            continue
        rgba = COLORS[conditions.get(rid, "ok")][:3] + (TRUTH_ALPHA,)
        radius = float(radii.get(rid) or DEFAULT_BODY_RADIUS_M)
        entities.append(
            _robot_entity(ts, "truth/" + rid, truth, radius, rgba, [("kind", "truth")], label=None)
        )
    if trails is not None:
        for rid in trails.robot_ids():
            path = trails.points(rid, t_s)
            if len(path) < 2:
                continue
            rgba = COLORS[conditions.get(rid, "missing")][:3] + (TRAIL_ALPHA,)
            points = [Point3(x=p[1], y=p[2], z=0.0) for p in path]
            entities.append(
                _entity(
                    ts,
                    "trail/" + rid,
                    [("kind", "trail")],
                    lines=[_line(points, rgba)],
                )
            )
    centre = _centre(_figures(status, "reference"))
    if centre is not None:
        x_c, y_c, q_c = centre
        entities.append(
            _entity(
                ts,
                "reference/cluster",
                [("kind", "reference")],
                spheres=[
                    SpherePrimitive(
                        pose=_pose(x_c, y_c, 0.0, q_c),
                        size=Vector3(x=0.05, y=0.05, z=0.05),
                        color=_color(REFERENCE_COLOR),
                    )
                ],
                arrows=[
                    ArrowPrimitive(
                        pose=_pose(x_c, y_c, 0.0, q_c),
                        shaft_length=0.2,
                        shaft_diameter=0.015,
                        head_length=0.06,
                        head_diameter=0.04,
                        color=_color(REFERENCE_COLOR),
                    )
                ],
            )
        )
    for rid, (x, y) in formation_targets(status, members).items():
        radius = float(radii.get(rid) or DEFAULT_BODY_RADIUS_M)
        entities.append(
            _entity(
                ts,
                "target/" + rid,
                [("kind", "target"), ("x_m", repr(x)), ("y_m", repr(y))],
                lines=[_line(_ring(x, y, radius), REFERENCE_COLOR, loop=True)],
            )
        )
    if world is not None:
        entities.extend(_world_entities(ts, world))
    deletion = SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All)
    return SceneUpdate(deletions=[deletion], entities=entities)


def frame_transforms(
    t_s: float, robots: Mapping[str, Any], status: Status | None
) -> FrameTransforms:
    """The ``foxglove.FrameTransforms`` at ``t_s`` (s): ``world`` -> each robot with a
    pose (child frame = the robot id; translation ``(x_m, y_m, 0)``, rotation
    ``theta_rad`` about z; :func:`robot_poses`), and ``world`` -> ``cluster`` at the
    status's measured ``cluster`` values ``(x_c, y_c)`` rotated by ``Q_c`` -- left out when
    the status has none (no status, no such names, or a mode in which the coordinator
    computed none)."""
    ts = timestamp(t_s)
    transforms = [
        FrameTransform(
            timestamp=ts,
            parent_frame_id=WORLD_FRAME,
            child_frame_id=rid,
            translation=Vector3(x=x, y=y, z=0.0),
            rotation=yaw_quaternion(theta),
        )
        for rid, (x, y, theta) in robot_poses(robots, status).items()
    ]
    centre = _centre(_figures(status, "cluster"))
    if centre is not None:
        x_c, y_c, q_c = centre
        transforms.append(
            FrameTransform(
                timestamp=ts,
                parent_frame_id=WORLD_FRAME,
                child_frame_id=CLUSTER_FRAME,
                translation=Vector3(x=x_c, y=y_c, z=0.0),
                rotation=yaw_quaternion(q_c),
            )
        )
    return FrameTransforms(transforms=transforms)
