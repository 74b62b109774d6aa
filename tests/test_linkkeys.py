"""``cluster keys new``: keys for both ends of the brick's UDP link."""

import os
import stat
import subprocess
import sys

import pytest

from clusterspace.linkkeys import new_keys
from protocol.errors import ConfigError
from protocol.udp_frames import GATEWAY, ROBOT, FrameAuth, load_key


def test_keys_are_random_private_and_load_on_both_sides(tmp_path):
    paths = new_keys(["r1", "r2"], str(tmp_path / "keys"))
    assert [os.path.basename(p) for p in paths] == ["r1.key", "r2.key"]
    for path in paths:
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    k1, k2 = load_key(paths[0]), load_key(paths[1])
    assert k1 != k2 and len(k1) == 32
    robot, gateway = FrameAuth(k1, ROBOT, "r1"), FrameAuth(k1, GATEWAY, "r1")
    assert gateway.open(robot.seal("state", b"x"))[2] == b"x"


def test_existing_keys_are_kept_unless_forced(tmp_path):
    (path,) = new_keys(["r1"], str(tmp_path))
    before = load_key(path)
    with pytest.raises(ConfigError, match="exist"):
        new_keys(["r1"], str(tmp_path))
    assert load_key(path) == before
    new_keys(["r1"], str(tmp_path), force=True)
    assert load_key(path) != before


@pytest.mark.parametrize(
    "ids,named", [([], "at least one"), (["r1", "r1"], "unique"), (["bad id"], "invalid")]
)
def test_bad_ids(tmp_path, ids, named):
    with pytest.raises(ConfigError, match=named):
        new_keys(ids, str(tmp_path))
    assert list(tmp_path.iterdir()) == []


def test_bad_key_files_name_the_file(tmp_path):
    bad = tmp_path / "r1.key"
    bad.write_text("not hex\n")
    with pytest.raises(ConfigError, match="r1.key"):
        load_key(str(bad))
    with pytest.raises(ConfigError, match="cannot read"):
        load_key(str(tmp_path / "missing.key"))


def test_the_cli(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "clusterspace",
            "keys",
            "new",
            "r1",
            "r2",
            "-o",
            str(tmp_path / "k"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("key: ") == 2
    again = subprocess.run(
        [sys.executable, "-m", "clusterspace", "keys", "new", "r1", "-o", str(tmp_path / "k")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert again.returncode == 2 and "--force" in again.stderr
