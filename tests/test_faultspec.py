"""Fault specs (clusterspace/faultspec.py): units, the wire map, the description, the frame."""

import pytest

from clusterspace import faultspec
from protocol import codec
from protocol.errors import ConfigError
from protocol.faults import CLEAR_LINK, FaultSpec, LinkFaults
from protocol.messages import Fault


@pytest.mark.parametrize(
    "text, seconds",
    [
        ("50ms", 0.05),
        ("0.05s", 0.05),
        ("2s", 2.0),
        ("2", 2.0),
        (" 3 ms ", 0.003),
        ("0", 0.0),
        (".5s", 0.5),
        ("1e-3s", 0.001),
        ("1500ms", 1.5),
    ],
)
def test_durations(text, seconds):
    assert faultspec.parse_duration(text, "--delay") == pytest.approx(seconds, abs=1e-12)


@pytest.mark.parametrize(
    "text, match",
    [
        ("5m", "ambiguous"),
        ("1min", "ambiguous"),
        ("2us", "ambiguous"),
        ("abc", "not a duration"),
        ("", "not a duration"),
        ("-1s", "negative"),
        ("nan", "not a duration"),
        ("inf", "not a duration"),
        ("1e400", "finite"),
        ("1.2.3s", "not a duration"),
    ],
)
def test_bad_durations_name_the_option(text, match):
    with pytest.raises(ConfigError, match=match) as err:
        faultspec.parse_duration(text, "--delay")
    assert str(err.value).startswith("--delay:")


@pytest.mark.parametrize(
    "text, fraction",
    [
        ("20%", 0.2),
        ("0.2", 0.2),
        ("0", 0.0),
        ("1", 1.0),
        ("100%", 1.0),
        ("0.5%", 0.005),
        (" 5 % ", 0.05),
    ],
)
def test_fractions(text, fraction):
    assert faultspec.parse_fraction(text, "--loss") == pytest.approx(fraction)


@pytest.mark.parametrize(
    "text, match",
    [
        ("20", "did you mean 20%"),
        ("150%", "above 100%"),
        ("-5%", "negative"),
        ("nan", "not a fraction"),
        ("x%", "not a fraction"),
        ("1e400", "finite"),
    ],
)
def test_bad_fractions(text, match):
    with pytest.raises(ConfigError, match=match):
        faultspec.parse_fraction(text, "--loss")


def test_positive_numbers():
    assert faultspec.parse_positive("3", "--burst") == 3.0
    for bad in ("0", "-2", "x", "inf"):
        with pytest.raises(ConfigError, match="--burst"):
            faultspec.parse_positive(bad, "--burst")


def test_wire_spec_nested_form_round_trips():
    faults = LinkFaults(FaultSpec(delay_s=0.1), FaultSpec(loss=0.5), for_s=1.0)
    wire = faultspec.wire_spec(faults)
    assert wire == {"to_robot": {"delay_s": 0.1}, "from_robot": {"loss": 0.5}, "for_s": 1.0}
    assert LinkFaults.from_dict(wire) == faults
    assert faultspec.wire_spec(CLEAR_LINK) == {}


def test_build_faults_maps_fault_key_errors_to_options():
    with pytest.raises(ConfigError, match=r"^--reorder-delay: fault key 'reorder_delay_s'"):
        faultspec.build_faults("set", reorder=0.1, reorder_delay_s=0.0)


def test_fault_message_is_a_valid_fault_frame():
    frame = faultspec.fault_message("r1", {"direction": "both", "loss": 0.3}, 7, 1.5)
    msg = codec.decode(frame, expected_kind="fault")
    assert msg == Fault(id="r1", seq=7, t=1.5, spec={"direction": "both", "loss": 0.3})


def test_same_faults_compares_meaning_not_spelling():
    assert faultspec.same_faults({"loss": 0.3}, {"direction": "both", "loss": 0.3})
    assert faultspec.same_faults({}, {})
    assert faultspec.same_faults({}, {"delay_s": 0.0})
    assert not faultspec.same_faults({}, {"loss": 0.3})
    assert not faultspec.same_faults({"loss": 0.3, "for_s": 2.0}, {"loss": 0.3})
    assert not faultspec.same_faults({"bogus": 1}, {"loss": 0.3})


def test_describe():
    assert faultspec.describe({}) == "clear"
    assert (
        faultspec.describe({"direction": "both", "delay_s": 0.02, "loss": 0.3, "for_s": 3.0})
        == "both: delay 20 ms, loss 30%; for 3 s"
    )
    assert faultspec.describe({"direction": "to_robot", "partition": True}) == "to_robot: partition"
    assert "bursts of 3" in faultspec.describe({"loss": 0.2, "burst_len": 3})
    assert faultspec.describe({"bogus": 1}).startswith("unreadable")
