"""``cluster fault``: parsing, message building, confirmation logic (no network)."""

import pytest

from clusterspace import faultcli, faultspec
from clusterspace.cli import build_parser
from protocol.errors import ConfigError, InvalidIdError
from protocol.faults import CLEAR, FaultSpec, LinkFaults
from protocol.messages import Info


def parse(*argv):
    return build_parser().parse_args(["fault"] + list(argv))


# ------------------------------------------------------------------ building the message


def test_the_documented_example_sends_the_documented_map():
    # protocol/faults.py: "cluster fault set ROBOT --delay 50ms --loss 20% --direction both
    # --for 5s sends the first example"
    args = parse(
        "set", "r1", "--delay", "50ms", "--loss", "20%", "--direction", "both", "--for", "5s"
    )
    faults = faultcli.faults_from_args(args)
    assert faults == LinkFaults.on("both", FaultSpec(delay_s=0.05, loss=0.2), for_s=5.0)
    assert faultspec.wire_spec(faults) == {
        "direction": "both",
        "delay_s": 0.05,
        "loss": 0.2,
        "for_s": 5.0,
    }


def test_every_set_option_reaches_the_spec():
    args = parse(
        "set",
        "r1",
        "--delay",
        "20ms",
        "--jitter",
        "5ms",
        "--loss",
        "10%",
        "--burst",
        "3",
        "--duplicate",
        "5%",
        "--reorder",
        "0.1",
        "--reorder-delay",
        "30ms",
        "--rate-limit",
        "20",
        "--direction",
        "from_robot",
    )
    faults = faultcli.faults_from_args(args)
    assert faults.to_robot == CLEAR
    assert faults.from_robot == FaultSpec(
        delay_s=0.02,
        jitter_s=0.005,
        loss=0.1,
        burst_len=3,
        duplicate=0.05,
        reorder=0.1,
        reorder_delay_s=0.03,
        rate_limit_hz=20.0,
    )
    wire = faultspec.wire_spec(faults)
    assert wire["direction"] == "from_robot"
    assert LinkFaults.from_dict(wire) == faults


def test_partition_and_clear():
    faults = faultcli.faults_from_args(
        parse("partition", "r2", "--direction", "to_robot", "--for", "2s")
    )
    assert faultspec.wire_spec(faults) == {"direction": "to_robot", "partition": True, "for_s": 2.0}
    assert faultspec.wire_spec(faultcli.faults_from_args(parse("clear", "r2"))) == {}
    assert faultspec.wire_spec(faultcli.faults_from_args(parse("clear"))) == {}
    assert parse("clear").robot is None


@pytest.mark.parametrize(
    "argv, match",
    [
        (("set", "r1"), "at least one fault"),
        (("set", "r1", "--burst", "3"), "changes nothing"),
        (("set", "r1", "--delay", "0s"), "changes nothing"),
        (("set", "r1", "--loss", "90%", "--burst", "3"), r"--loss: fault key 'loss'.*burst_len"),
        (("set", "r1", "--delay", "1ms", "--for", "0s"), "--for"),
        (("set", "r1", "--delay", "1ms", "--for", "5m"), "--for.*ambiguous"),
        (("partition", "r1", "--for", "-1"), "--for"),
    ],
)
def test_invalid_combinations_are_config_errors_naming_the_option(argv, match):
    with pytest.raises(ConfigError, match=match):
        faultcli.faults_from_args(parse(*argv))


def test_direction_must_be_known():
    with pytest.raises(SystemExit):
        parse("set", "r1", "--loss", "1%", "--direction", "sideways")


def test_show_table():
    text = faultcli.show_table(
        {
            "r1": {"present": True, "answered": True, "fault": {"loss": 0.3}},
            "r2": {"present": True, "answered": True, "fault": {}},
            "r3": {"present": True, "answered": False, "fault": None},
        }
    )
    lines = text.splitlines()
    assert lines[0].split() == ["robot", "present", "fault"]
    assert "both: loss 30%" in lines[1] and lines[1].startswith("r1")
    assert lines[2].split() == ["r2", "yes", "-"]
    assert "no info reply" in lines[3]
    assert "no robot present" in faultcli.show_table({})


def test_help_states_the_units():
    parser = build_parser()
    sub = parser._subparsers._group_actions[0].choices["fault"]
    text = sub.format_help()
    assert "a bare number is seconds" in text
    assert "20% or 0.2" in text


# ------------------------------------------------------------------ confirmation logic


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        self.t += 0.05
        return self.t


class FakeNet:
    """Applies published faults after ``lose_first`` publishes; ``answer`` False: mute."""

    cluster = "t"

    def __init__(self, present=("r1", "r2"), lose_first=0, answer=True, deny=False):
        self._present = set(present)
        self.lose_first = lose_first
        self.answer = answer
        self.deny = deny  # every frame refused on the way (the ACL)
        self.published = []
        self.faults = dict((rid, {}) for rid in present)
        self.fault_seqs = {}
        self.closed = False
        self._seq = 1000

    def present(self):
        return set(self._present)

    def publish(self, rid, spec):
        self._seq += 1
        self.published.append((rid, dict(spec)))
        if len(self.published) > self.lose_first and not self.deny:
            self.faults[rid] = dict(spec)
            self.fault_seqs[rid] = self._seq
        return self._seq

    def infos(self, rids):
        out = {}
        for rid in rids:
            out[rid] = (
                None
                if not self.answer
                else Info(
                    id=rid,
                    seq=0,
                    t=0.0,
                    backend="sim",
                    version="x",
                    wheel_radius_m=0.03,
                    wheel_separation_m=0.1,
                    max_wheel_speed_radps=10.0,
                    fault=self.faults[rid],
                )
            )
        return out

    def close(self):
        self.closed = True


def never():
    return False


def test_confirmation_succeeds_when_the_info_shows_the_fault():
    net = FakeNet()
    ok, elapsed, last = faultcli.apply_and_confirm(
        net, "r1", {"loss": 0.3}, never, clock=FakeClock()
    )
    assert ok and last == {"loss": 0.3}
    assert net.published == [("r1", {"loss": 0.3})]


def test_a_lost_first_frame_is_published_again():
    net = FakeNet(lose_first=1)
    ok, _, _ = faultcli.apply_and_confirm(
        net, "r1", {"loss": 0.3}, never, timeout_s=2.0, clock=FakeClock()
    )
    assert ok
    assert len(net.published) == 2


def test_an_identical_fault_in_force_does_not_confirm_a_refused_request():
    """The ACL denied the frame while the same fault was already active: "confirmed by the
    robot" was printed from the old fault.  Confirmation is of this request's seq."""
    net = FakeNet(deny=True)
    net.faults["r1"] = {"loss": 0.3}  # the earlier request's, applied
    net.fault_seqs["r1"] = 7
    ok, _, last = faultcli.apply_and_confirm(
        net, "r1", {"loss": 0.3}, never, timeout_s=1.0, clock=FakeClock()
    )
    assert not ok and last == {"loss": 0.3}
    assert len(net.published) >= 2  # published again, never taken
    older = FakeNet(deny=True)  # an agent too old to report fault_seq: the spec alone
    older.faults["r1"] = {"loss": 0.3}
    ok, _, _ = faultcli.apply_and_confirm(
        older, "r1", {"loss": 0.3}, never, timeout_s=1.0, clock=FakeClock()
    )
    assert ok


def test_no_confirmation_within_the_timeout():
    net = FakeNet(lose_first=10**6)
    ok, elapsed, last = faultcli.apply_and_confirm(
        net, "r1", {"loss": 0.3}, never, timeout_s=1.0, clock=FakeClock()
    )
    assert not ok and last == {}
    assert 1.0 <= elapsed < 1.3
    mute = FakeNet(answer=False)
    ok, _, last = faultcli.apply_and_confirm(
        mute, "r1", {"loss": 0.3}, never, timeout_s=0.5, clock=FakeClock()
    )
    assert not ok and last is None


def run_with(monkeypatch, net, *argv):
    monkeypatch.setattr(faultcli, "_Net", lambda router, cluster, zenoh_extra=None: net)
    return faultcli.run(parse(*argv), never)


def test_run_unknown_robot_is_an_error_not_a_no_op(monkeypatch, capsys):
    net = FakeNet()
    assert run_with(monkeypatch, net, "set", "r9", "--loss", "10%") == 1
    err = capsys.readouterr().err
    assert "'r9' is not present" in err and "r1, r2" in err
    assert net.published == [] and net.closed


def test_run_invalid_robot_id_is_an_invalid_id_error(monkeypatch):
    with pytest.raises(InvalidIdError, match="r/1"):
        run_with(monkeypatch, FakeNet(), "set", "r/1", "--loss", "10%")


def test_run_set_confirms(monkeypatch, capsys):
    net = FakeNet()
    assert run_with(monkeypatch, net, "set", "r1", "--loss", "30%", "--for", "3s") == 0
    assert net.faults["r1"] == {"direction": "both", "loss": 0.3, "for_s": 3.0}
    assert "confirmed" in capsys.readouterr().out


def test_run_not_confirmed_exits_1(monkeypatch, capsys):
    net = FakeNet(lose_first=10**6)
    assert run_with(monkeypatch, net, "set", "r1", "--loss", "30%", "--timeout", "0.3s") == 1
    assert "did not confirm" in capsys.readouterr().err


def test_run_clear_without_robot_clears_every_present_robot(monkeypatch, capsys):
    net = FakeNet()
    net.faults = {"r1": {"loss": 0.3}, "r2": {"partition": True}}
    assert run_with(monkeypatch, net, "clear") == 0
    assert sorted(rid for rid, _ in net.published) == ["r1", "r2"]
    assert net.faults == {"r1": {}, "r2": {}}
    empty = FakeNet(present=())
    assert run_with(monkeypatch, empty, "clear") == 0
    assert "nothing to clear" in capsys.readouterr().out


def test_run_show_json(monkeypatch, capsys):
    import json

    net = FakeNet()
    net.faults["r1"] = {"loss": 0.3}
    assert run_with(monkeypatch, net, "show", "--json") == 0
    out = json.loads(capsys.readouterr().out)
    assert out == {
        "cluster": "t",
        "robots": {
            "r1": {"present": True, "answered": True, "fault": {"loss": 0.3}},
            "r2": {"present": True, "answered": True, "fault": {}},
        },
    }


def test_show_asks_again_for_a_robot_whose_reply_was_late(monkeypatch, capsys):
    """A robot whose info reply missed the first query's timeout (a loaded machine: seen
    as a flaky integration test) is asked again, alone; one that never answers is
    reported as not answered after SHOW_QUERY_ROUNDS rounds."""
    import json

    class LateNet(FakeNet):
        def __init__(self, late):
            super().__init__()
            self.late = dict(late)  # rid -> rounds without a reply
            self.asked = []

        def infos(self, rids):
            self.asked.append(list(rids))
            out = super().infos(rids)
            for rid in rids:
                if self.late.get(rid, 0) > 0:
                    self.late[rid] -= 1
                    out[rid] = None
            return out

    net = LateNet({"r2": 1})
    assert run_with(monkeypatch, net, "show", "--json") == 0
    robots = json.loads(capsys.readouterr().out)["robots"]
    assert robots["r2"] == {"present": True, "answered": True, "fault": {}}
    assert net.asked == [["r1", "r2"], ["r2"]]
    mute = LateNet({"r2": 99})
    assert run_with(monkeypatch, mute, "show", "--json") == 0
    robots = json.loads(capsys.readouterr().out)["robots"]
    assert robots["r2"] == {"present": True, "answered": False, "fault": None}
    assert mute.asked == [["r1", "r2"]] + [["r2"]] * (faultcli.SHOW_QUERY_ROUNDS - 1)


@pytest.mark.parametrize(
    "argv",
    [
        ("fault", "--router", "tcp/h:1", "--cluster", "c1", "set", "r1", "--loss", "1%"),
        ("fault", "set", "r1", "--loss", "1%", "--router", "tcp/h:1", "--cluster", "c1"),
        ("fault", "--cluster", "c1", "show", "--router", "tcp/h:1"),
        ("fault", "clear", "--router", "tcp/h:1", "--cluster", "c1"),
    ],
)
def test_router_and_cluster_before_or_after_the_sub_command(argv):
    args = build_parser().parse_args(list(argv))
    assert (args.router, args.cluster) == ("tcp/h:1", "c1")


def test_router_and_cluster_default_to_none():
    args = build_parser().parse_args(["fault", "show"])
    assert (args.router, args.cluster) == (None, None)
