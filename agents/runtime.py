"""The agent's runtime: link + codec around :class:`~agents.core.AgentCore`.

:meth:`AgentRuntime.step` is one tick at local time ``now_s``:

1. drain the link; decode ``cmd`` frames and hand valid ones for this robot to the
   core (local receive time = ``now_s``); apply ``fault`` frames to the link's fault
   layer; reject (count in :attr:`AgentRuntime.rejected`, log once per reason)
   everything else, and never let one frame stop the loop.  Reasons: ``decode`` (not a
   frame of the expected kind), ``out_of_range`` (a value outside the codec's limits,
   :class:`protocol.codec.OutOfRangeError`: NaN/inf, a twist beyond 100 m/s or
   1000 rad/s, ``ttl_s`` outside (0, 10] s, ``seq`` >= 2**53, ...), ``wrong_id`` (a
   frame naming another robot), ``stale_seq`` (a command whose ``seq`` does not exceed
   the last applied one), ``bad_fault`` (a fault spec the fault model refuses; checked
   before anything changes), ``no_fault_layer``, ``channel``, and ``error`` (anything
   unexpected while handling one frame, logged with its traceback);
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

:func:`run_realtime` drives it at ``control_period_s`` on the monotonic clock; any
exception stops the motors before it propagates.

Brick-side module: Python 3.5 compatible, standard library + msgpack only.
"""

import json
import logging
import time

from protocol import codec
from protocol.errors import ConfigError, DecodeError, LinkError
from protocol.faults import FLAG_FAULT, LinkFaults
from protocol.faulty_link import FaultyAgentLink
from protocol.link import CMD, FAULT, STATE, TRUTH
from protocol.mathutil import wrap_to_pi
from protocol.messages import Info, State
from protocol.periodic import run_periodic

log = logging.getLogger(__name__)

VERSION = "0.1.0"


class AgentRuntime(object):
    """Runs one robot: ``config`` (agent config), ``core`` (AgentCore), ``link`` (AgentLink).

    ``fault_layer`` (bool): on the first ``fault`` frame, wrap a ``link`` that has no
    fault layer of its own in a :class:`~protocol.faulty_link.FaultyAgentLink` (default
    True); with False, ``fault`` frames on such a link are rejected (``no_fault_layer``).
    """

    def __init__(self, config, core, link, fault_layer=True):
        self.config = config
        self.core = core
        self.link = link
        self._fault_layer = fault_layer
        self.robot_id = config.robot_id
        self.rejected = {}
        self._logged = set()
        self._state_seq = 0
        self._state_origin_s = None
        self._state_k = 0
        self._applied_faults = None
        self.commands_applied = 0
        self.fault_spec = {}
        self.link.set_info(self._info_frame(0.0))

    def _info_frame(self, now_s):
        cfg = self.config
        return codec.encode(Info(
            id=self.robot_id, seq=0, t=now_s, backend=self.core.hardware.name,
            version=VERSION, wheel_radius_m=cfg.wheel_radius_m,
            wheel_separation_m=cfg.wheel_separation_m,
            max_wheel_speed_radps=cfg.max_wheel_speed_radps, fault=dict(self.fault_spec)))

    def _reject(self, reason, detail, exc_info=False):
        """Count one rejected frame under ``reason``; log the first of each reason."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        if reason not in self._logged:
            self._logged.add(reason)
            log.warning("[%s] rejected frame (%s): %s; further ones are only counted",
                        self.robot_id, reason, detail, exc_info=exc_info)

    def _decode(self, payload, kind):
        """The decoded ``kind`` message of ``payload`` if it is for this robot, or None
        (counted: ``decode``, ``out_of_range`` or ``wrong_id``)."""
        try:
            msg = codec.decode(payload, expected_kind=kind)
        except codec.OutOfRangeError as exc:
            self._reject("out_of_range", "%s: %s" % (kind, exc))
            return None
        except DecodeError as exc:
            self._reject("decode", "%s: %s" % (kind, exc))
            return None
        if msg.id != self.robot_id:
            self._reject("wrong_id", "%s for %r" % (kind, msg.id))
            return None
        return msg

    def _ingest(self, now_s):
        for channel, payload in self.link.receive(now_s):
            try:
                self._take(channel, payload, now_s)
            except Exception as exc:  # one bad frame must never stop the loop
                self._reject("error", "%s frame: %s: %s" % (channel, type(exc).__name__, exc),
                             exc_info=True)

    def _take(self, channel, payload, now_s):
        """Handle one received frame (``channel``, ``payload`` bytes) at ``now_s``."""
        if channel == CMD:
            msg = self._decode(payload, "cmd")
            if msg is None:
                return
            if self.core.offer_command(msg.seq, msg.twist, msg.ttl_s, now_s):
                self.commands_applied += 1
            else:
                self._reject("stale_seq", "command seq %d after %d"
                             % (msg.seq, self.core.watchdog.last_seq))
        elif channel == FAULT:
            self._apply_fault(payload, now_s)
        else:
            self._reject("channel", "unexpected channel %r" % (channel,))

    def _apply_fault(self, payload, now_s):
        msg = self._decode(payload, "fault")
        if msg is None:
            return
        try:  # check the spec before anything changes (no fault layer for a bad frame)
            LinkFaults.from_dict(msg.spec)
        except ConfigError as exc:
            self._reject("bad_fault", str(exc))
            return
        apply = getattr(self.link, "apply_fault", None)
        if apply is None and self._fault_layer:
            self.link = FaultyAgentLink(self.link, now_s=now_s)
            log.info("[%s] link wrapped in a fault layer", self.robot_id)
            apply = self.link.apply_fault
        if apply is None:
            self._reject("no_fault_layer", "this link has no fault layer")
            return
        try:
            apply(msg.spec, now_s)
        except ConfigError as exc:
            self._reject("bad_fault", str(exc))
            return
        faults = getattr(self.link, "faults", None)
        # a spec that changes nothing (e.g. {} or {"delay_s": 0}) is reported as clear
        active = bool(msg.spec) if faults is None else not faults.is_clear()
        self.fault_spec = dict(msg.spec) if active else {}
        self._applied_faults = faults
        log.info("[%s] fault layer now %s", self.robot_id, self.fault_spec or "clear")
        self.link.set_info(self._info_frame(now_s))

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
        # states at start + k * period (no accumulated float drift); a half-tick of
        # tolerance so a state period equal to the tick period publishes every tick
        period = self.config.state_period_s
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

    def _publish(self, now_s):
        core = self.core
        self._state_seq += 1
        x_m, y_m, theta_rad = core.pose
        state = State(id=self.robot_id, seq=self._state_seq, t=now_s,
                      pose=[x_m, y_m, wrap_to_pi(theta_rad)], twist=list(core.twist),
                      wheel_speeds=list(core.wheel_speeds), cmd_seq=core.cmd_seq,
                      flags=list(core.flags))
        if self.fault_spec:
            state.flags.append(FLAG_FAULT)
        try:
            self.link.send(STATE, codec.encode(state), now_s)
            truth = core.hardware.truth_pose() if self.config.publish_truth else None
            if truth is not None:  # (a plant's heading is not wrapped)
                pose = [truth[0], truth[1], wrap_to_pi(truth[2])]
                self.link.send(TRUTH, codec.encode(state._replace(pose=pose)), now_s)
        except LinkError as exc:
            self._reject("send_failed", str(exc))
        except codec.EncodeError as exc:  # values beyond the codec's limits: skip this one
            self._reject("encode_failed", str(exc))

    def counters(self):
        """The rejection counters as a JSON-ready dict: ``rejected`` (reason -> count,
        this runtime), ``link_rejected`` (the UDP link's, ``{}`` for other links),
        ``inbox_overflowed`` (frames a zenoh link dropped because the loop lagged, 0 for
        other links), ``commands_applied``."""
        link = self.link
        inner = getattr(link, "inner", link)  # under a fault layer
        return {"robot": self.robot_id, "rejected": dict(self.rejected),
                "link_rejected": dict(getattr(inner, "rejected", None) or {}),
                "inbox_overflowed": int(getattr(inner, "inbox_overflowed", 0) or 0),
                "commands_applied": self.commands_applied}

    def stop(self):
        """Stop the motors (safe to call more than once)."""
        self.core.stop()


def run_realtime(runtime, period_s, should_stop, clock=time.monotonic, sleep=time.sleep):
    """Drive ``runtime.step`` every ``period_s`` (see :func:`protocol.periodic.run_periodic`).

    The motors are stopped on every exit path, including exceptions, which are
    re-raised after the stop; then the rejection counters (:meth:`AgentRuntime.counters`)
    are logged as one line ``[<id>] agent counters: <JSON>``.  Returns the overrun count.
    """
    try:
        return run_periodic(runtime.step, period_s, should_stop, clock, sleep)
    finally:
        runtime.stop()
        try:
            log.info("[%s] agent counters: %s", runtime.robot_id,
                     json.dumps(runtime.counters(), sort_keys=True))
        except Exception as exc:  # reporting must not hide the real exit reason
            log.warning("[%s] agent counters unavailable: %s", runtime.robot_id, exc)
