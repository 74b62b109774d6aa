"""Fuzz campaign against a real cluster: hostile frames at every receiver, nothing may break.

``python -m benchmarks.fuzz_campaign [--frames N] [--seed S] [--rate HZ] [--json]``
(default 100 000 frames) starts real processes on loopback -- a zenoh router, the
coordinator of a three-robot cluster, two simulated agents on zenoh (r1, r2), and a
gateway with a UDP agent behind it (r3, a simulated robot on the brick's UDP link) --
waits until the cluster runs, then sends ``N`` random and mutated frames, paced at
``--rate`` frames per second, to:

* agent r1 on its zenoh ``cmd`` and ``fault`` keys, and agent r3 through the gateway
  (its ``cmd`` key: the gateway seals whatever arrives and the UDP agent decodes it; its
  ``fault`` key: the gateway's own fault layer decodes it);
* the coordinator on the ``state`` and ``truth`` keys of r1..r3 and of robots it does
  not know (``r9``, ``ghost``, ``bad.id``, ...);
* the gateway's UDP port: random bytes, headers with garbage, bit-flipped sealed
  datagrams, frames sealed with a wrong key, the wrong role, replays, and valid-HMAC
  frames with garbage payloads on every channel code.  Garbage behind a valid HMAC is
  sealed with the key of ``g1``, a robot the gateway has a key for but that has no agent:
  sealing fresh frames with r3's key would move r3's replay window past the real agent
  and cut it off (a key holder can always do that), so r3's key is only used for
  replays (old ``seq``) and wrong roles, which its window and role check refuse.

Frames are random bytes, or valid frames of every kind with bit flips, truncations,
spliced bytes, fields deleted / added / swapped for another type, valid msgpack of the
wrong shape, out-of-range values, huge ``seq``, wrong robot ids, the wrong kind, and
stale ``seq``.  Before sending, the campaign works out with the real codec (and, for
UDP, with a mirror of the gateway's authentication state) which receiver must reject
the frame and for which reason; a frame that would be *accepted* (valid, fresh, in range
and for that robot: possible after a mutation) is not sent but regenerated, and counted
as ``regenerated``.  So every frame sent must show up as exactly one rejection.

What it checks and prints (one JSON object with ``--json``):

* ``crashes``: processes that died during the run or did not exit with 0 within 15 s of
  SIGINT (must be 0);
* ``commands_changed``: states in which a robot reported an applied command (its
  ``cmd_seq``) that the coordinator never sent it, or that went backwards (must be 0).
  A watcher session records every command the coordinator publishes (``seq`` above the
  wall-clock microseconds at its start, which no fuzz frame that decodes uses) and every
  state of the robots;
* ``modes``: the coordinator's mode in every status received while fuzzing (must all be
  ``running``);
* ``rejections``: per receiver and reason, the rejections expected from the frames sent
  and the ones the receivers counted.  The coordinator, agents and gateway log their
  counters at exit as one JSON line each (``coordinator counters:``, ``agent counters:``,
  ``gateway counters:``), which the campaign parses from their log files.
  ``unaccounted`` lists every (receiver, reason) whose counts differ;
  ``all_rejected`` is true when there are none.
* frames sent per target and kind, wall time, frames per second, machine.

``--control`` is a test of these checks: half-way it also sends r1 one valid, fresh
command (``seq`` 2**53 - 1), which r1 rightly obeys; its real commands are stale from
then on, so ``commands_changed``, ``unaccounted`` (r1's ``stale_seq``) and the modes
(its watchdog trips: degraded) must all show it, and the exit code is 1.

Exit code 0 when every check passed, 1 otherwise.

Logs stay in ``--log-dir`` (default: a temporary folder, printed).
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import hmac
import json
import math
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time

import msgpack

from clusterspace.bench.common import free_port, machine
from clusterspace.up import coordinator_args, sim_agent_args
from clusterspace.up import wait_for_port as _port_open
from protocol import codec, keys
from protocol.errors import ConfigError, DecodeError
from protocol.faults import LinkFaults
from protocol.messages import Cmd, Fault, Info, State, Status, wall_clock_seq
from protocol.udp_frames import (
    CHANNEL_CODES,
    GATEWAY,
    ROBOT,
    FrameAuth,
    FrameError,
    load_key,
    peek_robot_id,
)

CLUSTER_ROBOTS = ("r1", "r2", "r3")
ZENOH_AGENTS = ("r1", "r2")
UDP_AGENT = "r3"
GHOST = "g1"  # a key the gateway holds, no agent: valid-HMAC garbage goes under it
UNKNOWN_IDS = ("r9", "ghost", "x" * 32, "bad.id", "R1", "r1-", "a" * 40, "g1")
STATE_MARGIN = 200  # fuzz states use seq <= (newest seen) - this: stale at the coordinator


# ------------------------------------------------------------------ processes


def wait_for_port(port, timeout_s=20.0):
    if not _port_open("127.0.0.1", port, timeout_s):
        raise RuntimeError("nothing listens on 127.0.0.1:%d" % port)


class Procs:
    """The campaign's child processes, each logging to ``<log_dir>/<name>.log``."""

    def __init__(self, log_dir):
        self.log_dir = log_dir
        self.procs = {}

    def start(self, name, argv):
        log = open(os.path.join(self.log_dir, name + ".log"), "wb")
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        proc.log_file = log
        self.procs[name] = proc
        return proc

    def cluster(self, name, *args):
        return self.start(
            name,
            [sys.executable, "-m", "clusterspace", "--log-level", "INFO"] + [str(a) for a in args],
        )

    def dead(self):
        return sorted(n for n, p in self.procs.items() if p.poll() is not None)

    def stop(self, name, timeout_s=15.0):
        """SIGINT ``name``; its exit code, or None if it had to be killed."""
        proc = self.procs[name]
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            return None

    def log(self, name):
        with open(os.path.join(self.log_dir, name + ".log"), errors="replace") as fh:
            return fh.read()

    def cleanup(self):
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.log_file.close()


def counters_from_log(text, marker):
    """The JSON object after the last ``marker`` in a log, or None."""
    found = None
    for line in text.splitlines():
        if marker in line:
            found = json.loads(line.split(marker, 1)[1])
    return found


# ------------------------------------------------------------------ the watcher


class Watcher:
    """Records the coordinator's commands, the robots' states and the status modes."""

    def __init__(self, session, cluster, t0_us):
        self.lock = threading.Lock()
        self.t0_us = t0_us
        self.commands = collections.defaultdict(set)  # rid -> seqs the coordinator sent
        self.ours = set()  # payloads the campaign itself put on cmd keys (not commands)
        self.state_seq = {}  # rid -> newest real state seq
        self.truth_seen = set()
        self.cmd_seqs = collections.defaultdict(list)  # rid -> cmd_seq of each real state
        self.modes = None  # Counter while recording
        self.status = None
        self.subs = [
            session.declare_subscriber(keys.robot_wildcard(cluster, "cmd"), self._on_cmd),
            session.declare_subscriber(keys.robot_wildcard(cluster, "state"), self._on_state),
            session.declare_subscriber(keys.robot_wildcard(cluster, "truth"), self._on_truth),
            session.declare_subscriber(keys.status_key(cluster), self._on_status),
        ]

    @staticmethod
    def _rid(sample):
        return str(sample.key_expr).split("/")[3]

    def _on_cmd(self, sample):
        try:
            msg = codec.decode(sample.payload.to_bytes(), expected_kind="cmd")
        except DecodeError:
            return
        if (
            msg.id == self._rid(sample)
            and msg.seq > self.t0_us
            and sample.payload.to_bytes() not in self.ours
        ):
            with self.lock:
                self.commands[msg.id].add(msg.seq)

    def _on_state(self, sample):
        try:
            msg = codec.decode(sample.payload.to_bytes(), expected_kind="state")
        except DecodeError:
            return
        rid = self._rid(sample)
        with self.lock:
            if msg.id != rid or msg.seq <= self.state_seq.get(rid, -1):
                return  # a fuzz frame (they are stale), not the robot's own state
            self.state_seq[rid] = msg.seq
            self.cmd_seqs[rid].append(msg.cmd_seq)

    def _on_truth(self, sample):
        self.truth_seen.add(self._rid(sample))

    def _on_status(self, sample):
        try:
            msg = codec.decode(sample.payload.to_bytes(), expected_kind="status")
        except DecodeError:
            return
        with self.lock:
            self.status = msg
            if self.modes is not None:
                self.modes[msg.mode] += 1

    def newest_seq(self, rid):
        with self.lock:
            return self.state_seq.get(rid, -1)

    def applied_ok(self):
        """True when every robot reports having applied a command of this coordinator."""
        with self.lock:
            return all(
                self.cmd_seqs.get(r) and self.cmd_seqs[r][-1] in self.commands[r]
                for r in CLUSTER_ROBOTS
            )

    def check_commands(self):
        """``(states checked, violations)``: states whose cmd_seq is not a command the
        coordinator sent to that robot (after the first applied one), or went back."""
        checked = bad = 0
        with self.lock:
            for rid, seqs in self.cmd_seqs.items():
                started = False
                last = -1
                for s in seqs:
                    if not started:
                        started = s in self.commands[rid]
                        if not started:
                            continue
                    checked += 1
                    if s not in self.commands[rid] or s < last:
                        bad += 1
                    last = s
        return checked, bad

    def close(self):
        for sub in self.subs:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001
                pass


# ------------------------------------------------------------------ frames

HOSTILE_SCALARS = [
    None,
    True,
    False,
    0,
    -1,
    2**64 - 1,
    -(2**63),
    1.5,
    float("nan"),
    float("inf"),
    "",
    "x" * 300,
    b"\x00\xff",
    [],
    {},
    [1, [2, [3]]],
    {"a": {"b": None}},
]
OUT_OF_RANGE = {
    "cmd": [
        ("twist", [150.0, 0.0]),
        ("twist", [0.0, -5e3]),
        ("twist", [float("nan"), 0.0]),
        ("twist", [0.0, float("inf")]),
        ("ttl_s", 0.0),
        ("ttl_s", -1.0),
        ("ttl_s", 3600.0),
        ("ttl_s", float("inf")),
        ("seq", -1),
        ("t", float("nan")),
    ],
    "state": [
        ("pose", [0.0, 0.0, 3.5]),
        ("pose", [0.0, 0.0, -7.0]),
        ("pose", [2e6, 0.0, 0.0]),
        ("pose", [0.0, float("nan"), 0.0]),
        ("twist", [500.0, 0.0]),
        ("twist", [0.0, float("-inf")]),
        ("wheel_speeds", [1e5, 0.0]),
        ("cmd_seq", -2),
        ("cmd_seq", -(10**9)),
        ("t", float("inf")),
    ],
    "fault": [("t", float("nan")), ("seq", -3)],
    "info": [("wheel_radius_m", 50.0), ("max_wheel_speed_radps", 1e5)],
    "status": [("t", float("inf"))],
}
BAD_SPECS = [
    {"bogus": 1},
    {"loss": 5.0},
    {"direction": "up"},
    {"delay_s": -1.0},
    {"burst_len": 0},
    {"loss": "much"},
    {"partition": 3},
    {"for_s": -2.0},
    {"reorder": 1.5},
    {"jitter_s": -0.5},
    {"rate_limit_hz": "x"},
]
GOOD_SPECS = [{}, {"loss": 0.5}, {"partition": True}, {"delay_s": 0.05, "for_s": 1.0}]


class Gen:
    """Frame generator (seeded): base messages and their mutations."""

    MUTATIONS = (
        "random",
        "flip",
        "truncate",
        "splice",
        "delete",
        "swap",
        "extra",
        "shape",
        "range",
        "huge_seq",
        "wrong_id",
        "wrong_kind",
        "stale",
    )

    def __init__(self, rng, t0_us):
        self.rng = rng
        self.t0_us = t0_us

    def f(self, lo=-1.0, hi=1.0):
        return self.rng.uniform(lo, hi)

    def other_id(self, rid):
        return self.rng.choice(
            [r for r in ("r1", "r2", "r3", "r9", "g1", "coordinator") if r != rid]
        )

    def message(self, kind, rid, seq):
        rng = self.rng
        if kind == "cmd":
            return Cmd(rid, seq, self.f(0, 1e4), [self.f(), self.f(-3, 3)], self.f(0.01, 1.0))
        if kind == "state":
            return State(
                rid,
                seq,
                self.f(0, 1e4),
                [self.f(-5, 5), self.f(-5, 5), self.f(-math.pi, math.pi)],
                [self.f(), self.f()],
                [self.f(-15, 15), self.f(-15, 15)],
                rng.randrange(-1, 10**6),
                rng.sample(["watchdog", "saturated", "fault", "x"], rng.randrange(3)),
            )
        if kind == "fault":
            spec = rng.choice(BAD_SPECS) if rng.random() < 0.8 else rng.choice(GOOD_SPECS)
            return Fault(rid, seq, self.f(0, 1e4), dict(spec))
        if kind == "info":
            return Info(
                rid, 0, 0.0, "sim", "0.1.0", self.f(0.01, 0.1), self.f(0.05, 0.3), self.f(5, 20), {}
            )
        return Status(
            "coordinator",
            seq,
            0.0,
            "running",
            ["x_c", "y_c"],
            [0.0, 0.1],
            [0.0, 0.1],
            [0.0, 0.0],
            {rid: {"age_s": 0.01, "ok": True}},
        )

    def frame(self, kind, rid, stale_seq):
        """``(mutation, bytes)``: a hostile frame for a receiver expecting ``kind`` from
        ``rid``; ``stale_seq()`` gives a ``seq`` that receiver finds stale."""
        rng = self.rng
        how = rng.choice(self.MUTATIONS)
        if how == "random":
            return how, bytes(rng.getrandbits(8) for _ in range(rng.randrange(200)))
        if how == "shape":
            obj = rng.choice(
                [
                    [1, 2, 3],
                    42,
                    "state",
                    None,
                    {"v": 1},
                    {"kind": kind},
                    {"v": 1, "kind": kind},
                    [{"v": 1, "kind": kind, "id": rid}],
                    {1: 2},
                    {"v": True, "kind": kind},
                    b"\x00" * 8,
                ]
            )
            return how, msgpack.packb(obj, use_bin_type=True)
        base_kind = kind
        if how == "wrong_kind":
            base_kind = rng.choice(
                [k for k in ("cmd", "state", "fault", "info", "status") if k != kind]
            )
        msg_id = self.other_id(rid) if how == "wrong_id" else rid
        seq = stale_seq()
        if how == "wrong_id" and kind in ("cmd", "state"):
            seq = rng.randrange(2**53)  # fresh as can be, but for another robot
        data = codec.encode(self.message(base_kind, msg_id, seq))
        if how in ("wrong_kind", "wrong_id", "stale"):
            return how, data
        if how == "flip":
            out = bytearray(data)
            for _ in range(rng.randrange(1, 4)):
                out[rng.randrange(len(out))] ^= 1 << rng.randrange(8)
            return how, bytes(out)
        if how == "truncate":
            return how, data[: rng.randrange(len(data))]
        if how == "splice":
            i = rng.randrange(len(data) + 1)
            j = min(len(data), i + rng.randrange(5))
            return how, data[:i] + bytes(
                rng.getrandbits(8) for _ in range(rng.randrange(5))
            ) + data[j:]
        frame = msgpack.unpackb(data, raw=False)
        if how == "delete":
            del frame[rng.choice(sorted(frame))]
        elif how == "swap":
            field = rng.choice(sorted(frame))
            frame[field] = rng.choice(
                [v for v in HOSTILE_SCALARS if type(v) is not type(frame[field])]
            )
        elif how == "extra":
            frame[rng.choice(["x", "battery_v", "", "seq2", "twist_"])] = rng.choice(
                HOSTILE_SCALARS
            )
        elif how == "range":
            field, value = rng.choice(OUT_OF_RANGE[base_kind])
            frame[field] = value
        elif how == "huge_seq":
            frame["seq"] = rng.choice([2**53, 2**53 + rng.randrange(2**60), 2**63, 2**64 - 1])
        return how, msgpack.packb(frame, use_bin_type=True)


def decode_reason(data, kind):
    """``(message, None)`` or ``(None, reason)`` as a runtime counts it."""
    try:
        return codec.decode(data, expected_kind=kind), None
    except codec.OutOfRangeError:
        return None, "out_of_range"
    except DecodeError:
        return None, "decode"


def agent_verdict(data, rid, channel, t0_us):
    """The reason the agent ``rid`` (or, for r3's fault key, the gateway) rejects
    ``data`` on ``channel``; None if it would accept it."""
    msg, reason = decode_reason(data, channel)
    if reason is not None:
        return reason
    if msg.id != rid:
        return "wrong_id"
    if channel == "cmd":
        return "stale_seq" if msg.seq <= t0_us else None
    try:
        LinkFaults.from_dict(msg.spec)
    except ConfigError:
        return "bad_fault"
    return None


def gateway_fault_verdict(data, rid):
    """The gateway's verdict on a ``fault`` frame for its robot ``rid``."""
    try:
        msg = codec.decode(data, expected_kind="fault")
        if msg.id != rid:
            return "bad_fault"
        LinkFaults.from_dict(msg.spec)
    except (DecodeError, ConfigError):
        return "bad_fault"
    return None


# ------------------------------------------------------------------ UDP

_HEADER = struct.Struct(">2sBcBQB")


def raw_datagram(key, role, rid, code, seq, payload, version=1):
    """A datagram with any channel ``code`` (seal() refuses unknown ones), signed by ``key``."""
    rid_b = rid.encode("ascii")
    body = _HEADER.pack(b"CS", version, role, code, seq, len(rid_b)) + rid_b + payload
    return body + hmac.new(key, body, hashlib.sha256).digest()


class GatewayMirror:
    """Predicts the gateway's verdict on a datagram (its authentication state for g1 is
    exact: only the campaign sends g1 frames; r3's real agent keeps r3's window far above
    every ``seq`` the campaign uses)."""

    def __init__(self, keyring):
        self.auth = {rid: FrameAuth(key, GATEWAY, rid) for rid, key in keyring.items()}
        self.auth[UDP_AGENT]._window.highest = 2**64  # every campaign seq is old for r3

    def verdict(self, datagram):
        """``(receiver, reason)`` of the rejection, or None if accepted (an info)."""
        rid = peek_robot_id(datagram)
        auth = self.auth.get(rid) if rid is not None else None
        if auth is None:
            return "gateway", "unknown_robot"
        try:
            channel, _seq, payload = auth.open(datagram)
        except FrameError as exc:
            return "gateway", exc.reason
        if channel == "info":
            try:
                info = codec.decode(payload, expected_kind="info")
            except DecodeError:
                return "gateway", "bad_info"
            return ("gateway", "bad_info") if info.id != rid else None
        if channel in ("state", "truth"):
            try:  # the gateway checks what it re-publishes
                state = codec.decode(payload, expected_kind="state")
            except DecodeError:
                return "gateway", "bad_state"
            if state.id != rid:
                return "gateway", "bad_state"
            return "coordinator", "unknown_robot"  # forwarded; g1 is not in the cluster
        return "gateway", "channel"


class UdpFuzzer:
    """Builds hostile datagrams for the gateway (seeded)."""

    KINDS = (
        "random_bytes",
        "header_garbage",
        "flip_sealed",
        "foreign_key",
        "wrong_role",
        "replay_r3",
        "replay_g1",
        "g1_garbage_state",
        "g1_garbage_truth",
        "g1_garbage_info",
        "g1_wrong_channel",
        "g1_unknown_channel",
        "unknown_robot",
    )

    def __init__(self, rng, gen, keyring):
        self.rng = rng
        self.gen = gen
        self.keys = keyring
        self.g1 = FrameAuth(keyring[GHOST], ROBOT, GHOST)
        self.r3_old = FrameAuth(keyring[UDP_AGENT], ROBOT, UDP_AGENT, first_seq=1)
        self.sent_g1 = collections.deque(maxlen=256)

    def garbage(self, kind):
        rng = self.rng
        if rng.random() < 0.3:
            return bytes(rng.getrandbits(8) for _ in range(rng.randrange(120)))
        kind = "state" if kind == "truth" else kind
        _how, data = self.gen.frame(kind, GHOST, lambda: rng.randrange(10**6))
        return data

    def datagram(self):
        rng = self.rng
        how = rng.choice(self.KINDS)
        if how == "random_bytes":
            return how, bytes(rng.getrandbits(8) for _ in range(rng.randrange(300)))
        if how == "header_garbage":
            rid = rng.choice([UDP_AGENT, GHOST, "r9"]).encode()
            head = (
                _HEADER.pack(
                    b"CS",
                    rng.choice([1, 1, 2]),
                    rng.choice([ROBOT, GATEWAY]),
                    rng.randrange(8),
                    rng.getrandbits(64),
                    len(rid),
                )
                + rid
            )
            return how, head + bytes(rng.getrandbits(8) for _ in range(rng.randrange(80)))
        if how == "unknown_robot":
            return how, FrameAuth(os.urandom(32), ROBOT, "r9").seal("state", b"x")
        if how == "foreign_key":
            rid = rng.choice([UDP_AGENT, GHOST])
            return how, FrameAuth(os.urandom(32), ROBOT, rid).seal("state", self.garbage("state"))
        if how == "wrong_role":
            rid = rng.choice([UDP_AGENT, GHOST])
            return how, FrameAuth(self.keys[rid], GATEWAY, rid).seal(
                rng.choice(list(CHANNEL_CODES)), self.garbage("state")
            )
        if how == "replay_r3":  # authentic, but far below the real agent's seq
            return how, self.r3_old.seal(
                rng.choice(["state", "truth", "info"]), self.garbage("state")
            )
        if how == "replay_g1" and self.sent_g1:
            return how, rng.choice(self.sent_g1)
        if how == "flip_sealed":
            rid = rng.choice([UDP_AGENT, GHOST])
            auth = self.r3_old if rid == UDP_AGENT else self.g1
            out = bytearray(auth.seal("state", self.garbage("state")))
            for _ in range(rng.randrange(1, 4)):
                out[rng.randrange(len(out))] ^= 1 << rng.randrange(8)
            return how, bytes(out)
        if how == "g1_unknown_channel":
            self.g1._seq += 1
            return how, raw_datagram(
                self.keys[GHOST],
                ROBOT,
                GHOST,
                rng.randrange(6, 256),
                self.g1._seq,
                self.garbage("state"),
            )
        if how == "g1_wrong_channel":
            return how, self.g1.seal(rng.choice(["cmd", "fault"]), self.garbage("cmd"))
        if how == "g1_garbage_info":
            while True:  # never a valid info of g1 (the gateway would take it)
                payload = self.garbage("info")
                try:
                    if codec.decode(payload, expected_kind="info").id != GHOST:
                        break
                except DecodeError:
                    break
            return how, self.g1.seal("info", payload)
        channel = "truth" if how == "g1_garbage_truth" else "state"
        return "g1_garbage_" + channel, self.g1.seal(channel, self.garbage(channel))


# ------------------------------------------------------------------ the campaign


def campaign(frames, seed, rate_hz, log_dir, say, control=False):
    """Run the campaign; return the summary dict.  ``control``: half-way, also send one
    valid, fresh, in-range command for r1 (``seq`` 2**53 - 1, not a fuzz frame), which
    r1 rightly takes: the checks must then fail (a test of the checks themselves)."""
    from clusterspace.linkkeys import new_keys
    from clusterspace.toolsession import open_tool_session
    from clusterspace.uplan import plan_from_robots

    t_start = time.monotonic()
    rng = random.Random(seed)
    port = free_port()
    router = "tcp/127.0.0.1:%d" % port
    cluster = "fuzz%d" % port
    keys_dir = os.path.join(log_dir, "keys")
    new_keys([UDP_AGENT, GHOST], keys_dir, force=True)
    keyring = {rid: load_key(os.path.join(keys_dir, rid + ".key")) for rid in (UDP_AGENT, GHOST)}
    udp_port = free_port(socket.SOCK_DGRAM)
    plan = plan_from_robots(3)
    poses = dict(plan.robots)

    procs = Procs(log_dir)
    session = watcher = None
    try:
        procs.cluster("router", "router", "--listen", router)
        wait_for_port(port)
        procs.cluster(
            "gateway",
            "gateway",
            "--listen",
            "udp://127.0.0.1:%d" % udp_port,
            "--keys",
            keys_dir,
            "--router",
            router,
            "--cluster",
            cluster,
        )
        session = open_tool_session(router, connect_timeout_ms=None)
        t0_us = wall_clock_seq()  # every coordinator command seq is above this
        watcher = Watcher(session, cluster, t0_us)
        procs.cluster(
            "coordinator", *coordinator_args(router, cluster, CLUSTER_ROBOTS, plan.coordinator_set)
        )
        for rid in ZENOH_AGENTS:
            procs.cluster("agent-" + rid, *sim_agent_args(rid, router, cluster, poses[rid]))
        procs.cluster(
            "agent-" + UDP_AGENT,
            "agent",
            "--robot-id",
            UDP_AGENT,
            "--link",
            "udp://127.0.0.1:%d" % udp_port,
            "--key-file",
            os.path.join(keys_dir, UDP_AGENT + ".key"),
            "--set",
            "initial_pose=%r,%r,%r" % poses[UDP_AGENT],
        )
        say("processes started (logs in %s); waiting for the cluster to run" % log_dir)
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            status = watcher.status
            if (
                status is not None
                and status.mode == "running"
                and watcher.applied_ok()
                and watcher.truth_seen >= set(CLUSTER_ROBOTS)
                and min(watcher.newest_seq(r) for r in CLUSTER_ROBOTS) > 4 * STATE_MARGIN
            ):
                break
            if procs.dead():
                raise RuntimeError("processes died before the start: %s" % procs.dead())
            time.sleep(0.1)
        else:
            raise RuntimeError(
                "the cluster did not run within 60 s (last status %r)" % (watcher.status,)
            )

        # -- fuzz
        from protocol.link import FAULT
        from protocol.zenoh_link import declare_publisher

        pubs = {}

        def publisher(key):
            # every fuzz frame must reach its receiver to be counted there, whatever its
            # key: the fault channel's QoS (reliable, blocking) on every key
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = declare_publisher(session, key, FAULT)
            return pub

        gen = Gen(rng, t0_us)
        udp = UdpFuzzer(rng, gen, keyring)
        mirror = GatewayMirror(keyring)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        sent = collections.defaultdict(collections.Counter)
        expected = collections.defaultdict(collections.Counter)
        regenerated = 0
        targets = [
            ("agent r1 cmd", 18),
            ("agent r1 fault", 6),
            ("agent r3 cmd (gateway)", 10),
            ("gateway r3 fault", 5),
            ("coordinator state", 20),
            ("coordinator truth", 8),
            ("coordinator unknown robot", 6),
            ("gateway udp", 27),
        ]
        names = [n for n, _w in targets]
        weights = [w for _n, w in targets]
        say("fuzzing: %d frames at %.0f/s" % (frames, rate_hz))
        with watcher.lock:
            watcher.modes = collections.Counter()
        t_fuzz = time.monotonic()
        n = 0
        while n < frames:
            target = rng.choices(names, weights)[0]
            if target == "gateway udp":
                how, datagram = udp.datagram()
                verdict = mirror.verdict(datagram)
                if verdict is None:
                    regenerated += 1
                    continue
                sock.sendto(datagram, ("127.0.0.1", udp_port))
                if peek_robot_id(datagram) == GHOST:
                    udp.sent_g1.append(datagram)
                receiver, reason = verdict
                expected[receiver][reason] += 1
            else:
                if (
                    target.startswith("agent r1")
                    or target.startswith("agent r3")
                    or target == "gateway r3 fault"
                ):
                    rid = "r1" if "r1" in target else UDP_AGENT
                    channel = "fault" if "fault" in target else "cmd"
                    how, data = gen.frame(channel, rid, lambda: rng.randrange(t0_us))
                    if target == "gateway r3 fault":
                        reason = gateway_fault_verdict(data, rid)
                        receiver = "gateway"
                    else:
                        reason = agent_verdict(data, rid, channel, t0_us)
                        receiver = "agent " + rid
                        if rid == UDP_AGENT and reason in ("decode", "out_of_range", "wrong_id"):
                            # the gateway checks commands before sealing them for the brick
                            receiver, reason = "gateway", "bad_cmd"
                    key = keys.robot_key(cluster, rid, channel)
                elif target == "coordinator unknown robot":
                    rid = rng.choice(UNKNOWN_IDS)
                    channel = rng.choice(["state", "truth"])
                    how, data = gen.frame(
                        "state",
                        rid if keys.is_valid_id(rid) else "r9",
                        lambda: rng.randrange(10**6),
                    )
                    receiver, reason = "coordinator", "unknown_robot"
                    key = "cs/%s/robot/%s/%s" % (cluster, rid, channel)
                else:
                    rid = rng.choice(CLUSTER_ROBOTS)
                    channel = "truth" if target.endswith("truth") else "state"
                    floor = watcher.newest_seq(rid) - STATE_MARGIN
                    how, data = gen.frame("state", rid, lambda floor=floor: rng.randrange(floor))
                    msg, reason = decode_reason(data, "state")
                    if reason is None:
                        reason = (
                            "wrong_id"
                            if msg.id != rid
                            else "stale_seq"
                            if msg.seq <= floor
                            else None
                        )
                    receiver = "coordinator"
                    key = keys.robot_key(cluster, rid, channel)
                if reason is None:  # it would be accepted: not a fuzz frame
                    regenerated += 1
                    continue
                if channel == "cmd":
                    watcher.ours.add(data)  # (the watcher hears it too)
                publisher(key).put(data)
                expected[receiver][reason] += 1
            sent[target][how] += 1
            n += 1
            if control and n == frames // 2:
                payload = codec.encode(Cmd("r1", 2**53 - 1, 0.0, [0.0, 0.0], 0.25))
                watcher.ours.add(payload)  # (before it goes out: not a coordinator command)
                publisher(keys.cmd_key(cluster, "r1")).put(payload)
            ahead = n / rate_hz - (time.monotonic() - t_fuzz)
            if ahead > 0.002:
                time.sleep(ahead)
        fuzz_s = time.monotonic() - t_fuzz
        sock.close()
        time.sleep(2.0)  # let everything in flight arrive
        with watcher.lock:
            modes = dict(watcher.modes)
            watcher.modes = None
            last_status = watcher.status
        dead_during = procs.dead()
        checked, changed = watcher.check_commands()
        commands_sent = sum(len(v) for v in watcher.commands.values())

        # -- stop: coordinator first (its counters include everything), then the rest
        exit_codes = {}
        for name in (
            ["coordinator"] + ["agent-" + r for r in CLUSTER_ROBOTS] + ["gateway", "router"]
        ):
            exit_codes[name] = procs.stop(name)
    finally:
        if watcher is not None:
            watcher.close()
        if session is not None:
            session.close()
        procs.cleanup()

    observed = {}
    coordinator = counters_from_log(procs.log("coordinator"), "coordinator counters: ")
    observed["coordinator"] = coordinator["rejected"] if coordinator else None
    agents = {}
    for rid in CLUSTER_ROBOTS:
        c = counters_from_log(procs.log("agent-" + rid), "agent counters: ")
        agents[rid] = c
        observed["agent " + rid] = c["rejected"] if c else None
    gateway = counters_from_log(procs.log("gateway"), "gateway counters: ")
    observed["gateway"] = gateway["rejected"] if gateway else None

    unaccounted = {}
    for receiver in sorted(set(observed) | set(expected)):
        exp = dict(expected.get(receiver, {}))
        obs = observed.get(receiver)
        if obs is None:
            unaccounted[receiver] = "no counters in its log"
            continue
        diff = dict(
            (r, obs.get(r, 0) - exp.get(r, 0))
            for r in set(exp) | set(obs)
            if obs.get(r, 0) != exp.get(r, 0)
        )
        if diff:
            unaccounted[receiver] = diff
    crashes = len(dead_during) + sum(1 for code in exit_codes.values() if code != 0)
    total_expected = sum(sum(c.values()) for c in expected.values())
    summary = {
        "frames": n,
        "seed": seed,
        "control_injection": control,
        "sent": dict((t, dict(c)) for t, c in sorted(sent.items())),
        "regenerated": regenerated,
        "rejections": {
            "expected": dict((r, dict(c)) for r, c in sorted(expected.items())),
            "observed": observed,
            "unaccounted": unaccounted,
            "expected_total": total_expected,
        },
        "all_rejected": not unaccounted and total_expected == n,
        "link_counters": {
            "udp_agent_link_rejected": (agents.get(UDP_AGENT) or {}).get("link_rejected"),
            "inbox_overflowed": dict(
                [("coordinator", (coordinator or {}).get("inbox_overflowed"))]
                + [
                    ("agent " + r, (agents.get(r) or {}).get("inbox_overflowed"))
                    for r in CLUSTER_ROBOTS
                ]
            ),
            "gateway_forwarded": (gateway or {}).get("forwarded"),
        },
        "status_rejected": dict(
            (rid, e.get("rejected")) for rid, e in sorted(last_status.robots.items())
        )
        if last_status
        else None,
        "crashes": crashes,
        "died_during_run": dead_during,
        "exit_codes": exit_codes,
        "commands_changed": changed,
        "states_checked": checked,
        "coordinator_commands_seen": commands_sent,
        "modes_while_fuzzing": modes,
        "mode_always_running": set(modes) == {"running"},
        "fuzz_s": round(fuzz_s, 2),
        "wall_s": round(time.monotonic() - t_start, 2),
        "frames_per_s": round(n / fuzz_s, 1),
        "machine": machine(),
        "log_dir": log_dir,
    }
    return summary


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.fuzz_campaign",
        description="Hostile frames at a real cluster (router, coordinator, two zenoh "
        "agents, a gateway with a UDP agent); checks nothing crashes, no "
        "command changes and every frame is rejected and counted.",
    )
    parser.add_argument(
        "--frames", type=int, default=100000, help="frames to send in total (default: 100000)"
    )
    parser.add_argument("--seed", type=int, default=1, help="random seed (default: 1)")
    parser.add_argument(
        "--rate", type=float, default=2500.0, help="frames per second (default: 2500)"
    )
    parser.add_argument(
        "--log-dir", default=None, help="folder for the processes' logs (default: a temporary one)"
    )
    parser.add_argument("--json", action="store_true", help="print only the JSON summary")
    parser.add_argument(
        "--control",
        action="store_true",
        help="control run: half-way, also send r1 one valid, fresh command "
        "(seq 2**53-1); the checks must catch it (exit 1)",
    )
    args = parser.parse_args(argv)
    log_dir = args.log_dir or tempfile.mkdtemp(prefix="fuzz-campaign-")
    os.makedirs(log_dir, exist_ok=True)

    def say(text):
        if not args.json:
            print(text, file=sys.stderr, flush=True)

    summary = campaign(args.frames, args.seed, args.rate, log_dir, say, control=args.control)
    print(json.dumps(summary, indent=None if args.json else 2, sort_keys=True))
    ok = (
        summary["crashes"] == 0
        and summary["commands_changed"] == 0
        and summary["all_rejected"]
        and summary["mode_always_running"]
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
