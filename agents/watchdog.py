"""Command watchdog: which command may the agent still obey?

A command is accepted when its ``seq`` is newer than the last accepted one (stale
or duplicated commands are rejected and counted).  It stays valid for
``min(cmd_timeout_s, ttl_s)`` seconds measured from the *local receive time* (the
sender's clock is never compared with ours).  When no valid command remains the
watchdog *trips*: the agent ramps its wheels to zero and raises the ``"watchdog"``
flag.  The next fresh command clears it.  Before the first command the watchdog is
tripped, so a robot never moves on its own.

Pure: time comes in as arguments.  Brick-side module (Python 3.5).
"""


class CommandWatchdog(object):
    """Tracks the newest accepted command and whether it is still fresh.

    ``cmd_timeout_s`` (> 0) is the longest a command is obeyed after its arrival.
    Counters: ``accepted``, ``rejected_stale`` (seq not newer), ``trips`` (number of
    transitions into the tripped state).
    """

    __slots__ = (
        "cmd_timeout_s",
        "last_seq",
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
        self.twist = (0.0, 0.0)
        self._expires_s = None
        self._tripped = True
        self.accepted = 0
        self.rejected_stale = 0
        self.trips = 0

    def offer(self, seq, twist, ttl_s, now_s):
        """Offer a decoded command received at local time ``now_s``; True if accepted."""
        if seq <= self.last_seq:
            self.rejected_stale += 1
            return False
        self.last_seq = seq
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
