"""The coordinator's real-time driver: :func:`run_realtime` calls
:meth:`CoordinatorRuntime.step` on the monotonic clock.

:meth:`CoordinatorRuntime.step` is pure (the lockstep simulator calls
it on a virtual clock); this module only decides *when* it runs.  The driver ticks every
``control_period_s``, or -- on a link with ``wait_frames`` -- as soon as every robot ok at
the last tick has sent a newer state (between 0.8 and 1.2 periods after the previous tick;
up to 1.6 when no state of the round has come by then, a stall that delays them all), and
after a late tick it answers the states that tick went without as soon as they arrive (a
catch-up tick), see :func:`_run_woken`.  At exit it logs the runtime's counters
(:meth:`CoordinatorRuntime.counters`) as one JSON line,
``coordinator counters: {...}``.
"""

import json
import logging
import time
from collections.abc import Callable

from coordinator.runtime import CoordinatorRuntime
from protocol.periodic import run_periodic

log = logging.getLogger(__name__)

#: event-driven real-time driver (:func:`run_realtime` on a link with ``wait_frames``):
#: no tick sooner than this fraction of the period after the previous one (the rate cap;
#: the agents' 40 Hz states set the rate), none later than (1 + this) periods (a late or
#: missing robot does not hold the others)
MIN_TICK_FRACTION = 0.8
LATE_TICK_FRACTION = 0.2

#: event-driven driver: if no robot of the round has sent a newer state by the late
#: tick's deadline, it waits until (1 + this) periods after the previous tick instead
#: (a tick on no new state at all only repeats the previous commands, a period older)
QUIET_TICK_FRACTION = 0.6


def _run_woken(
    runtime: CoordinatorRuntime,
    period_s: float,
    should_stop: Callable[[], bool],
    clock: Callable[[], float],
    sleep: Callable[[float], object],
) -> int:
    """The loop of :func:`run_realtime` on a link with ``wait_frames``: frames are taken
    as they arrive (:meth:`CoordinatorRuntime.ingest`), and a tick runs as soon as the
    round is complete (:meth:`CoordinatorRuntime.round_complete`: every robot ok at the
    last tick has sent a newer state) but not sooner than ``MIN_TICK_FRACTION`` periods
    after the previous tick, and at the latest ``1 + LATE_TICK_FRACTION`` periods after
    it -- ``1 + QUIET_TICK_FRACTION`` periods if no robot of the round had sent a newer
    state by then (a stall of the host or the network that delays every state: a tick
    then would only answer the same states again, and when they come, they come in a
    bunch).  ``step(now_s)`` itself is unchanged
    (the lockstep simulator calls it on its virtual clock).

    A *catch-up* tick follows a late one: the states the late tick went without (a
    robot's state delayed past the deadline by a stall of the network or the host) are
    answered the moment the last of them arrives, not a whole round later, and the
    rate cap and the deadline still count from the late tick (so the next regular tick
    keeps its cadence).  Without it, those states would wait most of a period, and the
    agents, whose state phase follows the commands, would lock onto a coordinator that
    ticks at its rate cap on states that arrived just after each tick (measured:
    rounds of 17-25 ms loop latency after one stall of ~6 ms)."""
    min_gap_s = MIN_TICK_FRACTION * period_s
    max_gap_s = (1.0 + LATE_TICK_FRACTION) * period_s
    quiet_gap_s = (1.0 + QUIET_TICK_FRACTION) * period_s
    overruns = 0
    last_s: float | None = None
    deadline = 0.0  # (set before it is read: the first pass ticks)
    # after a late tick: {robot id: state seq} of those it went without
    missing: dict[str, int] | None = None
    while not should_stop():
        now = clock()
        runtime.ingest(now)
        catch_up = missing is not None and runtime.reported_since(missing)
        if last_s is not None:
            if runtime.round_complete():
                deadline = last_s + min_gap_s
            elif runtime.round_quiet(last_s + max_gap_s):
                deadline = last_s + quiet_gap_s
            else:
                deadline = last_s + max_gap_s
        if catch_up or last_s is None or now >= deadline:
            missing = None
            if not catch_up:
                if last_s is not None and now - last_s > 2.0 * period_s:
                    overruns += 1
                if last_s is not None and not runtime.round_complete():
                    missing = runtime.round_stale()
                last_s = now
            runtime.step(now)
            continue
        timeout = deadline - now
        wait = getattr(runtime.link, "wait_frames", None)
        if wait is None:
            sleep(min(timeout, 0.001))
        else:
            wait(timeout)
    return overruns


def run_realtime(
    runtime: CoordinatorRuntime,
    period_s: float,
    should_stop: Callable[[], bool],
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], object] = time.sleep,
) -> int:
    """Drive ``runtime.step`` until ``should_stop()``; returns overruns.

    On a link with ``wait_frames(timeout_s)`` (block until a frame may have arrived; the
    zenoh link of :mod:`clusterspace.services`) a tick follows the arrival of the states
    of the cluster (:func:`_run_woken`): the loop's latency is then the network's, not up
    to a period of waiting for a free-running clock.  Otherwise ``step`` runs every
    ``period_s`` (:func:`protocol.periodic.run_periodic`).

    On every exit path the counters (:meth:`CoordinatorRuntime.counters`) are logged as
    one line ``coordinator counters: <JSON>``."""
    try:
        if getattr(runtime.link, "wait_frames", None) is not None:
            return _run_woken(runtime, period_s, should_stop, clock, sleep)
        return run_periodic(runtime.step, period_s, should_stop, clock, sleep)
    finally:
        try:
            log.info("coordinator counters: %s", json.dumps(runtime.counters(), sort_keys=True))
        except Exception as exc:  # reporting must not hide the real exit reason
            log.warning("coordinator counters unavailable: %s", exc)
