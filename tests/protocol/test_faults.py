"""Tests of the network fault model (protocol/faults.py).

Deterministic: fixed seeds, virtual time, no sleeps.  Statistical tolerances are 4
standard deviations of the estimator, with the arithmetic next to each assertion; with
fixed seeds the outcome never changes, the tolerance only documents how far off a
correct implementation could be.
"""

import math
import pickle

import pytest

from protocol.errors import ConfigError
from protocol.faults import (
    CLEAR,
    DEFAULT_REORDER_DELAY_S,
    DuplexFaults,
    FaultChannel,
    FaultSpec,
    LinkFaults,
)

N = 20000


def run(spec, n=N, period_s=0.01, seed=1, channel=None):
    """Push frames 0..n-1 at i * period_s, then drain event by event.

    Returns (deliveries, channel); deliveries is a list of (frame, push_s, deliver_s)
    in delivery order.  Drain times do not influence the decisions (the model is
    pure), so draining after pushing everything gives exact delivery times.
    """
    ch = channel if channel is not None else FaultChannel(spec, seed)
    pushed = {}
    for i in range(n):
        t = i * period_s
        pushed[i] = t
        ch.push(i, t)
    out = []
    while True:
        t = ch.next_due_s()
        if t is None:
            break
        for frame in ch.pop_due(t):
            out.append((frame, pushed[frame], t))
    return out, ch


def frames(deliveries):
    return [d[0] for d in deliveries]


def loss_runs(delivered_frames, n):
    """Lengths of the runs of consecutive lost frames among 0..n-1."""
    got = set(delivered_frames)
    runs, current = [], 0
    for i in range(n):
        if i in got:
            if current:
                runs.append(current)
            current = 0
        else:
            current += 1
    if current:
        runs.append(current)
    return runs


def late_count(delivered_frames):
    """Deliveries of a frame after some frame pushed later had already been delivered."""
    late, highest = 0, -1
    for f in delivered_frames:
        if f < highest:
            late += 1
        else:
            highest = f
    return late


def assert_invariant(ch):
    s = ch.stats
    assert s.sent - s.dropped + s.duplicated == s.delivered + ch.pending()


# -- clear spec -----------------------------------------------------------------------


def test_clear_spec_passes_frames_through_immediately():
    ch = FaultChannel(CLEAR, seed=0)
    assert CLEAR.is_clear()
    for i in range(100):
        t = 1.0 + i * 0.01
        assert ch.push(i, t) == 1
        assert ch.next_due_s() == t
        assert ch.pop_due(t) == [i]
        assert ch.pending() == 0
    assert ch.stats.as_dict() == {
        "sent": 100,
        "delivered": 100,
        "dropped": 0,
        "duplicated": 0,
        "reordered": 0,
    }
    assert ch.pop_due(100.0) == []
    assert ch.next_due_s() is None


def test_clear_spec_keeps_fifo_order_for_equal_times():
    ch = FaultChannel(CLEAR, seed=0)
    for i in range(50):
        ch.push(i, 2.0)
    assert ch.pop_due(1.999) == []
    assert ch.pop_due(2.0) == list(range(50))


def test_is_clear_ignores_knobs_that_do_nothing():
    assert FaultSpec(burst_len=4, reorder_delay_s=0.5).is_clear()
    assert FaultSpec(burst_len=4) != CLEAR
    for spec in (
        FaultSpec(delay_s=0.01),
        FaultSpec(jitter_s=0.01),
        FaultSpec(loss=0.1),
        FaultSpec(duplicate=0.1),
        FaultSpec(reorder=0.1),
        FaultSpec(partition=True),
        FaultSpec(rate_limit_hz=10),
    ):
        assert not spec.is_clear(), spec


# -- loss ------------------------------------------------------------------------------


def test_bernoulli_loss_rate():
    q = 0.2
    out, ch = run(FaultSpec(loss=q), seed=11)
    lost = N - len(out)
    # Binomial: sigma = sqrt(N q (1-q)) = sqrt(20000 * 0.2 * 0.8) = 56.6 frames;
    # 4 sigma = 226 frames (1.13 % of N).
    sigma = math.sqrt(N * q * (1 - q))
    assert abs(lost - N * q) <= 4 * sigma
    assert ch.stats.dropped == lost
    assert frames(out) == sorted(frames(out))  # loss alone never reorders
    assert_invariant(ch)


def test_bernoulli_loss_extremes():
    out, ch = run(FaultSpec(loss=1.0), n=1000)
    assert out == [] and ch.stats.dropped == 1000
    out, _ = run(FaultSpec(loss=0.0, delay_s=0.001), n=1000)
    assert frames(out) == list(range(1000))


def test_gilbert_elliott_rate_and_burst_length_and_burstier_than_bernoulli():
    q, burst = 0.2, 5.0
    n = 100000
    out, ch = run(FaultSpec(loss=q, burst_len=burst), n=n, seed=5)
    rate = (n - len(out)) / n
    # Markov chain Good/Bad with r = 1/5 = 0.2, p = q r / (1 - q) = 0.05; its second
    # eigenvalue is lam = 1 - p - r = 0.75.  Asymptotic variance of the fraction of time
    # in Bad: q (1-q) / n * (1 + lam) / (1 - lam) = 0.16 * 7 / 1e5 = 1.12e-5,
    # sigma = 0.00335, 4 sigma = 0.0134.
    lam = 1.0 - q / burst / (1.0 - q) - 1.0 / burst
    sigma_rate = math.sqrt(q * (1 - q) / n * (1 + lam) / (1 - lam))
    assert abs(rate - q) <= 4 * sigma_rate
    runs = loss_runs(frames(out), n)
    mean_run = sum(runs) / len(runs)
    # Bursts are geometric with mean L = 5 and variance (1 - r) / r^2 = 20 (sd 4.47);
    # about n q / L = 4000 bursts, so sigma of the mean = 4.47 / sqrt(4000) = 0.071,
    # 4 sigma = 0.28.
    sigma_run = math.sqrt((1 - 1 / burst) * burst**2 / len(runs))
    assert abs(mean_run - burst) <= 4 * sigma_run
    # Bernoulli at the same rate: mean run 1 / (1 - q) = 1.25 frames.
    bern, _ = run(FaultSpec(loss=q), n=n, seed=5)
    bern_runs = loss_runs(frames(bern), n)
    bern_mean = sum(bern_runs) / len(bern_runs)
    assert abs(bern_mean - 1 / (1 - q)) < 0.05
    assert mean_run > 3 * bern_mean
    assert max(runs) > 3 * max(bern_runs)


def test_gilbert_elliott_burst_len_one_is_anti_bursty():
    # L = 1: every burst is exactly one frame (r = 1), even though Bernoulli at the
    # same rate would sometimes lose two in a row.
    out, _ = run(FaultSpec(loss=0.3, burst_len=1), n=5000, seed=2)
    assert set(loss_runs(frames(out), 5000)) == {1}


def test_loss_pattern_does_not_depend_on_other_knobs():
    base, _ = run(FaultSpec(loss=0.2, delay_s=0.05), n=5000, seed=9)
    more, _ = run(
        FaultSpec(loss=0.2, delay_s=0.05, jitter_s=0.02, duplicate=0.3, reorder=0.2), n=5000, seed=9
    )
    assert set(frames(base)) == set(frames(more))


# -- delay -----------------------------------------------------------------------------


def test_delay_distribution():
    delay, jitter = 0.05, 0.01
    # 25 ms between frames > 2 * jitter: the no-reordering floor never binds, so the
    # delays are exactly delay + U(-jitter, jitter).
    out, ch = run(FaultSpec(delay_s=delay, jitter_s=jitter), period_s=0.025, seed=3)
    delays = [d - p for _, p, d in out]
    assert len(delays) == N
    mean = sum(delays) / N
    # U(-j, j) has sd 2j / sqrt(12) = 5.77 ms; sigma of the mean over 20000 frames is
    # 5.77 ms / sqrt(20000) = 0.041 ms, 4 sigma = 0.163 ms.
    assert abs(mean - delay) <= 4 * (2 * jitter / math.sqrt(12)) / math.sqrt(N)
    assert min(delays) >= delay - jitter - 1e-12
    assert max(delays) <= delay + jitter + 1e-12
    # ... and the whole range is used (P(no sample in the lowest 1 %) = 0.99^20000).
    assert min(delays) < delay - 0.98 * jitter
    assert max(delays) > delay + 0.98 * jitter
    assert frames(out) == list(range(N))


def test_constant_delay():
    out, _ = run(FaultSpec(delay_s=0.2), n=100)
    assert all(abs(d - p - 0.2) < 1e-12 for _, p, d in out)


def test_jitter_never_reorders_and_stays_in_bounds_under_dense_traffic():
    delay, jitter = 0.05, 0.02
    # 100 Hz, far denser than 2 * jitter = 40 ms: later frames wait for earlier ones.
    out, _ = run(FaultSpec(delay_s=delay, jitter_s=jitter), seed=4)
    assert frames(out) == list(range(N))
    delays = [d - p for _, p, d in out]
    assert min(delays) >= delay - jitter - 1e-12
    assert max(delays) <= delay + jitter + 1e-12
    assert sum(delays) / N > delay  # documented upward bias when frames are dense


def test_jitter_larger_than_delay_is_clipped_at_zero():
    out, _ = run(FaultSpec(delay_s=0.0, jitter_s=0.01), n=2000, period_s=0.05, seed=6)
    delays = [d - p for _, p, d in out]
    assert min(delays) == 0.0
    assert max(delays) <= 0.01 + 1e-12
    zeros = sum(1 for x in delays if x == 0.0)
    # Half of U(-j, j) is clipped: binomial sd sqrt(2000 * 0.25) = 22.4, 4 sigma = 89.
    assert abs(zeros - 1000) <= 4 * math.sqrt(2000 * 0.25)


# -- duplication -----------------------------------------------------------------------


def test_duplicate_fraction():
    p = 0.1
    out, ch = run(FaultSpec(duplicate=p, delay_s=0.01), seed=7)
    counts = {}
    for f in frames(out):
        counts[f] = counts.get(f, 0) + 1
    twice = sum(1 for c in counts.values() if c == 2)
    assert set(counts.values()) <= {1, 2} and len(counts) == N
    # Binomial: sigma = sqrt(20000 * 0.1 * 0.9) = 42.4, 4 sigma = 170.
    assert abs(twice - N * p) <= 4 * math.sqrt(N * p * (1 - p))
    assert ch.stats.duplicated == twice
    assert ch.stats.delivered == N + twice
    # The copy arrives right after the original.
    assert frames(out) == sorted(frames(out))
    assert_invariant(ch)


def test_duplicates_are_a_fraction_of_delivered_frames():
    out, ch = run(FaultSpec(loss=0.5, duplicate=0.2), seed=8)
    originals = N - ch.stats.dropped
    # Binomial over the delivered originals (about 10000): sd = sqrt(10000*0.2*0.8) = 40.
    assert abs(ch.stats.duplicated - 0.2 * originals) <= 4 * math.sqrt(originals * 0.16)
    assert_invariant(ch)


# -- reordering -----------------------------------------------------------------------


def test_reordering_rate():
    p = 0.1
    spec = FaultSpec(delay_s=0.03, reorder=p, reorder_delay_s=0.025)
    out, ch = run(spec, period_s=0.01, seed=12)
    assert sorted(frames(out)) == list(range(N))
    # Held frames: binomial, sd = sqrt(20000 * 0.1 * 0.9) = 42.4, 4 sigma = 170.
    assert abs(ch.stats.reordered - N * p) <= 4 * math.sqrt(N * p * (1 - p))
    # A frame held by 25 ms at 10 ms spacing is overtaken unless both of the next two
    # frames are held as well: q = p (1 - p^2) = 0.099 -> expected 1980 late frames,
    # sd about sqrt(20000 * 0.099 * 0.901) = 42.2, 4 sigma = 169.
    q = p * (1 - p * p)
    assert abs(late_count(frames(out)) - N * q) <= 4 * math.sqrt(N * q * (1 - q))
    held = [f for f, pu, d in out if abs(d - pu - 0.055) < 1e-9]
    assert len(held) == ch.stats.reordered


def test_no_reordering_without_reorder_even_with_jitter_loss_and_duplicates():
    spec = FaultSpec(delay_s=0.04, jitter_s=0.03, loss=0.1, burst_len=3, duplicate=0.1)
    out, ch = run(spec, seed=13)
    assert late_count(frames(out)) == 0
    assert frames(out) == sorted(frames(out))
    assert ch.stats.reordered == 0


# -- partition ------------------------------------------------------------------------


def test_partition_drops_everything_and_clearing_restores_delivery():
    ch = FaultChannel(FaultSpec(delay_s=0.1), seed=0)
    ch.push("in-flight", 0.0)
    ch.set_spec(FaultSpec(delay_s=0.1, partition=True), 0.05)
    for i in range(100):
        assert ch.push(i, 0.05 + i * 0.01) == 0
    assert ch.stats.dropped == 100
    # A frame already in flight keeps its delivery time.
    assert ch.pop_due(0.1) == ["in-flight"]
    assert ch.pop_due(10.0) == []
    ch.set_spec(CLEAR, 2.0)
    assert ch.pending() == 0  # clearing does not resurrect dropped frames
    ch.push("after", 2.0)
    assert ch.pop_due(2.0) == ["after"]
    assert_invariant(ch)


def test_one_way_partition():
    link = DuplexFaults(LinkFaults.from_dict({"direction": "to_robot", "partition": True}), seed=1)
    assert link.to_robot.push("cmd", 0.0) == 0
    assert link.from_robot.push("state", 0.0) == 1
    assert link.to_robot.pop_due(1.0) == []
    assert link.from_robot.pop_due(0.0) == ["state"]


# -- rate limit -----------------------------------------------------------------------


def test_rate_limit_caps_deliveries():
    rate = 30.0
    out, ch = run(FaultSpec(rate_limit_hz=rate), n=1000, period_s=0.01)  # 10 s at 100 Hz
    times = [d for _, _, d in out]
    assert len(out) <= rate * 10.0 + 1
    assert all(b - a >= 1.0 / rate - 1e-9 for a, b in zip(times, times[1:]))
    # Bucket depth 1: every 4th frame passes (40 ms >= 33.3 ms), 25 Hz.
    assert frames(out) == list(range(0, 1000, 4))
    assert ch.stats.dropped == 750


def test_rate_limit_at_exactly_the_frame_rate_passes_everything():
    out, _ = run(FaultSpec(rate_limit_hz=100.0), n=1000, period_s=0.01)
    assert len(out) == 1000


def test_rate_limit_in_any_one_second_window():
    out, _ = run(FaultSpec(rate_limit_hz=100.0), n=20000, period_s=0.001)  # 1 kHz in
    times = [d for _, _, d in out]
    assert len(out) == 2000
    j = 0
    for i, t in enumerate(times):
        while times[j] < t - 1.0 + 1e-9:
            j += 1
        assert i - j + 1 <= 101


# -- runtime changes --------------------------------------------------------------------


def test_set_spec_keeps_in_flight_delivery_times():
    ch = FaultChannel(FaultSpec(delay_s=1.0), seed=0)
    ch.push("old", 0.0)
    ch.set_spec(CLEAR, 0.1)
    ch.push("new", 0.1)
    assert ch.pop_due(0.1) == ["new"]
    assert ch.next_due_s() == 1.0
    assert ch.pop_due(0.999) == []
    assert ch.pop_due(1.0) == ["old"]
    assert ch.spec == CLEAR and ch.spec_since_s == 0.1


def test_set_same_spec_is_a_no_op():
    spec = FaultSpec(delay_s=0.05, jitter_s=0.02)
    a = FaultChannel(spec, seed=3)
    b = FaultChannel(spec, seed=3)
    for i in range(1000):
        a.push(i, i * 0.01)
        b.push(i, i * 0.01)
        if i % 10 == 0:
            b.set_spec(FaultSpec(delay_s=0.05, jitter_s=0.02), i * 0.01)
    assert a.pop_due(100.0) == b.pop_due(100.0)


def test_duplex_faults_expire_after_for_s():
    lf = LinkFaults.from_dict({"direction": "both", "delay_s": 0.05, "loss": 0.2, "for_s": 5})
    link = DuplexFaults(seed=4, now_s=10.0)
    link.apply(lf, 10.0)
    assert link.expires_s == 15.0 and link.next_event_s() == 15.0
    assert link.to_robot.spec == link.from_robot.spec == FaultSpec(delay_s=0.05, loss=0.2)
    assert not link.expire(14.999)
    assert link.expire(15.0)
    assert link.faults.is_clear() and link.to_robot.spec == CLEAR
    assert link.expires_s is None and link.next_event_s() is None
    assert not link.expire(100.0)


# -- reproducibility -------------------------------------------------------------------

ALL_KNOBS = FaultSpec(
    delay_s=0.03,
    jitter_s=0.01,
    loss=0.1,
    burst_len=2.5,
    duplicate=0.05,
    reorder=0.05,
    rate_limit_hz=90,
)


def test_same_seed_same_outcome():
    a, sa = run(ALL_KNOBS, n=5000, seed=42)
    b, sb = run(ALL_KNOBS, n=5000, seed=42)
    assert a == b
    assert sa.stats.as_dict() == sb.stats.as_dict()


def test_different_seed_different_outcome():
    a, _ = run(ALL_KNOBS, n=5000, seed=42)
    b, _ = run(ALL_KNOBS, n=5000, seed=43)
    assert a != b


def test_duplex_channels_are_seeded_independently_and_reproducibly():
    lf = LinkFaults.on("both", FaultSpec(loss=0.5))
    x, y = DuplexFaults(lf, seed=7), DuplexFaults(lf, seed=7)
    ra = [x.to_robot.push(i, 0.0) for i in range(200)]
    rb = [x.from_robot.push(i, 0.0) for i in range(200)]
    assert ra != rb
    assert ra == [y.to_robot.push(i, 0.0) for i in range(200)]


# -- spec validation and the wire -----------------------------------------------------


@pytest.mark.parametrize(
    "d, key",
    [
        ({"delay": 0.05}, "delay"),
        ({"delay_s": -0.001}, "delay_s"),
        ({"delay_s": float("nan")}, "delay_s"),
        ({"delay_s": float("inf")}, "delay_s"),
        ({"delay_s": "50ms"}, "delay_s"),
        ({"delay_s": True}, "delay_s"),
        ({"delay_s": None}, "delay_s"),
        ({"jitter_s": -1}, "jitter_s"),
        ({"loss": 1.5}, "loss"),
        ({"loss": -0.1}, "loss"),
        ({"loss": False}, "loss"),
        ({"burst_len": 0.5}, "burst_len"),
        ({"burst_len": True}, "burst_len"),
        ({"loss": 1.0, "burst_len": 4}, "loss"),
        ({"loss": 0.9, "burst_len": 2}, "loss"),
        ({"duplicate": 2}, "duplicate"),
        ({"reorder": -0.5}, "reorder"),
        ({"reorder_delay_s": 0}, "reorder_delay_s"),
        ({"partition": 1}, "partition"),
        ({"partition": "yes"}, "partition"),
        ({"rate_limit_hz": 0}, "rate_limit_hz"),
        ({"rate_limit_hz": -5}, "rate_limit_hz"),
        ({"rate_limit_hz": 10**400}, "rate_limit_hz"),
    ],
)
def test_spec_validation_names_the_key(d, key):
    with pytest.raises(ConfigError, match="'%s'" % key):
        FaultSpec.from_dict(d)
    with pytest.raises(ValueError):  # ConfigError is a ValueError
        FaultSpec.from_dict(d)


def test_spec_from_dict_rejects_non_maps():
    with pytest.raises(ConfigError):
        FaultSpec.from_dict([("delay_s", 1)])
    with pytest.raises(ConfigError):
        FaultSpec.from_dict({1: 0.5})


def test_spec_accepts_ints_and_the_gilbert_elliott_boundary():
    spec = FaultSpec.from_dict({"delay_s": 1, "loss": 0, "rate_limit_hz": 50, "burst_len": 3})
    assert spec.delay_s == 1.0 and isinstance(spec.delay_s, float)
    assert isinstance(spec.rate_limit_hz, float) and isinstance(spec.burst_len, float)
    FaultSpec(loss=2.0 / 3.0, burst_len=2)  # p = 1 exactly: allowed
    FaultSpec(loss=1.0)  # Bernoulli: drop everything, fine
    assert FaultSpec().reorder_delay_s == DEFAULT_REORDER_DELAY_S


def test_spec_round_trip_and_value_semantics():
    assert FaultSpec.from_dict(ALL_KNOBS.to_dict()) == ALL_KNOBS
    assert FaultSpec.from_dict(CLEAR.to_dict()) == CLEAR
    assert FaultSpec.from_dict({}) == CLEAR
    assert pickle.loads(pickle.dumps(ALL_KNOBS)) == ALL_KNOBS
    assert hash(FaultSpec(loss=0.1)) == hash(FaultSpec(loss=0.1))
    assert FaultSpec(loss=0.1) != FaultSpec(loss=0.2)
    assert "loss=0.1" in repr(FaultSpec(loss=0.1))
    with pytest.raises(AttributeError):
        CLEAR.loss = 0.5
    assert CLEAR.replace(loss=0.3) == FaultSpec(loss=0.3)
    with pytest.raises(ConfigError, match="'loss'"):
        CLEAR.replace(loss=3)
    with pytest.raises(ConfigError, match="'bogus'"):
        CLEAR.replace(bogus=3)


@pytest.mark.parametrize(
    "d",
    [
        {"direction": "both", "delay_s": 0.05, "loss": 0.2, "for_s": 5.0},
        {"direction": "to_robot", "partition": True},
        {"direction": "from_robot", "rate_limit_hz": 20, "duplicate": 0.5},
        {"to_robot": {"delay_s": 0.1}, "from_robot": {"loss": 0.3, "burst_len": 4}, "for_s": 2},
    ],
)
def test_link_faults_round_trip(d):
    lf = LinkFaults.from_dict(d)
    again = LinkFaults.from_dict(lf.to_dict())
    assert again == lf
    assert pickle.loads(pickle.dumps(lf)) == lf


def test_link_faults_directions():
    spec = FaultSpec(delay_s=0.05, loss=0.2)
    both = LinkFaults.from_dict({"delay_s": 0.05, "loss": 0.2})  # direction defaults to both
    assert both.to_robot == both.from_robot == spec and both.for_s is None
    to = LinkFaults.from_dict({"direction": "to_robot", "delay_s": 0.05, "loss": 0.2})
    assert to.to_robot == spec and to.from_robot == CLEAR
    assert to.spec("to_robot") == spec
    frm = LinkFaults.from_dict({"direction": "from_robot", "delay_s": 0.05, "loss": 0.2})
    assert frm.from_robot == spec and frm.to_robot == CLEAR
    assert LinkFaults.from_dict({}).is_clear()
    assert LinkFaults.from_dict({"direction": "both"}) == LinkFaults()
    assert to.to_dict()["direction"] == "to_robot"
    nested = LinkFaults(FaultSpec(delay_s=0.1), FaultSpec(loss=0.1)).to_dict()
    assert set(nested) == {"to_robot", "from_robot"}


@pytest.mark.parametrize(
    "d, key",
    [
        ({"direction": "sideways"}, "direction"),
        ({"direction": None}, "direction"),
        ({"for_s": -1}, "for_s"),
        ({"for_s": 0}, "for_s"),
        ({"for_s": "5s"}, "for_s"),
        ({"until": 3}, "until"),
        ({"loss": 2}, "loss"),
        ({"to_robot": {"loss": 2}}, "loss"),
        ({"to_robot": {"lag": 2}}, "lag"),
        ({"to_robot": {}, "delay_s": 0.1}, "delay_s"),
        ({"to_robot": 0.1}, "to_robot"),
    ],
)
def test_link_faults_validation_names_the_key(d, key):
    with pytest.raises(ConfigError, match="'%s'" % key):
        LinkFaults.from_dict(d)
