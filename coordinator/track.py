"""What the coordinator knows about one robot: :class:`RobotTrack`.

Its newest state and when it arrived, the windowed state rate and loss
(:class:`protocol.seq_window.SeqWindow`, the definition ``cluster watch`` uses too), the
cumulative count of states lost in ``seq`` gaps, the command round trip (command sent -> the first
state that echoes its ``seq`` as applied), the delay-compensated pose, and whether the safety
filter changed its command at the newest tick (``safety_active``, set by the runtime).  All
times are on the coordinator's clock and passed in (s); nothing here reads a clock or does I/O.
"""

from __future__ import annotations

import collections
import math

from protocol.mathutil import integrate_arc
from protocol.messages import Info, State
from protocol.seq_window import SeqWindow, implausible_jump

#: window of the per-robot state rate and loss figures, s
RATE_WINDOW_S = 2.0
#: command round-trip samples kept per robot (the median is used)
RTT_SAMPLES = 15
#: send times of the newest commands kept per robot (for the round trip)
SENT_MEMORY = 128
#: longest forward prediction of the delay compensation, s
MAX_PREDICTION_S = 0.5


class RobotTrack:
    """What the coordinator knows about one robot (all times on the coordinator clock)."""

    __slots__ = (
        "robot_id",
        "state",
        "received_s",
        "truth",
        "truth_seq",
        "states",
        "rejected",
        "cmd_seq_sent",
        "present",
        "info",
        "body_radius_m",
        "safety_active",
        "member",
        "info_requested_s",
        "lost",
        "window",
        "_rtt_samples",
        "_sent",
        "_echoed_cmd_seq",
        "fault_text",
        "rejoined_until_s",
    )

    def __init__(self, robot_id: str) -> None:
        self.robot_id = robot_id
        self.state: State | None = None  # newest decoded State
        self.received_s: float | None = None  # local receive time of ``state``
        # newest ground-truth pose (sim backends), never used for control
        self.truth: tuple[float, float, float] | None = None
        self.truth_seq: int | None = None  # seq of the truth frame that gave ``truth``
        self.states = 0
        self.rejected = 0
        self.cmd_seq_sent = -1
        self.present = False  # liveliness token alive
        self.info: Info | None = None  # newest decoded Info
        self.body_radius_m: float | None = None  # from its info (None: not reported)
        # the safety filter changed its newest command (the runtime sets it every tick;
        # the status's ``safety``)
        self.safety_active = False
        # its place in the formation: True while it is one of the formation's robots (the
        # status's ``member``; False for a robot the formation re-formed without)
        self.member = True
        self.info_requested_s: float = -math.inf
        self.lost = 0  # states missing from seq gaps, cumulative
        self.fault_text = ""  # the robot's active fault (from its info), "" none
        self.rejoined_until_s = -math.inf  # token came back: till then a seq may restart
        # the accepted states of the last RATE_WINDOW_S (arrays, and below a plain dict of
        # numbers: nothing a garbage collection has to walk, which at 1000 robots was
        # ~11 ms of every full collection)
        self.window = SeqWindow(RATE_WINDOW_S)
        self._rtt_samples: collections.deque[float] = collections.deque(maxlen=RTT_SAMPLES)
        self._sent: dict[int, float] = {}  # cmd seq -> send time, oldest first
        self._echoed_cmd_seq: int | None = None

    def age_s(self, now_s: float) -> float:
        """Seconds since the newest state arrived (inf before the first)."""
        return math.inf if self.received_s is None else now_s - self.received_s

    def accept(self, msg: State, now_s: float) -> None:
        """Take ``msg`` (a State whose ``seq`` advanced) as the newest state."""
        if self.state is not None:
            self.lost += max(0, msg.seq - self.state.seq - 1)
        self.state = msg
        self.received_s = now_s
        self.states += 1
        self.window.add(now_s, msg.seq)
        if msg.cmd_seq != self._echoed_cmd_seq:
            self._echoed_cmd_seq = msg.cmd_seq
            sent_s = self._sent.get(msg.cmd_seq)
            if sent_s is not None:  # first state that reports this command applied
                self._rtt_samples.append(now_s - sent_s)

    def implausible(self, seq: int, now_s: float) -> bool:
        """True if state ``seq`` received at ``now_s`` skips more states than the robot can
        have published since its newest one (:func:`protocol.seq_window.implausible_jump`),
        so it is not the same incarnation's next state.  False before the first state."""
        if self.state is None or self.received_s is None:
            return False
        return implausible_jump(seq, self.state.seq, now_s - self.received_s)

    def restart(self) -> None:
        """Forget the previous incarnation's states (its ``seq`` numbering)."""
        self.state = None
        self.received_s = None
        self.truth_seq = None
        self.window.reset()
        self._echoed_cmd_seq = None
        self.rejoined_until_s = -math.inf

    def sent(self, seq: int, now_s: float) -> None:
        """Remember that command ``seq`` left at ``now_s``."""
        sent = self._sent
        sent[seq] = now_s
        if len(sent) > SENT_MEMORY:
            del sent[next(iter(sent))]

    def rate_hz(self, now_s: float) -> float | None:
        """States received per second over the last ``RATE_WINDOW_S`` (or since the first,
        if shorter; None for the first 0.2 s): :meth:`SeqWindow.rate_hz`."""
        return self.window.rate_hz(now_s)

    def loss(self, now_s: float) -> float | None:
        """Fraction of the states sent in the last ``RATE_WINDOW_S`` that did not arrive,
        from ``seq`` gaps (None when none arrived in it): :meth:`SeqWindow.loss`."""
        return self.window.loss(now_s)

    @property
    def rtt_s(self) -> float | None:
        """Median command round trip (command sent -> first state reporting it applied),
        s; None before the first sample."""
        if not self._rtt_samples:
            return None
        ordered = sorted(self._rtt_samples)
        return ordered[len(ordered) // 2]

    def predicted_pose(self, now_s: float, loop_s: float = 0.0) -> tuple[float, float, float]:
        """The newest pose moved forward along an exact arc with the measured twist, by
        the state's age here plus half of what the command round trip exceeds ``loop_s``
        (the coordinator's control period: the wait for its tick, which the round trip
        includes on any network), capped at ``MAX_PREDICTION_S``; returns ``(x m, y m,
        theta rad)``.  Only for a track that has a state.

        Chosen in the lockstep simulator (docs/resilience.md, PD, RMS centre error after
        10 s): age + half the round trip cut the error at 50 ms each way from 6.3 to
        1.3 mm but cost 1.3 mm on a clean network; minus one period it is 0.32 mm at
        50 ms, 0.65 mm at 200 ms (21.5 mm without) and 0.57 mm on a clean network (0.46
        mm without); the whole round trip over-corrects."""
        state = self.state
        assert state is not None, "predicted_pose of a robot that never reported"
        x_m, y_m, theta_rad = state.pose
        excess_s = max(0.0, (self.rtt_s or 0.0) - loop_s)
        horizon_s = min(MAX_PREDICTION_S, self.age_s(now_s) + 0.5 * excess_s)
        v_mps, w_radps = state.twist
        return integrate_arc(x_m, y_m, theta_rad, v_mps * horizon_s, w_radps * horizon_s)
