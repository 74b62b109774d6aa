"""Bad world files and [safety] values reach a user as one line naming the key (exit 2),
from the live commands, before anything connects or starts."""

import subprocess
import sys

import pytest

BAD_WORLDS = {
    "obstacles[0].radius_m": (
        '[[obstacles]]\nkind = "circle"\ncenter = [0.5, 1.0]\nradius_m = -0.1\n'
    ),
    "obstacles[0].points": (
        '[[obstacles]]\nkind = "polygon"\npoints = [[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]]\n'
    ),
    "arena.bounds": "[arena]\nbounds = [1.0, 0.0, 0.0, 1.0]\n",
    "unknown key 'walls'": "walls = 3\n",
}


def _cluster(*args):
    return subprocess.run(
        [sys.executable, "-m", "clusterspace", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.parametrize("key", sorted(BAD_WORLDS))
def test_a_bad_world_file_is_one_line_naming_the_key(tmp_path, key):
    path = tmp_path / "world.toml"
    path.write_text(BAD_WORLDS[key])
    for args in (
        ["coordinator", "--dry-run", "--set", "world_file=%s" % path],
        ["up", "--world", str(path), "--duration", "1"],
    ):
        proc = _cluster(*args)
        assert proc.returncode == 2, (args, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and key in lines[0] and str(path) in lines[0], lines


def test_a_robot_starting_inside_an_obstacle_of_the_world_is_refused_by_up(tmp_path):
    path = tmp_path / "world.toml"
    # cluster up's default robots start at (0.2, 0) and (0, 0)
    path.write_text('[[obstacles]]\nkind = "circle"\ncenter = [0.0, 0.0]\nradius_m = 0.05\n')
    proc = _cluster("up", "--world", str(path), "--duration", "1")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "inside obstacles[0]" in lines[0], lines


@pytest.mark.parametrize(
    "setting,key", [("safety.margin_m=-2", "safety.margin_m"), ("safety.bogus=1", "bogus")]
)
def test_a_bad_safety_setting_is_one_line_naming_the_key(setting, key):
    proc = _cluster("coordinator", "--dry-run", "--set", setting)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0], lines
