"""A 30 s soak with chaos (benchmarks/soak.py) as a subprocess: a real router, coordinator
and three simulated agents under every fault kind the project knows; the run must be clean."""

import json
import os
import subprocess
import sys

import pytest

from benchmarks.soak import KINDS, RECOVERY_LIMIT_S

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_a_30_s_soak_with_chaos_is_clean(tmp_path):
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.soak", "--duration", "30", "--robots", "3", "--json"]
        + ["--log-dir", str(tmp_path / "logs")],
        cwd=ROOT,
        env=env,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.stdout, proc.stderr[-3000:]
    result = json.loads(proc.stdout)
    why = json.dumps(result["invariant_violations"], indent=1) + proc.stderr[-3000:]
    assert result["invariant_violations"] == [], why
    assert result["states_unaccounted"] == 0, why
    assert result["processes_left"] == 0, why
    assert proc.returncode == 0, why
    # the run did inject faults (one round of every kind fits in 30 s on an idle machine;
    # at least the first several do on a loaded one), and each one injected recovered
    injected = result["faults_injected"]
    assert sum(injected.values()) >= 5 and set(injected) <= set(KINDS), injected
    for kind, count in injected.items():
        figures = result["recoveries"][kind]
        assert figures["count"] == figures["recovered"] == count, (kind, figures)
        assert figures["max_s"] <= RECOVERY_LIMIT_S[kind], (kind, figures)
    # the checks looked at something
    assert result["checks"]["states_checked_watchdog"] > 1000
    assert result["checks"]["states_checked_accounting"] > 1000
    # (one interval per robot between two checkpoints, one checkpoint per fault; those
    # with a restart of the coordinator or of that agent are not judged)
    assert result["checks"]["accounting_intervals"] >= 2 * sum(injected.values())
