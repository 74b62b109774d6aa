"""SeqWindow: the one definition of the windowed rate and loss from seq gaps (coordinator
status and ``cluster watch``), on a fake clock."""

import gc

import pytest

from protocol.seq_window import (
    MIN_RATE_SPAN_S,
    RESTART_SEQ_GAP,
    RESTART_SEQ_JUMP,
    WINDOW_S,
    SeqWindow,
)

PERIOD = 0.025  # 40 Hz


def feed(window, seqs, t0=0.0, period=PERIOD):
    """Frames with these seqs, one per period from ``t0``; returns the time of the last."""
    t = t0
    for k, seq in enumerate(seqs):
        t = t0 + k * period
        window.add(t, seq)
    return t


def test_nothing_received_is_unknown():
    w = SeqWindow()
    assert w.rate_hz(0.0) is None and w.rate_hz(10.0) is None
    assert w.loss(10.0) is None and w.lost(10.0) is None and w.received(10.0) == 0


def test_steady_stream_without_loss():
    w = SeqWindow()
    t = feed(w, range(1000, 1200))  # 5 s at 40 Hz
    # window (t - 2 s, t]: 80 frames
    assert w.received(t) == 80
    assert w.rate_hz(t) == pytest.approx(40.0)
    assert w.loss(t) == 0.0 and w.lost(t) == 0


def test_gaps_are_loss():
    w = SeqWindow()
    t = feed(w, [s for s in range(1, 81) if s % 4])  # every 4th of 1..80 lost, 1.5 s
    # seqs 1..79 span 79 numbers, 60 arrived
    assert w.lost(t) == 19 and w.loss(t) == pytest.approx(19 / 79.0)
    assert w.rate_hz(t) == pytest.approx(60 / t)  # heard for less than the window


def test_duplicates_and_reordering_are_not_loss_and_not_rate():
    w = SeqWindow()
    seqs = []
    for seq in range(1, 40, 2):
        seqs += [seq + 1, seq, seq]  # a swapped pair, one of them duplicated
    t = feed(w, seqs)
    assert w.received(t) == 40  # distinct seqs 1..40
    assert w.loss(t) == 0.0 and w.lost(t) == 0
    assert w.rate_hz(t) == pytest.approx(40 / t)  # the 20 duplicates are not states
    # once the disorder has left the window the figures are the plain ones again
    now = feed(w, range(41, 161), t0=t + PERIOD) + PERIOD / 2  # (off the frame times)
    assert w.received(now) == 80 and w.loss(now) == 0.0
    assert w.rate_hz(now) == pytest.approx(40.0)


def test_a_late_frame_fills_its_gap():
    w = SeqWindow()
    feed(w, [1, 2, 4, 5])
    assert w.lost(0.1) == 1
    w.add(0.1, 3)
    assert w.lost(0.1) == 0 and w.received(0.1) == 5


def test_window_expiry_at_the_boundary():
    w = SeqWindow(window_s=2.0)
    w.add(1.0, 1)
    w.add(1.5, 3)
    assert w.received(2.999) == 2 and w.lost(2.999) == 1
    # a frame exactly window_s old has left: (now - 2, now]; seq 2, due after it, still
    # counts as missing
    assert w.received(3.0) == 1 and w.lost(3.0) == 1 and w.loss(3.0) == 0.5
    assert w.received(3.5) == 0 and w.loss(3.5) is None and w.lost(3.5) is None
    assert w.rate_hz(3.5) == 0.0  # heard before, silent for a whole window
    w = SeqWindow(window_s=2.0)
    w.add(1.0, 1)
    w.add(1.5, 3)
    w.add(3.2, 4)
    assert w.lost(3.2) == 1  # (2; 3 and 4 arrived)
    assert w.received(3.6) == 1 and w.lost(3.6) == 0  # 3 has left too: nothing missing


def test_rate_needs_a_minimum_span_then_counts_from_the_first_frame():
    w = SeqWindow()
    w.add(10.0, 1)
    assert w.rate_hz(10.0 + MIN_RATE_SPAN_S / 2) is None
    assert w.loss(10.05) == 0.0  # one frame: nothing missing
    feed(w, range(2, 10), t0=10.025)
    assert w.rate_hz(10.25) == pytest.approx(9 / 0.25)
    assert w.rate_hz(10.0 + WINDOW_S + 0.5) == 0.0  # all gone, span the whole window


def test_silence_rate_decays_and_the_gap_counts_once_frames_resume():
    w = SeqWindow()
    t = feed(w, range(1, 81))  # 0 .. 1.975 s
    assert w.rate_hz(t + 1.0 + PERIOD / 2) == pytest.approx(20.0)  # half the window silent
    t2 = feed(w, range(101, 121), t0=t + 0.5)  # seqs 81..100 lost in the silence
    # window (t2 - 2, t2]: seqs 41..80 and 101..120 arrived
    assert w.lost(t2) == 20 and w.loss(t2) == pytest.approx(20 / 80.0)


def test_a_seq_far_below_the_newest_is_a_restart():
    w = SeqWindow()
    t = feed(w, range(500, 580))
    assert w.add(t + PERIOD, 580 - RESTART_SEQ_GAP) is None  # within the gap: reordering
    newest = w.add(t + 2 * PERIOD, 3)
    assert newest == 580 - 1
    assert w.start_s == t + 2 * PERIOD and w.received(t + 2 * PERIOD) == 1
    t2 = feed(w, range(4, 24), t0=t + 3 * PERIOD)
    assert w.loss(t2) == 0.0 and w.received(t2) == 21
    assert w.rate_hz(t2) == pytest.approx(21 / (t2 - (t + 2 * PERIOD)))


def test_a_seq_far_above_the_newest_is_a_restart_not_loss():
    # a restarted live agent numbers its states from its start time in microseconds
    w = SeqWindow()
    t = feed(w, range(500, 580))
    assert w.add(t + PERIOD, 579 + RESTART_SEQ_JUMP) is None  # within the bound: a gap
    assert w.lost(t + PERIOD) == RESTART_SEQ_JUMP - 1
    seed = 1_766_000_000_000_000
    assert w.add(t + 2 * PERIOD, seed) == 579 + RESTART_SEQ_JUMP
    t2 = feed(w, range(seed + 1, seed + 21), t0=t + 3 * PERIOD)
    assert w.loss(t2) == 0.0 and w.received(t2) == 21


def test_reset_forgets_everything():
    w = SeqWindow()
    t = feed(w, range(1, 41))
    w.reset()
    assert w.start_s is None and w.rate_hz(t) is None and w.loss(t) is None
    w.add(t + 1.0, 1)  # a restarted sender counts from 1 again: no restart detected
    assert w.received(t + 1.0) == 1 and w.start_s == t + 1.0


def test_a_receive_time_going_back_counts_as_the_newest_so_far():
    w = SeqWindow()
    w.add(1.0, 2)
    w.add(0.9, 1)  # (the caller's clock went back)
    assert w.received(2.95) == 2
    assert w.received(3.0) == 0  # both taken as received at 1.0


def test_the_window_holds_no_container_the_collector_walks():
    w = SeqWindow()
    feed(w, range(200))
    gc.collect()
    for numbers in (w._times, w._seqs):
        assert all(isinstance(ref, type) for ref in gc.get_referents(numbers))
    assert not hasattr(w, "__dict__")


def test_a_silence_longer_than_the_window_counts_as_loss_once_frames_resume():
    # issue 20.4: after a 2.5 s partition the window held only the frames after it, so the
    # loss said 0.0 while 106 states were lost; the seqs missing since the newest frame
    # before the window count, until the first frame after the silence leaves the window
    w = SeqWindow()
    t = feed(w, range(1, 81))  # 0 .. 1.975 s
    t2 = feed(w, range(187, 207), t0=t + 2.5)  # 81..186 lost in the silence
    assert w.lost(t2) == 106 and w.loss(t2) == pytest.approx(106 / 126.0)
    assert w.rate_hz(t2) == pytest.approx(20 / WINDOW_S)
    t3 = feed(w, range(207, 287), t0=t2 + PERIOD)  # 2 s later: the gap has left
    assert w.lost(t3) == 0 and w.loss(t3) == 0.0
    # a restarted sender after a silence is a restart, not a loss
    w = SeqWindow()
    t = feed(w, range(500, 580))
    assert w.add(t + 3.0, 580 + RESTART_SEQ_JUMP + 1) == 579
    assert w.lost(t + 3.0) == 0
    assert w.add(t + 6.0 + 3.0, 1) == 580 + RESTART_SEQ_JUMP + 1  # and back down
