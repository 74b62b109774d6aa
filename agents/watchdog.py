"""Command watchdog: which command may the agent still obey?

A command is accepted when it is newer than the last accepted one (stale or
duplicated commands are rejected and counted), by these rules (docs/protocol.md,
"Command order"):

* a command carries its coordinator's ``epoch`` (its start time, microseconds; -1 from
  a coordinator that sends none); a newer epoch is a restarted coordinator: accepted;
* within one epoch its ``seq`` must exceed the last accepted one, by at most
  :data:`MAX_SEQ_JUMP` (a forged ``seq`` far ahead is refused: it cannot make the real
  coordinator's next commands stale);
* once no command has been accepted for ``cmd_timeout_s`` (the robot has stopped by
  then), the high-water mark is forgotten: the next command is accepted whatever its
  epoch and ``seq`` (so one forged frame, a coordinator whose clock went back or a
  replayed stream can hold the robot stopped for at most that long).

An accepted command stays valid for ``min(cmd_timeout_s, ttl_s)`` seconds measured from
the *local receive time* (the sender's clock is never compared with ours).  When no valid
command remains the watchdog *trips*: the agent ramps its wheels to zero and raises the
``"watchdog"`` flag.  The next fresh command clears it.  Before the first command the
watchdog is tripped, so a robot never moves on its own.

Fault frames (:class:`FaultReplayWindow`, docs/protocol.md "Fault frame order") have a replay
window instead: no epoch (every ``cluster fault`` is its own sender), their ``seq`` is the
sender's wall clock in microseconds.

Pure: time comes in as arguments.  Brick-side module (Python 3.5).
"""

#: the most a command's ``seq`` may exceed the last accepted one of its epoch (the
#: coordinator numbers its commands to every robot in one sequence: 1000 robots for 1000
#: ticks, 25 s at 40 Hz)
MAX_SEQ_JUMP = 1000000


class CommandWatchdog(object):
    """Tracks the newest accepted command and whether it is still fresh.

    ``cmd_timeout_s`` (> 0) is the longest a command is obeyed after its arrival.
    Counters: ``accepted``, ``rejected_stale`` (not newer: an older epoch, or a ``seq``
    not above the last), ``rejected_jump`` (a ``seq`` more than :data:`MAX_SEQ_JUMP`
    ahead), ``trips`` (number of transitions into the tripped state).
    """

    __slots__ = (
        "cmd_timeout_s",
        "last_seq",
        "epoch",
        "_accepted_s",
        "rejected_jump",
        "refusal",
        "twist",
        "_expires_s",
        "_tripped",
        "accepted",
        "rejected_stale",
        "trips",
    )

    def __init__(self, cmd_timeout_s=0.25):
        if not cmd_timeout_s > 0.0:
            raise ValueError("cmd_timeout_s must be > 0, got %r" % (cmd_timeout_s,))
        self.cmd_timeout_s = float(cmd_timeout_s)
        self.last_seq = -1
        self.epoch = -1
        self._accepted_s = None
        self.rejected_jump = 0
        self.refusal = ""  # why the last command offered was refused ("" accepted)
        self.twist = (0.0, 0.0)
        self._expires_s = None
        self._tripped = True
        self.accepted = 0
        self.rejected_stale = 0
        self.trips = 0

    def offer(self, seq, twist, ttl_s, now_s, epoch=-1):
        """Offer a decoded command (``seq``, ``twist``, ``ttl_s``, its coordinator's
        ``epoch``) received at local time ``now_s``; True if accepted (the rules above)."""
        self.refusal = self._judge(seq, now_s, epoch)
        return self.refusal == "" and self._take(seq, twist, ttl_s, now_s, epoch)

    def _judge(self, seq, now_s, epoch):
        """Why a command (``seq``, ``epoch``) offered at ``now_s`` is refused:
        ``"stale_seq"``, ``"seq_jump"``, or ``""`` when it is accepted.  Counts."""
        quiet = self._accepted_s is None or now_s - self._accepted_s > self.cmd_timeout_s
        if quiet or epoch > self.epoch:
            return ""
        if epoch < self.epoch or seq <= self.last_seq:
            self.rejected_stale += 1
            return "stale_seq"
        if seq - self.last_seq > MAX_SEQ_JUMP:
            self.rejected_jump += 1
            return "seq_jump"
        return ""

    def _take(self, seq, twist, ttl_s, now_s, epoch):
        self.last_seq = seq
        self.epoch = epoch
        self._accepted_s = now_s
        self.twist = (float(twist[0]), float(twist[1]))
        self._expires_s = now_s + min(self.cmd_timeout_s, ttl_s)
        self.accepted += 1
        return True

    def check(self, now_s):
        """Return the twist to obey at ``now_s``, or None when tripped (stop the robot)."""
        fresh = self._expires_s is not None and now_s <= self._expires_s
        if fresh:
            self._tripped = False
            return self.twist
        if not self._tripped:
            self._tripped = True
            self.trips += 1
        return None

    @property
    def tripped(self):
        """True while no fresh command is available (as of the last :meth:`check`)."""
        return self._tripped


#: fault frames: how far (in ``seq``: the tools' wall-clock microseconds) below the newest
#: accepted one a frame not seen before is still taken (two tools sending at once), 10 s
FAULT_REPLAY_SPAN = 10000000
#: fault frames: how many accepted ``seq`` values are remembered to refuse a replay
FAULT_REPLAY_KEPT = 64
#: fault frames: the most a ``seq`` may exceed the newest accepted one (one hour of the
#: tools' microseconds): a forged frame far ahead cannot make the real tools' stale
FAULT_MAX_SEQ_JUMP = 3600000000
#: fault frames: the newest accepted ``seq`` is forgotten after this long without an
#: accepted fault frame, s (a forged or replayed frame can lock the tools out no longer)
FAULT_FORGET_S = 60.0


class FaultReplayWindow(object):
    """Which ``seq`` of a frame kind without an epoch (fault frames) is taken.

    A frame is refused as ``"replayed"`` if its ``seq`` was accepted before (among the
    last ``kept``), as ``"stale_seq"`` if it is ``span`` or more below the newest accepted
    one, as ``"seq_jump"`` if it exceeds the newest accepted one by more than
    ``max_jump``; the newest accepted ``seq`` (and with it every rule) is forgotten once
    no frame has been accepted for ``forget_after_s`` (s, local time).  :meth:`offer`
    says whether a frame is taken and records it; ``refusal`` is the reason of the last
    refusal ("" accepted); ``refused`` counts them by reason.
    """

    __slots__ = (
        "span",
        "kept",
        "max_jump",
        "forget_after_s",
        "newest",
        "refusal",
        "refused",
        "_seen",
        "_accepted_s",
    )

    def __init__(
        self,
        span=FAULT_REPLAY_SPAN,
        kept=FAULT_REPLAY_KEPT,
        max_jump=FAULT_MAX_SEQ_JUMP,
        forget_after_s=FAULT_FORGET_S,
    ):
        if not (span > 0 and kept > 0 and max_jump > 0 and forget_after_s > 0):
            raise ValueError("FaultReplayWindow bounds must be > 0")
        self.span = int(span)
        self.kept = int(kept)
        self.max_jump = int(max_jump)
        self.forget_after_s = float(forget_after_s)
        self.newest = None  # newest accepted seq (None: none, or forgotten)
        self.refusal = ""
        self.refused = {}
        self._seen = []  # accepted seqs, oldest first, at most ``kept``
        self._accepted_s = None

    def admit(self, seq, now_s, rejected, label="fault frame"):
        """:meth:`offer` ``seq`` at ``now_s``; on a refusal count it in ``rejected`` (a
        :class:`protocol.rejects.RejectCounter`) as ``fault_<refusal>``, naming ``label``
        and the seqs.  Returns True if the frame is taken."""
        if self.offer(seq, now_s):
            return True
        rejected.reject(
            "fault_" + self.refusal,
            "%s seq %d (newest accepted %d)" % (label, seq, self.newest),
        )
        return False

    def offer(self, seq, now_s):
        """Offer a frame's ``seq`` received at local time ``now_s`` (s); True if it is
        taken (and then remembered), False if refused (``refusal`` says why)."""
        seq = int(seq)
        if self._accepted_s is not None and now_s - self._accepted_s > self.forget_after_s:
            self.newest = None
            self._seen = []
        reason = ""
        if self.newest is not None:
            if seq in self._seen:
                reason = "replayed"
            elif seq <= self.newest - self.span:
                reason = "stale_seq"
            elif seq - self.newest > self.max_jump:
                reason = "seq_jump"
        self.refusal = reason
        if reason:
            self.refused[reason] = self.refused.get(reason, 0) + 1
            return False
        self._seen.append(seq)
        if len(self._seen) > self.kept:
            del self._seen[0]
        self.newest = seq if self.newest is None else max(self.newest, seq)
        self._accepted_s = now_s
        return True
