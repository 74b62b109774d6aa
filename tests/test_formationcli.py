"""``cluster formation``: parsing, the request it sends, what it prints (no network)."""

import pytest

from clusterspace import formationcli
from clusterspace.cli import build_parser
from protocol.errors import ConfigError
from protocol.messages import FormationReply


def parse(*argv):
    return build_parser().parse_args(["formation"] + list(argv))


def test_set_takes_pairs_over_and_the_net_options_on_both_sides():
    args = parse("--cluster", "a", "set", "d_c=0.4", "Q_c=-1.5", "--over", "500ms")
    assert args.formation_command == "set" and args.cluster == "a"
    assert formationcli.parse_assignments(args.assignments) == {"d_c": 0.4, "Q_c": -1.5}
    assert formationcli.parse_over(args.over) == 0.5
    assert args.identity == "operator" and args.certs is None and not args.json
    args = parse("show", "--router", "tcp/127.0.0.1:1", "--cluster", "b", "--timeout", "1")
    assert (args.router, args.cluster, args.timeout) == ("tcp/127.0.0.1:1", "b", "1")
    for text, seconds in (("5", 5.0), ("5s", 5.0), ("500ms", 0.5), ("0", 0.0), ("600s", 600.0)):
        assert formationcli.parse_over(text) == seconds
    with pytest.raises(SystemExit):
        parse("set")  # at least one pair


@pytest.mark.parametrize(
    "items,fragment",
    [
        (["d_c"], "expected NAME=VALUE"),
        (["=0.4"], "expected NAME=VALUE"),
        (["d_c=abc"], "not a finite number"),
        (["d_c=nan"], "not a finite number"),
        (["d_c=inf"], "not a finite number"),
        (["d_c=0.1", "d_c=0.2"], "given twice"),
        (["%s=1" % ("n" * 65)], "at most 64 characters"),
        (["v%d=1" % i for i in range(65)], "at most 64 NAME=VALUE pairs"),
    ],
)
def test_bad_pairs_are_config_errors_naming_the_item(items, fragment):
    with pytest.raises(ConfigError, match=fragment):
        formationcli.parse_assignments(items)


@pytest.mark.parametrize("text", ["-1s", "5m", "601", "soon"])
def test_bad_durations_are_config_errors(text):
    with pytest.raises(ConfigError, match="--over"):
        formationcli.parse_over(text)


def test_the_table_shows_mode_members_reference_target_and_time_scale():
    reply = FormationReply(
        "coord", 1, 0.0, True, "", "reformed", ["x_c", "d_c"], [1.0, 0.3], [1.5, 0.4],
        ["r2", "r1"], 0.5,
    )  # fmt: skip
    text = formationcli.reply_table(reply)
    assert "reformed" in text and "r2, r1" in text and "0.500" in text
    assert "d_c" in text and "0.3000" in text and "0.4000" in text
    assert formationcli.reply_dict(reply)["members"] == ["r2", "r1"]


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_ask_retries_only_a_request_that_found_nobody_early(monkeypatch):
    import protocol.zenoh_link as zl

    clock = FakeClock()
    calls = []

    def quick_nothing(session, cluster, payload, timeout_s):
        calls.append(timeout_s)
        clock.now += 0.01  # came back at once: no queryable on the route yet
        return None if len(calls) < 3 else b"reply"

    monkeypatch.setattr(zl, "request_formation", quick_nothing)
    monkeypatch.setattr(formationcli, "RETRY_PAUSE_S", 0.0)
    assert formationcli.ask(None, "c", b"p", 2.0, clock=clock) == b"reply"
    assert len(calls) == 3

    calls.clear()
    clock.now = 0.0

    def waited_out(session, cluster, payload, timeout_s):
        calls.append(timeout_s)
        clock.now += timeout_s  # the whole timeout: someone may have had it
        return None

    monkeypatch.setattr(zl, "request_formation", waited_out)
    assert formationcli.ask(None, "c", b"p", 2.0, clock=clock) is None
    assert calls == [2.0]
