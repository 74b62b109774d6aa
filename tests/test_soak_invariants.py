"""The soak's invariant checkers (benchmarks/soak_checks.py) fed synthetic observations:
each one passes a clean history and flags the violation it exists for."""

import os
import signal
import subprocess
import sys
import time

from agents.backends.ideal import IdealBackend
from agents.config import AGENT_SCHEMA
from agents.core import AgentCore
from agents.runtime import AgentRuntime
from benchmarks.soak import RECOVERY_LIMIT_S, agent_state_seq
from benchmarks.soak_checks import (
    CommandChecker,
    StateLedger,
    leftover_processes,
    read_rss_kb,
    recovery_summary,
    rss_growth,
)
from protocol import codec
from protocol.inproc import InProcBus
from protocol.link import STATE
from protocol.messages import State


def state(t, cmd_seq, watchdog=False, wheels=(0.0, 0.0), seq=1, rid="r1"):
    return State(
        id=rid,
        seq=seq,
        t=t,
        pose=[0.0, 0.0, 0.0],
        twist=[0.0, 0.0],
        wheel_speeds=list(wheels),
        cmd_seq=cmd_seq,
        flags=["watchdog"] if watchdog else [],
    )


def checker():
    return CommandChecker(
        cmd_timeout_s=0.25,
        control_period_s=0.01,
        stop_settle_s=0.3,
        stopped_radps=0.5,
        default_ttl_s=0.25,
    )


def kinds(records):
    return [r["invariant"] for r in records]


# ------------------------------------------------------------------ CommandChecker
def test_a_command_obeyed_within_its_ttl_then_a_watchdog_stop_is_clean():
    c = checker()
    c.command("r1", 7, 0.2)
    assert c.state("r1", state(10.0, -1, watchdog=True)) == []
    for i in range(20):  # obeyed for 0.19 s after the first state that reports it
        assert c.state("r1", state(10.01 + 0.01 * i, 7, wheels=(5.0, 5.0))) == []
    # watchdog up, the wheels ramp down and are at rest once settled
    assert c.state("r1", state(10.22, 7, watchdog=True, wheels=(4.0, 4.0))) == []
    assert c.state("r1", state(10.6, 7, watchdog=True, wheels=(0.1, 0.0))) == []
    assert c.violations == [] and c.states == 23
    assert c.trips == 1 and abs(c.max_obeyed_s - 0.19) < 1e-9


def test_a_command_obeyed_after_its_ttl_is_flagged():
    c = checker()
    c.command("r1", 7, 0.2)
    c.state("r1", state(1.0, 7))
    found = c.state("r1", state(1.21, 7))  # 0.21 s > ttl 0.2 s (watchdog limit 0.26 s)
    assert kinds(found) == ["obeyed_after_ttl"]
    assert "ttl_s 0.200" in found[0]["detail"]


def test_a_command_obeyed_past_the_watchdog_timeout_is_flagged():
    c = checker()
    c.command("r1", 3, 10.0)  # a long ttl_s: the watchdog's timeout is what limits
    c.state("r1", state(1.0, 3))
    assert c.state("r1", state(1.255, 3)) == []  # within 0.25 s + one period
    assert kinds(c.state("r1", state(1.27, 3))) == ["not_stopped"]


def test_a_robot_moving_without_any_command_is_flagged():
    c = checker()
    assert kinds(c.state("r1", state(1.0, -1))) == ["moved_without_command"]


def test_wheels_still_turning_after_the_watchdog_settled_are_flagged():
    c = checker()
    c.state("r1", state(1.0, 3))
    assert c.state("r1", state(1.1, 3, watchdog=True, wheels=(9.0, 9.0))) == []  # ramping
    assert c.state("r1", state(1.35, 3, watchdog=True, wheels=(2.0, 0.0))) == []  # < 0.3 s
    assert kinds(c.state("r1", state(1.41, 3, watchdog=True, wheels=(0.0, -2.0)))) == [
        "wheels_turning"
    ]


def test_duplicates_and_older_frames_are_not_judged_again_and_robots_are_apart():
    c = checker()
    c.state("r1", state(1.0, 3))
    c.state("r2", state(1.0, 4, rid="r2"))
    assert c.state("r1", state(1.0, 3)) == [] and c.state("r1", state(0.5, 3)) == []
    assert c.states == 2
    # r2's command is its own: r1's first sight of seq 3 does not age it
    assert c.state("r2", state(1.2, 4, rid="r2")) == []


def test_a_restarted_agent_starts_afresh():
    c = checker()
    c.state("r1", state(5.0, 3, watchdog=True, wheels=(0.0, 0.0)))
    c.forget("r1")
    # a new process: its clock is the same machine's monotonic clock, its states new
    assert c.state("r1", state(5.0, -1, watchdog=True)) == []


# ------------------------------------------------------------------- StateLedger
def test_the_ledger_accepts_an_exact_account_and_flags_a_missing_state():
    ledger = StateLedger()
    agents = {"r1": "r1-1"}
    assert ledger.checkpoint(1.0, "c1", agents, {"r1": 100}, {"r1": (90, 5)}) == []
    # 40 published; 30 received + 10 counted lost: exact
    assert ledger.checkpoint(2.0, "c1", agents, {"r1": 140}, {"r1": (120, 15)}) == []
    # 40 published; 38 received + 1 lost: one unaccounted
    found = ledger.checkpoint(3.0, "c1", agents, {"r1": 180}, {"r1": (158, 16)})
    assert kinds(found) == ["states_unaccounted"]
    assert ledger.unaccounted == 1 and ledger.checked == 80 and ledger.intervals == 2


def test_the_ledger_flags_states_counted_lost_that_were_never_published():
    ledger = StateLedger()
    agents = {"r1": "r1-1"}
    ledger.checkpoint(1.0, "c1", agents, {"r1": 100}, {"r1": (90, 5)})
    # a restarted agent whose seq jumps up, counted as a huge loss by the coordinator,
    # is a new sender (excluded); within one sender, an overcount is flagged
    found = ledger.checkpoint(2.0, "c1", agents, {"r1": 110}, {"r1": (99, 7)})
    assert kinds(found) == ["states_overcounted"] and ledger.unaccounted == 0


def test_intervals_with_a_restart_are_excluded_not_judged():
    ledger = StateLedger()
    ledger.checkpoint(1.0, "c1", {"r1": "r1-1"}, {"r1": 100}, {"r1": (90, 5)})
    # the agent was restarted: the interval is excluded
    assert ledger.checkpoint(2.0, "c1", {"r1": "r1-2"}, {"r1": 30}, {"r1": (110, 5)}) == []
    # the coordinator was restarted: its counters start again: excluded
    assert ledger.checkpoint(3.0, "c2", {"r1": "r1-2"}, {"r1": 70}, {"r1": (20, 0)}) == []
    assert ledger.excluded == 2 and ledger.intervals == 0
    # then judged again
    found = ledger.checkpoint(4.0, "c2", {"r1": "r1-2"}, {"r1": 110}, {"r1": (50, 0)})
    assert kinds(found) == ["states_unaccounted"] and ledger.unaccounted == 10


def test_the_last_interval_is_closed_by_the_agents_own_count():
    ledger = StateLedger()
    ledger.checkpoint(
        1.0,
        "c1",
        {"r1": "r1-1", "r2": "r2-1"},
        {"r1": 10, "r2": 10},
        {
            "r1": (10, 0),
            "r2": (10, 0),
        },
    )
    assert ledger.close(2.0, "r1", "r1-1", 15, (15, 0)) == []
    assert kinds(ledger.close(2.0, "r2", "r2-1", 15, (13, 1))) == ["states_unaccounted"]
    assert ledger.unaccounted == 1


def test_a_robot_missing_from_a_checkpoint_is_judged_at_the_next_one():
    ledger = StateLedger()
    ledger.checkpoint(1.0, "c1", {"r1": "a"}, {"r1": 10}, {"r1": (10, 0)})
    ledger.checkpoint(2.0, "c1", {"r1": "a"}, {"r1": 20}, {})  # no counters: not judged
    assert ledger.intervals == 0
    found = ledger.checkpoint(3.0, "c1", {"r1": "a"}, {"r1": 30}, {"r1": (28, 1)})
    assert kinds(found) == ["states_unaccounted"] and ledger.unaccounted == 1
    # a restart hidden in a skipped checkpoint still excludes the interval
    ledger.checkpoint(4.0, "c1", {"r1": "b"}, {}, {})
    assert ledger.checkpoint(5.0, "c1", {"r1": "b"}, {"r1": 5}, {"r1": (3, 0)}) == []
    assert ledger.intervals == 1


# ------------------------------------------------------------------ end figures
def test_recovery_summary_counts_the_unrecovered_and_gives_median_and_max():
    out = recovery_summary({"router_restart": [0.4, 1.0, 0.2], "proxy_cut": [None, 0.9]})
    assert out["router_restart"] == {"count": 3, "recovered": 3, "p50_s": 0.4, "max_s": 1.0}
    assert out["proxy_cut"] == {"count": 2, "recovered": 1, "p50_s": 0.9, "max_s": 0.9}
    assert set(RECOVERY_LIMIT_S) >= {"router_restart", "proxy_cut", "proxy_blackhole"}


def test_rss_growth_starts_after_the_warm_up_and_skips_short_lives():
    samples = {
        "agent": [(1.0, 20000), (10.0, 50000), (20.0, 50500), (30.0, 53000), (40.0, 56000)],
        "short": [(10.0, 100), (12.0, 500)],
    }
    out = rss_growth(samples, warmup_s=10.0, min_span_s=15.0)
    assert list(out) == ["agent"]
    assert out["agent"]["start_kb"] == 50000 and out["agent"]["growth"] == 0.12
    assert out["agent"]["late_growth"] == round(56000 / 53000 - 1, 4)  # from 25 s on


def test_read_rss_of_this_process_and_of_a_gone_one(tmp_path):
    assert read_rss_kb(os.getpid()) > 1000
    assert read_rss_kb(99999999) is None


def _fake_stat(root, pid, name, state, ppid, sid):
    os.makedirs(os.path.join(root, str(pid)))
    with open(os.path.join(root, str(pid), "stat"), "w") as fh:
        fh.write("%d (%s) %s %d %d %d 0 -1 0\n" % (pid, name, state, ppid, pid, sid))


def test_leftover_processes_finds_children_by_session_or_parent(tmp_path):
    root = str(tmp_path)
    _fake_stat(root, 100, "python3 -m (x)", "S", 1, 100)  # a child, leads its session
    _fake_stat(root, 101, "zenohd", "S", 100, 100)  # its own child, same session
    _fake_stat(root, 102, "zombie", "Z", 50, 102)  # not reaped by us (parent 50)
    _fake_stat(root, 103, "bash", "S", 1, 103)  # unrelated
    assert leftover_processes([100], parent=50, proc=root) == [
        "100 python3 -m (x) (S)",
        "101 zenohd (S)",
        "102 zombie (Z)",
    ]
    assert leftover_processes([], parent=7, proc=root) == []


def test_leftover_processes_sees_a_real_child_until_it_is_reaped():
    proc = subprocess.Popen(
        [sys.executable, "-c", "import time; time.sleep(60)"], start_new_session=True
    )
    try:
        assert any(s.startswith("%d " % proc.pid) for s in leftover_processes([proc.pid], -1))
        os.kill(proc.pid, signal.SIGKILL)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:  # dead, not reaped: a zombie, still left
            left = leftover_processes([proc.pid], -1)
            if any(s.endswith("(Z)") for s in left):
                break
            time.sleep(0.01)
        assert [s for s in left if s.startswith("%d " % proc.pid)][0].endswith("(Z)")
    finally:
        proc.kill()
        proc.wait()
    assert leftover_processes([proc.pid], -1) == []


# --------------------------------------------------- the agents' own state count
def test_the_agent_counts_the_states_it_published(tmp_path):
    config = AGENT_SCHEMA.update(AGENT_SCHEMA.defaults(), {})
    bus = InProcBus()
    coord = bus.coordinator_link()
    hardware = IdealBackend(
        config.wheel_radius_m,
        config.wheel_separation_m,
        full_duty_speed_radps=config.full_duty_speed_radps,
        pose=config.initial_pose,
    )
    runtime = AgentRuntime(config, AgentCore(config, hardware), bus.agent_link("r1"))
    seqs = []
    for i in range(100):  # 1 s at 100 Hz, states at 40 Hz
        runtime.step(round(i * 0.01, 9))
        for _rid, channel, payload in coord.receive(i * 0.01):
            if channel == STATE:
                seqs.append(codec.decode(payload, expected_kind="state").seq)
    counters = runtime.counters()
    assert counters["states_published"] == len(seqs) == 40
    assert counters["state_seq"] == seqs[-1]
    assert counters["state_seq"] - counters["states_published"] + 1 == seqs[0]
    log = tmp_path / "agent.log"
    log.write_text('x INFO agents.runtime: [r1] agent counters: {"state_seq": %d}\n' % seqs[-1])
    assert agent_state_seq(str(log)) == seqs[-1]
    assert agent_state_seq(str(tmp_path / "none.log")) is None
