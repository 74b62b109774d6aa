"""The fixed-rate loop driver on a fake clock."""

from protocol.periodic import run_periodic


class FakeClock:
    def __init__(self):
        self.now = 0.0
        self.sleeps = []

    def __call__(self):
        return self.now

    def sleep(self, seconds):
        self.sleeps.append(seconds)
        self.now += seconds


def test_steps_on_absolute_deadlines_without_drift():
    clock = FakeClock()
    calls = []

    def step(now):
        calls.append(now)
        clock.now += 0.003  # each step costs 3 ms

    run_periodic(step, 0.01, lambda: len(calls) >= 100, clock, clock.sleep)
    # step k starts at exactly k * 10 ms although every step took 3 ms
    assert [round(t, 9) for t in calls[:3]] == [0.0, 0.01, 0.02]
    assert abs(calls[-1] - 0.99) < 1e-9


def test_an_overrun_skips_the_backlog_and_is_counted():
    clock = FakeClock()
    calls = []

    def step(now):
        calls.append(now)
        clock.now += 0.05 if len(calls) == 3 else 0.001  # the third step takes 50 ms

    overruns = run_periodic(step, 0.01, lambda: len(calls) >= 6, clock, clock.sleep)
    assert overruns == 1
    gaps = [b - a for a, b in zip(calls, calls[1:])]
    assert all(g > 0.0 for g in gaps)
    # no burst of back-to-back steps after the overrun: the next ones are 10 ms apart
    assert abs(gaps[-1] - 0.01) < 1e-9
