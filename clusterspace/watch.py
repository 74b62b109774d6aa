"""``cluster watch``: a live table of the cluster -- one set of figures per robot.

It subscribes to ``cs/<cluster>/robot/*/state``, ``cs/<cluster>/status`` and the robots'
liveliness tokens (with history, so robots already up are seen at once) and shows, per
robot:

* ``age``: time since its newest state arrived *here* (the freshest view there is; the
  status's own ``age_s`` is up to a status period older and is not shown);
* ``rate``, ``loss`` and ``lost``: **one set of figures, the coordinator's** whenever its
  status is fresh (:data:`STATUS_STALE_MIN_S`) and carries them for the robot
  (``rate_hz``, ``loss`` over its 2 s :class:`protocol.seq_window.SeqWindow`, ``lost``
  cumulative since the robot started); **the watch's own** only where the coordinator has
  none (no status, a stale one, an older coordinator's without those keys, a robot a big
  cluster's status does not list).  The ``src`` column says which (``coord``/``watch``).
  Why the coordinator's: it is the process that controls the robots and judges them
  ``ok``, it has received the robot's states since the robot started (the watch only
  since it was started itself), and a table that shows two loss figures side by side
  contradicts itself whenever the two see different seq gaps (a user saw the watch's own
  windowed ``0.0% (0)`` next to the coordinator's ``lost=106`` after a 2.5 s partition).
  The watch's own figures have the same definitions: ``rate_hz`` and ``loss`` from its own
  SeqWindow over the states it received (a silence longer than the window counts there
  too, once states resume), ``lost`` cumulative (seq gaps between successive newest
  states since the watch first saw the robot or its newest restart, as the coordinator
  counts; a late state that fills a gap is not lost, a seq jump after a silence beyond
  what the agent can have sent is a restart);
* ``flags`` of its newest state (``watchdog``, ``saturated``, ``fault``, ...);
* ``present``: its liveliness token;
* ``ok`` and ``safety``: the coordinator's alone (``ACTING`` when its safety filter changed
  the robot's command at its newest tick); ``?`` without a fresh status saying so;
* ``fault``: the fault map its ``info`` reports, queried when it is first seen, when the
  ``fault`` flag of its states changes, when its states stop or resume (a partition
  stops the states that would carry the flag), and every ``FAULT_REQUERY_S``;

and the cluster's mode and errors from the newest status -- while it is fresh: a status
older than ``max(STATUS_STALE_MIN_S, STATUS_STALE_PERIODS x the status period seen)``
shows as ``stale`` (``no status`` before the first), never as the last mode.

An agent restart (its ``seq`` restarts) is logged once; more within
:data:`RESTART_NOTICE_S` are counted and reported as one line (two agents with one id
restart each other at the state rate).  The table is fitted to a width (the terminal's):
lower-priority columns are dropped, then the widest cells cut, no line is longer.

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
from protocol.seq_window import RESTART_SEQ_GAP, WINDOW_S, SeqWindow, implausible_jump

log = logging.getLogger(__name__)

#: re-query a robot's info (its fault) at least this often, s
FAULT_REQUERY_S = 3.0
#: states older than this count as stopped (re-query the robot's fault), s
STALE_S = 0.5
#: a status older than this (or than STATUS_STALE_PERIODS status periods, if longer) is
#: stale: its mode, errors and per-robot figures are no longer shown, s
STATUS_STALE_MIN_S = 1.0
#: ... and that many of the status periods seen here
STATUS_STALE_PERIODS = 3.0
#: one notice per robot about its restarts in this long at most, s
RESTART_NOTICE_S = 5.0
#: missing seqs remembered per robot, so that one arriving late is not counted lost
MISSING_MEMORY = 4 * RESTART_SEQ_GAP
#: default refresh period of the table, s
DEFAULT_INTERVAL_S = 0.25
#: how long ``--once`` collects before it prints, s
ONCE_COLLECT_S = 1.0
#: timeout of one info query, s
INFO_TIMEOUT_S = 0.3
#: timeout of the query of the clusters seen on the router, s
CLUSTERS_TIMEOUT_S = 0.5
#: frames buffered between the zenoh callbacks and the loop
FEED_FRAMES = 8192
#: width of the table when the output is not a terminal, columns
DEFAULT_WIDTH = 100
#: per-robot keys of the coordinator's status kept in a snapshot when present
COORDINATOR_KEYS = ("age_s", "rate_hz", "loss", "lost", "present", "fault", "ok", "safety")
#: the figures taken from the coordinator's status when it carries all of them
FIGURE_KEYS = ("rate_hz", "loss", "lost")
#: the status's age of a robot that never sent a state (its ``min(inf, 1e9)``), s
NEVER_AGE_S = 1e9


class RobotTrack:
    """What the watch knows about one robot (mutable; owned by :class:`WatchModel`)."""

    def __init__(self, robot_id, window_s=WINDOW_S):
        self.robot_id = robot_id
        self.window = SeqWindow(window_s)  # the states received in the last window_s
        self.last_s = None  # newest state's receive time, s
        self.last_state = None
        self.received = 0
        self.restarts = 0
        self.newest_seq = None  # highest seq since the watch saw it (re)start
        self.newest_seq_s = None  # when it arrived, s
        self.lost = 0  # seqs missing between successive newest states, cumulative
        self.missing = set()  # the newest of them: one arriving late is not lost
        self.notice_s = None  # when its last restart notice was logged, s
        self.unreported_restarts = 0  # restarts since then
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

    def own_figures(self, now_s):
        """``{"age_s", "rate_hz", "loss", "lost"}`` as measured here at ``now_s`` (s): age
        s (None before a state), rate Hz and loss 0..1 of the window (None: unknown),
        lost cumulative (count)."""
        window = self.window
        return {
            "age_s": None if self.last_s is None else max(0.0, now_s - self.last_s),
            "rate_hz": window.rate_hz(now_s),
            "loss": window.loss(now_s),
            "lost": None if self.newest_seq is None else self.lost,
        }


def _number(value):
    """``value`` if it is a finite int/float (not a bool), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return value if math.isfinite(value) else None


class WatchModel:
    """Per-robot rate, loss, age, flags, presence and fault of cluster ``cluster``.

    Feed it with :meth:`on_state`, :meth:`on_status`, :meth:`on_presence` and
    :meth:`set_fault` (receive times in s on one monotonic clock); read it with
    :meth:`snapshot`.  ``window_s`` is the own rate/loss window (s),
    ``restart_notice_s`` the shortest time between two restart notices of a robot (s).
    """

    def __init__(
        self,
        cluster,
        window_s=WINDOW_S,
        fault_requery_s=FAULT_REQUERY_S,
        restart_notice_s=RESTART_NOTICE_S,
    ):
        self.cluster = cluster
        self.window_s = float(window_s)
        self.fault_requery_s = float(fault_requery_s)
        self.restart_notice_s = float(restart_notice_s)
        self.robots = {}
        self.status = None
        self.status_s = None
        self.status_period_s = None  # the newest interval between two statuses, s
        self.last_mode = None
        self.coordinator_present = None
        self.coordinator_gone_s = None  # when its token went away, s; None: it did not
        self.clusters_seen = None  # other clusters' names, when looked for
        # reason -> frames ignored, the first of each reason logged
        self.rejected = RejectCounter(log, what="ignoring a frame")

    def track(self, robot_id):
        """The :class:`RobotTrack` of ``robot_id`` (created on first use)."""
        track = self.robots.get(robot_id)
        if track is None:
            track = self.robots[robot_id] = RobotTrack(robot_id, self.window_s)
        return track

    def on_state(self, state, recv_s):
        """A decoded :class:`~protocol.messages.State` arrived at ``recv_s`` (s)."""
        track = self.track(state.id)
        seq = state.seq
        window = track.window
        had_window = window.received(recv_s) > 0
        restarted_from = window.add(recv_s, seq)
        newest = track.newest_seq
        if restarted_from is None and newest is not None and not had_window:
            # nothing in the window to compare with (a silence longer than it): the
            # coordinator's rule -- further back than a reordering, or further ahead
            # than the agent can have published since its newest state
            jumped = implausible_jump(seq, newest, recv_s - track.newest_seq_s)
            if seq + RESTART_SEQ_GAP < newest or jumped:
                restarted_from = newest
                window.reset()
                window.add(recv_s, seq)
        if restarted_from is not None:
            track.restarts += 1
            track.missing.clear()
            track.newest_seq, track.newest_seq_s = seq, recv_s
            self._restart_notice(track, seq, restarted_from, recv_s)
        elif newest is None or seq > newest:
            if newest is not None and seq > newest + 1:
                track.lost += seq - newest - 1
                missing = track.missing
                missing.update(range(max(newest + 1, seq - RESTART_SEQ_GAP), seq))
                if len(missing) > MISSING_MEMORY:
                    for old in sorted(missing)[: len(missing) - MISSING_MEMORY]:
                        missing.discard(old)
            track.newest_seq, track.newest_seq_s = seq, recv_s
        elif seq in track.missing:  # late, not lost after all (reordering)
            track.missing.discard(seq)
            track.lost -= 1
        if track.last_s is None or recv_s >= track.last_s:
            track.last_s = recv_s
            track.last_state = state
        track.received += 1

    def _restart_notice(self, track, seq, previous, now_s):
        """Log ``track``'s restart at ``now_s`` (s), or count it when the previous notice
        is less than ``restart_notice_s`` old (:meth:`flush_notices` reports the count)."""
        if track.notice_s is not None and now_s - track.notice_s < self.restart_notice_s:
            track.unreported_restarts += 1
            return
        if track.unreported_restarts:
            track.unreported_restarts += 1
            self.flush_notices(now_s, track)
            return
        log.info(
            "robot %s restarted (state seq %d after %d): rate and loss start afresh",
            track.robot_id,
            seq,
            previous,
        )
        track.notice_s = now_s

    def flush_notices(self, now_s, only=None):
        """Report the restarts counted since each robot's last notice once that is
        ``restart_notice_s`` old at ``now_s`` (s): one line per robot (``only``: that
        :class:`RobotTrack` alone, whatever the time)."""
        for track in [only] if only is not None else self.robots.values():
            if not track.unreported_restarts:
                continue
            span_s = now_s - track.notice_s
            if only is None and span_s < self.restart_notice_s:
                continue
            log.warning(
                "robot %s: %d restarts in the last %.1f s (its state seq keeps jumping"
                " back and forth) -- two agents with one id?",
                track.robot_id,
                track.unreported_restarts,
                span_s,
            )
            track.unreported_restarts = 0
            track.notice_s = now_s

    def on_status(self, status, recv_s):
        """A decoded :class:`~protocol.messages.Status` arrived at ``recv_s`` (s)."""
        if self.status_s is not None and recv_s > self.status_s:
            self.status_period_s = recv_s - self.status_s
        self.status = status
        self.status_s = recv_s
        self.last_mode = status.mode
        for rid in status.robots:
            if keys.is_valid_id(rid):
                self.track(rid)

    def status_stale_s(self):
        """The age (s) beyond which the newest status is stale: ``STATUS_STALE_MIN_S`` or
        ``STATUS_STALE_PERIODS`` status periods seen here, whichever is longer."""
        period = self.status_period_s or 0.0
        return max(STATUS_STALE_MIN_S, STATUS_STALE_PERIODS * period)

    def status_state(self, now_s):
        """``"none"`` (no status yet), ``"stale"`` (older than :meth:`status_stale_s`, or
        received before the coordinator's token went away) or ``"fresh"`` at ``now_s`` (s)."""
        if self.status_s is None:
            return "none"
        gone_s = self.coordinator_gone_s
        if gone_s is not None and self.status_s <= gone_s:
            return "stale"
        return "stale" if now_s - self.status_s > self.status_stale_s() else "fresh"

    def on_coordinator_presence(self, alive, recv_s):
        """The coordinator's liveliness token appeared (``alive``) or went away at
        ``recv_s`` (s): a status received before it went away is stale at once."""
        self.coordinator_present = bool(alive)
        self.coordinator_gone_s = None if alive else recv_s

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

    def seen_anything(self):
        """True once a robot, a status or the coordinator's token of the cluster was seen."""
        return bool(self.robots) or self.status is not None or bool(self.coordinator_present)

    def robot_figures(self, robot_id, now_s):
        """The figures of one robot at ``now_s`` (s)::

        {"source": "coordinator" | "watch", "age_s", "rate_hz", "loss", "lost",
         "watch": {"age_s", "rate_hz", "loss", "lost"}, "received", "restarts",
         "present", "flags", "fault", "fault_flag", "coordinator": {...} | None}

        ``rate_hz`` (Hz), ``loss`` (0..1, over the 2 s window) and ``lost`` (count,
        cumulative) are the one set shown: the coordinator's when the status is fresh and
        has all of them for the robot (``source`` "coordinator"), else the watch's own
        (``watch``, always there).  ``age_s`` is the watch's own (s since its newest
        state arrived here; None before one).  ``coordinator`` is the status's entry
        (its keys among :data:`COORDINATOR_KEYS`), None without a fresh status entry.
        None means unknown throughout.
        """
        track = self.robots[robot_id]
        own = track.own_figures(now_s)
        state = track.last_state
        entry = {}
        if self.status is not None and self.status_state(now_s) == "fresh":
            raw = self.status.robots.get(robot_id)
            if isinstance(raw, dict):
                entry = dict((k, raw[k]) for k in COORDINATOR_KEYS if k in raw)
        figures = {"source": "watch", "rate_hz": own["rate_hz"], "loss": own["loss"]}
        figures["lost"] = own["lost"]
        if all(k in entry for k in FIGURE_KEYS):
            figures = {"source": "coordinator"}
            for k in FIGURE_KEYS:
                figures[k] = _number(entry[k])
            if figures["lost"] is not None:
                figures["lost"] = int(figures["lost"])
        figures.update(
            {
                "age_s": own["age_s"],
                "watch": own,
                "received": track.received,
                "restarts": track.restarts,
                "present": track.present,
                "flags": [] if state is None else list(state.flags),
                "fault": track.fault,
                "fault_flag": track.fault_flag(),
                "coordinator": entry or None,
            }
        )
        return figures

    def snapshot(self, now_s):
        """One JSON-ready dict of everything at ``now_s`` (s; stable keys, None = unknown)::

        {"cluster", "status": "fresh" | "stale" | "none", "mode" (None unless fresh),
         "last_mode", "errors": {name: error} ({} unless fresh), "status_age_s",
         "status_stale_s", "coordinator_present", "rejected", "clusters_seen",
         "robots": {id: robot_figures(...)}}
        """
        status = self.status
        fresh = self.status_state(now_s) == "fresh"
        return {
            "cluster": self.cluster,
            "status": self.status_state(now_s),
            "mode": status.mode if fresh else None,
            "last_mode": self.last_mode,
            "errors": dict(zip(status.names, status.error)) if fresh else {},
            "status_age_s": None if self.status_s is None else max(0.0, now_s - self.status_s),
            "status_stale_s": self.status_stale_s(),
            "coordinator_present": self.coordinator_present,
            "rejected": dict(self.rejected),
            "clusters_seen": None if self.clusters_seen is None else list(self.clusters_seen),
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


def _fmt_loss(loss):
    return "-" if loss is None else "%.1f%%" % (loss * 100.0)


def _fmt_count(count):
    return "-" if count is None else "%d" % count


def _fmt_yes_no(value):
    return "?" if not isinstance(value, bool) else "yes" if value else "NO"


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


def _fmt_error(name, value):
    """``e_<name>=<value> <unit>`` (m or rad)."""
    from clusterspace.report import unit_of

    return "e_%s=%+.3f %s" % (name, value, unit_of(name))


#: the table's columns: (header, priority, cell of (robot id, figures)); when the table
#: does not fit its width the columns of highest priority are kept first, then any other
#: that still fits (the wide text columns, flags and fault, cut to what is left)
_SOURCES = {"coordinator": "coord", "watch": "watch"}
COLUMNS = (
    ("robot", 100, lambda rid, r: rid),
    ("present", 60, lambda rid, r: _fmt_yes_no(r["present"])),
    ("age", 90, lambda rid, r: _fmt_age(r["age_s"])),
    ("rate", 70, lambda rid, r: _fmt_rate(r["rate_hz"])),
    ("loss %gs" % WINDOW_S, 80, lambda rid, r: _fmt_loss(r["loss"])),
    ("lost", 65, lambda rid, r: _fmt_count(r["lost"])),
    ("src", 30, lambda rid, r: _SOURCES.get(r["source"], "-")),
    ("ok", 40, lambda rid, r: _fmt_yes_no((r["coordinator"] or {}).get("ok"))),
    ("safety", 35, lambda rid, r: _fmt_safety(r["coordinator"])),
    ("flags", 50, lambda rid, r: ",".join(r["flags"]) or "-"),
    ("fault", 20, lambda rid, r: _fmt_fault(r["fault"])),
)
#: the columns that are cut (``...``) to fit rather than dropped
CUT_COLUMNS = ("flags", "fault")
#: cells are never cut shorter than this, characters
_MIN_CUT = 8


def _cut(text, width):
    """``text`` cut to ``width`` characters (``...`` marks a cut)."""
    if len(text) <= width:
        return text
    return text[: max(0, width - 3)] + "..." if width >= 4 else text[:width]


def _fold(items, width, sep="  "):
    """``items`` joined by ``sep`` into lines of at most ``width`` characters."""
    lines = []
    line = ""
    for item in items:
        item = _cut(item, width)
        if line and len(line) + len(sep) + len(item) > width:
            lines.append(line)
            line = item
        else:
            line = line + sep + item if line else item
    if line:
        lines.append(line)
    return lines


def _header(snap):
    head = "cluster %s" % snap["cluster"]
    state = snap.get("status")
    age = snap["status_age_s"]
    if state == "fresh":
        head += "  mode %s  status %s old" % (snap["mode"], _fmt_age(age))
    elif state == "stale":
        head += "  status STALE: %s old (last mode %s)" % (_fmt_age(age), snap["last_mode"])
    else:
        head += "  no status"
    if snap["coordinator_present"] is False:
        head += "  coordinator gone"
    return head


def render_table(snap, width=DEFAULT_WIDTH):
    """The text table of a :meth:`WatchModel.snapshot` (str, lines joined by newlines),
    no line longer than ``width`` characters: the columns (:data:`COLUMNS`) are taken by
    priority while they fit, the text columns :data:`CUT_COLUMNS` cut to what is left."""
    width = max(20, int(width))
    lines = [_cut(_header(snap), width)]
    lines += _fold([_fmt_error(n, v) for n, v in snap["errors"].items()], width)
    rows = [[cell(rid, r) for _name, _prio, cell in COLUMNS] for rid, r in snap["robots"].items()]
    widths = [
        max([len(name)] + [len(row[c]) for row in rows])
        for c, (name, _prio, _cell) in enumerate(COLUMNS)
    ]
    cols = []
    left = width + 1  # each column takes its width and one separator
    for c in sorted(range(len(COLUMNS)), key=lambda c: -COLUMNS[c][1]):
        if widths[c] + 1 <= left:
            cols.append(c)
        elif COLUMNS[c][0] in CUT_COLUMNS and left - 1 >= _MIN_CUT:
            widths[c] = left - 1
            cols.append(c)
        elif not cols:  # the robot id: always, cut if need be
            widths[c] = width
            cols.append(c)
        else:
            continue
        left -= widths[c] + 1
    cols.sort()

    def line(cells):
        parts = []
        for c in cols:
            text = _cut(cells[c], widths[c])
            parts.append(text if c == cols[-1] else text.ljust(widths[c]))
        return _cut(" ".join(parts).rstrip(), width)

    lines.append(line([name for name, _prio, _cell in COLUMNS]))
    lines += [line(row) for row in rows]
    if not snap["robots"]:
        lines.append("(no robot seen yet)")
        seen = snap.get("clusters_seen")
        if seen is not None:
            names = [c + "," for c in seen[:-1]] + seen[-1:] if seen else ["none"]
            lines += _fold(["clusters seen on this router:"] + names, width, sep=" ")
    if snap["rejected"]:
        counts = ["%s %d" % kv for kv in sorted(snap["rejected"].items())]
        counts = [c + "," for c in counts[:-1]] + counts[-1:]
        lines += _fold(["ignored frames:"] + counts, width, sep=" ")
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
        from protocol.zenoh_link import zenoh_error_text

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
            raise LinkError("watching cluster %s: %s" % (cluster, zenoh_error_text(exc))) from exc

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
                model.on_coordinator_presence(put, recv_s)

    def query_faults(self, robot_ids):
        """``{id: fault map, or None if it did not answer}``; all queries in flight at once."""
        import zenoh

        from protocol.zenoh_link import zenoh_error_text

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
            raise LinkError("querying robot infos: %s" % zenoh_error_text(exc)) from exc
        return out

    def find_clusters(self):
        """Sorted names of the clusters whose robots' or coordinator's liveliness tokens
        are on the router (``cs/*/robot/*/alive``, ``cs/*/coordinator/alive``); also
        stored in the model's ``clusters_seen``.  A failed query finds none."""
        import zenoh

        found = set()
        root = keys.KEY_ROOT
        try:
            live = self.session.liveliness()
            pending = [
                live.get(root + "/*/robot/*/alive", timeout=CLUSTERS_TIMEOUT_S),
                live.get(root + "/*/coordinator/alive", timeout=CLUSTERS_TIMEOUT_S),
            ]
            for replies in pending:
                for reply in replies:
                    if reply.ok is None:
                        continue
                    parts = str(reply.ok.key_expr).split("/")
                    if len(parts) > 2 and parts[0] == root and keys.is_valid_id(parts[1]):
                        found.add(parts[1])
        except zenoh.ZError as exc:
            log.warning("looking for the clusters on the router: %s", exc)
        self.model.clusters_seen = sorted(found)
        return self.model.clusters_seen

    def update(self):
        """Take in what arrived, report the restarts counted, then query the infos that
        are due."""
        self._drain()
        self.model.flush_notices(self.clock())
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
        help="live table: per robot state age, rate, loss, lost, ok, safety filter, flags, "
        "presence, fault; cluster mode and errors",
        description="Watch a running cluster: per robot the age of its newest state here, "
        "one set of state figures -- rate (distinct states per second) and loss (the "
        "fraction missing from the seq gaps) over the last %g s and lost (cumulative) -- "
        "the coordinator's from its status while that is fresh, this process's own where "
        "the coordinator has none (column src), the coordinator's ok and whether its "
        "safety filter acts on the robot (safety: ACTING), its flags (watchdog, saturated, "
        "fault), its liveliness and the fault its info reports; the cluster mode and "
        "errors from a fresh status (an old one shows as STALE).  The table is fitted to "
        "the terminal width (100 columns when not a terminal; $COLUMNS), dropping the "
        "least important columns.  On a terminal it is redrawn in place; otherwise one "
        "table is printed per refresh.  With --once: exit 1 when nothing of the cluster "
        "was seen, naming the clusters on the router." % WINDOW_S,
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
        "cluster, status (fresh, stale, none), mode (null unless fresh), last_mode, "
        "errors, status_age_s, status_stale_s, coordinator_present, rejected, "
        "clusters_seen, robots{id: {source (coordinator or watch), age_s, rate_hz, loss, "
        "lost (the figures shown), watch (this process's own age_s, rate_hz, loss, "
        "lost), received, restarts, present, flags, fault, fault_flag, coordinator: the "
        "status's entry of the robot, its ok and safety among them}}",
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


def table_width(out):
    """The width (columns) to fit the table to: the terminal's when ``out`` is one
    (``$COLUMNS`` first, as :func:`shutil.get_terminal_size` reads it), else
    :data:`DEFAULT_WIDTH`."""
    import os
    import shutil

    if hasattr(out, "isatty") and out.isatty():
        return shutil.get_terminal_size((DEFAULT_WIDTH, 24)).columns
    try:
        return max(20, int(os.environ.get("COLUMNS", "")))
    except ValueError:
        return DEFAULT_WIDTH


def not_seen_message(cluster, clusters_seen, collect_s):
    """The one line of ``--once`` when nothing of ``cluster`` was seen in ``collect_s``
    (s); ``clusters_seen`` are the names found on the router."""
    others = [c for c in clusters_seen if c != cluster]
    where = (
        "clusters seen on this router: %s" % ", ".join(others)
        if others
        else "no cluster seen on this router"
    )
    return "cluster %r: no robot, coordinator or status seen in %g s (%s)" % (
        cluster,
        collect_s,
        where,
    )


def run(args, stop, out=None):
    """Run ``cluster watch`` from parsed ``args`` until ``stop()``; returns its exit code.

    0, or 1 for ``--once`` when nothing of the cluster (robot, coordinator token or
    status) was seen while collecting: the snapshot is printed all the same (listing the
    clusters seen on the router) and one line on stderr says so.  ``out`` is the text
    stream (default: stdout, kept free of zenoh's log lines by
    :func:`~clusterspace.toolsession.tool_stdout`).  Raises ConfigError for a bad
    ``--interval``/``--collect`` and LinkError when the router cannot be reached.
    """
    import sys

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
    tty = (not args.json) and hasattr(out, "isatty") and out.isatty()

    def render(snap):
        return render_json(snap) if args.json else render_table(snap, table_width(out))

    try:
        if args.once:
            deadline = watch.clock() + args.collect
            while not stop() and watch.clock() < deadline:
                watch.update()
                stop.wait(min(0.05, max(0.0, deadline - watch.clock())))
            watch.update()
            code = 0
            if not watch.model.seen_anything():
                code = 1
                message = not_seen_message(watch.cluster, watch.find_clusters(), args.collect)
            out.write(render(watch.snapshot()) + "\n")
            out.flush()
            if code:
                print("cluster watch: error: %s" % message, file=sys.stderr)
            return code
        started_s, looked_s = watch.clock(), -math.inf
        while not stop():
            watch.update()
            now = watch.clock()
            if watch.model.seen_anything():
                watch.model.clusters_seen = None
            elif now - started_s >= args.collect and now - looked_s >= FAULT_REQUERY_S:
                watch.find_clusters()  # a wrong --cluster? say which are there
                looked_s = now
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
