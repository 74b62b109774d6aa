"""coordinator.world: parsing obstacles and the arena (errors name the key), world files,
the signed gaps the filter and the contact metrics share, and the start checks."""

import math

import numpy as np
import pytest

from coordinator.world import (
    Arena,
    Circle,
    Polygon,
    World,
    check_starts,
    load_world_file,
    obstacle_gaps,
    obstacle_names,
    parse_world,
)
from protocol.errors import ConfigError

SQUARE = [[1.0, 1.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]]  # counter-clockwise
GOOD = {
    "obstacles": [
        {"kind": "circle", "center": [0.55, 1.2], "radius_m": 0.12},
        {"kind": "polygon", "points": [[1.0, 0.0], [1.4, 0.0], [1.4, 0.3]]},
    ],
    "arena": {"bounds": [-1.5, 2.0, -0.5, 3.5]},
}


def one_line_error(data, where=None):
    with pytest.raises(ConfigError) as exc:
        parse_world(data, where)
    text = str(exc.value)
    assert "\n" not in text and text
    return text


def circle(radius_m, center=(0.0, 0.0)):
    return {"kind": "circle", "center": list(center), "radius_m": radius_m}


def polygon(points):
    return {"kind": "polygon", "points": points}


# -- parsing -------------------------------------------------------------------------------------
def test_the_issue_example_parses_into_circles_polygons_and_the_arena():
    world = parse_world(GOOD)
    assert world.circles == (Circle((0.55, 1.2), 0.12, "obstacles[0]"),)
    assert world.polygons == (Polygon(((1.0, 0.0), (1.4, 0.0), (1.4, 0.3)), "obstacles[1]"),)
    assert world.arena == Arena(-1.5, 2.0, -0.5, 3.5)
    assert not world.empty
    assert obstacle_names(world) == ["obstacles[0]", "obstacles[1]", "arena"]


def test_no_tables_is_the_empty_world():
    world = parse_world({})
    assert world == World() and world.empty
    assert obstacle_gaps(world, [[0.0, 0.0], [1.0, 1.0]], [0.1, 0.1]).shape == (2, 0)


def test_keys_other_than_obstacles_and_arena_are_the_callers():
    # a scenario mapping holds many other keys: parse_world reads only its two
    assert parse_world({"duration_s": 3.0, "robots": [], **GOOD}) == parse_world(GOOD)


@pytest.mark.parametrize("radius", [-0.1, 0.0])
def test_a_radius_that_is_not_positive_names_its_key(radius):
    text = one_line_error({"obstacles": [circle(0.2), circle(radius)]})
    assert "obstacles[1].radius_m" in text and "> 0" in text


def test_a_clockwise_polygon_names_its_key_and_says_clockwise():
    text = one_line_error({"obstacles": [polygon(SQUARE[::-1])]})
    assert "obstacles[0].points" in text and "clockwise" in text


@pytest.mark.parametrize(
    "points",
    [
        [[0.0, 0.0], [2.0, 0.0], [1.0, 0.5], [2.0, 2.0], [0.0, 2.0]],  # a dent
        [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.0, 1.0]],  # three corners in a line
        [[0.0, 0.0], [2.0, 0.0], [0.4, 1.2], [1.0, -1.0], [1.6, 1.2]],  # a star: winds twice
    ],
    ids=["dent", "collinear", "star"],
)
def test_a_non_convex_polygon_names_its_key_and_says_not_convex(points):
    text = one_line_error({"obstacles": [circle(0.1), polygon(points)]})
    assert "obstacles[1].points" in text and "not convex" in text


def test_a_ring_closed_by_repeating_the_first_corner_says_repeated_corner():
    """(It said 'not convex': the zero-area turn was found before the zero-length edge.)"""
    text = one_line_error({"obstacles": [polygon(SQUARE + [SQUARE[0]])]})
    assert "obstacles[0].points" in text and "repeated corner" in text


def test_a_polygon_needs_three_corners():
    text = one_line_error({"obstacles": [polygon([[0.0, 0.0], [1.0, 0.0]])]})
    assert "obstacles[0].points" in text


@pytest.mark.parametrize(
    "bounds",
    [[1.0, -1.0, 0.0, 1.0], [0.0, 1.0, 2.0, 2.0], [0.0, 0.0, 0.0, 1.0]],
    ids=["x-reversed", "y-empty", "x-empty"],
)
def test_bad_arena_bounds_name_the_key(bounds):
    text = one_line_error({"arena": {"bounds": bounds}})
    assert "arena.bounds" in text


def test_arena_bounds_need_four_values():
    assert "arena.bounds" in one_line_error({"arena": {"bounds": [0.0, 1.0, 0.0]}})


def test_an_unknown_kind_names_the_key_and_the_choices():
    text = one_line_error({"obstacles": [circle(0.1), {"kind": "square", "center": [0, 0]}]})
    assert "obstacles[1].kind" in text and "circle" in text and "polygon" in text


def test_a_missing_kind_and_a_misspelt_key_are_named():
    assert "obstacles[0].kind" in one_line_error({"obstacles": [{"radius_m": 0.1}]})
    text = one_line_error({"obstacles": [{"kind": "circle", "center": [0, 0], "radius": 0.1}]})
    assert "'radius'" in text and "obstacles[0]" in text
    assert "'bound'" in one_line_error({"arena": {"bound": [0, 1, 0, 1]}})


def test_a_non_finite_value_is_refused():
    assert "obstacles[0].radius_m" in one_line_error({"obstacles": [circle(math.nan)]})
    text = one_line_error({"obstacles": [circle(0.1, center=(math.inf, 0.0))]})
    assert "obstacles[0].center" in text


@pytest.mark.parametrize(
    "data,named",
    [
        (
            {"obstacles": [{"kind": "circle", "center": [0, 1], "radius_m": True}]},
            "obstacles[0].radius_m",
        ),
        (
            {"obstacles": [{"kind": "circle", "center": "0,1", "radius_m": 1}]},
            "obstacles[0].center",
        ),
        ({"obstacles": [polygon([[0, 0], [1, 0, 5], [0, 1]])]}, "obstacles[0].points[1]"),
        ({"obstacles": {"kind": "circle"}}, "obstacles"),
        ({"arena": [1, 2, 3, 4]}, "arena"),
    ],
    ids=["bool-radius", "string-center", "three-numbers-corner", "not-a-list", "not-a-table"],
)
def test_a_value_of_the_wrong_type_names_its_key(data, named):
    assert named in one_line_error(data)


def test_integers_are_metres_too():
    world = parse_world(
        {"obstacles": [circle(1, center=(0, 1))], "arena": {"bounds": [-5, 5, -5, 5]}}
    )
    assert world.circles[0].center_m == (0.0, 1.0) and world.circles[0].radius_m == 1.0
    assert world.arena == Arena(-5.0, 5.0, -5.0, 5.0)


def test_where_prefixes_the_key():
    text = one_line_error({"obstacles": [circle(-1.0)]}, where="[world]")
    assert "[world].obstacles[0].radius_m" in text


# -- world files ---------------------------------------------------------------------------------
WORLD_TOML = """
[[obstacles]]
kind = "circle"
center = [0.55, 1.2]      # m
radius_m = 0.12
[[obstacles]]
kind = "polygon"
points = [[1.0, 0.0], [1.4, 0.0], [1.4, 0.3]]   # convex, counter-clockwise, m
[arena]
bounds = [-1.5, 2.0, -0.5, 3.5]   # x_min, x_max, y_min, y_max, m
"""


def test_load_world_file_reads_the_issue_example(tmp_path):
    path = tmp_path / "world.toml"
    path.write_text(WORLD_TOML)
    assert load_world_file(str(path)) == parse_world(GOOD)


@pytest.mark.parametrize(
    "text,named",
    [
        (WORLD_TOML.replace("radius_m = 0.12", "radius_m = -0.12"), "obstacles[0].radius_m"),
        (
            WORLD_TOML.replace(
                "[[1.0, 0.0], [1.4, 0.0], [1.4, 0.3]]", "[[1.4, 0.3], [1.4, 0.0], [1.0, 0.0]]"
            ),
            "obstacles[1].points",
        ),
        (WORLD_TOML.replace('"polygon"', '"box"'), "obstacles[1].kind"),
        (WORLD_TOML.replace("[-1.5, 2.0,", "[2.5, 2.0,"), "arena.bounds"),
        (WORLD_TOML + "\nrobots = 3\n", "robots"),
    ],
    ids=["radius", "clockwise", "kind", "bounds", "unknown-key"],
)
def test_a_bad_world_file_names_the_file_and_the_key(tmp_path, text, named):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_world_file(str(path))
    message = str(exc.value)
    assert "\n" not in message
    assert str(path) in message and named in message


def test_a_missing_or_unreadable_world_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_world_file(str(tmp_path / "nowhere.toml"))
    assert "nowhere.toml" in str(exc.value) and "\n" not in str(exc.value)
    broken = tmp_path / "broken.toml"
    broken.write_text("[[obstacles]\nkind = circle\n")
    with pytest.raises(ConfigError) as exc:
        load_world_file(str(broken))
    assert "broken.toml" in str(exc.value)


# -- geometry ------------------------------------------------------------------------------------
def test_obstacle_gaps_by_hand():
    world = World(
        circles=(Circle((0.0, 0.0), 0.5, "c"),),
        polygons=(Polygon(tuple(map(tuple, SQUARE)), "p"),),
        arena=Arena(-1.0, 3.0, -2.0, 4.0),
    )
    xy = [
        [1.0, 0.0],  # 1 m from the circle's centre, beside the square's bottom-left corner
        [3.0, 1.5],  # right of the square's right edge
        [2.5, 2.5],  # in the square's top-right corner region
        [1.5, 1.25],  # inside the square, 0.25 m from its bottom edge
        [-0.9, 0.0],  # 0.1 m from the arena's left wall (and inside the circle's reach)
    ]
    radii = [0.1, 0.2, 0.05, 0.1, 0.02]
    gaps = obstacle_gaps(world, xy, radii)
    expected = np.array(
        [
            [1.0 - 0.5 - 0.1, 1.0 - 0.1, 2.0 - 0.1],
            [math.hypot(3.0, 1.5) - 0.5 - 0.2, 1.0 - 0.2, 0.0 - 0.2],
            [math.hypot(2.5, 2.5) - 0.5 - 0.05, math.hypot(0.5, 0.5) - 0.05, 0.5 - 0.05],
            [math.hypot(1.5, 1.25) - 0.5 - 0.1, -0.25 - 0.1, 1.5 - 0.1],
            [0.9 - 0.5 - 0.02, math.hypot(1.9, 1.0) - 0.02, 0.1 - 0.02],
        ]
    )
    assert gaps.shape == (5, 3)
    np.testing.assert_allclose(gaps, expected, rtol=0, atol=1e-12)
    assert obstacle_names(world) == ["c", "p", "arena"]


def test_polygon_gaps_on_the_boundary_and_round_a_thin_triangle():
    square = World(polygons=(Polygon(tuple(map(tuple, SQUARE)), "p"),))
    on_edge_corner_inside = [[1.5, 1.0], [1.0, 1.0], [2.0, 2.0], [1.1, 1.05], [1.5, 1.5]]
    gaps = obstacle_gaps(square, on_edge_corner_inside, np.zeros(5))[:, 0]
    np.testing.assert_allclose(gaps, [0.0, 0.0, 0.0, -0.05, -0.5], atol=1e-12)
    # (0, 0), (4, 0), (0, 1): the long edge's line is x / 4 + y = 1, |normal| = sqrt(17) / 4
    thin = World(polygons=(Polygon(((0.0, 0.0), (4.0, 0.0), (0.0, 1.0)), "t"),))
    xy = [[3.0, 0.1], [5.0, -0.1], [2.1, 0.6], [-1.0, -1.0], [0.5, 0.2]]
    slant = math.sqrt(17.0) / 4.0
    expected = [
        -0.1,  # inside, nearest the bottom edge (the slanted one is 0.15 / slant away)
        math.hypot(1.0, 0.1),  # beyond the sharp corner: the corner itself is nearest
        (2.1 / 4.0 + 0.6 - 1.0) / slant,  # above the slanted edge
        math.sqrt(2.0),  # beyond the right-angle corner
        -0.2,  # inside, nearest the bottom edge
    ]
    np.testing.assert_allclose(obstacle_gaps(thin, xy, np.zeros(5))[:, 0], expected, atol=1e-12)


def test_the_arena_column_is_the_nearest_wall_and_negative_outside():
    world = World(arena=Arena(0.0, 4.0, 0.0, 2.0))
    xy = [[0.3, 1.0], [3.9, 1.0], [2.0, 0.2], [2.0, 1.6], [-0.5, 1.0], [2.0, 2.5]]
    gaps = obstacle_gaps(world, xy, np.full(6, 0.1))[:, 0]
    np.testing.assert_allclose(gaps, [0.2, 0.0, 0.1, 0.3, -0.6, -0.6], atol=1e-12)


# -- start checks --------------------------------------------------------------------------------
WORLD = parse_world(
    {
        "obstacles": [circle(0.3), polygon(SQUARE)],
        "arena": {"bounds": [-3.0, 3.0, -3.0, 3.0]},
    }
)


def refusal(poses, ids=("a", "b"), radii=(0.1, 0.1), world=WORLD):
    with pytest.raises(ConfigError) as exc:
        check_starts(world, list(ids), poses, list(radii))
    text = str(exc.value)
    assert "\n" not in text
    return text


def test_starts_clear_of_everything_are_accepted_even_touching():
    check_starts(WORLD, ["a", "b"], [[0.4, 0.0, 0.0], [-0.4, 0.0, 0.0]], [0.1, 0.1])
    # bodies exactly touching (gap 0) are not overlapping
    check_starts(World(), ["a", "b"], [[0.0, 0.0, 0.0], [0.25, 0.0, 1.0]], [0.1, 0.15])


def test_overlapping_bodies_are_refused_naming_both_robots():
    poses = [[-2.0, -2.0, 0.0], [0.5, -1.0, 0.0], [0.6, -1.0, 0.0]]
    text = refusal(poses, ids=("r1", "r2", "r3"), radii=(0.1,) * 3)
    assert "r2 and r3" in text and "overlapping" in text and "r1" not in text


def test_coincident_robots_are_refused():
    assert "a and b" in refusal([[-1.0, -1.0, 0.0], [-1.0, -1.0, 2.0]])


def test_a_robot_inside_an_obstacle_is_refused_naming_it_and_the_obstacle():
    text = refusal([[0.35, 0.0, 0.0], [-2.0, -2.0, 0.0]])
    assert "robot a" in text and "obstacles[0]" in text
    text = refusal([[-2.0, -2.0, 0.0], [1.5, 1.05, 0.0]])  # body reaches into the square
    assert "robot b" in text and "obstacles[1]" in text


def test_a_robot_across_the_arena_edge_is_refused():
    text = refusal([[-2.0, -2.0, 0.0], [-2.0, 2.95, 0.0]])
    assert "robot b" in text and "arena" in text


def test_a_world_written_for_cluster_up_loads_back_the_same_geometry(tmp_path):
    # cluster up --scenario writes the scenario's world to a file the coordinator loads
    from clusterspace.uplan import write_world_file

    world = parse_world(
        {
            "obstacles": [polygon(SQUARE), circle(0.1 + 0.2, center=(-0.3, 1.0 / 3.0))],
            "arena": {"bounds": [-1.5, 2.0, -0.5, 3.5]},
        }
    )
    path = tmp_path / "world.toml"
    write_world_file(world, str(path))
    loaded = load_world_file(str(path))
    assert [(c.center_m, c.radius_m) for c in loaded.circles] == [
        (c.center_m, c.radius_m) for c in world.circles
    ]
    assert [p.points_m for p in loaded.polygons] == [p.points_m for p in world.polygons]
    assert loaded.arena == world.arena
