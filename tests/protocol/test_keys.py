"""Key-expression builders, parser and id validation (protocol/keys.py)."""

import pytest

from protocol import keys
from protocol.errors import InvalidIdError

GOOD_IDS = ["r1", "a", "A_b-9", "x" * 32, "0", "-", "_", "robot-01_B"]
BAD_IDS = [
    "",
    "x" * 33,
    "a/b",
    "*",
    "**",
    "r 1",
    "r1\n",
    "\u00e9t\u00e9",
    "r\u0661",
    "$*",
    "a.b",
    None,
    1,
    b"r1",
    ["r1"],
]


@pytest.mark.parametrize("good", GOOD_IDS)
def test_validate_id_accepts_valid_ids(good):
    assert keys.validate_id(good) == good
    assert keys.is_valid_id(good)


@pytest.mark.parametrize("bad", BAD_IDS)
def test_validate_id_rejects_invalid_ids(bad):
    assert not keys.is_valid_id(bad)
    with pytest.raises(InvalidIdError, match="invalid robot id"):
        keys.validate_id(bad)


def test_validate_id_names_what_and_is_a_value_error():
    with pytest.raises(ValueError, match=r"invalid cluster id 'a/b'.*\[A-Za-z0-9_-\]\{1,32\}"):
        keys.validate_id("a/b", what="cluster id")


def test_default_cluster_is_a_valid_id():
    assert keys.DEFAULT_CLUSTER == "demo"
    assert keys.validate_id(keys.DEFAULT_CLUSTER, "cluster id") == "demo"


@pytest.mark.parametrize(
    "builder, channel",
    [
        (keys.state_key, "state"),
        (keys.cmd_key, "cmd"),
        (keys.alive_key, "alive"),
        (keys.info_key, "info"),
        (keys.fault_key, "fault"),
        (keys.truth_key, "truth"),
    ],
)
def test_robot_key_builders_follow_the_layout(builder, channel):
    key = builder("demo", "r1")
    assert key == "cs/demo/robot/r1/" + channel
    assert keys.robot_key("demo", "r1", channel) == key
    assert keys.parse_robot_key(key) == ("demo", "r1", channel)


def test_cluster_level_keys():
    assert keys.status_key("lab-2") == "cs/lab-2/status"
    assert keys.coordinator_alive_key("lab-2") == "cs/lab-2/coordinator/alive"
    assert keys.cluster_prefix("lab-2") == "cs/lab-2"


@pytest.mark.parametrize("channel", keys.ROBOT_CHANNELS)
def test_robot_wildcard(channel):
    assert keys.robot_wildcard("demo", channel) == "cs/demo/robot/*/" + channel


def test_channels_are_exactly_the_design_ones():
    assert keys.ROBOT_CHANNELS == ("state", "cmd", "alive", "info", "fault", "truth")


@pytest.mark.parametrize("bad", BAD_IDS)
def test_builders_reject_bad_robot_ids(bad):
    with pytest.raises(InvalidIdError, match="robot id"):
        keys.state_key("demo", bad)
    with pytest.raises(InvalidIdError, match="robot id"):
        keys.robot_key("demo", bad, "cmd")


@pytest.mark.parametrize("bad", BAD_IDS)
def test_builders_reject_bad_cluster_ids(bad):
    for build in (
        lambda: keys.cmd_key(bad, "r1"),
        lambda: keys.status_key(bad),
        lambda: keys.coordinator_alive_key(bad),
        lambda: keys.robot_wildcard(bad, "state"),
    ):
        with pytest.raises(InvalidIdError, match="cluster id"):
            build()


@pytest.mark.parametrize("channel", ["", "State", "status", "*", "cmd/x", None])
def test_unknown_channel_is_a_value_error(channel):
    with pytest.raises(ValueError, match="unknown robot channel"):
        keys.robot_key("demo", "r1", channel)
    with pytest.raises(ValueError, match="unknown robot channel"):
        keys.robot_wildcard("demo", channel)


@pytest.mark.parametrize(
    "key",
    [
        "",
        "cs",
        "cs/demo/status",
        "cs/demo/coordinator/alive",
        "cs/demo/robot/r1",
        "cs/demo/robot/r1/state/extra",
        "xx/demo/robot/r1/state",
        "cs/demo/robots/r1/state",
        "/cs/demo/robot/r1/state",
        "cs/demo/robot/r1/state/",
    ],
)
def test_parse_rejects_keys_of_another_layout(key):
    with pytest.raises(ValueError, match="not a robot key"):
        keys.parse_robot_key(key)


@pytest.mark.parametrize(
    "key, what",
    [
        ("cs/demo/robot/*/state", "robot id"),
        ("cs/demo/robot//state", "robot id"),
        ("cs/demo/robot/r 1/state", "robot id"),
        ("cs/*/robot/r1/state", "cluster id"),
        ("cs/d\u00e9mo/robot/r1/state", "cluster id"),
    ],
)
def test_parse_rejects_bad_ids(key, what):
    with pytest.raises(InvalidIdError, match=what):
        keys.parse_robot_key(key)


def test_parse_rejects_unknown_channel():
    with pytest.raises(ValueError, match="unknown robot channel"):
        keys.parse_robot_key("cs/demo/robot/r1/status")


def test_parse_accepts_key_objects_via_str():
    class FakeKeyExpr:
        def __str__(self):
            return "cs/demo/robot/r7/truth"

    assert keys.parse_robot_key(FakeKeyExpr()) == ("demo", "r7", "truth")
