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
   Each command is taken as the agent will drive it: both wheels scaled by one factor to
   their limit (``agents.drive.saturate_wheels``).
2. Constraints, all linear in ``u``: per pair ``-2 dp^T (u_i - u_j) <= gain h_ij`` with
   ``h_ij = |dp|^2 - D_ij^2`` and ``D_ij = r_i + l + r_j + l + margin_m``; per obstacle (circle,
   convex polygon) and arena wall ``-n^T u_i <= gain h`` with ``h`` the signed distance of
   ``p_i`` minus ``r_i + l + margin_m`` and ``n`` its gradient; per robot four wheel rows
   ``|v +- w b / 2| <= r omega_max``.  Where look-ahead discs already overlap (a start
   inside the filter's reach, a breach by latency) they no longer hold the bodies apart:
   *body rows* on the axles then bound ``|a_i - a_j|^2 - (r_i + r_j)^2`` (and an axle's
   distance to an obstacle) the same way, through the forward speeds ``v = e^T u``.
3. Pruning: a constraint that holds for *every* ``u`` the wheel rows admit (``s_i``, the
   largest admissible ``|u_i|``: ``2 |dp| (s_i + s_j) <= gain h`` for a pair, ``s_i <= gain
   h`` for an obstacle) is dropped; it cannot change the answer.
4. The remaining pair graph splits the robots into groups solved apart: a group whose
   commands satisfy every constraint passes through *unchanged, bit for bit*; one with
   exactly one violated constraint whose projection satisfies the rest takes the closed
   form; any other solves the QP ``min sum |u_i - u_hat_i|^2``: exactly (DAQP,
   :func:`solve_qp`), warm-started from the rows active at the last step's optimum
   (``SafetyMemory.active_rows``), a large group's by a primal-dual active-set Newton on its
   sparse rows (:func:`_active_set_newton`, KKT-checked, DAQP when it does not get there).
   A group whose QP is infeasible (a margin already breached beyond what the wheels can
   reopen at the barrier's rate) gets the closest command that closes no gap instead,
   counted in ``recoveries``; only when that fails too it brakes (zero twist), counted in
   ``failures``.
5. Deadlock: a robot whose filtered speed stays below ``DEADLOCK_SPEED_RATIO`` of its
   commanded one for ``deadlock_ticks`` steps while its constraints act gets a sideways
   bias on its nominal, its side kept for the episode: to its right of what blocks it (two
   robots head-on pass each other on their rights), or, blocked by something that does not
   move (an obstacle, a wall, a missing robot), the way its nominal already leans (a bias
   against the lean could cancel it and hold the robot for ever); growing the longer it
   stays blocked (up to ``MAX_BIAS_ESCALATION`` times); counted once per episode in
   ``deadlocks``.

A robot marked ``fixed`` (missing, or told to stop) is not commanded: it is an obstacle at
its pose, with zero velocity (it may still be standing there).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from coordinator.world import World, signed_distances_many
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
#: a blocked robot's bias grows with the steps it stays blocked, up to this factor
MAX_BIAS_ESCALATION = 3.0
#: a nominal leans sideways (and the bias follows it) beyond this share of its speed
LEAN_TOL = 0.05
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
    closest command that closes no gap instead); ``bias_side`` per robot the side its
    deadlock bias keeps for the episode (+1 right of what blocks it, -1 left, 0 none);
    ``active_rows`` the QP rows active at the
    last step's optima, which warm-start the next step's solver."""

    stuck: tuple[int, ...] = ()
    ticks: int = 0
    active_ticks: int = 0
    deadlocks: int = 0
    failures: int = 0
    recoveries: int = 0
    #: the keys of the QP rows active at the last step's optima (pairs ``i n + j``, then
    #: obstacle and wheel rows): the next step's solver starts from them (warm start)
    active_rows: tuple[int, ...] = ()
    bias_side: tuple[float, ...] = ()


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


def _columns(*columns: np.ndarray) -> np.ndarray:
    """The 1-d arrays ``columns`` (equal lengths) side by side: ``(len, k)`` (``np.stack``
    on axis 1 without its overhead)."""
    out = np.empty((len(columns[0]), len(columns)), dtype=np.result_type(*columns))
    for k, column in enumerate(columns):
        out[:, k] = column
    return out


def point_twist(poses: np.ndarray, command: np.ndarray, lookahead_m: float) -> np.ndarray:
    """Look-ahead point velocities ``(n, 2)`` (m/s) of unicycle twists ``command`` ``(n, 2)``
    ``[v_mps, w_radps]`` at ``poses`` ``(n, 3)``: ``u = J(theta) [v, w]``."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    v, w = command[:, 0], command[:, 1]
    return _columns(c * v - lookahead_m * s * w, s * v + lookahead_m * c * w)


def unicycle_twist(poses: np.ndarray, point_velocity: np.ndarray, lookahead_m: float) -> np.ndarray:
    """The twists ``(n, 2)`` ``[v_mps, w_radps]`` that move the look-ahead points at
    ``point_velocity`` ``(n, 2)``: ``J(theta)^-1 u``."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    ux, uy = point_velocity[:, 0], point_velocity[:, 1]
    return _columns(c * ux + s * uy, (-s * ux + c * uy) / lookahead_m)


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


#: DAQP's primal feasibility tolerance: how far a row its answer leaves inactive may be
#: violated (its default, 1e-6, would let the answer differ from the exact optimum by that)
QP_PRIMAL_TOL = 1e-12
#: DAQP's default primal tolerance, for a solve that does not converge at ``QP_PRIMAL_TOL``
DAQP_PRIMAL_TOL = 1e-6
#: DAQP's exit flag for infeasible constraints
DAQP_INFEASIBLE = -1
#: a row outside a group's working set counts as violated above ``tol (1 + |b|)``
WORKING_SET_TOL = 1e-11
#: a solved point velocity this close to its target (m/s, per component) is the target:
#: what is left is the solver's rounding
SNAP_MPS = 1e-12
#: up to this many edges the groups come from a union-find in Python, above from numpy
FEW_EDGES = 128
#: up to this many robots every pair is checked against the pruning bound directly; above,
#: a sweep along x finds the candidates first
SWEEP_MIN_ROBOTS = 24
#: a held row whose Cholesky pivot squared is below this share of its own diagonal
#: depends on the rows before it
DEPENDENT_PIVOT = 1e-10
#: primal-dual active-set steps tried from a warm start before DAQP takes over
ACTIVE_SET_ITERATIONS = 8
#: groups of at least this many robots give the solver their rows sparse (the
#: primal-dual warm path); smaller ones go straight to DAQP
SPARSE_MIN_ROBOTS = 16
#: a row counts as active at an optimum (for the next step's warm start) within this slack
ACTIVE_TOL = 1e-9


class _Solvers:
    """The QP solver and the sparse linear algebra, imported on first use (a filter's
    construction): an agent process imports this module through the coordinator's and
    must not pay for scipy; imported mid-run they stalled the first step by ~0.3 s."""

    daqp: Any = None
    dpbtrf: Any = None
    dpbtrs: Any = None
    csr_matrix: Any = None
    reverse_cuthill_mckee: Any = None

    @classmethod
    def load(cls) -> None:
        if cls.daqp is not None:
            return
        import daqp
        from scipy.linalg.lapack import dpbtrf, dpbtrs
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import reverse_cuthill_mckee

        cls.dpbtrf, cls.dpbtrs = dpbtrf, dpbtrs
        cls.csr_matrix, cls.reverse_cuthill_mckee = csr_matrix, reverse_cuthill_mckee
        cls.daqp = daqp


def _daqp(
    u_hat: np.ndarray, a: np.ndarray, b: np.ndarray, sense: np.ndarray | None = None
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``(u, active)``: DAQP's optimum of ``min |u - u_hat|^2, a u <= b`` and the rows
    (bool ``(k,)``) active at it, or ``(None, None)`` when it fails or the rows are
    infeasible.  ``sense`` (int32 ``(k,)``, 1 on the rows believed active, else 0) warm-starts
    the dual active set; a warm start that does not end optimal is retried cold, so a wrong
    guess costs time, never the answer.  A cold solve that cycles or runs out of iterations
    at ``QP_PRIMAL_TOL`` is retried at DAQP's own tolerance (rows then hold to 1e-6):
    a near optimum rather than a braked group."""
    k = b.shape[0]
    if k == 0:
        return u_hat.copy(), np.zeros(0, dtype=bool)
    eye = np.eye(u_hat.shape[0])
    lower = np.full(k, -1e30)
    cold = np.zeros(k, dtype=np.int32)
    attempts = [(cold, QP_PRIMAL_TOL), (cold, DAQP_PRIMAL_TOL)]
    if sense is not None and sense.any():
        attempts.insert(0, (sense, QP_PRIMAL_TOL))
    for start, primal_tol in attempts:
        _Solvers.load()
        x, _, exitflag, info = _Solvers.daqp.solve(
            eye, -u_hat, a, b, lower, start.copy(), primal_tol=primal_tol
        )
        if exitflag == 1:
            x = np.asarray(x, dtype=float)
            if np.all(np.isfinite(x)):
                return x, np.asarray(info["lam"]) != 0.0
        if exitflag == DAQP_INFEASIBLE and start is cold:
            break  # a cold solve's verdict stands
    return None, None


def solve_qp(
    u_hat: np.ndarray, a: np.ndarray, b: np.ndarray, warm: np.ndarray | None = None
) -> np.ndarray | None:
    """``argmin |u - u_hat|^2`` subject to ``a u <= b``, or None if the solver fails or the
    constraints are infeasible.  ``u_hat`` ``(m,)``, ``a`` ``(k, m)``, ``b`` ``(k,)``
    (lists and non-contiguous arrays are converted first); ``warm`` (bool ``(k,)``, optional)
    the rows believed active at the optimum (the last step's), a warm start: right or
    wrong, it changes the time, never the answer.

    Dense dual active set (DAQP, Hessian ``I``, ``q = -u_hat``, ``warm`` as its ``sense``),
    exact to rounding for these small, well-conditioned problems (inactive rows hold to
    ``QP_PRIMAL_TOL``), the fastest of the candidates ``python -m benchmarks.qp_solvers``
    times on the filter's QP.
    """
    u_hat = np.ascontiguousarray(u_hat, dtype=float).reshape(-1)
    b = np.ascontiguousarray(b, dtype=float).reshape(-1)
    a = np.ascontiguousarray(a, dtype=float).reshape(b.shape[0], u_hat.shape[0])
    sense = None if warm is None else np.asarray(warm, dtype=bool).astype(np.int32)
    return _daqp(u_hat, a, b, sense)[0]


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
        _Solvers.load()  # (now, not in the first step)
        self.settings = settings
        self.robot_ids = tuple(robot_ids)
        self.world = world if world is not None else World()
        self.lookahead_m = float(settings.lookahead_m)
        self.margin_m = float(settings.margin_m)
        self.gain = float(settings.gain)
        #: the last geometry seen and its array (read-only): most steps reuse it
        self._geometry: tuple[tuple, np.ndarray] = ((), np.zeros((0, 4)))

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
        carried = len(memory.stuck) == n
        stuck = np.array(memory.stuck if carried else [0] * n, dtype=np.int64)
        side = np.array(memory.bias_side if len(memory.bias_side) == n else [0.0] * n, dtype=float)
        gain, look = self.gain, self.lookahead_m

        key = tuple(geometry)
        if key == self._geometry[0]:  # the robots' geometry rarely changes: once per change
            geo = self._geometry[1]
        elif all(type(g) is RobotGeometry for g in geometry):
            geo = np.array(geometry, dtype=float).reshape(n, 4)
            geo.flags.writeable = False
            self._geometry = (key, geo)
        else:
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

        cos, sin = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        rim = wheel_r * omega_max
        # the command as the agent will drive it: both wheels scaled by one factor so
        # neither exceeds its limit (agents.drive.saturate_wheels); the barriers hold for
        # that, and a command left alone goes out as given (the agent scales it the same)
        v_hat, w_hat = cmd_in[:, 0], cmd_in[:, 1]
        peak = np.maximum(np.abs(v_hat + w_hat * half_track), np.abs(v_hat - w_hat * half_track))
        over = peak > rim
        if over.any():
            scale = np.where(over, rim / np.where(over, peak, 1.0), 1.0)
            v_hat, w_hat = v_hat * scale, w_hat * scale
        u_hat = _columns(cos * v_hat - look * sin * w_hat, sin * v_hat + look * cos * w_hat)
        u_hat[fixed_mask] = 0.0
        p = _columns(poses[:, 0] + look * cos, poses[:, 1] + look * sin)

        bound_r = rim.copy()
        bound_r[fixed_mask] = 0.0
        bound_l = bound_r.copy()
        # the largest |u| the wheel rows admit: at a vertex of the (v, w) parallelogram
        v1, w1 = 0.5 * (bound_r + bound_l), (bound_r - bound_l) / track
        v2, w2 = 0.5 * (bound_r - bound_l), (bound_r + bound_l) / track
        s_max = np.sqrt(np.maximum(v1 * v1 + (look * w1) ** 2, v2 * v2 + (look * w2) ** 2))

        # -- the coupling rows: pairs (i commanded, j maybe fixed), then obstacles ----------
        pi, pj, pdx, pdy, ph = self._pairs(p, reach, s_max, fixed_mask, prune)
        orob, ocol, oax, oay, ob = self._obstacle_rows(p, reach, s_max, fixed_mask, prune)
        # each pair row's coefficients on u_i and u_j, its key, its push (deadlock bias)
        cix, ciy = -2.0 * pdx, -2.0 * pdy
        cjx, cjy = 2.0 * pdx, 2.0 * pdy
        pkey = pi * n + pj
        ptx, pty = pdx, pdy
        pair_b = gain * ph
        # where look-ahead discs already overlap (a start inside the filter's reach, a
        # breach by latency) they no longer hold the bodies: body rows on the axles too
        v_max = 0.5 * (bound_r + bound_l)  # the largest |v| the wheel rows admit
        body = self._body_rows(poses, cos, sin, radius, reach, v_max, pi, pj, pdx, pdy, prune)
        if body is not None:
            bi, bj, bcix, bciy, bcjx, bcjy, bb = body
            pi, pj = np.concatenate([pi, bi]), np.concatenate([pj, bj])
            cix, ciy = np.concatenate([cix, bcix]), np.concatenate([ciy, bciy])
            cjx, cjy = np.concatenate([cjx, bcjx]), np.concatenate([cjy, bcjy])
            pkey = np.concatenate([pkey, n * n + bi * n + bj])
            ptx = np.concatenate([ptx, np.zeros(len(bi))])
            pty = np.concatenate([pty, np.zeros(len(bi))])
            pair_b = np.concatenate([pair_b, bb])
        obody = self._obstacle_body_rows(poses, cos, sin, radius, p, reach, orob, ocol)
        if obody is not None:
            orob = np.concatenate([orob, obody[0]])
            ocol = np.concatenate([ocol, obody[1]])
            oax = np.concatenate([oax, obody[2]])
            oay = np.concatenate([oay, obody[3]])
            ob = np.concatenate([ob, obody[4]])
        n_pairs, n_obst = len(pi), len(orob)
        n_constraints = n_pairs + n_obst
        coupled = ~fixed_mask[pj]  # the pair ties two commanded robots

        out = cmd_in.copy()
        active = np.zeros(n, dtype=bool)
        failed = np.zeros(n, dtype=bool)
        deadlocked = np.zeros(n, dtype=bool)
        correction = np.zeros(n)
        deadlocks, failures, failure_text = memory.deadlocks, memory.failures, ""
        recoveries = memory.recoveries
        warm_keys: list[np.ndarray] = []

        if n_constraints:
            # -- groups: connected components of the commanded pairs -----------------------
            labels = _components(n, pi[coupled], pj[coupled])
            involved = np.zeros(n, dtype=bool)
            involved[pi] = True
            involved[pj[coupled]] = True
            involved[orob] = True
            # every coupling row's residual at the nominal: groups with none violated pass
            # through unchanged, bit for bit, without a matrix built
            pair_lhs = cix * u_hat[pi, 0] + ciy * u_hat[pi, 1]
            pair_lhs = pair_lhs + np.where(coupled, cjx * u_hat[pj, 0] + cjy * u_hat[pj, 1], 0.0)
            obst_lhs = oax * u_hat[orob, 0] + oay * u_hat[orob, 1]
            rows_b = np.concatenate([pair_b, ob])
            rows_res = np.concatenate([pair_lhs, obst_lhs]) - rows_b
            rows_group = np.concatenate([labels[pi], labels[orob]])
            hot = rows_res > FEASIBILITY_TOL * (1.0 + np.abs(rows_b))
            solve_groups = np.zeros(n, dtype=bool)
            solve_groups[rows_group[hot]] = True
            calm = involved & ~solve_groups[labels]
            stuck[calm] = 0
            if hot.any():
                ticks = self.settings.deadlock_ticks
                blocked = stuck >= ticks
                # the bias grows the longer the robot stays blocked (up to 3x)
                bias_weight = np.where(
                    blocked, np.minimum(1.0 + (stuck - ticks) / ticks, MAX_BIAS_ESCALATION), 0.0
                )
                toward = None
                if blocked.any():
                    # what each robot's constraints push it towards (for the deadlock
                    # bias): per robot, its pair rows in order, then its obstacle rows
                    toward = np.zeros((n, 2))
                    d = _columns(ptx, pty)
                    who = _columns(pj, pi)
                    sign_d = np.empty((n_pairs, 2, 2))  # j gets +dp (towards i), i gets -dp
                    sign_d[:, 0], sign_d[:, 1] = d, -d
                    keep = _columns(coupled, np.ones(n_pairs, dtype=bool))
                    np.add.at(toward, who[keep], sign_d[keep])
                    np.add.at(toward, orob, _columns(oax, oay))
                # blocked by something that does not move (an obstacle, a wall, a
                # missing robot): its side follows the nominal's lean, not the right hand
                walled = np.zeros(n, dtype=bool)
                walled[orob] = True
                walled[pi[~coupled]] = True
                wheel = _wheel_coefficients(cos, sin, look, half_track)
                prev_keys = memory.active_rows if carried else ()
                n_cols = self._n_columns
                inv_idx = np.nonzero(involved & solve_groups[labels])[0]
                # a group's label is its smallest member: groups in that order, members
                # ascending, rows in their order
                group_of = labels[inv_idx]
                if group_of[0] == group_of[-1] and group_of.min() == group_of.max():
                    roots = [int(group_of[0])]
                else:
                    roots = np.unique(group_of).tolist()
                pair_group, obst_group = labels[pi], labels[orob]
                if len(roots) > 1:
                    pair_order = np.argsort(pair_group, kind="stable")
                    obst_order = np.argsort(obst_group, kind="stable")
                    pair_sorted = pair_group[pair_order]
                    obst_sorted = obst_group[obst_order]
                for root in roots:
                    if len(roots) == 1:
                        robots = inv_idx
                        sel_p = np.nonzero(pair_group == root)[0]
                        sel_o = np.nonzero(obst_group == root)[0]
                    else:
                        robots = inv_idx[group_of == root]
                        sel_p = pair_order[
                            np.searchsorted(pair_sorted, root) : np.searchsorted(
                                pair_sorted, root, side="right"
                            )
                        ]
                        sel_o = obst_order[
                            np.searchsorted(obst_sorted, root) : np.searchsorted(
                                obst_sorted, root, side="right"
                            )
                        ]
                    result = self._solve_group(
                        robots,
                        sel_p,
                        sel_o,
                        (pi, pj, cix, ciy, cjx, cjy, pair_b, coupled, pkey),
                        (orob, ocol, oax, oay, ob),
                        wheel,
                        bound_r,
                        bound_l,
                        u_hat,
                        toward,
                        bias_weight,
                        side,
                        walled,
                        prev_keys,
                        n,
                        n_cols,
                    )
                    kind, solution, keys, biased = result
                    deadlocked[biased] = True
                    if kind == "pass":
                        stuck[robots] = 0
                        continue
                    if keys is not None:
                        warm_keys.append(keys)
                    if kind == "recovered":
                        recoveries += 1
                    elif kind == "failed":
                        recoveries += 1
                        failures += 1
                        failure_text = "no safe command for robots %s (QP failed): braked" % (
                            self._names(robots.tolist())
                        )
                        out[robots] = 0.0
                        failed[robots] = True
                        active[robots] = True
                        correction[robots] = np.hypot(u_hat[robots, 0], u_hat[robots, 1])
                        continue
                    u_new = solution.reshape(-1, 2)
                    change = u_new - u_hat[robots]
                    corr = np.hypot(change[:, 0], change[:, 1])
                    correction[robots] = corr
                    moved = corr != 0.0
                    if moved.any():
                        k = robots[moved]
                        # J(theta)^-1 u (unicycle_twist) with the step's cos, sin
                        ux, uy = u_new[moved, 0], u_new[moved, 1]
                        ck, sk = cos[k], sin[k]
                        out[k, 0] = ck * ux + sk * uy
                        out[k, 1] = (-sk * ux + ck * uy) / look
                        active[k] = True

        # -- deadlock bookkeeping ---------------------------------------------------------
        filtered_u = point_twist(poses, out, look)
        speed_in = np.hypot(u_hat[:, 0], u_hat[:, 1])
        speed_out = np.hypot(filtered_u[:, 0], filtered_u[:, 1])
        blocked_now = (
            active
            & ~failed
            & (speed_in > DEADLOCK_MIN_SPEED_MPS)
            & (speed_out < DEADLOCK_SPEED_RATIO * speed_in)
        )
        stuck[blocked_now] += 1
        deadlocks += int(np.count_nonzero(stuck[blocked_now] == self.settings.deadlock_ticks))
        stuck[~blocked_now & ~deadlocked] = 0
        side[stuck == 0] = 0.0
        info = SafetyInfo(
            active=active,
            correction_mps=correction,
            deadlocked=deadlocked,
            failed=failed,
            constraints=n_constraints,
            failure=failure_text,
        )
        memory = SafetyMemory(
            stuck=tuple(stuck.tolist()),
            ticks=memory.ticks + 1,
            active_ticks=memory.active_ticks + (1 if active.any() else 0),
            deadlocks=deadlocks,
            failures=failures,
            recoveries=recoveries,
            active_rows=tuple(np.sort(np.concatenate(warm_keys)).tolist()) if warm_keys else (),
            bias_side=tuple(side.tolist()),
        )
        return out, memory, info

    def _solve_group(
        self,
        robots,
        sel_p,
        sel_o,
        pair_rows,
        obst_rows,
        wheel,
        bound_r,
        bound_l,
        u_hat,
        toward,
        bias_weight,
        bias_side,
        walled,
        prev_keys,
        n,
        n_cols,
    ):
        """One group with a violated coupling row: its QP over the look-ahead velocities of
        ``robots`` (ascending), rows: its pairs ``sel_p``, its obstacle rows ``sel_o``, then
        four wheel rows per robot.  Returns ``(kind, solution (2m,) or None, active row keys
        or None, robots given the deadlock bias)``, ``kind`` one of ``pass`` (nothing
        violated after all), ``solved``, ``recovered`` (the gap-holding relaxed solve),
        ``failed``."""
        pi, pj, cix, ciy, cjx, cjy, pair_b, coupled, pkey = pair_rows
        orob, ocol, oax, oay, ob = obst_rows
        r = len(robots)
        m = 2 * r
        slot = np.full(n, -1, dtype=np.int64)
        slot[robots] = np.arange(r)
        n_p, n_o = len(sel_p), len(sel_o)
        n_coupling = n_p + n_o
        k_rows = n_coupling + 4 * r
        gi, gj = pi[sel_p], pj[sel_p]
        gix, giy, gjx, gjy = cix[sel_p], ciy[sel_p], cjx[sel_p], cjy[sel_p]
        rows = np.arange(n_p)
        si = 2 * slot[gi]
        both = coupled[sel_p]
        sj = 2 * slot[gj[both]]
        go = orob[sel_o]
        rows_o = n_p + np.arange(n_o)
        so = 2 * slot[go]
        # wheel rows, per robot: +right, -right, +left, -left
        w = wheel[robots]  # (r, 2 rows, 2)
        block = np.empty((r, 4, 2))  # (r, 4, 2)
        block[:, 0], block[:, 1], block[:, 2], block[:, 3] = w[:, 0], -w[:, 0], w[:, 1], -w[:, 1]
        rows_w = (n_coupling + np.arange(4 * r)).reshape(r, 4)
        cols_w = np.repeat(2 * np.arange(r), 4)
        # the non-zeros of the rows: (row, column, value)
        at_row = np.concatenate(
            [rows, rows, rows[both], rows[both], rows_o, rows_o, rows_w.ravel(), rows_w.ravel()]
        )
        at_col = np.concatenate([si, si + 1, sj, sj + 1, so, so + 1, cols_w, cols_w + 1])
        value = np.concatenate(
            [
                gix,
                giy,
                gjx[both],
                gjy[both],
                oax[sel_o],
                oay[sel_o],
                block[:, :, 0].ravel(),
                block[:, :, 1].ravel(),
            ]
        )
        compact = None
        if r >= SPARSE_MIN_ROBOTS:  # a large group: its rows by their non-zeros
            first = np.concatenate([slot[gi], slot[go], np.repeat(np.arange(r), 4)])
            second = first.copy()
            second[rows[both]] = slot[gj[both]]
            first_c = np.zeros((k_rows, 2))
            second_c = np.zeros((k_rows, 2))
            first_c[:n_p, 0], first_c[:n_p, 1] = gix, giy
            first_c[n_p:n_coupling, 0], first_c[n_p:n_coupling, 1] = oax[sel_o], oay[sel_o]
            first_c[n_coupling:] = block.reshape(-1, 2)
            second_c[rows[both], 0], second_c[rows[both], 1] = gjx[both], gjy[both]
            compact = _CompactRows(first, first_c, second, second_c, rows[both])
        a = _GroupRows((k_rows, m), at_row, at_col, value, compact)
        br, bl = bound_r[robots], bound_l[robots]
        b_vec = np.concatenate([pair_b[sel_p], ob[sel_o], _columns(br, br, bl, bl).reshape(-1)])
        nominal = u_hat[robots].reshape(-1)
        tol = FEASIBILITY_TOL * (1.0 + np.abs(b_vec))
        residual = a.times(nominal) - b_vec
        violated = np.nonzero(residual[:n_coupling] > tol[:n_coupling])[0]
        none = robots[:0]
        if len(violated) == 0:
            return "pass", None, None, none
        # a blocked robot's nominal turns sideways of what blocks it, to its right; blocked
        # by something that does not move (``walled``), the way its nominal leans when the
        # episode starts (a bias against it could cancel it and hold the robot for ever);
        # that side is kept for the episode (``bias_side``, written here); harder the
        # longer it stays blocked
        target = nominal
        if toward is None:
            biased = np.zeros(r, dtype=bool)
        else:
            norm = np.hypot(toward[robots, 0], toward[robots, 1])
            biased = (bias_weight[robots] > 0.0) & (norm > 0.0)
        if biased.any():
            target = nominal.copy()
            q = np.nonzero(biased)[0]
            k = robots[q]
            side = _columns(toward[k, 1], -toward[k, 0]) / norm[q, None]
            speed = np.hypot(u_hat[k, 0], u_hat[k, 1])
            lean = u_hat[k, 0] * side[:, 0] + u_hat[k, 1] * side[:, 1]
            fresh = bias_side[k] == 0.0
            leans_left = walled[k] & (lean < -LEAN_TOL * speed)
            bias_side[k[fresh]] = np.where(leans_left[fresh], -1.0, 1.0)
            side *= bias_side[k][:, None]
            t2 = target.reshape(-1, 2)
            t2[q] += (self.settings.tangential_bias * bias_weight[k] * speed)[:, None] * side
            residual = a.times(target) - b_vec
            violated = np.nonzero(residual[:n_coupling] > tol[:n_coupling])[0]
        biased_robots = robots[biased]
        if len(violated) == 0 and np.all(residual <= tol):
            return "solved", target, None, biased_robots
        if len(violated) == 1:
            row = a.row(violated[0])
            norm2 = float(row @ row)  # 0: coincident points, no direction to project on
            candidate = target - residual[violated[0]] / norm2 * row if norm2 > 0.0 else None
            if candidate is not None and np.all(a.times(candidate) - b_vec <= tol):
                v = int(violated[0])  # its key, as below
                key = (
                    pkey[sel_p][v]
                    if v < n_p
                    else 2 * n * n + go[v - n_p] * n_cols + ocol[sel_o][v - n_p]
                )
                return "solved", candidate, np.array([key], dtype=np.int64), biased_robots
        keys = np.concatenate(
            [
                pkey[sel_p],
                2 * n * n + go * n_cols + ocol[sel_o],
                2 * n * n + n * n_cols + (4 * robots[:, None] + np.arange(4)).reshape(-1),
            ]
        )
        if len(prev_keys) == 0:
            warm = np.zeros(k_rows, dtype=bool)
        else:  # prev_keys is sorted
            prev_keys = np.array(prev_keys, dtype=np.int64)
            where = np.minimum(np.searchsorted(prev_keys, keys), len(prev_keys) - 1)
            warm = prev_keys[where] == keys
        solution, act = _solve_working_set(target, a, b_vec, n_coupling, warm, residual)
        if solution is not None:
            return "solved", _snap(solution, target), keys[act], biased_robots
        # infeasible: only where a gap is already inside its margin (h < 0; with every
        # h >= 0 a stop is feasible) and the wheels cannot reopen it at the barrier's
        # rate.  Ask for no closing instead: a stop satisfies that, so it is feasible;
        # the robots reopen their gaps as fast as the nominal lets.
        relaxed = b_vec.copy()
        relaxed[:n_coupling] = np.maximum(relaxed[:n_coupling], 0.0)
        solution, act = _solve_working_set(
            target, a, relaxed, n_coupling, warm, a.times(target) - relaxed
        )
        if solution is not None:
            return "recovered", _snap(solution, target), keys[act], biased_robots
        return "failed", None, None, biased_robots

    @property
    def _n_columns(self) -> int:
        """Obstacle row keys per robot: circles, polygons, four arena walls, for the
        look-ahead point and again for the body (:meth:`_obstacle_body_rows`)."""
        world = self.world
        return 2 * (
            len(world.circles) + len(world.polygons) + (4 if world.arena is not None else 0)
        )

    def _body_rows(self, poses, cos, sin, radius, reach, v_max, pi, pj, pdx, pdy, prune):
        """Body rows of the pairs whose look-ahead discs overlap (``|dp| < reach_i +
        reach_j``): ``h_b = |da|^2 - (r_i + r_j)^2`` of the axles ``a``, whose rate is
        ``2 da^T (v_i e_i - v_j e_j)`` with ``v_i = e_i^T u_i`` (``e_i`` the heading): rows
        ``-2 (da.e_i) e_i^T u_i + 2 (da.e_j) e_j^T u_j <= gain h_b``.  Returns ``(i, j,
        cix, ciy, cjx, cjy, b)`` arrays, or None when no pair needs one."""
        if not len(pi):
            return None
        close = pdx * pdx + pdy * pdy < (reach[pi] + reach[pj]) ** 2
        if not close.any():
            return None
        i, j = pi[close], pj[close]
        dax = poses[i, 0] - poses[j, 0]
        day = poses[i, 1] - poses[j, 1]
        dist2 = dax * dax + day * day
        d_b = radius[i] + radius[j]
        h_b = dist2 - d_b * d_b
        if prune:
            keep = 2.0 * np.sqrt(dist2) * (v_max[i] + v_max[j]) > self.gain * h_b
            i, j, dax, day, h_b = i[keep], j[keep], dax[keep], day[keep], h_b[keep]
            if not len(i):
                return None
        along_i = dax * cos[i] + day * sin[i]
        along_j = dax * cos[j] + day * sin[j]
        return (
            i,
            j,
            -2.0 * along_i * cos[i],
            -2.0 * along_i * sin[i],
            2.0 * along_j * cos[j],
            2.0 * along_j * sin[j],
            self.gain * h_b,
        )

    def _obstacle_body_rows(self, poses, cos, sin, radius, p, reach, orob, ocol):
        """Body rows of the obstacle rows whose look-ahead disc already overlaps the
        obstacle (signed distance of ``p_k`` below ``reach_k``): ``h_b`` the axle's signed
        distance minus ``r_k``, rate ``(n_a . e_k) v_k``: rows ``-(n_a.e_k) e_k^T u_k <=
        gain h_b``, keyed after the look-ahead rows' columns.  ``(robot, column, a_x, a_y,
        b)`` arrays or None."""
        if not len(orob):
            return None
        half = self._n_columns // 2
        d_p = signed_distances_many(self.world, p[orob, 0], p[orob, 1])[0]
        d_p = d_p[np.arange(len(orob)), ocol]
        close = d_p < reach[orob]
        if not close.any():
            return None
        k, col = orob[close], ocol[close]
        d_a, nx_a, ny_a = signed_distances_many(self.world, poses[k, 0], poses[k, 1])
        pick = np.arange(len(k))
        d_a, nx_a, ny_a = d_a[pick, col], nx_a[pick, col], ny_a[pick, col]
        h_b = d_a - radius[k]
        along = nx_a * cos[k] + ny_a * sin[k]
        return (k, col + half, -along * cos[k], -along * sin[k], self.gain * h_b)

    def _obstacle_rows(
        self,
        p: np.ndarray,
        reach: np.ndarray,
        s_max: np.ndarray,
        fixed_mask: np.ndarray,
        prune: bool,
    ):
        """The obstacle and wall rows ``-n^T u_k <= gain h`` that can act, robot by robot
        (ascending), per robot in the order circles, polygons, walls: ``(robot, column,
        a_x, a_y, b)`` arrays; ``column`` the row's place in that order (its key)."""
        world = self.world
        if world.empty:
            empty_i = np.zeros(0, dtype=np.int64)
            empty_f = np.zeros(0)
            return empty_i, empty_i, empty_f, empty_f, empty_f
        cand = np.nonzero(~fixed_mask)[0]
        x, y = p[cand, 0], p[cand, 1]
        d_cols, nx_cols, ny_cols = signed_distances_many(world, x, y)
        h = d_cols - (reach[cand] + self.margin_m)[:, None]
        if prune:
            keep = ~(s_max[cand][:, None] <= self.gain * h)
        else:
            keep = np.ones(h.shape, dtype=bool)
        rr, col = np.nonzero(keep)
        return (
            cand[rr],
            col.astype(np.int64),
            -nx_cols[rr, col],
            -ny_cols[rr, col],
            self.gain * h[rr, col],
        )

    def _pairs(
        self,
        p: np.ndarray,
        reach: np.ndarray,
        s_max: np.ndarray,
        fixed_mask: np.ndarray,
        prune: bool,
    ):
        """The pair constraints that can act: arrays ``(i, j, dx, dy, h)`` with ``(dx, dy) =
        p_i - p_j``, ``h = |dp|^2 - D_ij^2``; ``i`` always commanded (``j`` may be fixed)."""
        n = len(p)
        empty_i = np.zeros(0, dtype=np.int64)
        empty_f = np.zeros(0)
        if n < 2:
            return empty_i, empty_i, empty_f, empty_f, empty_f
        gain, margin = self.gain, self.margin_m
        if not prune or n <= SWEEP_MIN_ROBOTS:
            ii, jj = _pair_indices(n)
        else:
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
                return empty_i, empty_i, empty_f, empty_f, empty_f
            first = np.repeat(np.arange(n), counts)
            starts = np.repeat(np.cumsum(counts) - counts, counts)
            second = first + 1 + (np.arange(total) - starts)
            ii, jj = order[first], order[second]
        dx = p[ii, 0] - p[jj, 0]
        dy = p[ii, 1] - p[jj, 1]
        dist2 = dx * dx + dy * dy
        d_ij = reach[ii] + reach[jj] + margin
        h = dist2 - d_ij * d_ij
        keep = ~(fixed_mask[ii] & fixed_mask[jj])
        if prune:
            keep &= 2.0 * np.sqrt(dist2) * (s_max[ii] + s_max[jj]) > gain * h
        ii, jj, dx, dy, h = ii[keep], jj[keep], dx[keep], dy[keep], h[keep]
        swap = fixed_mask[ii]  # the commanded robot first
        return (
            np.where(swap, jj, ii).astype(np.int64),
            np.where(swap, ii, jj).astype(np.int64),
            np.where(swap, -dx, dx),
            np.where(swap, -dy, dy),
            h,
        )


@functools.lru_cache(maxsize=64)
def _pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Every pair ``(i < j)`` of ``n`` robots (``np.triu_indices``, cached: read-only)."""
    ii, jj = np.triu_indices(n, 1)
    ii.flags.writeable = False
    jj.flags.writeable = False
    return ii.astype(np.int64), jj.astype(np.int64)


def _components(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Connected-component labels ``(n,)`` of the graph on ``n`` nodes with edges ``(i[k],
    j[k])``; each label is the smallest node of its component.  Min-label hooking with
    pointer jumping: every round hooks each edge's larger label onto its smaller one, then
    follows labels to their fixed point; the labels only fall and stay within a component,
    and a round that changes none leaves equal labels across every edge."""
    if len(i) <= FEW_EDGES:  # union-find in Python: fewer calls than a numpy round
        parent = list(range(n))
        for x, y in zip(i.tolist(), j.tolist()):
            while parent[x] != x:
                x = parent[x]
            while parent[y] != y:
                y = parent[y]
            if x < y:
                parent[y] = x
            elif y < x:
                parent[x] = y
        for k in range(n):  # parents are smaller: one pass settles every node's root
            parent[k] = parent[parent[k]]
        return np.array(parent, dtype=np.int64)
    labels = np.arange(n)
    while len(i):
        li, lj = labels[i], labels[j]
        low = np.minimum(li, lj)
        hooked = labels.copy()
        np.minimum.at(hooked, li, low)
        np.minimum.at(hooked, lj, low)
        while True:
            jumped = hooked[hooked]
            if np.array_equal(jumped, hooked):
                break
            hooked = jumped
        if np.array_equal(hooked, labels):
            break
        labels = hooked
    return labels


def _wheel_coefficients(cos, sin, lookahead_m: float, half_track_m) -> np.ndarray:
    """``(n, 2, 2)``: per robot the rows of ``v + w b/2`` and ``v - w b/2`` as functions of
    its look-ahead velocity ``u`` (``J^-1``)."""
    k = half_track_m / lookahead_m
    out = np.empty((len(cos), 2, 2))
    out[:, 0, 0], out[:, 0, 1] = cos - sin * k, sin + cos * k
    out[:, 1, 0], out[:, 1, 1] = cos + sin * k, sin - cos * k
    return out


def _snap(solution: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``solution`` with every robot's velocity that is within ``SNAP_MPS`` of its
    ``target`` (per component) set to the target exactly: a robot no active row moves has
    ``u = target`` at the optimum, and the solver's rounding (~1e-17) must not change a
    command the filter leaves alone."""
    sol, tgt = solution.reshape(-1, 2), target.reshape(-1, 2)
    near = np.all(np.abs(sol - tgt) <= SNAP_MPS, axis=1)
    if not near.any():
        return solution
    out = sol.copy()
    out[near] = tgt[near]
    return out.reshape(-1)


class _GroupRows:
    """A group's QP rows ``a`` ``(k, 2m)`` from their non-zeros ``value`` at ``(at_row,
    at_col)``: dense for a small group, by :class:`_CompactRows` (``compact``) for a large
    one, whose dense matrix is only built if the dense solver needs it."""

    def __init__(self, shape, at_row, at_col, value, compact) -> None:
        self.shape, self.compact = shape, compact
        self._at = (at_row, at_col, value)
        self._dense: np.ndarray | None = None
        if compact is None:
            self.dense()

    def dense(self) -> np.ndarray:
        """``a``, ``(k, 2m)``."""
        if self._dense is None:
            at_row, at_col, value = self._at
            self._dense = np.zeros(self.shape)
            self._dense[at_row, at_col] = value
        return self._dense

    def times(self, u: np.ndarray) -> np.ndarray:
        """``a u`` for ``u`` ``(2m,)``: ``(k,)``."""
        if self.compact is None:
            return self.dense() @ u
        return self.compact.times(u.reshape(-1, 2))

    def row(self, r: int) -> np.ndarray:
        """Row ``r`` of ``a``, ``(2m,)``."""
        if self.compact is None:
            return self.dense()[r]
        out = np.zeros(self.shape[1])
        c = self.compact
        out[2 * c.first[r] : 2 * c.first[r] + 2] = c.first_c[r]
        out[2 * c.second[r] : 2 * c.second[r] + 2] += c.second_c[r]
        return out


class _CompactRows(NamedTuple):
    """A group's QP rows by their non-zeros: row ``r`` is ``first_c[r] . u[first[r]] +
    second_c[r] . u[second[r]]`` (``u`` ``(robots, 2)``, slots in the group); only the rows
    ``paired`` have a second robot (elsewhere ``second = first``, ``second_c = 0``)."""

    first: np.ndarray
    first_c: np.ndarray
    second: np.ndarray
    second_c: np.ndarray
    paired: np.ndarray

    def times(self, u: np.ndarray) -> np.ndarray:
        """``a u`` for ``u`` ``(robots, 2)``: ``(k,)``."""
        return np.einsum("ij,ij->i", self.first_c, u[self.first]) + np.einsum(
            "ij,ij->i", self.second_c, u[self.second]
        )


def _active_set_newton(target: np.ndarray, rows: _CompactRows, b: np.ndarray, start: np.ndarray):
    """The optimum of ``min |u - target|^2, a u <= b`` (``a`` as ``rows``) from a guess
    ``start`` (bool ``(k,)``) of its active rows: ``(u (2m,), active (k,) bool)`` or None.

    Primal-dual active set: hold the guessed rows with equality (``u = target - a_S^T
    lambda``, ``a_S a_S^T lambda = a_S target - b_S``, by a banded Cholesky: a row touches
    at most two robots, so ``a_S a_S^T`` is sparse, and narrow-banded once reordered),
    drop the rows with ``lambda < 0``, add the violated ones, repeat.  Returns only an
    answer that meets every KKT condition to ``WORKING_SET_TOL`` (held rows tight,
    ``lambda >= 0``, every row satisfied): the optimum, which is unique.  None when the
    guess does not lead there in ``ACTIVE_SET_ITERATIONS`` steps or its rows are
    dependent: the general solver takes over.  A step costs one banded factorisation of
    the held rows, far less than the dense solver's setup when the guess is close (the
    last step's active rows: a few change per step), and no BLAS-3 call on a large matrix
    (whose threads stall for milliseconds on a busy machine)."""
    t2 = target.reshape(-1, 2)
    r = t2.shape[0]
    tol = WORKING_SET_TOL * (1.0 + np.abs(b))
    # the non-zero blocks: (row, robot, coefficients), every row's first, then the paired
    # rows' second
    k = len(b)
    block_row = np.concatenate([np.arange(k), rows.paired])
    block_robot = np.concatenate([rows.first, rows.second[rows.paired]])
    block_c = np.concatenate([rows.first_c, rows.second_c[rows.paired]])
    # the rows in an order that keeps a_S a_S^T narrow-banded: by the reverse
    # Cuthill-McKee place of their robots in the graph of the paired rows (a crowd couples
    # only neighbours), so LAPACK's banded Cholesky can factor it (on one thread)
    robot_place = np.arange(r)
    if len(rows.paired):
        ends = np.concatenate([rows.first[rows.paired], rows.second[rows.paired]])
        other = np.concatenate([rows.second[rows.paired], rows.first[rows.paired]])
        by_end = np.argsort(ends, kind="stable")  # compressed rows by hand: no COO
        indptr = np.zeros(r + 1, dtype=np.int32)
        np.cumsum(np.bincount(ends, minlength=r), out=indptr[1:])
        graph = _Solvers.csr_matrix(
            (np.ones(len(ends)), other[by_end].astype(np.int32), indptr), shape=(r, r)
        )
        robot_place[_Solvers.reverse_cuthill_mckee(graph, symmetric_mode=True)] = np.arange(r)
    row_order = np.argsort(
        np.minimum(robot_place[rows.first], robot_place[rows.second]), kind="stable"
    )
    target_lhs = rows.times(t2)
    held = start.copy()
    for _ in range(ACTIVE_SET_ITERATIONS):
        idx = row_order[held[row_order]]  # the held rows, in the banded order
        h = len(idx)
        if h == 0 or h > 2 * r:
            return None
        place = np.full(k, -1)
        place[idx] = np.arange(h)
        mine = place[block_row] >= 0
        e_row, e_robot, e_c = place[block_row[mine]], block_robot[mine], block_c[mine]
        # a_S a_S^T: every two blocks on the same robot, its lower band summed in place
        order = np.argsort(e_robot, kind="stable")
        e_row, e_robot, e_c = e_row[order], e_robot[order], e_c[order]
        counts = np.bincount(e_robot, minlength=r)
        starts = np.cumsum(counts) - counts
        reps = counts[e_robot]
        left = np.repeat(np.arange(len(e_row)), reps)
        offset = np.arange(len(left)) - np.repeat(np.cumsum(reps) - reps, reps)
        right = starts[e_robot][left] + offset
        at_row, at_col = e_row[left], e_row[right]
        lower = at_row >= at_col
        weight = np.einsum("ij,ij->i", e_c[left[lower]], e_c[right[lower]])
        depth = at_row[lower] - at_col[lower]
        band = int(depth.max())
        banded = np.bincount(
            depth * h + at_col[lower], weights=weight, minlength=(band + 1) * h
        ).reshape(band + 1, h)
        factor, info = _Solvers.dpbtrf(banded, lower=1)
        if info == 0:  # a pivot that all but vanished marks a dependent row as well
            small = np.nonzero(factor[0] ** 2 <= DEPENDENT_PIVOT * banded[0])[0]
            info = int(small[0]) + 1 if len(small) else 0
        if info != 0:
            if info < 0:
                return None
            # held row ``info`` depends on the rows before it: let it go; if it binds
            # after all, the next step brings it back
            held = held.copy()
            held[idx[info - 1]] = False
            continue
        lam, info = _Solvers.dpbtrs(factor, target_lhs[idx] - b[idx], lower=1)
        if info != 0:
            return None
        push = lam[e_row][:, None] * e_c
        u = t2 - _columns(
            np.bincount(e_robot, weights=push[:, 0], minlength=r),
            np.bincount(e_robot, weights=push[:, 1], minlength=r),
        )
        slack = rows.times(u) - b
        violated = slack > tol
        negative = lam < 0.0
        if not violated.any() and not negative.any():
            if np.all(np.isfinite(u)) and np.all(np.abs(slack[idx]) <= tol[idx]):
                return u.reshape(-1), held
            return None
        held = held.copy()
        held[idx[negative]] = False
        held |= violated
    return None


def _solve_working_set(target, rows, b, n_coupling, warm, residual):
    """The group's QP ``min |u - target|^2, a u <= b`` solved on a working set: the rows
    ``warm`` (active at the last tick's optimum) or violated by ``target`` (for a small
    group, every coupling row too, the first ``n_coupling``); the rows it leaves out are
    checked at the answer and the violated ones added (the solver warm-started from the
    answer's active rows), until none is.  The optimum of a relaxation that meets every
    row is the optimum (and an infeasible relaxation means infeasible rows).  ``rows`` a
    :class:`_GroupRows`; for a large group (its compact rows) and a warm start,
    :func:`_active_set_newton` from the warm rows first: an answer it returns meets every
    KKT condition.  Returns ``(u, active rows (k,) bool)`` (the rows held with equality)
    or ``(None, None)``."""
    k = b.shape[0]
    if rows.compact is not None and warm.any():
        found = _active_set_newton(target, rows.compact, b, warm)
        if found is not None:
            return found
    a = rows.dense()
    work = warm | (residual > 0.0)
    if rows.compact is None:  # a small group: every coupling row from the start
        work[:n_coupling] = True
    guess = warm
    while True:
        idx = np.nonzero(work)[0]
        x = solve_qp(target, a[idx], b[idx], warm=guess[idx])
        if x is None and len(idx) < k:  # a solver failure on the part: the whole, cold
            x = solve_qp(target, a, b)
            work[:] = True
        if x is None:
            return None, None
        slack = a @ x - b
        out = ~work & (slack > WORKING_SET_TOL * (1.0 + np.abs(b)))
        if not out.any():
            return x, work & (slack >= -ACTIVE_TOL * (1.0 + np.abs(b)))
        work |= out
        guess = slack >= -ACTIVE_TOL * (1.0 + np.abs(b))
