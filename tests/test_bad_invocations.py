"""Bad invocations a new user tried (issue 20), each as a real ``cluster`` process: a non-zero
exit, no traceback, one line naming the problem, and nothing run first (an output path
that cannot be written is refused before the run, not after it)."""

import os
import subprocess
import sys

import pytest

from clusterspace.linkkeys import new_keys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENARIO = os.path.join(ROOT, "sim", "scenarios", "line-pd.toml")
SHORT = ("--set", "duration_s=0.3")

#: (argv, what the error line must say); "afile" is a plain file in the working folder,
#: "bad.toml" a file that is not UTF-8, "keys/r9.key" a valid robot key
CASES = [
    (["sim", "run", SCENARIO, *SHORT, "--plot", "afile/x"], "--plot afile/x: a file is in the way"),
    (["sim", "run", SCENARIO, *SHORT, "--record", "afile/x.mcap"], "a file is in the way"),
    (["up", "--summary-json", "afile/s.json"], "--summary-json afile: a file is in the way"),
    (["up", "--log-dir", "afile/logs"], "--log-dir afile/logs: a file is in the way"),
    (["up", "--plot", "afile/figures"], "--plot afile/figures: a file is in the way"),
    (["up", "--router", "garbage"], "endpoint 'garbage' is not of the form tcp/HOST:PORT"),
    (["up", "--router", "udp/127.0.0.1:7447"], "is not of the form tcp/HOST:PORT"),
    (["bundle", "-o", "afile/x.pyz"], "Not a directory"),
    (["keys", "new", "r1", "-o", "afile/keys"], "Not a directory"),
    (["sim", "ev3fs", "afile/tree"], "DIR afile/tree: a file is in the way"),
    (["sim", "ev3fs", "tree", "--robots", "r1,r1"], "--robots: robot id r1 given twice"),
    (["sim", "ev3fs", "tree", "--robots", ""], "--robots: invalid robot id ''"),
    (["sim", "run", "bad.toml"], "scenario bad.toml is not UTF-8 text"),
    (
        ["sim", "run", SCENARIO, *SHORT, "--set", "reference.shape=[0.0]"],
        "[reference].shape: d_c must be > 0 (a length, m), got 0.0",
    ),
    (
        ["sim", "run", SCENARIO, *SHORT, "--set", "reference.shape=[-0.25]"],
        "d_c must be > 0 (a length, m), got -0.25",
    ),
    (
        [
            "agent",
            "--link",
            "udp://nohost.invalid:1",
            "--key-file",
            "keys/r9.key",
            "--robot-id",
            "r9",
        ],
        "cannot resolve the gateway's host 'nohost.invalid'",
    ),
    (["fault", "set", "r1", "--loss", "-5%"], "--loss: '-5%' is negative"),
    (["fault", "set", "r1", "--delay", "-5ms"], "--delay: '-5ms' is negative"),
    (["fault", "partition", "r1", "--for", "-1s"], "--for: '-1s' is negative"),
]


@pytest.fixture
def work(tmp_path):
    (tmp_path / "afile").write_text("a file, not a folder\n")
    (tmp_path / "bad.toml").write_bytes(b"\xff\xfe name = 1\n")
    new_keys(["r9"], str(tmp_path / "keys"))
    return tmp_path


@pytest.mark.slow
@pytest.mark.parametrize(
    "argv, says", CASES, ids=[" ".join(a[:2]) + ":" + s[:20] for a, s in CASES]
)
def test_a_bad_invocation_gets_one_line_and_no_traceback(work, argv, says):
    proc = subprocess.run(
        [sys.executable, "-m", "clusterspace", *argv],
        cwd=str(work),
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": ROOT},
    )
    output = proc.stdout + proc.stderr
    assert proc.returncode != 0, output
    assert "Traceback" not in output, output
    errors = [line for line in output.splitlines() if "error:" in line]
    assert len(errors) == 1, output
    assert says in errors[0], output
    assert not list(work.glob("**/*.mcap")) and not (work / "tree").exists()  # nothing ran


@pytest.mark.slow
def test_a_recording_into_a_new_folder_makes_it_as_a_plot_does(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "clusterspace", "sim", "run", SCENARIO, *SHORT]
        + ["--record", "out/sc/x.mcap", "--plot", "out/figures"],
        cwd=str(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": ROOT},
    )
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out" / "sc" / "x.mcap").stat().st_size > 1000
    assert (tmp_path / "out" / "figures" / "paths.png").is_file()


@pytest.mark.slow
def test_a_reader_that_goes_away_is_no_error(tmp_path):
    """``cluster sim list | head -1``: the closed pipe is no error (it printed "error: Broken
    pipe", before that a BrokenPipeError traceback); quiet, exit 141 as a shell reports a
    tool killed by SIGPIPE."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "clusterspace", "sim", "list"],
        cwd=str(tmp_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={
            k: v for k, v in {**os.environ, "PYTHONPATH": ROOT}.items() if k != "PYTHONUNBUFFERED"
        },
    )
    proc.stdout.close()  # the reader is gone before a line was written
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 141, err
    assert b"Traceback" not in err and b"error" not in err, err
