"""The world the robots share: circle and convex-polygon obstacles and the arena's edge.

A world comes from the ``[[obstacles]]`` and ``[arena]`` tables of a scenario file, or of
a world file for live runs (``cluster coordinator --set world_file=FILE``, ``cluster up
--world FILE``)::

    [[obstacles]]
    kind = "circle"
    center = [0.55, 1.2]      # m
    radius_m = 0.12
    [[obstacles]]
    kind = "polygon"
    points = [[1.0, 0.0], [1.4, 0.0], [1.4, 0.3]]   # convex, counter-clockwise, m
    [arena]
    bounds = [-1.5, 2.0, -0.5, 3.5]   # x_min, x_max, y_min, y_max, m

:func:`parse_world` validates them (a ConfigError naming the key: a negative radius, a
clockwise or non-convex polygon, an empty arena); :func:`signed_distances` and
:func:`obstacle_gaps` are the geometry the safety filter (:mod:`coordinator.safety`) and
the simulator's contact metrics share.  Pure functions, world frame (REP-103), metres.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from protocol.config import FLOAT, FLOATS, POINTS, STR, TABLE, TABLES, Field, Schema, read_file
from protocol.errors import ConfigError

__all__ = [
    "WORLD_SCHEMA",
    "Arena",
    "Circle",
    "Polygon",
    "World",
    "check_starts",
    "load_world_file",
    "obstacle_gaps",
    "obstacle_names",
    "parse_world",
    "signed_distances",
    "signed_distances_many",
]


class Circle(NamedTuple):
    """A round obstacle: ``center_m`` (x, y) and ``radius_m`` (> 0); ``name`` how messages
    name it (its table: ``obstacles[0]``)."""

    center_m: tuple[float, float]
    radius_m: float
    name: str = "circle"


class Polygon(NamedTuple):
    """A convex obstacle: ``points_m`` its corners (x, y), counter-clockwise, at least 3;
    ``name`` how messages name it."""

    points_m: tuple[tuple[float, float], ...]
    name: str = "polygon"


class Arena(NamedTuple):
    """The rectangle the robots must stay inside, m."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float


class World(NamedTuple):
    """Every obstacle and the arena (None: unbounded)."""

    circles: tuple[Circle, ...] = ()
    polygons: tuple[Polygon, ...] = ()
    arena: Arena | None = None

    @property
    def empty(self) -> bool:
        """True when there is nothing to keep clear of."""
        return not self.circles and not self.polygons and self.arena is None


#: the top level of a world file (a scenario file holds the same two keys)
WORLD_SCHEMA = Schema(
    "World",
    [
        Field("obstacles", TABLES, (), "circle and convex-polygon obstacles: [[obstacles]]"),
        Field("arena", TABLE, {}, "the rectangle the robots stay inside: [arena]"),
    ],
    title="the world file",
)
_KIND = Field("kind", STR, None, "obstacle shape", choices=("circle", "polygon"))
CIRCLE_SCHEMA = Schema(
    "CircleObstacle",
    [
        _KIND,
        Field("center", FLOATS, None, "centre x, y", unit="m", length=2),
        Field("radius_m", FLOAT, None, "radius", unit="m", greater_than=0.0),
    ],
)
POLYGON_SCHEMA = Schema(
    "PolygonObstacle",
    [
        _KIND,
        Field(
            "points",
            POINTS,
            None,
            "corners [x, y], convex, counter-clockwise",
            unit="m",
            min_length=3,
        ),
    ],
)
ARENA_SCHEMA = Schema(
    "ArenaTable",
    [Field("bounds", FLOATS, None, "x_min, x_max, y_min, y_max", unit="m", length=4)],
)


def _convex_ccw_problem(points: Sequence[Sequence[float]]) -> str | None:
    """Why ``points`` is not a strictly convex counter-clockwise polygon (None if it is)."""
    n = len(points)
    for k in range(n):  # every edge first: a repeated corner also makes a zero-area turn
        ax, ay = points[k]
        bx, by = points[(k + 1) % n]
        if math.hypot(bx - ax, by - ay) == 0.0:
            return "has a repeated corner %r" % ([bx, by],)
    for k in range(n):
        ax, ay = points[k]
        bx, by = points[(k + 1) % n]
        cx, cy = points[(k + 2) % n]
        cross = (bx - ax) * (cy - by) - (by - ay) * (cx - bx)
        if cross <= 0.0:
            area = 0.5 * sum(
                points[i][0] * points[(i + 1) % n][1] - points[(i + 1) % n][0] * points[i][1]
                for i in range(n)
            )
            if area < 0.0:
                return "is clockwise (give the corners counter-clockwise)"
            return "is not convex (or has three corners in a line) at corner %r" % ([bx, by],)
    # a strictly left-turning closed path that winds more than once is a star, not convex
    turn = 0.0
    for k in range(n):
        ax, ay = points[k]
        bx, by = points[(k + 1) % n]
        cx, cy = points[(k + 2) % n]
        turn += math.atan2(
            (bx - ax) * (cy - by) - (by - ay) * (cx - bx),
            (bx - ax) * (cx - bx) + (by - ay) * (cy - by),
        )
    if turn > 2.0 * math.pi + 1e-9:
        return "is not convex (it winds round more than once)"
    return None


def parse_world(data: Mapping[str, Any], where: str | None = None) -> World:
    """The :class:`World` of a mapping holding ``obstacles`` and ``arena`` (as read from
    TOML; other keys are the caller's: only those two are read).

    ``where`` prefixes the key in messages (``"[world]"``; None: the keys bare, as in a
    scenario file).  Raises ConfigError naming the key for a bad value:
    ``obstacles[1].radius_m must be > 0``, ``obstacles[0].points ... is clockwise``.
    """
    prefix = where + "." if where else ""
    raw = {k: data[k] for k in ("obstacles", "arena") if k in data}
    top = WORLD_SCHEMA.parse(raw, where)
    circles, polygons = [], []
    for i, entry in enumerate(top.obstacles):
        label = "%sobstacles[%d]" % (prefix, i)
        if not isinstance(entry, Mapping):
            raise ConfigError("%s must be a table, got %r" % (label, entry))
        kind = _KIND.coerce(entry.get("kind"), label + ".kind", strict=True)
        if kind == "circle":
            circle = CIRCLE_SCHEMA.parse(entry, label)
            center = (circle.center[0], circle.center[1])
            circles.append(Circle(center, circle.radius_m, "obstacles[%d]" % i))
        else:
            polygon = POLYGON_SCHEMA.parse(entry, label)
            points = tuple((float(x), float(y)) for x, y in polygon.points)
            problem = _convex_ccw_problem(points)
            if problem:
                raise ConfigError("%s.points %s" % (label, problem))
            polygons.append(Polygon(points, "obstacles[%d]" % i))
    arena = None
    if top.arena:
        label = prefix + "arena"
        bounds = ARENA_SCHEMA.parse(top.arena, label).bounds
        x_min, x_max, y_min, y_max = bounds
        if not (x_max > x_min and y_max > y_min):
            raise ConfigError(
                "%s.bounds must be [x_min, x_max, y_min, y_max] with x_min < x_max and "
                "y_min < y_max, got %r" % (label, list(bounds))
            )
        arena = Arena(x_min, x_max, y_min, y_max)
    return World(tuple(circles), tuple(polygons), arena)


def load_world_file(path: str) -> World:
    """The world of the TOML (or JSON) file at ``path``; ConfigError (naming the file and
    the key) if it cannot be read or holds a bad value."""
    data = read_file(path, tables=("arena",))
    unknown = sorted(set(data) - set(WORLD_SCHEMA.fields))
    if unknown:
        raise ConfigError(
            "world file %s: unknown key %r (known: obstacles, arena)" % (path, unknown[0])
        )
    try:
        return parse_world(data)
    except ConfigError as exc:
        raise ConfigError("world file %s: %s" % (path, exc)) from exc


# -- geometry ---------------------------------------------------------------------------------
def _polygon_signed(points: Sequence[tuple[float, float]], x: float, y: float):
    """``(d, nx, ny)``: the signed distance of ``(x, y)`` to the convex polygon (negative
    inside) and the unit direction in which it grows fastest (from the nearest point
    outward; inside, the outward normal of the nearest edge)."""
    n = len(points)
    best_d2, best_dx, best_dy = math.inf, 0.0, 0.0
    inside = True
    depth, depth_nx, depth_ny = math.inf, 0.0, 0.0
    for k in range(n):
        ax, ay = points[k]
        bx, by = points[(k + 1) % n]
        ex, ey = bx - ax, by - ay
        length = math.hypot(ex, ey)
        nx, ny = ey / length, -ex / length  # outward normal of a counter-clockwise edge
        side = (x - ax) * nx + (y - ay) * ny
        if side > 0.0:
            inside = False
        elif -side < depth:
            depth, depth_nx, depth_ny = -side, nx, ny
        t = ((x - ax) * ex + (y - ay) * ey) / (length * length)
        t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
        dx, dy = x - (ax + t * ex), y - (ay + t * ey)
        d2 = dx * dx + dy * dy
        if d2 < best_d2:
            best_d2, best_dx, best_dy = d2, dx, dy
    if inside:
        return -depth, depth_nx, depth_ny
    d = math.sqrt(best_d2)
    return d, best_dx / d, best_dy / d


def signed_distances(world: World, x: float, y: float) -> list[tuple[float, float, float]]:
    """``[(d, nx, ny), ...]`` of the point ``(x, y)``: per circle, per polygon and per arena
    wall (x_min, x_max, y_min, y_max), the signed distance ``d`` (m, negative inside an
    obstacle or beyond a wall) and the unit gradient ``(nx, ny)`` of ``d`` (the direction
    away from the obstacle)."""
    out = []
    for (cx, cy), radius, _ in world.circles:
        dx, dy = x - cx, y - cy
        dist = math.hypot(dx, dy)
        if dist > 0.0:
            out.append((dist - radius, dx / dist, dy / dist))
        else:
            out.append((-radius, 1.0, 0.0))
    for polygon in world.polygons:
        out.append(_polygon_signed(polygon.points_m, x, y))
    arena = world.arena
    if arena is not None:
        out.append((x - arena.x_min_m, 1.0, 0.0))
        out.append((arena.x_max_m - x, -1.0, 0.0))
        out.append((y - arena.y_min_m, 0.0, 1.0))
        out.append((arena.y_max_m - y, 0.0, -1.0))
    return out


def obstacle_names(world: World) -> list[str]:
    """The column names of :func:`obstacle_gaps`: each obstacle's ``name`` (its table,
    ``obstacles[k]``), circles first, then polygons, then ``arena``."""
    names = [c.name for c in world.circles] + [p.name for p in world.polygons]
    if world.arena is not None:
        names.append("arena")
    return names


def signed_distances_many(world: World, x: np.ndarray, y: np.ndarray):
    """:func:`coordinator.world.signed_distances` of many points at once: ``(d, nx, ny)``
    arrays ``(len(x), columns)``, the columns per circle, per polygon, then the arena's walls
    (x_min, x_max, y_min, y_max)."""
    d_cols, nx_cols, ny_cols = [], [], []
    for (cx, cy), radius, _ in world.circles:
        dx, dy = x - cx, y - cy
        dist = np.hypot(dx, dy)
        off = dist > 0.0
        safe = np.where(off, dist, 1.0)
        d_cols.append(np.where(off, dist - radius, -radius))
        nx_cols.append(np.where(off, dx / safe, 1.0))
        ny_cols.append(np.where(off, dy / safe, 0.0))
    for polygon in world.polygons:
        d, nx, ny = _polygon_signed_many(polygon.points_m, x, y)
        d_cols.append(d)
        nx_cols.append(nx)
        ny_cols.append(ny)
    arena = world.arena
    if arena is not None:
        ones, zeros = np.ones_like(x), np.zeros_like(x)
        d_cols += [x - arena.x_min_m, arena.x_max_m - x, y - arena.y_min_m, arena.y_max_m - y]
        nx_cols += [ones, -ones, zeros, zeros]
        ny_cols += [zeros, zeros, ones, -ones]
    return np.stack(d_cols, axis=1), np.stack(nx_cols, axis=1), np.stack(ny_cols, axis=1)


def _polygon_signed_many(points, x: np.ndarray, y: np.ndarray):
    """The signed distance of many points to a convex, counter-clockwise polygon (negative
    inside) and its unit gradient: ``(d, nx, ny)`` arrays like ``x`` (from the nearest point
    outward; inside, the outward normal of the nearest edge)."""
    count = len(points)
    best_d2 = np.full(x.shape, math.inf)
    best_dx, best_dy = np.zeros(x.shape), np.zeros(x.shape)
    inside = np.ones(x.shape, dtype=bool)
    depth = np.full(x.shape, math.inf)
    depth_nx, depth_ny = np.zeros(x.shape), np.zeros(x.shape)
    for k in range(count):
        ax, ay = points[k]
        bx, by = points[(k + 1) % count]
        ex, ey = bx - ax, by - ay
        length = math.hypot(ex, ey)
        nx, ny = ey / length, -ex / length  # outward normal of a counter-clockwise edge
        side = (x - ax) * nx + (y - ay) * ny
        outside = side > 0.0
        inside &= ~outside
        deeper = ~outside & (-side < depth)
        depth = np.where(deeper, -side, depth)
        depth_nx = np.where(deeper, nx, depth_nx)
        depth_ny = np.where(deeper, ny, depth_ny)
        t = np.clip(((x - ax) * ex + (y - ay) * ey) / (length * length), 0.0, 1.0)
        dx, dy = x - (ax + t * ex), y - (ay + t * ey)
        d2 = dx * dx + dy * dy
        nearer = d2 < best_d2
        best_d2 = np.where(nearer, d2, best_d2)
        best_dx = np.where(nearer, dx, best_dx)
        best_dy = np.where(nearer, dy, best_dy)
    d = np.sqrt(best_d2)
    safe = np.where(d > 0.0, d, 1.0)
    return (
        np.where(inside, -depth, d),
        np.where(inside, depth_nx, best_dx / safe),
        np.where(inside, depth_ny, best_dy / safe),
    )


def obstacle_gaps(world: World, xy: Any, radii_m: Any) -> np.ndarray:
    """The signed gap (m) between every robot body and every obstacle, ``(n, n_columns)``.

    ``xy`` ``(n, 2)`` the body centres, ``radii_m`` ``(n,)`` the body radii.  Columns as
    :func:`obstacle_names`: circles, polygons, then the arena as one column (the gap to
    the nearest wall, positive inside).  Negative means the body overlaps the obstacle
    (or crosses the arena's edge).
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    radii = np.asarray(radii_m, dtype=float).reshape(-1)
    columns = []
    for (cx, cy), radius, _ in world.circles:
        columns.append(np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) - radius)
    for polygon in world.polygons:
        columns.append(_polygon_signed_many(polygon.points_m, xy[:, 0], xy[:, 1])[0])
    arena = world.arena
    if arena is not None:
        walls = np.stack(
            [
                xy[:, 0] - arena.x_min_m,
                arena.x_max_m - xy[:, 0],
                xy[:, 1] - arena.y_min_m,
                arena.y_max_m - xy[:, 1],
            ]
        )
        columns.append(walls.min(axis=0))
    if not columns:
        return np.empty((len(xy), 0))
    return np.stack(columns, axis=1) - radii[:, None]


def check_starts(
    world: World, robot_ids: Sequence[str], poses: Sequence[Sequence[float]], radii_m: Any
) -> None:
    """Refuse a start where bodies overlap each other or the world: ConfigError naming the
    robots (``robots r1 and r2 start overlapping (gap -0.03 m)``, ``robot r3 starts inside
    obstacles[0]``)."""
    xy = np.array([[p[0], p[1]] for p in poses], dtype=float)
    radii = np.asarray(radii_m, dtype=float)
    n = len(xy)
    for i in range(n):
        for j in range(i + 1, n):
            gap = float(np.hypot(*(xy[i] - xy[j])) - radii[i] - radii[j])
            if gap < 0.0:
                raise ConfigError(
                    "robots %s and %s start overlapping (their bodies, radius %g m and %g m, "
                    "are %.3f m into each other)"
                    % (robot_ids[i], robot_ids[j], radii[i], radii[j], -gap)
                )
    gaps = obstacle_gaps(world, xy, radii)
    labels = obstacle_names(world)
    for i in range(n):
        for k, label in enumerate(labels):
            if gaps[i, k] < 0.0:
                where = "across the edge of the arena" if label == "arena" else "inside " + label
                raise ConfigError(
                    "robot %s starts %s (its body is %.3f m in)"
                    % (robot_ids[i], where, -float(gaps[i, k]))
                )
