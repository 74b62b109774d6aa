"""``cluster watch``: a live table of the cluster, measured by the watching process itself.

It subscribes to ``cs/<cluster>/robot/*/state``, ``cs/<cluster>/status`` and the robots'
liveliness tokens (with history, so robots already up are seen at once) and shows, per
robot:

* ``age``: time since its newest state arrived here;
* ``rate``, ``loss`` and ``lost``: :class:`protocol.seq_window.SeqWindow` over the states
  received here in the last ``WINDOW_S`` (2 s) -- the one definition the coordinator's
  status figures use too: distinct states per second (over the time since the robot was
  first seen, if shorter), and from the ``seq`` gaps of that window
  ``lost = (max seq - min seq + 1) - distinct seqs``, ``loss = lost / (max - min + 1)``
  (duplicates and reordering do not count; a seq far below the newest is an agent
  restart and starts the window afresh; no state in the window: unknown);
* ``flags`` of its newest state (``watchdog``, ``saturated``, ``fault``, ...);
* ``present``: its liveliness token;
* ``fault``: the fault map its ``info`` reports, queried when it is first seen, when the
  ``fault`` flag of its states changes, when its states stop or resume (a partition
  stops the states that would carry the flag), and every ``FAULT_REQUERY_S``;

and the cluster's mode and errors from the newest status.  When the coordinator's status
carries its own per-robot figures (``age_s``, ``rate_hz``, ``loss``, ``lost``, ``present``,
``fault``, ``ok``, ``safety``) they are shown next to ours, which are preferred.  The
``safety`` column is the coordinator's alone: ``ACTING`` when its safety filter changed the
robot's command at its newest tick, ``-`` when not, ``?`` without such a status (an older
coordinator's, or none yet).  Its ``rate_hz`` and
``loss`` have the same meaning as ours (measured where the coordinator receives, over the
states it accepted); its ``lost`` is cumulative since the robot started (ours: in the
window), so the table shows it as ``lost_total``.

Zenoh callbacks only append ``(what, receive time, key, payload)`` to a bounded deque;
decoding, bookkeeping and every zenoh call (the info queries) happen in the watch loop.
:class:`WatchModel` and :func:`render_table` are pure (time is an argument) and
unit-tested on a fake clock.
"""

import collections
import json
import logging
import math
import time

from protocol import codec, keys
from protocol.errors import DecodeError, LinkError
from protocol.faults import FLAG_FAULT
from protocol.rejects import RejectCounter
from protocol.seq_window import WINDOW_S, SeqWindow

log = logging.getLogger(__name__)

#: re-query a robot's info (its fault) at least this often, s
FAULT_REQUERY_S = 3.0
#: states older than this count as stopped (re-query the robot's fault), s
STALE_S = 0.5
#: default refresh period of the table, s
DEFAULT_INTERVAL_S = 0.25
#: how long ``--once`` collects before it prints, s
ONCE_COLLECT_S = 1.0
#: timeout of one info query, s
INFO_TIMEOUT_S = 0.3
#: frames buffered between the zenoh callbacks and the loop
FEED_FRAMES = 8192
#: per-robot keys of the coordinator's status that are shown when present
COORDINATOR_KEYS = ("age_s", "rate_hz", "loss", "lost", "present", "fault", "ok", "safety")
#: those of them the table shows
COORDINATOR_TABLE_KEYS = ("age_s", "rate_hz", "loss", "lost", "ok")
#: how the table labels them where the watch's own column of that name means another thing
#: (the status's ``lost`` is cumulative, the watch's is over its window)
COORDINATOR_TABLE_LABELS = {"lost": "lost_total"}


class RobotTrack:
    """What the watch knows about one robot (mutable; owned by :class:`WatchModel`)."""

    def __init__(self, robot_id, window_s=WINDOW_S):
        self.robot_id = robot_id
        self.window = SeqWindow(window_s)  # the states received in the last window_s
        self.last_s = None  # newest state's receive time, s
        self.last_state = None
        self.received = 0
        self.restarts = 0
        self.present = None  # None: no liveliness news yet
        self.fault = None  # fault map from info; None = unknown
        self.fault_queried_s = None
        self.fault_flag_at_query = None
        self.stale_at_query = None

    def stale(self, now_s):
        """True when states came before but none for ``STALE_S``; False otherwise."""
        return self.last_s is not None and now_s - self.last_s > STALE_S

    def fault_flag(self):
        """True/False: the ``fault`` flag of the newest state; None before any state."""
        if self.last_state is None:
            return None
        return FLAG_FAULT in self.last_state.flags


class WatchModel:
    """Per-robot rate, loss, age, flags, presence and fault of cluster ``cluster``.

    Feed it with :meth:`on_state`, :meth:`on_status`, :meth:`on_presence` and
    :meth:`set_fault` (receive times in s on one monotonic clock); read it with
    :meth:`snapshot`.  ``window_s`` is the rate/loss window.
    """

    def __init__(self, cluster, window_s=WINDOW_S, fault_requery_s=FAULT_REQUERY_S):
        self.cluster = cluster
        self.window_s = float(window_s)
        self.fault_requery_s = float(fault_requery_s)
        self.robots = {}
        self.status = None
        self.status_s = None
        self.coordinator_present = None
        # reason -> frames ignored, the first of each reason logged
        self.rejected = RejectCounter(log, what="ignoring a frame")

    def track(self, robot_id):
        """The :class:`RobotTrack` of ``robot_id`` (created on first use)."""
        track = self.robots.get(robot_id)
        if track is None:
            track = self.robots[robot_id] = RobotTrack(robot_id, self.window_s)
        return track

    def on_state(self, state, recv_s):
        """A decoded :class:`~protocol.messages.State` arrived at ``recv_s``."""
        track = self.track(state.id)
        newest = track.window.add(recv_s, state.seq)
        if newest is not None:
            log.info(
                "robot %s restarted (state seq %d after %d): rate and loss start afresh",
                state.id,
                state.seq,
                newest,
            )
            track.restarts += 1
        if track.last_s is None or recv_s >= track.last_s:
            track.last_s = recv_s
            track.last_state = state
        track.received += 1

    def on_status(self, status, recv_s):
        """A decoded :class:`~protocol.messages.Status` arrived at ``recv_s``."""
        self.status = status
        self.status_s = recv_s
        for rid in status.robots:
            if keys.is_valid_id(rid):
                self.track(rid)

    def on_presence(self, robot_id, alive, recv_s):
        """``robot_id``'s liveliness token appeared (``alive``) or went away."""
        self.track(robot_id).present = bool(alive)

    def set_fault(self, robot_id, fault, now_s):
        """The fault map ``robot_id``'s info reported at ``now_s`` (None: no reply)."""
        track = self.track(robot_id)
        track.fault = None if fault is None else dict(fault)
        track.fault_queried_s = now_s
        track.fault_flag_at_query = track.fault_flag()
        track.stale_at_query = track.stale(now_s)

    def due_fault_queries(self, now_s):
        """Robot ids whose info should be queried now (sorted).

        A robot is due when it is present or sends states and its fault was never
        queried, its ``fault`` flag changed since the last query, its states stopped or
        resumed since then (:meth:`RobotTrack.stale`), or the last query is
        ``fault_requery_s`` old.
        """
        due = []
        for rid, track in self.robots.items():
            if not track.present and track.last_state is None:
                continue
            if (
                track.fault_queried_s is None
                or track.fault_flag() != track.fault_flag_at_query
                or track.stale(now_s) != track.stale_at_query
                or now_s - track.fault_queried_s >= self.fault_requery_s
            ):
                due.append(rid)
        return sorted(due)

    def robot_figures(self, robot_id, now_s):
        """``{"age_s", "rate_hz", "loss", "lost", "received", ...}`` of one robot at ``now_s``.

        ``rate_hz``, ``loss`` and ``lost`` (in the window) as
        :class:`~protocol.seq_window.SeqWindow` defines them.  ``age_s`` None: no state
        yet; ``rate_hz`` None: observed for less than 0.2 s
        (:data:`~protocol.seq_window.MIN_RATE_SPAN_S`); ``loss``/``lost`` None: no state in
        the window.
        """
        track = self.robots[robot_id]
        window = track.window
        age = None if track.last_s is None else max(0.0, now_s - track.last_s)
        rate = window.rate_hz(now_s)
        loss = window.loss(now_s)
        lost = window.lost(now_s)
        state = track.last_state
        entry = {}
        if self.status is not None:
            raw = self.status.robots.get(robot_id)
            if isinstance(raw, dict):
                entry = dict((k, raw[k]) for k in COORDINATOR_KEYS if k in raw)
        return {
            "age_s": age,
            "rate_hz": rate,
            "loss": loss,
            "lost": lost,
            "received": track.received,
            "restarts": track.restarts,
            "present": track.present,
            "flags": [] if state is None else list(state.flags),
            "fault": track.fault,
            "fault_flag": track.fault_flag(),
            "coordinator": entry or None,
        }

    def snapshot(self, now_s):
        """One JSON-ready dict of everything at ``now_s`` (stable keys, None = unknown)::

        {"cluster", "mode", "errors": {name: error}, "status_age_s",
         "coordinator_present", "rejected", "robots": {id: robot_figures(...)}}
        """
        status = self.status
        return {
            "cluster": self.cluster,
            "mode": None if status is None else status.mode,
            "errors": {} if status is None else dict(zip(status.names, status.error)),
            "status_age_s": None if self.status_s is None else max(0.0, now_s - self.status_s),
            "coordinator_present": self.coordinator_present,
            "rejected": dict(self.rejected),
            "robots": dict((rid, self.robot_figures(rid, now_s)) for rid in sorted(self.robots)),
        }


# --------------------------------------------------------------------------- rendering


def _fmt_age(age_s):
    if age_s is None:
        return "-"
    if age_s < 1.0:
        return "%.0f ms" % (age_s * 1000.0)
    return "%.1f s" % age_s


def _fmt_rate(rate_hz):
    return "-" if rate_hz is None else "%.1f Hz" % rate_hz


def _fmt_loss(loss, lost=None):
    if loss is None:
        return "-"
    text = "%.1f%%" % (loss * 100.0)
    return text if lost is None else "%s (%d)" % (text, lost)


def _fmt_present(present):
    return "?" if present is None else "yes" if present else "NO"


def _fmt_safety(coordinator):
    """The ``safety`` column: the coordinator's view of whether its filter acts on the robot."""
    value = (coordinator or {}).get("safety")
    if not isinstance(value, bool):
        return "?"
    return "ACTING" if value else "-"


def _fmt_fault(fault):
    from clusterspace.faultspec import describe

    if fault is None:
        return "?"
    return "-" if not fault else describe(fault)


def _fmt_number(value):
    if value is None:
        return "-"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    return "%.3g" % value


def render_table(snap):
    """The text table of a :meth:`WatchModel.snapshot` (str, lines joined by newlines)."""
    errors = "  ".join("e_%s=%+.3f" % (name, value) for name, value in snap["errors"].items())
    status_age = snap["status_age_s"]
    head = "cluster %s  mode %s" % (snap["cluster"], snap["mode"] or "(no status)")
    if status_age is not None:
        head += "  status %s old" % _fmt_age(status_age)
    lines = [head]
    if errors:
        lines.append(errors)
    window = "%g s" % WINDOW_S
    lines.append(
        "%-10s %-7s %8s %9s %-15s %-6s %-20s %s"
        % (
            "robot",
            "present",
            "age",
            "rate " + window,
            "loss %s (lost)" % window,
            "safety",
            "flags",
            "fault",
        )
    )
    for rid, r in snap["robots"].items():
        line = "%-10s %-7s %8s %9s %-15s %-6s %-20s %s" % (
            rid,
            _fmt_present(r["present"]),
            _fmt_age(r["age_s"]),
            _fmt_rate(r["rate_hz"]),
            _fmt_loss(r["loss"], r["lost"]),
            _fmt_safety(r["coordinator"]),
            ",".join(r["flags"]) or "-",
            _fmt_fault(r["fault"]),
        )
        coord = r["coordinator"]
        if coord:  # its numbers; its present/fault views are in the JSON
            shown = [
                "%s=%s" % (COORDINATOR_TABLE_LABELS.get(k, k), _fmt_number(coord[k]))
                for k in COORDINATOR_TABLE_KEYS
                if k in coord
            ]
            if shown:
                line += "   [coordinator: %s]" % " ".join(shown)
        lines.append(line)
    if not snap["robots"]:
        lines.append("(no robot seen yet)")
    if snap["rejected"]:
        lines.append(
            "ignored frames: %s"
            % ", ".join("%s %d" % kv for kv in sorted(snap["rejected"].items()))
        )
    return "\n".join(lines)


def _json_safe(obj):
    """``obj`` with non-finite floats replaced by None (JSON has no NaN)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return dict((k, _json_safe(v)) for k, v in obj.items())
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def render_json(snap):
    """One line of JSON for a snapshot (keys sorted)."""
    return json.dumps(_json_safe(snap), sort_keys=True)


# --------------------------------------------------------------------------- live feed


class LiveWatch:
    """A :class:`WatchModel` fed from a zenoh client session on ``router``.

    :meth:`update` (call it from the loop, never from a zenoh callback) decodes what the
    callbacks queued and queries the info of robots that are due; :meth:`snapshot`
    returns the model's snapshot at the current time.
    """

    def __init__(
        self, router, cluster, clock=time.monotonic, session=None, zenoh_extra=None, stop=None
    ):
        import zenoh

        from clusterspace.toolsession import open_tool_session

        self.cluster = keys.validate_id(cluster, "cluster name")
        self.clock = clock
        self.model = WatchModel(self.cluster)
        self._queue = collections.deque(maxlen=FEED_FRAMES)
        self.overflowed = 0
        self._own = session is None
        if session is None:
            session = open_tool_session(router, zenoh_extra, stop=stop)
        self.session = session
        self._prefix = "%s/robot/" % keys.cluster_prefix(self.cluster)
        try:
            live = session.liveliness()
            self._subs = [
                session.declare_subscriber(
                    keys.robot_wildcard(self.cluster, "state"), lambda s: self._put("state", s)
                ),
                session.declare_subscriber(
                    keys.status_key(self.cluster), lambda s: self._put("status", s)
                ),
                live.declare_subscriber(
                    keys.robot_wildcard(self.cluster, "alive"),
                    lambda s: self._put("alive", s),
                    history=True,
                ),
                live.declare_subscriber(
                    keys.coordinator_alive_key(self.cluster),
                    lambda s: self._put("coordinator", s),
                    history=True,
                ),
            ]
        except zenoh.ZError as exc:
            self.close()
            raise LinkError("watching cluster %s: %s" % (cluster, exc)) from exc

    def _put(self, what, sample):
        # zenoh thread: copy out and queue, nothing else
        import zenoh

        item = (
            what,
            self.clock(),
            str(sample.key_expr),
            sample.payload.to_bytes(),
            sample.kind == zenoh.SampleKind.PUT,
        )
        if len(self._queue) == self._queue.maxlen:
            self.overflowed += 1
        self._queue.append(item)

    def _drain(self):
        model = self.model
        queue = self._queue
        while True:
            try:
                what, recv_s, key, payload, put = queue.popleft()
            except IndexError:
                return
            if what == "state":
                try:
                    msg = codec.decode(payload, expected_kind="state")
                except DecodeError as exc:
                    model.rejected.reject("bad_state", "%s: %s" % (key, exc))
                    continue
                if not key.startswith(self._prefix + msg.id + "/"):
                    model.rejected.reject("wrong_id", "state of %r on %s" % (msg.id, key))
                    continue
                model.on_state(msg, recv_s)
            elif what == "status":
                try:
                    model.on_status(codec.decode(payload, expected_kind="status"), recv_s)
                except DecodeError as exc:
                    model.rejected.reject("bad_status", "%s: %s" % (key, exc))
            elif what == "alive":
                try:
                    rid = keys.parse_robot_key(key)[1]
                except ValueError as exc:
                    model.rejected.reject("bad_token", "%s: %s" % (key, exc))
                    continue
                model.on_presence(rid, put, recv_s)
            else:
                model.coordinator_present = put

    def query_faults(self, robot_ids):
        """``{id: fault map, or None if it did not answer}``; all queries in flight at once."""
        import zenoh

        out = {}
        try:
            pending = [
                (
                    rid,
                    self.session.get(
                        keys.info_key(self.cluster, rid),
                        target=zenoh.QueryTarget.ALL,
                        timeout=INFO_TIMEOUT_S,
                    ),
                )
                for rid in robot_ids
            ]
            for rid, replies in pending:
                out[rid] = None
                for reply in replies:
                    if reply.ok is None or out[rid] is not None:
                        continue
                    try:
                        out[rid] = dict(
                            codec.decode(reply.ok.payload.to_bytes(), expected_kind="info").fault
                        )
                    except DecodeError as exc:
                        self.model.rejected.reject("bad_info", "%s: %s" % (rid, exc))
        except zenoh.ZError as exc:
            raise LinkError("querying robot infos: %s" % exc) from exc
        return out

    def update(self):
        """Take in what arrived, then query the infos that are due."""
        self._drain()
        due = self.model.due_fault_queries(self.clock())
        if due:
            faults = self.query_faults(due)
            self._drain()
            now = self.clock()
            for rid in due:
                self.model.set_fault(rid, faults.get(rid), now)

    def snapshot(self):
        """:meth:`WatchModel.snapshot` now."""
        self._drain()
        snap = self.model.snapshot(self.clock())
        if self.overflowed:
            snap["rejected"]["overflow"] = self.overflowed
        return snap

    def close(self):
        if self._own and getattr(self, "session", None) is not None:
            try:
                self.session.close()
            except Exception as exc:  # noqa: BLE001 - closing must never raise
                log.debug("closing the watch session: %s", exc)
            self.session = None


# --------------------------------------------------------------------------- CLI


def add_parser(sub, formatter, common_net):
    """Add ``cluster watch`` to the subparsers ``sub``."""
    p = sub.add_parser(
        "watch",
        formatter_class=formatter,
        help="live table: per robot state age, rate, loss, safety filter, flags, presence, fault",
        description="Watch a running cluster: per robot the age of its newest state, its "
        "state rate and loss (distinct states per second and the fraction missing "
        "from the seq gaps, over the last %g s, measured by this process), its "
        "flags (watchdog, saturated, fault), its liveliness and the fault its "
        "info reports; the cluster mode and errors from the coordinator's "
        "status, whether its safety filter is acting on the robot (safety: ACTING), "
        "with the coordinator's own per-robot figures when it publishes "
        "them (rate and loss defined the same way, measured where the "
        "coordinator receives; its lost_total counts since the robot started).  "
        "On a terminal the table is redrawn in place; otherwise one table is "
        "printed per refresh." % WINDOW_S,
    )
    common_net(p, identity="watch")
    p.add_argument(
        "--interval",
        metavar="S",
        type=float,
        default=DEFAULT_INTERVAL_S,
        help="refresh period, s (default: %g)" % DEFAULT_INTERVAL_S,
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print JSON objects (one line each) instead of the table: keys "
        "cluster, mode, errors, status_age_s, coordinator_present, rejected, "
        "robots{id: {age_s, rate_hz, loss, lost, received, restarts, present, "
        "flags, fault, fault_flag, coordinator: the status's own figures of the robot, "
        "its safety among them}}",
    )
    p.add_argument(
        "--once",
        action="store_true",
        help="collect for %g s, print one snapshot and exit" % ONCE_COLLECT_S,
    )
    p.add_argument(
        "--collect",
        metavar="S",
        type=float,
        default=ONCE_COLLECT_S,
        help="with --once: how long to collect first, s (default: %g)" % ONCE_COLLECT_S,
    )


def run(args, stop, out=None):
    """Run ``cluster watch`` from parsed ``args`` until ``stop()``; returns 0.

    ``out`` is the text stream (default: stdout, kept free of zenoh's log lines by
    :func:`~clusterspace.toolsession.tool_stdout`).  Raises ConfigError for a bad
    ``--interval``/``--collect`` and LinkError when the router cannot be reached.
    """
    from clusterspace.toolsession import tool_stdout, tool_target
    from protocol.errors import ConfigError
    from protocol.zenoh_link import ConnectCancelled

    for name in ("interval", "collect"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0.0):
            raise ConfigError(
                "--%s: must be a finite number of seconds > 0, got %r" % (name, value)
            )
    out = out or tool_stdout()
    target = tool_target(args)
    try:
        watch = LiveWatch(target.router, target.cluster, zenoh_extra=target.zenoh_extra, stop=stop)
    except ConnectCancelled:  # a signal while connecting: a clean stop
        return 0
    render = render_json if args.json else render_table
    tty = (not args.json) and hasattr(out, "isatty") and out.isatty()
    try:
        if args.once:
            deadline = watch.clock() + args.collect
            while not stop() and watch.clock() < deadline:
                watch.update()
                stop.wait(min(0.05, max(0.0, deadline - watch.clock())))
            watch.update()
            out.write(render(watch.snapshot()) + "\n")
            out.flush()
            return 0
        while not stop():
            watch.update()
            text = render(watch.snapshot())
            if tty:
                out.write("\x1b[H\x1b[2J" + text + "\n")
            else:
                out.write(text + ("\n" if args.json else "\n\n"))
            out.flush()
            stop.wait(args.interval)
        return 0
    finally:
        watch.close()
