"""A fixed-rate loop driver shared by the agent and coordinator runtimes.

Brick-side module: Python 3.5 compatible, standard library only.
"""

import time


def run_periodic(step, period_s, should_stop, clock=time.monotonic, sleep=time.sleep):
    """Call ``step(clock())`` every ``period_s`` seconds until ``should_stop()``.

    Deadlines are absolute (``start + k * period``, no drift); a step that overruns by
    more than one period skips the missed deadlines instead of bursting to catch up.
    Returns the number of such overruns.
    """
    overruns = 0
    next_s = clock()
    while not should_stop():
        step(clock())
        next_s += period_s
        delay = next_s - clock()
        if delay > 0:
            sleep(delay)
        elif delay < -period_s:
            overruns += 1
            next_s = clock()
    return overruns
