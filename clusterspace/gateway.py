"""``cluster gateway``: the bridge between brick agents on UDP and the cluster on zenoh.

One UDP socket serves every robot whose key is in the keys folder (``cluster keys new``).
For each authenticated datagram from robot ``r`` (:mod:`protocol.udp_frames`):

* ``state`` / ``truth`` are re-published on ``r``'s zenoh keys and ``info`` answers its info
  queryable (each validated first: a frame that does not decode, is out of range or names
  another robot is dropped and counted as ``bad_state`` / ``bad_info``, so even a key
  holder's garbage stops here) - through a :class:`~protocol.zenoh_link.ZenohAgentLink`
  for ``r``, so the coordinator cannot tell a UDP robot from a zenoh robot;
* the link, and with it ``r``'s liveliness token, exists while frames keep arriving: after
  ``robot_timeout_s`` of silence it is closed and the token disappears;
* ``cmd`` frames for ``r`` are checked (``bad_cmd``: undecodable, out of range, or for
  another robot) and sealed and sent to the address ``r`` last spoke from;
* ``fault`` frames for ``r`` set the fault layer (:class:`~protocol.faulty_link.FaultyAgentLink`)
  the gateway keeps around ``r``'s zenoh link, so runtime fault injection works for UDP robots
  too (the brick itself has no fault layer).  Since the gateway holds that layer, it also
  reports it the way an agent does: while a fault is in force, ``r``'s info reply carries it
  in ``fault`` and every state (and truth) it republishes carries the ``"fault"`` flag; both
  clear when the fault is cleared or a timed fault runs out.  A link that is withdrawn after
  silence takes its fault layer with it: a robot that comes back starts clear.

Everything that does not authenticate (unknown robot, forged, replayed, reflected, malformed)
is dropped and counted in :attr:`Gateway.rejected`, logged once per reason; an unexpected
error on one datagram is counted as ``error`` and the loop goes on.  The counters are
logged as one JSON line when the gateway stops.
"""

import json
import logging
import os
import select
import socket
import time

from agents.watchdog import FaultReplayWindow
from protocol import codec
from protocol.errors import ConfigError, DecodeError, LinkError
from protocol.faults import FLAG_FAULT, LinkFaults
from protocol.faulty_link import FaultyAgentLink
from protocol.link import CMD, FAULT, INFO, STATE, TRUTH
from protocol.rejects import RejectCounter
from protocol.udp_frames import GATEWAY, FrameAuth, FrameError, load_key, peek_robot_id
from protocol.zenoh_link import ConnectCancelled, ZenohAgentLink, make_config, open_session

log = logging.getLogger(__name__)


def load_keys(keys_dir):
    """``{robot_id: key}`` from every ``<id>.key`` file in ``keys_dir`` (ConfigError if none)."""
    try:
        names = sorted(n for n in os.listdir(keys_dir) if n.endswith(".key"))
    except OSError as exc:
        raise ConfigError("cannot read the keys folder %s: %s" % (keys_dir, exc)) from exc
    if not names:
        raise ConfigError("no <robot>.key files in %s (cluster keys new ...)" % keys_dir)
    return dict((n[:-4], load_key(os.path.join(keys_dir, n))) for n in names)


class _Robot:
    def __init__(self, robot_id, key):
        self.robot_id = robot_id
        self.auth = FrameAuth(key, GATEWAY, robot_id)
        self.address = None
        self.last_heard_s = None
        self.link = None
        self.info = None  # the robot's own decoded Info (its fault: {})
        self.info_extras = {}  # its optional info fields (body_radius_m, ...)
        self.fault_spec = {}  # the fault map in force on the gateway's layer, {} = clear
        self.applied_faults = None
        self.fault_window = FaultReplayWindow()  # fault frames' replay window, as an agent's
        self.fault_seq = -1  # seq of the fault frame last applied (info's fault_seq)


class Gateway:
    """Bridges the robots of ``keys`` (``{id: key}``) on the UDP socket bound to ``listen``.

    ``session`` a zenoh session (the gateway's own, shared by every robot's link).
    """

    def __init__(self, keys, listen, cluster, session, robot_timeout_s=1.0, seed=None):
        self.cluster = cluster
        self.session = session
        self.robot_timeout_s = float(robot_timeout_s)
        self.seed = seed
        self.robots = dict((rid, _Robot(rid, key)) for rid, key in keys.items())
        self.rejected = RejectCounter(log)  # reason -> datagrams dropped, logged once
        self.forwarded = {"to_zenoh": 0, "to_robot": 0}
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setblocking(False)
            self.sock.bind(listen)
        except OSError as exc:
            raise LinkError("cannot listen on udp %s:%d: %s" % (listen[0], listen[1], exc)) from exc

    @property
    def address(self):
        return self.sock.getsockname()

    def _link(self, robot, now_s):
        if robot.link is None:
            inner = ZenohAgentLink(robot.robot_id, cluster=self.cluster, session=self.session)
            seed = None if self.seed is None else "%s-%s" % (self.seed, robot.robot_id)
            robot.link = FaultyAgentLink(inner, seed=seed, now_s=now_s)
            robot.fault_spec = {}
            robot.applied_faults = None
            self._publish_info(robot, now_s)
            log.info("robot %s is up (udp %s:%d)", robot.robot_id, *robot.address)
        return robot.link

    def _publish_info(self, robot, now_s):
        """Answer ``robot``'s info queries with its own info, ``fault`` set to ours."""
        if robot.info is None or robot.link is None:
            return
        extras = dict(robot.info_extras, fault_seq=robot.fault_seq)
        robot.link.set_info(codec.encode(robot.info._replace(fault=dict(robot.fault_spec)), extras))

    def _check_expiry(self, robot, now_s):
        """Report a timed fault of ``robot`` that ran out (its layer cleared it)."""
        link = robot.link
        if link is None or not robot.fault_spec:
            return
        link.duplex.expire(now_s)
        if link.faults is not robot.applied_faults:
            log.info("robot %s: timed fault expired; fault layer clear", robot.robot_id)
            robot.fault_spec = {}
            robot.applied_faults = None
            self._publish_info(robot, now_s)

    def _from_robots(self, now_s):
        while True:
            try:
                datagram, source = self.sock.recvfrom(65535)
            except OSError:
                return  # EAGAIN (drained), or an ICMP error for an earlier send
            try:
                self._take_datagram(datagram, source, now_s)
            except Exception as exc:  # one datagram must never stop the gateway
                self.rejected.reject(
                    "error",
                    "datagram from %s:%d: %s: %s" % (source[0], source[1], type(exc).__name__, exc),
                    exc_info=True,
                )

    def _take_datagram(self, datagram, source, now_s):
        rid = peek_robot_id(datagram)
        robot = self.robots.get(rid) if rid is not None else None
        if robot is None:
            self.rejected.reject(
                "unknown_robot", "datagram from %s:%d for %r" % (source[0], source[1], rid)
            )
            return
        try:
            channel, _seq, payload = robot.auth.open(datagram)
        except FrameError as exc:
            self.rejected.reject(exc.reason, "%s from %s:%d" % (rid, source[0], source[1]))
            return
        robot.address = source
        robot.last_heard_s = now_s
        link = self._link(robot, now_s)
        if channel == INFO:
            extras = {}
            info = self._decode_own(robot, payload, "info", "bad_info", extras)
            if info is not None:
                robot.info = info
                robot.info_extras = {"body_radius_m": extras["body_radius_m"]}
                self._publish_info(robot, now_s)
        elif channel in (STATE, TRUTH):
            # a key holder's garbage stops here, not at the coordinator
            state = self._decode_own(robot, payload, "state", "bad_state")
            if state is None:
                return
            self._check_expiry(robot, now_s)
            if robot.fault_spec and FLAG_FAULT not in state.flags:
                payload = codec.encode(state._replace(flags=list(state.flags) + [FLAG_FAULT]))
            try:
                link.send(channel, payload, now_s)
                self.forwarded["to_zenoh"] += 1
            except LinkError as exc:
                self.rejected.reject("publish_failed", str(exc))
        else:
            self.rejected.reject("channel", "%s sent on %r" % (rid, channel))

    def _decode_own(self, robot, payload, kind, reason, extras=None):
        """``payload`` decoded as a ``kind`` message of ``robot``, or None (counted as
        ``reason``: it does not decode, is out of range, or names another robot);
        ``extras`` a dict for its optional fields (``codec.decode``)."""
        try:
            msg = codec.decode(payload, expected_kind=kind, extras=extras)
        except DecodeError as exc:
            self.rejected.reject(reason, "%s %s: %s" % (robot.robot_id, kind, exc))
            return None
        if msg.id != robot.robot_id:
            self.rejected.reject(
                reason, "%s of %r on the key of %s" % (kind, msg.id, robot.robot_id)
            )
            return None
        return msg

    def _to_robots(self, now_s):
        for robot in self.robots.values():
            link = robot.link
            if link is None:
                continue
            for channel, payload in link.receive(now_s):
                if channel == FAULT:
                    self._apply_fault(robot, payload, now_s)
                elif channel == CMD:
                    if self._decode_own(robot, payload, "cmd", "bad_cmd") is None:
                        continue  # never sealed for the brick: it would only reject it
                    try:
                        self.sock.sendto(robot.auth.seal(CMD, payload), robot.address)
                        self.forwarded["to_robot"] += 1
                    except OSError as exc:
                        self.rejected.reject("send_failed", "cmd to %s: %s" % (robot.robot_id, exc))

    def _apply_fault(self, robot, payload, now_s):
        try:
            msg = codec.decode(payload, expected_kind="fault")
            if msg.id != robot.robot_id:
                raise DecodeError("fault for %r on the key of %s" % (msg.id, robot.robot_id))
            LinkFaults.from_dict(msg.spec)  # a bad spec is refused before the window
        except (DecodeError, ConfigError) as exc:
            self.rejected.reject("bad_fault", str(exc))
            return
        label = "fault frame of %s" % robot.robot_id
        if not robot.fault_window.admit(msg.seq, now_s, self.rejected, label):
            return
        try:
            robot.link.apply_fault(msg.spec, now_s)
        except ConfigError as exc:
            self.rejected.reject("bad_fault", str(exc))
            return
        faults = robot.link.faults
        robot.fault_seq = msg.seq
        robot.fault_spec = {} if faults.is_clear() else dict(msg.spec)
        robot.applied_faults = faults
        self._publish_info(robot, now_s)
        log.info("robot %s: fault layer now %s", robot.robot_id, robot.fault_spec or "clear")

    def _expire(self, now_s):
        for robot in self.robots.values():
            if robot.link is not None and now_s - robot.last_heard_s > self.robot_timeout_s:
                log.warning(
                    "robot %s silent for %.2f s: its zenoh presence is withdrawn%s",
                    robot.robot_id,
                    now_s - robot.last_heard_s,
                    " (and its fault layer, %s)" % (robot.fault_spec,) if robot.fault_spec else "",
                )
                robot.link.close()
                robot.link = None
                robot.fault_spec = {}
                robot.applied_faults = None

    def step(self, now_s):
        """One pass: datagrams in, commands out, silent robots withdrawn."""
        self._from_robots(now_s)
        self._to_robots(now_s)
        for robot in self.robots.values():
            self._check_expiry(robot, now_s)
        self._expire(now_s)

    def wait(self, timeout_s):
        """Block until a datagram arrives or ``timeout_s`` passes."""
        try:
            select.select([self.sock], [], [], timeout_s)
        except (OSError, ValueError):
            pass

    def close(self):
        for robot in self.robots.values():
            if robot.link is not None:
                robot.link.close()
                robot.link = None
        self.sock.close()


def run_gateway(keys_dir, listen, cluster, router, stop, period_s=0.002, certs=None):
    """Serve until ``stop()``: wake on every datagram, and at least every ``period_s``.

    ``certs`` a folder of ``cluster certs init`` (None: plain zenoh): then the gateway
    connects to a ``tls/`` router with mutual TLS as the ``gateway`` identity, which the
    router's ACL lets act for every robot of the cluster.

    While the router is not reachable it logs "waiting for the router at ..." and keeps
    trying; a stop meanwhile returns None at once.  Returns the :class:`Gateway`.
    """
    from clusterspace import certs as zcerts

    keys = load_keys(keys_dir)
    extra = zcerts.zenoh_security(certs, zcerts.GATEWAY, router)
    try:
        session = open_session(
            make_config("client", connect=[router], lease_ms=1000, extra=extra),
            stop=stop,
            endpoint=router,
        )
    except ConnectCancelled:
        log.info("gateway stopped before the router was reached")
        return None
    gateway = Gateway(keys, listen, cluster, session)
    log.info(
        "gateway up: udp %s:%d, robots %s, router %s",
        listen[0],
        gateway.address[1],
        ",".join(sorted(keys)),
        router,
    )
    try:
        while not stop():
            gateway.step(time.monotonic())
            gateway.wait(period_s)
    finally:
        gateway.close()
        session.close()
        log.info(
            "gateway counters: %s",
            json.dumps(
                {"rejected": gateway.rejected, "forwarded": gateway.forwarded}, sort_keys=True
            ),
        )
        log.info("gateway stopped")
    return gateway
