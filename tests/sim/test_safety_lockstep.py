"""The safety filter in the lockstep simulator: zero contacts from ground truth.

Contacts are measured from ``trace.truth`` (the plants' poses, not odometry): the centre
distance of two robots minus both body radii, and :func:`coordinator.world.obstacle_gaps`
for obstacles and the arena edge; a negative value is a contact.  Scenarios are built as
dicts and validated by :func:`sim.scenario.parse_scenario`, as a scenario file would be.
"""

import json
import math
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from coordinator.cluster import make_cluster_for
from coordinator.controllers import CONTROLLER_KINDS
from coordinator.world import obstacle_gaps, obstacle_names
from protocol.errors import ConfigError
from sim.runner import run_scenario
from sim.scenario import parse_scenario

ROOT = pathlib.Path(__file__).resolve().parents[2]
LOOK_M, MARGIN_M = 0.04, 0.05  # the [safety] defaults, spelt out in every scenario below


def contacts(result):
    """``(min body-to-body gap, min obstacle gap, where)`` over the run, from ground truth,
    m (inf when there is no pair / no obstacle); ``where`` says which robots and when."""
    scenario, trace = result.scenario, result.trace
    truth = trace.truth
    radii = np.array([r.body_radius_m for r in scenario.robots])
    ids = scenario.robot_ids
    worst, where = math.inf, ""
    n = len(ids)
    for i in range(n):
        for j in range(i + 1, n):
            gaps = np.hypot(*(truth[:, i, :2] - truth[:, j, :2]).T) - radii[i] - radii[j]
            k = int(np.argmin(gaps))
            if gaps[k] < worst:
                worst, where = float(gaps[k]), "%s-%s at t=%.3f s" % (ids[i], ids[j], trace.t_s[k])
    worst_obstacle = math.inf
    if not scenario.world.empty:
        names = obstacle_names(scenario.world)
        for k in range(len(truth)):
            gaps = obstacle_gaps(scenario.world, truth[k, :, :2], radii)
            i, c = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
            if gaps[i, c] < worst_obstacle:
                worst_obstacle = float(gaps[i, c])
                obstacle_where = "%s-%s at t=%.3f s" % (ids[i], names[c], trace.t_s[k])
        where += "; " + obstacle_where
    return worst, worst_obstacle, where


def assert_no_contact(result):
    bodies, obstacles, where = contacts(result)
    # the run's own figures say the same (cluster sim run --json)
    metrics = result.metrics
    assert metrics["min_separation_m"] == pytest.approx(bodies, abs=1e-9)
    assert metrics["collisions"] == 0 or bodies < 0.0
    if math.isinf(obstacles):
        assert metrics["min_obstacle_clearance_m"] is None
    else:
        assert metrics["min_obstacle_clearance_m"] == pytest.approx(obstacles, abs=1e-9)
        assert metrics["obstacle_penetrations"] == 0 or obstacles < 0.0
    assert bodies >= 0.0, "robots touched (%.4f m): %s" % (bodies, where)
    assert obstacles >= 0.0, "a robot touched an obstacle or the arena edge (%.4f m): %s" % (
        obstacles,
        where,
    )


def robots(poses, radii=None):
    return [
        {"id": "r%d" % (k + 1), "pose": [float(v) for v in pose]}
        | ({} if radii is None else {"body_radius_m": float(radii[k])})
        for k, pose in enumerate(poses)
    ]


def scenario(robot_poses, reference, radii=None, kind="n", duration_s=4.0, **tables):
    data = {
        "duration_s": duration_s,
        "cluster": {"kind": kind},
        "robots": robots(robot_poses, radii),
        "reference": reference,
        "safety": {"margin_m": MARGIN_M, "lookahead_m": LOOK_M},
    }
    data.update(tables)
    return parse_scenario(data)


def places_of(poses, order, kind="n"):
    """The cluster pose (2n values for kind "n") that puts robot k where robot order[k]
    starts: a shape that makes the robots swap places."""
    cluster = make_cluster_for(kind, len(poses))
    target = np.array(poses, dtype=float)[list(order)]
    return [float(v) for v in cluster.forward(target.ravel())[: cluster.n_pose]]


# -- fast, deterministic examples ------------------------------------------------------------------
def test_two_robots_told_to_shrink_their_spacing_below_their_bodies_never_touch():
    # the first case: d_c = 0.04 m drove the centres to 8 cm apart (bodies 20 cm across)
    sc = scenario(
        [[0.4, 0.0, math.pi / 2], [-0.4, 0.0, math.pi / 2]],
        {"kind": "constant", "pose": [0.0, 0.0, 0.0, 0.04]},
        kind="two",
        duration_s=5.0,
    )
    result = run_scenario(sc)
    assert_no_contact(result)
    bodies, _, _ = contacts(result)
    assert bodies <= MARGIN_M + 2 * LOOK_M + 0.03  # they did come close: the filter held them
    assert result.trace.safety_active.any()
    assert result.metrics["safety"]["enabled"] is True
    assert result.metrics["safety"]["active_ticks"] > 0


def test_four_robots_swapping_diagonal_corners_never_touch():
    # the second case: swapping corners drove robots head-on through each other
    corners = [[0.5, 0.5, -2.356], [-0.5, 0.5, -0.785], [-0.5, -0.5, 0.785], [0.5, -0.5, 2.356]]
    result = run_scenario(
        scenario(corners, {"kind": "constant", "pose": places_of(corners, [2, 1, 0, 3])})
    )
    assert_no_contact(result)
    assert result.trace.safety_active.any()
    assert result.metrics["safety"]["failures"] == 0


def test_a_formation_passing_a_box_and_a_post_does_not_drive_over_them():
    box = [[0.5, 0.15], [0.8, 0.15], [0.8, 0.45], [0.5, 0.45]]
    result = run_scenario(
        scenario(
            [[0.0, 0.0, 0.0], [0.0, 0.6, 0.0]],
            {
                "kind": "line",
                "origin": [0.0, 0.3],
                "velocity_mps": [0.15, 0.0],
                "heading_rad": 0.0,
                "shape": [0.3],
            },
            kind="two",
            duration_s=6.0,
            obstacles=[
                {"kind": "polygon", "points": box},
                {"kind": "circle", "center": [0.6, -0.25], "radius_m": 0.1},
            ],
            arena={"bounds": [-0.5, 2.0, -0.6, 1.2]},
        )
    )
    assert_no_contact(result)
    _, obstacles, _ = contacts(result)
    assert obstacles <= MARGIN_M + 2 * LOOK_M + 0.05  # the box was in the way
    assert result.trace.safety_active.any()


@pytest.mark.slow
@pytest.mark.parametrize("controller", CONTROLLER_KINDS)
@pytest.mark.parametrize("kind", ["two", "three"])
def test_every_controller_kind_squeezed_below_the_bodies_never_touches(controller, kind):
    if kind == "two":  # spacing d_c = 0.04 m: centres 8 cm apart
        poses = [[0.4, 0.0, math.pi / 2], [-0.4, 0.0, math.pi / 2]]
        reference = {"kind": "constant", "pose": [0.0, 0.0, 0.0, 0.04]}
    else:  # a triangle with sides q_c = p_c = 0.1 m
        poses = [[0.0, 0.0, 0.0], [0.6, 0.0, 0.0], [0.3, 0.5, 0.0]]
        reference = {"kind": "constant", "pose": [0.3, 0.2, 0.0, 1.0, 0.1, 0.1]}
    sc = scenario(poses, reference, kind=kind, duration_s=4.0, controller={"kind": controller})
    result = run_scenario(sc)
    assert_no_contact(result)
    assert result.metrics["safety"]["failures"] == 0


def test_far_from_everything_the_robots_get_the_controllers_commands_bit_for_bit():
    sc = scenario(
        [[0.0, 0.0, 0.7], [0.1, 1.0, -0.4]],  # turning as they go: no rounding-free angle
        {
            "kind": "line",
            "origin": [0.0, 0.5],
            "velocity_mps": [0.08, 0.06],
            "heading_rad": 0.3,
            "shape": [0.5],
        },
        kind="two",
        duration_s=3.0,
        obstacles=[{"kind": "circle", "center": [5.0, 5.0], "radius_m": 0.2}],
        arena={"bounds": [-3.0, 6.0, -3.0, 6.0]},
    )
    trace = run_scenario(sc).trace
    assert not trace.safety_active.any()
    assert trace.command.tobytes() == trace.command_nominal.tobytes()


def test_the_trace_flags_exactly_the_commands_the_filter_changed():
    sc = scenario(
        [[0.4, 0.0, math.pi / 2], [-0.4, 0.0, math.pi / 2]],
        {"kind": "constant", "pose": [0.0, 0.0, 0.0, 0.04]},
        kind="two",
        duration_s=3.0,
    )
    trace = run_scenario(sc).trace
    changed = np.any(trace.command != trace.command_nominal, axis=2)
    assert trace.safety_active.any()
    assert np.array_equal(changed, trace.safety_active)


# -- property: random starts, crossing references, random obstacles -----------------------------
# start cells: axle distances >= 0.6 - 2 * 0.06 = 0.48 m >= 2 * 0.13 + 4 l + margin = 0.47 m,
# so the look-ahead discs start apart (every pair's h >= 0)
GRID_M = 0.6


@st.composite
def crossing_scenarios(draw):
    """2-5 robots on a jittered 3 x 3 grid (every h >= 0 at the start), a permutation of
    their places as a constant or moving (line) reference, and obstacles at the grid's
    inner corners (in everyone's way)."""
    n = draw(st.integers(2, 5))
    cells = draw(st.lists(st.integers(0, 8), min_size=n, max_size=n, unique=True))
    jitter = st.floats(-0.06, 0.06)
    poses = [
        [
            GRID_M * (c % 3) + draw(jitter),
            GRID_M * (c // 3) + draw(jitter),
            draw(st.floats(-math.pi, math.pi)),
        ]
        for c in cells
    ]
    radii = [draw(st.floats(0.07, 0.13)) for _ in range(n)]
    order = list(draw(st.permutations(range(n))))
    if order == list(range(n)):  # everyone stays: shift the places round by one instead
        order = order[1:] + order[:1]
    try:
        target = places_of(poses, order)
    except ValueError:  # the permuted places put robot 1 on the centroid: singular
        assume(False)
    if draw(st.booleans()):
        reference = {"kind": "constant", "pose": target}
    else:
        velocity = [draw(st.floats(-0.06, 0.06)), draw(st.floats(-0.06, 0.06))]
        reference = {
            "kind": "line",
            "origin": target[:2],
            "velocity_mps": velocity,
            "heading_rad": target[2],
            "shape": target[3:],
        }
    corners = [(GRID_M * (a + 0.5), GRID_M * (b + 0.5)) for a in (0, 1) for b in (0, 1)]
    obstacles = []
    for corner in draw(st.lists(st.sampled_from(corners), max_size=3, unique=True)):
        size = draw(st.floats(0.03, 0.08))
        if draw(st.booleans()):
            obstacles.append({"kind": "circle", "center": list(corner), "radius_m": size})
        else:  # a square turned by a random angle, counter-clockwise
            turn = draw(st.floats(0.0, math.pi / 2))
            points = [
                [
                    corner[0] + size * math.cos(turn + k * math.pi / 2),
                    corner[1] + size * math.sin(turn + k * math.pi / 2),
                ]
                for k in range(4)
            ]
            obstacles.append({"kind": "polygon", "points": points})
    tables = {"obstacles": obstacles}
    if draw(st.booleans()):
        pad = draw(st.floats(0.45, 0.8))
        tables["arena"] = {"bounds": [-pad, 2 * GRID_M + pad, -pad, 2 * GRID_M + pad]}
    return poses, radii, reference, tables


def premise(holds):
    """A fixed case must meet the property's premise (hypothesis cases assume it)."""
    assert holds


def check_property(case, require=assume, duration_s=3.0):
    poses, radii, reference, tables = case
    try:
        sc = scenario(poses, reference, radii=radii, duration_s=duration_s, **tables)
    except ConfigError:  # a start the filter's guarantee does not cover is not a case
        require(False)
    # the guarantee's premise: every barrier h >= 0 at the start (look-ahead discs apart)
    points = np.array([[x + LOOK_M * math.cos(q), y + LOOK_M * math.sin(q)] for x, y, q in poses])
    for i in range(len(poses)):
        for j in range(i + 1, len(poses)):
            reach_ij = radii[i] + radii[j] + 2 * LOOK_M + MARGIN_M
            require(np.hypot(*(points[i] - points[j])) >= reach_ij)
    xy = np.array(poses)[:, :2]
    reach = np.array(radii) + 2 * LOOK_M + MARGIN_M
    if not sc.world.empty:
        require(obstacle_gaps(sc.world, xy, reach).min() >= 0.0)
    result = run_scenario(sc)
    assert_no_contact(result)
    assert result.metrics["safety"]["failures"] == 0


@pytest.mark.slow
@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,  # the same 40 cases every run: a failure here is no flake
    suppress_health_check=[HealthCheck.too_slow],
)
@given(crossing_scenarios())
def test_random_crossing_starts_never_touch(case):
    check_property(case)


def test_one_crossing_case_with_obstacles_never_touches():
    # a fixed case of the property above (fast): five robots swap places round two
    # obstacles in the middle of the grid (with the filter off, robots overlap each other by
    # 3 cm and the obstacles by 14 cm)
    poses = [[0.0, 0.0, 0.3], [0.6, 0.0, 2.0], [1.2, 0.0, -1.0], [1.2, 0.6, 3.0], [0.0, 1.2, -2.0]]
    corner_a, corner_b = (0.3, 0.3), (0.9, 0.3)
    square = [
        [
            corner_b[0] + 0.07 * math.cos(k * math.pi / 2 + 0.3),
            corner_b[1] + 0.07 * math.sin(k * math.pi / 2 + 0.3),
        ]
        for k in range(4)
    ]
    case = (
        poses,
        [0.1, 0.12, 0.08, 0.1, 0.13],
        {"kind": "constant", "pose": places_of(poses, [4, 2, 1, 0, 3])},
        {
            "obstacles": [
                {"kind": "circle", "center": list(corner_a), "radius_m": 0.06},
                {"kind": "polygon", "points": square},
            ],
            "arena": {"bounds": [-0.6, 1.8, -0.6, 1.8]},
        },
    )
    check_property(case, require=premise)


# Found by these tests and fixed: robots whose controller asks more than their wheels can
# give touch: the filter plans with the commanded twists (wheel rows bounded by max(rim
# speed, the controller's own wheel speed), pass-through unbounded) while the agents
# execute them saturated (agents.drive.saturate_wheels), so the barrier holds for commands
# nobody drives; here r2 is commanded ~1.4 m/s (its wheels give 0.42), r2-r3 overlap by
# 1.9 cm at t = 2.6 s (with the wheel rows bounded by the rim speed alone they keep 12 cm)


def test_robots_whose_controller_saturates_their_wheels_never_touch():
    # found by the property below with a 0.5 m grid: four robots, the pd controller's
    # commands saturate the wheels most of the run
    case = (
        [
            [1.0, 1.0, -1.152960025139122],
            [0.04052946076151703, 0.0, -0.6316314998530324],
            [0.5387313821817071, 0.0, 0.24829084478010355],
            [0.0, 0.5, 0.0],
        ],
        [0.09384380742766674, 0.10597663170435984, 0.10655341842813276, 0.07],
        {
            "kind": "constant",
            "pose": [
                0.39481521073580605,
                0.375,
                -2.327798649106821,
                0.17375293108005962,
                0.36214193811920486,
                -0.8699191449243431,
                0.010691606560592704,
                0.180275341047677,
            ],
        },
        {"obstacles": []},
    )
    check_property(case, require=premise)


def test_a_filter_that_raises_brakes_every_robot_and_the_run_goes_on(monkeypatch):
    # never an exception out of the tick: the coordinator brakes and counts it
    import coordinator.safety

    def broken_step(self, *args, **kwargs):
        raise ZeroDivisionError("a bug in the filter")

    monkeypatch.setattr(coordinator.safety.SafetyFilter, "step", broken_step)
    sc = scenario(
        [[0.4, 0.0, math.pi / 2], [-0.4, 0.0, math.pi / 2]],
        {"kind": "constant", "pose": [0.0, 0.0, 0.0, 0.04]},
        kind="two",
        duration_s=1.0,
    )
    result = run_scenario(sc)
    assert result.metrics["rejected"]["coordinator"]["safety_error"] > 0
    assert np.abs(result.trace.command).max() == 0.0
    assert_no_contact(result)


# Found by these tests and fixed: a start the scenario accepts (bodies apart: check_starts
# refuses only overlap) but inside the filter's reach (look-ahead discs plus margin
# overlapping, h < 0) ends in contact: two robots facing each other 1 cm apart, told to
# swap places, overlap by 3.2 cm at t = 0.725 s; the recovery only keeps the look-ahead
# points from closing (dh >= 0), and the axles still close in as the robots turn (either
# refuse such starts or make the recovery keep the bodies apart)


def test_robots_parked_close_together_and_told_to_swap_never_touch():
    poses = [[0.0, 0.0, 0.0], [0.21, 0.0, math.pi]]  # 1 cm between the bodies, nose to nose
    sc = scenario(
        poses,
        {"kind": "constant", "pose": places_of(poses, [1, 0], kind="two")},
        kind="two",
        duration_s=2.0,
    )
    assert_no_contact(run_scenario(sc))


# -- a singular configuration reached at run time ----------------------------------------------
COLLINEAR_TARGET = {
    "duration_s": 8.0,
    "cluster": {"kind": "three"},
    "robots": robots([[0.0, 0.0, 0.0], [0.6, 0.0, 0.0], [0.3, 0.5, 0.0]]),
    # x_c, y_c, Q_c, beta_c = pi (a straight angle at robot 1: collinear), q_c, p_c
    "reference": {"kind": "constant", "pose": [0.3, 0.2, 0.0, math.pi, 0.6, 0.6]},
}


# an n-robot formation driven into the arena's edge: pressed until robot 1 reaches the
# centroid, where the n-robot cluster's heading is undefined
PRESSED_INTO_THE_WALL = {
    "duration_s": 8.0,
    "cluster": {"kind": "n"},
    "robots": robots([[0.0, 0.0, 0.0], [0.0, 0.6, 0.0], [0.5, 0.3, 0.0]]),
    "reference": {
        "kind": "line",
        "origin": [0.17, 0.3],
        "velocity_mps": [0.2, 0.0],
        "heading_rad": 0.0,
        "shape": [-0.3, -0.3, 0.5],
    },
    "arena": {"bounds": [-0.6, 1.2, -0.5, 1.1]},
}


@pytest.mark.parametrize(
    "data",
    [COLLINEAR_TARGET, PRESSED_INTO_THE_WALL],
    ids=["collinear-triangle", "robot-1-at-the-centroid"],
)
def test_a_cluster_that_reaches_a_singular_configuration_is_steered_out_and_the_run_completes(
    data,
):
    result = run_scenario(
        parse_scenario(dict(data, safety={"margin_m": MARGIN_M, "lookahead_m": LOOK_M}))
    )
    assert result.metrics["safety"]["singular_escapes"] >= 1
    assert_no_contact(result)


def test_cluster_sim_run_of_a_cluster_reaching_a_singular_configuration_has_no_traceback(tmp_path):
    path = tmp_path / "collinear.toml"
    lines = ["duration_s = 8.0", "[cluster]", 'kind = "three"']
    for robot in COLLINEAR_TARGET["robots"]:
        lines += ["[[robots]]", 'id = "%s"' % robot["id"], "pose = %r" % (robot["pose"],)]
    lines += [
        "[reference]",
        'kind = "constant"',
        "pose = %r" % (COLLINEAR_TARGET["reference"]["pose"],),
    ]
    path.write_text("\n".join(lines) + "\n")
    proc = cluster("sim", "run", str(path), "--json")
    assert "Traceback" not in proc.stderr
    assert proc.returncode == 0
    assert json.loads(proc.stdout)["safety"]["singular_escapes"] >= 1


# -- refused starts and bad [safety] values -----------------------------------------------------
BASE_REFERENCE = {"kind": "constant", "pose": [0.0, 0.0, 0.0, 0.3]}


def refusal(robot_poses, kind="two", reference=BASE_REFERENCE, **tables):
    with pytest.raises(ConfigError) as exc:
        scenario(robot_poses, reference, kind=kind, **tables)
    text = str(exc.value)
    assert "\n" not in text and "Traceback" not in text
    return text


def test_coincident_robots_are_refused_naming_them():
    text = refusal([[0.3, 0.1, 0.0], [0.3, 0.1, 1.0]])
    assert "r1" in text and "r2" in text


def test_a_collinear_triangle_is_refused_naming_the_robots():
    poses = [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [1.0, 0.0, 0.0]]  # bodies well apart
    text = refusal(
        poses, kind="three", reference={"kind": "constant", "pose": [0.5, 0.3, 0.0, 0.5, 0.5, 1.0]}
    )
    assert "r1" in text and "r2" in text and "r3" in text and "singular" in text


def test_overlapping_bodies_are_refused_naming_them():
    text = refusal([[0.0, 0.0, 0.0], [0.15, 0.0, 0.0]])  # centres 0.15 m apart, bodies 0.2 m
    assert "r1 and r2" in text and "overlapping" in text


def test_per_robot_body_radius_decides_overlap():
    scenario([[0.0, 0.0, 0.0], [0.15, 0.0, 0.0]], BASE_REFERENCE, radii=[0.07, 0.07], kind="two")
    text = refusal([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]], agent={"body_radius_m": 0.2})
    assert "r1 and r2" in text


def test_a_robot_inside_an_obstacle_is_refused_naming_it_and_the_obstacle():
    text = refusal(
        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
        obstacles=[
            {"kind": "circle", "center": [3.0, 3.0], "radius_m": 0.1},
            {"kind": "circle", "center": [1.1, 0.1], "radius_m": 0.1},
        ],
    )
    assert "r2" in text and "obstacles[1]" in text and "r1" not in text


@pytest.mark.parametrize(
    "safety,named",
    [
        ({"margin_m": -1}, "margin_m"),
        ({"gain": 0}, "gain"),
        ({"lookahead_m": 0.0}, "lookahead_m"),
        ({"margin": 0.05}, "margin"),
        ({"enabled": "yes please"}, "enabled"),
    ],
    ids=["negative-margin", "zero-gain", "zero-lookahead", "unknown-key", "not-a-bool"],
)
def test_a_bad_safety_value_is_one_line_naming_the_key(safety, named):
    data = {
        "duration_s": 1.0,
        "robots": robots([[0.3, 0.0, 0.0], [-0.3, 0.0, 0.0]]),
        "reference": BASE_REFERENCE,
        "safety": safety,
    }
    with pytest.raises(ConfigError) as exc:
        parse_scenario(data)
    text = str(exc.value)
    assert "\n" not in text and named in text and "safety" in text


def test_torque_actuation_with_the_filter_on_is_refused():
    data = {
        "duration_s": 1.0,
        "robots": robots([[0.3, 0.0, 0.0], [-0.3, 0.0, 0.0]]),
        "reference": BASE_REFERENCE,
        "controller": {"kind": "smc", "actuation": "torque"},
    }
    with pytest.raises(ConfigError) as exc:
        parse_scenario(data)
    text = str(exc.value)
    assert "torque" in text and "enabled = false" in text and "\n" not in text
    # with the filter off it runs, and says the filter was off
    result = run_scenario(parse_scenario(dict(data, safety={"enabled": False})))
    assert result.metrics["safety"]["enabled"] is False
    assert result.metrics["actuation"] == "torque"


# -- the command line ----------------------------------------------------------------------------
def cluster(*argv, timeout_s=120):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "clusterspace", "--log-level", "ERROR", *argv],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=str(ROOT),
        env=env,
    )


SCENARIO_TOML = """
duration_s = 1.0
[[robots]]
id = "left"
pose = [0.0, 0.0, 0.0]
[[robots]]
id = "right"
pose = [{x}, 0.0, 1.0]
[reference]
kind = "constant"
pose = [0.3, 0.0, 0.0, 0.3]
{extra}
"""


@pytest.mark.parametrize(
    "x,extra,named",
    [
        (0.0, "", ("left", "right")),  # coincident
        (0.12, "", ("left", "right")),  # overlapping
        (
            0.6,
            '[[obstacles]]\nkind = "circle"\ncenter = [0.65, 0.0]\nradius_m = 0.1',
            ("right", "obstacles[0]"),
        ),
        (0.6, "[safety]\nmargin_m = -1", ("margin_m",)),
        (0.6, "[safety]\ngain = 0", ("gain",)),
        (0.6, "[safety]\nmargins = 0.1", ("margins",)),
    ],
    ids=[
        "coincident",
        "overlapping",
        "inside-obstacle",
        "negative-margin",
        "zero-gain",
        "unknown-key",
    ],
)
def test_cluster_sim_run_refuses_with_one_line_and_exit_2(tmp_path, x, extra, named):
    path = tmp_path / "bad.toml"
    path.write_text(SCENARIO_TOML.format(x=x, extra=extra))
    proc = cluster("sim", "run", str(path))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    for word in named:
        assert word in lines[0]


def test_set_safety_enabled_false_switches_the_filter_off(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text(SCENARIO_TOML.format(x=0.6, extra=""))
    on = cluster("sim", "run", str(path), "--json")
    off = cluster("sim", "run", str(path), "--json", "--set", "safety.enabled=false")
    assert on.returncode == 0 and off.returncode == 0, on.stderr + off.stderr
    on_json, off_json = json.loads(on.stdout), json.loads(off.stdout)
    assert on_json["safety"]["enabled"] is True and on_json["safety"]["ticks"] > 0
    assert off_json["safety"]["enabled"] is False
    assert off_json["safety_active_fraction"] is None
    # and the table says so
    table = cluster("sim", "run", str(path), "--set", "safety.enabled=false")
    assert table.returncode == 0, table.stderr
    assert "OFF" in table.stdout and "safety.enabled = false" in table.stdout
    assert "OFF" not in cluster("sim", "run", str(path)).stdout


def test_a_bad_safety_value_given_with_set_is_one_line_naming_the_key(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text(SCENARIO_TOML.format(x=0.6, extra=""))
    proc = cluster("sim", "run", str(path), "--set", "safety.gain=0")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "gain" in lines[0] and "Traceback" not in proc.stderr
