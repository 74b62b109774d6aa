"""Authenticated UDP framing between a brick agent and the gateway (HMAC-SHA256, anti-replay).

The EV3 brick cannot run zenoh; its agent talks to ``cluster gateway`` over UDP.  Every
datagram is one protocol frame (the msgpack bytes of :mod:`protocol.codec`) wrapped as::

    offset  size  field
    0       2     magic b"CS"
    2       1     version (1)
    3       1     sender role: b"R" (robot agent) or b"G" (gateway)
    4       1     channel code (see CHANNEL_CODES)
    5       8     seq, unsigned big-endian, strictly increasing per sender and key
    13      1     L = length of the robot id
    14      L     robot id (ASCII, the protocol's id pattern)
    14+L    N     payload (a protocol frame)
    end     32    HMAC-SHA256(key, every byte before it)

* **Authentication**: the tag covers the whole header and payload under the robot's own
  32-byte key (``cluster keys new``); a frame with a wrong tag, for another robot's key, or
  cut short is rejected.  The role byte stops reflection (a gateway frame sent back to the
  gateway).  Tags are compared with ``hmac.compare_digest``.
* **Replay**: the receiver keeps the highest ``seq`` accepted and a 64-frame window below it,
  so UDP may reorder within 64 frames but no frame is accepted twice and nothing older than
  the window is accepted.  A sender starts its ``seq`` at its wall clock in microseconds, so
  a restarted agent outranks its predecessor without stored state (a brick whose clock runs
  backwards is rejected until it passes its old ``seq``, and the rejections are counted).
* **Errors**: :meth:`FrameAuth.open` raises :class:`FrameError` (a DecodeError) with a short
  ``reason`` (``short``, ``magic``, ``version``, ``role``, ``channel``, ``robot``, ``mac``,
  ``replay``) for the receiver to count; it never returns a frame it did not authenticate.

Pure apart from the seeded start of ``seq``: no sockets here (the link and gateway own them).
Brick-side module: Python 3.5 compatible, standard library only.
"""

import hashlib
import hmac
import struct

from protocol.errors import DecodeError
from protocol.keys import validate_id
from protocol.link import CMD, FAULT, INFO, STATE, TRUTH
from protocol.messages import wall_clock_seq

MAGIC = b"CS"
VERSION = 1
KEY_BYTES = 32
TAG_BYTES = 32
WINDOW = 64
ROBOT = b"R"
GATEWAY = b"G"
#: channel <-> one-byte code on the wire
CHANNEL_CODES = {STATE: 1, TRUTH: 2, INFO: 3, CMD: 4, FAULT: 5}
_CHANNELS = dict((code, name) for name, code in CHANNEL_CODES.items())
_HEADER = struct.Struct(">2sBcBQB")
MAX_DATAGRAM_BYTES = 65507

__all__ = [
    "FrameAuth",
    "FrameError",
    "GATEWAY",
    "ROBOT",
    "KEY_BYTES",
    "format_key",
    "load_key",
    "peek_robot_id",
]


def format_key(key):
    """The text of a key file: the 32 key bytes as 64 hex digits and a newline."""
    if not isinstance(key, bytes) or len(key) != KEY_BYTES:
        raise ValueError("a link key must be %d bytes" % KEY_BYTES)
    return key.hex() + "\n"


def load_key(path):
    """Read a key file written by ``cluster keys new``; ConfigError naming the file if bad."""
    from protocol.errors import ConfigError

    try:
        with open(path) as handle:
            text = handle.read().strip()
    except OSError as exc:
        raise ConfigError("cannot read key file %s: %s" % (path, exc.strerror or exc)) from exc
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise ConfigError(
            "key file %s must hold %d hex digits (cluster keys new)" % (path, 2 * KEY_BYTES)
        )
    return key


class FrameError(DecodeError):
    """A datagram that was not accepted; ``reason`` says why (one word, for counters)."""

    def __init__(self, reason, text):
        DecodeError.__init__(self, "udp frame rejected (%s): %s" % (reason, text), reason)
        self.reason = reason


def peek_robot_id(datagram):
    """The robot id a datagram claims (unauthenticated: only to pick the key), or None."""
    data = bytes(datagram[: _HEADER.size + 32])
    if len(data) < _HEADER.size or data[:2] != MAGIC:
        return None
    id_len = data[_HEADER.size - 1]
    raw = data[_HEADER.size : _HEADER.size + id_len]
    if len(raw) != id_len:
        return None
    try:
        return validate_id(raw.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        return None


class ReplayWindow(object):
    """Highest ``seq`` seen plus a bitmap of the ``WINDOW`` below it."""

    __slots__ = ("highest", "bits")

    def __init__(self):
        self.highest = None
        self.bits = 0

    def check_and_mark(self, seq):
        """True (and remember ``seq``) if it was never seen and is not too old."""
        if self.highest is None or seq > self.highest:
            shift = WINDOW if self.highest is None else min(seq - self.highest, WINDOW)
            self.bits = ((self.bits << shift) | 1) & ((1 << WINDOW) - 1)
            self.highest = seq
            return True
        offset = self.highest - seq
        if offset >= WINDOW:
            return False
        mask = 1 << offset
        if self.bits & mask:
            return False
        self.bits |= mask
        return True


class FrameAuth(object):
    """Seals and opens the frames of one robot's link under its ``key`` (32 bytes).

    ``role`` is this end's role (:data:`ROBOT` or :data:`GATEWAY`); frames from the same
    role are rejected.  ``robot_id`` is the robot the key belongs to.  ``first_seq``
    (default: wall clock in microseconds) starts this sender's sequence.
    """

    def __init__(self, key, role, robot_id, first_seq=None):
        if not isinstance(key, bytes) or len(key) != KEY_BYTES:
            raise ValueError("a link key must be %d bytes" % KEY_BYTES)
        if role not in (ROBOT, GATEWAY):
            raise ValueError("role must be ROBOT or GATEWAY")
        validate_id(robot_id)
        self._key = key
        self.role = role
        self.peer_role = GATEWAY if role == ROBOT else ROBOT
        self.robot_id = robot_id
        self._id_bytes = robot_id.encode("ascii")
        self._seq = wall_clock_seq() if first_seq is None else int(first_seq)
        self._window = ReplayWindow()

    def seal(self, channel, payload):
        """One datagram carrying ``payload`` (bytes) on ``channel``; increments ``seq``."""
        code = CHANNEL_CODES.get(channel)
        if code is None:
            raise ValueError("no UDP channel code for %r" % (channel,))
        self._seq += 1
        head = _HEADER.pack(MAGIC, VERSION, self.role, code, self._seq, len(self._id_bytes))
        body = head + self._id_bytes + bytes(payload)
        datagram = body + hmac.new(self._key, body, hashlib.sha256).digest()
        if len(datagram) > MAX_DATAGRAM_BYTES:
            raise ValueError("frame of %d bytes does not fit a datagram" % len(datagram))
        return datagram

    def open(self, datagram):
        """``(channel, seq, payload)`` of an authentic, fresh datagram; else FrameError."""
        data = bytes(datagram)
        if len(data) < _HEADER.size + TAG_BYTES:
            raise FrameError("short", "%d bytes" % len(data))
        magic, version, role, code, seq, id_len = _HEADER.unpack_from(data)
        if magic != MAGIC:
            raise FrameError("magic", "not a clusterspace datagram")
        if version != VERSION:
            raise FrameError("version", "version %d" % version)
        id_end = _HEADER.size + id_len
        if len(data) < id_end + TAG_BYTES:
            raise FrameError("short", "%d bytes for an id of %d" % (len(data), id_len))
        body, tag = data[:-TAG_BYTES], data[-TAG_BYTES:]
        expected = hmac.new(self._key, body, hashlib.sha256).digest()
        if not hmac.compare_digest(tag, expected):
            raise FrameError("mac", "bad HMAC (forged, corrupted or another robot's key)")
        # authenticated from here on: the checks below catch misuse, not forgery
        if role != self.peer_role:
            raise FrameError("role", "frame from a %r, expected %r" % (role, self.peer_role))
        if data[_HEADER.size : id_end] != self._id_bytes:
            raise FrameError("robot", "frame for another robot id")
        channel = _CHANNELS.get(code)
        if channel is None:
            raise FrameError("channel", "unknown channel code %d" % code)
        if not self._window.check_and_mark(seq):
            raise FrameError("replay", "seq %d already seen or too old" % seq)
        return channel, seq, body[id_end:]
