"""Scenario metrics, computed from ground truth (never from odometry).

:func:`compute_metrics` turns a :class:`sim.runner.Trace` into the JSON summary of
``cluster sim run --json`` (see ``docs/scenarios.md`` for every key).  Per cluster variable
(``states``: the pose/shape variables, i.e. all but the per-robot headings):

* ``rms_error`` - root mean square of the error over the whole run;
* ``max_abs_error`` - largest absolute error;
* ``final_error`` - mean absolute error over the last 10 % of the samples;
* ``settling_time_s`` - the first sample time after which the absolute error stays within
  ``SETTLING_TOLERANCE`` (0.02 m for lengths, 0.05 rad for angles) to the end; ``None`` if the
  last sample is outside it.

Control effort is that of the commands the coordinator sent (``[v_mps, w_radps]`` per
robot; wheel torques ``[tau_left_nm, tau_right_nm]`` under torque actuation):
``max_abs_control`` the peak absolute value per channel over all robots, ``control_energy``
the sum over robots of the time integral of its square (m^2/s for ``v``, rad^2/s for ``w``,
N^2 m^2 s for torques).

:func:`contact_metrics` gives the safety figures from ground truth: the smallest body-to-body
gap and the contact events between robots, the smallest clearance to the obstacles and the
arena edge and the penetration events, and how much the safety filter acted
(:func:`format_safety` is their block of the ``cluster sim run`` table).

:func:`formation_metrics` gives the formation's figures (docs/formations.md): ``reforms``,
``reform_time_s`` (from a robot's loss to the new formation settled: every error of its
cluster within 2 cm / 0.05 rad for ``SETTLE_HOLD_S``), ``reform_events`` (each re-forming
with its planned duration and the farthest robot's straight-line time) and ``transitions``
(each scheduled or live shape change: start, duration, the changed variables' step, peak
overshoot as a fraction of the step, and when each settled within 2 % of its step).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "CONTACT_KEYS",
    "SETTLING_TOLERANCE",
    "compute_metrics",
    "contact_metrics",
    "format_formation",
    "format_safety",
    "formation_metrics",
    "settling_time",
]

#: (length tolerance m, angle tolerance rad) of ``settling_time_s``
SETTLING_TOLERANCE = (0.02, 0.05)

#: the keys of :func:`contact_metrics`, in the order the table shows them
CONTACT_KEYS = (
    "min_separation_m",
    "collisions",
    "min_obstacle_clearance_m",
    "obstacle_penetrations",
    "safety_active_fraction",
    "safety_max_correction_mps",
    "deadlocks",
)

#: robot pairs x ticks of one block of the pairwise gaps (bounds the memory: ~16 MB of
#: float64 per temporary at 2e6)
_PAIR_BLOCK = 2_000_000


def settling_time(t_s: np.ndarray, abs_error: np.ndarray, tolerance: float) -> float | None:
    """First time after which ``abs_error`` stays ``<= tolerance``; None if it ends outside
    (NaN samples, where it is undefined, count as outside)."""
    abs_error = np.where(np.isnan(abs_error), np.inf, abs_error)
    if len(t_s) == 0 or abs_error[-1] > tolerance:
        return None
    outside = np.nonzero(abs_error > tolerance)[0]
    if len(outside) == 0:
        return float(t_s[0])
    return float(t_s[outside[-1] + 1])


def _clean(value: float) -> float | None:
    return None if not math.isfinite(value) else float(value)


def compute_metrics(
    trace: Any,
    names: Sequence[str],
    angle_mask: Sequence[bool],
    dt_s: float,
    robot_ids: Sequence[str],
    watchdog_trips: Mapping[str, int],
    saturated_fraction: Mapping[str, float],
    network: Mapping[str, int],
    control_names: Sequence[str] = ("v_mps", "w_radps"),
) -> dict[str, Any]:
    """The metrics dict (JSON-ready: floats, ints, None, lists and dicts only)."""
    t = trace.t_s
    err = np.abs(trace.error)
    n = len(t)
    tail = max(1, int(math.ceil(0.1 * n)))
    rms, peak, final, settle = {}, {}, {}, {}
    for j, name in enumerate(names):
        e = err[:, j]
        tol = SETTLING_TOLERANCE[1] if angle_mask[j] else SETTLING_TOLERANCE[0]
        # samples where the true configuration was singular (NaN) are left out
        defined = e[~np.isnan(e)]
        tail_defined = e[-tail:][~np.isnan(e[-tail:])]
        rms[name] = _clean(math.sqrt(float(np.mean(defined * defined)))) if len(defined) else None
        peak[name] = _clean(float(np.max(defined))) if len(defined) else None
        final[name] = _clean(float(np.mean(tail_defined))) if len(tail_defined) else None
        settle[name] = settling_time(t, e, tol)
    cmd = trace.command
    max_abs = {
        name: float(np.max(np.abs(cmd[:, :, j]))) if n else 0.0
        for j, name in enumerate(control_names)
    }
    energy = {name: float(np.sum(cmd[:, :, j] ** 2) * dt_s) for j, name in enumerate(control_names)}
    drift = {}
    for i, rid in enumerate(robot_ids):
        if n:
            dx, dy = trace.odometry[-1, i, :2] - trace.truth[-1, i, :2]
            drift[rid] = float(math.hypot(dx, dy))
        else:
            drift[rid] = 0.0
    return {
        "states": list(names),
        "rms_error": rms,
        "max_abs_error": peak,
        "final_error": final,
        "settling_time_s": settle,
        "max_abs_control": max_abs,
        "control_energy": energy,
        "watchdog_trips": dict(watchdog_trips),
        "saturated_fraction": dict(saturated_fraction),
        "odometry_drift_m": drift,
        "network": dict(network),
    }


def _rising_edges(inside: np.ndarray, before: np.ndarray) -> tuple[int, np.ndarray]:
    """Contact events in ``inside`` (ticks, columns) bool, given the row ``before`` it
    (columns,): the ticks where a column turns True; returns ``(count, last row)``."""
    previous = np.concatenate([before[None, :], inside[:-1]], axis=0)
    return int(np.count_nonzero(inside & ~previous)), inside[-1]


def _pair_figures(truth: np.ndarray, radii: np.ndarray) -> tuple[float | None, int]:
    """``(min gap m, contact events)`` of every robot pair over ``truth`` (k, n, >=2)."""
    n = truth.shape[1]
    if n < 2 or len(truth) == 0:
        return None, 0
    first, second = np.triu_indices(n, k=1)
    reach = radii[first] + radii[second]  # (pairs,)
    block = max(1, _PAIR_BLOCK // len(first))
    smallest = math.inf
    events = 0
    before = np.zeros(len(first), dtype=bool)  # not in contact before the run
    for start in range(0, len(truth), block):
        x, y = truth[start : start + block, :, 0], truth[start : start + block, :, 1]
        gap = x[:, first]  # (ticks, pairs), computed in place: 5x faster than np.hypot
        gap -= x[:, second]
        gap *= gap
        dy = y[:, first]
        dy -= y[:, second]
        dy *= dy
        gap += dy
        np.sqrt(gap, out=gap)
        gap -= reach
        smallest = min(smallest, float(np.min(gap)))
        count, before = _rising_edges(gap < 0.0, before)
        events += count
    return smallest, events


def _obstacle_figures(truth: np.ndarray, radii: np.ndarray, world: Any) -> tuple[float | None, int]:
    """``(min clearance m, penetration events)`` of every robot against every obstacle
    column of ``world`` (:func:`coordinator.world.obstacle_gaps`: circles, polygons, the
    arena edge as one column); ``(None, 0)`` without a world or obstacle."""
    if world is None or len(truth) == 0:
        return None, 0
    from coordinator.world import obstacle_gaps

    k, n = truth.shape[:2]
    xy = np.ascontiguousarray(truth[:, :, :2]).reshape(k * n, 2)
    gaps = np.asarray(obstacle_gaps(world, xy, np.tile(radii, k)), dtype=float)
    if gaps.size == 0:
        return None, 0
    gaps = gaps.reshape(k, n * gaps.shape[1])  # a column per (robot, obstacle)
    count, _ = _rising_edges(gaps < 0.0, np.zeros(gaps.shape[1], dtype=bool))
    return float(np.min(gaps)), count


def contact_metrics(
    t_s: np.ndarray,
    truth: np.ndarray,
    radii_m: Any,
    world: Any = None,
    safety_active: np.ndarray | None = None,
    correction_mps: np.ndarray | None = None,
    deadlocks: int | None = 0,
) -> dict[str, Any]:
    """The safety figures of a run, from ground truth (JSON-ready dict of
    :data:`CONTACT_KEYS`).

    Takes the sample times ``t_s`` (k,) s, the ground-truth poses ``truth`` (k, n, 3)
    ``[x_m, y_m, theta_rad]``, the body radii ``radii_m`` (n,) m, the
    :class:`coordinator.world.World` (None: no obstacles, no arena), the filter's
    ``safety_active`` (k, n) bool (it changed robot i's command at tick k) and
    ``correction_mps`` (k, n) (how much, m/s; both None: no filter ran) and the deadlock
    episodes it counted.  Returns:

    * ``min_separation_m``: the smallest body-to-body gap over the run (centre distance
      minus both radii, m; negative: the bodies overlapped); None for one robot;
    * ``collisions``: contact events between robot bodies (per pair, each tick the gap
      turns negative; a pair touching at the first sample counts once);
    * ``min_obstacle_clearance_m``: the smallest gap between a body and an obstacle or
      the arena edge (m; negative: inside it / outside the arena); None without any;
    * ``obstacle_penetrations``: those events per robot and obstacle (the arena edge one
      obstacle);
    * ``safety_active_fraction``: share of the ticks at which the filter changed some
      robot's command (None: no filter; 0.0 for an empty run);
    * ``safety_max_correction_mps``: the largest correction (None: no filter);
    * ``deadlocks``: as given.
    """
    t_s = np.asarray(t_s, dtype=float)
    truth = np.asarray(truth, dtype=float)
    radii = np.asarray(radii_m, dtype=float).reshape(-1)
    if truth.ndim != 3 or truth.shape[0] != len(t_s) or truth.shape[1] != len(radii):
        raise ValueError(
            "truth (%s) must be (k, n, 3) with k = len(t_s) (%d) and n = len(radii_m) (%d)"
            % (truth.shape, len(t_s), len(radii))
        )
    min_gap, collisions = _pair_figures(truth, radii)
    clearance, penetrations = _obstacle_figures(truth, radii, world)
    fraction = largest = None
    if safety_active is not None:
        active = np.asarray(safety_active, dtype=bool).reshape(len(t_s), len(radii))
        fraction = float(np.mean(np.any(active, axis=1))) if len(active) else 0.0
    if correction_mps is not None:
        correction = np.asarray(correction_mps, dtype=float)
        largest = float(np.max(correction)) if correction.size else 0.0
    return {
        "min_separation_m": None if min_gap is None else _clean(min_gap),
        "collisions": collisions,
        "min_obstacle_clearance_m": None if clearance is None else _clean(clearance),
        "obstacle_penetrations": penetrations,
        "safety_active_fraction": fraction,
        "safety_max_correction_mps": None if largest is None else _clean(largest),
        "deadlocks": None if deadlocks is None else int(deadlocks),
    }


def _metres(value: float | None) -> str:
    return "-" if value is None else "%.4f m" % value


def _count(value: Any, word: str, plural: str | None = None) -> str:
    """``"3 words"``, ``"1 word"``, ``"- words"`` (unknown)."""
    many = plural or word + "s"
    return "%s %s" % ("-" if value is None else value, word if value == 1 else many)


def format_safety(m: Mapping[str, Any]) -> list[str]:
    """The "safety" block of the ``cluster sim run`` table: lines (str) from the
    :func:`contact_metrics` keys of the metrics ``m`` (and the filter's counters under
    ``m["safety"]`` when there); [] when ``m`` has none of them."""
    if not any(key in m for key in CONTACT_KEYS):
        return []
    lines = [
        "safety (ground truth):",
        "  robots:    min body gap %s, %s"
        % (_metres(m.get("min_separation_m")), _count(m.get("collisions"), "collision")),
    ]
    if m.get("min_obstacle_clearance_m") is None:
        lines.append("  obstacles: none (no obstacle, no arena)")
    else:
        lines.append(
            "  obstacles: min clearance %s (arena edge included), %s"
            % (
                _metres(m.get("min_obstacle_clearance_m")),
                _count(m.get("obstacle_penetrations"), "penetration"),
            )
        )
    fraction = m.get("safety_active_fraction")
    given = m.get("safety")
    counters: Mapping[str, Any] = given if isinstance(given, Mapping) else {}
    if fraction is None or counters.get("enabled") is False:
        lines.append("  filter:    OFF (safety.enabled = false)")
        return lines
    correction = m.get("safety_max_correction_mps")
    lines.append(
        "  filter:    acted in %.1f %% of the ticks, max correction %s"
        % (100.0 * fraction, "-" if correction is None else "%.3f m/s" % correction)
    )
    events = [_count(m.get("deadlocks"), "deadlock")]
    for key, word, plural in (
        ("failures", "QP failure (braked)", "QP failures (braked)"),
        ("recoveries", "recovery", "recoveries"),
        ("singular_escapes", "singular escape", None),
    ):
        if key in counters:
            events.append(_count(counters[key], word, plural))
    lines.append("             " + ", ".join(events))
    return lines


#: a formation counts as settled once it stays within its tolerance this long, s
SETTLE_HOLD_S = 1.0
#: a shape change has settled once its error stays within this fraction of its step
CHANGE_SETTLE_FRACTION = 0.02


def _held_from(t_s: np.ndarray, inside: np.ndarray, start: int, stop: int, hold_s: float) -> int:
    """The first index in ``[start, stop)`` from which ``inside`` holds for ``hold_s`` (or
    to ``stop`` if that comes first); -1 if none."""
    j = start
    while j < stop:
        if not inside[j]:
            j += 1
            continue
        k = j
        while k < stop and inside[k] and t_s[k] - t_s[j] < hold_s:
            k += 1
        if k >= stop or t_s[k] - t_s[j] >= hold_s:
            return j
        j = k + 1
    return -1


def formation_metrics(
    trace: Any,
    names: Sequence[str],
    angle_mask: Sequence[bool],
    events: Sequence[Mapping[str, Any]],
) -> dict[str, Any]:
    """The formation's figures of a run: ``trace`` a :class:`sim.runner.Trace` (its
    ``formation_settled``, ``reference_t_s``, ``reference``, ``cluster`` and ``error`` in
    the configured cluster's ``names``), ``events`` the coordinator's
    ``formation_events``.  JSON-ready."""
    t = trace.t_s
    k = len(t)
    settled = trace.formation_settled if trace.formation_settled is not None else np.zeros(k, bool)
    reforms = [e for e in events if e.get("kind") == "reform"]
    changes = [e for e in events if e.get("kind") == "change"]
    ref_t = trace.reference_t_s if trace.reference_t_s is not None else t

    def begins_s(event: Mapping[str, Any]) -> float:
        """When ``event`` began on the run's clock (a scheduled change: the first tick
        that tracked its reference time)."""
        if event.get("t_s") is not None:
            return float(event["t_s"])
        j = int(np.searchsorted(ref_t, float(event["reference_t_s"]) - 1e-9))
        return float(t[j]) if j < k else math.inf

    starts = sorted(begins_s(e) for e in list(reforms) + list(changes))
    reform_rows = []
    worst = None
    for event in reforms:
        at_s = float(event["t_s"])
        later = [s for s in starts if s > at_s]
        stop_s = later[0] if later else math.inf
        # settled once its transition has ended (it starts at the measured poses, so it
        # is "within tolerance" from its first tick): on the reference's clock, which the
        # time scale slows
        ends_ref_s = float(event.get("reference_t_s", 0.0)) + float(event.get("duration_s", 0.0))
        j0 = max(
            int(np.searchsorted(t, at_s - 1e-9)),
            int(np.searchsorted(ref_t, ends_ref_s - 1e-9)),
        )
        stop = int(np.searchsorted(t, stop_s)) if later else k
        j = _held_from(t, settled, j0, stop, SETTLE_HOLD_S)
        lost_s = event.get("lost_at_s")
        settled_s = float(t[j]) if j >= 0 else None
        row: dict[str, Any] = {
            "t_s": at_s,
            "why": event.get("why", ""),
            "robots": len(event.get("members", ())),
            "duration_s": _clean(float(event.get("duration_s", math.nan))),
            "straight_time_s": _clean(float(event.get("straight_time_s", math.nan))),
            "lost_at_s": lost_s,
            "settled_s": settled_s,
            "settle_after_reform_s": None if settled_s is None else settled_s - at_s,
            "reform_time_s": None
            if settled_s is None or lost_s is None
            else settled_s - float(lost_s),
        }
        reform_rows.append(row)
        if lost_s is not None:
            if row["reform_time_s"] is None:
                worst = math.inf
            elif worst is None or (worst != math.inf and row["reform_time_s"] > worst):
                worst = row["reform_time_s"]
    transitions = []
    index = dict((name, i) for i, name in enumerate(names))
    for event in changes:
        at_s, over_s = float(event["reference_t_s"]), float(event["over_s"])
        j0 = int(np.searchsorted(ref_t, at_s - 1e-9))
        j1 = int(np.searchsorted(ref_t, at_s + over_s - 1e-9))
        later = [s for s in starts if s > begins_s(event) + 1e-9]
        stop = int(np.searchsorted(t, later[0])) if later else k
        row = {
            "start_s": float(t[j0]) if j0 < k else None,
            "duration_s": over_s,
            "targets": dict(event.get("targets", {})),
            "step": {},
            "overshoot": {},
            "settled_s": {},
        }
        for name in event.get("targets", {}):
            i = index.get(name)
            if i is None or j0 >= k or j1 >= k:
                row["step"][name] = row["overshoot"][name] = row["settled_s"][name] = None
                continue
            step = float(trace.reference[j1, i] - trace.reference[j0, i])
            if angle_mask[i]:
                step = math.remainder(step, 2.0 * math.pi)
            row["step"][name] = step
            if step == 0.0 or not math.isfinite(step):
                row["overshoot"][name] = row["settled_s"][name] = None
                continue
            # the truth past the reference, along the step (error is reference - truth)
            past = -trace.error[j0:stop, i] * math.copysign(1.0, step)
            after = past[j1 - j0 :]
            beyond = np.nanmax(after) if len(after) and not np.isnan(after).all() else math.nan
            row["overshoot"][name] = _clean(max(0.0, float(beyond)) / abs(step))
            inside = np.abs(trace.error[:, i]) <= CHANGE_SETTLE_FRACTION * abs(step)
            j = _held_from(t, inside, j1, stop, SETTLE_HOLD_S)
            row["settled_s"][name] = float(t[j]) if j >= 0 else None
        transitions.append(row)
    return {
        "reforms": len(reforms),
        "reform_time_s": None if worst is None or worst == math.inf else worst,
        "reform_events": reform_rows,
        "transitions": transitions,
    }


def _percent(value: float | None) -> str:
    return "-" if value is None else "%.1f %%" % (100.0 * value)


def format_formation(m: Mapping[str, Any]) -> list[str]:
    """The formation block of the ``cluster sim run`` table (empty when nothing changed):
    each transition's overshoot and settling, each re-forming's times."""
    lines = []
    for change in m.get("transitions", ()):
        parts = []
        for name in change.get("targets", {}):
            settled = change["settled_s"].get(name)
            parts.append(
                "%s overshoot %s, settled %s"
                % (
                    name,
                    _percent(change["overshoot"].get(name)),
                    "never" if settled is None else "at %.2f s" % settled,
                )
            )
        start = change.get("start_s")
        lines.append(
            "  change at %s over %.2f s: %s"
            % ("-" if start is None else "%.2f s" % start, change["duration_s"], "; ".join(parts))
        )
    for event in m.get("reform_events", ()):
        settled = event.get("settle_after_reform_s")
        lines.append(
            "  re-formed at %.2f s (%s): %d robots, planned %.2f s (straight line %.2f s), "
            "settled %s%s"
            % (
                event["t_s"],
                event["why"],
                event["robots"],
                event["duration_s"] or 0.0,
                event["straight_time_s"] or 0.0,
                "never" if settled is None else "%.2f s after" % settled,
                ""
                if event.get("reform_time_s") is None
                else ", %.2f s after the loss" % event["reform_time_s"],
            )
        )
    return ["formation:"] + lines if lines else []
