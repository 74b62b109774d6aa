"""``cluster record FILE.mcap``: record every key of a live cluster into MCAP.

What is recorded (file layout: :mod:`protocol.recording`):

* every sample on ``cs/<cluster>/**`` (robot ``state``, ``cmd``, ``truth``, ``fault``,
  the coordinator's ``status``, ...) on the topic of its key; a sample that does not
  decode, or comes on a key that is not a recordable channel, is counted and described
  on ``cs/<cluster>/rejected`` (never a crash);
* the liveliness tokens ``cs/<cluster>/robot/*/alive`` and ``cs/<cluster>/coordinator/alive``
  (with history, so tokens that exist when the recording starts are seen too) as events
  named ``"alive"`` on ``cs/<cluster>/events``: data ``{"alive": true|false, "role":
  "robot"|"coordinator", "key": KEY}``, robot = the robot id (None for the coordinator);
* each robot's ``info``: when its token appears, the info queryable is asked (up to
  :data:`INFO_ATTEMPTS` times, :data:`INFO_RETRY_S` apart, as an agent declares its
  token just before it has its info) and the reply is recorded on
  ``cs/<cluster>/robot/<id>/info``; a robot that never answers gets an ``"info"`` event
  ``{"ok": false, "attempts": N}``;
* ``"mode"`` events ``{"mode": NEW, "previous": OLD}`` when the status mode changes.

Time base: Unix time of this host when a sample arrived (metadata ``clock = "unix"``).

Threads: zenoh callbacks only stamp the arrival time and append a plain tuple (with the
zenoh key and payload objects, converted later) to a bounded deque (no zenoh call, no
lock, no file I/O there); the thread that called :func:`run` drains it in batches, writes
the file and issues the info queries; while recording, the GIL switch interval is
:data:`SWITCH_INTERVAL_S`, so the busy writer never keeps zenoh's thread waiting long (a
starved zenoh thread stops reading, and the router drops what it cannot send).  A full
queue drops the new sample and counts it per channel; the summary at exit says how many
samples were received, written, rejected and dropped, per channel, so nothing is lost
silently.  Samples the router drops before they reach this process (``state`` and
``status`` are best effort with congestion DROP) are not seen here: ``cluster record
--audit FILE.mcap`` finds them as ``seq`` gaps.

The recording stops on SIGINT, SIGTERM or SIGHUP (``stop``) or after ``--duration``; the
session and the file are always closed, so the file is a valid, finished MCAP file whichever
signal ended it (a stop before the router was reached writes no file and exits 0).

``cluster record --audit FILE.mcap [--json]`` reads a recording instead and reports the
``seq`` gaps per sender (:func:`audit`); exit status 0 without gaps, 1 with gaps, 2 (one
line) for a file that cannot be read.
"""

import collections
import logging
import os
import sys
import threading
import time

from protocol import codec

log = logging.getLogger(__name__)

#: how many times the info queryable of a robot is asked after its token appears
INFO_ATTEMPTS = 3
#: seconds between two info queries of the same robot
INFO_RETRY_S = 0.5
#: seconds one info query may take
INFO_TIMEOUT_S = 1.0
#: samples that may wait for the writer before new ones are dropped (and counted)
QUEUE_SAMPLES = 100000
#: items the writer handles between two yields of the GIL to zenoh's thread
WRITE_BATCH = 64
#: seconds the writer sleeps between two looks at an empty queue
PUMP_IDLE_S = 0.005
#: seconds a Python thread may hold the GIL while another waits for it, while recording
#: (Python's default is 0.005): zenoh's thread needs the GIL for every sample, and with 5 ms
#: turns the busy writer starves it - zenoh then stops reading the socket, the router's
#: transmit queue to this session fills and the router drops (measured at 300 robots x
#: 40 Hz: 10 % and 18 % lost with 5 ms, 0 with 0.5 ms; BENCHMARKS.md, "Recorder")
SWITCH_INTERVAL_S = 0.0005
#: ``--audit``: a seq this much above the previous one is a restarted sender, not a gap
#: (seqs are seeded from the wall clock in microseconds; the agents' bound on a command
#: seq jump is the same, docs/protocol.md)
RESTART_JUMP = 10**6
#: ``--audit``: gap ranges kept per stream in the report (the counts are always complete)
MAX_RANGES = 1000
#: ``--audit``: gap ranges shown per stream in the text report
SHOWN_RANGES = 5
#: seconds one connection attempt to the router may take (then it is retried)
CONNECT_TIMEOUT_S = 1.0

# queue item tags
_FRAME, _ALIVE, _INFO, _INFO_DONE = "frame", "alive", "info", "info_done"


def add_parser(sub, formatter, common_net):
    """Add the ``record`` subcommand to the argparse sub-parsers ``sub``; return it."""
    p = sub.add_parser(
        "record",
        formatter_class=formatter,
        help="record every key of a live cluster into an MCAP file (opens in Foxglove)",
        description="Subscribe to cs/NAME/** and the liveliness tokens of a running cluster "
        "and write everything into FILE.mcap (JSON messages with JSON schemas, "
        "one channel per key, Unix time base), until Ctrl-C/SIGTERM or "
        "--duration.  Robots' info replies and appear/disappear events are "
        "recorded too.  Prints messages per topic at the end.  Plot the file "
        "with `cluster plot FILE.mcap -o DIR`.",
    )
    p.add_argument("file", metavar="FILE.mcap", nargs="?", help="recording to write (overwritten)")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop this many seconds after the start, the wait for the router "
        "included (default: run until Ctrl-C)",
    )
    p.add_argument(
        "--audit",
        metavar="FILE.mcap",
        default=None,
        help="do not record: read the recording FILE.mcap and report the seq gaps per "
        "robot (state, truth), of the commands (one counter per coordinator for all "
        "robots) and of the status, with totals; a seq that goes back or jumps up by "
        "more than --restart-jump starts a new segment (a restarted sender), not a gap.  "
        "Exit status 0: no gaps, 1: gaps, 2: unreadable file (default: record)",
    )
    p.add_argument(
        "--restart-jump",
        type=int,
        default=RESTART_JUMP,
        metavar="N",
        help="with --audit: a seq more than N above the previous one is a restarted "
        "sender (seqs are seeded from the wall clock in microseconds; default %(default)s)",
    )
    p.add_argument(
        "--json", action="store_true", help="with --audit: print the report as one JSON object"
    )
    common_net(p, identity="record")
    return p


def classify_key(cluster, key):
    """Split a data key of cluster ``cluster`` into ``(robot_id, channel)``.

    ``cs/<cluster>/robot/<id>/<channel>`` gives ``(id, channel)``; ``cs/<cluster>/status``
    gives ``(None, "status")``; any other key gives ``(None, rest)`` where ``rest`` is
    the key after ``cs/<cluster>/`` (the whole key if it has another prefix), which the
    recorder then rejects as an unknown channel.
    """
    key = str(key)
    prefix = "cs/%s/" % cluster
    rest = key[len(prefix) :] if key.startswith(prefix) else key
    parts = rest.split("/")
    if len(parts) == 3 and parts[0] == "robot":
        return parts[1], parts[2]
    return None, rest


def alive_owner(cluster, key):
    """``(role, robot_id)`` of a liveliness key: ``("robot", id)`` for
    ``cs/<cluster>/robot/<id>/alive``, ``("coordinator", None)`` for
    ``cs/<cluster>/coordinator/alive``, ``(None, None)`` for anything else."""
    key = str(key)
    prefix = "cs/%s/" % cluster
    if not key.startswith(prefix):
        return None, None
    parts = key[len(prefix) :].split("/")
    if len(parts) == 3 and parts[0] == "robot" and parts[2] == "alive":
        return "robot", parts[1]
    if parts == ["coordinator", "alive"]:
        return "coordinator", None
    return None, None


class LiveRecorder:
    """The zenoh-free core of ``cluster record``: a queue in, an McapRecorder out.

    ``recorder`` is a :class:`protocol.recording.McapRecorder` (or anything with its
    ``frame``/``event`` methods); ``query_info(robot_id)`` starts an info query whose
    replies come back through :meth:`on_info_reply` and :meth:`on_info_done` (called on
    any thread); ``clock()`` gives the arrival time in seconds (Unix time live);
    ``maxsize`` how many items may wait for the writer.

    The ``on_*`` methods are safe to call from zenoh callbacks: they only append a tuple to
    a deque (no lock, no wake-up; a key or payload object is converted to str/bytes on
    the writer's thread).  When ``maxsize`` items wait, a new one is dropped and counted
    in :attr:`dropped_by_channel` (channel -> count), never silently.  :meth:`pump` (one
    thread) writes what is queued in batches and issues queries; :attr:`handled_by_channel`
    counts the frames it handed to the recorder and :attr:`written_by_channel` those the
    recorder wrote as messages (the rest were rejected), per channel.
    """

    def __init__(self, recorder, cluster, query_info, clock=time.time, maxsize=QUEUE_SAMPLES):
        self.recorder = recorder
        self.cluster = cluster
        self._query_info = query_info
        self._clock = clock
        self._maxsize = maxsize
        self._queue = collections.deque()
        self._drop_lock = threading.Lock()  # only taken on the (rare) drop path
        self.dropped_by_channel = {}  # channel -> samples lost because the queue was full
        self.handled_by_channel = {}  # channel -> frames handed to the recorder
        self.written_by_channel = {}  # channel -> frames written as messages
        self.callback_errors = 0
        self.present = set()  # robot ids whose token is up
        self._attempts = {}  # robot id -> info queries started since it appeared
        self._answered = set()  # robot ids whose info was recorded since they appeared
        self._retry_at = {}  # robot id -> clock time of the next info query
        self._mode = None

    @property
    def dropped(self):
        """Items dropped because the queue was full (int, all channels)."""
        return sum(self.dropped_by_channel.values())

    # -- called on zenoh's threads ---------------------------------------------------
    def _put(self, item):
        queue = self._queue
        if len(queue) < self._maxsize:
            queue.append(item)
            return
        tag, _, key, _ = item
        if tag == _FRAME:
            channel = classify_key(self.cluster, key)[1]
        elif tag == _ALIVE:
            channel = "alive"
        else:
            channel = "info"
        with self._drop_lock:
            self.dropped_by_channel[channel] = self.dropped_by_channel.get(channel, 0) + 1

    def on_sample(self, key, payload):
        """A data sample arrived: ``key`` a str (or a zenoh key expression), ``payload``
        bytes (or anything with ``to_bytes()``, e.g. ``zenoh.ZBytes``)."""
        self._put((_FRAME, self._clock(), key, payload))

    def on_alive(self, key, alive):
        """A liveliness token ``key`` appeared (``alive`` True) or disappeared."""
        self._put((_ALIVE, self._clock(), str(key), bool(alive)))

    def on_info_reply(self, robot_id, payload):
        """An info query of ``robot_id`` got the reply ``payload`` (bytes)."""
        self._put((_INFO, self._clock(), robot_id, payload))

    def on_info_done(self, robot_id):
        """An info query of ``robot_id`` has ended (after its replies, or none)."""
        self._put((_INFO_DONE, self._clock(), robot_id, None))

    # -- called on the writer thread -------------------------------------------------
    def pump(self, timeout_s=0.05):
        """Write everything queued (sleeping up to ``timeout_s`` s, in short steps, while
        nothing is) and start due info queries; return the number of items handled."""
        if timeout_s > 0:
            until = time.monotonic() + timeout_s
            while not self._queue:
                left = until - time.monotonic()
                if left <= 0:
                    break
                time.sleep(min(left, PUMP_IDLE_S))
        handled = self.drain()
        self._start_due_queries()
        return handled

    def drain(self):
        """Write everything queued without starting queries; return how many items.

        Between batches of :data:`WRITE_BATCH` items the GIL is given up (``sleep(0)``) so
        zenoh's thread can deliver the samples that arrive meanwhile."""
        popleft = self._queue.popleft
        handled = 0
        while True:
            for _ in range(WRITE_BATCH):
                try:
                    item = popleft()
                except IndexError:
                    return handled
                self._handle(item)
                handled += 1
            time.sleep(0)

    def _handle(self, item):
        tag, t_s, key, payload = item
        if tag == _FRAME:
            try:
                key = str(key)
                if not isinstance(payload, (bytes, bytearray, memoryview)):
                    payload = payload.to_bytes()
            except Exception:  # noqa: BLE001 - a sample zenoh could not give us: counted
                self.callback_errors += 1
                return
            robot_id, channel = classify_key(self.cluster, key)
            self.handled_by_channel[channel] = self.handled_by_channel.get(channel, 0) + 1
            if self.recorder.frame(t_s, robot_id, channel, payload):
                self.written_by_channel[channel] = self.written_by_channel.get(channel, 0) + 1
                if channel == "status":
                    self._note_mode(t_s, payload)
        elif tag == _ALIVE:
            self._alive(t_s, key, payload)
        elif tag == _INFO:
            if self.recorder.frame(t_s, key, "info", payload):
                self._answered.add(key)
        elif tag == _INFO_DONE:
            self._info_done(t_s, key)

    def _note_mode(self, t_s, payload):
        mode = codec.decode(payload, expected_kind="status").mode  # recorded: it decodes
        if mode != self._mode:
            self.recorder.event(t_s, "mode", {"mode": mode, "previous": self._mode})
            self._mode = mode

    def _alive(self, t_s, key, alive):
        role, robot_id = alive_owner(self.cluster, key)
        if role is None:
            log.debug("ignoring liveliness key %s", key)
            return
        try:
            self.recorder.event(
                t_s, "alive", {"alive": alive, "role": role, "key": key}, robot_id=robot_id
            )
        except ValueError as exc:  # an invalid robot id in the key
            log.warning("liveliness key %s not recorded: %s", key, exc)
            return
        if role != "robot":
            return
        if alive:
            self.present.add(robot_id)
            self._attempts[robot_id] = 0
            self._answered.discard(robot_id)
            self._retry_at[robot_id] = t_s  # query now
        else:
            self.present.discard(robot_id)
            self._retry_at.pop(robot_id, None)

    def _info_done(self, t_s, robot_id):
        if robot_id in self._answered or robot_id not in self.present:
            return
        if self._attempts.get(robot_id, 0) < INFO_ATTEMPTS:
            self._retry_at[robot_id] = t_s + INFO_RETRY_S
            return
        log.warning(
            "robot %s did not answer its info query (%d attempts)",
            robot_id,
            self._attempts.get(robot_id, 0),
        )
        self.recorder.event(
            t_s, "info", {"ok": False, "attempts": self._attempts[robot_id]}, robot_id=robot_id
        )

    def _start_due_queries(self):
        if not self._retry_at:
            return
        now_s = self._clock()
        for robot_id, due_s in sorted(self._retry_at.items()):
            if due_s > now_s:
                continue
            del self._retry_at[robot_id]
            self._attempts[robot_id] = self._attempts.get(robot_id, 0) + 1
            try:
                self._query_info(robot_id)
            except Exception as exc:  # noqa: BLE001 - a failed query is retried, never fatal
                log.warning("info query of %s failed: %s", robot_id, exc)
                self._info_done(now_s, robot_id)


def _by_channel(counts):
    return ", ".join("%s %d" % kv for kv in sorted(counts.items()))


def sample_counts(live):
    """The sample bookkeeping of ``live`` (a :class:`LiveRecorder`) as a dict:
    ``received`` (frames the subscriber was given: written + rejected + dropped),
    ``written``, ``rejected``, ``dropped`` (ints) and ``written_by_channel``,
    ``dropped_by_channel`` (channel -> int).  Callback errors are counted apart."""
    handled = sum(live.handled_by_channel.values())
    written = sum(live.written_by_channel.values())
    frames_dropped = {
        k: v for k, v in live.dropped_by_channel.items() if k not in ("alive", "info")
    }
    dropped = sum(frames_dropped.values())
    return {
        "received": handled + dropped,
        "written": written,
        "rejected": handled - written,
        "dropped": dropped,
        "written_by_channel": dict(live.written_by_channel),
        "dropped_by_channel": frames_dropped,
    }


def summary_lines(recorder, live, path, elapsed_s):
    """The end-of-recording summary (list of str) of ``recorder`` (an McapRecorder with
    its ``topics``/``messages``/``events``/``rejected`` counters) and ``live`` (a
    :class:`LiveRecorder`, or None), for ``path`` after ``elapsed_s`` seconds.

    With ``live`` a line ``samples: R received, W written, J rejected, D dropped`` follows
    the topics (then ``written by channel: ...``), and, if any were dropped, ``dropped
    (writer too slow): D (CHANNEL N, ...)``."""
    rejected = sum(recorder.rejected.values())
    lines = [
        "recorded %s: %d messages, %d events, %d rejected in %.1f s"
        % (path, recorder.messages, recorder.events, rejected, elapsed_s)
    ]
    width = max([len(t) for t in recorder.topics] + [10])
    for topic in sorted(recorder.topics):
        lines.append("  %-*s %7d" % (width, topic, recorder.topics[topic]))
    if live is not None:
        counts = sample_counts(live)
        lines.append(
            "  samples: %(received)d received, %(written)d written, %(rejected)d rejected, "
            "%(dropped)d dropped" % counts
        )
        lines.append("  written by channel: " + (_by_channel(counts["written_by_channel"]) or "-"))
    if rejected:
        lines.append("  rejected: " + _by_channel(recorder.rejected))
    if live is not None and live.dropped:
        lines.append(
            "  dropped (writer too slow): %d (%s)"
            % (live.dropped, _by_channel(live.dropped_by_channel))
        )
    if live is not None and live.callback_errors:
        lines.append("  samples lost to callback errors: %d" % live.callback_errors)
    return lines


def _open_session(router, deadline_s, stop, zenoh_extra=None):
    """Open a zenoh client session to ``router``, retrying until ``stop()`` or the
    monotonic ``deadline_s`` (None: none); return it or None if stopped first.
    ``zenoh_extra`` further settings (a TLS identity)."""
    from clusterspace.toolsession import open_tool_session
    from protocol.errors import LinkError
    from protocol.zenoh_link import ConnectCancelled

    warned = False
    while True:
        try:
            return open_tool_session(router, zenoh_extra, int(CONNECT_TIMEOUT_S * 1000), stop=stop)
        except ConnectCancelled:
            return None
        except LinkError as exc:
            if stop() or (deadline_s is not None and time.monotonic() >= deadline_s):
                raise LinkError("cannot reach the zenoh router %s: %s" % (router, exc)) from exc
            if not warned:
                log.warning("waiting for the zenoh router %s ...", router)
                warned = True
        if stop():
            return None


def run(args, stop):
    """Run ``cluster record`` for the parsed ``args`` until ``stop()`` or ``--duration``;
    print the summary and return the exit code (0).  With ``--audit``: audit that file
    instead (:func:`run_audit`)."""
    from protocol.errors import ConfigError

    if getattr(args, "audit", None) is not None:
        if args.file is not None:
            raise ConfigError("--audit: give either FILE.mcap to record or --audit FILE.mcap")
        return run_audit(args)
    if args.file is None:
        raise ConfigError("FILE.mcap: missing (the recording to write; or --audit FILE.mcap)")
    import zenoh

    from clusterspace.toolsession import tool_stdout, tool_target
    from protocol import keys
    from protocol.errors import LinkError
    from protocol.recording import McapRecorder
    from protocol.zenoh_link import zenoh_error_text

    # before the session exists: zenoh's Rust logger writes to fd 1, which would otherwise
    # mix its lines into the summary (seen: an ERROR line as the TLS router went away)
    out = tool_stdout()
    target = tool_target(args)
    router, extra, cluster = target.router, target.zenoh_extra, target.cluster
    if args.duration is not None and not args.duration > 0:
        raise ConfigError("--duration: must be > 0 s, got %r" % (args.duration,))
    start_s = time.monotonic()
    deadline_s = None if args.duration is None else start_s + args.duration
    session = _open_session(router, deadline_s, stop, extra)
    if session is None:
        return 0
    recorder = live = None
    subscribers = []
    switch_interval_s = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        try:
            recorder = McapRecorder(args.file, cluster=cluster, time_base="unix")
        except OSError as exc:
            raise ConfigError("cannot write %s: %s" % (args.file, exc)) from exc

        def query_info(robot_id):
            handler = zenoh.handlers.Callback(
                lambda reply: _on_reply(live, robot_id, reply), lambda: live.on_info_done(robot_id)
            )
            session.get(keys.info_key(cluster, robot_id), handler, timeout=INFO_TIMEOUT_S)

        live = LiveRecorder(recorder, cluster, query_info)

        def on_sample(sample):
            try:
                live.on_sample(sample.key_expr, sample.payload)
            except Exception:  # noqa: BLE001 - a callback must never raise into zenoh
                live.callback_errors += 1

        def on_alive(sample):
            try:
                live.on_alive(sample.key_expr, sample.kind == zenoh.SampleKind.PUT)
            except Exception:  # noqa: BLE001
                live.callback_errors += 1

        try:
            liveliness = session.liveliness()
            subscribers.extend(
                [  # kept referenced until the session closes
                    session.declare_subscriber(keys.cluster_prefix(cluster) + "/**", on_sample),
                    liveliness.declare_subscriber(
                        keys.robot_wildcard(cluster, "alive"), on_alive, history=True
                    ),
                    liveliness.declare_subscriber(
                        keys.coordinator_alive_key(cluster), on_alive, history=True
                    ),
                ]
            )
        except zenoh.ZError as exc:
            raise LinkError(
                "subscribing to cluster %s: %s" % (cluster, zenoh_error_text(exc))
            ) from exc
        log.info("recording cluster %s from %s into %s", cluster, router, args.file)
        while not stop():
            if deadline_s is not None and time.monotonic() >= deadline_s:
                break
            live.pump(0.05)
    finally:
        sys.setswitchinterval(switch_interval_s)
        try:
            session.close()  # no callback runs after this
        except Exception as exc:  # noqa: BLE001 - closing must never raise
            log.debug("closing the zenoh session: %s", exc)
        if recorder is not None:
            try:
                if live is not None:
                    live.drain()
            finally:
                recorder.close()
    for line in summary_lines(recorder, live, args.file, time.monotonic() - start_s):
        print(line, file=out)
    out.flush()
    counts = sample_counts(live)
    log.info(
        "wrote %(written)d samples (%(received)d received, %(rejected)d rejected, "
        "%(dropped)d dropped)" % counts
    )
    if live.dropped or live.callback_errors:
        log.warning(
            "samples lost in this recorder: %d dropped (%s), %d callback errors",
            live.dropped,
            _by_channel(live.dropped_by_channel) or "-",
            live.callback_errors,
        )
    return 0


def _on_reply(live, robot_id, reply):
    """Info reply callback (zenoh thread): queue the payload of an ok reply."""
    try:
        ok = reply.ok
        if ok is not None:
            live.on_info_reply(robot_id, ok.payload.to_bytes())
    except Exception:  # noqa: BLE001 - a callback must never raise into zenoh
        live.callback_errors += 1


# ------------------------------------------------------------------------------ audit


class _Stream:
    """The seq bookkeeping of one sender's frames of one channel (see :func:`audit`)."""

    def __init__(self, channel, robot):
        self.channel = channel
        self.robot = robot
        self.received = 0
        self.duplicates = 0
        self.missing = 0
        self.gaps = 0
        self.largest_gap = 0
        self.ranges = []  # [first_missing, last_missing], at most MAX_RANGES
        self.segments = []  # [first_seq, last_seq, received, missing, why it started]
        self._epoch = None

    def add(self, seq, restart_jump, epoch=None):
        """One frame with ``seq`` (int) of this stream, in arrival order; ``epoch`` the
        sender incarnation the frame names, if it names one (commands)."""
        self.received += 1
        seg = self.segments[-1] if self.segments else None
        why = None
        if seg is None:
            why = "start"
        elif epoch is not None and self._epoch is not None and epoch != self._epoch:
            why = "epoch"
        elif seq < seg[1]:
            why = "back"
        elif seq - seg[1] > restart_jump:
            why = "jump"
        self._epoch = epoch
        if why is not None:
            self.segments.append([seq, seq, 1, 0, why])
            return
        if seq == seg[1]:
            self.duplicates += 1
            seg[2] += 1
            return
        gap = seq - seg[1] - 1
        if gap > 0:
            self.missing += gap
            self.gaps += 1
            seg[3] += gap
            self.largest_gap = max(self.largest_gap, gap)
            if len(self.ranges) < MAX_RANGES:
                self.ranges.append([seg[1] + 1, seq - 1])
        seg[1] = seq
        seg[2] += 1

    def report(self):
        """This stream as a JSON-ready dict."""
        return {
            "channel": self.channel,
            "robot": self.robot,
            "received": self.received,
            "missing": self.missing,
            "gaps": self.gaps,
            "largest_gap": self.largest_gap,
            "ranges": self.ranges,
            "ranges_truncated": self.gaps > len(self.ranges),
            "duplicates": self.duplicates,
            "restarts": max(0, len(self.segments) - 1),
            "segments": [
                {"first": a, "last": b, "received": n, "missing": m, "start": why}
                for a, b, n, m, why in self.segments
            ],
        }


#: channels audited, in report order; ``cmd`` is one stream for all robots
AUDITED = ("state", "truth", "cmd", "status")


def audit(records, restart_jump=RESTART_JUMP):
    """Find the ``seq`` gaps of a recording.

    ``records`` an iterable of :class:`protocol.recording.RecordedMessage` in arrival
    (log time) order; ``restart_jump`` (int >= 1) the jump up beyond which a seq starts a
    new segment.  Streams: each robot's ``state`` and ``truth`` (that robot's own
    counter), ``cmd`` (robot ``"*"``: one coordinator counter numbers its commands to all
    robots, so they are audited together; a new ``epoch`` starts a new segment) and
    ``status``.  Within a segment every seq from its first one on is expected once; a seq
    equal to the previous one is a duplicate, one lower than it (a restarted sender) or
    more than ``restart_jump`` above it (a sender seeded anew from the wall clock) starts
    a new segment.  Returns a JSON-ready dict: ``ok`` (no gaps), ``restart_jump``,
    ``totals`` (received, missing, gaps, largest_gap, restarts, duplicates, streams,
    streams_with_gaps), ``by_channel`` (channel -> received, missing, gaps) and
    ``streams`` (list of per-stream dicts: channel, robot, received, missing, gaps,
    largest_gap, ranges ``[first, last]`` of the missing seqs (at most
    :data:`MAX_RANGES`), ranges_truncated, duplicates, restarts, segments).
    """
    streams = {}
    for rec in records:
        if rec.kind not in ("state", "cmd", "status"):
            continue
        channel = rec.topic.rsplit("/", 1)[-1]
        if channel not in AUDITED:
            continue
        seq = rec.data.get("seq")
        if isinstance(seq, bool) or not isinstance(seq, int):
            continue
        robot = None if channel == "status" else ("*" if channel == "cmd" else rec.robot_id)
        stream = streams.get((channel, robot))
        if stream is None:
            stream = streams[(channel, robot)] = _Stream(channel, robot)
        epoch = rec.data.get("epoch") if channel == "cmd" else None
        stream.add(seq, restart_jump, epoch if epoch != -1 else None)
    ordered = sorted(streams.values(), key=lambda st: (AUDITED.index(st.channel), st.robot or ""))
    reports = [st.report() for st in ordered]
    by_channel = {}
    for r in reports:
        c = by_channel.setdefault(r["channel"], {"received": 0, "missing": 0, "gaps": 0})
        for k in c:
            c[k] += r[k]
    totals = {
        k: sum(r[k] for r in reports)
        for k in ("received", "missing", "gaps", "restarts", "duplicates")
    }
    totals["largest_gap"] = max([r["largest_gap"] for r in reports] + [0])
    totals["streams"] = len(reports)
    totals["streams_with_gaps"] = sum(1 for r in reports if r["gaps"])
    return {
        "ok": totals["gaps"] == 0,
        "restart_jump": restart_jump,
        "totals": totals,
        "by_channel": by_channel,
        "streams": reports,
    }


def audit_lines(report, path):
    """The text form (list of str) of the :func:`audit` ``report`` of ``path``."""
    t = report["totals"]
    share = 100.0 * t["missing"] / (t["received"] + t["missing"]) if t["received"] else 0.0
    lines = [
        "audit %s: %s: %d missing of %d expected (%.3f %%) in %d gaps (largest %d), "
        "%d of %d streams with gaps, %d restarts, %d duplicates"
        % (
            path,
            "no gaps" if report["ok"] else "GAPS",
            t["missing"],
            t["received"] + t["missing"],
            share,
            t["gaps"],
            t["largest_gap"],
            t["streams_with_gaps"],
            t["streams"],
            t["restarts"],
            t["duplicates"],
        )
    ]
    for r in report["streams"]:
        name = r["channel"] if r["robot"] is None else "%s %s" % (r["channel"], r["robot"])
        text = "  %-16s %7d received, %d missing" % (name, r["received"], r["missing"])
        if r["gaps"]:
            shown = ", ".join(
                "%d" % a if a == b else "%d-%d" % (a, b) for a, b in r["ranges"][:SHOWN_RANGES]
            )
            more = ", ..." if r["gaps"] > SHOWN_RANGES else ""
            text += " in %d gaps (largest %d): %s%s" % (r["gaps"], r["largest_gap"], shown, more)
        if r["restarts"]:
            text += "; %d restarts" % r["restarts"]
        if r["duplicates"]:
            text += "; %d duplicates" % r["duplicates"]
        lines.append(text)
    for channel, c in report["by_channel"].items():
        lines.append(
            "  total %-10s %7d received, %d missing in %d gaps"
            % (channel, c["received"], c["missing"], c["gaps"])
        )
    return lines


def audited_records(path):
    """The records of the audited channels (:data:`AUDITED`) of the MCAP recording
    ``path``, one at a time in log-time order, as
    :class:`protocol.recording.RecordedMessage`; a recording of any length is read in
    constant memory.  A file that cannot be opened raises OSError; one that is not a
    complete MCAP recording of JSON messages raises DecodeError naming the file (checked
    before the first record, as :func:`protocol.recording.read_recording` does)."""
    import json

    from mcap.reader import make_reader

    from protocol.errors import DecodeError
    from protocol.recording import RecordedMessage, read_metadata

    read_metadata(path)  # a complete, readable recording, or the error of read_recording
    with open(path, "rb") as stream:
        try:
            reader = make_reader(stream)
            channels = reader.get_summary().channels.values()
            topics = [c.topic for c in channels if c.topic.rsplit("/", 1)[-1] in AUDITED]
            messages = reader.iter_messages(topics=topics, log_time_order=True)
            for _, channel, message in messages:
                data = json.loads(message.data.decode("utf-8"))
                if not isinstance(data, dict):
                    raise DecodeError("topic %r: message is not a JSON object" % channel.topic)
                yield RecordedMessage(
                    t_s=message.log_time / 1e9,
                    topic=channel.topic,
                    kind=str(data.get("kind")),
                    robot_id=channel.metadata.get("robot"),
                    data=data,
                )
        except OSError:
            raise
        except Exception as exc:  # mcap, struct, json, zstd ... errors: a damaged file
            if isinstance(exc, DecodeError):
                detail = str(exc)
            else:
                detail = "%s: %s" % (type(exc).__name__, exc)
            raise DecodeError("%s: not a readable MCAP recording (%s)" % (path, detail)) from exc


def run_audit(args):
    """``cluster record --audit FILE.mcap [--json]``: print the audit; return 0 (no gaps)
    or 1 (gaps).  An unreadable or damaged file raises ConfigError/DecodeError (one line,
    exit status 2)."""
    import json

    from protocol.errors import ConfigError

    if args.restart_jump < 1:
        raise ConfigError("--restart-jump: must be >= 1, got %d" % args.restart_jump)
    try:
        report = audit(audited_records(args.audit), args.restart_jump)
    except OSError as exc:
        raise ConfigError(
            "--audit: cannot read %s: %s" % (args.audit, exc.strerror or exc)
        ) from exc
    report["file"] = str(args.audit)
    text = [json.dumps(report, sort_keys=True)] if args.json else audit_lines(report, args.audit)
    try:
        for line in text:
            print(line)
        sys.stdout.flush()
    except BrokenPipeError:  # `... | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0 if report["ok"] else 1
