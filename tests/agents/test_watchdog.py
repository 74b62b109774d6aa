"""CommandWatchdog (agents/watchdog.py) on a fake clock."""

import math

import pytest

from agents.watchdog import CommandWatchdog


def test_tripped_before_any_command():
    wd = CommandWatchdog(0.25)
    assert wd.tripped
    assert wd.check(0.0) is None
    assert wd.check(1e6) is None
    assert wd.tripped
    assert wd.trips == 0  # starting tripped is not a transition
    assert wd.accepted == 0 and wd.rejected_stale == 0


@pytest.mark.parametrize(
    "timeout,ttl,expiry",
    [
        (0.25, 0.5, 1.25),  # min(0.25, 0.5) = 0.25 -> expires 1.0 + 0.25 = 1.25
        (0.25, 0.125, 1.125),  # min(0.25, 0.125) = 0.125 -> 1.125
        (0.5, 0.5, 1.5),  # equal -> 1.5
    ],
)
def test_fresh_until_min_timeout_ttl_after_local_receive(timeout, ttl, expiry):
    wd = CommandWatchdog(timeout)
    assert wd.offer(0, (0.1, -0.2), ttl, 1.0)
    assert wd.check(1.0) == (0.1, -0.2)
    assert not wd.tripped
    assert wd.check(expiry) == (0.1, -0.2)  # fresh at exactly the expiry
    assert not wd.tripped
    assert wd.check(math.nextafter(expiry, math.inf)) is None  # tripped just after
    assert wd.tripped
    assert wd.trips == 1


def test_expiry_counts_from_local_receive_time_only():
    # the same command received late (local t = 100) is fresh until 100 + 0.25
    wd = CommandWatchdog(0.25)
    wd.offer(7, (0.3, 0.0), 10.0, 100.0)
    assert wd.check(100.25) == (0.3, 0.0)
    assert wd.check(100.2500001) is None


def test_stale_and_duplicate_seq_rejected_and_counted():
    wd = CommandWatchdog(0.25)
    assert wd.offer(5, (0.1, 0.0), 1.0, 0.0)
    assert not wd.offer(5, (9.0, 9.0), 1.0, 0.1)  # duplicate
    assert not wd.offer(3, (9.0, 9.0), 1.0, 0.2)  # older
    assert wd.accepted == 1 and wd.rejected_stale == 2
    assert wd.last_seq == 5
    # rejected commands neither change the twist nor refresh the expiry (0 + 0.25)
    assert wd.check(0.25) == (0.1, 0.0)
    assert wd.check(0.26) is None
    assert wd.offer(6, (0.2, 0.5), 1.0, 0.3)
    assert wd.accepted == 2 and wd.last_seq == 6
    assert wd.check(0.3) == (0.2, 0.5)


def test_trips_counted_once_per_transition_and_resume():
    wd = CommandWatchdog(0.25)
    wd.offer(1, (0.1, 0.0), 1.0, 0.0)
    assert wd.check(0.1) is not None
    for t in (0.3, 0.4, 0.5):
        assert wd.check(t) is None
    assert wd.trips == 1  # one transition, however many checks
    assert wd.offer(2, (0.2, 0.0), 1.0, 0.6)  # the next fresh command resumes
    assert wd.check(0.6) == (0.2, 0.0)
    assert not wd.tripped
    assert wd.check(0.85) == (0.2, 0.0)  # expiry 0.6 + 0.25 = 0.85: still fresh
    assert wd.check(0.9) is None
    assert wd.check(1.0) is None
    assert wd.trips == 2


def test_offer_alone_does_not_clear_tripped_flag():
    wd = CommandWatchdog(0.25)
    wd.offer(0, (0.1, 0.0), 1.0, 0.0)
    assert wd.tripped  # "as of the last check"
    wd.check(0.0)
    assert not wd.tripped


@pytest.mark.parametrize("timeout", [0.0, -1.0, math.nan])
def test_invalid_timeout_raises(timeout):
    with pytest.raises(ValueError):
        CommandWatchdog(timeout)


def test_one_forged_command_far_ahead_does_not_lock_the_coordinator_out():
    """Before: one frame with seq 2**53 - 2 made every later command of the real
    coordinator stale until the agent restarted."""
    from agents.watchdog import MAX_SEQ_JUMP, CommandWatchdog

    wd = CommandWatchdog(0.25)
    epoch = 1_766_000_000_000_000
    seq, t = epoch, 0.0
    for _ in range(10):
        seq, t = seq + 2, t + 0.025
        assert wd.offer(seq, (0.1, 0.0), 0.25, t, epoch)
    # same epoch, far ahead: refused, and the real stream goes on
    assert not wd.offer(2**53 - 2, (9.0, 0.0), 0.25, t + 0.001, epoch)
    assert wd.refusal == "seq_jump" and wd.rejected_jump == 1
    # no epoch (a forger that leaves it out): older than the real one's, refused
    assert not wd.offer(2**53 - 2, (9.0, 0.0), 0.25, t + 0.002)
    assert wd.refusal == "stale_seq"
    assert wd.offer(seq + 2, (0.1, 0.0), 0.25, t + 0.025, epoch)
    assert wd.offer(seq + 2 + MAX_SEQ_JUMP, (0.1, 0.0), 0.25, t + 0.05, epoch)  # the bound


def test_a_forged_newer_epoch_holds_the_robot_for_at_most_cmd_timeout():
    from agents.watchdog import CommandWatchdog

    wd = CommandWatchdog(0.25)
    epoch, seq, t = 1000, 1000, 0.0
    assert wd.offer(seq, (0.1, 0.0), 0.25, t, epoch)
    assert wd.offer(2**53 - 2, (0.0, 0.0), 0.25, t + 0.01, 2**53 - 2)  # "a newer coordinator"
    refused = 0
    while True:  # the real coordinator keeps talking at 40 Hz
        seq, t = seq + 1, t + 0.025
        if wd.offer(seq, (0.1, 0.0), 0.25, t, epoch):
            break
        refused += 1
    assert t - 0.01 <= 0.25 + 0.025 + 1e-9  # obeyed again once the forged stream is quiet
    assert refused >= 1 and wd.epoch == epoch
