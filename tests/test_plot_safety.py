"""``cluster plot`` (clusterspace/plotrec.py) of issue 17: robot bodies, the obstacles and
arena of a world file, and the intervals where the coordinator's safety filter acted
(status ``robots[<id>].safety``), inspected on the matplotlib objects of a synthetic
recording written with the real McapRecorder."""

import argparse
import math

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

from clusterspace import plotrec  # noqa: E402
from clusterspace.cli import build_parser  # noqa: E402
from protocol import codec  # noqa: E402
from protocol.errors import ConfigError  # noqa: E402
from protocol.messages import STATUS_SUMMARY_KEY, State, Status  # noqa: E402
from protocol.recording import McapRecorder  # noqa: E402
from sim.plots import DEFAULT_BODY_RADIUS_M  # noqa: E402

NAMES = ["x_c", "y_c", "Q_c", "d_c"]
WORLD_TOML = """
[[obstacles]]
kind = "circle"
center = [0.55, 1.2]
radius_m = 0.12
[[obstacles]]
kind = "polygon"
points = [[1.0, 0.0], [1.4, 0.0], [1.4, 0.3]]
[arena]
bounds = [-1.5, 2.0, -0.5, 3.5]
"""


def state(rid, seq, pose):
    return codec.encode(State(rid, seq, 0.0, list(pose), [0.1, 0.0], [1.0, 1.0], -1, []))


def status(seq, robots):
    zeros = [0.0] * len(NAMES)
    values = [0.1, 0.1, 1.57, 0.25]
    return codec.encode(Status("coord", seq, 0.0, "running", NAMES, values, values, zeros, robots))


def recording(path, safety=True, summary=False):
    """4 s of two robots driving up y at 40 Hz (truth and odometry), a 10 Hz status; the
    filter acts on r2 from 1 s to 2 s (``safety``; else the entries have no such key)."""
    with McapRecorder(path, cluster="demo", time_base="recorder") as rec:
        for k in range(161):
            t = k * 0.025
            for i, rid in enumerate(("r1", "r2")):
                pose = (0.3 * i, 0.1 * t, 1.57)
                rec.frame(t, rid, "state", state(rid, k, pose))
                rec.frame(t, rid, "truth", state(rid, k, (pose[0] + 0.01, pose[1], pose[2])))
            if k % 4 == 0:
                robots = {"r1": {"age_s": 0.01}, "r2": {"age_s": 0.01}}
                acting = 1.0 <= t < 2.0
                if safety:
                    robots["r1"]["safety"] = False
                    robots["r2"]["safety"] = acting
                if summary:
                    robots[STATUS_SUMMARY_KEY] = {"safety": 1 if acting else 0}
                rec.frame(t, None, "status", status(k, robots))
    return path


def gids(fig, gid):
    return [p for ax in fig.axes for p in ax.patches if p.get_gid() == gid]


def close(figures):
    for fig in figures.values():
        plt.close(fig)


@pytest.fixture
def world_file(tmp_path):
    path = tmp_path / "world.toml"
    path.write_text(WORLD_TOML)
    return path


def test_safety_intervals_come_from_the_status_entries(tmp_path):
    data = plotrec.load(recording(tmp_path / "r.mcap"))
    assert data.status["robots"]["r2"]["safety"][10] == 1.0
    assert data.status["robots"]["r1"]["safety"][10] == 0.0
    ((start, end),) = data.safety
    assert (start, end) == pytest.approx((1.0, 2.0))
    # a big cluster's summary counts the robots the filter acts on: that counts too
    data = plotrec.load(recording(tmp_path / "s.mcap", safety=False, summary=True))
    assert data.safety and data.safety[0] == pytest.approx((1.0, 2.0))
    # an older coordinator's entries: no safety key, no interval
    data = plotrec.load(recording(tmp_path / "o.mcap", safety=False))
    assert data.safety == []
    assert all(math.isnan(v) for v in data.status["robots"]["r1"]["safety"])


def test_safety_intervals_pure():
    t = [0.0, 0.1, 0.2, 0.3]
    nan = math.nan
    entries = [{"safety": [0.0, 1.0, 0.0, nan]}, {"safety": [nan, nan, 0.0, 1.0]}, {}]
    spans = plotrec.safety_intervals(t, entries)
    assert [tuple(round(v, 9) for v in span) for span in spans] == [(0.1, 0.2), (0.3, 0.4)]
    assert plotrec.safety_intervals([], entries[:1]) == []


def test_every_time_axis_shades_the_intervals_and_the_paths_draw_bodies_and_world(
    tmp_path, world_file
):
    from coordinator.world import load_world_file

    data = plotrec.load(recording(tmp_path / "r.mcap"))
    figures = plotrec.figures(data, "r", world=load_world_file(str(world_file)))
    try:
        assert list(figures) == ["paths", "cluster", "errors", "commands", "links"]
        for name in ("cluster", "errors", "commands", "links"):
            for ax in figures[name].axes:
                (span,) = [p for p in ax.patches if p.get_gid() == "safety"]
                assert (span.get_x(), span.get_x() + span.get_width()) == pytest.approx((1.0, 2.0))
        assert "purple: safety filter" in figures["errors"].axes[0].get_title()
        paths = figures["paths"]
        assert len(gids(paths, "obstacle")) == 2 and len(gids(paths, "arena")) == 1
        bodies = gids(paths, "body")
        assert len(bodies) == 2 * 4  # two robots at four instants
        assert {b.get_radius() for b in bodies} == {DEFAULT_BODY_RADIUS_M}
        # on the true poses: the last bodies where the robots' truth ended
        assert bodies[3].center == pytest.approx((0.01, 0.4))
        assert bodies[7].center == pytest.approx((0.31, 0.4))
        assert bodies[0].center == pytest.approx((0.01, 0.0))
    finally:
        close(figures)


def test_body_radii_from_the_argument_the_info_or_the_default(tmp_path):
    data = plotrec.load(recording(tmp_path / "r.mcap"))
    assert plotrec.body_radii(data) == {"r1": DEFAULT_BODY_RADIUS_M, "r2": DEFAULT_BODY_RADIUS_M}
    data.info["r1"] = {"backend": "sim", "body_radius_m": 0.15}
    data.info["r2"] = {"backend": "sim", "body_radius_m": True}  # not a radius
    assert plotrec.body_radii(data) == {"r1": 0.15, "r2": DEFAULT_BODY_RADIUS_M}
    assert plotrec.body_radii(data, 0.2) == {"r1": 0.2, "r2": 0.2}
    assert plotrec.body_radii(data, {"r2": 0.12}) == {"r1": 0.15, "r2": 0.12}
    figures = plotrec.figures(data, radii_m={"r2": 0.12})
    try:
        radii = sorted({b.get_radius() for b in gids(figures["paths"], "body")})
        assert radii == [0.12, 0.15]
    finally:
        close(figures)


def test_an_old_recording_draws_no_world_and_no_interval(tmp_path):
    data = plotrec.load(recording(tmp_path / "o.mcap", safety=False))
    figures = plotrec.figures(data)
    try:
        assert all(gids(fig, "safety") == [] for fig in figures.values())
        assert gids(figures["paths"], "obstacle") == [] and gids(figures["paths"], "arena") == []
        assert "purple" not in figures["errors"].axes[0].get_title()
    finally:
        close(figures)


def test_cluster_plot_world_option(tmp_path, world_file, capsys):
    args = build_parser().parse_args(["plot", "x.mcap", "--world", str(world_file)])
    assert args.world == str(world_file)
    assert build_parser().parse_args(["plot", "x.mcap"]).world is None
    path = recording(tmp_path / "r.mcap")
    out = tmp_path / "figs"
    args = argparse.Namespace(file=str(path), out=str(out), world=str(world_file))
    assert plotrec.run(args, lambda: False) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0] == "figure: %s" % (out / "paths.png")
    with open(out / "paths.png", "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    assert plt.get_fignums() == []  # every figure closed


def test_a_bad_world_file_is_one_line_naming_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[obstacles]]\nkind = "circle"\ncenter = [0.0, 0.0]\nradius_m = -1.0\n')
    args = argparse.Namespace(file=str(tmp_path / "r.mcap"), out=None, world=str(bad))
    with pytest.raises(ConfigError, match=r"obstacles\[0\]\.radius_m") as exc:
        plotrec.run(args, lambda: False)
    assert "\n" not in str(exc.value)
