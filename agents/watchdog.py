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
  replayed stream can hold the robot stopped for at most that long).  It stays valid for
``min(cmd_timeout_s, ttl_s)`` seconds measured from the *local receive time* (the
sender's clock is never compared with ours).  When no valid command remains the
watchdog *trips*: the agent ramps its wheels to zero and raises the ``"watchdog"``
flag.  The next fresh command clears it.  Before the first command the watchdog is
tripped, so a robot never moves on its own.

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
