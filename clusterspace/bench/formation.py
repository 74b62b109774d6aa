"""Re-forming benchmark: one :func:`coordinator.formation.plan_reform` (re-spacing, slot
assignment, transition planning) after a robot is lost, for 3, 10 and 100 robots.

:func:`lost_robot_scene` builds the formation a coordinator would be re-forming: for 3
robots the three-robot cluster (a triangle, 0.5 m sides) that becomes a two-robot one; for
10 and 100 an ``n`` cluster on a circle with 0.5 m between neighbours (a ring of 100 has
a radius of about 8 m) whose remaining robots are re-spaced over the same ring.  The
formation moves along a line at 0.1 m/s; at the reference time of the loss a random robot is
missing and the others stand near their slots (up to 5 cm and 0.2 rad off, as a holding
formation does).  :func:`plan_times` times ``plan_reform`` on fresh scenes, the heap
collected and frozen first as in the coordinator service.
"""

from __future__ import annotations

import gc
import math
import time
from typing import Any

import numpy as np

from coordinator.cluster import make_cluster_for
from coordinator.formation import FormationReference, body_points, plan_reform
from coordinator.reference import LineReference

#: formation sizes of ``reform_plan_us`` (before the loss)
COUNTS = (3, 10, 100)
#: spacing of neighbouring robots on the ring, m; triangle side of the 3-robot case, m
SPACING_M = 0.5
TOP_SPEED_MPS = 0.3
POSITION_NOISE_M = 0.05
HEADING_NOISE_RAD = 0.2
LOSS_TIME_S = 5.0


def _ring(n: int) -> np.ndarray:
    """``(n, 2)`` body points of ``n`` robots on a circle, ``SPACING_M`` chords apart."""
    radius = SPACING_M / (2.0 * math.sin(math.pi / n))
    ang = 2.0 * math.pi * np.arange(n) / n
    return radius * np.column_stack([np.cos(ang), np.sin(ang)])


#: the clearance the coordinator keeps the new slots from a lost robot at the EV3's body
#: radius and the safety filter's defaults: 2 (0.10 + 0.04) + 0.05 m
AVOID_CLEARANCE_M = 0.33


def lost_robot_scene(n: int, seed: int) -> dict[str, Any]:
    """The arguments of :func:`plan_reform` after a random robot of an ``n``-robot
    formation is lost (see the module docstring), plus ``"lost"``: its id."""
    rng = np.random.default_rng(seed)
    if n == 3:
        kind = "three"
        cluster = make_cluster_for("three", 3)
        shape = (math.pi / 3, SPACING_M, SPACING_M)  # equilateral
    else:
        kind = "n"
        cluster = make_cluster_for("n", n)
        r = np.zeros((n, 3))
        r[:, :2] = _ring(n)
        shape = tuple(cluster.forward(r.reshape(-1))[3 : cluster.n_pose].tolist())
    base = LineReference(origin_m=(0.0, 0.0), velocity_mps=(0.1, 0.0), heading_rad=0.0, shape=shape)
    reference = FormationReference(base, cluster)
    c = np.concatenate([reference.evaluate(LOSS_TIME_S)[0], np.zeros(n)])
    poses = cluster.inverse(c).reshape(n, 3)
    poses[:, :2] += rng.uniform(-POSITION_NOISE_M, POSITION_NOISE_M, size=(n, 2))
    poses[:, 2] = rng.uniform(-HEADING_NOISE_RAD, HEADING_NOISE_RAD, size=n)
    ids = ["r%d" % (i + 1) for i in range(n)]
    lost = int(rng.integers(n))
    keep = [i for i in range(n) if i != lost]
    return {
        "reference": reference,
        "t_s": LOSS_TIME_S,
        "kind": kind,
        "template": body_points(cluster, shape),
        "robot_ids": [ids[i] for i in keep],
        "poses": poses[keep],
        "top_speed_mps": [TOP_SPEED_MPS] * (n - 1),
        # as the coordinator plans it: the new slots kept clear of the lost robot by the
        # filter's distance between two EV3s' look-ahead points
        "avoid_xy": [poses[lost, :2].tolist()],
        "clearance_m": AVOID_CLEARANCE_M,
        "lost": ids[lost],
    }


def plan_times(n: int, scenes: int, repeats: int) -> list[float]:
    """Wall times (s) of ``plan_reform`` on ``scenes`` scenes of ``n`` robots, each planned
    ``repeats`` times (after one untimed plan: the first imports scipy)."""
    from clusterspace.services import settle_heap

    times = []
    for seed in range(scenes):
        scene = lost_robot_scene(n, seed)
        del scene["lost"]
        if plan_reform(**scene) is None:
            raise RuntimeError("no re-forming plan for the %d-robot scene %d" % (n, seed))
        settle_heap()  # as the coordinator service does before its loop
        try:
            for _ in range(repeats):
                t0 = time.perf_counter()
                plan_reform(**scene)
                times.append(time.perf_counter() - t0)
        finally:
            gc.unfreeze()
    return times


def plan(quick: bool) -> dict[int, tuple[int, int]]:
    """Per robot count: ``(scenes, plans per scene)``."""
    if quick:
        return {3: (5, 40), 10: (5, 40), 100: (5, 20)}
    return {3: (20, 100), 10: (20, 100), 100: (20, 50)}


def reform_plan_us(quick: bool, progress=lambda text: None) -> dict:
    """``{"3": {"p50", "p99", "plans"}, "10": ..., "100": ...}``: one ``plan_reform`` after
    a robot is lost, us."""
    progress("re-forming plan, %s robots" % "/".join(str(n) for n in COUNTS))
    out = {}
    for n, (scenes, repeats) in plan(quick).items():
        arr = np.asarray(plan_times(n, scenes, repeats)) * 1e6
        out[str(n)] = {
            "p50": round(float(np.median(arr)), 1),
            "p99": round(float(np.percentile(arr, 99)), 1),
            "plans": int(arr.size),
        }
    return out
