"""The safety filter's test campaign (issue 17's targets): zero contacts, goals reached.

``python -m benchmarks.safety_campaign [--quick] [--jobs N] [--out FILE] [--case ID ...]
[--records FILE] [--from-records FILE]``

(``--jobs`` worker processes, default 2; ``--case`` reruns one case alone, its full record in
the output; ``--records`` appends every case's full record to a JSON-lines file as it ends,
``--from-records`` summarises such a file again without running anything.)

Every case is a lockstep scenario (:func:`sim.runner.run_scenario`, the filter on, EV3
robots of body radius 0.10 m, the ``[safety]`` defaults), built from a dict with
:func:`sim.scenario.parse_scenario` and seeded from its id alone, so any case reruns on its
own (``--case swap-0007``) and the whole campaign is reproducible (only wall times vary).
Categories:

* ``random`` - 2, 3, 5 and 10 robots at random non-overlapping starts (random headings,
  some starts inside the filter's margin) in a square of a few square metres, with goals
  that are random places, a permutation of the robots' own places, or the mirror image of
  the starts (paths cross).  Even cases: the cluster-space PD (kind ``n``, constant
  reference ``cluster.forward(goal)[:n_pose]``); odd cases: :class:`GoToGoal`.
* ``swap`` - antipodal swaps of 4-10 robots on a circle (neighbour gap 0.50-0.70 m, well
  above the filter's 0.33 m between look-ahead points), :class:`GoToGoal` (in cluster
  space an antipodal swap is only a rotation of the ring by pi: nothing would cross).
  Completion time = the first time after which every robot stays within
  ``GOAL_TOLERANCE_M`` of its goal; ``ratio`` = that time over the same scenario's with
  ``[safety] enabled = false`` (the straight-line time: the simulator has no body contact,
  robots pass through each other).
* ``obstacles`` - a formation of 2-4 robots (cluster PD, kind ``n``) follows a clamped
  waypoints spline (ends at rest) through a field of random circles and one or two convex
  polygons inside an ``[arena]``; obstacles stand at least ``PASSAGE_M`` apart (edge to
  edge, and from the walls), so a robot always has a passage, but they may stand on the
  path.  Goal = the robots' places of the reference's end.
* ``kinds`` - every controller kind (velocity actuation) with two robots (``two`` cluster,
  told ``d_c = 0.04``: centres 8 cm apart) and three (``three`` cluster, a triangle of
  8 cm sides), under a constant and a moving (line) reference: bodies of 0.20 m cannot get
  there, so there is no goal, only the zero-contact requirement.
* ``faults`` - a share of the cases above (``faults-<id>``) with ``[[faults]]`` on every
  robot's link for the whole run: loss 0.2, delay 0.05 s, jitter 0.01 s, both directions.

Contacts are counted from ground truth at every coordinator tick (25 ms): robot-robot
``collisions`` (distinct events per pair: centre distance below the sum of the radii),
``obstacle_penetrations`` (per robot and obstacle, the arena's edge one obstacle;
:func:`coordinator.world.obstacle_gaps` below zero).  Goal reached = every robot within
``GOAL_TOLERANCE_M`` of its goal at the end of the run.  An *unresolved deadlock* is a
missed goal where the robots that miss it have moved less than ``STALL_M`` in the last
``STALL_WINDOW_S`` while the filter acted on one of them at least.

The JSON summary (stdout, and ``--out``): per category and overall ``runs``, ``contacts``
(``collisions``, ``obstacle_penetrations``, ``total``: target zero), ``min_separation_m``,
``min_obstacle_clearance_m``, ``goal`` (``runs_with_goal``, ``reached``, ``fraction``:
target >= 0.99), ``unresolved_deadlocks``, the filter's counters (``deadlocks``,
``failures``, ``recoveries``, ``singular_escapes``), wall time; the swap ratios (p50, p90,
max, per robot count; target <= 1.8 for 10 robots); ``failing`` (every case that missed a
target: id, seed, category, what failed, trajectory facts); ``cases`` (one compact row per
run); the CPU model.  Exit code 0 when every target was met, 1 otherwise.
"""

from __future__ import annotations

import json
import math
import sys
import time
import traceback
from collections.abc import Sequence
from typing import Any

import numpy as np

from benchmarks.campaign import campaign_parser, checked_ids, run_cases, run_facts
from coordinator.cluster import ClusterDefinition, SingularConfigurationError, make_cluster_for
from coordinator.controllers import CONTROLLER_KINDS
from coordinator.reference import make_reference
from coordinator.world import obstacle_gaps
from sim.metrics import CONTACT_KEYS

__all__ = [
    "BODY_RADIUS_M",
    "FAULTS",
    "GOAL_TOLERANCE_M",
    "GoToGoal",
    "build_case",
    "case_ids",
    "completion_time",
    "contact_facts",
    "main",
    "run_case",
    "summarise",
]

#: every robot's body radius, m (the EV3 driving base)
BODY_RADIUS_M = 0.10
#: a robot is at its goal within this distance (axle to goal), m
GOAL_TOLERANCE_M = 0.05
#: the swap target: completion time over straight-line time, 10 robots
SWAP_RATIO_TARGET = 1.8
#: the goal target: share of the runs with a goal that reach it
GOAL_FRACTION_TARGET = 0.99
#: a missed goal is a deadlock when its robots moved less than this ... m
STALL_M = 0.02
#: ... in this last part of the run, s
STALL_WINDOW_S = 2.0
#: smallest edge-to-edge gap between obstacles, and between an obstacle and a wall, m
PASSAGE_M = 0.6
#: the fault model of the ``faults`` category, on every robot for the whole run
FAULTS = {"loss": 0.2, "delay_s": 0.05, "jitter_s": 0.01, "direction": "both"}
#: the go-to-goal controller's top speed, m/s
GOTO_SPEED_MPS = 0.2
#: the coordinator's control period, s
CONTROL_PERIOD_S = 0.025
#: the campaign's base seed: a case's randomness is drawn from (BASE_SEED, category, index)
BASE_SEED = 17

#: number of cases per category (full campaign, quick mode)
FULL_COUNTS = {"random": 500, "swap": 100, "obstacles": 100}
QUICK_COUNTS = {"random": 3, "swap": 2, "obstacles": 2}  # (quick: no 10-robot random case)
#: which base cases also run under faults: index % every == 0
FAULT_EVERY = {"random": 8, "swap": 5, "obstacles": 5}
#: robots per random case (cycled) and per swap case (cycled: 10 robots weighted)
RANDOM_SIZES = (2, 3, 5, 10, 2, 3, 5)
SWAP_SIZES = (4, 5, 6, 7, 8, 9, 10, 10, 10, 10)
_CATEGORY_CODE = {"random": 1, "swap": 2, "obstacles": 3, "kinds": 4}


# -- the benchmark's per-robot go-to-goal controller --------------------------------------------
class GoToGoal:
    """Per-robot go-to-goal (the Robotarium's swap figure is for this, not for a cluster
    controller).  Implements the controller interface of :mod:`coordinator.controllers`.

    Each robot's goal is its place in ``cluster.inverse`` of the reference pose; its
    look-ahead point (``lookahead_m`` ahead of the axle) is driven straight at the goal,
    ``u = gain (goal - p)`` saturated at ``speed_mps``, and turned into a unicycle twist
    ``v = cos(theta) u_x + sin(theta) u_y``, ``w = (-sin(theta) u_x + cos(theta) u_y) / l``.
    ``cluster`` the cluster definition, ``speed_mps`` (m/s), ``gain`` (1/s),
    ``lookahead_m`` (m).  Memory: the last regular cluster vector (for ``info`` while the
    robots pass a singular configuration of the cluster map, as they do with the filter off).
    """

    output = "twist"

    def __init__(
        self,
        cluster: ClusterDefinition,
        speed_mps: float = GOTO_SPEED_MPS,
        gain: float = 1.0,
        lookahead_m: float = 0.03,
    ) -> None:
        self.cluster = cluster
        self.speed_mps = float(speed_mps)
        self.gain = float(gain)
        self.lookahead_m = float(lookahead_m)

    def initial_memory(self) -> Any:
        """No cluster vector seen yet."""
        return None

    def goals(self, reference_pose: Any) -> np.ndarray:
        """The robots' goal places ``(n, 2)`` (m) of the reference pose (``n_pose`` values)."""
        cluster = self.cluster
        c = np.zeros(cluster.size)
        c[: cluster.n_pose] = np.asarray(reference_pose, dtype=float)[: cluster.n_pose]
        return np.asarray(cluster.inverse(c), dtype=float).reshape(-1, 3)[:, :2]

    def step(
        self, memory: Any, measurement: Any, reference: Any, dt_s: float
    ) -> tuple[np.ndarray, Any, dict[str, Any]]:
        """One period: ``(command (n, 2) [v_mps, w_radps], memory, info)``; ``info`` has
        ``cluster`` (c of the measurement) and ``error`` (E_c)."""
        r = np.asarray(getattr(measurement, "r", measurement), dtype=float).reshape(-1)
        poses = r.reshape(-1, 3)
        c_d = np.asarray(reference[0], dtype=float)
        goals = self.goals(c_d)
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        p = poses[:, :2] + self.lookahead_m * np.stack([c, s], axis=1)
        u = self.gain * (goals - p)
        norm = np.hypot(u[:, 0], u[:, 1])
        scale = np.minimum(1.0, self.speed_mps / np.maximum(norm, 1e-12))
        u *= scale[:, None]
        command = np.stack(
            [c * u[:, 0] + s * u[:, 1], (-s * u[:, 0] + c * u[:, 1]) / self.lookahead_m], axis=1
        )
        try:
            cluster_now = np.asarray(self.cluster.forward(r), dtype=float)
        except SingularConfigurationError:
            cluster_now = memory if memory is not None else np.zeros(self.cluster.size)
        error = self.cluster.pose_error(c_d, cluster_now)
        return command, cluster_now, {"cluster": cluster_now, "error": error}


# -- case generation -----------------------------------------------------------------------------
def _rng(category: str, index: int, base_seed: int) -> np.random.Generator:
    return np.random.default_rng([base_seed, _CATEGORY_CODE[category], index])


def _robots(poses: Sequence[Sequence[float]]) -> list[dict[str, Any]]:
    return [
        {"id": "r%d" % (i + 1), "pose": [float(v) for v in pose], "body_radius_m": BODY_RADIUS_M}
        for i, pose in enumerate(poses)
    ]


def _spread_points(
    rng: np.random.Generator, n: int, side_m: float, spacing_m: float, tries: int = 4000
) -> np.ndarray | None:
    """``n`` points in ``[0, side]^2`` at least ``spacing_m`` apart (None if none found)."""
    points: list[np.ndarray] = []
    for _ in range(tries):
        q = rng.uniform(0.0, side_m, size=2)
        if all(np.hypot(*(q - o)) >= spacing_m for o in points):
            points.append(q)
            if len(points) == n:
                return np.array(points)
    return None


def _regular_n(xy: np.ndarray) -> bool:
    """Robot 1 far enough from the centroid for the ``n`` cluster map to be regular."""
    return bool(np.hypot(*(xy[0] - xy.mean(axis=0))) >= 0.05)


def _base(name: str, seed: int, duration_s: float, kind: str, robots, controller, reference):
    return {
        "name": name,
        "duration_s": float(round(duration_s, 3)),
        "seed": int(seed),
        "cluster": {"kind": kind, "control_period_s": CONTROL_PERIOD_S},
        "robots": robots,
        "controller": controller,
        "reference": reference,
    }


def _constant_reference(cluster: ClusterDefinition, goal_xy: np.ndarray) -> dict[str, Any]:
    r = np.column_stack([goal_xy, np.zeros(len(goal_xy))]).reshape(-1)
    pose = np.asarray(cluster.forward(r), dtype=float)[: cluster.n_pose]
    return {"kind": "constant", "pose": [float(v) for v in pose]}


def _random_case(index: int, base_seed: int) -> dict[str, Any]:
    rng = _rng("random", index, base_seed)
    n = RANDOM_SIZES[index % len(RANDOM_SIZES)]
    controller = "cluster-pd" if index % 2 == 0 else "goto"
    goal_mode = ("random", "permutation", "mirror")[(index // 2) % 3]
    side = 0.6 * math.sqrt(n) + 0.6
    # goals must be reachable under the filter: their look-ahead points can be 0.33 m apart
    # at the least (2 x (0.10 + 0.04) + 0.05), so goals stand >= 0.45 m apart; a random-goal
    # case may start closer (bodies only 0.02 m apart: inside the filter's margin)
    start_spacing = 0.22 if goal_mode == "random" else 0.45
    for _ in range(200):
        starts = _spread_points(rng, n, side, start_spacing)
        if starts is None:
            continue
        if goal_mode == "random":
            goals = _spread_points(rng, n, side, 0.45)
            if goals is None:
                continue
        elif goal_mode == "permutation":
            perm = rng.permutation(n)
            while n > 1 and np.any(perm == np.arange(n)):  # every robot moves (a derangement)
                perm = rng.permutation(n)
            goals = starts[perm]
        else:  # mirror image across the vertical line through the centroid: paths cross
            goals = starts.copy()
            goals[:, 0] = 2.0 * starts[:, 0].mean() - starts[:, 0]
            if np.min(np.hypot(*(goals - starts).T)) < 0.1:  # a robot on the axis: move it
                continue
        if _regular_n(starts) and _regular_n(goals):
            break
    else:  # pragma: no cover - the square is roomy
        raise RuntimeError("random-%04d: no regular start/goal found" % index)
    headings = rng.uniform(-math.pi, math.pi, size=n)
    cluster = make_cluster_for("n", n)
    longest = float(np.max(np.hypot(*(goals - starts).T)))
    duration = 10.0 + 1.8 * longest / GOTO_SPEED_MPS
    scenario = _base(
        "random-%04d" % index,
        index,
        duration,
        "n",
        _robots(np.column_stack([starts, headings])),
        {"kind": "pd"},
        _constant_reference(cluster, goals),
    )
    return {
        "category": "random",
        "n": n,
        "controller": controller,
        "goal_mode": goal_mode,
        "scenario": scenario,
        "goals": goals.tolist(),
    }


def _swap_case(index: int, base_seed: int) -> dict[str, Any]:
    rng = _rng("swap", index, base_seed)
    n = SWAP_SIZES[index % len(SWAP_SIZES)]
    gap = rng.uniform(0.50, 0.70)  # neighbour centre distance, m
    radius = max(0.6, gap / (2.0 * math.sin(math.pi / n)))
    phase = rng.uniform(-math.pi, math.pi)
    angles = phase + 2.0 * math.pi * np.arange(n) / n
    starts = radius * np.column_stack([np.cos(angles), np.sin(angles)])
    goals = -starts
    headings = angles + math.pi + rng.uniform(-0.3, 0.3, size=n)  # roughly at the centre
    cluster = make_cluster_for("n", n)
    straight_s = 2.0 * radius / GOTO_SPEED_MPS
    scenario = _base(
        "swap-%04d" % index,
        index,
        6.0 + 2.4 * straight_s,
        "n",
        _robots(np.column_stack([starts, headings])),
        {"kind": "pd"},
        _constant_reference(cluster, goals),
    )
    return {
        "category": "swap",
        "n": n,
        "controller": "goto",
        "goal_mode": "antipodal",
        "radius_m": radius,
        "neighbour_gap_m": gap,
        "scenario": scenario,
        "goals": goals.tolist(),
        "straight_duration_s": 5.0 + 1.3 * straight_s,
    }


_TEMPLATES = {  # body-frame places (u, w) of the formations, robot 1 on +u (it leads)
    2: ((0.25, 0.0), (-0.25, 0.0)),
    3: ((0.30, 0.0), (-0.15, 0.26), (-0.15, -0.26)),
    4: ((0.30, 0.0), (0.0, 0.30), (-0.30, 0.0), (0.0, -0.30)),
}


def _polygon(rng: np.random.Generator, center: np.ndarray, radius: float) -> list[list[float]]:
    k = int(rng.integers(3, 7))
    start = rng.uniform(0.0, 2.0 * math.pi)
    angles = start + 2.0 * math.pi * np.arange(k) / k  # counter-clockwise, convex
    return [
        [float(center[0] + radius * math.cos(a)), float(center[1] + radius * math.sin(a))]
        for a in angles
    ]


def _obstacle_case(index: int, base_seed: int) -> dict[str, Any]:
    rng = _rng("obstacles", index, base_seed)
    n = 2 + index % 3
    cluster = make_cluster_for("n", n)
    scale = rng.uniform(1.0, 1.3)
    template = np.array(_TEMPLATES[n]) * scale
    r0 = np.column_stack([template, np.zeros(n)]).reshape(-1)
    shape = np.asarray(cluster.forward(r0), dtype=float)[3 : cluster.n_pose]
    length = 4.0
    waypoints = [
        [0.0, 0.0],
        [length / 3.0, float(rng.uniform(-0.4, 0.4))],
        [2.0 * length / 3.0, float(rng.uniform(-0.4, 0.4))],
        [length, float(rng.uniform(-0.4, 0.4))],
    ]
    reference = {
        "kind": "waypoints",
        "waypoints_m": waypoints,
        "speed_mps": 0.15,
        "shape": [float(v) for v in shape],
        "heading_rad": "path",
    }
    ref = make_reference(reference, cluster.n_pose)
    t_end = float(ref.knot_times_s[-1])

    def places(t_s: float) -> np.ndarray:
        c = np.zeros(cluster.size)
        c[: cluster.n_pose] = ref.evaluate(t_s)[0]
        return np.asarray(cluster.inverse(c), dtype=float).reshape(-1, 3)

    start = places(0.0)
    goal = places(t_end)[:, :2]
    arena = [-1.0, length + 1.0, -1.6, 1.6]
    keep_clear = np.vstack([start[:, :2], goal])
    # (centre, bounding radius, table)
    placed: list[tuple[np.ndarray, float, dict[str, Any]]] = []
    wanted_polygons = int(rng.integers(1, 3))
    wanted_circles = int(rng.integers(3, 7))
    for kind, count in (("polygon", wanted_polygons), ("circle", wanted_circles)):
        made = 0
        for _ in range(400):
            if made == count:
                break
            centre = np.array([rng.uniform(0.8, length - 0.8), rng.uniform(-1.2, 1.2)])
            bound = float(rng.uniform(0.12, 0.25) if kind == "polygon" else rng.uniform(0.08, 0.22))
            walls = min(
                centre[0] - arena[0],
                arena[1] - centre[0],
                centre[1] - arena[2],
                arena[3] - centre[1],
            )
            if walls - bound < PASSAGE_M:
                continue
            if any(np.hypot(*(centre - c)) - bound - b < PASSAGE_M for c, b, _ in placed):
                continue
            if np.min(np.hypot(*(keep_clear - centre).T)) - bound - BODY_RADIUS_M < 0.25:
                continue
            if kind == "polygon":
                table = {"kind": "polygon", "points": _polygon(rng, centre, bound)}
            else:
                table = {"kind": "circle", "center": [float(v) for v in centre], "radius_m": bound}
            placed.append((centre, bound, table))
            made += 1
    scenario = _base(
        "obstacles-%04d" % index,
        index,
        t_end + 12.0,
        "n",
        _robots(start),
        {"kind": "pd"},
        reference,
    )
    scenario["obstacles"] = [table for _, _, table in placed]
    scenario["arena"] = {"bounds": arena}
    return {
        "category": "obstacles",
        "n": n,
        "controller": "cluster-pd",
        "goal_mode": "path-end",
        "scenario": scenario,
        "goals": goal.tolist(),
        "obstacle_count": len(placed),
    }


#: the kinds category: (controller kind, robots, reference variant)
KIND_CASES = tuple(
    (kind, n, variant) for kind in CONTROLLER_KINDS for n in (2, 3) for variant in ("const", "line")
)


def _kinds_case(kind: str, n: int, variant: str, base_seed: int) -> dict[str, Any]:
    index = KIND_CASES.index((kind, n, variant))
    rng = _rng("kinds", index, base_seed)
    heading = math.pi / 2.0
    if n == 2:
        cluster = make_cluster_for("two", 2)
        start_c = [0.0, 0.0, heading, 0.30, heading, heading]
        squeeze = [0.04]  # d_c: centres 8 cm apart (bodies 20 cm across)
    else:
        cluster = make_cluster_for("three", 3)
        start_c = [0.0, 0.0, heading, math.pi / 3.0, 0.6, 0.6, heading, heading, heading]
        squeeze = [math.pi / 3.0, 0.08, 0.08]  # an equilateral triangle of 8 cm sides
    starts = np.asarray(cluster.inverse(start_c), dtype=float).reshape(-1, 3)
    starts[:, 2] += rng.uniform(-0.2, 0.2, size=n)
    if variant == "const":
        reference = {"kind": "constant", "pose": [0.0, 0.0, heading, *squeeze]}
    else:
        reference = {
            "kind": "line",
            "origin": [0.0, 0.0],
            "velocity_mps": [0.0, 0.05],
            "heading_rad": heading,
            "shape": squeeze,
        }
    scenario = _base(
        "kinds-%s-%d-%s" % (kind, n, variant),
        index,
        20.0,
        "two" if n == 2 else "three",
        _robots(starts),
        {"kind": kind},
        reference,
    )
    return {
        "category": "kinds",
        "n": n,
        "controller": kind,
        "goal_mode": "squeeze (not applicable: bodies cannot get there)",
        "scenario": scenario,
        "goals": None,
    }


def case_ids(counts: dict[str, int]) -> list[str]:
    """Every case id of a campaign with ``counts`` cases per base category (``random``,
    ``swap``, ``obstacles``): those, the ``kinds`` cases, then the ``faults`` copies."""
    ids = []
    for category in ("random", "swap", "obstacles"):
        ids += ["%s-%04d" % (category, i) for i in range(counts[category])]
    ids += ["kinds-%s-%d-%s" % case for case in KIND_CASES]
    for category in ("random", "swap", "obstacles"):
        every = FAULT_EVERY[category]
        ids += ["faults-%s-%04d" % (category, i) for i in range(counts[category]) if i % every == 0]
    return ids


def build_case(case_id: str, base_seed: int = BASE_SEED) -> dict[str, Any]:
    """The case named ``case_id`` (see :func:`case_ids`): ``category``, ``n``, ``controller``
    (``cluster-pd``, ``goto`` or a controller kind), ``scenario`` (the dict for
    :func:`sim.scenario.parse_scenario`), ``goals`` ((n, 2) list, m, or None) and, for
    swaps, ``straight_duration_s``.  ValueError for an unknown id."""
    faulted = case_id.startswith("faults-")
    base_id = case_id[len("faults-") :] if faulted else case_id
    parts = base_id.split("-")
    try:
        if parts[0] == "kinds" and len(parts) == 4:
            case = _kinds_case(parts[1], int(parts[2]), parts[3], base_seed)
        elif parts[0] in ("random", "swap", "obstacles") and len(parts) == 2:
            builder = {"random": _random_case, "swap": _swap_case, "obstacles": _obstacle_case}
            case = builder[parts[0]](int(parts[1]), base_seed)
        else:
            raise ValueError
    except (ValueError, KeyError):
        raise ValueError("unknown case id %r" % case_id) from None
    if faulted and case["category"] == "kinds":
        raise ValueError("unknown case id %r (kinds cases run without faults)" % case_id)
    case["id"] = case_id
    case["seed"] = case["scenario"]["seed"]
    case["base_seed"] = base_seed
    if faulted:
        scenario = case["scenario"]
        scenario["name"] = case_id
        duration = scenario["duration_s"]
        scenario["faults"] = [
            {"robot": robot["id"], "start_s": 0.0, "end_s": duration, **FAULTS}
            for robot in scenario["robots"]
        ]
        case["base_category"] = case["category"]
        case["category"] = "faults"
        case.pop("straight_duration_s", None)  # the swap ratio is the fault-free cases'
    return case


# -- measuring a run -----------------------------------------------------------------------------
def completion_time(t_s: np.ndarray, xy: np.ndarray, goals: np.ndarray) -> float | None:
    """First time after which every robot stays within ``GOAL_TOLERANCE_M`` of its goal
    (``xy`` (k, n, 2) truth, ``goals`` (n, 2)); None if the last sample is outside."""
    far = np.max(np.hypot(*(xy - goals[None]).transpose(2, 0, 1)), axis=1) > GOAL_TOLERANCE_M
    if len(far) == 0 or far[-1]:
        return None
    outside = np.nonzero(far)[0]
    return float(t_s[0]) if len(outside) == 0 else float(t_s[outside[-1] + 1])


def _events(below: np.ndarray) -> int:
    """Distinct contact events in a (k, m) boolean array: rising edges per column (a
    contact in the first sample counts)."""
    if below.size == 0:
        return 0
    padded = np.vstack([np.zeros((1, below.shape[1]), dtype=bool), below])
    return int(np.count_nonzero(padded[1:] & ~padded[:-1]))


def contact_facts(trace: Any, world: Any, radii: np.ndarray, ids: Sequence[str]) -> dict[str, Any]:
    """Contacts from ground truth: ``collisions``, ``min_separation_m`` (smallest body gap),
    ``obstacle_penetrations``, ``min_obstacle_clearance_m`` (None without a world) and,
    when there was a contact, ``first_contact`` (time, what, gap)."""
    xy = trace.truth[:, :, :2]
    t = trace.t_s
    n = xy.shape[1]
    ii, jj = np.triu_indices(n, 1)
    gaps = np.hypot(*(xy[:, ii] - xy[:, jj]).transpose(2, 0, 1)) - (radii[ii] + radii[jj])[None]
    out: dict[str, Any] = {
        "collisions": _events(gaps < 0.0),
        "min_separation_m": float(gaps.min()),
        "obstacle_penetrations": 0,
        "min_obstacle_clearance_m": None,
    }
    first = []
    if out["collisions"]:
        k, p = np.argwhere(gaps < 0.0)[0]
        first.append((float(t[k]), "%s-%s" % (ids[ii[p]], ids[jj[p]]), float(gaps[k, p])))
    if not world.empty:
        from coordinator.world import obstacle_names

        names = obstacle_names(world)
        og = np.array([obstacle_gaps(world, xy[k], radii) for k in range(len(t))])  # (k, n, m)
        out["obstacle_penetrations"] = _events((og < 0.0).reshape(len(t), -1))
        out["min_obstacle_clearance_m"] = float(og.min())
        if out["obstacle_penetrations"]:
            k, i, j = np.argwhere(og < 0.0)[0]
            first.append((float(t[k]), "%s-%s" % (ids[i], names[j]), float(og[k, i, j])))
    if first:
        when, what, gap = min(first)
        out["first_contact"] = {"t_s": round(when, 3), "what": what, "gap_m": round(gap, 4)}
    return out


def _deadlocked(goal: dict[str, Any]) -> bool:
    """A missed goal is an unresolved deadlock when every robot that misses it has stopped
    (moved less than ``STALL_M`` in the last ``STALL_WINDOW_S``) and the filter acts on at
    least one of them (the others may be held off their goals by the cluster controller,
    which spreads a stuck robot's error over the formation)."""
    missing = goal.get("missing") or []
    key = "moved_last_%gs_m" % STALL_WINDOW_S
    return bool(
        missing
        and all(m[key] < STALL_M for m in missing)
        and any(m["filter_acting"] for m in missing)
    )


def _goal_missed(goal: dict[str, Any]) -> str:
    """The failure text of a missed goal."""
    return "goal missed (%s, worst robot %.3f m off)" % (
        "unresolved deadlock" if _deadlocked(goal) else "not stalled",
        goal["final_max_error_m"],
    )


def _refresh(record: dict[str, Any]) -> dict[str, Any]:
    """A record with its deadlock verdict (and failure text) by today's definition (records
    of an earlier run, read back with --from-records, may carry an older one)."""
    goal = record.get("goal")
    if goal is None or goal.get("reached", True):
        return record
    record = dict(record, goal=dict(goal, unresolved_deadlock=_deadlocked(goal)))
    record["failed"] = [
        _goal_missed(goal) if text.startswith("goal missed") else text for text in record["failed"]
    ]
    return record


def _goal_facts(result: Any, goals: np.ndarray) -> dict[str, Any]:
    trace = result.trace
    t, xy = trace.t_s, trace.truth[:, :, :2]
    final = np.hypot(*(xy[-1] - goals).T)
    missing = np.nonzero(final > GOAL_TOLERANCE_M)[0]
    facts: dict[str, Any] = {
        "reached": bool(len(missing) == 0),
        "final_max_error_m": round(float(final.max()), 4),
        "completion_s": completion_time(t, xy, goals),
    }
    if len(missing):
        window = max(1, int(round(STALL_WINDOW_S / CONTROL_PERIOD_S)))
        moved = np.hypot(*(xy[-1, missing] - xy[-window - 1, missing]).T)
        acting = trace.safety_active[-window:, missing].any(axis=0)
        ids = result.scenario.robot_ids
        radii = np.array([r.body_radius_m for r in result.scenario.robots])
        facts["missing"] = [
            {
                "robot": ids[i],
                "error_m": round(float(final[i]), 3),
                "at": [round(float(v), 3) for v in xy[-1, i]],
                "goal": [round(float(v), 3) for v in goals[i]],
                "moved_last_%gs_m" % STALL_WINDOW_S: round(float(m), 4),
                "filter_acting": bool(a),
                "nearest": _nearest(result, xy[-1], radii, final, goals, i),
            }
            for i, m, a in zip(missing.tolist(), moved.tolist(), acting.tolist())
        ]
        facts["unresolved_deadlock"] = _deadlocked(facts)
    else:
        facts["unresolved_deadlock"] = False
    return facts


def _nearest(
    result: Any, xy: np.ndarray, radii: np.ndarray, final: np.ndarray, goals: np.ndarray, i: int
) -> list[dict[str, Any]]:
    """What stands round robot ``i`` at the end: the two nearest robots (body gap, their
    own goal error, whether they stand between it and its goal) and the nearest obstacle."""
    ids = result.scenario.robot_ids
    to_goal = goals[i] - xy[i]
    length = float(np.hypot(*to_goal))
    out = []
    gaps = np.hypot(*(xy - xy[i]).T) - radii - radii[i]
    for j in [j for j in np.argsort(gaps).tolist() if j != i][:2]:
        along = float((xy[j] - xy[i]) @ to_goal) / length if length > 0 else 0.0
        out.append(
            {
                "robot": ids[j],
                "gap_m": round(float(gaps[j]), 3),
                "its_goal_error_m": round(float(final[j]), 3),
                "ahead_on_the_way_m": round(along, 3),
            }
        )
    world = result.scenario.world
    if not world.empty:
        from coordinator.world import obstacle_names

        og = obstacle_gaps(world, xy[i : i + 1], radii[i : i + 1])[0]
        k = int(np.argmin(og))
        out.append({"obstacle": obstacle_names(world)[k], "gap_m": round(float(og[k]), 3)})
    return out


def _run(case: dict[str, Any], scenario_dict: dict[str, Any]) -> Any:
    from sim.runner import run_scenario
    from sim.scenario import parse_scenario

    scenario = parse_scenario(scenario_dict)
    controller = None
    if case["controller"] == "goto":
        controller = GoToGoal(make_cluster_for(scenario.cluster_kind, len(scenario.robots)))
    return run_scenario(scenario, controller=controller)


def run_case(case_id: str, base_seed: int = BASE_SEED) -> dict[str, Any]:
    """Run one case; its record (JSON-ready): the case's description, ``contacts``,
    ``goal`` (None where not applicable), ``safety`` counters, the swap's
    ``straight_s`` / ``ratio``, ``failed`` (what missed a target: [] when none), wall time."""
    wall = time.perf_counter()
    case = build_case(case_id, base_seed)
    record: dict[str, Any] = {
        key: case[key]
        for key in ("id", "category", "seed", "n", "controller", "goal_mode")
        if key in case
    }
    record["base_seed"] = base_seed
    if "base_category" in case:
        record["base_category"] = case["base_category"]
    scenario = case["scenario"]
    record["duration_s"] = scenario["duration_s"]
    record["obstacles"] = len(scenario.get("obstacles", ()))
    failed: list[str] = []
    try:
        result = _run(case, scenario)
        radii = np.array([r.body_radius_m for r in result.scenario.robots])
        contacts = contact_facts(
            result.trace, result.scenario.world, radii, result.scenario.robot_ids
        )
        record["contacts"] = contacts
        record["safety"] = dict(result.metrics["safety"])
        record["safety_active_fraction"] = round(
            float(result.trace.safety_active.any(axis=1).mean()), 4
        )
        runner = {k: result.metrics[k] for k in CONTACT_KEYS if k in result.metrics}
        if runner:
            record["runner_metrics"] = runner
            mine = (contacts["collisions"], contacts["obstacle_penetrations"])
            theirs = (runner.get("collisions"), runner.get("obstacle_penetrations"))
            if theirs != mine:  # sim.metrics.contact_metrics counts the same events
                failed.append("contact counts differ from the runner's: %s vs %s" % (mine, theirs))
        if contacts["collisions"]:
            failed.append("%d robot-robot collision(s)" % contacts["collisions"])
        if contacts["obstacle_penetrations"]:
            failed.append("%d obstacle/arena penetration(s)" % contacts["obstacle_penetrations"])
        if case["goals"] is not None:
            goals = np.asarray(case["goals"], dtype=float)
            record["goal"] = _goal_facts(result, goals)
            if not record["goal"]["reached"]:
                failed.append(_goal_missed(record["goal"]))
        else:
            record["goal"] = None
        if "straight_duration_s" in case:
            straight = dict(scenario)
            straight["duration_s"] = round(case["straight_duration_s"], 3)
            straight["safety"] = {"enabled": False}
            line = _run(case, straight)
            goals = np.asarray(case["goals"], dtype=float)
            straight_s = completion_time(line.trace.t_s, line.trace.truth[:, :, :2], goals)
            record["straight_s"] = straight_s
            done = record["goal"]["completion_s"]
            record["ratio"] = (
                round(done / straight_s, 4) if done is not None and straight_s else None
            )
            if record["ratio"] is not None and record["ratio"] > SWAP_RATIO_TARGET:
                failed.append(
                    "swap ratio %.3f > %.1f (%.2f s vs %.2f s straight)"
                    % (record["ratio"], SWAP_RATIO_TARGET, done, straight_s)
                )
    except Exception as exc:  # a crash is a failing case, reported with its traceback tail
        failed.append("error: %s: %s" % (type(exc).__name__, exc))
        record["traceback"] = traceback.format_exc().splitlines()[-6:]
    record["failed"] = failed
    record["wall_s"] = round(time.perf_counter() - wall, 3)
    return record


# -- the summary ---------------------------------------------------------------------------------
def _quantiles(values: Sequence[float]) -> dict[str, Any]:
    if not values:
        return {"count": 0}
    arr = np.asarray(values, dtype=float)
    return {
        "count": int(len(arr)),
        "p50": round(float(np.percentile(arr, 50)), 4),
        "p90": round(float(np.percentile(arr, 90)), 4),
        "max": round(float(arr.max()), 4),
        "min": round(float(arr.min()), 4),
    }


def _block(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in records if "contacts" in r]
    collisions = sum(r["contacts"]["collisions"] for r in ok)
    penetrations = sum(r["contacts"]["obstacle_penetrations"] for r in ok)
    clearances = [
        r["contacts"]["min_obstacle_clearance_m"]
        for r in ok
        if r["contacts"]["min_obstacle_clearance_m"] is not None
    ]
    with_goal = [r for r in ok if r.get("goal") is not None]
    reached = sum(1 for r in with_goal if r["goal"]["reached"])
    counters = {
        key: sum(int(r["safety"].get(key, 0)) for r in ok)
        for key in ("deadlocks", "failures", "recoveries", "singular_escapes")
    }
    return {
        "runs": len(records),
        "errors": len(records) - len(ok),
        "contacts": {
            "collisions": collisions,
            "obstacle_penetrations": penetrations,
            "total": collisions + penetrations,
            "runs_with_contact": sum(
                1
                for r in ok
                if r["contacts"]["collisions"] + r["contacts"]["obstacle_penetrations"]
            ),
        },
        "min_separation_m": round(min(r["contacts"]["min_separation_m"] for r in ok), 4)
        if ok
        else None,
        "min_obstacle_clearance_m": round(min(clearances), 4) if clearances else None,
        "goal": {
            "runs_with_goal": len(with_goal),
            "reached": reached,
            "fraction": round(reached / len(with_goal), 4) if with_goal else None,
        },
        "unresolved_deadlocks": sum(1 for r in with_goal if _deadlocked(r["goal"])),
        "safety": counters,
        "runs_with_filter_failure": sum(1 for r in ok if r["safety"].get("failures", 0)),
        "safety_active_fraction_p50": round(
            float(np.median([r["safety_active_fraction"] for r in ok])), 4
        )
        if ok
        else None,
        "wall_s": round(sum(r["wall_s"] for r in records), 2),
    }


def _compact(r: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"id": r["id"], "n": r.get("n"), "controller": r.get("controller")}
    if "contacts" in r:
        c = r["contacts"]
        row["contacts"] = c["collisions"] + c["obstacle_penetrations"]
        row["min_sep_m"] = round(c["min_separation_m"], 4)
        if c["min_obstacle_clearance_m"] is not None:
            row["min_clear_m"] = round(c["min_obstacle_clearance_m"], 4)
        if r.get("goal") is not None:
            row["reached"] = r["goal"]["reached"]
            row["done_s"] = r["goal"]["completion_s"]
        if "ratio" in r:
            row["ratio"] = r["ratio"]
        s = r["safety"]
        row["dl"] = s.get("deadlocks", 0)
        if s.get("failures") or s.get("recoveries") or s.get("singular_escapes"):
            row["fail/rec/sing"] = [
                s.get("failures"),
                s.get("recoveries"),
                s.get("singular_escapes"),
            ]
    row["wall_s"] = r["wall_s"]
    return row


def summarise(records: Sequence[dict[str, Any]], wall_s: float, jobs: int, mode: str):
    """The campaign's JSON summary of its case records (see the module docstring);
    ``wall_s`` the run's wall time, s, ``jobs`` its worker processes, ``mode`` ``"full"``,
    ``"quick"`` or ``"cases"`` (``--case``)."""
    records = sorted((_refresh(r) for r in records), key=lambda r: r["id"])
    categories = {}
    for category in ("random", "swap", "obstacles", "kinds", "faults"):
        chosen = [r for r in records if r["category"] == category]
        block = _block(chosen)
        if category == "kinds":
            block["goal"]["note"] = (
                "not applicable: the robots are told to squeeze below their bodies"
            )
            block["controller_kinds"] = sorted({r["controller"] for r in chosen})
        if category == "faults":
            block["faults"] = dict(FAULTS, on="every robot, the whole run")
            block["base_categories"] = {
                c: sum(1 for r in chosen if r.get("base_category") == c)
                for c in ("random", "swap", "obstacles")
            }
        if category in ("random", "faults"):
            block["by_robots"] = {
                str(n): _block([r for r in chosen if r["n"] == n])["goal"]
                for n in sorted({r["n"] for r in chosen})
            }
        categories[category] = block
    swaps = [r for r in records if r["category"] == "swap"]
    ratios = {
        str(n): _quantiles([r["ratio"] for r in swaps if r["n"] == n and r.get("ratio")])
        for n in sorted({r["n"] for r in swaps})
    }
    missing_ratio = [r["id"] for r in swaps if r.get("ratio") is None]
    ten = ratios.get("10", {"count": 0})
    overall = _block(records)
    failing = [
        {
            "id": r["id"],
            "seed": r["seed"],
            "category": r["category"],
            "failed": r["failed"],
            **{k: r[k] for k in ("n", "controller", "goal_mode") if k in r},
            **({"goal": r["goal"]} if r.get("goal") and not r["goal"]["reached"] else {}),
            **(
                {"first_contact": r["contacts"]["first_contact"]}
                if "contacts" in r and "first_contact" in r["contacts"]
                else {}
            ),
            **({"traceback": r["traceback"]} if "traceback" in r else {}),
            "rerun": "python -m benchmarks.safety_campaign --case %s" % r["id"],
        }
        for r in records
        if r["failed"]
    ]
    targets = {
        "zero_contacts": overall["contacts"]["total"] == 0 and overall["errors"] == 0,
        "goal_fraction": overall["goal"]["fraction"] is not None
        and overall["goal"]["fraction"] >= GOAL_FRACTION_TARGET,
        "no_unresolved_deadlock": overall["unresolved_deadlocks"] == 0,
        # None: not measured (no 10-robot swap in this run, e.g. --quick)
        "swap_ratio_10_robots": ten["max"] <= SWAP_RATIO_TARGET if ten.get("count") else None,
    }
    return {
        **run_facts("safety (issue 17)", mode, records, BASE_SEED, jobs, wall_s),
        "definitions": {
            "body_radius_m": BODY_RADIUS_M,
            "goal_tolerance_m": GOAL_TOLERANCE_M,
            "contacts": "from ground truth at every coordinator tick (25 ms)",
            "unresolved_deadlock": "goal missed, every robot that misses it moved < %g m in "
            "the last %g s, and the filter acts on at least one of them"
            % (STALL_M, STALL_WINDOW_S),
            "swap_ratio": "completion time (every robot within %g m of its goal for good) over "
            "the same scenario's with [safety] enabled = false" % GOAL_TOLERANCE_M,
            "safety": "the [safety] defaults (margin 0.05 m, gain 4 /s, lookahead 0.04 m)",
        },
        "targets": {
            "met": targets,
            "all_met": all(v is not False for v in targets.values()),
            "contacts": 0,
            "goal_fraction": GOAL_FRACTION_TARGET,
            "swap_ratio_10_robots": SWAP_RATIO_TARGET,
        },
        "overall": overall,
        "categories": categories,
        "swap_ratio": {"by_robots": ratios, "without_ratio": missing_ratio},
        "failing": failing,
        "cases": [_compact(r) for r in records],
    }


def _cost(case_id: str) -> float:
    """A rough cost estimate (robots x simulated seconds) to start the dearest runs first."""
    case = build_case(case_id)
    cost = case["n"] * case["scenario"]["duration_s"]
    if "straight_duration_s" in case:
        cost += case["n"] * case["straight_duration_s"]
    return cost


def _worker(args: tuple[str, int]) -> dict[str, Any]:
    return run_case(*args)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit code."""
    parser = campaign_parser("python -m benchmarks.safety_campaign", BASE_SEED)
    parser.add_argument(
        "--records", help="append every case's full record to this file (JSON lines)"
    )
    parser.add_argument(
        "--from-records",
        help="summarise the records of an earlier run (a --records file) instead of running",
    )
    args = parser.parse_args(argv)
    if args.from_records:
        with open(args.from_records) as handle:
            records = [json.loads(line) for line in handle if line.strip()]
        metas = [r for r in records if "meta" in r]
        records = [r for r in records if "meta" not in r]
        meta = metas[-1] if metas else {"meta": {}}
        summary = summarise(
            records,
            float(meta["meta"].get("wall_s", 0.0)),
            int(meta["meta"].get("jobs", args.jobs)),
            str(meta["meta"].get("mode", "full")),
        )
        return _emit(summary, args.out)
    counts = QUICK_COUNTS if args.quick else FULL_COUNTS
    if args.case:
        checked = checked_ids(args.case, build_case, args.seed)
        if checked is None:
            return 2
        ids = checked
    else:
        ids = case_ids(counts)
        if args.quick:  # two kinds cases per kind is plenty: two robots const, three line
            ids = [
                i
                for i in ids
                if not i.startswith("kinds-") or i.endswith("-2-const") or i.endswith("-3-line")
            ]
    mode = "cases" if args.case else ("quick" if args.quick else "full")
    ids.sort(key=_cost, reverse=True)
    sink = open(args.records, "w") if args.records else None

    def keep(record: dict[str, Any]) -> None:
        if sink is not None:
            sink.write(json.dumps(record) + "\n")
            sink.flush()

    try:
        records, jobs, wall_s = run_cases(
            [(case_id, args.seed) for case_id in ids], args.jobs, _worker, on_record=keep
        )
    except BaseException:
        if sink is not None:
            sink.close()
        raise
    if sink is not None:  # the run's figures last, for --from-records
        sink.write(json.dumps({"meta": {"wall_s": wall_s, "jobs": jobs, "mode": mode}}))
        sink.write("\n")
        sink.close()
    summary = summarise(records, wall_s, jobs, mode)
    if args.case:
        summary["records"] = sorted(records, key=lambda r: r["id"])
    return _emit(summary, args.out)


def _emit(summary: dict[str, Any], out: str | None) -> int:
    """Print the summary (and write it to ``out``); the exit code of its targets."""
    text = json.dumps(summary, indent=1, sort_keys=False)
    if out:
        with open(out, "w") as handle:
            handle.write(text + "\n")
    print(text)
    return 0 if summary["targets"]["all_met"] else 1


if __name__ == "__main__":
    sys.exit(main())
