"""The safety filter: the smallest change to every robot's command that keeps all robots
clear of each other, of the obstacles and of the arena's edge (docs/safety.md).

A pure function like the controllers (no clock, no I/O, no logging)::

    safety = SafetyFilter(settings, world)
    memory = safety.initial_memory()
    command, memory, info = safety.step(memory, poses, command, geometry, fixed)

It runs after every controller kind and before the commands go out, in the live
coordinator and in the lockstep simulator alike (:class:`coordinator.runtime.CoordinatorRuntime`
calls it).  Per step:

1. Each robot's *look-ahead point* ``p_i`` (``lookahead_m`` ahead of its axle) moves with
   ``u_i = J(theta_i) [v_i, w_i]``, ``J`` invertible: a single integrator.  Its body (radius
   ``r_i`` round the axle) lies inside the disc of radius ``r_i + l`` round ``p_i``.
2. Constraints, all linear in ``u``: per pair ``-2 dp^T (u_i - u_j) <= gain h_ij`` with
   ``h_ij = |dp|^2 - D_ij^2`` and ``D_ij = r_i + l + r_j + l + margin_m``; per obstacle (circle,
   convex polygon) and arena wall ``-n^T u_i <= gain h`` with ``h`` the signed distance of
   ``p_i`` minus ``r_i + l + margin_m`` and ``n`` its gradient; per robot four wheel rows
   ``|v +- w b / 2| <= max(r omega_max, |v_hat +- w_hat b / 2|)``.
3. Pruning: a constraint that holds for *every* ``u`` the wheel rows admit (``s_i``, the
   largest admissible ``|u_i|``: ``2 |dp| (s_i + s_j) <= gain h`` for a pair, ``s_i <= gain
   h`` for an obstacle) is dropped; it cannot change the answer.
4. The remaining pair graph splits the robots into groups solved apart: a group whose
   commands satisfy every constraint passes through *unchanged, bit for bit*; one with
   exactly one violated constraint whose projection satisfies the rest takes the closed
   form; any other solves the QP ``min sum |u_i - u_hat_i|^2`` (:func:`solve_qp`).  A group
   whose QP fails or is infeasible brakes (zero twist), counted in ``failures``.
5. Deadlock: a robot whose filtered speed stays below ``DEADLOCK_SPEED_RATIO`` of its
   commanded one for ``deadlock_ticks`` steps while its constraints act gets a right-hand
   tangential bias on its nominal (each robot veers to the right of the line to what
   blocks it), counted once per episode in ``deadlocks``.

A robot marked ``fixed`` (missing, or told to stop) is not commanded: it is an obstacle at
its pose, with zero velocity (it may still be standing there).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from coordinator.world import World, signed_distances
from protocol import ev3
from protocol.config import BOOL, FLOAT, INT, Field, Schema

__all__ = [
    "DEFAULT_BODY_RADIUS_M",
    "SAFETY",
    "RobotGeometry",
    "SafetyFilter",
    "SafetyInfo",
    "SafetyMemory",
    "point_twist",
    "separating_command",
    "solve_qp",
    "unicycle_twist",
]

#: the body radius of a robot that does not report one: the EV3 driving base, m
DEFAULT_BODY_RADIUS_M = 0.10
#: a robot is stuck while its filtered point speed is below this share of its commanded one
DEADLOCK_SPEED_RATIO = 0.1
#: ... and its commanded point speed is above this, m/s
DEADLOCK_MIN_SPEED_MPS = 0.02
#: look-ahead points closer than this count as coincident / on the axis (singular escape), m
SEPARATION_TOL_M = 1e-3
#: feasibility tolerance of a constraint row: ``a u <= b + FEASIBILITY_TOL (1 + |b|)``
FEASIBILITY_TOL = 1e-9

#: the ``[safety]`` table of a scenario and the coordinator's ``safety`` keys
SAFETY = Schema(
    "SafetySettings",
    [
        Field("enabled", BOOL, True, "filter every command through the safety filter"),
        Field(
            "margin_m",
            FLOAT,
            0.05,
            "clearance kept between bodies (and to obstacles) beyond contact; covers the "
            "loop's latency: >= 2 x top speed x latency",
            unit="m",
            minimum=0.0,
        ),
        Field(
            "gain",
            FLOAT,
            4.0,
            "barrier gain gamma: how fast a gap may close, as a rate of the gap itself",
            unit="1/s",
            greater_than=0.0,
        ),
        Field(
            "lookahead_m",
            FLOAT,
            0.04,
            "distance of the controlled point ahead of the axle",
            unit="m",
            greater_than=0.0,
        ),
        Field(
            "deadlock_ticks",
            INT,
            8,
            "filter steps a robot may stay blocked before it is steered round",
            minimum=1,
        ),
        Field(
            "tangential_bias",
            FLOAT,
            0.5,
            "sideways speed added to a blocked robot's nominal, as a share of its commanded "
            "speed (to its right of what blocks it)",
            minimum=0.0,
        ),
    ],
    where="[safety]",
)


class RobotGeometry(NamedTuple):
    """What the filter needs of one robot (from its ``info``): body radius round the axle,
    wheel radius and separation, m, and the wheels' top speed, rad/s."""

    body_radius_m: float = DEFAULT_BODY_RADIUS_M
    wheel_radius_m: float = ev3.WHEEL_RADIUS_M
    wheel_separation_m: float = ev3.WHEEL_SEPARATION_M
    max_wheel_speed_radps: float = ev3.MAX_WHEEL_SPEED_RADPS


class SafetyMemory(NamedTuple):
    """The filter's state between steps: ``stuck`` per robot (steps blocked in a row) and
    the run's counters: ``ticks``, ``active_ticks`` (steps that changed a command),
    ``deadlocks`` (episodes of a robot blocked ``deadlock_ticks`` steps), ``failures``
    (groups braked because their QP failed), ``recoveries`` (groups whose margins were
    breached beyond what their wheels can reopen at the barrier's rate: they got the
    closest command that closes no gap instead)."""

    stuck: tuple[int, ...] = ()
    ticks: int = 0
    active_ticks: int = 0
    deadlocks: int = 0
    failures: int = 0
    recoveries: int = 0


class SafetyInfo(NamedTuple):
    """What one step did, per robot (arrays of shape ``(n,)``): ``active`` the filter
    changed its command; ``correction_mps`` ``|u_i - u_hat_i|`` of its look-ahead point,
    m/s; ``deadlocked`` it is being steered round a block; ``failed`` its group's QP failed
    and it was braked.  ``constraints`` how many constraints survived pruning; ``failure``
    the first failure's text ("" when none)."""

    active: np.ndarray
    correction_mps: np.ndarray
    deadlocked: np.ndarray
    failed: np.ndarray
    constraints: int = 0
    failure: str = ""


def point_twist(poses: np.ndarray, command: np.ndarray, lookahead_m: float) -> np.ndarray:
    """Look-ahead point velocities ``(n, 2)`` (m/s) of unicycle twists ``command`` ``(n, 2)``
    ``[v_mps, w_radps]`` at ``poses`` ``(n, 3)``: ``u = J(theta) [v, w]``."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    v, w = command[:, 0], command[:, 1]
    return np.stack([c * v - lookahead_m * s * w, s * v + lookahead_m * c * w], axis=1)


def unicycle_twist(poses: np.ndarray, point_velocity: np.ndarray, lookahead_m: float) -> np.ndarray:
    """The twists ``(n, 2)`` ``[v_mps, w_radps]`` that move the look-ahead points at
    ``point_velocity`` ``(n, 2)``: ``J(theta)^-1 u``."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    ux, uy = point_velocity[:, 0], point_velocity[:, 1]
    return np.stack([c * ux + s * uy, (-s * ux + c * uy) / lookahead_m], axis=1)


def separating_command(poses: Any, speed_mps: float, lookahead_m: float) -> np.ndarray:
    """Twists ``(n, 2)`` that move robots out of a singular configuration of their cluster
    map (coincident robots, a collinear triangle) at ``speed_mps`` each.

    Each look-ahead point moves straight away from the points' centroid (a point at the
    centroid, e.g. every point of coincident robots: along ``2 pi i / n``).  Points in a
    line instead move away along it (not at all if at the centroid) plus across it, to the
    side each is on (a point on the line: alternately by its place along it): the line
    opens into a polygon.  Meant to go
    through :meth:`SafetyFilter.step` like any command.  ``poses`` ``(n, 3)``.
    """
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    n = len(poses)
    p = poses[:, :2] + lookahead_m * np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=1)
    offsets = p - p.mean(axis=0)
    dist = np.hypot(offsets[:, 0], offsets[:, 1])
    fallback = 2.0 * math.pi * np.arange(n) / n  # for a point at the centroid
    fallback_dirs = np.stack([np.cos(fallback), np.sin(fallback)], axis=1)
    radial = np.where(
        (dist > SEPARATION_TOL_M)[:, None],
        offsets / np.maximum(dist, 1e-300)[:, None],
        fallback_dirs,
    )
    directions = radial
    if float(dist.max()) > SEPARATION_TOL_M:
        _, spread, frame = np.linalg.svd(offsets, full_matrices=False)
        if len(spread) < 2 or spread[1] <= SEPARATION_TOL_M:  # in a line: open it
            axis = frame[0]
            normal = np.array([-axis[1], axis[0]])
            along, across = offsets @ axis, offsets @ normal
            ranks = np.empty(n, dtype=int)
            ranks[np.argsort(along, kind="stable")] = np.arange(n)
            side = np.where(
                np.abs(across) > SEPARATION_TOL_M,
                np.sign(across),
                np.where(ranks % 2, 1.0, -1.0),
            )
            on_line = np.where((dist > SEPARATION_TOL_M)[:, None], radial, 0.0)
            # |on_line + side normal| >= 1: on_line's normal part has side's sign (or ~0)
            directions = on_line + side[:, None] * normal[None, :]
            directions = directions / np.hypot(directions[:, 0], directions[:, 1])[:, None]
    return unicycle_twist(poses, speed_mps * directions, lookahead_m)


def solve_qp(u_hat: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """``argmin |u - u_hat|^2`` subject to ``a u <= b``, or None if the solver fails or the
    constraints are infeasible.  ``u_hat`` ``(m,)``, ``a`` ``(k, m)``, ``b`` ``(k,)``.

    Dense dual active set (Goldfarb-Idnani, ``quadprog``): exact to rounding for these
    small, well-conditioned problems (the Hessian is the identity).
    """
    import quadprog

    m = len(u_hat)
    try:
        u = quadprog.solve_qp(np.eye(m), u_hat, -a.T.copy(), -b, 0)[0]
    except ValueError:  # "constraints are inconsistent, no solution" (and bad input)
        return None
    if not np.all(np.isfinite(u)):
        return None
    return np.asarray(u, dtype=float)


def _wheel_rows(c: float, s: float, lookahead_m: float, half_track_m: float):
    """The rows of ``v + w b/2`` and ``v - w b/2`` as functions of ``u`` (``J^-1``)."""
    k = half_track_m / lookahead_m
    return (c - s * k, s + c * k), (c + s * k, s - c * k)


class SafetyFilter:
    """The safety filter (see the module docstring).

    ``settings`` a :data:`SAFETY` config (``SAFETY.parse({...})``; its ``enabled`` is the
    caller's business: :meth:`step` always filters), ``world`` the obstacles and arena
    (:class:`coordinator.world.World`), ``robot_ids`` how messages name the robots (their
    index when not given).
    """

    def __init__(
        self, settings: Any, world: World | None = None, robot_ids: Sequence[str] = ()
    ) -> None:
        self.settings = settings
        self.robot_ids = tuple(robot_ids)
        self.world = world if world is not None else World()
        self.lookahead_m = float(settings.lookahead_m)
        self.margin_m = float(settings.margin_m)
        self.gain = float(settings.gain)

    def _names(self, robots: Sequence[int]) -> str:
        ids = self.robot_ids
        return ", ".join(ids[k] if k < len(ids) else str(k) for k in robots)

    def initial_memory(self) -> SafetyMemory:
        """Memory for the first step."""
        return SafetyMemory()

    # -- the step ----------------------------------------------------------------------
    def step(
        self,
        memory: SafetyMemory,
        poses: Any,
        command: Any,
        geometry: Sequence[RobotGeometry],
        fixed: Sequence[bool] | None = None,
        prune: bool = True,
    ) -> tuple[np.ndarray, SafetyMemory, SafetyInfo]:
        """Filter one period's commands.

        ``poses`` ``(n, 3)`` (or flat ``3n``) ``[x_m, y_m, theta_rad]`` per robot, world
        frame; ``command`` ``(n, 2)`` ``[v_mps, w_radps]``; ``geometry`` one
        :class:`RobotGeometry` per robot; ``fixed[i]`` robot i is not commanded (an
        obstacle at rest; its row of the result is its command unchanged).  ``prune=False``
        keeps every constraint (the tests compare both).  Returns ``(command (n, 2),
        memory, info)``; rows the filter leaves alone are the input's values exactly.
        """
        cmd_in = np.asarray(command, dtype=float)
        n = len(geometry)
        cmd_in = cmd_in.reshape(n, 2)
        poses = np.asarray(poses, dtype=float).reshape(n, 3)
        fixed_mask = np.zeros(n, dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool)
        stuck = list(memory.stuck) if len(memory.stuck) == n else [0] * n
        gain, margin, look = self.gain, self.margin_m, self.lookahead_m

        geo = np.array(
            [
                (
                    g.body_radius_m,
                    g.wheel_radius_m,
                    g.wheel_separation_m,
                    g.max_wheel_speed_radps,
                )
                for g in geometry
            ],
            dtype=float,
        ).reshape(n, 4)
        radius, wheel_r, track, omega_max = geo.T
        half_track = 0.5 * track
        reach = radius + look  # the disc round p_i that holds the body

        u_hat = point_twist(poses, cmd_in, look)
        u_hat[fixed_mask] = 0.0
        p = poses[:, :2] + look * np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=1)

        rim = wheel_r * omega_max
        v_hat, w_hat = cmd_in[:, 0], cmd_in[:, 1]
        bound_r = np.maximum(rim, np.abs(v_hat + w_hat * half_track))
        bound_l = np.maximum(rim, np.abs(v_hat - w_hat * half_track))
        bound_r[fixed_mask] = 0.0
        bound_l[fixed_mask] = 0.0
        # the largest |u| the wheel rows admit: at a vertex of the (v, w) parallelogram
        v1, w1 = 0.5 * (bound_r + bound_l), (bound_r - bound_l) / track
        v2, w2 = 0.5 * (bound_r - bound_l), (bound_r + bound_l) / track
        s_max = np.sqrt(np.maximum(v1 * v1 + (look * w1) ** 2, v2 * v2 + (look * w2) ** 2))

        # -- pairs: candidates by a sweep along x, then the exact bound ------------------
        pairs = self._pairs(p, reach, s_max, fixed_mask, prune)
        # -- obstacles and walls: per robot, (row, rhs) ----------------------------------
        obstacle_rows: dict[int, list[tuple[float, float, float]]] = {}
        if not self.world.empty:
            for i in np.nonzero(~fixed_mask)[0].tolist():
                px_i, py_i = float(p[i, 0]), float(p[i, 1])
                clear = float(reach[i]) + margin
                for d, nx, ny in signed_distances(self.world, px_i, py_i):
                    h = d - clear
                    if prune and s_max[i] <= gain * h:
                        continue
                    obstacle_rows.setdefault(i, []).append((-nx, -ny, gain * h))

        # -- groups ------------------------------------------------------------------------
        parent = list(range(n))

        def find(k: int) -> int:
            while parent[k] != k:
                parent[k] = parent[parent[k]]
                k = parent[k]
            return k

        for i, j, *_ in pairs:
            if not fixed_mask[j]:
                ri, rj = find(i), find(j)
                if ri != rj:
                    parent[rj] = ri
        members: dict[int, list[int]] = {}
        involved = set(obstacle_rows)
        for i, j, *_ in pairs:
            involved.add(i)
            if not fixed_mask[j]:
                involved.add(j)
        for k in sorted(involved):
            members.setdefault(find(k), []).append(k)
        pair_of_group: dict[int, list[tuple]] = {}
        for pair in pairs:
            pair_of_group.setdefault(find(pair[0]), []).append(pair)

        out = cmd_in.copy()
        active = np.zeros(n, dtype=bool)
        failed = np.zeros(n, dtype=bool)
        deadlocked = np.zeros(n, dtype=bool)
        correction = np.zeros(n)
        deadlocks, failures, failure_text = memory.deadlocks, memory.failures, ""
        recoveries = memory.recoveries
        n_constraints = len(pairs) + sum(len(r) for r in obstacle_rows.values())
        blocked = set(k for k in range(n) if stuck[k] >= self.settings.deadlock_ticks)

        for root, robots in members.items():
            index = {k: 2 * slot for slot, k in enumerate(robots)}
            m = 2 * len(robots)
            rows: list[np.ndarray] = []
            rhs: list[float] = []
            nominal = np.empty(m)
            for k in robots:
                nominal[index[k] : index[k] + 2] = u_hat[k]
            bias_dirs: dict[int, np.ndarray] = {}
            for i, j, dx, dy, h in pair_of_group.get(root, ()):
                row = np.zeros(m)
                row[index[i]] = -2.0 * dx
                row[index[i] + 1] = -2.0 * dy
                if not fixed_mask[j]:
                    row[index[j]] = 2.0 * dx
                    row[index[j] + 1] = 2.0 * dy
                    bias_dirs.setdefault(j, np.zeros(2))
                    bias_dirs[j] += np.array([dx, dy])  # towards i, from j
                rows.append(row)
                rhs.append(gain * h)
                bias_dirs.setdefault(i, np.zeros(2))
                bias_dirs[i] -= np.array([dx, dy])  # towards j, from i
            for k in robots:
                for ax, ay, b in obstacle_rows.get(k, ()):
                    row = np.zeros(m)
                    row[index[k]] = ax
                    row[index[k] + 1] = ay
                    rows.append(row)
                    rhs.append(b)
                    bias_dirs.setdefault(k, np.zeros(2))
                    bias_dirs[k] += np.array([ax, ay])  # towards the obstacle (-n)
            n_coupling = len(rows)
            for k in robots:
                theta = float(poses[k, 2])
                right, left = _wheel_rows(
                    math.cos(theta), math.sin(theta), look, float(half_track[k])
                )
                for (ax, ay), b in ((right, bound_r[k]), (left, bound_l[k])):
                    for sign in (1.0, -1.0):
                        row = np.zeros(m)
                        row[index[k]] = sign * ax
                        row[index[k] + 1] = sign * ay
                        rows.append(row)
                        rhs.append(float(b))
            a = np.array(rows).reshape(-1, m)
            b_vec = np.array(rhs)
            tol = FEASIBILITY_TOL * (1.0 + np.abs(b_vec))
            residual = a @ nominal - b_vec
            violated = np.nonzero(residual[:n_coupling] > tol[:n_coupling])[0]
            if len(violated) == 0:
                for k in robots:
                    stuck[k] = 0
                continue  # every constraint holds: unchanged, bit for bit
            # a blocked robot's nominal turns to its right of what blocks it
            target = nominal
            for k in robots:
                if k in blocked and k in bias_dirs:
                    toward = bias_dirs[k]
                    norm = math.hypot(float(toward[0]), float(toward[1]))
                    speed = math.hypot(float(u_hat[k, 0]), float(u_hat[k, 1]))
                    if norm > 0.0:
                        if target is nominal:
                            target = nominal.copy()
                        right_dir = np.array([toward[1], -toward[0]]) / norm
                        target[index[k] : index[k] + 2] += (
                            self.settings.tangential_bias * speed * right_dir
                        )
                        deadlocked[k] = True
            if target is not nominal:
                residual = a @ target - b_vec
                violated = np.nonzero(residual[:n_coupling] > tol[:n_coupling])[0]
            solution = None
            if len(violated) == 0 and np.all(residual <= tol):
                solution = target
            elif len(violated) == 1:
                row = a[violated[0]]
                candidate = target - residual[violated[0]] / float(row @ row) * row
                if np.all(a @ candidate - b_vec <= tol):
                    solution = candidate
            if solution is None:
                solution = solve_qp(target, a, b_vec)
            if solution is None:
                # infeasible: only where a gap is already inside its margin (h < 0; with
                # every h >= 0 a stop is feasible) and the wheels cannot reopen it at the
                # barrier's rate.  Ask for no closing instead: a stop satisfies that, so
                # it is feasible; the robots reopen their gaps as fast as the nominal lets.
                recoveries += 1
                relaxed = b_vec.copy()
                relaxed[:n_coupling] = np.maximum(relaxed[:n_coupling], 0.0)
                solution = solve_qp(target, a, relaxed)
            if solution is None:
                failures += 1
                failure_text = "no safe command for robots %s (QP failed): braked" % (
                    self._names(robots)
                )
                for k in robots:
                    out[k] = 0.0
                    failed[k] = True
                    active[k] = True
                    correction[k] = math.hypot(float(u_hat[k, 0]), float(u_hat[k, 1]))
                continue
            for k in robots:
                u_k = solution[index[k] : index[k] + 2]
                change = u_k - u_hat[k]
                correction[k] = math.hypot(float(change[0]), float(change[1]))
                if correction[k] == 0.0:
                    continue
                out[k] = unicycle_twist(poses[k : k + 1], u_k.reshape(1, 2), look)[0]
                active[k] = True

        # -- deadlock bookkeeping ---------------------------------------------------------
        filtered_u = point_twist(poses, out, look)
        speed_in = np.hypot(u_hat[:, 0], u_hat[:, 1])
        speed_out = np.hypot(filtered_u[:, 0], filtered_u[:, 1])
        for k in range(n):
            blocked_now = (
                active[k]
                and not failed[k]
                and speed_in[k] > DEADLOCK_MIN_SPEED_MPS
                and speed_out[k] < DEADLOCK_SPEED_RATIO * speed_in[k]
            )
            if blocked_now:
                stuck[k] += 1
                if stuck[k] == self.settings.deadlock_ticks:
                    deadlocks += 1
            elif not deadlocked[k]:
                stuck[k] = 0
        info = SafetyInfo(
            active=active,
            correction_mps=correction,
            deadlocked=deadlocked,
            failed=failed,
            constraints=n_constraints,
            failure=failure_text,
        )
        memory = SafetyMemory(
            stuck=tuple(stuck),
            ticks=memory.ticks + 1,
            active_ticks=memory.active_ticks + (1 if active.any() else 0),
            deadlocks=deadlocks,
            failures=failures,
            recoveries=recoveries,
        )
        return out, memory, info

    def _pairs(
        self,
        p: np.ndarray,
        reach: np.ndarray,
        s_max: np.ndarray,
        fixed_mask: np.ndarray,
        prune: bool,
    ) -> list[tuple[int, int, float, float, float]]:
        """The pair constraints that can act: ``(i, j, dx, dy, h)`` with ``(dx, dy) = p_i -
        p_j``, ``h = |dp|^2 - D_ij^2``; ``i`` always commanded (``j`` may be fixed)."""
        n = len(p)
        if n < 2:
            return []
        gain, margin = self.gain, self.margin_m
        if prune:
            # no pair farther apart than this can act (the bound below with the largest s, D)
            speed = 2.0 * float(s_max.max()) / gain
            d_max = 2.0 * float(reach.max()) + margin
            cutoff = speed + math.sqrt(speed * speed + d_max * d_max)
            order = np.argsort(p[:, 0], kind="stable")
            xs = p[order, 0]
            ends = np.searchsorted(xs, xs + cutoff, side="right")
            counts = ends - np.arange(n) - 1
            total = int(counts.sum())
            if total == 0:
                return []
            first = np.repeat(np.arange(n), counts)
            starts = np.repeat(np.cumsum(counts) - counts, counts)
            second = first + 1 + (np.arange(total) - starts)
            ii, jj = order[first], order[second]
        else:
            ii, jj = np.triu_indices(n, 1)
        dx = p[ii, 0] - p[jj, 0]
        dy = p[ii, 1] - p[jj, 1]
        dist2 = dx * dx + dy * dy
        d_ij = reach[ii] + reach[jj] + margin
        h = dist2 - d_ij * d_ij
        keep = ~(fixed_mask[ii] & fixed_mask[jj])
        if prune:
            keep &= 2.0 * np.sqrt(dist2) * (s_max[ii] + s_max[jj]) > gain * h
        out = []
        for i, j, x, y, hh in zip(
            ii[keep].tolist(),
            jj[keep].tolist(),
            dx[keep].tolist(),
            dy[keep].tolist(),
            h[keep].tolist(),
        ):
            if fixed_mask[i]:  # the commanded robot first
                i, j, x, y = j, i, -x, -y
            out.append((i, j, x, y, hh))
        return out
