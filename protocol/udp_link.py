"""The brick agent's link: authenticated UDP datagrams to and from ``cluster gateway``.

:class:`UdpAgentLink` is an :class:`~protocol.link.AgentLink` over one non-blocking UDP
socket.  Every frame goes out sealed by :class:`~protocol.udp_frames.FrameAuth` (HMAC-SHA256
under the robot's key, strictly increasing ``seq``) to the gateway's address; everything
that arrives is opened the same way, and what fails (forged, foreign key, replayed,
reflected, malformed) is dropped and counted in :attr:`rejected` by reason, never raised
into the agent loop.

* ``info``: sent when set and re-sent every ``info_period_s`` (1 s), so a gateway that
  starts after the agent, or restarts, learns the robot's geometry without asking; and
  again with the next frame after any sign that the gateway was not there (a failed send,
  an ICMP refusal on receive), so a gateway that came up a moment after the agent does
  not list the robot without its info for a whole period.
* Presence: :meth:`coordinator_present` is True while an authentic frame from the gateway
  arrived within ``presence_timeout_s`` (1 s); the agent's command watchdog, not this, is
  what stops the robot.
* The socket is connected to the gateway: only its datagrams arrive, and a gateway that is
  down shows up as ``ECONNREFUSED``, counted as ``gateway_unreachable`` on receive or
  ``send_failed`` on send (raised as :class:`~protocol.errors.LinkError`, which the agent
  runtime counts too).

Brick-side module: Python 3.5 compatible, standard library only.
"""

import errno
import socket

from protocol.errors import LinkError
from protocol.link import AGENT_IN, AGENT_OUT, INFO, AgentLink
from protocol.udp_frames import ROBOT, FrameAuth, FrameError

_AGAIN = (errno.EAGAIN, errno.EWOULDBLOCK)
MAX_DATAGRAM_BYTES = 65535


def parse_udp_endpoint(text):
    """``"udp://HOST:PORT"`` or ``"HOST:PORT"`` -> ``(host, port)``; ValueError otherwise."""
    rest = text[len("udp://") :] if text.startswith("udp://") else text
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError("expected udp://HOST:PORT, got %r" % (text,))
    return host.strip("[]"), int(port)


class UdpAgentLink(AgentLink):
    """Agent end of the UDP link of robot ``robot_id`` to the gateway at ``gateway``.

    ``gateway`` is ``(host, port)``; ``key`` the robot's 32-byte key; ``bind`` the local
    ``(host, port)`` (default: any address, a free port).
    """

    def __init__(
        self,
        robot_id,
        gateway,
        key,
        bind=("0.0.0.0", 0),
        info_period_s=1.0,
        presence_timeout_s=1.0,
        first_seq=None,
    ):
        self.robot_id = robot_id
        self.auth = FrameAuth(key, ROBOT, robot_id, first_seq=first_seq)
        try:
            self.gateway = (socket.gethostbyname(gateway[0]), int(gateway[1]))
        except OSError as exc:  # socket.gaierror: an unknown host name
            raise LinkError(
                "cannot resolve the gateway's host %r: %s" % (gateway[0], exc.strerror or exc)
            ) from exc
        self.info_period_s = float(info_period_s)
        self.presence_timeout_s = float(presence_timeout_s)
        self.rejected = {}
        self.received = 0
        self.sent = 0
        self._info = None
        self._info_due_s = None
        self._last_heard_s = None
        self._now_s = None
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setblocking(False)
            self.sock.bind(bind)
            # connected: the kernel delivers only the gateway's datagrams, and reports an
            # absent gateway (ICMP port unreachable) as ECONNREFUSED on the next call
            self.sock.connect(self.gateway)
        except OSError as exc:
            raise LinkError("cannot open the UDP link: %s" % exc) from exc

    @property
    def local_address(self):
        return self.sock.getsockname()

    def _count(self, reason):
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _send_raw(self, channel, payload):
        datagram = self.auth.seal(channel, payload)
        try:
            self.sock.send(datagram)
        except OSError as exc:
            self._count("send_failed")
            # the refusal may be of an earlier datagram, the info among them: send it again
            # with the next frame, not a period later
            self._info_due_s = None
            raise LinkError(
                "UDP send to %s:%d failed: %s" % (self.gateway[0], self.gateway[1], exc)
            ) from exc
        self.sent += 1

    def send(self, channel, payload, now_s):
        if channel not in AGENT_OUT:
            raise ValueError("an agent cannot send on channel %r" % (channel,))
        self._now_s = now_s
        self._maybe_send_info(now_s)
        self._send_raw(channel, payload)

    def _maybe_send_info(self, now_s):
        if self._info is not None and (self._info_due_s is None or now_s >= self._info_due_s):
            self._info_due_s = now_s + self.info_period_s
            try:
                self._send_raw(INFO, self._info)
            except LinkError:
                pass  # counted; _send_raw has made it due again

    def receive(self, now_s):
        self._now_s = now_s
        self._maybe_send_info(now_s)
        out = []
        while True:
            try:
                datagram = self.sock.recv(MAX_DATAGRAM_BYTES)
            except OSError as exc:
                if exc.errno in _AGAIN:
                    break
                if exc.errno == errno.ECONNREFUSED:  # ICMP from an earlier send: no gateway
                    self._count("gateway_unreachable")
                    # that send may have been the info: say it again with the next frame,
                    # or a gateway that starts after us knows us without it for a period
                    self._info_due_s = None
                    continue
                raise LinkError("UDP receive failed: %s" % exc) from exc
            try:
                channel, _seq, payload = self.auth.open(datagram)
            except FrameError as exc:
                self._count(exc.reason)
                continue
            if channel not in AGENT_IN:
                self._count("channel")
                continue
            self._last_heard_s = now_s
            self.received += 1
            out.append((channel, payload))
        return out

    def set_info(self, payload):
        self._info = bytes(payload)
        self._info_due_s = None  # send with the next tick

    def coordinator_present(self):
        if self._last_heard_s is None or self._now_s is None:
            return False
        return self._now_s - self._last_heard_s <= self.presence_timeout_s

    def close(self):
        try:
            self.sock.close()
        except OSError:
            pass
