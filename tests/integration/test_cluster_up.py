"""``cluster up`` as a user runs it: a supervisor process with its children."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.integration.conftest import faulty_line_scenario, free_port

pytestmark = pytest.mark.integration


def processes_mentioning(text):
    """PIDs of live processes whose command line contains ``text``."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            with open("/proc/%s/cmdline" % pid, "rb") as fh:
                cmdline = fh.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmdline:
            found.append((int(pid), cmdline))
    return found


def run_up(tmp_path, *extra, stop_after_s=None):
    endpoint = "tcp/127.0.0.1:%d" % free_port()
    argv = [
        sys.executable,
        "-m",
        "clusterspace",
        "--log-level",
        "WARNING",
        "up",
        "--router",
        endpoint,
        "--cluster",
        "upt",
        *extra,
    ]
    proc = subprocess.Popen(
        argv,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        cwd=str(tmp_path),
    )
    if stop_after_s is not None:
        time.sleep(stop_after_s)
        proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    return proc.returncode, out.decode(), endpoint


@pytest.mark.slow
def test_up_runs_for_its_duration_converges_writes_figures_and_leaves_nothing(tmp_path):
    code, out, endpoint = run_up(
        tmp_path, "--duration", "12", "--plot", "fig", "--summary-json", "summary.json"
    )
    assert code == 0, out
    assert "running" in out
    assert "final cluster errors" in out
    assert "formation converged (|e_Q_c| < 0.05 rad, |e_d_c| < 1 cm): yes" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["converged"] is True
    assert abs(summary["final_error"]["d_c"]) < 0.01
    for name in ("paths.png", "errors.png"):
        png = tmp_path / "fig" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert "figure: fig/%s" % name in out
    assert processes_mentioning(endpoint) == []


@pytest.mark.slow
def test_up_stops_cleanly_on_ctrl_c(tmp_path):
    code, out, endpoint = run_up(tmp_path, stop_after_s=6.0)
    assert code == 0, out
    assert "final cluster errors" in out
    assert processes_mentioning(endpoint) == []


def test_up_rejects_a_bad_override_before_starting_anything(tmp_path):
    code, out, endpoint = run_up(tmp_path, "--duration", "5", "--agent-set", "cmd_timeout_s=-1")
    assert code == 2
    assert "cmd_timeout_s" in out
    assert processes_mentioning(endpoint) == []


@pytest.mark.slow
def test_up_runs_a_scenario_file_and_sends_its_faults_on_schedule(tmp_path):
    # 12 s of the line with a 30 % loss window on r2 from 3 s to 7 s, and no push
    scenario = faulty_line_scenario(tmp_path, 12.0, "r2", 3.0, 7.0, 0.3)
    code, out, _ = run_up(tmp_path, "--scenario", str(scenario), "--controller", "bafc")
    assert code == 0, out
    fault_lines = [line for line in out.splitlines() if "fault on r2" in line]
    assert len(fault_lines) == 1 and "'for_s': 4.0" in fault_lines[0], out
    # the coordinator's status shows r2 with the fault flag while it lasts, then clean
    flagged = [line for line in out.splitlines() if "r2[fault" in line]
    assert 2 <= len(flagged) <= 5, out
    status_lines = [line for line in out.splitlines() if " running " in line]
    assert "r2[-" in status_lines[-1], out  # cleared by the agent when for_s ran out
    assert "formation converged (|e_Q_c| < 0.05 rad, |e_d_c| < 1 cm): yes" in out


def test_up_refuses_what_a_scenario_cannot_do_live_before_starting(tmp_path):
    # a shipped scenario by name (sim/scenarios/thesis/sinusoid-smc-two.toml)
    code, out, endpoint = run_up(tmp_path, "--scenario", "thesis/sinusoid-smc-two")
    assert code == 2 and "torque actuation exists only in `cluster sim run`" in out
    assert processes_mentioning(endpoint) == []
