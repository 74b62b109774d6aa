"""The wheel is complete: built from this tree, installed into a fresh venv, every shipped
command runs from a folder that is not the source tree.

The new venv gets the wheel with ``--no-deps`` and a ``.pth`` line pointing at this
interpreter's site-packages for numpy, scipy, zenoh, ... (no download).  A path added by a
``.pth`` line does not have its own ``.pth`` files processed, so this checkout's editable
install is invisible there: the project comes from the wheel only, which the test asserts.
"""

import json
import os
import pathlib
import subprocess
import sys
import sysconfig

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.slow, pytest.mark.integration]


def _run(argv, cwd, timeout_s=300):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run(
        [str(a) for a in argv],
        cwd=str(cwd),
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    assert proc.returncode == 0, (argv, proc.stdout[-2000:], proc.stderr[-3000:])
    return proc


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    """``(python, cluster)`` of a fresh venv with the wheel of this tree installed."""
    base = tmp_path_factory.mktemp("wheel")
    dist = base / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", dist, ROOT], base)
    (wheel,) = dist.glob("clusterspace-*.whl")
    env_dir = base / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", env_dir], base)
    python = env_dir / "bin" / "python"
    pip = [sys.executable, "-m", "pip", "--python", python]
    _run(pip + ["install", "--no-deps", "--no-index", "-q", wheel], base)
    purelib = _run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], base
    )
    site = pathlib.Path(purelib.stdout.strip())
    (site / "_dev_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run(pip + ["check"], base)
    return python, env_dir / "bin" / "cluster", site


def test_the_project_comes_from_the_wheel(venv, tmp_path):
    python, _, site = venv
    out = _run(
        [
            python,
            "-c",
            "import agents, coordinator, protocol, sim, clusterspace, clusterspace.bench\n"
            "for m in (agents, coordinator, protocol, sim, clusterspace, clusterspace.bench):\n"
            "    print(m.__file__)",
        ],
        tmp_path,
    )
    files = out.stdout.split()
    assert len(files) == 6
    for path in files:
        assert pathlib.Path(path).resolve().is_relative_to(site.resolve()), path
    # benchmarks/ (developer scripts) and tests/ are not shipped
    assert not (site / "benchmarks").exists() and not (site / "tests").exists()
    assert (site / "sim" / "scenarios" / "thesis" / "line-bafc-hold.toml").is_file()


def test_every_command_runs_from_another_folder(venv, tmp_path):
    _, cluster, _ = venv
    cwd = tmp_path / "work"
    cwd.mkdir()

    assert "COMMAND" in _run([cluster, "--help"], cwd).stdout

    listed = _run([cluster, "sim", "list"], cwd).stdout.splitlines()
    names = [line.split()[0] for line in listed]
    assert "thesis/line-bafc-hold" in names and "line-pd" in names

    run = _run(
        [
            cluster,
            "--log-level",
            "ERROR",
            "sim",
            "run",
            "thesis/line-bafc-hold",
            "--json",
            "--set",
            "duration_s=2",
        ],
        cwd,
    )
    metrics = json.loads(run.stdout)
    assert metrics["scenario"] == "line-bafc-hold" and metrics["duration_s"] == 2.0

    # shortened (--set duration_s=1 on every run): the full report takes minutes
    report = [cluster, "--log-level", "ERROR", "report", "thesis", "-o", "OUT.md"]
    _run(report + ["--figures", "FIGS", "--set", "duration_s=1"], cwd)
    text = (cwd / "OUT.md").read_text()
    assert "**Shortened**" in text and "](FIGS/line-bafc-hold.png)" in text
    assert (cwd / "FIGS" / "line-bafc-hold.png").stat().st_size > 10_000

    bench = _run([cluster, "--log-level", "ERROR", "bench", "--quick", "--json"], cwd)
    result = json.loads(bench.stdout)
    for key in (
        "machine",
        "controller_step_us",
        "loop_latency_ms",
        "sim_rtf",
        "plant_rtf",
        "irsim_rtf",
        "coordinator_tick_ms",
        "agent_tick_us",
        "agent_rss_mb",
    ):
        assert key in result, key
    for part in ("loop_latency_ms", "agent_rss_mb", "agent_tick_us", "sim_rtf"):
        assert "error" not in result[part], (part, result[part])

    # nothing but what the commands were told to write
    assert sorted(p.name for p in cwd.iterdir()) == ["FIGS", "OUT.md"]
