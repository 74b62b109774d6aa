"""The re-forming campaign (issue 18's target): a random robot of a formation lost for good.

``python -m benchmarks.reform_campaign [--quick] [--jobs N] [--out FILE] [--case ID ...]
[--no-time-scaling]``

(``--jobs`` worker processes, default 2; ``--case`` reruns one case alone, its full record in
the output; ``--no-time-scaling`` runs every case with ``[cluster] time_scaling = false``.
The figures of docs/formations.md and BENCHMARKS.md come from ``python -m
benchmarks.reform_figures DIR``, :mod:`benchmarks.reform_figures`.)

Every case is a lockstep scenario (:func:`sim.runner.run_scenario`) built from a dict with
:func:`sim.scenario.parse_scenario` and seeded from its id alone (``--case loss-0042`` reruns
it); the set-up of every case: EV3 robots of body radius 0.10 m, the safety filter on (its
defaults), the cluster PD controller (``[controller] kind = "pd"``), ``[cluster]
degraded_mode = "reform"`` with the default ``reform_after_s`` (2 s) and an automatic
transition (``reform_over_s = 0``).  The formation starts in shape on a straight ``line``
reference (0.02-0.08 m/s in a random direction, the robots facing it); a random robot is lost
at a random time by a ``[[faults]]`` partition (``partition = true``, both directions) to the
end of the run.  Categories:

* ``loss`` - ``n`` clusters of 3..10 robots (cycled), shapes cycled: ``ring`` (a circle,
  robot 1 in front, neighbour gap 0.45-0.65 m), ``line`` (abreast across the direction of
  travel, robot 1 at one end, gap 0.45-0.65 m), ``V`` (the robots along a V opening
  backwards, half-angle 30-45 degrees, robot 1 at one tip, gap 0.45-0.65 m).
* ``three`` - ``three`` clusters (a random triangle, sides 0.45-0.8 m): three robots become
  a two-robot cluster.
* ``return`` - ``loss`` and ``three`` cases whose partition ends 4-6 s after the re-forming:
  the robot is taken in again (a second re-forming).

Per case: ``contacts`` from ground truth at every coordinator tick (robot-robot
``collisions`` and ``obstacle_penetrations``, as :func:`benchmarks.safety_campaign.
contact_facts` counts them; target 0), the run's ``reforms`` and, for the re-forming after
the loss (the first of :func:`sim.metrics.formation_metrics`'s ``reform_events``): its
planned ``duration_s`` and ``straight_time_s`` (the farthest robot's straight-line time to
its slot at its top speed), ``settle_after_reform_s`` (from the re-forming's start to the
new formation settled within 2 cm / 0.05 rad for good), the ratio settle / straight (the
issue's target is <= 1.2: it cannot be met with the quintic transition, whose automatic
duration is 1.875 / 0.8 = 2.34 times the straight time; reported as measured) and settle /
duration, and ``reform_time_s`` (from the loss); ``passes_lost_robot`` (the formation's
centre went past the lost robot's last place: it was ahead of the centre along the
direction of travel at the loss and behind it at the end, within the formation's width plus
a body), ``min_gap_to_lost_m`` (the smallest body gap between a member and the lost robot
after the loss); for ``return`` cases the take-in's figures likewise.

The JSON summary (stdout, and ``--out``): per category and overall ``runs``, ``losses``,
``contacts``, ``never_settled``, the distributions (count, p50, p90, max) of the ratios and
times, per robot count and per shape; ``failing`` (contacts, errors, a run without its
re-forming); ``cases`` (one compact row per run); CPU model, load and wall time.  Exit code 0
when there was no contact, no error and every loss re-formed (the ratio target is reported,
not enforced: it is out of reach by construction).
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

from benchmarks.campaign import (
    campaign_parser,
    checked_ids,
    run_cases,
    run_facts,
)
from benchmarks.safety_campaign import BODY_RADIUS_M, contact_facts
from coordinator.cluster import make_cluster_for
from sim.metrics import CONTACT_KEYS

__all__ = [
    "RATIO_TARGET",
    "build_case",
    "case_ids",
    "main",
    "run_case",
    "summarise",
]

#: the issue's target: settle time after the re-forming over the straight-line time
RATIO_TARGET = 1.2
#: the quintic transition's automatic duration over the straight time (1.875 / 0.8)
QUINTIC_FACTOR = 1.875 / 0.8
#: the coordinator's control period, s
CONTROL_PERIOD_S = 0.025
#: the campaign's base seed: a case's randomness is drawn from (BASE_SEED, category, index)
BASE_SEED = 18
#: the loss's hold before the re-forming (the coordinator's default), s
REFORM_AFTER_S = 2.0
#: simulated time after the re-forming (loss cases), and after the take-in (return), s
AFTER_REFORM_S = 14.0
#: the formation counts as settled before the loss when it was for this long before it, s
SETTLED_BEFORE_S = 0.5
#: cases per category (full campaign, quick mode)
FULL_COUNTS = {"loss": 96, "three": 24, "return": 16}
QUICK_COUNTS = {"loss": 3, "three": 1, "return": 1}
#: shapes of the n clusters (cycled with the robot count: every size meets every shape)
SHAPES = ("ring", "line", "V")
#: robot counts of the n clusters (cycled)
SIZES = (3, 4, 5, 6, 7, 8, 9, 10)
_CATEGORY_CODE = {"loss": 1, "three": 2, "return": 3}


# -- case generation -----------------------------------------------------------------------------
def _rng(category: str, index: int, base_seed: int) -> np.random.Generator:
    return np.random.default_rng([base_seed, _CATEGORY_CODE[category], index])


def _outline(shape: str, n: int, rng: np.random.Generator) -> tuple[np.ndarray, dict[str, Any]]:
    """Body places ``(n, 2)`` (m, +x = the direction of travel, centred) of a shape, robot 1
    first, and the shape's parameters."""
    gap = float(rng.uniform(0.45, 0.65))
    if shape == "ring":
        radius = gap / (2.0 * math.sin(math.pi / n))
        angles = 2.0 * math.pi * np.arange(n) / n
        points = radius * np.column_stack([np.cos(angles), np.sin(angles)])
        facts: dict[str, Any] = {"gap_m": round(gap, 4), "radius_m": round(radius, 4)}
    elif shape == "line":
        points = np.column_stack([np.zeros(n), gap * (np.arange(n) - (n - 1) / 2.0)])
        facts = {"gap_m": round(gap, 4)}
    elif shape == "V":
        half = math.radians(float(rng.uniform(30.0, 45.0)))
        # along the V from one tip over the apex to the other tip: arm places at 0, gap, ...
        left = (n - 1) // 2 + (n - 1) % 2  # robots on the first arm (apex excluded)
        s = gap * (np.arange(n) - left)  # signed distance from the apex along the V
        points = np.column_stack([-np.abs(s) * math.cos(half), s * math.sin(half)])
        facts = {"gap_m": round(gap, 4), "half_angle_deg": round(math.degrees(half), 2)}
    else:  # pragma: no cover - SHAPES
        raise ValueError(shape)
    return points - points.mean(axis=0), facts


def _triangle(rng: np.random.Generator) -> tuple[np.ndarray, dict[str, Any]]:
    """A random triangle (sides 0.45-0.8 m), robot 1 in front, centred."""
    while True:
        a, b, c = rng.uniform(0.45, 0.8, size=3)
        if a + b > c + 0.15 and b + c > a + 0.15 and a + c > b + 0.15:  # not too flat
            break
    # robot 2 at the origin, robot 3 at (a, 0), robot 1 at b from robot 2, c from robot 3
    x = (b * b - c * c + a * a) / (2.0 * a)
    y = math.sqrt(max(b * b - x * x, 0.0))
    points = np.array([[x, y], [0.0, 0.0], [a, 0.0]])
    points -= points.mean(axis=0)
    # turn it so that robot 1 points along +x (ahead)
    phi = math.atan2(points[0, 1], points[0, 0])
    rot = np.array([[math.cos(-phi), -math.sin(-phi)], [math.sin(-phi), math.cos(-phi)]])
    return points @ rot.T, {"sides_m": [round(float(v), 4) for v in (a, b, c)]}


def _scenario(
    name: str,
    seed: int,
    kind: str,
    body: np.ndarray,
    rng: np.random.Generator,
    lost: int,
    loss_s: float,
    back_s: float | None,
    duration_s: float,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The scenario dict of a formation ``body`` ((n, 2), travel +x) driving along a random
    direction at a random speed, robot ``lost`` (row) partitioned from ``loss_s`` to
    ``back_s`` (None: the end); and the motion's facts."""
    n = len(body)
    psi = float(rng.uniform(-math.pi, math.pi))
    speed = float(rng.uniform(0.02, 0.08))
    rot = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
    xy = body @ rot.T
    cluster = make_cluster_for(kind, n)
    r = np.column_stack([xy, np.full(n, psi)]).reshape(-1)
    c = np.asarray(cluster.forward(r), dtype=float)
    robots = [
        {
            "id": "r%d" % (i + 1),
            "pose": [round(float(xy[i, 0]), 6), round(float(xy[i, 1]), 6), round(psi, 6)],
            "body_radius_m": BODY_RADIUS_M,
        }
        for i in range(n)
    ]
    fault = {
        "robot": "r%d" % (lost + 1),
        "start_s": round(loss_s, 3),
        "end_s": round(duration_s if back_s is None else back_s, 3),
        "partition": True,
        "direction": "both",
    }
    scenario = {
        "name": name,
        "duration_s": round(duration_s, 3),
        "seed": int(seed),
        "cluster": {
            "kind": kind,
            "control_period_s": CONTROL_PERIOD_S,
            "degraded_mode": "reform",
            "reform_after_s": REFORM_AFTER_S,
        },
        "robots": robots,
        "controller": {"kind": "pd"},
        "reference": {
            "kind": "line",
            "origin_m": [float(c[0]), float(c[1])],
            "velocity_mps": [speed * math.cos(psi), speed * math.sin(psi)],
            "heading_rad": float(c[2]),
            "shape": [float(v) for v in c[3 : cluster.n_pose]],
        },
        "faults": [fault],
    }
    motion = {"direction_rad": round(psi, 4), "speed_mps": round(speed, 4)}
    return scenario, motion


def _case(category: str, index: int, base_seed: int) -> dict[str, Any]:
    rng = _rng(category, index, base_seed)
    returns = category == "return"
    if category == "three" or (returns and index % 4 == 3):
        kind, shape, n = "three", "triangle", 3
        body, facts = _triangle(rng)
    else:
        kind, n = "n", SIZES[index % len(SIZES)]
        shape = SHAPES[(index // len(SIZES)) % len(SHAPES)] if not returns else SHAPES[index % 3]
        body, facts = _outline(shape, n, rng)
    lost = int(rng.integers(0, n))
    loss_s = float(rng.uniform(2.0, 3.5))
    reform_s = loss_s + REFORM_AFTER_S
    if returns:
        back_s: float | None = reform_s + float(rng.uniform(4.0, 6.0))
        duration_s = back_s + AFTER_REFORM_S
    else:
        back_s = None
        duration_s = reform_s + AFTER_REFORM_S
    case_id = "%s-%04d" % (category, index)
    scenario, motion = _scenario(case_id, index, kind, body, rng, lost, loss_s, back_s, duration_s)
    return {
        "id": case_id,
        "category": category,
        "kind": kind,
        "shape": shape,
        "n": n,
        "shape_facts": facts,
        "motion": motion,
        "lost": "r%d" % (lost + 1),
        "loss_s": round(loss_s, 3),
        "back_s": None if back_s is None else round(back_s, 3),
        "scenario": scenario,
    }


def case_ids(counts: dict[str, int]) -> list[str]:
    """Every case id of a campaign with ``counts`` cases per category (``loss``, ``three``,
    ``return``)."""
    return ["%s-%04d" % (c, i) for c in ("loss", "three", "return") for i in range(counts[c])]


def build_case(
    case_id: str, base_seed: int = BASE_SEED, time_scaling: bool = True
) -> dict[str, Any]:
    """The case named ``case_id`` (``loss-0007``, ``three-0002``, ``return-0001``): ``id``,
    ``category``, ``kind`` (cluster kind), ``shape``, ``n``, ``lost`` (its robot id),
    ``loss_s`` / ``back_s`` (the partition, s; back None: to the end), ``motion`` and
    ``scenario`` (the dict for :func:`sim.scenario.parse_scenario`; ``time_scaling`` False
    sets its ``[cluster] time_scaling = false``, the campaign's ``--no-time-scaling``).
    ValueError for an unknown id."""
    parts = case_id.split("-")
    try:
        if len(parts) != 2 or parts[0] not in _CATEGORY_CODE or len(parts[1]) != 4:
            raise ValueError
        case = _case(parts[0], int(parts[1]), base_seed)
    except ValueError:
        raise ValueError("unknown case id %r" % case_id) from None
    case["seed"] = case["scenario"]["seed"]
    case["base_seed"] = base_seed
    case["time_scaling"] = bool(time_scaling)
    if not time_scaling:
        case["scenario"]["cluster"]["time_scaling"] = False
    return case


# -- measuring a run -----------------------------------------------------------------------------
def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not b or not math.isfinite(a) or not math.isfinite(b):
        return None
    return round(a / b, 4)


def _event_facts(event: dict[str, Any], trace: Any) -> dict[str, Any]:
    """The figures of one of formation_metrics's reform events (``trace`` the run's): its
    own, the ratios, and the transition's end on the run's clock (``transition_wall_s``,
    from its start: longer than ``duration_s`` when the time scale slowed the reference)
    with the smallest ``time_scale`` during it."""
    settle = event.get("settle_after_reform_s")
    straight = event.get("straight_time_s")
    duration = event.get("duration_s")
    t = trace.t_s
    j0 = int(np.searchsorted(t, float(event["t_s"]) - 1e-9))
    wall = scale = None
    if j0 < len(t) and duration is not None:
        ends = float(trace.reference_t_s[j0]) + float(duration)
        j1 = int(np.searchsorted(trace.reference_t_s[j0:], ends - 1e-9)) + j0
        if j1 < len(t):
            wall = round(float(t[j1] - t[j0]), 4)
        scale = round(float(np.min(trace.time_scale[j0 : min(j1 + 1, len(t))])), 4)
    return {
        "transition_wall_s": wall,
        "time_scale_min": scale,
        "t_s": round(float(event["t_s"]), 3),
        "why": event.get("why", ""),
        "robots": event.get("robots"),
        "duration_s": None if duration is None else round(float(duration), 4),
        "straight_time_s": None if straight is None else round(float(straight), 4),
        "settle_after_reform_s": None if settle is None else round(float(settle), 4),
        "reform_time_s": None
        if event.get("reform_time_s") is None
        else round(float(event["reform_time_s"]), 4),
        "ratio": _ratio(settle, straight),
        "ratio_to_duration": _ratio(settle, duration),
        "settled": settle is not None,
    }


def _lost_facts(result: Any, case: dict[str, Any], reform_s: float) -> dict[str, Any]:
    """Where the lost robot stood for the others: ``min_gap_to_lost_m`` (the smallest body
    gap between a formation robot and it after the loss), ``passes_lost_robot`` (see the
    module docstring), and the safety filter's share of ticks acting on a member after the
    re-forming."""
    trace = result.trace
    ids = list(result.scenario.robot_ids)
    lost = ids.index(case["lost"])
    others = [i for i in range(len(ids)) if i != lost]
    t = trace.t_s
    j0 = int(np.searchsorted(t, case["loss_s"]))
    jr = int(np.searchsorted(t, reform_s))
    back = case["back_s"]
    j1 = int(np.searchsorted(t, back)) if back is not None else len(t)
    xy = trace.truth[:, :, :2]
    gap = np.hypot(*(xy[j0:j1, others] - xy[j0:j1, lost : lost + 1]).transpose(2, 0, 1))
    gap = gap - 2.0 * BODY_RADIUS_M
    psi = case["motion"]["direction_rad"]
    ahead = np.array([math.cos(psi), math.sin(psi)])
    side = np.array([-ahead[1], ahead[0]])
    p_lost = xy[jr, lost]

    def along_side(j: int) -> tuple[float, float, float]:
        centre = xy[j, others].mean(axis=0)
        lateral = (xy[j, others] - centre) @ side
        half_width = float(np.max(np.abs(lateral))) + 2.0 * BODY_RADIUS_M
        rel = p_lost - centre
        return float(rel @ ahead), float(rel @ side), half_width

    a0, s0, w0 = along_side(jr)
    a1, s1, w1 = along_side(j1 - 1)
    passes = a0 > 0.0 and a1 < 0.0 and min(abs(s0), abs(s1)) <= max(w0, w1)
    acting = trace.safety_active[jr:j1][:, others].any(axis=1)
    return {
        "slot_gap_to_lost_m": _slot_gap(result, case, jr, p_lost),
        "min_gap_to_lost_m": round(float(gap.min()), 4) if gap.size else None,
        "passes_lost_robot": bool(passes),
        "lost_ahead_at_reform_m": round(a0, 4),
        "filter_acting_fraction": round(float(acting.mean()), 4) if acting.size else None,
    }


def _slot_gap(result: Any, case: dict[str, Any], j: int, p_lost: np.ndarray) -> float | None:
    """The body gap (m) between the lost robot's place ``p_lost`` and the nearest of the new
    formation's slots where the re-forming's transition ends (tick ``j`` started it): the
    slots the coordinator tracks then (the trace's ``formation`` and
    ``formation_reference`` at the first tick whose reference time reaches the
    transition's end).  Below the filter's margin a slot cannot be reached until the
    formation has moved on."""
    from coordinator.formation import body_points

    trace = result.trace
    event = result.metrics["reform_events"][0]
    ref_t = float(trace.reference_t_s[j]) + float(event.get("duration_s") or 0.0)
    end = min(int(np.searchsorted(trace.reference_t_s, ref_t - 1e-9)), len(trace.t_s) - 1)
    cluster, _ = trace.formation[end]
    values = np.asarray(trace.formation_reference[end], dtype=float)
    x_c, y_c, q_c = values[:3]
    points = body_points(cluster, values[3 : cluster.n_pose])
    rot = np.array([[math.cos(q_c), -math.sin(q_c)], [math.sin(q_c), math.cos(q_c)]])
    world = np.asarray(points, dtype=float) @ rot.T + np.array([x_c, y_c])
    return round(float(np.min(np.hypot(*(world - p_lost).T))) - 2.0 * BODY_RADIUS_M, 4)


def run_case(case_id: str, base_seed: int = BASE_SEED, time_scaling: bool = True) -> dict[str, Any]:
    """Run one case; its record (JSON-ready): the case's description, ``contacts``,
    ``reforms``, ``loss`` (the first re-forming's figures, :func:`_event_facts`), ``back``
    (the take-in's, return cases), the lost robot's facts, ``failed`` (what missed a
    requirement: [] when none), wall time.  ``time_scaling`` as :func:`build_case`'s."""
    from sim.runner import run_scenario
    from sim.scenario import parse_scenario

    wall = time.perf_counter()
    case = build_case(case_id, base_seed, time_scaling)
    record: dict[str, Any] = {
        key: case[key]
        for key in (
            "id",
            "category",
            "seed",
            "kind",
            "shape",
            "n",
            "lost",
            "loss_s",
            "back_s",
            "motion",
            "shape_facts",
        )
    }
    record["base_seed"] = base_seed
    record["time_scaling"] = case["time_scaling"]
    record["duration_s"] = case["scenario"]["duration_s"]
    failed: list[str] = []
    try:
        result = run_scenario(parse_scenario(case["scenario"]))
        metrics = result.metrics
        radii = np.array([r.body_radius_m for r in result.scenario.robots])
        contacts = contact_facts(
            result.trace, result.scenario.world, radii, result.scenario.robot_ids
        )
        record["contacts"] = contacts
        runner = {k: metrics[k] for k in CONTACT_KEYS if k in metrics}
        mine = (contacts["collisions"], contacts["obstacle_penetrations"])
        theirs = (runner.get("collisions", 0), runner.get("obstacle_penetrations", 0))
        if theirs != mine:
            failed.append("contact counts differ from the runner's: %s vs %s" % (mine, theirs))
        if contacts["collisions"]:
            failed.append("%d robot-robot collision(s)" % contacts["collisions"])
        if contacts["obstacle_penetrations"]:
            failed.append("%d obstacle penetration(s)" % contacts["obstacle_penetrations"])
        record["reforms"] = int(metrics["reforms"])
        record["safety"] = {
            k: int(metrics["safety"].get(k, 0))
            for k in ("deadlocks", "failures", "recoveries", "singular_escapes")
        }
        trace = result.trace
        before = (trace.t_s >= case["loss_s"] - SETTLED_BEFORE_S) & (trace.t_s < case["loss_s"])
        record["settled_before_loss"] = bool(trace.formation_settled[before].all())
        events = list(metrics["reform_events"])
        losses = [e for e in events if e.get("lost_at_s") is not None]
        record["loss"] = _event_facts(losses[0], result.trace) if losses else None
        if not losses:
            failed.append("no re-forming after the loss")
        else:
            record["lost"] = dict(
                robot=case["lost"], **_lost_facts(result, case, float(losses[0]["t_s"]))
            )
        if case["back_s"] is not None:
            later = [e for e in events if "took in" in str(e.get("why", ""))]
            record["back"] = _event_facts(later[0], result.trace) if later else None
            if not later:
                failed.append("the robot was not taken in again")
            record["final_mode"] = result.trace.mode[-1]
            if result.trace.mode[-1] != "running":
                failed.append("mode %r at the end, not running" % result.trace.mode[-1])
        expected = 1 if case["back_s"] is None else 2
        if record["reforms"] != expected:
            failed.append("%d re-formings (expected %d)" % (record["reforms"], expected))
        record["sim_wall_s"] = round(float(metrics.get("wall_s", math.nan)), 3)
    except Exception as exc:  # a crash is a failing case, reported with its traceback tail
        failed.append("error: %s: %s" % (type(exc).__name__, exc))
        record["traceback"] = traceback.format_exc().splitlines()[-6:]
    record["failed"] = failed
    record["wall_s"] = round(time.perf_counter() - wall, 3)
    return record


# -- the summary ---------------------------------------------------------------------------------
#: a slot closer than this (body gap, m) to the lost robot's place counts as obstructed
OBSTRUCTED_GAP_M = 0.10


def _quantiles(values: Sequence[float | None]) -> dict[str, Any]:
    arr = np.asarray([v for v in values if v is not None], dtype=float)
    if not len(arr):
        return {"count": 0}
    return {
        "count": int(len(arr)),
        "p50": round(float(np.percentile(arr, 50)), 4),
        "p90": round(float(np.percentile(arr, 90)), 4),
        "max": round(float(arr.max()), 4),
        "min": round(float(arr.min()), 4),
    }


def _obstructed(r: dict[str, Any]) -> bool:
    gap = (r.get("lost") or {}).get("slot_gap_to_lost_m")
    return gap is not None and gap < OBSTRUCTED_GAP_M


def _block(records: Sequence[dict[str, Any]], event: str = "loss") -> dict[str, Any]:
    """The figures of ``records`` for their ``event`` (``loss``: the re-forming after the
    loss; ``back``: the take-in)."""
    ok = [r for r in records if "contacts" in r]
    rows = [r[event] for r in ok if r.get(event)]
    collisions = sum(r["contacts"]["collisions"] for r in ok)
    penetrations = sum(r["contacts"]["obstacle_penetrations"] for r in ok)
    settled = [e for e in rows if e["settled"]]
    ratios = [e["ratio"] for e in settled]
    block: dict[str, Any] = {
        "runs": len(records),
        "errors": len(records) - len(ok),
        "events": len(rows),
        "contacts": {
            "collisions": collisions,
            "obstacle_penetrations": penetrations,
            "total": collisions + penetrations,
        },
        "min_separation_m": round(min(r["contacts"]["min_separation_m"] for r in ok), 4)
        if ok
        else None,
        "never_settled": len(rows) - len(settled),
        "never_settled_fraction": round((len(rows) - len(settled)) / len(rows), 4)
        if rows
        else None,
        "never_settled_but_settled_before_loss": sum(
            1 for r in ok if r.get(event) and not r[event]["settled"] and r["settled_before_loss"]
        ),
        "settled_before_transition_end": sum(
            1
            for e in settled
            if e["transition_wall_s"] is not None
            and e["settle_after_reform_s"] < e["transition_wall_s"] - 1e-6
        ),
        "ratio": _quantiles(ratios),
        "ratio_within_target": sum(1 for v in ratios if v <= RATIO_TARGET),
        "ratio_to_duration": _quantiles([e["ratio_to_duration"] for e in settled]),
        "settle_after_reform_s": _quantiles([e["settle_after_reform_s"] for e in settled]),
        "straight_time_s": _quantiles([e["straight_time_s"] for e in rows]),
        "duration_s": _quantiles([e["duration_s"] for e in rows]),
        "duration_over_straight": _quantiles(
            [_ratio(e["duration_s"], e["straight_time_s"]) for e in rows]
        ),
        "transition_wall_over_duration": _quantiles(
            [_ratio(e["transition_wall_s"], e["duration_s"]) for e in rows]
        ),
        "time_scale_min": _quantiles([e["time_scale_min"] for e in rows]),
        "reform_time_s": _quantiles([e["reform_time_s"] for e in settled]),
    }
    if event == "loss":
        lost = [r["lost"] for r in ok if r.get("lost")]
        block["passes_lost_robot"] = sum(1 for x in lost if x["passes_lost_robot"])
        block["slot_obstructed"] = sum(1 for r in ok if _obstructed(r))
        block["min_gap_to_lost_m"] = _quantiles([x["min_gap_to_lost_m"] for x in lost])
    return block


def _compact(r: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {
        "id": r["id"],
        "n": r["n"],
        "shape": r["shape"],
        "lost": r["lost"]["robot"] if isinstance(r["lost"], dict) else r["lost"],
    }
    if "settled_before_loss" in r:
        row["settled_before"] = r["settled_before_loss"]
    if "contacts" in r:
        row["contacts"] = r["contacts"]["collisions"] + r["contacts"]["obstacle_penetrations"]
        row["min_sep_m"] = round(r["contacts"]["min_separation_m"], 4)
        row["reforms"] = r["reforms"]
    for event in ("loss", "back"):
        e = r.get(event)
        if e:
            row[event] = [e["straight_time_s"], e["duration_s"], e["settle_after_reform_s"]]
    if isinstance(r.get("lost"), dict):
        row["slot_gap_m"] = r["lost"]["slot_gap_to_lost_m"]
        row["passes"] = r["lost"]["passes_lost_robot"]
    if r["failed"]:
        row["failed"] = r["failed"]
    row["wall_s"] = r["wall_s"]
    return row


def summarise(records: Sequence[dict[str, Any]], wall_s: float, jobs: int, mode: str):
    """The campaign's JSON summary of its case records (see the module docstring);
    ``wall_s`` the run's wall time, s, ``jobs`` its worker processes, ``mode`` ``"full"``,
    ``"quick"`` or ``"cases"`` (``--case``)."""
    records = sorted(records, key=lambda r: r["id"])
    ok = [r for r in records if "contacts" in r]
    overall = _block(records)
    categories = {c: _block([r for r in records if r["category"] == c]) for c in _CATEGORY_CODE}
    returns = [r for r in records if r["category"] == "return"]
    categories["return"]["take_in"] = _block(returns, "back")
    by_robots = {
        str(n): _block([r for r in records if r["n"] == n and r["kind"] == "n"])
        for n in sorted({r["n"] for r in records if r["kind"] == "n"})
    }
    by_shape = {
        s: _block([r for r in records if r["shape"] == s])
        for s in (*SHAPES, "triangle")
        if any(r["shape"] == s for r in records)
    }
    by_obstruction = {
        "slot_obstructed": _block([r for r in ok if _obstructed(r)]),
        "slot_clear": _block([r for r in ok if not _obstructed(r)]),
    }
    failing = [
        {
            "id": r["id"],
            "seed": r["seed"],
            "failed": r["failed"],
            **({"traceback": r["traceback"]} if "traceback" in r else {}),
            "rerun": "python -m benchmarks.reform_campaign --case %s" % r["id"],
        }
        for r in records
        if r["failed"]
    ]
    ratio = overall["ratio"]
    targets = {
        "zero_contacts": overall["contacts"]["total"] == 0 and overall["errors"] == 0,
        "every_loss_re_formed": overall["events"] == len(records),
        "ratio_within_1_2": None
        if not ratio.get("count")
        else bool(overall["never_settled"] == 0 and ratio["max"] <= RATIO_TARGET),
    }
    return {
        **run_facts(
            "re-forming after a lost robot (issue 18)", mode, records, BASE_SEED, jobs, wall_s
        ),
        "definitions": {
            "body_radius_m": BODY_RADIUS_M,
            "controller": "cluster PD ([controller] kind = pd), safety filter on (defaults)",
            "loss": "[[faults]] partition = true of a random robot from loss_s to the end "
            "(return cases: to back_s); degraded_mode = reform, reform_after_s = %g s, "
            "reform_over_s = 0 (automatic)" % REFORM_AFTER_S,
            "ratio": "settle_after_reform_s / straight_time_s (the farthest robot's straight "
            "line to its slot at its top speed); target <= %g, out of reach by construction: "
            "the automatic duration is %.4g x the straight time" % (RATIO_TARGET, QUINTIC_FACTOR),
            "settled": "every error of the new formation's cluster within 2 cm / 0.05 rad "
            "after the transition's end, and for good (sim.metrics.formation_metrics)",
            "never_settled": "a re-forming that had not settled by the run's end "
            "(%g s after the re-forming), or, for the loss of a return case, before the "
            "take-in (4-6 s after the re-forming)" % AFTER_REFORM_S,
            "settled_before_loss": "the formation was settled for the %g s before the loss "
            "(a long formation on a moving line can keep a PD following error above 2 cm: "
            "never settled then says nothing of the re-forming)" % SETTLED_BEFORE_S,
            "settled_before_transition_end": "settled (by sim.metrics.formation_metrics) "
            "before the transition's end on the run's clock (a time scale below 1 stretches "
            "the transition past t_s + duration_s)",
            "slot_obstructed": "a slot of the new formation within a body gap of %g m of the "
            "lost robot's place at the transition's end" % OBSTRUCTED_GAP_M,
            "passes_lost_robot": "the lost robot ahead of the formation's centre along the "
            "direction of travel at the re-forming and behind it at the end, within the "
            "formation's half width plus a body",
            "contacts": "from ground truth at every coordinator tick (25 ms)",
        },
        "targets": {
            "met": targets,
            "all_met": bool(targets["zero_contacts"] and targets["every_loss_re_formed"]),
            "enforced": ["zero_contacts", "every_loss_re_formed"],
            "ratio": RATIO_TARGET,
        },
        "overall": overall,
        "categories": categories,
        "by_robots": by_robots,
        "by_shape": by_shape,
        "by_obstruction": by_obstruction,
        "failing": failing,
        "cases": [_compact(r) for r in records],
    }


def _cost(case_id: str) -> float:
    """A rough cost estimate (robots x simulated seconds) to start the dearest runs first."""
    case = build_case(case_id)
    return case["n"] * case["scenario"]["duration_s"]


def _worker(args: tuple[str, int, bool]) -> dict[str, Any]:
    import logging

    logging.getLogger("coordinator").setLevel(logging.ERROR)  # (a re-forming logs warnings)
    return run_case(*args)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit code."""
    parser = campaign_parser("python -m benchmarks.reform_campaign", BASE_SEED)
    parser.add_argument(
        "--no-time-scaling",
        action="store_true",
        help="run every case with [cluster] time_scaling = false (what the scale costs)",
    )
    args = parser.parse_args(argv)
    scaling = not args.no_time_scaling
    if args.case:
        checked = checked_ids(args.case, build_case, args.seed)
        if checked is None:
            return 2
        ids = checked
    else:
        ids = case_ids(QUICK_COUNTS if args.quick else FULL_COUNTS)
    mode = "cases" if args.case else ("quick" if args.quick else "full")
    ids.sort(key=_cost, reverse=True)
    records, jobs, wall_s = run_cases(
        [(case_id, args.seed, scaling) for case_id in ids],
        args.jobs,
        _worker,
        detail=lambda record: " ratio %s" % (record.get("loss") or {}).get("ratio"),
    )
    summary = summarise(records, wall_s, jobs, mode)
    summary["time_scaling"] = scaling
    if args.case:
        summary["records"] = sorted(records, key=lambda r: r["id"])
    text = json.dumps(summary, indent=1)
    if args.out:
        with open(args.out, "w") as handle:
            handle.write(text + "\n")
    print(text)
    return 0 if summary["targets"]["all_met"] else 1


if __name__ == "__main__":
    sys.exit(main())
