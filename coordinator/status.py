"""The coordinator's ``status`` message, built from its per-robot tracks and its tick.

:func:`status_robots` is the ``Status.robots`` map (one entry per robot, or -- for a
cluster of more than ``limit`` robots -- the robots that are not ok first plus a
whole-cluster summary), :func:`cluster_figures` the cluster variables, reference and
errors a status carries (the first :data:`~protocol.messages.MAX_STATUS_DIMS` of a big
cluster, with summary error figures), :func:`status_message` the message itself.  Pure:
time is an argument, nothing is sent (:class:`~coordinator.runtime.CoordinatorRuntime`
publishes it).  The fields are those of docs/protocol.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from coordinator.track import RobotTrack
from protocol.messages import FLAG_WATCHDOG, MAX_STATUS_DIMS, STATUS_SUMMARY_KEY, Status

#: per-robot entries in one status at most (the frame limit is 64 KiB, an entry is up to
#: ~300 bytes); a bigger cluster's status lists the robots that are not ok first, then
#: the others in cluster order, and adds the whole-cluster summary
#: ``robots[STATUS_SUMMARY_KEY]`` (:func:`status_robots`)
STATUS_ROBOT_ENTRIES = 128
#: ids of robots that are not ok listed in the status summary at most
SUMMARY_IDS = 32

#: a robot entry: str keys, values of the kinds docs/protocol.md allows
Entry = dict[str, Any]


def robot_entry(track: RobotTrack, now_s: float, ok: bool) -> Entry:
    """The status entry of one robot at local time ``now_s`` (s); ``ok`` is whether the
    coordinator counts it ok (:meth:`~coordinator.runtime.CoordinatorRuntime.robot_ok`)."""
    entry: Entry = {
        "age_s": min(track.age_s(now_s), 1e9),
        "states": track.states,
        "rejected": track.rejected,
        "rate_hz": track.rate_hz(now_s),
        "loss": track.loss(now_s),
        "lost": track.lost,
        "present": track.present,
        "ok": ok,
        "rtt_s": track.rtt_s,
        "fault": track.fault_text,
        "safety": bool(track.safety_active),
        "member": bool(track.member),
    }
    if track.info is not None:
        entry["backend"] = track.info.backend
    state = track.state
    if state is not None:
        entry["pose"] = list(state.pose)  # (decoded: a fresh list of floats)
        entry["flags"] = list(state.flags)
        entry["cmd_seq"] = state.cmd_seq
    if track.truth is not None:
        entry["truth"] = list(track.truth)
    return entry


def status_robots(
    tracks: Mapping[str, RobotTrack],
    robot_ids: Sequence[str],
    ok: Callable[[RobotTrack], bool],
    now_s: float,
    limit: int = STATUS_ROBOT_ENTRIES,
) -> dict[str, Entry]:
    """The ``Status.robots`` map at ``now_s`` (s) of the robots ``robot_ids`` (cluster
    order; ``tracks`` by id, in that order), ``ok(track)`` telling which are ok.

    A cluster of at most ``limit`` robots: one entry per robot (docs/protocol.md).
    A bigger one: entries of at most ``limit`` robots -- every robot that is not ok
    first (cluster order), then ok ones in cluster order -- and the whole-cluster
    summary under :data:`~protocol.messages.STATUS_SUMMARY_KEY`: ``robots`` (cluster
    size), ``listed`` (entries in this status), ``ok``, ``not_ok``, ``present``,
    ``watchdog`` (robots reporting the watchdog flag), ``fault`` (robots with an
    active fault), ``safety`` (robots whose command the safety filter changed at the
    newest tick), ``states``, ``lost``, ``rejected`` (totals), ``age_max_s`` (the
    stalest state, s; 1e9 when a robot never reported), ``rate_hz_min`` and ``loss_max``
    (over the robots whose figure is known, nil if none), ``rtt_s_median`` (the median
    robot's round trip, nil if none) and ``not_ok_ids`` (the first :data:`SUMMARY_IDS`
    robots that are not ok)."""
    if len(tracks) <= limit:
        return dict((rid, robot_entry(t, now_s, ok(t))) for rid, t in tracks.items())
    bad: list[str] = []
    good: list[str] = []
    for rid in robot_ids:
        (good if ok(tracks[rid]) else bad).append(rid)
    listed = (bad + good)[:limit]
    bad_set = set(bad)
    robots = dict((rid, robot_entry(tracks[rid], now_s, rid not in bad_set)) for rid in listed)
    present = watchdog = faulty = states = lost = rejected = safety = 0
    age_max = 0.0
    rate_min: float | None = None
    loss_max: float | None = None
    rtts: list[float] = []
    for rid in robot_ids:
        track = tracks[rid]
        present += track.present
        faulty += bool(track.fault_text)
        safety += bool(track.safety_active)
        states += track.states
        lost += track.lost
        rejected += track.rejected
        age_max = max(age_max, min(track.age_s(now_s), 1e9))
        rate_hz = track.rate_hz(now_s)
        if rate_hz is not None and (rate_min is None or rate_hz < rate_min):
            rate_min = rate_hz
        loss = track.loss(now_s)
        if loss is not None and (loss_max is None or loss > loss_max):
            loss_max = loss
        if track.state is not None and FLAG_WATCHDOG in track.state.flags:
            watchdog += 1
        rtt_s = track.rtt_s
        if rtt_s is not None:
            rtts.append(rtt_s)
    rtts.sort()
    robots[STATUS_SUMMARY_KEY] = {
        "robots": len(robot_ids),
        "listed": len(listed),
        "ok": len(good),
        "not_ok": len(bad),
        "present": present,
        "watchdog": watchdog,
        "fault": faulty,
        "safety": safety,
        "states": states,
        "lost": lost,
        "rejected": rejected,
        "age_max_s": age_max,
        "rate_hz_min": rate_min,
        "loss_max": loss_max,
        "rtt_s_median": rtts[len(rtts) // 2] if rtts else None,
        "not_ok_ids": bad[:SUMMARY_IDS],
    }
    return robots


def error_figures(n: int, error: Iterable[float]) -> dict[str, float]:
    """Summary figures of all ``n`` cluster variables' errors (a status carries only the
    first ``MAX_STATUS_DIMS``): ``dims``, ``error_rms`` and ``error_max_abs``."""
    finite = [abs(float(e)) for e in error if math.isfinite(e)]
    rms = math.sqrt(sum(e * e for e in finite) / len(finite)) if finite else 0.0
    return {"dims": n, "error_rms": rms, "error_max_abs": max(finite) if finite else 0.0}


def cluster_figures(
    names: Sequence[str],
    values: Sequence[float] | None,
    reference_values: Sequence[float] | None,
    error: Sequence[float] | None,
) -> tuple[list[str], list[float], list[float], list[float], dict[str, float] | None]:
    """``(names, cluster, reference, error, dims)`` as a status carries them: the cluster
    variables ``names`` with their values, reference values and errors of the tick (None:
    the tick computed none, zeros are sent); for more than ``MAX_STATUS_DIMS`` variables
    the first ``MAX_STATUS_DIMS`` and ``dims`` the :func:`error_figures` of all of them
    (for the summary entry), otherwise ``dims`` None."""
    n = len(names)
    nan_free = [0.0] * n
    out_values = list(values) if values is not None else nan_free
    out_reference = list(reference_values) if reference_values is not None else nan_free
    out_error = list(error) if error is not None else nan_free
    out_names = list(names)
    dims = None
    if n > MAX_STATUS_DIMS:  # a big n-robot cluster: the first MAX_STATUS_DIMS variables
        dims = error_figures(n, out_error)
        out_names = out_names[:MAX_STATUS_DIMS]
        out_values = out_values[:MAX_STATUS_DIMS]
        out_reference = out_reference[:MAX_STATUS_DIMS]
        out_error = out_error[:MAX_STATUS_DIMS]
    return out_names, out_values, out_reference, out_error, dims


def status_message(
    coordinator_id: str,
    seq: int,
    now_s: float,
    mode: str,
    figures: tuple[list[str], list[float], list[float], list[float], dict[str, float] | None],
    robots: dict[str, Entry],
) -> Status:
    """The :class:`~protocol.messages.Status` number ``seq`` at ``now_s`` (s) in ``mode``
    (its wire text), with the :func:`cluster_figures` ``figures`` (their ``dims`` go into
    the summary entry of ``robots``, which is :func:`status_robots`'s map)."""
    names, values, reference_values, error, dims = figures
    if dims is not None:
        robots.setdefault(STATUS_SUMMARY_KEY, {}).update(dims)
    return Status(
        id=coordinator_id,
        seq=seq,
        t=now_s,
        mode=mode,
        names=names,
        cluster=values,
        reference=reference_values,
        error=error,
        robots=robots,
    )
