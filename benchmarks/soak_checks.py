"""The soak's invariant checkers (``benchmarks/soak.py``): pure, fed observations.

Nothing here reads a clock, a socket or a process: the soak hands every observation in,
so the unit tests (``tests/test_soak_invariants.py``) feed synthetic ones and show that
each checker *does* flag a violation.  A violation is a dict ``{"invariant", "robot",
"t_s", "detail"}`` (``t_s`` the agent's clock for state evidence, else the soak's).

* :class:`CommandChecker` -- from each robot's published ``state`` frames (and the
  ``cmd`` frames heard, for their ``ttl_s``):

  - ``obeyed_after_ttl``: a state without the ``watchdog`` flag whose applied command
    (``cmd_seq``) is provably older than its ``ttl_s``.  The evidence is on the agent's
    own clock (``State.t``): the command arrived before the first state reporting it was
    published, so ``t - t_first(cmd_seq)`` is a lower bound on its age at ``t``;
  - ``not_stopped``: a state without the flag whose command is provably older than
    ``cmd_timeout_s`` + one control period (the watchdog must have tripped by then);
  - ``moved_without_command``: a state without the flag that reports no command ever
    applied (``cmd_seq`` -1);
  - ``wheels_turning``: the flag has been up for ``stop_settle_s`` (ramp and brake) and a
    measured wheel speed still exceeds ``stopped_radps``.

* :class:`StateLedger` -- every state ``seq`` an agent published is received by the
  coordinator or counted lost by it.  The soak takes *checkpoints*: all agents frozen
  (nothing is being published), every fault clear, the coordinator's status counters per
  robot (``states``, ``lost``) and the ``seq`` of the newest state the coordinator has of
  each robot (the ``state_seq`` its commands carry).  States are numbered one by one, so
  between two checkpoints of the same coordinator and the same agent process, the agent
  published ``seq_k - seq_{k-1}`` states up to the newest one; the coordinator must account
  for exactly as many (``states + lost`` grew by that much): fewer is that many
  ``states_unaccounted``, more is a violation ``states_overcounted`` (it counted as
  lost what was never published).  An interval in which that robot's agent or the
  coordinator was restarted is not checked (states published while no coordinator runs
  can be counted by none; a killed agent cannot say what it published last): it is
  reported as excluded.  The end of the run is one more interval, closed by the agents'
  own count at exit (``agent counters``' ``state_seq``).

* :func:`recovery_summary`, :func:`rss_growth`, :func:`leftover_processes` -- the
  figures of the end of the run.
"""

from __future__ import annotations

import os
import statistics

#: float slack of the clock comparisons, s
EPS_S = 1e-6


def violation(invariant, robot, t_s, detail):
    """One violation record (see the module docstring)."""
    return {"invariant": invariant, "robot": robot, "t_s": round(float(t_s), 4), "detail": detail}


class CommandChecker:
    """The watchdog and ``ttl_s`` invariants, from states and commands (module docstring).

    ``cmd_timeout_s`` the agents' watchdog timeout, ``control_period_s`` their control
    period, ``stop_settle_s`` how long after the watchdog trips the wheels must be at rest,
    ``stopped_radps`` the largest measured wheel speed that counts as at rest, rad/s;
    ``default_ttl_s`` the ``ttl_s`` of a command whose frame was not heard (the
    coordinator's ``cmd_ttl_s``)."""

    def __init__(
        self, cmd_timeout_s, control_period_s, stop_settle_s, stopped_radps, default_ttl_s
    ):
        self.cmd_timeout_s = float(cmd_timeout_s)
        self.control_period_s = float(control_period_s)
        self.stop_settle_s = float(stop_settle_s)
        self.stopped_radps = float(stopped_radps)
        self.default_ttl_s = float(default_ttl_s)
        self.violations = []
        self.states = 0  # states checked
        self._ttl = {}  # (robot, cmd seq) -> ttl_s
        self._first = {}  # (robot, cmd seq) -> agent time of the first state reporting it
        self._last_t = {}  # robot -> agent time of its newest state checked
        self._tripped_at = {}  # robot -> agent time the watchdog flag went up (None: down)
        self.max_settled_radps = 0.0  # largest wheel speed of a settled stop seen
        self.max_obeyed_s = 0.0  # largest age (lower bound) of a command obeyed, s
        self.trips = 0  # watchdog flags raised after a command was obeyed

    def command(self, robot, seq, ttl_s):
        """A ``cmd`` frame for ``robot`` was heard: ``seq`` and its ``ttl_s`` (s)."""
        self._ttl[(robot, seq)] = float(ttl_s)
        if len(self._ttl) > 100000:  # (bounded: the oldest half goes)
            for key in list(self._ttl)[:50000]:
                del self._ttl[key]

    def forget(self, robot):
        """``robot``'s agent was restarted: its states start again (a new sender)."""
        self._last_t.pop(robot, None)
        self._tripped_at.pop(robot, None)

    def state(self, robot, msg):
        """Check one ``State`` ``msg`` of ``robot``; returns the new violations (a list)."""
        t = msg.t
        if t <= self._last_t.get(robot, float("-inf")):
            return []  # a duplicate or an older frame: already judged
        self._last_t[robot] = t
        self.states += 1
        found = []
        watchdog = "watchdog" in msg.flags
        key = (robot, msg.cmd_seq)
        first = self._first.setdefault(key, t) if msg.cmd_seq >= 0 else None
        if len(self._first) > 100000:
            for old in list(self._first)[:50000]:
                del self._first[old]
        if not watchdog:
            self._tripped_at[robot] = None
            if msg.cmd_seq < 0:
                found.append(
                    violation("moved_without_command", robot, t, "no watchdog flag, cmd_seq -1")
                )
            else:
                age_s = t - first  # a lower bound on the command's age at t
                self.max_obeyed_s = max(self.max_obeyed_s, age_s)
                ttl_s = self._ttl.get(key, self.default_ttl_s)
                limit_s = self.cmd_timeout_s + self.control_period_s
                if age_s > limit_s + EPS_S:
                    found.append(
                        violation(
                            "not_stopped",
                            robot,
                            t,
                            "command %d obeyed %.3f s after it arrived (watchdog: %.3f s + "
                            "one period %.3f s)"
                            % (msg.cmd_seq, age_s, self.cmd_timeout_s, self.control_period_s),
                        )
                    )
                elif age_s > ttl_s + EPS_S:
                    found.append(
                        violation(
                            "obeyed_after_ttl",
                            robot,
                            t,
                            "command %d obeyed %.3f s after it arrived (ttl_s %.3f s)"
                            % (msg.cmd_seq, age_s, ttl_s),
                        )
                    )
        else:
            since = self._tripped_at.get(robot, t)
            if since is None:  # (it was obeying a command)
                self.trips += 1
                since = t
            self._tripped_at[robot] = since
            if t - since >= self.stop_settle_s:
                speed = max(abs(w) for w in msg.wheel_speeds)
                self.max_settled_radps = max(self.max_settled_radps, speed)
                if speed > self.stopped_radps:
                    found.append(
                        violation(
                            "wheels_turning",
                            robot,
                            t,
                            "watchdog up for %.3f s, a wheel still turns at %.2f rad/s "
                            "(at rest: <= %.2f)" % (t - since, speed, self.stopped_radps),
                        )
                    )
        self.violations += found
        return found


class StateLedger:
    """State accounting between checkpoints (module docstring)."""

    def __init__(self):
        self.unaccounted = 0
        self.checked = 0  # states published in checked intervals
        self.excluded = 0  # intervals not checked (a restart in them)
        self.intervals = 0
        self.violations = []
        self._last = {}  # robot -> (coordinator id, agent id, newest seq, states + lost)

    def checkpoint(self, t_s, coordinator, agents, newest_seq, counters):
        """One checkpoint at soak time ``t_s``: ``coordinator`` an id of the coordinator
        process, ``agents`` robot -> an id of its agent process, ``newest_seq`` robot ->
        the ``seq`` of the coordinator's newest state of it, ``counters`` robot ->
        ``(states, lost)`` from the coordinator's status.  A robot missing from either is
        not judged at this checkpoint (its interval goes on to the next one).  Returns the
        new violations."""
        found = []
        for robot, agent in agents.items():
            seq = newest_seq.get(robot)
            count = counters.get(robot)
            if seq is None or count is None:
                continue
            total = count[0] + count[1]
            before = self._last.get(robot)
            self._last[robot] = (coordinator, agent, seq, total)
            if before is None:
                continue
            c0, a0, seq0, total0 = before
            published = seq - seq0
            if c0 != coordinator or a0 != agent:
                self.excluded += 1
                continue
            found += self._interval(t_s, robot, published, total - total0)
        self.violations += found
        return found

    def close(self, t_s, robot, agent, final_seq, counters):
        """The last interval of ``robot``: its agent ``agent`` said at exit that its newest
        state was ``final_seq``; ``counters`` ``(states, lost)`` of the coordinator's
        status after that.  Returns the new violations."""
        before = self._last.pop(robot, None)
        if before is None or final_seq is None or counters is None:
            return []
        c0, a0, seq0, total0 = before
        if a0 != agent:
            self.excluded += 1
            return []
        found = self._interval(t_s, robot, final_seq - seq0, counters[0] + counters[1] - total0)
        self.violations += found
        return found

    def _interval(self, t_s, robot, published, accounted):
        self.intervals += 1
        self.checked += max(0, published)
        if accounted < published:
            self.unaccounted += published - accounted
            return [
                violation(
                    "states_unaccounted",
                    robot,
                    t_s,
                    "%d states published, the coordinator received or counted lost %d"
                    % (published, accounted),
                )
            ]
        if accounted > published:
            return [
                violation(
                    "states_overcounted",
                    robot,
                    t_s,
                    "%d states published, the coordinator accounted for %d"
                    % (published, accounted),
                )
            ]
        return []


def recovery_summary(recoveries):
    """``{kind: {"count", "p50_s", "max_s"}}`` of ``recoveries`` (kind -> list of
    seconds; a None entry: never recovered, counted, not in the figures)."""
    out = {}
    for kind, values in sorted(recoveries.items()):
        done = sorted(v for v in values if v is not None)
        out[kind] = {
            "count": len(values),
            "recovered": len(done),
            "p50_s": round(statistics.median(done), 3) if done else None,
            "max_s": round(done[-1], 3) if done else None,
        }
    return out


def rss_growth(samples, warmup_s, min_span_s):
    """RSS growth of each process after its warm-up: ``samples`` name -> list of
    ``(seconds since the process started, VmRSS kB)``.  Returns name -> ``{"start_kb",
    "end_kb", "growth", "span_s"}`` (``growth`` the fraction end / start - 1, from the
    first sample at or after ``warmup_s`` to the last) for the processes that lived at
    least ``min_span_s`` past their warm-up; the others are left out.  ``late_growth`` is
    the growth over the second half of that span (how much is still going on)."""
    out = {}
    for name, series in sorted(samples.items()):
        after = [(t, kb) for t, kb in series if t >= warmup_s]
        if len(after) < 2 or after[-1][0] - after[0][0] < min_span_s:
            continue
        start, end = after[0][1], after[-1][1]
        middle_s = 0.5 * (after[0][0] + after[-1][0])
        middle = [kb for t, kb in after if t >= middle_s][0]
        out[name] = {
            "start_kb": start,
            "end_kb": end,
            "growth": round(end / start - 1.0, 4),
            "late_growth": round(end / middle - 1.0, 4),
            "span_s": round(after[-1][0] - after[0][0], 1),
        }
    return out


def read_rss_kb(pid, proc="/proc"):
    """VmRSS of process ``pid`` in kB from ``/proc/<pid>/status`` (None: gone)."""
    try:
        with open(os.path.join(proc, str(pid), "status")) as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def leftover_processes(sessions, parent, proc="/proc"):
    """Processes still alive (zombies included: not reaped) that belong to the soak:
    whose session id is one of ``sessions`` (the children's pids; each child leads its
    own session) or whose parent is ``parent``.  Returns a list of ``"pid name"``."""
    sessions = set(int(s) for s in sessions)
    out = []
    try:
        entries = os.listdir(proc)
    except OSError:
        return out
    for entry in entries:
        if not entry.isdigit():
            continue
        try:
            with open(os.path.join(proc, entry, "stat")) as fh:
                text = fh.read()
        except OSError:
            continue
        # pid (comm) state ppid pgrp session ...: comm may hold spaces and parentheses
        name = text[text.index("(") + 1 : text.rindex(")")]
        fields = text[text.rindex(")") + 2 :].split()
        ppid, sid = int(fields[1]), int(fields[3])
        if sid in sessions or ppid == parent:
            out.append("%s %s (%s)" % (entry, name, fields[0]))
    return sorted(out)
