"""A soak with chaos: a live cluster under every fault the project knows, invariants checked.

``python -m benchmarks.soak [--duration S] [--robots N] [--seed K] [--json] [--log-dir DIR]``

starts a real zenoh router (``cluster router``), the coordinator and ``N`` simulated agents
(default 4), each its own process on loopback; robot ``r1`` reaches the router through the
standard-library TCP proxy of ``tests/integration/tcp_proxy.py``.  It then injects faults
for ``--duration`` seconds of chaos and checks, all the time, the invariants of
:mod:`benchmarks.soak_checks` (from the states, commands and statuses it hears on its own
zenoh sessions, and the processes it supervises).

Schedule (seeded: ``--seed K``, default a random seed; printed first, and every fault as it
is injected, on stderr; the JSON repeats it): after a warm-up (the cluster ``running`` plus
``WARMUP_S``), faults come one at a time, in *rounds*: each round is every kind of
:data:`KINDS` once, in an order shuffled by the seeded generator.  For each fault:

1. a checkpoint (all agents frozen for ``FREEZE_S``; the coordinator's counters and its
   newest state ``seq`` of every robot, from its commands' ``state_seq``, taken:
   :class:`benchmarks.soak_checks.StateLedger`);
2. a clean gap drawn from ``GAP_S``;
3. the fault, on a robot drawn at random (SIGKILL-and-restart never hits ``r1``, the
   proxied robot, so one agent lives the whole run), held for a time drawn from ``HOLD_S``:

   * ``delay`` / ``loss`` / ``duplicate`` / ``partition``: a ``fault`` frame as ``cluster
     fault set`` sends it (random direction and size), cleared (``{}``) at the end;
   * ``sigstop``: SIGSTOP of an agent, SIGCONT at the end;
   * ``agent_restart``: SIGKILL of an agent, a new agent process after the hold;
   * ``coordinator_restart``: SIGKILL of the coordinator, a new one after the hold;
   * ``router_restart``: SIGKILL of the router, a new one on the same port after the hold;
   * ``proxy_cut`` / ``proxy_blackhole``: r1's proxy cut (connections closed, new ones
     refused) or blackholed (connections open, nothing forwarded), restored at the end;

4. the recovery: seconds from the end of the fault (the frame clearing it, SIGCONT, the
   link restored, the new process started, the new router listening) to the first status
   ``running`` with every robot ``ok``, against :data:`RECOVERY_LIMIT_S` (a slower one is
   an invariant violation ``recovery_slow``; none within ``RECOVERY_TIMEOUT_S``:
   ``no_recovery``).

The chaos ends at the first fault boundary after ``--duration`` s.  Then the agents are
stopped (SIGTERM: each logs its ``agent counters`` with ``state_seq``, the newest state
it published, which closes the state accounting), the coordinator, the router and the
proxy; every child must be gone and reaped (:func:`benchmarks.soak_checks.leftover_processes`
over ``/proc``: nothing left in the children's sessions, no zombie).  A child that exits
when the soak did not kill it is a violation ``process_exited``.  RSS (``VmRSS``) of every
process is sampled each ``RSS_PERIOD_S``; a process that lived ``RSS_MIN_SPAN_S`` past
``RSS_WARMUP_S`` must not grow by ``RSS_LIMIT`` or more (``rss_growth``).

Output (``--json``: one object on stdout; else a summary): ``faults_injected`` (kind ->
count), ``invariant_violations`` (list, empty when clean), ``states_unaccounted``,
``recoveries`` (kind -> ``count``, ``recovered``, ``p50_s``, ``max_s``), ``processes_left``
(a count; each one is also a violation ``process_left``), ``rss_growth``
(process -> growth fraction), and for the record ``seed``, ``schedule``, ``limits``,
``checks`` (how much was checked) and ``rss`` (the RSS figures).  The exit status is 1 when
any invariant was violated or a process is left, 0 otherwise; SIGTERM or Ctrl-C stops the
run cleanly (children stopped and reaped) with a violation ``interrupted``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import random
import signal
import sys
import tempfile
import threading
import time

from benchmarks.soak_checks import (
    CommandChecker,
    StateLedger,
    leftover_processes,
    read_rss_kb,
    recovery_summary,
    rss_growth,
    violation,
)

#: recovery after a cut or blackholed link returns (docs/resilience.md, issue 19), s
LINK_RECOVERY_S = 1.5
#: recovery after a restarted router listens again on its port, s
ROUTER_RECOVERY_S = 2.5
#: recovery after a network fault frame is cleared or a frozen agent resumes
#: (docs/resilience.md: 0.05 s measured after a partition, 0.02 s after SIGCONT), s
NET_RECOVERY_S = 1.0
#: recovery after a new agent or coordinator process is started: Python start-up, the
#: zenoh session and the first states included (docs/resilience.md: 0.95 s and 1.26 s on
#: an idle machine; this one is shared, so the limit is a generous bound), s
PROCESS_RECOVERY_S = 10.0

KINDS = (
    "delay",
    "loss",
    "duplicate",
    "partition",
    "sigstop",
    "agent_restart",
    "coordinator_restart",
    "router_restart",
    "proxy_cut",
    "proxy_blackhole",
)
RECOVERY_LIMIT_S = {
    "delay": NET_RECOVERY_S,
    "loss": NET_RECOVERY_S,
    "duplicate": NET_RECOVERY_S,
    "partition": NET_RECOVERY_S,
    "sigstop": NET_RECOVERY_S,
    "agent_restart": PROCESS_RECOVERY_S,
    "coordinator_restart": PROCESS_RECOVERY_S,
    "router_restart": ROUTER_RECOVERY_S,
    "proxy_cut": LINK_RECOVERY_S,
    "proxy_blackhole": LINK_RECOVERY_S,
}
#: no ``running`` this long after a fault ended: given up (``no_recovery``), s
RECOVERY_TIMEOUT_S = 30.0
#: the agents' defaults (agents/config.py): watchdog timeout and control period, s
CMD_TIMEOUT_S = 0.25
CONTROL_PERIOD_S = 0.01
#: ``ttl_s`` the soak's coordinator gives its commands (``cmd_ttl_s``; below the
#: watchdog's timeout, so that the ttl rule is checked apart from the watchdog's), s
CMD_TTL_S = 0.2
#: after the watchdog trips, the wheels are at rest within this (ramp at 200 rad/s^2
#: from at most 15 rad/s: 0.075 s, then the brake), s; and "at rest" is at most this
#: measured wheel speed, rad/s
STOP_SETTLE_S = 0.3
STOPPED_RADPS = 0.5
#: seconds of a clean cluster before the first fault
WARMUP_S = 3.0
#: ranges the schedule draws from: clean gap before a fault, how long it is held, s
GAP_S = (0.3, 1.5)
HOLD_S = (0.5, 2.5)
#: a checkpoint freezes the agents this long (well under the coordinator's
#: state_timeout_s, 0.3 s), s
FREEZE_S = 0.12
#: RSS: sampling period, the warm-up left out of each process's figure, the span past
#: it a process must have lived to be judged, the growth limit (fraction)
RSS_PERIOD_S = 1.0
RSS_WARMUP_S = 10.0
RSS_MIN_SPAN_S = 15.0
RSS_LIMIT = 0.10
#: the proxied robot (never killed: it lives the whole run)
PROXIED = "r1"


def log(text):
    print("soak: " + text, file=sys.stderr, flush=True)


class Observer:
    """The soak's own zenoh session: every ``state`` and ``cmd`` frame of the cluster,
    decoded, queued for the main thread (:meth:`drain`), and the ``state_seq`` of each
    robot's newest command (:meth:`coordinator_seqs`)."""

    def __init__(self, router, cluster):
        from protocol import codec, keys
        from protocol.zenoh_link import make_config, open_session

        self._codec = codec
        self.session = open_session(make_config("client", connect=[router]))
        self._lock = threading.Lock()
        self._states = collections.deque()
        self._cmds = collections.deque()
        self.coordinator_seq = {}  # robot -> (receive time s, Cmd state_seq) of its newest cmd
        self.bad = 0
        self._subs = [
            self.session.declare_subscriber(keys.robot_wildcard(cluster, "state"), self._on_state),
            self.session.declare_subscriber(keys.robot_wildcard(cluster, "cmd"), self._on_cmd),
        ]

    def _on_state(self, sample):
        try:
            msg = self._codec.decode(sample.payload.to_bytes(), expected_kind="state")
        except ValueError:
            self.bad += 1
            return
        with self._lock:
            self._states.append(msg)

    def _on_cmd(self, sample):
        extras = {}
        try:
            msg = self._codec.decode(sample.payload.to_bytes(), expected_kind="cmd", extras=extras)
        except ValueError:
            self.bad += 1
            return
        with self._lock:
            self._cmds.append(msg)
            # the coordinator's newest state of the robot when it computed this command
            self.coordinator_seq[msg.id] = (time.monotonic(), extras.get("state_seq", -1))

    def drain(self):
        """``(commands, states)`` heard since the last call (lists of messages)."""
        with self._lock:
            cmds, self._cmds = list(self._cmds), collections.deque()
            states, self._states = list(self._states), collections.deque()
        return cmds, states

    def coordinator_seqs(self, t_min):
        """robot -> the ``state_seq`` of its newest command heard after ``t_min`` (the
        coordinator's newest state of it then; robots without one left out)."""
        with self._lock:
            return {
                rid: seq
                for rid, (t, seq) in self.coordinator_seq.items()
                if t >= t_min and seq >= 0
            }

    def close(self):
        try:
            self.session.close()
        except Exception:  # noqa: BLE001 - closing must never raise
            pass


class Soak:
    """One soak run (module docstring): ``robots`` count, ``seed``, ``duration_s`` of
    chaos, ``log_dir`` for the children's logs."""

    def __init__(self, robots, seed, duration_s, log_dir):
        from clusterspace.bench.common import free_port
        from clusterspace.uplan import plan_from_robots

        self.rng = random.Random(seed)
        self.seed = seed
        self.duration_s = duration_s
        self.log_dir = log_dir
        plan = plan_from_robots(robots)  # what `cluster up --robots N` runs
        self.ids = [rid for rid, _pose in plan.robots]
        self.poses = dict(plan.robots)
        self.coordinator_set = list(plan.coordinator_set) + ["cmd_ttl_s=%r" % CMD_TTL_S]
        self.port = free_port()
        self.router = "tcp/127.0.0.1:%d" % self.port
        self.cluster = "soak%d" % self.port
        self.proxy = None
        self.children = []  # every Child ever started
        self.killed = set()  # ids of the children the soak killed or stopped
        self.current = {}  # role ("router", "coordinator", robot id) -> Child
        self.incarnation = collections.Counter()  # role -> processes started
        self.started_s = {}  # id(child) -> monotonic start time
        self.rss = collections.defaultdict(list)  # label -> [(age s, kB)]
        self.violations = []
        self.recoveries = collections.defaultdict(list)
        self.faults = collections.Counter()
        self.schedule = []
        self.checker = CommandChecker(
            CMD_TIMEOUT_S, CONTROL_PERIOD_S, STOP_SETTLE_S, STOPPED_RADPS, CMD_TTL_S
        )
        self.ledger = StateLedger()
        self.observer = self.monitor = None
        self.t0 = time.monotonic()
        self._ledger_seen = 0  # ledger violations already reported

    # -- processes ------------------------------------------------------------------
    def _start(self, role, args):
        from clusterspace.up import Child, cli_argv

        self.incarnation[role] += 1
        n = self.incarnation[role]
        name = "%s-%d" % (role, n)
        child = Child(name, cli_argv(*args), os.path.join(self.log_dir, name + ".log"))
        child.role = role
        self.children.append(child)
        self.current[role] = child
        self.started_s[id(child)] = time.monotonic()
        return child

    def start_router(self):
        from clusterspace.up import wait_for_port

        child = self._start("router", ["router", "--listen", self.router])
        if not wait_for_port("127.0.0.1", self.port, 30.0, alive=child.alive):
            raise RuntimeError("the router did not listen on %s" % self.router)
        return time.monotonic()

    def start_coordinator(self):
        from clusterspace.up import coordinator_args

        self._start(
            "coordinator",
            coordinator_args(self.router, self.cluster, self.ids, self.coordinator_set),
        )
        return time.monotonic()

    def start_agent(self, rid):
        from clusterspace.up import sim_agent_args

        endpoint = self.proxy.endpoint if rid == PROXIED else self.router
        self._start(rid, sim_agent_args(rid, endpoint, self.cluster, self.poses[rid]))
        return time.monotonic()

    def kill(self, role, sig=signal.SIGKILL):
        """Send ``sig`` to the current ``role`` process and reap it."""
        child = self.current.pop(role)
        self.killed.add(id(child))
        child.proc.send_signal(sig)
        child.stop(grace_s=10.0)
        if role in self.ids:
            self.checker.forget(role)

    def _check_children(self):
        for child in self.children:
            if id(child) in self.killed or getattr(child, "reported", False):
                continue
            code = child.proc.poll()
            if code is not None:
                child.reported = True
                self.violate(
                    violation(
                        "process_exited",
                        child.role,
                        self.now(),
                        "%s exited with %s on its own (log %s)"
                        % (child.name, code, child.log_path),
                    )
                )

    def _sample_rss(self):
        now = time.monotonic()
        for child in list(self.current.values()):
            kb = read_rss_kb(child.proc.pid)
            if kb is not None:
                self.rss[child.name].append((now - self.started_s[id(child)], kb))

    # -- observation ----------------------------------------------------------------
    def now(self):
        return time.monotonic() - self.t0

    def violate(self, record):
        self.violations.append(record)
        log("VIOLATION %s" % json.dumps(record))

    def pump(self):
        """Feed what was heard to the checkers; watch the children."""
        cmds, states = self.observer.drain()
        for msg in cmds:
            self.checker.command(msg.id, msg.seq, msg.ttl_s)
        for msg in states:
            for record in self.checker.state(msg.id, msg):
                self.violate(record)
        self._check_children()

    def sleep(self, seconds):
        """Sleep ``seconds`` while pumping (and sampling RSS)."""
        end = time.monotonic() + seconds
        while True:
            self.pump()
            left = end - time.monotonic()
            if left <= 0:
                return
            if time.monotonic() - getattr(self, "_rss_at", 0.0) >= RSS_PERIOD_S:
                self._rss_at = time.monotonic()
                self._sample_rss()
            time.sleep(min(0.02, left))

    def running_since(self, t_ref):
        """True when a status received after ``t_ref`` says ``running`` with every robot
        ok."""
        history = self.monitor.snapshot()
        for t, msg in reversed(history):
            if t < t_ref:
                return False
            if msg.mode == "running" and all(
                msg.robots.get(rid, {}).get("ok") is True for rid in self.ids
            ):
                return True
        return False

    def wait_recovered(self, kind, t_ref):
        """Seconds from ``t_ref`` to the cluster running again (None: not within
        ``RECOVERY_TIMEOUT_S``); records it and any violation."""
        deadline = t_ref + RECOVERY_TIMEOUT_S
        took = None
        while time.monotonic() < deadline:
            first = self._first_running_after(t_ref)
            if first is not None:
                took = first - t_ref
                break
            self.sleep(0.01)
        self.recoveries[kind].append(took)
        limit = RECOVERY_LIMIT_S[kind]
        if took is None:
            self.violate(
                violation(
                    "no_recovery",
                    None,
                    self.now(),
                    "%s: not running %.0f s after the fault ended" % (kind, RECOVERY_TIMEOUT_S),
                )
            )
        elif took > limit:
            self.violate(
                violation(
                    "recovery_slow",
                    None,
                    self.now(),
                    "%s: running again %.3f s after the fault ended (limit %.1f s)"
                    % (kind, took, limit),
                )
            )
        return took

    def _first_running_after(self, t_ref):
        """Receive time of the first status after ``t_ref`` that says ``running`` with
        every robot ok (None: none yet)."""
        history = self.monitor.snapshot()
        i = len(history)
        while i > 0 and history[i - 1][0] >= t_ref:
            i -= 1
        for t, msg in history[i:]:
            if msg.mode == "running" and all(
                msg.robots.get(rid, {}).get("ok") is True for rid in self.ids
            ):
                return t
        return None

    def wait_running(self, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.running_since(time.monotonic() - 0.2):
                return True
            self.sleep(0.05)
        return False

    # -- checkpoints ------------------------------------------------------------------
    def checkpoint(self):
        """Freeze every agent, take the coordinator's counters and its newest state of each
        robot (the ``state_seq`` of its commands: exact, whatever the soak's own session
        heard), resume them (see :class:`benchmarks.soak_checks.StateLedger`)."""
        agents = {rid: self.current[rid] for rid in self.ids}
        for child in agents.values():
            signal_child(child, signal.SIGSTOP)
        try:
            t_frozen = time.monotonic()
            self.sleep(FREEZE_S)
            t_min = t_frozen + FREEZE_S / 2  # (every state in flight has arrived by then)
            counters = self._counters_after(t_min)
            newest = self.observer.coordinator_seqs(t_min)
        finally:
            for child in agents.values():
                signal_child(child, signal.SIGCONT)
        self.ledger.checkpoint(
            self.now(),
            self.current["coordinator"].name,
            {rid: agents[rid].name for rid in self.ids},
            newest,
            counters,
        )
        self._sync_ledger_violations()

    def _sync_ledger_violations(self):
        for record in self.ledger.violations[self._ledger_seen :]:
            self.violate(record)
        self._ledger_seen = len(self.ledger.violations)

    def _counters_after(self, t_min):
        """Per robot ``(states, lost)`` of the newest status received after ``t_min``
        (waits up to 0.3 s for one; {} if none)."""
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            for t, msg in reversed(self.monitor.snapshot()):
                if t < t_min:
                    break
                out = {}
                for rid in self.ids:
                    entry = msg.robots.get(rid, {})
                    if isinstance(entry.get("states"), int) and isinstance(entry.get("lost"), int):
                        out[rid] = (entry["states"], entry["lost"])
                return out
            time.sleep(0.005)
        return {}

    # -- faults -----------------------------------------------------------------------
    def _fault_frame(self, rid, spec):
        from clusterspace.faultspec import put_fault

        put_fault(self.observer.session, self.cluster, rid, spec)

    def inject(self, kind):
        """Inject one fault of ``kind`` (module docstring); returns when it ended, with
        the time its recovery is measured from."""
        rng = self.rng
        hold = round(rng.uniform(*HOLD_S), 2)
        if kind == "agent_restart":
            rid = rng.choice([r for r in self.ids if r != PROXIED] or self.ids)
        elif kind in ("proxy_cut", "proxy_blackhole"):
            rid = PROXIED
        elif kind in ("coordinator_restart", "router_restart"):
            rid = None
        else:
            rid = rng.choice(self.ids)
        params = {}
        if kind == "delay":
            delay = round(rng.uniform(0.02, 0.15), 3)
            params = {"direction": "both", "delay_s": delay, "jitter_s": round(delay / 5, 3)}
        elif kind == "loss":
            params = {
                "direction": rng.choice(["to_robot", "from_robot", "both"]),
                "loss": round(rng.uniform(0.1, 0.5), 2),
            }
        elif kind == "duplicate":
            params = {"direction": "both", "duplicate": round(rng.uniform(0.05, 0.3), 2)}
        elif kind == "partition":
            params = {
                "direction": rng.choice(["to_robot", "from_robot", "both"]),
                "partition": True,
            }
        entry = {"t_s": round(self.now(), 2), "kind": kind, "robot": rid, "hold_s": hold}
        if params:
            entry["spec"] = params
        self.schedule.append(entry)
        self.faults[kind] += 1
        log("fault %s" % json.dumps(entry))
        if params:
            self._fault_frame(rid, params)
            self.sleep(hold)
            self._fault_frame(rid, {})
            t_ref = time.monotonic()
        elif kind == "sigstop":
            child = self.current[rid]
            signal_child(child, signal.SIGSTOP)
            self.sleep(hold)
            signal_child(child, signal.SIGCONT)
            t_ref = time.monotonic()
        elif kind == "agent_restart":
            self.kill(rid)
            self.sleep(hold)
            t_ref = self.start_agent(rid)
        elif kind == "coordinator_restart":
            self.kill("coordinator")
            self.sleep(hold)
            t_ref = self.start_coordinator()
        elif kind == "router_restart":
            self.kill("router")
            self.sleep(hold)
            t_ref = self.start_router()
        elif kind == "proxy_cut":
            self.proxy.cut()
            self.sleep(hold)
            self.proxy.restore()
            t_ref = time.monotonic()
        elif kind == "proxy_blackhole":
            self.proxy.blackhole()
            self.sleep(hold)
            self.proxy.restore()
            t_ref = time.monotonic()
        else:
            raise ValueError("unknown fault kind %r" % (kind,))
        took = self.wait_recovered(kind, t_ref)
        entry["recovery_s"] = None if took is None else round(took, 3)
        log("  recovered in %s s" % entry["recovery_s"])

    # -- the run ----------------------------------------------------------------------
    def run(self):
        from clusterspace.up import StatusMonitor
        from tests.integration.tcp_proxy import TcpProxy

        log(
            "seed %d, %d robots, %.0f s of chaos, logs in %s"
            % (self.seed, len(self.ids), self.duration_s, self.log_dir)
        )
        try:
            self.start_router()
            self.proxy = TcpProxy("127.0.0.1", self.port).start()
            self.observer = Observer(self.router, self.cluster)
            self.monitor = StatusMonitor(self.router, self.cluster)
            self.start_coordinator()
            for rid in self.ids:
                self.start_agent(rid)
            if not self.wait_running(60.0):
                self.violate(violation("no_start", None, self.now(), "never running"))
                return
            self.sleep(WARMUP_S)
            self.checkpoint()
            chaos_t0 = time.monotonic()
            order = []
            while time.monotonic() - chaos_t0 < self.duration_s:
                if not order:
                    order = list(KINDS)
                    self.rng.shuffle(order)
                kind = order.pop(0)
                self.sleep(round(self.rng.uniform(*GAP_S), 2))
                self.inject(kind)
                self.sleep(0.3)  # (the newest states of everybody in)
                self.checkpoint()
            self.chaos_s = time.monotonic() - chaos_t0
            self.finish()
        finally:
            self.teardown()

    def finish(self):
        """Stop the agents (their own last seq closes the accounting), then compare with
        the coordinator's final counters."""
        finals = {}
        for rid in self.ids:
            child = self.current.pop(rid)
            self.killed.add(id(child))
            child.stop(grace_s=10.0)
            finals[rid] = (child.name, agent_state_seq(child.log_path))
        self.sleep(0.4)
        counters = self._counters_after(time.monotonic() - 0.05)
        for rid, (name, seq) in finals.items():
            if seq is None:
                self.violate(
                    violation("no_agent_count", rid, self.now(), "%s logged no state_seq" % name)
                )
                continue
            self.ledger.close(self.now(), rid, name, seq, counters.get(rid))
        self._sync_ledger_violations()

    def teardown(self):
        for role in ("coordinator", "router"):
            child = self.current.pop(role, None)
            if child is not None:
                self.killed.add(id(child))
                code = child.stop(grace_s=10.0)
                if child.killed:
                    self.violate(
                        violation(
                            "stop_ignored",
                            role,
                            self.now(),
                            "%s needed SIGKILL (%s)" % (child.name, code),
                        )
                    )
        for rid in list(self.current):
            child = self.current.pop(rid)
            self.killed.add(id(child))
            child.stop(grace_s=10.0)
        for thing in (self.monitor, self.observer, self.proxy):
            if thing is not None:
                thing.close()

    def result(self):
        """The JSON-ready result (module docstring)."""
        left = leftover_processes([c.proc.pid for c in self.children], os.getpid())
        for child in self.children:
            if child.proc.returncode is None and child.proc.poll() is None:
                left.append("%d %s (not reaped)" % (child.proc.pid, child.name))
        for item in left:
            self.violations.append(violation("process_left", None, self.now(), item))
        rss = rss_growth(self.rss, RSS_WARMUP_S, RSS_MIN_SPAN_S)
        for name, figures in rss.items():
            if figures["growth"] >= RSS_LIMIT:
                self.violations.append(
                    violation(
                        "rss_growth",
                        name,
                        self.now(),
                        "VmRSS %d -> %d kB over %.0f s (limit +%d %%)"
                        % (
                            figures["start_kb"],
                            figures["end_kb"],
                            figures["span_s"],
                            100 * RSS_LIMIT,
                        ),
                    )
                )
        return {
            "seed": self.seed,
            "robots": len(self.ids),
            "duration_s": self.duration_s,
            "chaos_s": round(getattr(self, "chaos_s", 0.0), 1),
            "faults_injected": dict(sorted(self.faults.items())),
            "invariant_violations": self.violations,
            "states_unaccounted": self.ledger.unaccounted,
            "recoveries": recovery_summary(self.recoveries),
            "processes_left": len(left),
            "rss_growth": {name: f["growth"] for name, f in rss.items()},
            "rss": rss,
            "checks": {
                "states_checked_watchdog": self.checker.states,
                "states_checked_accounting": self.ledger.checked,
                "accounting_intervals_excluded": self.ledger.excluded,
                "accounting_intervals": self.ledger.intervals,
                "max_settled_wheel_radps": round(self.checker.max_settled_radps, 3),
                "max_command_age_obeyed_s": round(self.checker.max_obeyed_s, 4),
                "watchdog_trips_seen": self.checker.trips,
                "undecodable_frames": self.observer.bad if self.observer else 0,
            },
            "limits": {
                "recovery_s": RECOVERY_LIMIT_S,
                "cmd_timeout_s": CMD_TIMEOUT_S,
                "control_period_s": CONTROL_PERIOD_S,
                "cmd_ttl_s": CMD_TTL_S,
                "stop_settle_s": STOP_SETTLE_S,
                "stopped_radps": STOPPED_RADPS,
                "rss_limit": RSS_LIMIT,
            },
            "schedule": self.schedule,
        }


def signal_child(child, sig):
    """Send ``sig`` to ``child`` (a :class:`clusterspace.up.Child`) unless it is gone
    (reaped: its exit is reported by the soak as ``process_exited``)."""
    if child.proc.returncode is None:
        try:
            os.kill(child.proc.pid, sig)
        except ProcessLookupError:
            pass


def agent_state_seq(log_path):
    """The ``state_seq`` of the ``agent counters`` line an agent logged at exit (None if
    it logged none)."""
    try:
        with open(log_path, errors="replace") as fh:
            lines = [line for line in fh if "agent counters: " in line]
    except OSError:
        return None
    if not lines:
        return None
    try:
        return json.loads(lines[-1].split("agent counters: ", 1)[1]).get("state_seq")
    except ValueError:
        return None


def _interrupted(_signum, _frame):
    raise KeyboardInterrupt


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.soak", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of chaos")
    parser.add_argument("--robots", type=int, default=4, help="simulated agents (default 4)")
    parser.add_argument("--seed", type=int, default=None, help="schedule seed (default random)")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    parser.add_argument("--log-dir", default=None, help="keep the children's logs here")
    args = parser.parse_args(argv)
    if args.robots < 2:
        parser.error("--robots: at least 2 (a formation)")
    seed = args.seed if args.seed is not None else random.SystemRandom().randrange(2**31)
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        log_dir = args.log_dir or tmp
        os.makedirs(log_dir, exist_ok=True)
        soak = Soak(args.robots, seed, args.duration, log_dir)
        signal.signal(signal.SIGTERM, _interrupted)  # (stopped: the children go too)
        try:
            soak.run()
        except KeyboardInterrupt:
            soak.violate(violation("interrupted", None, soak.now(), "stopped by a signal"))
        except Exception as exc:  # noqa: BLE001 - a failed soak still reports, and fails
            soak.violate(
                violation("soak_error", None, soak.now(), "%s: %s" % (type(exc).__name__, exc))
            )
        result = soak.result()
    clean = not result["invariant_violations"] and result["processes_left"] == 0
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(
            "seed %d: %d faults, %d violations, %d states unaccounted, %d processes left"
            % (
                seed,
                sum(result["faults_injected"].values()),
                len(result["invariant_violations"]),
                result["states_unaccounted"],
                result["processes_left"],
            )
        )
        for kind, fig in result["recoveries"].items():
            print(
                "  %-20s n=%d p50 %s s max %s s" % (kind, fig["count"], fig["p50_s"], fig["max_s"])
            )
        for record in result["invariant_violations"]:
            print("  violation: %s" % json.dumps(record))
    return 0 if clean else 1


if __name__ == "__main__":
    sys.exit(main())
