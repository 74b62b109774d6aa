"""``cluster record`` and ``cluster plot`` logic without a network (clusterspace/record.py,
clusterspace/plotrec.py): the writer core fed by hand, the pure series/window functions,
and the figures of synthetic recordings written with the real McapRecorder."""

import argparse
import math

import pytest

from clusterspace import plotrec, record
from clusterspace.cli import build_parser
from protocol import codec, keys
from protocol.errors import ClusterspaceError, ConfigError, DecodeError
from protocol.messages import Cmd, Fault, Info, State, Status
from protocol.recording import McapRecorder, read_metadata, read_recording

T0 = 1_765_000_000.0  # a Unix time, as in a live recording
NAMES = ["x_c", "y_c", "Q_c", "d_c"]


def state(rid, seq, t_s=0.0, pose=(0.0, 0.0, 1.57)):
    return codec.encode(State(rid, seq, t_s, list(pose), [0.1, 0.0], [1.0, 1.0], seq - 1, []))


def cmd(rid, seq, v=0.1, w=0.0):
    return codec.encode(Cmd(rid, seq, 0.0, [v, w], 0.2))


def status(
    seq,
    mode="running",
    robots=None,
    values=(0.3, 0.1, 1.57, 0.25),
    reference=(0.3, 0.1, 1.5708, 0.25),
):
    error = [r - v for r, v in zip(reference, values)]
    return codec.encode(
        Status(
            "coordinator", seq, 0.0, mode, NAMES, list(values), list(reference), error, robots or {}
        )
    )


def info(rid):
    return codec.encode(Info(rid, 0, 0.0, "sim", "0.1.0", 0.028, 0.118, 15.0, {}))


class Clock:
    def __init__(self, t_s=T0):
        self.t_s = t_s

    def __call__(self):
        return self.t_s


# ------------------------------------------------------------------------ record: keys


def test_classify_key_splits_robot_and_cluster_keys():
    assert record.classify_key("demo", "cs/demo/robot/r1/state") == ("r1", "state")
    assert record.classify_key("demo", "cs/demo/robot/r-2/truth") == ("r-2", "truth")
    assert record.classify_key("demo", "cs/demo/status") == (None, "status")
    assert record.classify_key("demo", "cs/demo/other/thing") == (None, "other/thing")
    assert record.classify_key("demo", "cs/demo/robot/r1") == (None, "robot/r1")


def test_alive_owner_knows_robot_and_coordinator_tokens_only():
    assert record.alive_owner("demo", "cs/demo/robot/r1/alive") == ("robot", "r1")
    assert record.alive_owner("demo", "cs/demo/coordinator/alive") == ("coordinator", None)
    assert record.alive_owner("demo", "cs/other/robot/r1/alive") == (None, None)
    assert record.alive_owner("demo", "cs/demo/robot/r1/state") == (None, None)


# ---------------------------------------------------------------------- record: writer


def _live(tmp_path, clock=None, maxsize=record.QUEUE_SAMPLES):
    path = tmp_path / "live.mcap"
    rec = McapRecorder(path, cluster="demo", time_base="unix")
    queries = []
    live = record.LiveRecorder(rec, "demo", queries.append, clock=clock or Clock(), maxsize=maxsize)
    return path, rec, live, queries


def test_frames_are_recorded_on_their_key_and_bad_ones_rejected(tmp_path):
    clock = Clock()
    path, rec, live, _ = _live(tmp_path, clock)
    live.on_sample("cs/demo/robot/r1/state", state("r1", 0))
    clock.t_s += 0.01
    live.on_sample(keys.truth_key("demo", "r1"), state("r1", 0))
    live.on_sample(keys.cmd_key("demo", "r1"), cmd("r1", 1))
    live.on_sample(keys.status_key("demo"), status(1, mode="waiting"))
    live.on_sample(keys.status_key("demo"), status(2))
    live.on_sample(
        keys.fault_key("demo", "r2"), codec.encode(Fault("r2", 1, 0.0, {"loss": 0.5, "for_s": 1.0}))
    )
    live.on_sample("cs/demo/robot/r1/state", b"\xc1 not msgpack")
    live.on_sample("cs/demo/robot/r1/state", state("r2", 3))  # wrong id for the key
    live.on_sample("cs/demo/what/ever", b"x")
    assert live.pump(0.0) == 9
    rec.close()
    records = read_recording(path)
    topics = {r.topic for r in records}
    assert topics == {
        "cs/demo/robot/r1/state",
        "cs/demo/robot/r1/truth",
        "cs/demo/robot/r1/cmd",
        "cs/demo/status",
        "cs/demo/robot/r2/fault",
        "cs/demo/rejected",
        "cs/demo/events",
    }
    assert rec.messages == 6
    assert rec.rejected == {"decode": 1, "wrong_id": 1, "channel": 1}
    modes = [r.data["data"] for r in records if r.kind == "event"]
    assert modes == [
        {"mode": "waiting", "previous": None},
        {"mode": "running", "previous": "waiting"},
    ]
    assert records[0].t_s == pytest.approx(T0, abs=1e-6)
    assert read_metadata(path)["clock"] == "unix"


def test_liveliness_is_recorded_and_an_appearing_robot_is_asked_for_its_info(tmp_path):
    clock = Clock()
    path, rec, live, queries = _live(tmp_path, clock)
    live.on_alive("cs/demo/coordinator/alive", True)
    live.on_alive("cs/demo/robot/r1/alive", True)
    live.pump(0.0)
    assert queries == ["r1"]
    assert live.present == {"r1"}
    live.on_info_reply("r1", info("r1"))
    live.on_info_done("r1")
    live.pump(0.0)
    clock.t_s += 5.0
    live.pump(0.0)
    assert queries == ["r1"]  # answered: not asked again
    live.on_alive("cs/demo/robot/r1/alive", False)
    live.on_alive("cs/demo/robot/r1/alive", True)  # it came back: ask again
    live.pump(0.0)
    assert queries == ["r1", "r1"]
    rec.close()
    records = read_recording(path)
    alive = [
        (r.robot_id, r.data["data"]["role"], r.data["data"]["alive"])
        for r in records
        if r.kind == "event"
    ]
    assert alive == [
        (None, "coordinator", True),
        ("r1", "robot", True),
        ("r1", "robot", False),
        ("r1", "robot", True),
    ]
    infos = [r for r in records if r.kind == "info"]
    assert [(r.topic, r.data["backend"]) for r in infos] == [("cs/demo/robot/r1/info", "sim")]


def test_a_silent_info_queryable_is_retried_then_reported(tmp_path):
    clock = Clock()
    path, rec, live, queries = _live(tmp_path, clock)
    live.on_alive("cs/demo/robot/r2/alive", True)
    live.pump(0.0)
    for attempt in range(1, record.INFO_ATTEMPTS + 1):
        assert len(queries) == attempt
        live.on_info_done("r2")  # ended without a reply
        live.pump(0.0)
        assert len(queries) == attempt  # the retry waits INFO_RETRY_S
        clock.t_s += record.INFO_RETRY_S
        live.pump(0.0)
    assert queries == ["r2"] * record.INFO_ATTEMPTS
    rec.close()
    events = [r for r in read_recording(path) if r.kind == "event"]
    assert events[-1].robot_id == "r2"
    assert events[-1].data["name"] == "info"
    assert events[-1].data["data"] == {"ok": False, "attempts": record.INFO_ATTEMPTS}


def test_a_robot_that_left_is_not_asked_again(tmp_path):
    clock = Clock()
    _, rec, live, queries = _live(tmp_path, clock)
    live.on_alive("cs/demo/robot/r2/alive", True)
    live.pump(0.0)
    live.on_alive("cs/demo/robot/r2/alive", False)
    live.on_info_done("r2")
    live.pump(0.0)
    clock.t_s += 10.0
    live.pump(0.0)
    assert queries == ["r2"]
    rec.close()


def test_a_query_that_raises_is_retried(tmp_path):
    clock = Clock()
    rec = McapRecorder(tmp_path / "q.mcap", cluster="demo", time_base="unix")
    calls = []

    def query(robot_id):
        calls.append(robot_id)
        raise RuntimeError("session closed")

    live = record.LiveRecorder(rec, "demo", query, clock=clock)
    live.on_alive("cs/demo/robot/r1/alive", True)
    live.pump(0.0)
    clock.t_s += record.INFO_RETRY_S
    live.pump(0.0)
    assert calls == ["r1", "r1"]
    rec.close()


def test_a_full_queue_drops_and_counts_instead_of_blocking(tmp_path):
    _, rec, live, _ = _live(tmp_path, maxsize=3)
    for seq in range(5):
        live.on_sample("cs/demo/robot/r1/state", state("r1", seq))
    assert live.dropped == 2
    assert live.drain() == 3
    lines = record.summary_lines(rec, live, "live.mcap", 1.0)
    rec.close()
    assert lines[0] == "recorded live.mcap: 3 messages, 0 events, 0 rejected in 1.0 s"
    assert lines[1].split() == ["cs/demo/robot/r1/state", "3"]
    assert lines[-1] == "  dropped (writer too slow): 2 (state 2)"
    assert "  samples: 5 received, 3 written, 0 rejected, 2 dropped" in lines


def test_summary_names_the_rejection_reasons(tmp_path):
    _, rec, live, _ = _live(tmp_path)
    live.on_sample("cs/demo/status", b"")
    live.drain()
    lines = record.summary_lines(rec, live, "f.mcap", 2.0)
    rec.close()
    assert "1 rejected" in lines[0]
    assert lines[-1] == "  rejected: decode 1"


def test_record_refuses_a_non_positive_duration():
    args = build_parser().parse_args(["record", "x.mcap", "--duration", "0"])
    with pytest.raises(ConfigError, match="--duration"):
        record.run(args, lambda: False)


def test_cli_parses_record_and_plot():
    args = build_parser().parse_args(
        ["record", "f.mcap", "--duration", "2.5", "--router", "tcp/127.0.0.1:1", "--cluster", "lab"]
    )
    assert (args.command, args.file, args.duration, args.router, args.cluster) == (
        "record",
        "f.mcap",
        2.5,
        "tcp/127.0.0.1:1",
        "lab",
    )
    args = build_parser().parse_args(["plot", "f.mcap", "-o", "figs"])
    assert (args.command, args.file, args.out) == ("plot", "f.mcap", "figs")


@pytest.mark.parametrize("option", ["--router", "--cluster"])
def test_plot_takes_no_network_options(option, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["plot", "f.mcap", option, "x"])
    assert exc.value.code == 2
    assert "unrecognized arguments: %s x" % option in capsys.readouterr().err


# ------------------------------------------------------------------ plot: pure functions


def test_seq_stats_of_a_clean_stream():
    t = [i * 0.025 for i in range(200)]  # 40 Hz for 5 s
    stats = plotrec.seq_stats(t, list(range(200)))
    assert stats["received"] == 200 and stats["total_lost"] == 0
    assert all(v == 0.0 for v in stats["loss"])
    assert stats["rate_hz"][-1] == pytest.approx(40.0, rel=0.03)
    assert stats["rate_hz"][0] == pytest.approx(40.0, rel=0.03)
    assert stats["t_s"][0] == pytest.approx(plotrec.STATS_STEP_S)


def test_seq_stats_counts_gaps_as_loss():
    seqs = [s for s in range(401) if s % 5 != 4]  # every fifth state lost
    t = [s * 0.025 for s in seqs]
    stats = plotrec.seq_stats(t, seqs)
    assert stats["total_lost"] == 80
    assert stats["lost"][-1] == 80
    # a loss at the very end shows no gap: nothing came after it
    assert plotrec.seq_stats(t[:-1], seqs[:-1])["total_lost"] == 79
    assert stats["loss"][-1] == pytest.approx(0.2, abs=0.02)
    assert stats["rate_hz"][-1] == pytest.approx(32.0, rel=0.05)


def test_seq_stats_restart_duplicates_and_silence():
    # seq restarts at 0 (agent restart) and one duplicate: nothing lost
    seqs = list(range(50)) + [49] + list(range(50))
    t = [i * 0.025 for i in range(len(seqs))]
    assert plotrec.seq_stats(t, seqs)["total_lost"] == 0
    # 3 s of silence inside the stream: no state in the window means loss 1, rate 0
    t = [i * 0.025 for i in range(80)] + [5.0 + i * 0.025 for i in range(80)]
    seqs = list(range(80)) + list(range(200, 280))
    stats = plotrec.seq_stats(t, seqs)
    k = min(range(len(stats["t_s"])), key=lambda i: abs(stats["t_s"][i] - 4.5))
    assert stats["rate_hz"][k] == 0.0 and stats["loss"][k] == 1.0
    assert stats["total_lost"] == 120


def test_seq_stats_needs_two_states():
    assert plotrec.seq_stats([], [])["t_s"] == []
    stats = plotrec.seq_stats([1.0], [7])
    assert stats["t_s"] == [] and stats["received"] == 1


def test_fault_windows():
    assert plotrec.fault_windows([], 10.0) == []
    spec = {"loss": 0.2}
    # open until cleared
    assert plotrec.fault_windows([(1.0, spec), (3.0, {})], 10.0) == [(1.0, 3.0, spec)]
    # open until the end of the recording
    assert plotrec.fault_windows([(1.0, spec)], 10.0) == [(1.0, 10.0, spec)]
    # timed window, cut at the end
    timed = {"loss": 0.2, "for_s": 3.0}
    assert plotrec.fault_windows([(2.0, timed)], 10.0) == [(2.0, 5.0, timed)]
    assert plotrec.fault_windows([(8.0, timed)], 10.0) == [(8.0, 10.0, timed)]
    # a newer fault replaces the older one; the clear after a timed window changes nothing
    other = {"delay_s": 0.1}
    assert plotrec.fault_windows([(1.0, timed), (2.0, other), (4.0, {})], 10.0) == [
        (1.0, 2.0, timed),
        (2.0, 4.0, other),
    ]
    assert plotrec.fault_windows([(1.0, timed), (6.0, {})], 10.0) == [(1.0, 4.0, timed)]
    # a fault message at the very end gives no empty window; junk specs are clears
    assert plotrec.fault_windows([(10.0, spec)], 10.0) == []
    assert plotrec.fault_windows([(1.0, None), (2.0, {"for_s": True, "x": 1})], 4.0) == [
        (2.0, 4.0, {"for_s": True, "x": 1})
    ]


def test_absence_windows():
    events = [
        (0.0, "r1", True),
        (0.0, "coordinator", True),
        (2.0, "r1", False),
        (2.5, "r1", False),
        (3.0, "coordinator", False),
        (4.0, "r1", True),
        (5.0, "r2", False),
    ]
    assert plotrec.absence_windows(events, 6.0) == [
        ("r1", 2.0, 4.0),
        ("coordinator", 3.0, 6.0),
        ("r2", 5.0, 6.0),
    ]
    assert plotrec.absence_windows([(6.0, "r1", False)], 6.0) == []


def test_is_angle():
    assert [
        plotrec.is_angle(n)
        for n in ("x_c", "y_c", "Q_c", "d_c", "beta_c", "q_c", "p_c", "q1", "theta_c", "phi2")
    ] == [False, False, True, False, True, False, False, True, True, True]


# ------------------------------------------------------------- plot: synthetic recordings


def _synthetic(path, time_base="unix", new_status=True):
    """A 6 s recording of two robots: r2 loses every 4th state from 2 s on, gets a 1.5 s
    timed fault at 2 s, and is absent from 3 s to 4 s; the first status is a placeholder."""
    t0 = T0 if time_base == "unix" else 0.0
    with McapRecorder(path, cluster="demo", time_base=time_base) as rec:
        rec.event(t0, "alive", {"alive": True, "role": "robot", "key": "k"}, robot_id="r1")
        rec.event(t0, "alive", {"alive": True, "role": "coordinator", "key": "k"})
        rec.frame(t0, "r1", "info", info("r1"))
        for k in range(240):
            t = t0 + k * 0.025
            for i, rid in enumerate(("r1", "r2")):
                if rid == "r2" and k >= 80 and k % 4 == 3:
                    continue
                pose = (0.2 * (1 - i), 0.1 * k * 0.025, 1.57)
                rec.frame(t, rid, "state", state(rid, k, pose=pose))
                rec.frame(t, rid, "truth", state(rid, k, pose=(pose[0] + 0.001,) + pose[1:]))
                rec.frame(t, rid, "cmd", cmd(rid, 2 * k + i, v=0.1, w=0.01 * i))
            if k % 4 == 0:
                if new_status:
                    entry = {
                        "age_s": 0.01,
                        "rate_hz": 40.0,
                        "loss": 0.0,
                        "lost": 0,
                        "present": True,
                        "fault": "",
                        "ok": True,
                        "states": k,
                    }
                else:
                    entry = {"age_s": 0.01, "states": k, "rejected": 0, "flags": []}
                robots = {"r1": entry, "r2": dict(entry, age_s=0.02)}
                if k == 0:
                    rec.frame(
                        t,
                        None,
                        "status",
                        status(
                            k,
                            mode="waiting",
                            robots=robots,
                            values=(0, 0, 0, 0),
                            reference=(0, 0, 0, 0),
                        ),
                    )
                else:
                    rec.frame(
                        t,
                        None,
                        "status",
                        status(k, robots=robots, values=(0.3, 0.1 * k * 0.025, 1.57, 0.25)),
                    )
        rec.frame(
            t0 + 2.0, "r2", "fault", codec.encode(Fault("r2", 1, 0.0, {"loss": 0.25, "for_s": 1.5}))
        )
        rec.event(t0 + 3.0, "alive", {"alive": False, "role": "robot", "key": "k"}, robot_id="r2")
        rec.event(t0 + 4.0, "alive", {"alive": True, "role": "robot", "key": "k"}, robot_id="r2")
    return path


def test_extract_pulls_every_series_out_of_a_live_recording(tmp_path):
    path = _synthetic(tmp_path / "live.mcap")
    data = plotrec.load(path)
    assert data.robots == ["r1", "r2"]
    assert data.t0_s == pytest.approx(T0)
    assert data.end_s == pytest.approx(239 * 0.025, abs=1e-6)
    assert len(data.state["r1"]["t_s"]) == 240 and len(data.truth["r2"]["t_s"]) == 200
    assert data.state["r1"]["t_s"][0] == pytest.approx(0.0, abs=1e-6)
    assert data.cmd["r2"]["w_radps"][0] == pytest.approx(0.01)
    assert data.status["names"] == NAMES
    assert all(math.isnan(v) for v in data.status["cluster"][0])  # placeholder row
    assert data.status["cluster"][1][0] == pytest.approx(0.3)
    assert data.status["robots"]["r2"]["age_s"][1] == pytest.approx(0.02)
    assert data.status["robots"]["r1"]["present"][1] == 1.0
    faults = data.faults["r2"]
    assert [(round(a, 6), round(b, 6)) for a, b, _ in faults] == [(2.0, 3.5)]
    assert [(w, round(a, 6), round(b, 6)) for w, a, b in data.absences] == [("r2", 3.0, 4.0)]
    assert data.info["r1"]["backend"] == "sim"
    stats = plotrec.seq_stats(data.state["r2"]["t_s"], data.state["r2"]["seq"])
    assert stats["total_lost"] == 39  # 40 missing, the last one (seq 239) shows no gap


def test_old_status_entries_are_tolerated(tmp_path):
    data = plotrec.load(_synthetic(tmp_path / "old.mcap", new_status=False))
    entries = data.status["robots"]["r1"]
    assert entries["age_s"][1] == pytest.approx(0.01)
    assert all(math.isnan(v) for v in entries["loss"] + entries["rate_hz"] + entries["ok"])


def test_recorder_clock_times_are_kept(tmp_path):
    data = plotrec.load(_synthetic(tmp_path / "sim.mcap", time_base="recorder"))
    assert data.t0_s == 0.0
    assert data.faults["r2"][0][:2] == pytest.approx((2.0, 3.5))


@pytest.mark.slow
def test_plot_run_writes_every_figure_and_prints_its_path(tmp_path, capsys):
    path = _synthetic(tmp_path / "live.mcap")
    out = tmp_path / "figs" / "nested"
    args = argparse.Namespace(file=str(path), out=str(out))
    assert plotrec.run(args, lambda: False) == 0
    printed = capsys.readouterr().out.splitlines()
    expected = [
        str(out / (name + ".png")) for name in ("paths", "cluster", "errors", "commands", "links")
    ]
    assert printed[:5] == ["figure: " + p for p in expected]
    assert printed[5:] == [
        "states r1: 240 received, 0 lost (0.0 %)",
        "states r2: 200 received, 39 lost (16.3 %)",
    ]
    for p in expected:
        with open(p, "rb") as fh:
            head = fh.read(8)
            size = len(head + fh.read())
        assert head == b"\x89PNG\r\n\x1a\n"
        assert size > 15_000, p  # axes, curves and labels, not an empty canvas


@pytest.mark.slow
def test_plot_default_folder_is_next_to_the_sim_runs_figures_not_over_them(tmp_path, capsys):
    path = _synthetic(tmp_path / "run.mcap")
    (tmp_path / "run").mkdir()  # `cluster sim run --plot run`'s figures
    (tmp_path / "run" / "paths.png").write_bytes(b"the sim run's figure")
    args = argparse.Namespace(file=str(path), out=None)
    plotrec.run(args, lambda: False)
    assert (tmp_path / "run-plot" / "links.png").is_file()
    assert (tmp_path / "run" / "paths.png").read_bytes() == b"the sim run's figure"
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["paths.png"]


def test_default_out_dir():
    assert plotrec.default_out_dir("out/line.mcap") == "out/line-plot"
    assert plotrec.default_out_dir("out/line.MCAP") == "out/line-plot"
    assert plotrec.default_out_dir("out/line.rec") == "out/line.rec-plot"


@pytest.mark.slow
def test_plot_of_a_recording_with_only_commands_still_draws(tmp_path):
    path = tmp_path / "cmds.mcap"
    with McapRecorder(path, cluster="demo") as rec:
        for k in range(20):
            rec.frame(k * 0.025, "r1", "cmd", cmd("r1", k))
    figures = plotrec.write_figures(plotrec.load(path), str(tmp_path / "out"))
    assert len(figures) == 5 and all((tmp_path / "out" / f).is_file() for f in figures)


def test_plot_errors_are_typed(tmp_path):
    with pytest.raises(ConfigError, match="no such recording"):
        plotrec.load(tmp_path / "missing.mcap")
    with pytest.raises(ConfigError, match="folder"):
        plotrec.load(tmp_path)
    text = tmp_path / "text.mcap"
    text.write_text("this is not an MCAP file, just some text of a reasonable length\n")
    with pytest.raises(DecodeError, match="not a readable MCAP recording"):
        plotrec.load(text)
    good = _synthetic(tmp_path / "good.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(DecodeError, match="not closed or is truncated"):
        plotrec.load(cut)
    empty = tmp_path / "empty.mcap"
    with McapRecorder(empty, cluster="demo") as rec:
        rec.event(1.0, "alive", {"alive": True, "role": "coordinator", "key": "k"})
    with pytest.raises(ClusterspaceError, match="nothing to plot"):
        plotrec.load(empty)


def test_plot_into_an_unwritable_folder_is_a_config_error(tmp_path):
    path = _synthetic(tmp_path / "live.mcap")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    args = argparse.Namespace(file=str(path), out=str(blocker / "sub"))
    with pytest.raises(ConfigError, match="cannot write figures"):
        plotrec.run(args, lambda: False)
