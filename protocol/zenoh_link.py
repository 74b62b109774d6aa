"""Zenoh implementations of the link seam (host side only: zenoh has no EV3 build).

Every session is a zenoh *client* with static ``connect/endpoints`` and multicast
scouting off; the router is the only peer it needs.  QoS, as in docs/architecture.md §7: one
:class:`ChannelQos` per channel in :data:`QOS`, the only place a publisher's reliability,
congestion control, priority and express flag are written (the links, the tools and the
benchmarks take theirs from it; ``docs/protocol.md`` shows the same table):

* ``state``/``truth``/``status``: best effort, congestion DROP - newest wins, old samples
  are worthless; ``state`` at REAL_TIME priority and express (no batching);
* ``cmd``: reliable, congestion BLOCK, express, REAL_TIME priority;
* ``fault``: reliable, congestion BLOCK (a tool's fault must not be dropped on the way);
* ``info`` (query/reply) and presence have no publisher, hence no entry;
* presence: liveliness tokens ``cs/<cluster>/robot/<id>/alive`` and
  ``cs/<cluster>/coordinator/alive``; agents announce a short transport lease
  (default 1000 ms) so a frozen agent is noticed in about a second.

Reconnection (``docs/resilience.md``, "Real link faults"): a client whose connection to
the router is lost (a cut link, a router killed) retries at once and then every
:data:`RECONNECT_PERIOD_INIT_MS`, growing by :data:`RECONNECT_PERIOD_INCREASE_FACTOR` up
to :data:`RECONNECT_PERIOD_MAX_MS` (zenoh's own default, 1 s growing to 4 s, left a
client up to 4 s behind a link that was already back); :func:`make_config` writes these
into every session (``connect/retry``), and the same for the keep-alives
(:data:`KEEP_ALIVES_PER_LEASE`).  Nothing is re-declared by our code: zenoh keeps a
session's declarations (subscribers, queryables, liveliness tokens and liveliness
subscribers) and sends them again to the router on every new connection, and the router
sends a liveliness subscriber the tokens alive then; a lost connection withdraws the
tokens it carried (the coordinator sees the robot leave, then come back).
``tests/integration/test_link_faults.py`` proves it with a TCP proxy between one agent and
the router (blackhole, cut) and with the router killed and restarted.

Security: both links take ``zenoh_extra``, further settings for :func:`make_config`; a
secure cluster passes the mutual-TLS settings of the process's identity there
(``clusterspace.certs.client_tls_settings``), and the router enforces the ACL
(``docs/security.md``); this module itself knows nothing of certificates.

Zenoh callbacks run on zenoh's threads: they only append ``(channel, payload)`` to a
bounded deque that the owning loop drains in ``receive``; no zenoh call is made from
a callback (except answering a query at once: an agent's ``info``, a formation request
refused because too many wait).  Zenoh errors are mapped to
:class:`~protocol.errors.LinkError`.

Formation requests (``cs/<cluster>/formation``): the coordinator link's queryable keeps
each ``zenoh.Query`` (with its payload) until the coordinator's loop answers it through
the reply function of :meth:`ZenohCoordinatorLink.formation_requests`; the reply is sent
and the query dropped there (``Query.drop``: zenoh-python finalizes a query, which ends
the requester's ``get``, only when every reference to it is dropped, and the Python
object may outlive the callback).  A tool asks with :func:`request_formation`.
"""

import collections
import json
import logging
import threading
import time
from dataclasses import dataclass

import zenoh

from protocol import defaults, keys
from protocol.errors import LinkError
from protocol.link import CMD, FAULT, INFO, STATE, STATUS, TRUTH, AgentLink, CoordinatorLink
from protocol.native_log import strip_rust_path

log = logging.getLogger(__name__)


def zenoh_error_text(exc):
    """The message of zenoh error ``exc`` (a ``zenoh.ZError``, or any exception) for a
    LinkError or a log line: its text without the Rust source locations zenoh ends it with
    (``... Timeout! at /root/.cargo/.../orchestrator.rs:388.`` -> ``... Timeout!``)."""
    return strip_rust_path(str(exc))


#: frames kept per link before the oldest are dropped (a loop that stalls must not
#: grow memory without bound)
INBOX_FRAMES = 4096

#: formation requests a coordinator link holds for its loop; one more is refused at once
#: (an error reply), never queued
FORMATION_PENDING = 16


@dataclass(frozen=True)
class ChannelQos:
    """The QoS of one channel's publishers.

    ``reliability`` ``"reliable"`` or ``"best_effort"``; ``congestion_control`` ``"block"``
    (the publisher waits for room) or ``"drop"`` (the sample is dropped); ``priority`` a
    ``zenoh.Priority`` name in lower case (``"real_time"``, ``"data"``, ...); ``express``
    True to send at once, never batched.  Raises ValueError for an unknown value.
    """

    reliability: str
    congestion_control: str
    priority: str
    express: bool

    def __post_init__(self):
        for name, enum in (
            ("reliability", zenoh.Reliability),
            ("congestion_control", zenoh.CongestionControl),
            ("priority", zenoh.Priority),
        ):
            value = getattr(self, name)
            if not (isinstance(value, str) and value.islower() and hasattr(enum, value.upper())):
                raise ValueError("ChannelQos.%s: unknown value %r" % (name, value))
        if not isinstance(self.express, bool):
            raise ValueError("ChannelQos.express must be a bool, got %r" % (self.express,))

    def publisher_options(self):
        """Keyword arguments of ``Session.declare_publisher`` for these settings."""
        return dict(
            self.put_options(), reliability=getattr(zenoh.Reliability, self.reliability.upper())
        )

    def put_options(self):
        """Keyword arguments of ``Session.put`` (which takes no reliability) for these
        settings."""
        return {
            "congestion_control": getattr(zenoh.CongestionControl, self.congestion_control.upper()),
            "priority": getattr(zenoh.Priority, self.priority.upper()),
            "express": self.express,
        }


#: channel -> the QoS of its publishers (``docs/protocol.md``, "QoS per channel")
QOS = {
    STATE: ChannelQos("best_effort", "drop", "real_time", express=True),
    TRUTH: ChannelQos("best_effort", "drop", "data", express=True),
    STATUS: ChannelQos("best_effort", "drop", "data", express=False),
    CMD: ChannelQos("reliable", "block", "real_time", express=True),
    FAULT: ChannelQos("reliable", "block", "data", express=False),
}


def declare_publisher(session, key, channel):
    """Declare a publisher of ``channel`` (a key of :data:`QOS`) on ``key`` of the zenoh
    ``session`` with that channel's QoS; return it (zenoh errors propagate)."""
    return session.declare_publisher(key, **QOS[channel].publisher_options())


_log_init = threading.Lock()
_log_done: list[bool] = []


def init_logging():
    """Route zenoh's own (Rust) logging from ``RUST_LOG`` or at error level, once."""
    with _log_init:
        if not _log_done:
            zenoh.init_log_from_env_or("error")
            _log_done.append(True)


#: transport lease an agent announces, ms: the router drops a silent (frozen, blackholed)
#: agent's session, and with it the robot's liveliness token, this long after its last
#: frame.  1 s: a frozen robot is noticed in about a second (the coordinator sees its
#: states go stale already after ``state_timeout_s``), while a loaded machine or a Wi-Fi
#: hiccup of a few hundred ms does not drop the session.
AGENT_LEASE_MS = 1000

#: keep-alive frames a session sends per lease while it has nothing else to send (zenoh's
#: ``transport/link/tx/keep_alive``, a divisor of the lease): 4, zenoh's default, written
#: here so the detection time above does not change under us: 250 ms apart for an agent,
#: so three may be lost before its lease runs out.
KEEP_ALIVES_PER_LEASE = 4

#: first wait before trying the router again after a failed connection, ms
#: (``connect/retry/period_init_ms``; zenoh's default 1000).  A lost connection is retried
#: at once; 100 ms is the shortest that still lets a refused loopback connect cost nothing.
RECONNECT_PERIOD_INIT_MS = 100

#: the longest wait between two attempts, ms (``connect/retry/period_max_ms``; zenoh's
#: default 4000, which left a client up to 4 s behind a link or router that was already
#: back).  500 ms bounds the part of the recovery spent waiting for the next attempt,
#: so that a cluster is back within 1.5 s of its link returning (2.5 s of a restarted
#: router listening) with room for the handshake, the re-declarations and a loaded
#: machine; two TCP connects a second per process while the router is away is nothing.
RECONNECT_PERIOD_MAX_MS = 500

#: factor between two successive waits (``connect/retry/period_increase_factor``;
#: zenoh's default 2): 100, 200, 400, then 500 ms.
RECONNECT_PERIOD_INCREASE_FACTOR = 2.0


def session_settings():
    """The reconnection and keep-alive settings every session gets, client, peer or router
    alike (a router uses the retry only for its ``connect`` endpoints, e.g. another
    router): a list of ``(zenoh config path, value)``, values ready to be JSON-encoded.
    ``connect/retry`` is written as one object: zenoh refuses a path below a setting that
    is unset (``connect/retry/period_init_ms`` alone is an unknown key)."""
    return [
        (
            "connect/retry",
            {
                "period_init_ms": RECONNECT_PERIOD_INIT_MS,
                "period_max_ms": RECONNECT_PERIOD_MAX_MS,
                "period_increase_factor": RECONNECT_PERIOD_INCREASE_FACTOR,
            },
        ),
        ("transport/link/tx/keep_alive", KEEP_ALIVES_PER_LEASE),
    ]


def make_config(mode="client", connect=(), listen=(), lease_ms=None, extra=None):
    """Build a ``zenoh.Config``.

    ``mode`` is ``client``, ``peer`` or ``router``; ``connect``/``listen`` are lists of
    endpoints such as :data:`protocol.defaults.ROUTER`; ``lease_ms`` the transport lease this
    session announces (None: zenoh's, 10 s); ``extra`` a mapping of further
    ``path -> value`` settings (values JSON-encoded), written last (they override).
    Multicast scouting is always off; the reconnection and keep-alive settings of
    :func:`session_settings` always apply.
    """
    cfg = zenoh.Config()
    settings = [("mode", mode), ("scouting/multicast/enabled", False)]
    settings += session_settings()
    if connect:
        settings.append(("connect/endpoints", list(connect)))
    if listen:
        settings.append(("listen/endpoints", list(listen)))
    if lease_ms is not None:
        settings.append(("transport/link/tx/lease", int(lease_ms)))
    if mode == "client":
        # retry the router forever at start-up instead of failing the process
        settings.append(("connect/timeout_ms", -1))
    for key, value in (extra or {}).items():
        settings.append((key, value))
    try:
        for key, value in settings:
            cfg.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise LinkError("invalid zenoh setting %s: %s" % (key, zenoh_error_text(exc))) from exc
    return cfg


#: seconds without a session before :func:`open_session` says it is waiting for the router
WAITING_NOTICE_S = 0.5

#: seconds between two checks of the stop flag while a session is being opened
STOP_POLL_S = 0.05


class ConnectCancelled(LinkError):
    """The process was asked to stop (its stop flag) while its zenoh session was still
    connecting; a service treats it as a clean stop, not as an error."""


def open_session(config, stop=None, endpoint=None, notice_s=WAITING_NOTICE_S):
    """Open a zenoh session, mapping zenoh errors to LinkError.

    ``config`` a ``zenoh.Config`` (:func:`make_config`).  Without ``stop`` the call blocks
    until zenoh returns (a client with ``connect/timeout_ms`` -1 retries forever).  With
    ``stop`` (a callable, True once the process must stop, e.g.
    :class:`agents.main.StopFlag`) zenoh's open runs in a worker thread and the calling
    (main) thread only waits on it in :data:`STOP_POLL_S` steps, so the process's signal
    handlers run and a stop is noticed at once: then ConnectCancelled is raised (a session
    that opens later is closed by the worker).  After ``notice_s`` seconds without a
    session (default :data:`WAITING_NOTICE_S`; None: never) a warning "waiting for the
    router at ``endpoint`` ..." is logged, once.
    Returns the ``zenoh.Session``.
    """
    init_logging()
    if stop is None:
        try:
            return zenoh.open(config)
        except zenoh.ZError as exc:
            raise LinkError("cannot open zenoh session: %s" % zenoh_error_text(exc)) from exc
    log.debug("opening a zenoh session to %s", endpoint)
    opening = _Opening(config)
    threading.Thread(target=opening.run, name="zenoh-open", daemon=True).start()
    started_s = time.monotonic()
    noticed = False
    while not opening.done.wait(STOP_POLL_S):
        if stop():
            opening.abandon()
            raise ConnectCancelled("stopped while connecting to the router at %s" % endpoint)
        if not noticed and notice_s is not None and time.monotonic() - started_s >= notice_s:
            noticed = True
            log.warning("waiting for the router at %s ...", endpoint or "the configured endpoint")
    if opening.error is not None:
        raise LinkError(
            "cannot open zenoh session: %s" % zenoh_error_text(opening.error)
        ) from opening.error
    return opening.session


class _Opening:
    """One ``zenoh.open`` on a worker thread (:meth:`run`); ``done`` is set when it
    returned, with ``session`` or ``error``.  :meth:`abandon` (the caller gave up) closes
    the session, now or as soon as it opens."""

    def __init__(self, config):
        self.config = config
        self.done = threading.Event()
        self.session = None
        self.error = None
        self._abandoned = False
        self._lock = threading.Lock()

    def run(self):
        try:
            session = zenoh.open(self.config)
        except zenoh.ZError as exc:
            self.error = exc
            self.done.set()
            return
        with self._lock:
            self.session = session
            abandoned = self._abandoned
        self.done.set()
        if abandoned:  # the caller gave up meanwhile: nobody else will close it
            _close_quietly(session)

    def abandon(self):
        with self._lock:
            self._abandoned = True
            session = self.session
        if session is not None:  # opened just now: ours to close
            _close_quietly(session)


def _close_quietly(session):
    try:
        session.close()
    except zenoh.ZError as exc:  # closing must never raise
        log.debug("closing an abandoned zenoh session: %s", exc)


#: one received frame: ``(channel, payload)`` on an agent's link, ``(robot_id, channel,
#: payload)`` on the coordinator's
_Frame = tuple[str, bytes] | tuple[str, str, bytes]


class _Inbox:
    """Thread-safe bounded queue filled by zenoh callbacks, drained by the loop."""

    def __init__(self, maxlen=INBOX_FRAMES):
        self._q: collections.deque[_Frame] = collections.deque(maxlen=maxlen)
        self.overflowed = 0
        self._arrived = threading.Event()

    def put(self, item):
        if len(self._q) == self._q.maxlen:
            self.overflowed += 1
        self._q.append(item)
        self._arrived.set()

    def wait(self, timeout_s):
        """Block until a frame was put since the last call or ``timeout_s`` passed; True
        if one was.  (Cleared before the caller drains: a frame arriving in between
        rings again.)"""
        arrived = self._arrived.wait(max(0.0, timeout_s))
        self._arrived.clear()
        return arrived

    def drain(self):
        out = []
        q = self._q
        while True:
            try:
                out.append(q.popleft())
            except IndexError:
                return out


class _Presence:
    """Set of alive keys maintained from a liveliness subscriber's samples."""

    def __init__(self):
        self._lock = threading.Lock()
        self._alive = set()
        #: ``(key, alive)`` per liveliness sample, newest last
        self.events: collections.deque[tuple[str, bool]] = collections.deque(maxlen=1024)

    def on_sample(self, sample):
        key = str(sample.key_expr)
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            if alive:
                self._alive.add(key)
            else:
                self._alive.discard(key)
        self.events.append((key, alive))

    def snapshot(self):
        with self._lock:
            return frozenset(self._alive)


class ZenohAgentLink(AgentLink):
    """Agent side over zenoh; ``router`` is the endpoint (:data:`protocol.defaults.ROUTER`).

    ``stop`` (a callable, optional): the stop flag :func:`open_session` watches while the
    session connects (ConnectCancelled once it is set)."""

    def __init__(
        self,
        robot_id,
        cluster=keys.DEFAULT_CLUSTER,
        router=defaults.ROUTER,
        lease_ms=AGENT_LEASE_MS,
        session=None,
        zenoh_extra=None,
        wake=False,
        stop=None,
    ):
        self.robot_id = keys.validate_id(robot_id)
        self.cluster = keys.validate_id(cluster, "cluster name")
        self._own_session = session is None
        if session is None:
            session = open_session(
                make_config("client", connect=[router], lease_ms=lease_ms, extra=zenoh_extra),
                stop=stop,
                endpoint=router,
            )
        self.session = session
        self._inbox = _Inbox()
        if wake:  # the real-time loop sleeps until a frame arrives (agents.runtime)
            self.wait_frames = self._inbox.wait
        self._info = None
        self._closed = False
        self._coordinator = _Presence()
        try:
            self._state_pub = declare_publisher(session, keys.state_key(cluster, robot_id), STATE)
            self._truth_pub = declare_publisher(session, keys.truth_key(cluster, robot_id), TRUTH)
            self._subs = [
                session.declare_subscriber(
                    keys.cmd_key(cluster, robot_id),
                    lambda s: self._inbox.put((CMD, s.payload.to_bytes())),
                ),
                session.declare_subscriber(
                    keys.fault_key(cluster, robot_id),
                    lambda s: self._inbox.put((FAULT, s.payload.to_bytes())),
                ),
                session.liveliness().declare_subscriber(
                    keys.coordinator_alive_key(cluster), self._coordinator.on_sample, history=True
                ),
            ]
            self._queryable = session.declare_queryable(
                keys.info_key(cluster, robot_id), self._on_info_query
            )
            self._token = session.liveliness().declare_token(keys.alive_key(cluster, robot_id))
        except zenoh.ZError as exc:
            self.close()
            raise LinkError(
                "zenoh agent link for %s: %s" % (robot_id, zenoh_error_text(exc))
            ) from exc

    def _on_info_query(self, query):
        info = self._info
        if info is not None:
            query.reply(query.key_expr, info)

    def send(self, channel, payload, now_s):
        if self._closed:
            raise LinkError("link of %s is closed" % self.robot_id)
        pub = self._state_pub if channel == STATE else self._truth_pub if channel == TRUTH else None
        if pub is None:
            raise ValueError("an agent cannot send on channel %r" % (channel,))
        try:
            pub.put(payload)
        except zenoh.ZError as exc:
            raise LinkError(
                "publishing %s of %s: %s" % (channel, self.robot_id, zenoh_error_text(exc))
            ) from exc

    def receive(self, now_s):
        return self._inbox.drain()

    def set_info(self, payload):
        self._info = bytes(payload)

    def coordinator_present(self):
        return bool(self._coordinator.snapshot())

    @property
    def inbox_overflowed(self):
        return self._inbox.overflowed

    def close(self):
        if self._closed:
            return
        self._closed = True
        if self._own_session and getattr(self, "session", None) is not None:
            try:
                self.session.close()
            except zenoh.ZError as exc:  # closing must never raise
                log.debug("closing zenoh session of %s: %s", self.robot_id, exc)
            return
        # a shared session lives on (the gateway's): withdraw this robot's declarations,
        # its liveliness token first, so the coordinator sees the robot leave
        entities = [
            getattr(self, name, None)
            for name in ("_token", "_queryable", "_state_pub", "_truth_pub")
        ]
        for entity in entities + list(getattr(self, "_subs", ())):
            if entity is None:
                continue
            try:
                entity.undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclaring for %s: %s", self.robot_id, exc)


class ZenohCoordinatorLink(CoordinatorLink):
    """Coordinator side over zenoh for the cluster named ``cluster``.

    ``stop`` (a callable, optional): the stop flag :func:`open_session` watches while the
    session connects (ConnectCancelled once it is set)."""

    def __init__(
        self,
        cluster=keys.DEFAULT_CLUSTER,
        router=defaults.ROUTER,
        session=None,
        announce=True,
        zenoh_extra=None,
        wake=False,
        stop=None,
    ):
        self.cluster = keys.validate_id(cluster, "cluster name")
        self._own_session = session is None
        if session is None:
            session = open_session(
                make_config("client", connect=[router], extra=zenoh_extra),
                stop=stop,
                endpoint=router,
            )
        self.session = session
        self._inbox = _Inbox(maxlen=INBOX_FRAMES * 4)
        if wake:  # the real-time loop ticks when the states arrive (coordinator.runtime)
            self.wait_frames = self._inbox.wait
        self._closed = False
        self._presence = _Presence()
        self._cmd_pubs = {}
        self._prefix_len = len("cs/%s/robot/" % cluster)
        self._formation_key = keys.formation_key(cluster)
        self._formation_lock = threading.Lock()
        self._formation_pending: collections.deque = collections.deque()
        self._formation_handed: list = []  # _FormationQuery handed to the loop last time
        self._formation_queryable = None
        try:
            self._subs = [
                session.declare_subscriber(
                    keys.robot_wildcard(cluster, STATE), self._on_robot_sample
                ),
                session.declare_subscriber(
                    keys.robot_wildcard(cluster, TRUTH), self._on_robot_sample
                ),
                session.liveliness().declare_subscriber(
                    keys.robot_wildcard(cluster, "alive"), self._presence.on_sample, history=True
                ),
            ]
            self._status_pub = declare_publisher(session, keys.status_key(cluster), STATUS)
            self._formation_queryable = session.declare_queryable(
                self._formation_key, self._on_formation_query
            )
            self._token = (
                session.liveliness().declare_token(keys.coordinator_alive_key(cluster))
                if announce
                else None
            )
        except zenoh.ZError as exc:
            self.close()
            raise LinkError(
                "zenoh coordinator link for %s: %s" % (cluster, zenoh_error_text(exc))
            ) from exc

    def _on_robot_sample(self, sample):
        key = str(sample.key_expr)
        rest = key[self._prefix_len :]
        robot_id, _, channel = rest.partition("/")
        self._inbox.put((robot_id, channel, sample.payload.to_bytes()))

    def send(self, robot_id, channel, payload, now_s):
        if self._closed:
            raise LinkError("coordinator link is closed")
        pub = self._cmd_pubs.get((robot_id, channel))
        try:
            if pub is None:
                if channel == CMD:
                    key = keys.cmd_key(self.cluster, robot_id)
                elif channel == FAULT:
                    key = keys.fault_key(self.cluster, robot_id)
                else:
                    raise ValueError("the coordinator cannot send on channel %r" % (channel,))
                pub = declare_publisher(self.session, key, channel)
                self._cmd_pubs[(robot_id, channel)] = pub
            pub.put(payload)
        except zenoh.ZError as exc:
            raise LinkError(
                "sending %s to %s: %s" % (channel, robot_id, zenoh_error_text(exc))
            ) from exc

    def publish_status(self, payload, now_s):
        try:
            self._status_pub.put(payload)
        except zenoh.ZError as exc:
            raise LinkError("publishing status: %s" % zenoh_error_text(exc)) from exc

    def receive(self, now_s):
        return self._inbox.drain()

    def present_robots(self):
        out = set()
        for key in self._presence.snapshot():
            rest = key[self._prefix_len :]
            out.add(rest.partition("/")[0])
        return frozenset(out)

    def query_info(self, robot_id, timeout_s=1.0):
        try:
            replies = self.session.get(keys.info_key(self.cluster, robot_id), timeout=timeout_s)
            for reply in replies:
                if reply.ok is not None:
                    return reply.ok.payload.to_bytes()
        except zenoh.ZError as exc:
            raise LinkError("querying info of %s: %s" % (robot_id, zenoh_error_text(exc))) from exc
        return None

    def request_info(self, robot_id):
        def on_reply(reply):  # zenoh's thread: only hand the payload to the loop
            if reply.ok is not None:
                self._inbox.put((robot_id, INFO, reply.ok.payload.to_bytes()))

        try:
            self.session.get(keys.info_key(self.cluster, robot_id), handler=on_reply, timeout=1.0)
        except zenoh.ZError as exc:
            raise LinkError(
                "requesting info of %s: %s" % (robot_id, zenoh_error_text(exc))
            ) from exc

    def _on_formation_query(self, query):
        """zenoh's thread: keep the query for the loop (or refuse it when too many wait)."""
        payload = query.payload
        item = _FormationQuery(query, b"" if payload is None else payload.to_bytes(), self)
        with self._formation_lock:
            if not self._closed and len(self._formation_pending) < FORMATION_PENDING:
                self._formation_pending.append(item)
                return
            closed = self._closed
        item.refuse("coordinator closing" if closed else "coordinator busy: too many requests")

    def formation_requests(self):
        with self._formation_lock:
            items = list(self._formation_pending)
            self._formation_pending.clear()
            stale, self._formation_handed = self._formation_handed, items
        for item in stale:  # handed out last time and never answered
            item.finish()
        return [(item.payload, item.reply) for item in items]

    @property
    def inbox_overflowed(self):
        return self._inbox.overflowed

    def close(self):
        with self._formation_lock:
            if self._closed:
                return
            self._closed = True
            waiting = list(self._formation_pending) + self._formation_handed
            self._formation_pending.clear()
            self._formation_handed = []
        for item in waiting:
            item.refuse("coordinator closing")
        if self._formation_queryable is not None:
            try:
                self._formation_queryable.undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclaring the formation queryable: %s", exc)
        if self._own_session and getattr(self, "session", None) is not None:
            try:
                self.session.close()
            except zenoh.ZError as exc:
                log.debug("closing coordinator zenoh session: %s", exc)


class _FormationQuery:
    """One formation request held for the coordinator's loop: the ``zenoh.Query`` and its
    payload; answered (a reply, or an error reply) and dropped exactly once."""

    __slots__ = ("query", "payload", "key", "_lock")

    def __init__(self, query, payload, link):
        self.query = query
        self.payload = payload
        self.key = link._formation_key
        self._lock = threading.Lock()

    def _take(self):
        with self._lock:
            query, self.query = self.query, None
        return query

    def reply(self, payload):
        """Send ``payload`` (an encoded FormationReply) as the reply and drop the query;
        a second call, or one after the link closed, does nothing.  Never raises."""
        query = self._take()
        if query is None:
            return
        try:
            query.reply(self.key, bytes(payload))
        except zenoh.ZError as exc:  # the requester gave up, the session closed...
            log.debug("replying to a formation request: %s", exc)
        finally:
            _drop_query(query)

    def refuse(self, reason):
        """Answer with an error reply ``reason`` (str) and drop the query (once)."""
        query = self._take()
        if query is None:
            return
        try:
            query.reply_err(reason.encode("utf-8"))
        except zenoh.ZError as exc:
            log.debug("refusing a formation request: %s", exc)
        finally:
            _drop_query(query)

    def finish(self):
        """Drop the query without a reply (the loop never answered it)."""
        query = self._take()
        if query is not None:
            _drop_query(query)


def _drop_query(query):
    try:
        query.drop()
    except zenoh.ZError as exc:  # already finalized
        log.debug("dropping a formation query: %s", exc)


def request_formation(session, cluster, payload, timeout_s=2.0):
    """Send one formation request to the coordinator of ``cluster`` and wait for its reply.

    ``session`` an open zenoh session (a tool's:
    :func:`clusterspace.toolsession.open_tool_session`), ``payload`` an encoded
    ``FormationRequest`` (bytes), ``timeout_s`` how long to wait, s.
    Returns the reply's payload (bytes: an encoded ``FormationReply``, not yet decoded), or
    None when no coordinator answered within ``timeout_s``.  Raises LinkError on a zenoh
    error and when the coordinator link answered with an error (busy, closing: the text
    is in the message).
    """
    try:
        replies = session.get(
            keys.formation_key(cluster), payload=bytes(payload), timeout=float(timeout_s)
        )
        error = None
        for reply in replies:
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            if error is None and reply.err is not None:
                error = reply.err.payload.to_bytes().decode("utf-8", "replace")
    except zenoh.ZError as exc:
        raise LinkError(
            "formation request on cluster %s: %s" % (cluster, zenoh_error_text(exc))
        ) from exc
    if error is not None and error != "Timeout":
        raise LinkError("formation request on cluster %s: %s" % (cluster, error))
    return None
