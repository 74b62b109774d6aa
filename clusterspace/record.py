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

Threads: zenoh callbacks only stamp the arrival time and put a plain tuple on a bounded
queue (no zenoh call, no file I/O there); the thread that called :func:`run` drains it,
writes the file and issues the info queries.  The recording stops on SIGINT, SIGTERM or
SIGHUP (``stop``) or after ``--duration``; the session and the file are always closed, so
the file is a valid, finished MCAP file whichever signal ended it (a stop before the router
was reached writes no file and exits 0).
"""

import logging
import queue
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
    p.add_argument("file", metavar="FILE.mcap", help="recording to write (overwritten)")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop this many seconds after the start, the wait for the router "
        "included (default: run until Ctrl-C)",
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
    any thread); ``clock()`` gives the arrival time in seconds (Unix time live).

    The ``on_*`` methods are safe to call from zenoh callbacks: they only put tuples on
    the queue.  :meth:`pump` (one thread) writes what is queued and issues queries.
    """

    def __init__(self, recorder, cluster, query_info, clock=time.time, maxsize=QUEUE_SAMPLES):
        self.recorder = recorder
        self.cluster = cluster
        self._query_info = query_info
        self._clock = clock
        self._queue = queue.Queue(maxsize=maxsize)
        self.dropped = 0  # samples lost because the queue was full
        self.callback_errors = 0
        self.present = set()  # robot ids whose token is up
        self._attempts = {}  # robot id -> info queries started since it appeared
        self._answered = set()  # robot ids whose info was recorded since they appeared
        self._retry_at = {}  # robot id -> clock time of the next info query
        self._mode = None

    # -- called on zenoh's threads ---------------------------------------------------
    def _put(self, item):
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def on_sample(self, key, payload):
        """A data sample (``key`` str, ``payload`` bytes) arrived."""
        self._put((_FRAME, self._clock(), str(key), payload))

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
        """Write everything queued, waiting up to ``timeout_s`` (s) for the first item,
        and start due info queries; return the number of items handled."""
        handled = 0
        try:
            item = self._queue.get(timeout=timeout_s) if timeout_s > 0 else self._queue.get_nowait()
        except queue.Empty:
            item = None
        while item is not None:
            self._handle(item)
            handled += 1
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                item = None
        self._start_due_queries()
        return handled

    def drain(self):
        """Write everything still queued without starting queries; return how many."""
        handled = 0
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return handled
            self._handle(item)
            handled += 1

    def _handle(self, item):
        tag, t_s, key, payload = item
        if tag == _FRAME:
            robot_id, channel = classify_key(self.cluster, key)
            if self.recorder.frame(t_s, robot_id, channel, payload) and channel == "status":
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


def summary_lines(recorder, live, path, elapsed_s):
    """The end-of-recording summary (list of str) of ``recorder`` (an McapRecorder with
    its ``topics``/``messages``/``events``/``rejected`` counters) and ``live`` (a
    :class:`LiveRecorder`, or None), for ``path`` after ``elapsed_s`` seconds."""
    rejected = sum(recorder.rejected.values())
    lines = [
        "recorded %s: %d messages, %d events, %d rejected in %.1f s"
        % (path, recorder.messages, recorder.events, rejected, elapsed_s)
    ]
    width = max([len(t) for t in recorder.topics] + [10])
    for topic in sorted(recorder.topics):
        lines.append("  %-*s %7d" % (width, topic, recorder.topics[topic]))
    if rejected:
        lines.append(
            "  rejected: " + ", ".join("%s %d" % kv for kv in sorted(recorder.rejected.items()))
        )
    if live is not None and live.dropped:
        lines.append("  dropped (writer too slow): %d" % live.dropped)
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
    print the summary and return the exit code (0)."""
    import zenoh

    from clusterspace.toolsession import tool_stdout, tool_target
    from protocol import keys
    from protocol.errors import ConfigError, LinkError
    from protocol.recording import McapRecorder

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
                live.on_sample(sample.key_expr, sample.payload.to_bytes())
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
            raise LinkError("subscribing to cluster %s: %s" % (cluster, exc)) from exc
        log.info("recording cluster %s from %s into %s", cluster, router, args.file)
        while not stop():
            if deadline_s is not None and time.monotonic() >= deadline_s:
                break
            live.pump(0.05)
    finally:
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
    return 0


def _on_reply(live, robot_id, reply):
    """Info reply callback (zenoh thread): queue the payload of an ok reply."""
    try:
        ok = reply.ok
        if ok is not None:
            live.on_info_reply(robot_id, ok.payload.to_bytes())
    except Exception:  # noqa: BLE001 - a callback must never raise into zenoh
        live.callback_errors += 1
