"""The agent's runtime: link + codec around :class:`~agents.core.AgentCore`.

:meth:`AgentRuntime.step` is one tick at local time ``now_s``:

1. drain the link; decode ``cmd`` frames and hand valid ones for this robot to the
   core (local receive time = ``now_s``); apply ``fault`` frames to the link's fault
   layer; reject (count in :attr:`AgentRuntime.rejected`, log once per reason)
   everything else, and never let one frame stop the loop.  Reasons: ``decode`` (not a
   frame of the expected kind), ``out_of_range`` (a value outside the codec's limits,
   :class:`protocol.codec.OutOfRangeError`: NaN/inf, a twist beyond 100 m/s or
   1000 rad/s, ``ttl_s`` outside (0, 10] s, ``seq`` >= 2**53, ...), ``wrong_id`` (a
   frame naming another robot), ``stale_seq`` / ``seq_jump`` (a command the watchdog
   refuses, :mod:`agents.watchdog`), ``fault_replayed`` / ``fault_stale_seq`` /
   ``fault_seq_jump`` (a fault frame outside its replay window,
   :class:`agents.watchdog.FaultReplayWindow`), ``bad_fault`` (a fault spec the fault model
   refuses; checked before anything changes), ``no_fault_layer``, ``channel``, and
   ``error`` (anything unexpected while handling one frame, logged with its traceback);
2. ``core.tick(now_s)``: read -> odometry -> watchdog -> PID -> write;
3. publish ``state`` (and ``truth`` for simulated backends) every ``state_period_s``,
   headings wrapped to (-pi, pi]; a state the codec refuses (a sensor gone mad) is
   counted as ``encode_failed`` and skipped, the loop goes on.

:meth:`AgentRuntime.counters` gathers the rejection counters (the runtime's and the
link's); :func:`run_realtime` logs them once at exit as one JSON line
(``[<id>] agent counters: {...}``), which tools and the fuzz campaign read.

The agent applies network faults to its own traffic: when the first ``fault`` frame
arrives on a link without a fault layer (no ``apply_fault``), the link is wrapped in a
:class:`~protocol.faulty_link.FaultyAgentLink` from then on (``fault_layer=False`` turns
that off), so an agent that never gets one (a brick behind the gateway, which holds that
robot's fault layer itself) pays nothing for it.  While a fault is in force the ``info`` reply
reports it in ``fault`` and every published state carries the ``"fault"`` flag; both
clear when the fault is cleared or a timed fault (``for_s``) runs out.

Loop latency: a ``cmd`` frame may carry ``state_seq``, the newest state of this robot
the coordinator used (an optional field, :mod:`protocol.messages`).  The runtime keeps
the local publish times of its newest ``PUBLISHED_MEMORY`` states and, for each accepted
command whose ``state_seq`` it still knows, records ``accept time - publish time`` in
:attr:`AgentRuntime.loop_latency` and ``time of the next core tick - publish time`` in
:attr:`AgentRuntime.pid_latency` (bounded :class:`LatencyStats`: a ring of samples plus
a fixed histogram); :func:`run_realtime` logs both at exit as
``[<id>] agent loop latency: <count> commands, p50 ... ms`` (one readable line; the
whole record, histogram included, as JSON at DEBUG: :func:`run_realtime`).  All times
come from ``now_s`` (or, under the real-time driver, its clock), so on one machine the
figure is exact.

:func:`run_realtime` drives it at ``control_period_s`` on the monotonic clock; on a link
with ``wait_frames`` it also wakes for each command, ticks at once, and publishes its
states one period after the command computed from the previous one (minus the usual
loop latency), so that the states of all robots reach the coordinator together; any
exception stops the motors before it propagates.

Brick-side module: Python 3.5 compatible, standard library + msgpack only.
"""

import collections
import json
import logging
import os
import time

from agents.watchdog import FaultReplayWindow
from protocol import codec
from protocol.errors import ConfigError, DecodeError, LinkError
from protocol.faults import FLAG_FAULT, LinkFaults
from protocol.faulty_link import FaultyAgentLink
from protocol.link import CMD, FAULT, STATE, TRUTH
from protocol.mathutil import wrap_to_pi
from protocol.messages import SEQ_LIMIT, Info, State
from protocol.periodic import run_periodic
from protocol.rejects import RejectCounter

log = logging.getLogger(__name__)

VERSION = "0.1.0"

#: publish times of this many newest states are kept to match ``Cmd.state_seq``
PUBLISHED_MEMORY = 16
#: latency samples kept (the newest; count, mean and max cover all)
LATENCY_SAMPLES = 4096
#: environment variable: when "1", :func:`run_realtime` logs the loop latency record at
#: INFO (not DEBUG) at exit, with the kept samples and their times (``loop_samples``;
#: benchmarks window them)
LATENCY_SAMPLES_ENV = "CLUSTERSPACE_LATENCY_SAMPLES"
#: what precedes the JSON of the loop latency record in its log line at exit
#: (``[<id>] agent loop latency record: {...}``, :func:`run_realtime`)
LATENCY_RECORD_PREFIX = "agent loop latency record: "
#: loop latencies the state phase follows (their median is the lead)
PHASE_SAMPLES = 9
#: the state phase moves by the median of this many newest phase errors (one command
#: delayed by a hiccup of the network or the scheduler does not move it)
PHASE_VOTES = 3


#: histogram buckets: 0.05 ms wide below 5 ms, 1 ms wide up to 100 ms, then one more
HIST_FINE_MS = 0.05
HIST_FINE_UPTO_MS = 5.0
HIST_COARSE_UPTO_MS = 100.0


def _bucket(value_ms):
    """Histogram bucket index of a latency in ms (negative ones count as 0)."""
    if value_ms < HIST_FINE_UPTO_MS:
        return max(0, int(value_ms / HIST_FINE_MS))
    fine = int(round(HIST_FINE_UPTO_MS / HIST_FINE_MS))
    if value_ms < HIST_COARSE_UPTO_MS:
        return fine + int(value_ms - HIST_FINE_UPTO_MS)
    return fine + int(HIST_COARSE_UPTO_MS - HIST_FINE_UPTO_MS)


def bucket_upper_ms(index):
    """Upper bound (ms) of histogram bucket ``index`` (inf for the last)."""
    fine = int(round(HIST_FINE_UPTO_MS / HIST_FINE_MS))
    if index < fine:
        return round((index + 1) * HIST_FINE_MS, 6)
    if index < fine + int(HIST_COARSE_UPTO_MS - HIST_FINE_UPTO_MS):
        return HIST_FINE_UPTO_MS + (index - fine + 1)
    return float("inf")


class LatencyStats(object):
    """A bounded latency record: the newest ``size`` samples (s) in a ring, each with
    the local time it refers to when :meth:`add` was given one (``at_s``: for the loop
    latency the state's publish time; a benchmark keeps a common window of several
    records with it, :meth:`timed_samples`), a fixed histogram of every sample (0.05 ms
    buckets below 5 ms, 1 ms ones to 100 ms, then one; records of several processes
    merge by adding it), and the count, sum and maximum of every sample.
    :meth:`summary` gives percentiles (nearest rank, over the kept samples) in
    milliseconds."""

    def __init__(self, size=LATENCY_SAMPLES):
        self.size = int(size)
        self._ring = []
        self._times = []
        self._next = 0
        self.count = 0
        self.total_s = 0.0
        self.max_s = 0.0
        self.hist = [0] * (_bucket(float("inf")) + 1)

    def add(self, value_s, at_s=None):
        """Record one sample ``value_s`` (s); ``at_s`` the local time it refers to."""
        value_s = float(value_s)
        self.hist[_bucket(1000.0 * value_s)] += 1
        if len(self._ring) < self.size:
            self._ring.append(value_s)
            self._times.append(at_s)
        else:
            self._ring[self._next] = value_s
            self._times[self._next] = at_s
            self._next = (self._next + 1) % self.size
        self.count += 1
        self.total_s += value_s
        if value_s > self.max_s:
            self.max_s = value_s

    def samples(self):
        """The kept samples (s), oldest first."""
        return self._ring[self._next :] + self._ring[: self._next]

    def timed_samples(self):
        """The kept samples as ``(at_s, value_s)`` pairs, oldest first (``at_s`` None
        for a sample added without a time)."""
        times = self._times[self._next :] + self._times[: self._next]
        return list(zip(times, self.samples()))

    def percentile_s(self, q):
        """The ``q`` quantile (0..1, nearest rank) of the kept samples, s; None if none."""
        if not self._ring:
            return None
        ordered = sorted(self._ring)
        rank = int(q * len(ordered) + 0.5) - 1
        return ordered[min(len(ordered) - 1, max(0, rank))]

    def summary(self):
        """``{"count", "kept", "mean_ms", "p50_ms", "p90_ms", "p99_ms", "max_ms",
        "hist"}`` (None figures before the first sample); ``hist`` maps the upper bound
        of each non-empty bucket (ms, as text; "inf" for the last) to its count."""
        out = {
            "count": self.count,
            "kept": len(self._ring),
            "hist": dict(("%g" % bucket_upper_ms(i), n) for i, n in enumerate(self.hist) if n),
        }
        if not self.count:
            for key in ("mean_ms", "p50_ms", "p90_ms", "p99_ms", "max_ms"):
                out[key] = None
            return out
        out["mean_ms"] = 1000.0 * self.total_s / self.count
        out["p50_ms"] = 1000.0 * self.percentile_s(0.5)
        out["p90_ms"] = 1000.0 * self.percentile_s(0.9)
        out["p99_ms"] = 1000.0 * self.percentile_s(0.99)
        out["max_ms"] = 1000.0 * self.max_s
        return out


def latency_text(record):
    """The readable one-line form of a loop latency record ``record``
    (:meth:`AgentRuntime.latency_summary`): ``"<count> commands, p50 <ms> ms, p90 <ms> ms,
    p99 <ms> ms, max <ms> ms (to the wheel PID: p50 <ms> ms, p99 <ms> ms)"``, or ``"no
    command answered a known state"`` before the first sample."""
    loop, pid = record["loop"], record["pid"]
    if not loop["count"]:
        return "no command answered a known state"
    text = "%d commands, p50 %.2f ms, p90 %.2f ms, p99 %.2f ms, max %.2f ms" % (
        loop["count"],
        loop["p50_ms"],
        loop["p90_ms"],
        loop["p99_ms"],
        loop["max_ms"],
    )
    if pid["count"]:
        text += " (to the wheel PID: p50 %.2f ms, p99 %.2f ms)" % (pid["p50_ms"], pid["p99_ms"])
    return text


class AgentRuntime(object):
    """Runs one robot: ``config`` (agent config), ``core`` (AgentCore), ``link`` (AgentLink).

    ``fault_layer`` (bool): on the first ``fault`` frame, wrap a ``link`` that has no
    fault layer of its own in a :class:`~protocol.faulty_link.FaultyAgentLink` (default
    True); with False, ``fault`` frames on such a link are rejected (``no_fault_layer``).
    ``first_state_seq`` (int, default 0): the published states are numbered from this
    plus one; a live agent passes :func:`protocol.messages.wall_clock_seq` (its start
    time in microseconds), so a restarted agent's states are newer than its previous
    incarnation's; a lockstep simulation keeps 0 (its runs must not depend on the clock).
    """

    def __init__(self, config, core, link, fault_layer=True, first_state_seq=0):
        self.config = config
        self.core = core
        self.link = link
        self._fault_layer = fault_layer
        self.robot_id = config.robot_id
        # reason -> frames rejected; the first of each reason is logged
        self.rejected = RejectCounter(log, prefix="[%s] " % self.robot_id)
        self._state_seq = int(first_state_seq) % SEQ_LIMIT
        self._fault_window = FaultReplayWindow()
        self.fault_seq = -1  # seq of the fault frame last applied (info's fault_seq)
        self._state_origin_s = None
        self._state_k = 0
        self._applied_faults = None
        self.commands_applied = 0
        self.states_published = 0  # states handed to the link (seq consumed, sent)
        self.fault_spec = {}
        # loop latency: publish time of the newest states by seq, and two records of
        # "state published -> the command computed from it (Cmd.state_seq)": accepted
        # by the runtime (``loop_latency``) and in force at the wheel PID, i.e. the next
        # core tick (``pid_latency``; the same when commands are only taken in ticks)
        self._published = collections.OrderedDict()
        self.loop_latency = LatencyStats()
        self.pid_latency = LatencyStats()
        self._pid_pending_s = None
        # state phase following (the real-time driver with wake-ups turns it on): the
        # next state is published one period after the command computed from the newest
        # state arrived, minus the usual loop latency, so that the states of all robots
        # reach the coordinator together, just before it ticks
        self.follow_commands = False
        self.publish_tolerance_s = None  # None: half a tick (see step)
        # the real-time driver sets its clock here: a state's publish time is then taken
        # right before it is sent (after the tick's work), else it is the tick's now_s
        self.clock = None
        self._phase_latencies = collections.deque(maxlen=PHASE_SAMPLES)
        self._phase_errors = collections.deque(maxlen=PHASE_VOTES)  # see _follow
        self._followed_seq = None  # the state whose first command re-phased us
        self.link.set_info(self._info_frame(0.0))

    def _info_frame(self, now_s):
        cfg = self.config
        return codec.encode(
            Info(
                id=self.robot_id,
                seq=0,
                t=now_s,
                backend=self.core.hardware.name,
                version=VERSION,
                wheel_radius_m=cfg.wheel_radius_m,
                wheel_separation_m=cfg.wheel_separation_m,
                max_wheel_speed_radps=cfg.max_wheel_speed_radps,
                fault=dict(self.fault_spec),
            ),
            {"body_radius_m": float(cfg.body_radius_m), "fault_seq": self.fault_seq},
        )

    def _decode(self, payload, kind, extras=None):
        """The decoded ``kind`` message of ``payload`` if it is for this robot, or None
        (counted: ``decode``, ``out_of_range`` or ``wrong_id``); ``extras`` a dict for
        its optional fields (``codec.decode``)."""
        try:
            msg = codec.decode(payload, expected_kind=kind, extras=extras)
        except codec.OutOfRangeError as exc:
            self.rejected.reject("out_of_range", "%s: %s" % (kind, exc))
            return None
        except DecodeError as exc:
            self.rejected.reject("decode", "%s: %s" % (kind, exc))
            return None
        if msg.id != self.robot_id:
            self.rejected.reject("wrong_id", "%s for %r" % (kind, msg.id))
            return None
        return msg

    def ingest(self, now_s):
        """Take the frames that have arrived by ``now_s`` without running a tick (a
        real-time driver woken by a command calls this: the command is accepted, and its
        local receive time taken, as it arrives; the PID uses it on its next tick)."""
        self._ingest(now_s)

    def _ingest(self, now_s):
        for channel, payload in self.link.receive(now_s):
            try:
                self._take(channel, payload, now_s)
            except Exception as exc:  # one bad frame must never stop the loop
                self.rejected.reject(
                    "error", "%s frame: %s: %s" % (channel, type(exc).__name__, exc), exc_info=True
                )

    def _take(self, channel, payload, now_s):
        """Handle one received frame (``channel``, ``payload`` bytes) at ``now_s``."""
        if channel == CMD:
            extras = {}
            msg = self._decode(payload, "cmd", extras)
            if msg is None:
                return
            epoch = extras.get("epoch", -1)
            if self.core.offer_command(msg.seq, msg.twist, msg.ttl_s, now_s, epoch):
                self.commands_applied += 1
                self._applied(extras.get("state_seq", -1), now_s)
            else:
                watchdog = self.core.watchdog
                self.rejected.reject(
                    watchdog.refusal,
                    "command seq %d (epoch %d) after %d (epoch %d)"
                    % (msg.seq, epoch, watchdog.last_seq, watchdog.epoch),
                )
        elif channel == FAULT:
            self._apply_fault(payload, now_s)
        else:
            self.rejected.reject("channel", "unexpected channel %r" % (channel,))

    def _apply_fault(self, payload, now_s):
        msg = self._decode(payload, "fault")
        if msg is None:
            return
        try:  # check the spec before anything changes (no fault layer for a bad frame)
            LinkFaults.from_dict(msg.spec)
        except ConfigError as exc:
            self.rejected.reject("bad_fault", str(exc))
            return
        if not self._fault_window.admit(msg.seq, now_s, self.rejected):
            return
        apply = getattr(self.link, "apply_fault", None)
        if apply is None and self._fault_layer:
            self.link = FaultyAgentLink(self.link, now_s=now_s)
            log.info("[%s] link wrapped in a fault layer", self.robot_id)
            apply = self.link.apply_fault
        if apply is None:
            self.rejected.reject("no_fault_layer", "this link has no fault layer")
            return
        try:
            apply(msg.spec, now_s)
        except ConfigError as exc:
            self.rejected.reject("bad_fault", str(exc))
            return
        faults = getattr(self.link, "faults", None)
        # a spec that changes nothing (e.g. {} or {"delay_s": 0}) is reported as clear
        active = bool(msg.spec) if faults is None else not faults.is_clear()
        self.fault_spec = dict(msg.spec) if active else {}
        self.fault_seq = msg.seq
        self._applied_faults = faults
        log.info("[%s] fault layer now %s", self.robot_id, self.fault_spec or "clear")
        self.link.set_info(self._info_frame(now_s))

    def _applied(self, state_seq, now_s):
        """A command computed from our state ``state_seq`` was accepted at ``now_s``:
        record the loop latency (if we still know that state) and follow its phase."""
        published_s = self._published.get(state_seq)
        if published_s is None:  # -1, an old coordinator, or a state long gone
            return
        latency_s = now_s - published_s
        self.loop_latency.add(latency_s, published_s)
        self._pid_pending_s = published_s
        if (
            self.follow_commands
            and state_seq == self._state_seq
            and state_seq != self._followed_seq
        ):
            # (only the first command computed from a state: a second one -- the
            # coordinator ticked again before our next state, e.g. catching up after
            # a late tick -- says nothing about when it ticks on our states)
            self._followed_seq = state_seq
            self._follow(latency_s, now_s)

    def _follow(self, latency_s, now_s):
        """Re-phase the state schedule towards ``now_s + period - lead``, lead the median
        recent loop latency (at most a tenth of the period).  Only for a command computed
        from the newest state (the caller checks) within a period: over a slow link,
        where commands answer older states, the own schedule stays.

        The schedule moves by the median of the last ``PHASE_VOTES`` phase errors (the
        target minus the state due next), not to the newest target: a single command
        late by a hiccup (a scheduler or network stall of a few ms) would otherwise
        delay this robot's next state by as much, past the coordinator's late-tick
        deadline, and the coordinator would tick without it (a stale command and a
        round of waiting: three tail samples per hiccup).  Before that many commands
        (start-up) it follows the newest one."""
        period = self.config.state_period_s
        if not 0.0 <= latency_s < period:
            return
        self._phase_latencies.append(latency_s)
        ordered = sorted(self._phase_latencies)
        lead = min(ordered[len(ordered) // 2], 0.1 * period)
        due = self.next_state_due_s()
        target = now_s + period - lead
        if due is None:
            due = target
        errors = self._phase_errors
        errors.append(target - due)
        if len(errors) < PHASE_VOTES:
            shift = errors[-1]
        else:
            shift = sorted(errors)[len(errors) // 2]
        for i in range(len(errors)):  # (the errors are relative to the schedule)
            errors[i] -= shift
        self._state_origin_s = due + shift
        self._state_k = 0

    def next_state_due_s(self):
        """Local time the next state is due (None before the first tick)."""
        if self._state_origin_s is None:
            return None
        return self._state_origin_s + self._state_k * self.config.state_period_s

    def latency_summary(self, samples=False):
        """The loop latency record as a JSON-ready dict: ``robot``, ``loop`` (state
        published -> command computed from it accepted) and ``pid`` (-> in force at the
        wheel PID), each :meth:`LatencyStats.summary`; with ``samples``, also
        ``loop_samples``: ``{"published_s": [...], "latency_s": [...]}``, the kept loop
        samples with the publish time of their state (local clock, oldest first)."""
        out = {
            "robot": self.robot_id,
            "loop": self.loop_latency.summary(),
            "pid": self.pid_latency.summary(),
        }
        if samples:
            timed = [(t, v) for t, v in self.loop_latency.timed_samples() if t is not None]
            out["loop_samples"] = {
                "published_s": [round(t, 6) for t, _v in timed],
                "latency_s": [round(v, 7) for _t, v in timed],
            }
        return out

    @property
    def fault_active(self):
        """True while a fault is in force on this robot's link."""
        return bool(self.fault_spec)

    def _check_fault_expiry(self, now_s):
        """Report a timed fault that ran out (the link cleared it) in ``info``."""
        if self.fault_spec and getattr(self.link, "faults", None) is not self._applied_faults:
            log.info("[%s] timed fault expired; fault layer clear", self.robot_id)
            self.fault_spec = {}
            self._applied_faults = None
            self.link.set_info(self._info_frame(now_s))

    def step(self, now_s):
        """One agent tick at local monotonic time ``now_s`` (s)."""
        self._ingest(now_s)
        self._check_fault_expiry(now_s)
        self.core.tick(now_s)
        if self._pid_pending_s is not None:
            self.pid_latency.add(now_s - self._pid_pending_s, self._pid_pending_s)
            self._pid_pending_s = None
        # states at start + k * period (no accumulated float drift); a half-tick of
        # tolerance so a state period equal to the tick period publishes every tick
        period = self.config.state_period_s
        tolerance = self.publish_tolerance_s
        if tolerance is None:
            tolerance = 0.5 * min(period, self.config.control_period_s)
        if self._state_origin_s is None:
            self._state_origin_s = now_s
        due = self._state_origin_s + self._state_k * period
        if now_s + tolerance >= due:
            self._publish(now_s)
            self._state_k += 1
            if now_s - due > period:  # overran by more than a period: skip the backlog
                self._state_origin_s = now_s
                self._state_k = 1
                self._phase_errors.clear()  # relative to the old schedule

    def _publish(self, now_s):
        core = self.core
        self._state_seq += 1
        x_m, y_m, theta_rad = core.pose
        state = State(
            id=self.robot_id,
            seq=self._state_seq,
            t=now_s,
            pose=[x_m, y_m, wrap_to_pi(theta_rad)],
            twist=list(core.twist),
            wheel_speeds=list(core.wheel_speeds),
            cmd_seq=core.cmd_seq,
            flags=list(core.flags),
        )
        if self.fault_spec:
            state.flags.append(FLAG_FAULT)
        try:
            frame = codec.encode(state)
            published = self._published
            published[self._state_seq] = now_s if self.clock is None else self.clock()
            if len(published) > PUBLISHED_MEMORY:
                published.popitem(last=False)
            self.link.send(STATE, frame, now_s)
            self.states_published += 1
            truth = core.hardware.truth_pose() if self.config.publish_truth else None
            if truth is not None:  # (a plant's heading is not wrapped)
                pose = [truth[0], truth[1], wrap_to_pi(truth[2])]
                self.link.send(TRUTH, codec.encode(state._replace(pose=pose)), now_s)
        except LinkError as exc:
            self.rejected.reject("send_failed", str(exc))
        except codec.EncodeError as exc:  # values beyond the codec's limits: skip this one
            self.rejected.reject("encode_failed", str(exc))

    def counters(self):
        """The rejection counters as a JSON-ready dict: ``rejected`` (reason -> count,
        this runtime), ``link_rejected`` (the UDP link's, ``{}`` for other links),
        ``inbox_overflowed`` (frames a zenoh link dropped because the loop lagged, 0 for
        other links), ``commands_applied``, ``states_published`` (states handed to the
        link, a fault layer's drops included) and ``state_seq`` (the newest one's ``seq``;
        the first was ``state_seq - states_published + 1``)."""
        link = self.link
        inner = getattr(link, "inner", link)  # under a fault layer
        return {
            "robot": self.robot_id,
            "rejected": dict(self.rejected),
            "link_rejected": dict(getattr(inner, "rejected", None) or {}),
            "inbox_overflowed": int(getattr(inner, "inbox_overflowed", 0) or 0),
            "commands_applied": self.commands_applied,
            "states_published": self.states_published,
            "state_seq": self._state_seq,
        }

    def stop(self):
        """Stop the motors (safe to call more than once)."""
        self.core.stop()


def _run_woken(runtime, period_s, should_stop, clock, sleep):
    """The loop of :func:`run_realtime` on a link with ``wait_frames``: ticks every
    ``period_s`` and at every state due time (the state phase follows the commands,
    :attr:`AgentRuntime.follow_commands`); in between it sleeps in ``wait_frames``, takes
    a command the moment it arrives (:meth:`AgentRuntime.ingest`) and ticks at once, so
    that the wheel PID uses it without waiting for the next tick of the grid (which then
    restarts from there: the inner loop runs at least every ``period_s``)."""
    runtime.follow_commands = True
    runtime.publish_tolerance_s = min(0.0005, 0.25 * period_s)
    runtime.clock = clock
    overruns = 0
    next_s = clock()
    while not should_stop():
        now = clock()
        due = runtime.next_state_due_s()
        state_tick = due is not None and due < next_s
        target = due if state_tick else next_s
        if now >= target:
            runtime.step(now)
            if state_tick:  # a state tick: the inner-loop grid restarts here
                next_s = now + period_s
            else:
                next_s += period_s
                if clock() - next_s > period_s:  # overran: skip the backlog
                    overruns += 1
                    next_s = clock()
            continue
        wait = getattr(runtime.link, "wait_frames", None)
        if wait is None:  # (a fault layer wraps the link now: it delays frames itself)
            sleep(target - now)
        elif wait(target - now):
            applied = runtime.commands_applied
            now = clock()
            runtime.ingest(now)
            if runtime.commands_applied != applied:
                # a new command: tick now, so that the wheel PID has its set-point at once
                # (not up to a period later); the inner-loop grid restarts here
                runtime.step(now)
                next_s = now + period_s
    return overruns


def run_realtime(runtime, period_s, should_stop, clock=time.monotonic, sleep=time.sleep):
    """Drive ``runtime.step`` every ``period_s`` (see :func:`protocol.periodic.run_periodic`).

    When the link offers ``wait_frames(timeout_s)`` (block until a frame may have arrived
    or the timeout passed; True if woken by a frame -- the zenoh links of
    :mod:`clusterspace.services`), commands are taken the moment they arrive and the
    state phase follows them (:func:`_run_woken`); otherwise (the brick's UDP link,
    in-process links) the loop is strictly periodic.

    The motors are stopped on every exit path, including exceptions, which are
    re-raised after the stop; then the rejection counters (:meth:`AgentRuntime.counters`)
    are logged as one line ``[<id>] agent counters: <JSON>`` (INFO), the loop latency
    as one readable line ``[<id>] agent loop latency: <count> commands, p50 ... ms``
    (INFO, :func:`latency_text`) and its whole record
    (:meth:`AgentRuntime.latency_summary`, histogram included) as
    ``[<id>] agent loop latency record: <JSON>``: at DEBUG, or at INFO with its kept
    samples when the environment has ``CLUSTERSPACE_LATENCY_SAMPLES=1`` (what the
    latency benchmark reads).  Returns the overrun count.
    """
    try:
        if getattr(runtime.link, "wait_frames", None) is not None:
            return _run_woken(runtime, period_s, should_stop, clock, sleep)
        return run_periodic(runtime.step, period_s, should_stop, clock, sleep)
    finally:
        runtime.stop()
        try:
            log.info(
                "[%s] agent counters: %s",
                runtime.robot_id,
                json.dumps(runtime.counters(), sort_keys=True),
            )
            samples = os.environ.get(LATENCY_SAMPLES_ENV, "").strip() == "1"
            record = runtime.latency_summary(samples)
            log.info("[%s] agent loop latency: %s", runtime.robot_id, latency_text(record))
            log.log(
                logging.INFO if samples else logging.DEBUG,
                "[%s] %s%s",
                runtime.robot_id,
                LATENCY_RECORD_PREFIX,
                json.dumps(record, sort_keys=True),
            )
        except Exception as exc:  # reporting must not hide the real exit reason
            log.warning("[%s] agent counters unavailable: %s", runtime.robot_id, exc)
