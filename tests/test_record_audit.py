"""``cluster record --audit``: seq gaps per sender in a synthetic MCAP file with known gaps,
restarts, duplicates and a new coordinator epoch; the recorder's sample bookkeeping."""

import json

import pytest
from mcap.reader import make_reader

from clusterspace import record
from clusterspace.cli import main
from protocol import codec, keys
from protocol.messages import Cmd, State, Status
from protocol.recording import McapRecorder

T0 = 1_765_000_000.0
SEED = 1_765_000_000_123_456  # a wall-clock seed in microseconds, as agents start with


def state(rid, seq):
    return codec.encode(State(rid, seq, 0.0, [0.0, 0.0, 0.0], [0.0, 0.0], [0.0, 0.0], -1, []))


def cmd(rid, seq, epoch):
    return codec.encode(Cmd(rid, seq, 0.0, [0.1, 0.0], 0.2), {"epoch": epoch})


def status(seq):
    return codec.encode(Status("c", seq, 0.0, "running", ["x"], [0.0], [0.0], [0.0], {}))


def write(path, frames):
    """Record ``frames`` (list of (robot or None, channel, payload)) 10 ms apart."""
    with McapRecorder(path, cluster="demo", time_base="unix") as rec:
        for i, (robot, channel, payload) in enumerate(frames):
            assert rec.frame(T0 + 0.01 * i, robot, channel, payload)


def known_gaps_file(path):
    """r1: 1..10 without 4, 7, 8; then a restart at 1 (seq back) with 1..3 and 5.
    r2: a wall-clock seeded agent, SEED..SEED+4 without SEED+2, restarted 5 s later
    (a jump up of 5e6), then SEED2..SEED2+2, one duplicate.  truth r1: 1..3 complete.
    cmd: one counter for r1 and r2 (1, 2 / 3, 4 / 7, 8: 5 and 6 lost), then a new
    coordinator epoch restarting at 100.  status 1..5 without 3."""
    frames = [("r1", "state", state("r1", s)) for s in (1, 2, 3, 5, 6, 9, 10)]
    frames += [("r1", "state", state("r1", s)) for s in (1, 2, 3, 5)]
    seed2 = SEED + 5_000_000
    frames += [("r2", "state", state("r2", SEED + k)) for k in (0, 1, 3, 4)]
    frames += [("r2", "state", state("r2", seed2 + k)) for k in (0, 1, 1, 2)]
    frames += [("r1", "truth", state("r1", s)) for s in (1, 2, 3)]
    epoch1, epoch2 = SEED, SEED + 9_000_000
    for s in (1, 2, 3, 4, 7, 8):
        rid = "r1" if s % 2 else "r2"
        frames.append((rid, "cmd", cmd(rid, epoch1 + s, epoch1)))
    for s in (100, 101):
        rid = "r1" if s % 2 == 0 else "r2"
        frames.append((rid, "cmd", cmd(rid, s, epoch2)))  # goes back: new epoch
    frames += [(None, "status", status(s)) for s in (1, 2, 4, 5)]
    write(path, frames)


def run_audit(capsys, *args):
    code = main(["record", "--audit", *map(str, args)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_audit_reports_exactly_the_known_gaps_and_restarts(tmp_path, capsys):
    path = tmp_path / "gaps.mcap"
    known_gaps_file(path)
    code, out, _ = run_audit(capsys, path, "--json")
    assert code == 1
    report = json.loads(out)
    assert report["ok"] is False
    streams = {(s["channel"], s["robot"]): s for s in report["streams"]}
    assert sorted(streams) == [
        ("cmd", "*"),
        ("state", "r1"),
        ("state", "r2"),
        ("status", None),
        ("truth", "r1"),
    ]
    r1 = streams[("state", "r1")]
    assert (r1["received"], r1["missing"], r1["gaps"], r1["largest_gap"]) == (11, 4, 3, 2)
    assert r1["ranges"] == [[4, 4], [7, 8], [4, 4]]
    assert r1["restarts"] == 1
    assert [(g["first"], g["last"], g["missing"], g["start"]) for g in r1["segments"]] == [
        (1, 10, 3, "start"),
        (1, 5, 1, "back"),
    ]
    r2 = streams[("state", "r2")]
    assert (r2["missing"], r2["ranges"], r2["restarts"], r2["duplicates"]) == (
        1,
        [[SEED + 2, SEED + 2]],
        1,
        1,
    )
    assert r2["segments"][1]["start"] == "jump"
    assert streams[("truth", "r1")]["missing"] == 0
    c = streams[("cmd", "*")]
    assert (c["received"], c["missing"], c["ranges"], c["restarts"]) == (
        8,
        2,
        [[SEED + 5, SEED + 6]],
        1,
    )
    assert c["segments"][1]["start"] == "epoch"
    st = streams[("status", None)]
    assert (st["missing"], st["ranges"]) == (1, [[3, 3]])
    assert report["totals"] == {
        "received": 11 + 8 + 3 + 8 + 4,
        "missing": 4 + 1 + 2 + 1,
        "gaps": 3 + 1 + 1 + 1,
        "largest_gap": 2,
        "restarts": 3,
        "duplicates": 1,
        "streams": 5,
        "streams_with_gaps": 4,
    }
    assert report["by_channel"]["state"] == {"received": 19, "missing": 5, "gaps": 4}

    code, out, _ = run_audit(capsys, path)
    assert code == 1
    lines = out.splitlines()
    assert lines[0].startswith("audit %s: GAPS: 8 missing of 42 expected" % path)
    row = [line for line in lines if line.startswith("  state r1 ")]
    assert [r.split() for r in row] == [
        "state r1 11 received, 4 missing in 3 gaps (largest 2): 4, 7-8, 4; 1 restarts".split()
    ]


def test_a_huge_jump_below_the_bound_is_a_gap_not_a_restart(tmp_path, capsys):
    path = tmp_path / "jump.mcap"
    write(path, [("r1", "state", state("r1", s)) for s in (1, 2, 1000)])
    code, out, _ = run_audit(capsys, path, "--json", "--restart-jump", "10000")
    assert code == 1 and json.loads(out)["totals"]["missing"] == 997
    code, out, _ = run_audit(capsys, path, "--json", "--restart-jump", "500")
    assert code == 0 and json.loads(out)["totals"]["restarts"] == 1


def test_a_complete_recording_audits_clean(tmp_path, capsys):
    path = tmp_path / "clean.mcap"
    frames = [(r, "state", state(r, SEED + s)) for s in range(50) for r in ("r1", "r2")]
    write(path, frames + [(None, "status", status(s)) for s in range(1, 4)])
    code, out, _ = run_audit(capsys, path)
    assert code == 0
    assert out.splitlines()[0].startswith("audit %s: no gaps: 0 missing of 103 expected" % path)


@pytest.mark.parametrize(
    "damage", ["truncated", "garbage", "missing", "directory", "corrupt chunk"]
)
def test_a_bad_file_gives_one_line_and_status_2(tmp_path, capsys, damage):
    good = tmp_path / "good.mcap"
    write(good, [("r1", "state", state("r1", s)) for s in range(1, 200)])
    path = tmp_path / "bad.mcap"
    if damage == "truncated":
        path.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    elif damage == "garbage":
        path.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 100 + b"\x89MCAP0\r\n")
    elif damage == "directory":
        path = tmp_path
    elif damage == "corrupt chunk":  # footer and summary intact, a chunk's bytes not
        with open(good, "rb") as stream:
            index = make_reader(stream).get_summary().chunk_indexes[0]
        data = bytearray(good.read_bytes())
        middle = index.chunk_start_offset + index.chunk_length // 2
        data[middle : middle + 64] = b"\xff" * 64
        path.write_bytes(bytes(data))
    code, out, err = run_audit(capsys, path)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert err.startswith("cluster record: error: ")


def test_audit_and_a_file_to_record_exclude_each_other(tmp_path, capsys):
    assert main(["record", "x.mcap", "--audit", str(tmp_path / "y.mcap")]) == 2
    assert "either" in capsys.readouterr().err
    assert main(["record"]) == 2
    assert "FILE.mcap: missing" in capsys.readouterr().err


# ----------------------------------------------------------------- the recorder's books


class Key:
    """A key expression object (as zenoh's): a str only through str()."""

    def __init__(self, text):
        self.text = text

    def __str__(self):
        return self.text


class Payload:
    """A payload object with ``to_bytes()`` (as zenoh.ZBytes)."""

    def __init__(self, data):
        self.data = data

    def to_bytes(self):
        return self.data


def test_samples_are_counted_received_written_rejected_and_dropped_by_channel(tmp_path):
    rec = McapRecorder(tmp_path / "books.mcap", cluster="demo", time_base="unix")
    live = record.LiveRecorder(rec, "demo", lambda rid: None, clock=lambda: T0, maxsize=4)
    live.on_sample(Key(keys.state_key("demo", "r1")), Payload(state("r1", 1)))
    live.on_sample(Key(keys.status_key("demo")), Payload(status(1)))
    live.on_sample(keys.state_key("demo", "r1"), b"\xc1")  # rejected: not msgpack
    live.on_sample(keys.state_key("demo", "r2"), state("r2", 1))
    live.on_sample(keys.state_key("demo", "r2"), state("r2", 2))  # queue full: dropped
    live.on_sample(Key(keys.status_key("demo")), Payload(status(2)))  # dropped
    live.on_alive(keys.alive_key("demo", "r3"), True)  # dropped, not a frame
    assert live.dropped_by_channel == {"state": 1, "status": 1, "alive": 1}
    assert live.drain() == 4
    counts = record.sample_counts(live)
    rec.close()
    assert counts == {
        "received": 6,
        "written": 3,
        "rejected": 1,
        "dropped": 2,
        "written_by_channel": {"state": 2, "status": 1},
        "dropped_by_channel": {"state": 1, "status": 1},
    }
    lines = record.summary_lines(rec, live, "books.mcap", 1.0)
    assert "  samples: 6 received, 3 written, 1 rejected, 2 dropped" in lines
    assert "  written by channel: state 2, status 1" in lines
    assert lines[-1] == "  dropped (writer too slow): 3 (alive 1, state 1, status 1)"


# ------------------------------------------------------------------ the load generator


def test_the_load_generator_schedule_spreads_robots_on_absolute_deadlines():
    from benchmarks.record_load import robot_ids, schedule, state_frame, status_frame

    ids = robot_ids(4)
    assert ids == ["r001", "r002", "r003", "r004"]
    events = []
    for due_s, index in schedule(4, 40.0, 20.0):
        if due_s >= 0.1:
            break
        events.append((round(due_s, 6), index))
    states = [e for e in events if e[1] >= 0]
    assert len(states) == 16  # 4 robots x 4 periods of 25 ms in 0.1 s
    assert states[:5] == [(0.0, 0), (0.00625, 1), (0.0125, 2), (0.01875, 3), (0.025, 0)]
    # absolute: the k-th period of robot i is due at (k + i/N) / R, no accumulated error
    assert states[-1] == (round(3 * 0.025 + 0.025 * 3 / 4, 6), 3)
    assert [e[0] for e in events if e[1] < 0] == [0.0, 0.05]
    assert [e[0] for e in events] == sorted(e[0] for e in events)
    msg = codec.decode(state_frame("r002", 7, 1.5), expected_kind="state")
    assert (msg.id, msg.seq, msg.cmd_seq) == ("r002", 7, 6)
    assert codec.decode(status_frame(100, 3, 1.5), expected_kind="status").seq == 3


def test_the_load_generator_without_status_sends_states_only():
    from benchmarks.record_load import schedule

    first = [e for _, e in zip(range(10), schedule(2, 40.0, 0.0))]
    assert [index for _, index in first] == [0, 1] * 5


def test_a_payload_that_cannot_be_read_is_counted_not_fatal(tmp_path):
    class Broken:
        def to_bytes(self):
            raise RuntimeError("buffer gone")

    rec = McapRecorder(tmp_path / "broken.mcap", cluster="demo", time_base="unix")
    live = record.LiveRecorder(rec, "demo", lambda rid: None, clock=lambda: T0)
    live.on_sample(keys.state_key("demo", "r1"), Broken())
    live.on_sample(keys.state_key("demo", "r1"), state("r1", 1))
    assert live.drain() == 2
    rec.close()
    assert live.callback_errors == 1
    assert record.sample_counts(live)["written"] == 1
    lines = record.summary_lines(rec, live, "broken.mcap", 1.0)
    assert lines[-1] == "  samples lost to callback errors: 1"
