"""Windowed receive rate and loss of one sender's frames, from their ``seq`` gaps.

:class:`SeqWindow` is the one definition of the ``rate_hz``, ``loss`` and (windowed)
``lost`` figures of a robot's states: the coordinator's status
(:class:`coordinator.track.RobotTrack`) and ``cluster watch``
(:mod:`clusterspace.watch`) both compute them with it, so the two columns the watch shows
side by side mean the same thing (they differ only by where the states were received, and
the coordinator counts only the states it accepted: a late one whose ``seq`` does not
advance is rejected there, so it is lost for the coordinator and not for the watch).

The meaning, at local time ``now_s`` (s), over the window ``(now_s - window_s, now_s]``:

* ``rate_hz``: distinct states (``seq`` values) received in the window per second of the
  window's span, the span being ``window_s`` or, if shorter, the time since the first state
  after the window started (created or restarted); None (unknown) while that span is
  shorter than ``min_span_s`` (a rate from two states 1 ms apart is noise), so also before
  the first state;
* ``lost``: ``(max seq - low + 1) - distinct seqs`` of the states received in the
  window, and ``loss = lost / (max seq - low + 1)``, ``low`` being the lowest seq in the
  window or, if lower, the one after the newest seq received before the window (since the
  window started): the seqs missing between the last state before the window and the
  first in it count too, so a silence longer than the window is not hidden once states
  resume (it counts until the first state after it leaves the window); duplicates and
  reordering are not loss; None (unknown) when no state was received in the window.
  States lost during a silence count once states resume;
* a ``seq`` more than ``restart_gap`` below the newest one in the window (in an empty
  window: the newest before it) is a restarted
  sender (its numbering starts again): the window starts afresh with it
  (:meth:`SeqWindow.add` says so), and so is a ``seq`` more than ``restart_jump`` above
  it (a restarted live sender numbers from its start time in microseconds, so its
  ``seq`` jumps *up*: no sender publishes that many frames within a window);
  :meth:`SeqWindow.reset` does the same on the caller's own evidence (the coordinator: a
  new incarnation of the robot, :meth:`coordinator.track.RobotTrack.restart`).

Receive times must not go backwards; one that does is taken as the newest time so far.
Pure: time is an argument.  The window is kept in two :mod:`array` arrays (no container the
garbage collector has to walk: at 1000 robots the coordinator's windows were ~11 ms of
every full collection when they were deques of tuples).
"""

from __future__ import annotations

import array
import bisect

#: default window of the figures, s
WINDOW_S = 2.0
#: default shortest span a rate is computed over, s
MIN_RATE_SPAN_S = 0.2
#: default: a seq this far below the newest one in the window is a restarted sender
RESTART_SEQ_GAP = 50
#: default: a seq this far above the newest one in the window is a restarted sender (more
#: frames than 1 kHz for 100 s; a live sender's seq starts at its start time in us)
RESTART_SEQ_JUMP = 100000


#: the fastest an agent publishes states (its ``state_period_s`` is at least 1 ms), Hz: a
#: ``seq`` further ahead than that rate since the sender's newest frame allows is not that
#: sender's next frame (a restarted agent, numbering from its start time in microseconds,
#: or a forged frame); the coordinator and ``cluster watch`` both judge by it
MAX_STATE_RATE_HZ = 1000.0
#: frames a ``seq`` may skip on top of that (start-up, clock granularity)
STATE_JUMP_SLACK = 1000


def implausible_jump(seq: int, newest_seq: int, elapsed_s: float) -> bool:
    """True if ``seq`` skips more frames after ``newest_seq`` than a sender can have
    published in the ``elapsed_s`` seconds since it (:data:`MAX_STATE_RATE_HZ` plus
    :data:`STATE_JUMP_SLACK`)."""
    allowed = MAX_STATE_RATE_HZ * max(0.0, elapsed_s) + STATE_JUMP_SLACK
    return seq - newest_seq - 1 > allowed


class SeqWindow:
    """The ``(receive time, seq)`` of one sender's frames of the last ``window_s`` (s),
    and their rate and loss (see the module docstring for the exact meaning)."""

    __slots__ = (
        "window_s",
        "min_span_s",
        "restart_gap",
        "restart_jump",
        "start_s",
        "_times",
        "_seqs",
        "_increasing",
        "_before",
    )

    def __init__(
        self,
        window_s: float = WINDOW_S,
        min_span_s: float = MIN_RATE_SPAN_S,
        restart_gap: int = RESTART_SEQ_GAP,
        restart_jump: int = RESTART_SEQ_JUMP,
    ) -> None:
        self.window_s = float(window_s)
        self.min_span_s = float(min_span_s)
        self.restart_gap = int(restart_gap)
        self.restart_jump = int(restart_jump)
        #: receive time of the first frame since the window started (s), None before it
        self.start_s: float | None = None
        self._times = array.array("d")  # receive times, oldest first
        self._seqs = array.array("q")  # their seqs
        self._increasing = True  # every seq above the one before it (the usual case)
        self._before: int | None = None  # newest seq that left the window, None: none

    def reset(self) -> None:
        """Start afresh: forget every frame (a restarted sender); the next :meth:`add`
        starts the span of the rate."""
        del self._times[:], self._seqs[:]
        self._increasing = True
        self._before = None
        self.start_s = None

    def add(self, now_s: float, seq: int) -> int | None:
        """Record a frame ``seq`` received at ``now_s`` (s).  Returns the newest seq of the
        window (of an empty window: the newest before it) it discarded if ``seq`` is more
        than ``restart_gap`` below it or more than
        ``restart_jump`` above it (a restarted sender: the window starts afresh with this
        frame), else None."""
        restarted = None
        self._trim(now_s)
        times, seqs = self._times, self._seqs
        if not seqs and self._before is not None:  # after a silence: compare with that
            if seq + self.restart_gap < self._before or seq > self._before + self.restart_jump:
                restarted = self._before
                self.reset()
        elif seqs:
            newest = seqs[-1] if self._increasing else max(seqs)
            if seq + self.restart_gap < newest or seq > newest + self.restart_jump:
                restarted = newest
                self.reset()
            else:
                now_s = max(now_s, times[-1])
                if seq <= seqs[-1]:
                    self._increasing = False
        if self.start_s is None:
            self.start_s = now_s
        times.append(now_s)
        seqs.append(seq)
        return restarted

    def _trim(self, now_s: float) -> None:
        """Drop the frames received at or before ``now_s - window_s``."""
        times = self._times
        horizon = now_s - self.window_s
        if times and times[0] <= horizon:
            old = bisect.bisect_right(times, horizon)
            seqs = self._seqs
            gone = seqs[old - 1] if self._increasing else max(seqs[:old])
            if self._before is None or gone > self._before:
                self._before = gone
            del times[:old], seqs[:old]
            if not times:
                self._increasing = True

    def _figures(self, now_s: float) -> tuple[int, int]:
        """``(distinct seqs, max seq - min seq + 1)`` in the window at ``now_s``."""
        self._trim(now_s)
        seqs = self._seqs
        if not seqs:
            return 0, 0
        before = self._before
        if self._increasing:
            low = seqs[0] if before is None else min(seqs[0], before + 1)
            return len(seqs), seqs[-1] - low + 1
        distinct = len(set(seqs))
        low, high = min(seqs), max(seqs)
        if before is not None and before + 1 < low:
            low = before + 1
        if distinct == len(seqs) and all(a < b for a, b in zip(seqs, seqs[1:])):
            self._increasing = True  # the disorder has left the window
        return distinct, high - low + 1

    def received(self, now_s: float) -> int:
        """Distinct seqs received in the window at ``now_s``."""
        return self._figures(now_s)[0]

    def rate_hz(self, now_s: float) -> float | None:
        """Distinct states received per second over the window at ``now_s`` (or since the
        window started, if that is shorter); None while that span is below
        ``min_span_s``."""
        self._trim(now_s)
        if self.start_s is None:
            return None
        span_s = min(self.window_s, now_s - self.start_s)
        if span_s < self.min_span_s:
            return None
        return self._figures(now_s)[0] / span_s

    def lost(self, now_s: float) -> int | None:
        """Seqs missing in the window at ``now_s`` (between its lowest seq -- or the one
        after the newest before the window, if lower -- and its highest); None when the
        window holds no frame."""
        distinct, expected = self._figures(now_s)
        return expected - distinct if expected else None

    def loss(self, now_s: float) -> float | None:
        """Fraction (0..1) of the seqs between the window's lowest (or the one after the
        newest before the window, if lower) and its highest that did not arrive, at
        ``now_s``; None when the window holds no frame."""
        distinct, expected = self._figures(now_s)
        return (expected - distinct) / float(expected) if expected else None
