"""`cluster up --plot`'s figures draw the world, the bodies and where the filter acted,
from real Status messages (codec round trip, as the status monitor receives them)."""

import pytest

from clusterspace.report import figures, write_figures
from coordinator.world import parse_world
from protocol import codec
from protocol.messages import Status


@pytest.fixture(autouse=True)
def _close_figures():
    """Close what a test's figures() left open (later tests count open figures)."""
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


def _status(seq, t_s, acting):
    robots = {
        "r1": {"pose": [0.1 * t_s, 0.0, 0.0], "truth": [0.1 * t_s, 0.0, 0.0], "safety": acting},
        "r2": {"pose": [0.1 * t_s, 0.5, 0.0], "safety": False},
    }
    msg = Status(
        id="coordinator",
        seq=seq,
        t=t_s,
        mode="running",
        names=["x_c", "y_c", "Q_c", "d_c"],
        cluster=[0.1 * t_s, 0.25, 0.0, 0.25],
        reference=[0.1 * t_s, 0.25, 0.0, 0.25],
        error=[0.0, 0.0, 0.0, 0.0],
        robots=robots,
    )
    return codec.decode(codec.encode(msg), expected_kind="status")


def _history(acting_from, acting_to):
    return [(0.1 * k, _status(k + 1, 0.1 * k, acting_from <= k < acting_to)) for k in range(30)]


WORLD = parse_world(
    {
        "obstacles": [{"kind": "circle", "center": [1.0, 1.0], "radius_m": 0.2}],
        "arena": {"bounds": [-1.0, 4.0, -1.0, 2.0]},
    }
)


def test_paths_show_the_world_and_the_bodies_and_errors_shade_where_the_filter_acted():
    figs = figures(_history(10, 15), world=WORLD, radii_m={"r1": 0.12, "r2": 0.1})
    gids = [patch.get_gid() for patch in figs["paths"].axes[0].patches]
    assert gids.count("obstacle") == 1 and gids.count("arena") == 1
    bodies = [p for p in figs["paths"].axes[0].patches if p.get_gid() == "body"]
    assert sorted(round(b.radius, 3) for b in bodies) == [0.1, 0.12]
    assert abs(bodies[0].center[0] - 0.29) < 1e-9  # r1 at its ground truth at the end
    spans = [p for p in figs["errors"].axes[0].patches if p.get_gid() == "safety"]
    assert len(spans) == 1
    x0 = float(spans[0].get_bbox().x0)  # in data units
    assert abs(x0 - 1.0) < 1e-9  # the filter acted from the 11th sample (t = 1.0 s)


def test_without_the_filter_acting_nothing_is_shaded_and_the_files_are_written(tmp_path):
    figs = figures(_history(0, 0))
    assert not [p for p in figs["errors"].axes[0].patches if p.get_gid() == "safety"]
    paths = write_figures(_history(0, 0), str(tmp_path / "plots"))
    assert sorted(p.rsplit("/", 1)[1] for p in paths) == ["errors.png", "paths.png"]
    assert all(
        (tmp_path / "plots" / name).stat().st_size > 1000 for name in ("paths.png", "errors.png")
    )


def test_reference_positions_are_drawn_above_the_paths_and_in_the_legend():
    ax = figures(_history(0, 0))["paths"].axes[0]
    refs = [line for line in ax.lines if line.get_gid() == "reference"]
    assert len(refs) == 2
    others = [line for line in ax.lines if line.get_gid() != "reference"]
    assert min(r.get_zorder() for r in refs) > max(o.get_zorder() for o in others)
    assert "reference positions" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_every_cluster_variable_has_its_unit():
    """unit_of (every figure's and summary's unit) agrees with each cluster definition's
    own angle mask, the n-robot cluster's u2/w2... and the robot headings included."""
    from clusterspace.report import unit_of
    from coordinator.cluster import make_cluster_for

    clusters = [make_cluster_for("two", 2), make_cluster_for("three", 3)]
    clusters += [make_cluster_for("n", n) for n in range(2, 7)]
    for cluster in clusters:
        units = [unit_of(name) for name in cluster.names]
        assert units == ["rad" if a else "m" for a in cluster.angle_mask], cluster.names
    assert unit_of("u2") == unit_of("w2") == "m"
