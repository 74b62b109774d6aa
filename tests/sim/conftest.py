"""Fixtures shared by the tests of ``tests/sim``."""

import pytest

from tests.sim.sweep_checks import TINY


@pytest.fixture(scope="session")
def tiny():
    """The tiny resilience grid (:data:`tests.sim.sweep_checks.TINY`), run once on 2 workers."""
    from sim import sweep

    return sweep.run_sweep(workers=2, **TINY)
