"""The figures of ``cluster sim run --plot`` (sim/plots.py): robot bodies, obstacles, the
arena and the intervals where the safety filter acted, inspected on the matplotlib objects."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from coordinator.world import Arena, Circle, Polygon, World  # noqa: E402
from sim import plots  # noqa: E402
from sim.runner import run_scenario  # noqa: E402
from tests.sim.test_runner import scenario  # noqa: E402

WORLD = World(
    circles=(Circle((1.0, 0.5), 0.12),),
    polygons=(Polygon(((-1.0, 0.0), (-0.6, 0.0), (-0.6, 0.3))),),
    arena=Arena(-1.5, 2.0, -0.5, 3.5),
)


@pytest.fixture(scope="module")
def result():
    return run_scenario(scenario(duration_s=1.0))


def patches(ax, gid):
    return [p for p in ax.patches if p.get_gid() == gid]


def close(figures):
    for fig in figures.values():
        plt.close(fig)


def test_active_intervals():
    t = np.arange(8) * 0.1
    assert plots.active_intervals(t, np.zeros(8, dtype=bool)) == []
    flags = np.array([0, 1, 1, 0, 0, 1, 0, 1], dtype=bool)
    spans = plots.active_intervals(t, flags)
    assert np.allclose(spans, [(0.1, 0.3), (0.5, 0.6), (0.7, 0.8)])
    per_robot = np.zeros((8, 2), dtype=bool)
    per_robot[1, 0] = per_robot[2, 1] = True  # r0 then r1: one interval of the cluster
    assert np.allclose(plots.active_intervals(t, per_robot), [(0.1, 0.3)])
    assert plots.active_intervals([], []) == []


def test_body_instants():
    assert plots.body_instants(0) == []
    assert plots.body_instants(1) == [0]
    assert plots.body_instants(100) == [0, 33, 66, 99]
    assert plots.body_instants(3) == [0, 1, 2]


def test_paths_draw_the_world_and_the_bodies(result):
    figures = plots.run_figures(result, world=WORLD, radii_m=[0.1, 0.15])
    try:
        ax = figures["paths"].axes[0]
        assert len(patches(ax, "obstacle")) == 2
        (arena,) = patches(ax, "arena")
        assert (arena.get_x(), arena.get_y()) == (-1.5, -0.5)
        assert (arena.get_width(), arena.get_height()) == (3.5, 4.0)
        bodies = patches(ax, "body")
        instants = plots.body_instants(len(result.trace.t_s))
        assert len(bodies) == 2 * len(instants) == 8
        assert sorted({b.get_radius() for b in bodies}) == [0.1, 0.15]
        last = bodies[-2:]  # the final instant: where the robots ended
        for i, body in enumerate(last):
            assert body.center == pytest.approx(tuple(result.trace.truth[-1, i, :2]))
        assert last[0].get_alpha() > bodies[0].get_alpha()  # the end drawn stronger
        # the view holds the whole arena
        x0, x1 = ax.get_xlim()
        assert x0 <= -1.5 and x1 >= 2.0
    finally:
        close(figures)


def test_old_callers_get_default_bodies_and_no_world():
    off = run_scenario(scenario(duration_s=1.0, safety={"enabled": False}))
    figures = plots.run_figures(off)
    try:
        ax = figures["paths"].axes[0]
        assert patches(ax, "obstacle") == [] and patches(ax, "arena") == []
        assert {b.get_radius() for b in patches(ax, "body")} == {plots.DEFAULT_BODY_RADIUS_M}
        for name in ("errors", "commands"):  # the filter off: it never acted
            assert all(patches(ax, "safety") == [] for ax in figures[name].axes)
    finally:
        close(figures)


def test_the_runs_own_safety_trace_is_shaded(result):
    intervals = plots.active_intervals(result.trace.t_s, result.trace.safety_active)
    assert intervals  # the line starts with the bodies touching: the filter acts
    figures = plots.run_figures(result)
    try:
        for ax in figures["errors"].axes:
            assert len(patches(ax, "safety")) == len(intervals)
    finally:
        close(figures)


def test_radii_must_match_the_robots(result):
    with pytest.raises(ValueError, match="radii_m"):
        plots.run_figures(result, radii_m=[0.1])


def test_safety_intervals_are_shaded_on_every_time_axis(result, monkeypatch):
    trace = result.trace
    active = np.zeros((len(trace.t_s), 2), dtype=bool)
    active[5:10, 0] = True
    active[20:22, 1] = True
    monkeypatch.setattr(trace, "safety_active", active, raising=False)
    figures = plots.run_figures(result)
    try:
        for name in ("errors", "commands"):
            for ax in figures[name].axes:
                spans = patches(ax, "safety")
                assert len(spans) == 2
                start, width = spans[0].get_x(), spans[0].get_width()  # (a Rectangle)
                assert (start, start + width) == pytest.approx((trace.t_s[5], trace.t_s[10]))
        assert "purple: the safety filter" in figures["errors"].axes[0].get_title()
        assert "purple: safety filter" in figures["commands"].axes[0].get_title()
    finally:
        close(figures)


def test_write_run_figures_writes_the_pngs(result, tmp_path):
    paths = plots.write_run_figures(result, str(tmp_path / "fig"), world=WORLD)
    assert [p.rsplit("/", 1)[-1] for p in paths] == ["paths.png", "errors.png", "commands.png"]
    for path in paths:
        with open(path, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    assert plt.get_fignums() == []  # every figure closed


def _lines(ax, gid=None):
    return [line for line in ax.lines if gid is None or line.get_gid() == gid]


def test_reference_positions_are_drawn_above_the_paths_and_in_the_legend(result):
    figures = plots.run_figures(result)
    try:
        ax = figures["paths"].axes[0]
        refs = _lines(ax, "reference")
        assert len(refs) == len(result.scenario.robot_ids)
        paths = [line for line in ax.lines if line.get_gid() != "reference"]
        assert min(r.get_zorder() for r in refs) > max(p.get_zorder() for p in paths)
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert "reference positions" in labels
    finally:
        close(figures)


def test_velocity_commands_label_v_and_w_and_explain_the_duty_lines(result):
    figures = plots.run_figures(result)
    try:
        axes = figures["commands"].axes
        assert [ax.get_ylabel() for ax in axes] == [
            "v command [m/s]",
            "w command [rad/s]",
            "duty [%]",
        ]
        legend = axes[2].get_legend()
        assert legend is not None
        assert [t.get_text() for t in legend.get_texts()] == ["left wheel", "right wheel"]
        assert [h.get_linestyle() for h in legend.legend_handles] == ["-", "--"]
    finally:
        close(figures)


def test_torque_commands_are_labelled_as_wheel_torques_without_a_duty_panel():
    from sim.scenario import load_scenario

    torque = run_scenario(load_scenario("thesis/sinusoid-smc-two", overrides=["duration_s=0.5"]))
    assert torque.metrics["actuation"] == "torque"
    figures = plots.run_figures(torque)
    try:
        axes = figures["commands"].axes
        assert [ax.get_ylabel() for ax in axes] == [
            "left wheel torque [N m]",
            "right wheel torque [N m]",
        ]
        assert "torque actuation" in axes[0].get_title()
        assert axes[-1].get_xlabel() == "time [s]"
    finally:
        close(figures)


def test_a_shortened_run_shades_only_the_windows_it_reached():
    from sim.scenario import load_scenario

    short = run_scenario(load_scenario("line-pd", overrides=["duration_s=6"]))
    assert any(d.start_s > 6 for d in short.scenario.disturbances)  # the push at 10-12 s
    figures = plots.run_figures(short)
    try:
        for ax in figures["errors"].axes + figures["commands"].axes:
            assert ax.get_xlim()[1] < 7.0
    finally:
        close(figures)
