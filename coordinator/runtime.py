"""The coordinator's loop: states in -> cluster controller -> commands out.

:class:`CoordinatorRuntime.step` is one tick at local time ``now_s`` and never reads a
clock itself, so the same code runs under the real-time driver
(:func:`coordinator.realtime.run_realtime`) and under a virtual clock.  Per tick:

1. drain the link; decode every ``state``, ``truth`` (and ``info``) frame, reject
   (count in :attr:`CoordinatorRuntime.rejected` by reason, and per robot in its
   track's ``rejected``, the status's ``rejected``; log once per reason) frames that
   fail to decode (``decode``), hold a value outside the codec's limits
   (``out_of_range``: NaN/inf, ``|theta| > pi``, a speed beyond sense, ``seq`` >= 2**53,
   ``cmd_seq`` < -1, ...), name another robot than their key (``wrong_id``), are not in
   the cluster (``unknown_robot``), whose ``seq`` does not advance (``stale_seq``, for
   ``state`` and ``truth`` separately) or that come on another channel (``channel``);
   anything unexpected while handling one frame is counted as ``error`` (logged with
   its traceback) and the loop goes on.  Track per robot the state age, rate and
   loss (``seq`` gaps) and the command round trip (the ``cmd_seq`` a state echoes):
   :class:`coordinator.track.RobotTrack`;
2. discovery: a robot is *present* while its liveliness token is; when it appears
   (and every 2 s until it answers) its ``info`` is requested without blocking;
3. decide the mode (:func:`coordinator.modes.transition`, the modes
   :class:`coordinator.modes.Mode`): ``waiting`` until every configured robot is present and has
   reported a state, then ``running``; ``degraded`` while any robot is *not ok*
   (token gone, newest state older than ``state_timeout_s``, or -- while running --
   its state reports the command watchdog tripped), back to ``running``
   on its own when all are ok again.  While degraded the reference clock is paused
   and, by ``degraded_mode``: ``hold`` -- the controller keeps running for the ok
   robots, against the cluster pose measured when the robot went missing (its last
   reported pose included) with zero reference velocity, forward/backward only (no
   turning: near a standstill the unicycle controllers would spin a robot round to
   correct a millimetre): the others wait in shape, as in the thesis's BAFC experiment,
   and roll back to their place when pushed along their heading; the missing robot is
   commanded to stop; ``stop`` -- every robot is commanded to stop.  On resuming, the
   reference continues from where it paused;
4. in ``running`` (and ``hold``): ``r`` from the newest odometry poses -- with
   ``delay_compensation``, each pose predicted forward by its state age plus half the
   measured command round trip beyond one control period, with its measured twist
   (exact arc) --, controller
   step against the reference at the reference time, one ``cmd`` per robot;
5. publish ``status`` (cluster state, reference, errors, mode, per-robot summary:
   ``age_s``, ``rate_hz``, ``loss``, ``lost``, ``present``, ``ok``, ``rtt_s``,
   ``fault``, ``backend``, pose, flags), built by :mod:`coordinator.status`.

The formation (docs/formations.md): the reference tracked is a
:class:`coordinator.formation.FormationReference` -- the path plus the formation's shape and
its smooth transitions (``[[schedule]]`` changes given at start, live ones from
``cluster formation set``, served each tick from :meth:`CoordinatorLink.formation_requests
<protocol.link.CoordinatorLink.formation_requests>`).  With ``degraded_mode = reform`` the
formation's robots (:attr:`CoordinatorRuntime.members`, the cluster's order) change: a robot
not ok for ``reform_after_s`` is left out (:meth:`CoordinatorRuntime.reform`: the same kind
of formation re-spaced, slots assigned, the controller rebuilt; mode ``reformed``) and
stays an obstacle at its last pose; a robot that is ok again is taken back in; with
``robots = auto`` robots join as their liveliness tokens appear.  With ``time_scaling`` the
reference's clock runs at :attr:`CoordinatorRuntime.time_scale` (:mod:`coordinator.timescale`)
so that no robot's wheels are asked for more than they can give.

Outgoing frames never stop the loop either: a command the controller made non-finite
or beyond the codec's twist limits is replaced by a stop or clipped (counted as
``bad_command``), a status the codec refuses is counted as ``encode_failed``.
:func:`coordinator.realtime.run_realtime` logs the counters
(:meth:`CoordinatorRuntime.counters`) at exit as one JSON line,
``coordinator counters: {...}``.

Every command carries ``state_seq`` (optional field): the ``seq`` of the robot's newest
state at the tick (``-1`` if none), so the agent can time the loop.  A cluster of more
than ``STATUS_ROBOT_ENTRIES`` robots gets a status with that many per-robot entries (not
ok ones first) plus a summary entry (:meth:`CoordinatorRuntime.status_robots`), and one
of more than 256 cluster variables the first 256 with summary error figures.

Scheduling: :meth:`step` is pure (the lockstep simulator calls it on a virtual clock);
the real-time driver, :func:`coordinator.realtime.run_realtime`, decides when it runs.

A restarted coordinator picks running agents up as they are: it needs nothing from
its predecessor (its command ``seq`` starts above the old one, see
:class:`CoordinatorRuntime`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from coordinator.cluster import ClusterDefinition, SingularConfigurationError
from coordinator.controllers.base import Measurement
from coordinator.formation import (
    FormationError,
    FormationReference,
    ScheduledChange,
    body_points,
    check_change,
    plan_reform,
    resize_gains,
)
from coordinator.modes import Action, Mode, NotOk, tick_action, transition
from coordinator.safety import (
    SAFETY,
    RobotGeometry,
    SafetyFilter,
    SafetyInfo,
    separating_command,
)
from coordinator.status import (
    STATUS_ROBOT_ENTRIES,
    cluster_figures,
    status_message,
    status_robots,
)
from coordinator.timescale import TimeScaler, scaled_sample
from coordinator.track import RobotTrack
from coordinator.world import World
from protocol import codec
from protocol.errors import ConfigError, DecodeError, LinkError
from protocol.formation_wire import FormationView, read_request, reply_payload
from protocol.keys import is_valid_id
from protocol.link import INFO, STATE, TRUTH, CoordinatorLink
from protocol.messages import (
    FLAG_WATCHDOG,
    MAX_ROBOT_STR_LEN,
    MAX_SPEED_MPS,
    MAX_YAW_RATE_RADPS,
    SEQ_LIMIT,
    Cmd,
)
from protocol.rejects import RejectCounter

if TYPE_CHECKING:
    from coordinator.controllers import Controller
    from coordinator.reference import Reference

log = logging.getLogger(__name__)


#: a present robot that has not answered its info request is asked again after this, s
INFO_RETRY_S = 2.0
#: how fast each robot's look-ahead point moves while the cluster is steered out of a
#: singular configuration, m/s
SEPARATING_SPEED_MPS = 0.05
#: after a robot's token reappears, a state ``seq`` going back (or further ahead than the
#: agent can publish, :meth:`RobotTrack.implausible`) is a new incarnation for this long;
#: after this long without an accepted state, too (a forged frame cannot lock a robot's
#: states out for longer); otherwise it is refused (``stale_seq``, ``seq_jump``), s
REJOIN_WINDOW_S = 2.0
#: the status's mode text while the cluster configuration is singular (:attr:`status_mode`)
SINGULAR = "singular"
#: a live formation change that names no duration takes this long, s
DEFAULT_CHANGE_S = 3.0
#: ``robots = ["auto"]``: the robots join as their liveliness tokens appear
AUTO = "auto"
#: robots = auto with max_robots = 0: at most this many (the status's robot entries)
AUTO_MAX_ROBOTS = STATUS_ROBOT_ENTRIES


_NO_OK_FIGURES: tuple[float | None, dict[str, bool]] = (None, {})


class CoordinatorRuntime:
    """One cluster's coordinator.

    ``config`` is a coordinator config (:mod:`coordinator.config`), ``cluster`` a cluster
    definition, ``controller`` an object with ``initial_memory()`` and
    ``step(memory, r, reference_sample, dt_s)``, ``reference`` an object with
    ``evaluate(t_s)``, ``link`` a :class:`~protocol.link.CoordinatorLink`.

    ``torque_sink`` (``sink(command (n, 2) N m, now_s)``) receives the wheel torques of a
    controller whose ``output`` is ``"torque"`` instead of commands on the link; only the
    lockstep simulator has one (torque actuation, as the thesis's simulations).

    ``first_cmd_seq`` seeds the command sequence.  Agents drop commands whose ``seq``
    does not exceed the last one they applied, so a *restarted* coordinator must start
    above its predecessor: the real-time service passes the start-up wall-clock time in
    microseconds (monotonic across restarts while the host clock is sane).
    """

    def __init__(
        self,
        config: Any,
        cluster: ClusterDefinition,
        controller: Controller,
        reference: Reference,
        link: CoordinatorLink,
        first_cmd_seq: int = 0,
        torque_sink: Callable[[np.ndarray, float], None] | None = None,
        world: World | None = None,
        controller_spec: Mapping[str, Any] | None = None,
        schedule: Sequence[ScheduledChange] = (),
    ) -> None:
        self.torque_output = getattr(controller, "output", "twist") == "torque"
        if self.torque_output and torque_sink is None:
            raise ConfigError(
                "this controller outputs wheel torques: drive velocity agents "
                "through its integrator filter (actuation = velocity), or give "
                "a torque sink (the lockstep simulator's torque actuation)"
            )
        self.safety_settings = SAFETY.parse(config.safety, "safety")
        self.world = world if world is not None else World()
        self.safety: SafetyFilter | None = None
        if self.safety_settings.enabled:
            if self.torque_output:
                raise ConfigError(
                    "torque actuation cannot run with the safety filter on (it filters "
                    "velocity commands): set safety.enabled = false ([safety] enabled = "
                    "false in a scenario; docs/safety.md)"
                )
            self.safety = SafetyFilter(self.safety_settings, self.world, ())
        self.torque_sink = torque_sink
        self.config = config
        self.cluster = cluster
        self.controller = controller
        self.link = link
        #: robots = auto: robots join as their liveliness tokens appear, up to max_robots
        self.auto = tuple(config.robots) == (AUTO,)
        if self.auto and (config.kind != "n" or getattr(cluster, "n_robots", 0) < 2):
            raise ConfigError("robots = auto: robots join an n formation (kind = n) as they appear")
        #: the robots commanded (robots = auto: those that have reported, in that order)
        self.robot_ids: tuple[str, ...] = () if self.auto else tuple(config.robots)
        self.max_robots = int(config.max_robots) or AUTO_MAX_ROBOTS
        self.tracks = dict((rid, RobotTrack(rid)) for rid in self.robot_ids)
        #: robot id -> its row in :attr:`robot_ids` (every robot's commands)
        self._index = dict((rid, i) for i, rid in enumerate(self.robot_ids))
        if self.safety is not None:
            self.safety = SafetyFilter(self.safety_settings, self.world, self.robot_ids)
        # -- the formation (docs/formations.md) ------------------------------------------
        # the reference tracked: the path plus the formation's shape and its transitions
        formation = (
            reference
            if isinstance(reference, FormationReference)
            else FormationReference(reference, cluster)
        )
        #: what happened to the formation: one dict per change, loss or robot taken in
        self.formation_events: list[dict[str, Any]] = []
        for change in schedule:
            try:
                formation = formation.changed(change)
            except FormationError as exc:
                raise ConfigError("schedule at %g s: %s" % (change.at_s, exc)) from exc
            self.formation_events.append(
                {
                    "kind": "change",
                    "t_s": None,  # (scheduled: it starts at its reference time)
                    "reference_t_s": change.at_s,
                    "over_s": change.over_s,
                    "targets": dict(change.targets),
                }
            )
        self.reference: FormationReference = formation
        #: the robots of the formation, in the cluster's order (slot order)
        self.members: tuple[str, ...] = self.robot_ids
        self.base_cluster = cluster  # the configured formation's cluster and kind
        self.base_kind = str(config.kind)
        self.controller_spec = dict(controller_spec) if controller_spec is not None else None
        self.reform_enabled = config.degraded_mode == "reform"
        #: robots are taken into the formation as they come (back)
        self.take_in = self.reform_enabled or self.auto
        if self.take_in and self.controller_spec is None:
            raise ConfigError(
                "degraded_mode = reform rebuilds the controller for each new formation: "
                "give the runtime its controller spec"
            )
        if self.take_in:
            import scipy.optimize  # noqa: F401 - the assignment's, ~0.6 s: not in a tick

        # the configured formation's outline: (n, 2) body points (docs/formations.md)
        self._template = self._outline(cluster, formation)
        self._not_ok_since: dict[str, float] = {}  # robot -> first tick it was not ok
        self._reform_refused = ""  # why the last planned re-forming was not possible
        self.reforms = 0  # formations re-formed (a robot lost or taken in)
        #: how fast the reference's clock runs against ours (time scaling), (0, 1]
        self.time_scale = 1.0
        self.time_scaler = (
            TimeScaler(cluster) if config.time_scaling and not self.torque_output else None
        )
        self.time_scale_memory = (
            self.time_scaler.initial_memory() if self.time_scaler is not None else None
        )
        self._controller_geometry: tuple[RobotGeometry, ...] = ()
        # (robot_geometry()'s list, members) the controller was last fitted for
        self._controller_source: tuple[Any, ...] | None = None
        self.memory = controller.initial_memory()
        self.mode = Mode.WAITING
        self.reference_time_s = 0.0
        self.names = tuple(cluster.names[: cluster.n_pose])
        self._last_step_s: float | None = None
        self._cmd_seq = int(first_cmd_seq)
        self._first_cmd_seq = int(first_cmd_seq)
        self._status_seq = 0
        self.rejected = RejectCounter(log)  # reason -> count, the first of each logged
        self.last_info: dict[str, Any] | None = None  # the controller's newest info
        # (n_robots, 2) array of the newest commands sent, and of what the controller (or
        # the singular escape) asked for before the safety filter
        self.last_command: np.ndarray | None = None
        self.last_nominal_command: np.ndarray | None = None
        self.ticks = 0
        self._status_due_s: float | None = None
        self._hold_pose: np.ndarray | None = None  # cluster pose held while degraded (hold)
        self.degraded_reason = ""  # why the cluster is degraded ("" when it is not)
        # the round: robots whose newest state arrived since the last tick, and how many
        # robots were ok at the last tick (round_complete() for event-driven drivers)
        self._fresh: set[str] = set()
        self._round_ids: frozenset[str] = frozenset()
        self._ok_now: tuple[float | None, dict[str, bool]] = _NO_OK_FIGURES
        # the safety filter's memory and newest info; the robots' geometry (from their info)
        self.safety_memory = self.safety.initial_memory() if self.safety is not None else None
        self.last_safety: SafetyInfo | None = None
        self._geometry: list[RobotGeometry] = []
        self._geometry_of: tuple[Any, ...] = ()
        self._uninformed: frozenset[str] = frozenset()  # robots that sent no info yet
        self._safety_failure_logged = False
        # steering out of a singular configuration: whether we are, and how often we were
        self.singular = False
        self.singular_escapes = 0

    # -- input ------------------------------------------------------------------
    def _reject(
        self, reason: str, detail: str, track: RobotTrack | None = None, exc_info: bool = False
    ) -> None:
        """Count one rejected frame under ``reason`` (and in ``track.rejected``); log the
        first of each reason."""
        self.rejected.reject(reason, detail, exc_info=exc_info)
        if track is not None:
            track.rejected += 1

    def _decode(
        self,
        track: RobotTrack,
        payload: bytes,
        kind: str,
        what: str,
        extras: dict[str, Any] | None = None,
    ) -> Any:
        """The decoded ``kind`` message of ``payload`` (``what`` of ``track``'s robot:
        state, truth, info) if it names that robot, or None (counted: ``decode``,
        ``out_of_range`` or ``wrong_id``); ``extras`` receives its optional fields."""
        try:
            msg = codec.decode(payload, expected_kind=kind, extras=extras)
        except codec.OutOfRangeError as exc:
            self._reject("out_of_range", "%s of %s: %s" % (what, track.robot_id, exc), track)
            return None
        except DecodeError as exc:
            self._reject("decode", "%s of %s: %s" % (what, track.robot_id, exc), track)
            return None
        if msg.id != track.robot_id:
            self._reject(
                "wrong_id", "%s on the key of %s names %r" % (what, track.robot_id, msg.id), track
            )
            return None
        return msg

    def ingest(self, now_s: float) -> None:
        """Take the frames that have arrived by ``now_s`` without ticking (an
        event-driven driver calls this as frames arrive; :meth:`step` takes the rest)."""
        self._ingest(now_s)

    def round_complete(self) -> bool:
        """True once every robot that was ok at the last tick has sent a newer state
        (False before the first tick and while no robot is ok)."""
        return 0 < len(self._round_ids) <= len(self._fresh)

    def round_quiet(self, late_s: float) -> bool:
        """True while the round (not empty) had no newer state by local time ``late_s``:
        none yet, or only ones that arrived after it (a stall that delayed every state:
        they come in a bunch, and a real-time driver waits for the bunch)."""
        if not self._round_ids:
            return False
        tracks = self.tracks
        for rid in self._fresh:
            received_s = tracks[rid].received_s  # (a fresh robot has one)
            if received_s is not None and received_s <= late_s:
                return False
        return True

    def round_stale(self) -> dict[str, int] | None:
        """``{robot id: seq of its newest state}`` of the robots of the round that have
        not sent a newer state (a late tick is about to go without them); None if none."""
        stale = {}
        for rid in self._round_ids - self._fresh:
            state = self.tracks[rid].state
            stale[rid] = state.seq if state is not None else -1
        return stale or None

    def reported_since(self, stale: Mapping[str, int]) -> bool:
        """True once every robot of ``stale`` (:meth:`round_stale`) has a newer state."""
        tracks = self.tracks
        for rid, seq in stale.items():
            state = tracks[rid].state
            if state is None or state.seq <= seq:
                return False
        return True

    def _ingest(self, now_s: float) -> None:
        for robot_id, channel, payload in self.link.receive(now_s):
            try:
                self._take(robot_id, channel, payload, now_s)
            except Exception as exc:  # one bad frame must never stop the loop
                self._reject(
                    "error",
                    "%s frame of %r: %s: %s" % (channel, robot_id, type(exc).__name__, exc),
                    exc_info=True,
                )

    def _take(self, robot_id: object, channel: str, payload: bytes, now_s: float) -> None:
        """Handle one received frame: ``payload`` (bytes) on ``robot_id``'s ``channel``."""
        track = self.tracks.get(robot_id) if type(robot_id) is str else None
        if track is None and self.auto:
            track = self._admit(robot_id)
        if track is None:
            self._reject("unknown_robot", "robot %r is not in this cluster" % (robot_id,))
            return
        if channel == INFO:
            self._take_info(track, payload)
        elif channel == TRUTH:
            self._take_truth(track, payload, now_s)
        elif channel == STATE:
            self._take_state(track, payload, now_s)
        else:
            self._reject("channel", "%r frame of %s" % (channel, robot_id), track)

    def _take_state(self, track: RobotTrack, payload: bytes, now_s: float) -> None:
        robot_id = track.robot_id
        msg = self._decode(track, payload, "state", "state")
        if msg is None:
            return
        previous = track.state
        if previous is not None:
            behind = msg.seq <= previous.seq
            jumped = not behind and track.implausible(msg.seq, now_s)
            # the token came back a moment ago, or is gone (a new one not yet seen)
            rejoined = now_s <= track.rejoined_until_s or not track.present
            silent = track.age_s(now_s) >= REJOIN_WINDOW_S
            duplicate = msg.seq == previous.seq  # (never a new incarnation)
            if (behind or jumped) and (rejoined or silent) and not duplicate:
                # a new incarnation (a restarted agent numbers again, from 0 or from its
                # start time), or the real agent after a forged frame went unanswered
                log.info(
                    "robot %s: a new incarnation, its states go on at seq %d (was %d)",
                    robot_id,
                    msg.seq,
                    previous.seq,
                )
                track.restart()
            elif behind or jumped:
                reason = "stale_seq" if behind else "seq_jump"
                self._reject(
                    reason,
                    "state of %s seq %d after %d" % (robot_id, msg.seq, previous.seq),
                    track,
                )
                return
        if track.state is not None and ("fault" in msg.flags) != ("fault" in track.state.flags):
            self._request_info(track, now_s)  # its fault changed: ask what it is now
        track.accept(msg, now_s)
        if self.auto and robot_id not in self._index:
            self._commanded(robot_id)
        if robot_id in self._round_ids:
            self._fresh.add(robot_id)
        self._ok_now = _NO_OK_FIGURES

    def _take_truth(self, track: RobotTrack, payload: bytes, now_s: float) -> None:
        """A ground-truth frame (a state whose pose is the truth): same checks as a
        state, its ``seq`` counted apart (the agent sends it with its state's ``seq``)."""
        msg = self._decode(track, payload, "state", "truth")
        if msg is None:
            return
        if track.truth_seq is not None and msg.seq <= track.truth_seq:
            if now_s <= track.rejoined_until_s:  # a restarted agent, as for states
                track.truth_seq = None
            else:
                self._reject(
                    "stale_seq",
                    "truth of %s seq %d after %d" % (track.robot_id, msg.seq, track.truth_seq),
                    track,
                )
                return
        track.truth_seq = msg.seq
        track.truth = tuple(msg.pose)

    def _take_info(self, track: RobotTrack, payload: bytes) -> None:
        extras: dict[str, Any] = {}
        msg = self._decode(track, payload, "info", "info", extras)
        if msg is None:
            return
        track.body_radius_m = extras.get("body_radius_m")
        fault_text = " ".join("%s=%s" % (k, msg.fault[k]) for k in sorted(msg.fault))
        if len(fault_text) > MAX_ROBOT_STR_LEN:  # the status carries at most this much
            fault_text = fault_text[: MAX_ROBOT_STR_LEN - 3] + "..."
        if track.info is None:
            log.info(
                "robot %s: %s backend, agent %s, wheel radius %.4f m, separation "
                "%.4f m, max wheel speed %.2f rad/s%s",
                track.robot_id,
                msg.backend,
                msg.version,
                msg.wheel_radius_m,
                msg.wheel_separation_m,
                msg.max_wheel_speed_radps,
                ", fault " + fault_text if fault_text else "",
            )
        elif fault_text != track.fault_text:
            log.info("robot %s: fault now %s", track.robot_id, fault_text or "clear")
        track.info = msg
        track.fault_text = fault_text

    def _request_info(self, track: RobotTrack, now_s: float) -> None:
        track.info_requested_s = now_s
        try:
            self.link.request_info(track.robot_id)
        except LinkError as exc:
            self._reject("send_failed", "info request to %s: %s" % (track.robot_id, exc))

    def _discover(self, now_s: float) -> None:
        """Follow the liveliness tokens; ask new robots (and silent ones) for their info."""
        present = self.link.present_robots()
        if self.auto:
            for rid in sorted(present):
                if rid not in self.tracks:
                    self._admit(rid)
        for rid, track in self.tracks.items():
            was = track.present
            track.present = rid in present
            if track.present and not was:
                log.info("robot %s is present", rid)
                if track.state is not None:
                    track.rejoined_until_s = now_s + REJOIN_WINDOW_S
                track.info = None  # a new incarnation may be a different build or robot
                self._request_info(track, now_s)
            elif was and not track.present:
                log.warning("robot %s: its liveliness token is gone", rid)
            elif (
                track.present
                and track.info is None
                and now_s - track.info_requested_s >= INFO_RETRY_S
            ):
                self._request_info(track, now_s)

    def _admit(self, robot_id: object) -> RobotTrack | None:
        """robots = auto: a track for a robot seen for the first time (a valid id, fewer
        than ``max_robots`` robots known), or None (counted as ``unknown_robot``)."""
        if not is_valid_id(robot_id) or len(self.tracks) >= self.max_robots:
            return None
        assert isinstance(robot_id, str)
        track = RobotTrack(robot_id)
        track.member = False
        self.tracks[robot_id] = track
        log.info("robot %s found (robots = auto): it joins once it reports", robot_id)
        return track

    def _commanded(self, robot_id: str) -> None:
        """robots = auto: ``robot_id`` has reported its first state: it is commanded (a stop
        until the formation takes it in) and the safety filter keeps the others clear."""
        self._index[robot_id] = len(self.robot_ids)
        self.robot_ids = self.robot_ids + (robot_id,)
        if self.safety is not None:
            self.safety = SafetyFilter(self.safety_settings, self.world, self.robot_ids)
            self.safety_memory = self.safety.initial_memory()

    def robot_ok(self, track: RobotTrack, now_s: float) -> bool:
        """A robot is ok while its token is alive, its newest state is fresh and it does not
        report its command watchdog tripped after applying our commands (they no longer
        reach it: a one-way partition)."""
        if not (track.present and track.age_s(now_s) <= self.config.state_timeout_s):
            return False
        return not self._watchdog_counts(track)

    def _ok(self, track: RobotTrack, now_s: float) -> bool:
        """:meth:`robot_ok`, from this tick's figures when ``now_s`` is the tick's."""
        at_s, ok = self._ok_now
        if at_s == now_s:
            value = ok.get(track.robot_id)
            if value is not None:
                return value
        return self.robot_ok(track, now_s)

    def _watchdog_counts(self, track: RobotTrack) -> bool:
        """The robot's watchdog flag says *our* commands stopped reaching it: it has applied
        one of this coordinator's commands before (so not at start-up, while the first
        command is on its way, and never under torque actuation, which sends none)."""
        state = track.state
        return (
            state is not None
            and FLAG_WATCHDOG in state.flags
            and state.cmd_seq > self._first_cmd_seq
        )

    def _not_ok(self, now_s: float, ids: Sequence[str], ok: Sequence[bool]) -> list[NotOk]:
        """The facts about every robot of ``ids`` that is not ok (``ok``: :meth:`robot_ok`
        of each at ``now_s``), for :func:`coordinator.modes.transition`."""
        timeout_s = self.config.state_timeout_s
        facts = []
        for rid, robot_ok in zip(ids, ok):
            if robot_ok:
                continue
            track = self.tracks[rid]
            age_s = track.age_s(now_s)
            reported = track.state is not None
            facts.append(
                NotOk(
                    robot_id=rid,
                    present=track.present,
                    reported=reported,
                    stale=age_s > timeout_s,
                    age_s=age_s,
                    watchdog=reported and self._watchdog_counts(track),
                )
            )
        return facts

    # -- the tick ---------------------------------------------------------------
    def step(self, now_s: float) -> Mode:
        """Run one coordinator tick at local time ``now_s`` (s).  Returns the mode."""
        dt = (
            self.config.control_period_s
            if self._last_step_s is None
            else max(1e-6, now_s - self._last_step_s)
        )
        self._last_step_s = now_s
        self._ingest(now_s)
        self._discover(now_s)
        tracks = self.tracks
        ok = [self.robot_ok(tracks[rid], now_s) for rid in self.robot_ids]
        ok_of = dict(zip(self.robot_ids, ok))
        self._fresh = set()
        self._round_ids = frozenset(rid for rid, k in zip(self.robot_ids, ok) if k)
        self._ok_now = (now_s, ok_of)  # (nothing changes them until the next ingest:
        # measurement() and the status reuse them)

        previous = self.mode
        if self.take_in:
            self._reform_if_due(now_s, ok_of, previous)
        members = self.members
        member_ok = [ok_of[rid] for rid in members]
        not_ok = [] if all(member_ok) else self._not_ok(now_s, members, member_ok)
        mode, reason = transition(Mode.RUNNING if previous is Mode.REFORMED else previous, not_ok)
        if not members:  # robots = auto before the first two robots
            mode, reason = previous, ""
        if mode is Mode.RUNNING and len(members) < len(self.robot_ids):
            mode = Mode.REFORMED  # every robot of the formation ok, but not all of ours
        self.mode = mode
        if self.mode is not previous:
            if self.mode is Mode.DEGRADED:
                self.degraded_reason = reason
                log.warning(
                    "cluster %s: %s -> degraded (%s): %s",
                    self.config.cluster,
                    previous,
                    self.config.degraded_mode,
                    self.degraded_reason,
                )
                if self.config.degraded_mode != "stop":
                    try:
                        self._hold_pose = self.hold_pose()
                    except SingularConfigurationError as exc:
                        # no cluster pose to hold: the robots are stopped instead
                        self._hold_pose = None
                        log.warning(
                            "cluster %s: nothing to hold, the configuration is singular "
                            "(%s): the robots are stopped while degraded",
                            self.config.cluster,
                            exc,
                        )
            else:
                log.info("cluster %s: %s -> %s", self.config.cluster, previous, self.mode)
                self.degraded_reason = ""
            if {previous, self.mode} != {Mode.RUNNING, Mode.REFORMED}:
                # restart the derivative history: the error jumped while we were away (a
                # re-forming restarted it already)
                self.memory = self.controller.initial_memory()

        error = reference_values = values = None
        action = tick_action(self.mode, self.config.degraded_mode)
        if action is Action.HOLD and self._hold_pose is None:
            action = Action.STOP  # (a singular configuration when the robot went missing)
        if action is Action.CONTROL or action is Action.HOLD:
            hold = action is Action.HOLD
            measurement = self.measurement(now_s)
            sample = self.reference.evaluate(self.reference_time_s)
            geometry = self._fit_controller()
            if self.time_scaler is not None and not hold and self._informed():
                assert self.time_scale_memory is not None  # (made with the scaler)
                scale, rate, self.time_scale_memory = self.time_scaler.step(
                    self.time_scale_memory, self.reference, self.reference_time_s, geometry, dt
                )
                self.time_scale = scale
                sample = scaled_sample(sample, scale, rate)
            if hold:  # hold the shape the cluster had when the robot went missing
                assert self._hold_pose is not None  # (taken on entering degraded)
                sample = (self._hold_pose, np.zeros_like(sample[1]), np.zeros_like(sample[2]))
            try:
                command, self.memory, info = self.controller.step(
                    self.memory, measurement, sample, dt
                )
            except SingularConfigurationError as exc:
                # a freeze would keep it singular for ever: spread the robots apart (under
                # the safety filter) until the cluster map is regular again
                if not self.singular:
                    self.singular = True
                    self.singular_escapes += 1
                    log.warning(
                        "cluster %s: singular configuration (%s): moving the robots apart",
                        self.config.cluster,
                        exc,
                    )
                lookahead_m = float(self.safety_settings.lookahead_m)
                command = separating_command(measurement.r, SEPARATING_SPEED_MPS, lookahead_m)
                info = None
            else:
                if self.singular:
                    self.singular = False
                    log.info(
                        "cluster %s: out of the singular configuration: control resumes",
                        self.config.cluster,
                    )
            self.last_info = info
            if info is not None:
                values = [float(v) for v in info["cluster"][: len(self.names)]]
                error = [float(v) for v in info["error"]]
            reference_values = [float(v) for v in sample[0]]
            command = np.array(command, dtype=float)
            if hold and not self.torque_output:
                # hold a place, do not steer to it: near a standstill the unicycle
                # controllers' desired heading is the direction of a tiny velocity, and a
                # robot told to correct 1 mm sideways would turn round on the spot
                command[:, 1] = 0.0
            if members != self.robot_ids:  # the formation's rows into every robot's
                full = np.zeros((len(self.robot_ids), command.shape[1]))
                index = self._index
                for row, rid in zip(command, members):
                    full[index[rid]] = row
                command = full
            command[[not k for k in ok]] = 0.0  # a missing robot is told to stop
            self.last_nominal_command = command
            if self.safety is not None:
                command = self._filter(measurement, command, ok)
            self._send_commands(command, now_s)
            if not hold:
                self.reference_time_s += dt * self.time_scale
        elif action is Action.STOP:
            self._send_commands(np.zeros((len(self.robot_ids), 2)), now_s)
        self._serve_formation_requests(now_s)
        period = self.config.status_period_s
        if (
            period <= 0.0
            or self.mode != previous
            or self._status_due_s is None
            or now_s >= self._status_due_s - 1e-9
        ):
            self._publish_status(now_s, values, reference_values, error)
            self._status_due_s = now_s + period
        self.ticks += 1
        return self.mode

    # -- the formation ----------------------------------------------------------
    def _reform_if_due(self, now_s: float, ok_of: Mapping[str, bool], previous: Mode) -> None:
        """``degraded_mode = reform``: re-form without the robots of the formation that have
        been not ok for ``reform_after_s`` (all of those that are not ok), or take in the
        robots that are ok but not in the formation while it runs."""
        since = self._not_ok_since
        for rid, robot_ok in ok_of.items():
            if robot_ok:
                since.pop(rid, None)
            else:
                since.setdefault(rid, now_s)
        if previous is Mode.STOPPED:
            return
        if previous is Mode.WAITING:
            if self.auto and not self.members:  # the first formation: two robots or more
                ready = [rid for rid in self.robot_ids if ok_of[rid]]
                if len(ready) >= 2:
                    self.reform(ready, now_s, "formed of " + ",".join(ready))
            return
        lost = [rid for rid in self.members if not ok_of[rid]]
        if lost:
            if (
                self.reform_enabled
                and previous is Mode.DEGRADED
                and all(now_s - since[rid] >= self.config.reform_after_s - 1e-9 for rid in lost)
            ):
                keep = [rid for rid in self.members if ok_of[rid]]
                self.reform(keep, now_s, "lost " + ",".join(lost))
            return
        joining = [rid for rid in self.robot_ids if ok_of[rid] and rid not in self.members]
        if joining:
            self.reform(list(self.members) + joining, now_s, "took in " + ",".join(joining))

    def reform(self, robot_ids: Sequence[str], now_s: float, why: str = "") -> bool:
        """Form the configured kind of formation with the robots ``robot_ids`` (each has
        reported a pose) from their poses now: slots, assignment and the smooth transition
        of :func:`coordinator.formation.plan_reform`; the controller is rebuilt for the new
        cluster.  Returns False (nothing changes; logged once per reason) when no formation
        exists for them (fewer than two robots; the cluster holds)."""
        tracks = self.tracks
        ids = list(robot_ids)
        if self.cluster.n_robots == self.base_cluster.n_robots and type(self.cluster) is type(
            self.base_cluster
        ):  # the configured formation, maybe with changed shape: its outline now
            self._template = self._outline(self.cluster, self.reference)
        poses = np.array(
            [tracks[rid].state.pose for rid in ids],  # type: ignore[union-attr]
            dtype=np.float64,
        )
        if self._template is None:
            reason = "the configured formation is singular: it has no outline to re-space"
            if reason != self._reform_refused:
                self._reform_refused = reason
                log.warning("cluster %s: cannot re-form (%s): %s", self.config.cluster, why, reason)
            return False
        geometry = self._geometry_for(ids)
        top_speed = [g.wheel_radius_m * g.max_wheel_speed_radps for g in geometry]
        # the robots left out stay where they are: keep the new slots clear of them by
        # what the safety filter keeps between two robots' look-ahead points
        staying = set(ids)
        left = [rid for rid in self.robot_ids if rid not in staying]
        avoid = [tracks[rid].state.pose[:2] for rid in left]  # type: ignore[union-attr]
        radius_m = max(g.body_radius_m for g in self.robot_geometry())
        settings = self.safety_settings
        clearance_m = 2.0 * (radius_m + float(settings.lookahead_m)) + float(settings.margin_m)
        try:
            plan = plan_reform(
                self.reference,
                self.reference_time_s,
                self.base_kind,
                self._template,
                ids,
                poses,
                top_speed,
                over_s=float(self.config.reform_over_s),
                avoid_xy=avoid,
                clearance_m=clearance_m,
            )
            reason = "" if plan is not None else "no formation of %d robots" % len(ids)
        except (FormationError, SingularConfigurationError) as exc:
            plan, reason = None, str(exc)
        if plan is None:
            if reason != self._reform_refused:
                self._reform_refused = reason
                log.warning("cluster %s: cannot re-form (%s): %s", self.config.cluster, why, reason)
            return False
        self._reform_refused = ""
        lost = [rid for rid in self.members if rid not in ids]
        since = [self._not_ok_since[rid] for rid in lost if rid in self._not_ok_since]
        cluster = plan.slots.cluster
        controller = self._build_controller(cluster)
        self.cluster, self.controller = cluster, controller
        self.memory = controller.initial_memory()
        self._controller_geometry = ()  # (refitted to its robots at the next tick)
        self._controller_source = None
        if self.time_scaler is not None:  # (its memory carries the scale over)
            self.time_scaler = TimeScaler(cluster, self.time_scaler.settings)
        self.members = tuple(plan.members)
        self.reference = plan.reference
        self.names = tuple(cluster.names[: cluster.n_pose])
        in_formation = set(self.members)
        for rid, track in tracks.items():
            track.member = rid in in_formation
        self.reforms += 1
        self.formation_events.append(
            {
                "kind": "reform",
                "why": why,
                "t_s": now_s,
                # when the coordinator first saw a robot it re-formed without not ok
                "lost_at_s": min(since) if since else None,
                "reference_t_s": self.reference_time_s,
                "members": list(self.members),
                "duration_s": plan.duration_s,
                "straight_time_s": plan.straight_time_s,
            }
        )
        log.warning(
            "cluster %s: re-formed (%s): %d robots %s, %s cluster, over %.2f s",
            self.config.cluster,
            why,
            len(self.members),
            ",".join(self.members),
            plan.slots.kind,
            plan.duration_s,
        )
        return True

    def _informed(self) -> bool:
        """Every robot of the formation has answered its info request (its limits are
        known: until then the time scaler would plan with the EV3's defaults)."""
        self.robot_geometry()  # (brings the set of robots without an info up to date)
        return self._uninformed.isdisjoint(self.members)

    def _fit_controller(self) -> Sequence[RobotGeometry]:
        """The geometry of the formation's robots (their infos); a controller with a robot
        model (``with_robots``: MPC, the torque controllers' integrator) is refitted to
        each robot's own limits whenever they change (a new info, a new formation)."""
        every = self.robot_geometry()  # (the same list until an info changes)
        source = self._controller_source
        if source is not None and source[0] is every and source[1] is self.members:
            return self._controller_geometry
        geometry = every if self.members == self.robot_ids else self._geometry_for(self.members)
        self._controller_source = (every, self.members)
        key = tuple(geometry)
        if key != self._controller_geometry:
            self._controller_geometry = key
            fit = getattr(self.controller, "with_robots", None)
            if fit is not None:
                self.controller = fit(list(key))
        return self._controller_geometry

    @staticmethod
    def _outline(cluster: ClusterDefinition, reference: FormationReference) -> np.ndarray | None:
        """The formation's outline: ``(n, 2)`` body points of ``reference``'s final shape in
        ``cluster`` (docs/formations.md); None for a singular one (no re-forming then)."""
        try:
            return body_points(cluster, reference.final()[3 : cluster.n_pose])
        except SingularConfigurationError:
            return None

    def _build_controller(self, cluster: ClusterDefinition) -> Controller:
        """The configured controller (:attr:`controller_spec`) for ``cluster``, its gains
        resized (:func:`coordinator.formation.resize_gains`)."""
        from coordinator.controllers import make_controller

        assert self.controller_spec is not None  # (checked in __init__)
        spec = resize_gains(self.controller_spec, self.base_cluster, cluster)
        return make_controller(spec, cluster)

    def change_formation(self, targets: Mapping[str, float], over_s: float) -> ScheduledChange:
        """Move formation variables (shape names, ``Q_c``) to ``targets`` over ``over_s`` s
        of reference time from now, after :func:`coordinator.formation.check_change`
        (FormationError with the reason; nothing changes then).  Returns the change."""
        change = ScheduledChange(
            at_s=self.reference_time_s, over_s=float(over_s), targets=dict(targets)
        )
        radii = [g.body_radius_m for g in self._geometry_for(self.members)]
        check_change(
            self.reference,
            change,
            self.reference_time_s,
            radii,
            float(self.safety_settings.margin_m),
        )
        self.reference = self.reference.folded(self.reference_time_s).changed(change)
        self.formation_events.append(
            {
                "kind": "change",
                "t_s": self._last_step_s,
                "reference_t_s": change.at_s,
                "over_s": change.over_s,
                "targets": dict(change.targets),
            }
        )
        log.info(
            "cluster %s: formation change over %.2f s: %s",
            self.config.cluster,
            change.over_s,
            " ".join("%s=%g" % kv for kv in sorted(change.targets.items())),
        )
        return change

    def _serve_formation_requests(self, now_s: float) -> None:
        """Answer the formation requests that arrived (``cluster formation``)."""
        for payload, reply in self.link.formation_requests():
            self._serve_formation_request(payload, reply, now_s)

    def _serve_formation_request(
        self, payload: bytes, reply: Callable[[bytes], None], now_s: float
    ) -> None:
        """Decode, check and apply one request (:mod:`protocol.formation_wire`); reply with
        the outcome and the formation after it.  Never raises (a bad request is refused
        with its reason, counted as ``formation_refused``)."""
        request, reason = read_request(payload)
        ok = request is not None
        if request is not None and request.set:
            if self.mode not in (Mode.RUNNING, Mode.REFORMED, Mode.DEGRADED):
                ok, reason = False, "the cluster is %s: nothing to change yet" % self.mode
            else:
                over_s = float(request.over_s) or DEFAULT_CHANGE_S
                try:
                    self.change_formation(request.set, over_s)
                except (FormationError, ConfigError) as exc:
                    ok, reason = False, str(exc)
                except Exception as exc:  # never out of the tick
                    ok, reason = False, "%s: %s" % (type(exc).__name__, exc)
                    log.exception("formation request")
        if not ok:
            self._reject("formation_refused", "formation request: %s" % reason)
        try:
            answer = reply_payload(
                self.config.coordinator_id, now_s, request, ok, reason, self.formation_view()
            )
        except codec.EncodeError as exc:
            self._reject("encode_failed", "formation reply: %s" % exc)
            return
        reply(answer)

    def formation_view(self) -> FormationView:
        """The formation now, as a formation reply reports it: mode, the cluster's
        variable names, the reference now and its targets, the members, the time scale."""
        t_s = self.reference_time_s
        return FormationView(
            mode=self.status_mode,
            names=self.names,
            reference=self.reference.evaluate(t_s)[0].tolist(),
            targets=self.reference.final(t_s).tolist(),
            members=self.members,
            time_scale=self.time_scale,
        )

    def robot_geometry(self) -> list[RobotGeometry]:
        """Each robot's :class:`~coordinator.safety.RobotGeometry` from its newest info
        (the EV3's for a robot that has not answered, or did not report its body)."""
        infos = tuple(self.tracks[rid].info for rid in self.robot_ids)
        if infos != self._geometry_of or not self._geometry:
            geometry = []
            for track in (self.tracks[rid] for rid in self.robot_ids):
                msg = track.info
                if msg is None:
                    geometry.append(RobotGeometry())
                    continue
                geometry.append(
                    RobotGeometry(
                        body_radius_m=track.body_radius_m or RobotGeometry().body_radius_m,
                        wheel_radius_m=msg.wheel_radius_m,
                        wheel_separation_m=msg.wheel_separation_m,
                        max_wheel_speed_radps=msg.max_wheel_speed_radps,
                    )
                )
            self._geometry, self._geometry_of = geometry, infos
            self._uninformed = frozenset(
                rid for rid, info in zip(self.robot_ids, infos) if info is None
            )
        return self._geometry

    def _geometry_for(self, ids: Sequence[str]) -> list[RobotGeometry]:
        """:meth:`robot_geometry` of the robots ``ids``."""
        geometry, index = self.robot_geometry(), self._index
        return [geometry[index[rid]] for rid in ids]

    def _filter(
        self, measurement: Measurement, command: np.ndarray, ok: Sequence[bool]
    ) -> np.ndarray:
        """``command`` (every robot's, :attr:`robot_ids` order) through the safety filter:
        the formation's robots at their poses of ``measurement``, every other robot at its
        newest reported pose; a robot that is not ok, or not in the formation, is an
        obstacle at rest.  Sets each track's ``safety_active``; logs the first failure."""
        assert self.safety is not None and self.safety_memory is not None
        poses = np.asarray(measurement.r, dtype=float).reshape(-1, 3)
        members = self.members
        if members != self.robot_ids:
            tracks, index = self.tracks, self._index
            every = np.array(
                [tracks[rid].state.pose for rid in self.robot_ids],  # type: ignore[union-attr]
                dtype=np.float64,
            )
            for row, rid in zip(poses, members):
                every[index[rid]] = row
            poses = every
            in_formation = set(members)
            ok = [k and rid in in_formation for k, rid in zip(ok, self.robot_ids)]
        try:
            out, self.safety_memory, info = self.safety.step(
                self.safety_memory,
                poses,
                command,
                self.robot_geometry(),
                fixed=[not k for k in ok],
            )
        except Exception as exc:  # never out of the tick: brake everyone, count it
            self._reject("safety_error", "safety filter: %s: %s" % (type(exc).__name__, exc))
            for rid in self.robot_ids:
                self.tracks[rid].safety_active = True
            return np.zeros_like(command)
        self.last_safety = info
        for rid, active in zip(self.robot_ids, info.active.tolist()):
            self.tracks[rid].safety_active = active
        if info.failure and not self._safety_failure_logged:
            self._safety_failure_logged = True
            log.warning("cluster %s: safety filter: %s", self.config.cluster, info.failure)
        return out

    @property
    def status_mode(self) -> str:
        """The mode as the status (and a formation reply) reports it: the mode machine's
        text, except ``"singular"`` while the controller cannot compute the cluster pose
        (two robots at one place, three in a line: the robots are being moved apart) in
        a mode that would control the formation, ``running`` or ``reformed``.  Nobody is
        told the cluster runs while no cluster error was computed."""
        if self.singular and self.mode in (Mode.RUNNING, Mode.REFORMED):
            return SINGULAR
        return self.mode.value

    def hold_pose(self) -> np.ndarray:
        """The cluster pose (``n_pose`` values) of the newest reported poses of the
        formation's robots: what ``hold`` keeps while a robot is missing (its last reported
        pose included)."""
        return np.asarray(self.cluster.forward(self.robot_vector()), dtype=float)[
            : len(self.names)
        ].copy()

    def robot_vector(self) -> np.ndarray:
        """``r = [x1, y1, q1, x2, ...]`` of the formation's robots (:attr:`members`, the
        cluster's order) from their newest odometry poses."""
        tracks = self.tracks
        # (only called once every robot has reported: running, or holding in degraded)
        poses = [tracks[rid].state.pose for rid in self.members]  # type: ignore[union-attr]
        return np.array(poses, dtype=float).reshape(-1)

    def measurement(self, now_s: float | None = None) -> Measurement:
        """The :class:`Measurement` the controller sees at ``now_s``: the newest odometry
        poses -- predicted forward (:meth:`RobotTrack.predicted_pose`) when
        ``delay_compensation`` is on, ``now_s`` is given and the robot is ok -- and the
        measured twists (zero for a robot that is not ok: it has been told to stop)."""
        r = self.robot_vector()
        twists = []
        stopped = [0.0, 0.0]
        compensate = now_s is not None and self.config.delay_compensation
        for i, rid in enumerate(self.members):
            track = self.tracks[rid]
            if now_s is not None and not self._ok(track, now_s):
                twists.append(stopped)
                continue
            twists.append(track.state.twist)  # type: ignore[union-attr]
            if compensate and now_s is not None:
                r[3 * i : 3 * i + 3] = track.predicted_pose(now_s, self.config.control_period_s)
        return Measurement(r, np.array(twists, dtype=float).reshape(-1))

    def _safe_twist(self, rid: str, v_mps: float, w_radps: float) -> list[float]:
        """``[v, w]`` the codec accepts: a non-finite command becomes a stop, one beyond
        the twist limits is clipped to them (both counted as ``bad_command``)."""
        v_mps, w_radps = float(v_mps), float(w_radps)
        if not (math.isfinite(v_mps) and math.isfinite(w_radps)):
            self._reject(
                "bad_command",
                "controller gave %s a non-finite command (%r, %r): "
                "stop sent instead" % (rid, v_mps, w_radps),
            )
            return [0.0, 0.0]
        if abs(v_mps) > MAX_SPEED_MPS or abs(w_radps) > MAX_YAW_RATE_RADPS:
            self._reject(
                "bad_command",
                "controller gave %s (%r, %r), beyond the codec's "
                "limits: clipped" % (rid, v_mps, w_radps),
            )
            v_mps = max(-MAX_SPEED_MPS, min(MAX_SPEED_MPS, v_mps))
            w_radps = max(-MAX_YAW_RATE_RADPS, min(MAX_YAW_RATE_RADPS, w_radps))
        return [v_mps, w_radps]

    def _send_commands(self, command: np.ndarray, now_s: float) -> None:
        self.last_command = command
        sink = self.torque_sink  # (never None with torque output: see __init__)
        if self.torque_output and sink is not None:
            # wheel torques go straight to the plants (lockstep only)
            sink(command, now_s)
            return
        ttl_s = float(self.config.cmd_ttl_s)
        tracks = self.tracks
        extras = {"state_seq": -1, "epoch": self._first_cmd_seq % SEQ_LIMIT}
        rows = command.tolist() if hasattr(command, "tolist") else command
        for rid, (v_mps, w_radps) in zip(self.robot_ids, rows):
            self._cmd_seq += 1
            track = tracks[rid]
            if not (
                -MAX_SPEED_MPS <= v_mps <= MAX_SPEED_MPS
                and -MAX_YAW_RATE_RADPS <= w_radps <= MAX_YAW_RATE_RADPS
            ):
                twist = self._safe_twist(rid, v_mps, w_radps)  # (False for NaN too)
            else:
                twist = [float(v_mps), float(w_radps)]
            msg = Cmd(id=rid, seq=self._cmd_seq, t=now_s, twist=twist, ttl_s=ttl_s)
            # the newest state this command was computed from (the agent times the loop),
            # and this coordinator's epoch (its first seq: it orders incarnations)
            extras["state_seq"] = track.state.seq if track.state is not None else -1
            try:
                self.link.send(rid, "cmd", codec.encode(msg, extras), now_s)
                track.cmd_seq_sent = self._cmd_seq
                track.sent(self._cmd_seq, now_s)
            except LinkError as exc:
                self._reject("send_failed", "cmd to %s: %s" % (rid, exc))
            except codec.EncodeError as exc:  # (cannot happen after _safe_twist)
                self._reject("encode_failed", "cmd to %s: %s" % (rid, exc))

    def status_robots(
        self, now_s: float, limit: int = STATUS_ROBOT_ENTRIES
    ) -> dict[str, dict[str, Any]]:
        """The ``Status.robots`` map at ``now_s`` (s): :func:`coordinator.status.status_robots`
        of this cluster's tracks, each robot ok by :meth:`robot_ok` (this tick's figures)."""
        return status_robots(
            self.tracks, self.robot_ids, lambda track: self._ok(track, now_s), now_s, limit
        )

    def _publish_status(
        self,
        now_s: float,
        values: list[float] | None,
        reference_values: list[float] | None,
        error: list[float] | None,
    ) -> None:
        self._status_seq += 1
        figures = cluster_figures(self.names, values, reference_values, error)
        limit = STATUS_ROBOT_ENTRIES
        while True:
            msg = status_message(
                self.config.coordinator_id,
                self._status_seq,
                now_s,
                self.status_mode,
                figures,
                self.status_robots(now_s, limit),
            )
            try:
                self.link.publish_status(codec.encode(msg, {"time_scale": self.time_scale}), now_s)
            except LinkError as exc:
                self._reject("send_failed", "status: %s" % exc)
            except codec.EncodeError as exc:  # e.g. a controller's non-finite error values
                if exc.field is None and "MAX_FRAME_BYTES" in str(exc) and limit > 1:
                    limit //= 2  # (long fault texts): fewer entries, never no status
                    continue
                self._reject("encode_failed", "status: %s" % exc)
            return

    def counters(self) -> dict[str, Any]:
        """The rejection counters as a JSON-ready dict: ``rejected`` (reason -> count),
        ``robots`` (robot id -> ``{"rejected": n, "states": n}``), ``inbox_overflowed``
        (frames a zenoh link dropped because the loop lagged; 0 for other links)."""
        return {
            "rejected": dict(self.rejected),
            "robots": dict(
                (rid, {"rejected": t.rejected, "states": t.states})
                for rid, t in self.tracks.items()
            ),
            "inbox_overflowed": int(getattr(self.link, "inbox_overflowed", 0) or 0),
            "safety": self.safety_counters(),
        }

    def safety_counters(self) -> dict[str, Any]:
        """The safety filter's run figures: ``enabled``, ``ticks`` filtered,
        ``active_ticks`` (a command changed), ``deadlocks``, ``failures`` (groups
        braked), ``recoveries`` (groups inside their margins given a gap-holding command) and
        ``singular_escapes`` (times the cluster was steered out of a singular
        configuration)."""
        memory = self.safety_memory
        return {
            "enabled": self.safety is not None,
            "ticks": memory.ticks if memory is not None else 0,
            "active_ticks": memory.active_ticks if memory is not None else 0,
            "deadlocks": memory.deadlocks if memory is not None else 0,
            "failures": memory.failures if memory is not None else 0,
            "recoveries": memory.recoveries if memory is not None else 0,
            "singular_escapes": self.singular_escapes,
        }

    def stop_all(self, now_s: float) -> None:
        """Command every robot to stop (used on shutdown)."""
        self.mode = Mode.STOPPED
        self._send_commands(np.zeros((len(self.robot_ids), 2)), now_s)
