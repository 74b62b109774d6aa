"""coordinator.safety: the safety filter through its public API.

Every barrier row, every ``h`` and ``dh`` below is computed here from the poses (the
look-ahead point, its velocity ``u = J(theta) [v, w]``, the docs/safety.md rows), not read
back from the filter: a test fails if the filter's geometry or its rows go wrong.
"""

import math

import numpy as np
import pytest

import coordinator.safety as safety_module
from coordinator.cluster import make_cluster_for
from coordinator.safety import SAFETY, RobotGeometry, SafetyFilter, separating_command
from coordinator.world import World, obstacle_gaps, parse_world

L = 0.04  # look-ahead, m
MARGIN = 0.05  # m
GAIN = 4.0  # 1/s
SETTINGS = SAFETY.parse({"margin_m": MARGIN, "gain": GAIN, "lookahead_m": L})
EV3 = RobotGeometry()
RIM_MPS = EV3.wheel_radius_m * EV3.max_wheel_speed_radps  # 0.42 m/s
TOL = 1e-9


# -- the geometry, computed here -------------------------------------------------------------------
def point(pose):
    """The look-ahead point of ``pose`` [x, y, theta]."""
    x, y, theta = pose
    return np.array([x + L * math.cos(theta), y + L * math.sin(theta)])


def point_velocity(pose, cmd):
    """``J(theta) [v, w]``: the look-ahead point's velocity, m/s."""
    theta = pose[2]
    v, w = cmd
    return np.array(
        [
            math.cos(theta) * v - L * math.sin(theta) * w,
            math.sin(theta) * v + L * math.cos(theta) * w,
        ]
    )


def twist(pose, u):
    """``J(theta)^-1 u``: the [v, w] that moves the look-ahead point at ``u``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([c * u[0] + s * u[1], (-s * u[0] + c * u[1]) / L])


def wheels(cmd, geo=EV3):
    """Rim speeds (m/s) of the right and left wheels: ``v +- w b / 2``."""
    v, w = cmd
    half = 0.5 * geo.wheel_separation_m
    return np.array([v + w * half, v - w * half])


def wheel_limits_hold(nominal, filtered, geo=EV3):
    """A command the filter changed asks no wheel for more than its limit (it plans with
    the nominal as the agent drives it: saturated)."""
    rim = geo.wheel_radius_m * geo.max_wheel_speed_radps
    return bool(np.all(np.abs(wheels(filtered, geo)) <= rim + TOL))


def pair_h(pose_i, pose_j, r_i=0.1, r_j=0.1):
    """``(h, dp)``: ``h = |dp|^2 - D^2``, ``dp = p_i - p_j``, ``D = r_i + l + r_j + l + margin``."""
    dp = point(pose_i) - point(pose_j)
    reach = r_i + L + r_j + L + MARGIN
    return float(dp @ dp - reach * reach), dp


def pair_rate(dp, u_i, u_j):
    """``dh/dt = 2 dp^T (u_i - u_j)``."""
    return float(2.0 * dp @ (u_i - u_j))


def filter_step(poses, cmd, world=None, geometry=None, fixed=None, ids=(), settings=SETTINGS, **kw):
    geometry = geometry or [EV3] * len(np.reshape(poses, (-1, 3)))
    filt = SafetyFilter(settings, world, ids)
    out, memory, info = filt.step(filt.initial_memory(), poses, cmd, geometry, fixed, **kw)
    return out, memory, info


def polygon_signed(points, p):
    """Signed distance of ``p`` to a convex counter-clockwise polygon and its unit gradient
    (brute force: nearest point over the edges outside; deepest edge normal inside)."""
    pts = [np.array(q, dtype=float) for q in points]
    n = len(pts)
    best, best_dir = math.inf, None
    inside, depth, depth_dir = True, math.inf, None
    for k in range(n):
        a, b = pts[k], pts[(k + 1) % n]
        e = b - a
        outward = np.array([e[1], -e[0]]) / np.linalg.norm(e)
        side = float((p - a) @ outward)
        if side > 0:
            inside = False
        elif -side < depth:
            depth, depth_dir = -side, outward
        t = min(1.0, max(0.0, float((p - a) @ e) / float(e @ e)))
        d = p - (a + t * e)
        dist = float(np.linalg.norm(d))
        if dist < best:
            best, best_dir = dist, d / max(dist, 1e-300)
    if inside:
        return -depth, depth_dir
    return best, best_dir


def world_rows(world, pose, radius=0.1):
    """``[(h, n), ...]`` per circle, polygon and arena wall for the robot at ``pose``: the
    barrier row is ``-n^T u <= gain h``."""
    p = point(pose)
    clear = radius + L + MARGIN
    rows = []
    for (cx, cy), radius_m, _ in world.circles:
        d = p - np.array([cx, cy])
        dist = float(np.linalg.norm(d))
        rows.append((dist - radius_m - clear, d / dist))
    for polygon in world.polygons:
        dist, direction = polygon_signed(polygon.points_m, p)
        rows.append((dist - clear, direction))
    arena = world.arena
    if arena is not None:
        rows.append((p[0] - arena.x_min_m - clear, np.array([1.0, 0.0])))
        rows.append((arena.x_max_m - p[0] - clear, np.array([-1.0, 0.0])))
        rows.append((p[1] - arena.y_min_m - clear, np.array([0.0, 1.0])))
        rows.append((arena.y_max_m - p[1] - clear, np.array([0.0, -1.0])))
    return rows


def project(u_hat, row, rhs):
    """The half-space projection of ``u_hat`` onto ``row u <= rhs``."""
    excess = float(row @ u_hat - rhs)
    if excess <= 0:
        return u_hat.copy()
    return u_hat - excess / float(row @ row) * row


def bits(array):
    """Every element's IEEE bits (tells -0.0 from 0.0)."""
    return [float(x).hex() for x in np.asarray(array, dtype=float).ravel()]


SQUARE = [[0.3, -0.2], [0.6, -0.2], [0.6, 0.2], [0.3, 0.2]]


def one_obstacle(kind):
    if kind == "circle":
        return parse_world(
            {"obstacles": [{"kind": "circle", "center": [0.35, 0.05], "radius_m": 0.1}]}
        )
    return parse_world({"obstacles": [{"kind": "polygon", "points": SQUARE}]})


# -- 1. each constraint ----------------------------------------------------------------------------
def test_two_robots_head_on_keep_the_pair_barrier():
    poses = [[0.0, 0.0, 0.0], [0.5, 0.0, math.pi]]
    cmd = [[0.3, 0.0], [0.3, 0.0]]
    h, dp = pair_h(poses[0], poses[1])
    u_hat = [point_velocity(poses[k], cmd[k]) for k in range(2)]
    assert h > 0 and -pair_rate(dp, *u_hat) > GAIN * h  # the nominal would break the barrier
    out, memory, info = filter_step(poses, cmd)
    u = [point_velocity(poses[k], out[k]) for k in range(2)]
    assert -pair_rate(dp, *u) <= GAIN * h + TOL
    assert info.active.tolist() == [True, True] and memory.active_ticks == 1
    assert not info.failed.any() and info.failure == ""
    np.testing.assert_allclose(
        info.correction_mps, [np.linalg.norm(u[k] - u_hat[k]) for k in range(2)], atol=1e-12
    )
    for k in range(2):
        assert wheel_limits_hold(cmd[k], out[k])


@pytest.mark.parametrize(
    "kind,pose",
    [
        ("circle", [0.0, 0.0, 0.0]),  # straight at it, a little off its centre line
        ("circle", "below"),  # from below, at an angle
        ("edge", [0.05, 0.02, 0.3]),  # at the square's left edge
        ("edge", [0.45, -0.45, 1.4]),  # at its bottom edge
        # at the corner (0.3, 0.2), from the upper left, p 0.2 m from it along the diagonal
        (
            "corner",
            [
                0.3 - 0.2 / math.sqrt(2) - L * math.cos(-math.pi / 4),
                0.2 + 0.2 / math.sqrt(2) - L * math.sin(-math.pi / 4),
                -math.pi / 4,
            ],
        ),
    ],
)
def test_a_robot_driving_at_an_obstacle_keeps_its_barrier(kind, pose):
    world = one_obstacle("circle" if kind == "circle" else "polygon")
    if pose == "below":  # p 0.31 m from the centre (h = 0.02 m), heading past it a little
        p = np.array([0.35, 0.05]) + 0.31 * np.array([math.cos(-2.0), math.sin(-2.0)])
        pose = [p[0] - L * math.cos(1.3), p[1] - L * math.sin(1.3), 1.3]
    cmd = [0.3, 0.0]
    ((h, normal),) = world_rows(world, pose)
    if kind == "corner":  # the nearest point is the corner itself: n along the diagonal
        np.testing.assert_allclose(normal, [-1 / math.sqrt(2), 1 / math.sqrt(2)], atol=1e-12)
        assert h == pytest.approx(0.2 - (0.1 + L + MARGIN))
    u_hat = point_velocity(pose, cmd)
    assert h > 0 and -normal @ u_hat > GAIN * h  # the nominal breaks the barrier
    out, memory, info = filter_step([pose], [cmd], world=world)
    u = point_velocity(pose, out[0])
    assert -normal @ u <= GAIN * h + TOL
    assert info.active[0] and wheel_limits_hold(cmd, out[0])
    # the smallest change: with one constraint the projection (checked again in 3.)
    np.testing.assert_allclose(u, project(u_hat, -normal, GAIN * h), atol=1e-12)


WALLS = {  # wall: (robot pose with p 0.21 m from that wall heading at it, outward normal)
    "x_min": ([-1.0 + 0.21 + L, 0.3, math.pi], [1.0, 0.0]),
    "x_max": ([1.0 - 0.21 - L, -0.2, 0.0], [-1.0, 0.0]),
    "y_min": ([0.1, -1.0 + 0.21 + L, -math.pi / 2], [0.0, 1.0]),
    "y_max": ([-0.4, 1.0 - 0.21 - L, math.pi / 2], [0.0, -1.0]),
}


@pytest.mark.parametrize("wall", sorted(WALLS))
def test_a_robot_driving_at_each_arena_wall_keeps_its_barrier(wall):
    world = parse_world({"arena": {"bounds": [-1.0, 1.0, -1.0, 1.0]}})
    pose, normal = WALLS[wall]
    normal = np.array(normal)
    h = 0.21 - (0.1 + L + MARGIN)  # 0.02 m
    rows = world_rows(world, pose)
    assert min(rows, key=lambda r: r[0])[0] == pytest.approx(h)
    cmd = [0.3, 0.5]  # driving at the wall, turning a little
    u_hat = point_velocity(pose, cmd)
    assert -normal @ u_hat > GAIN * h
    out, memory, info = filter_step([pose], [cmd], world=world)
    u = point_velocity(pose, out[0])
    for h_k, n_k in rows:  # this wall's row and the other three
        assert -n_k @ u <= GAIN * h_k + TOL
    assert -normal @ u == pytest.approx(GAIN * h, abs=1e-9)  # active, so tight
    assert info.active[0] and wheel_limits_hold(cmd, out[0])


def test_changed_commands_respect_the_wheel_limits_the_projection_would_break():
    # j faces +y at full speed; i comes at it along +x: the pair projection would push j
    # sideways, which a unicycle's point does by turning hard: past the wheels' limit
    poses = [[-0.4, 0.0, 0.0], [0.0, 0.0, math.pi / 2]]
    cmd = [[0.4, 0.0], [0.4, 0.0]]
    h, dp = pair_h(*poses)
    u_hat = np.concatenate([point_velocity(poses[k], cmd[k]) for k in range(2)])
    row = np.concatenate([-2 * dp, 2 * dp])
    assert -pair_rate(dp, u_hat[:2], u_hat[2:]) > GAIN * h
    projected = project(u_hat, row, GAIN * h)
    unbounded_j = twist(poses[1], projected[2:])
    assert not wheel_limits_hold(cmd[1], unbounded_j)  # the unconstrained answer is too much
    out, memory, info = filter_step(poses, cmd)
    u = [point_velocity(poses[k], out[k]) for k in range(2)]
    assert -pair_rate(dp, *u) <= GAIN * h + TOL
    for k in range(2):
        assert wheel_limits_hold(cmd[k], out[k])
    assert np.abs(wheels(out[1])).max() == pytest.approx(RIM_MPS, abs=1e-9)  # j at its limit


# Found by this file: the filter planned with the commanded twist while the agent drives it
# saturated (agents.drive.saturate_wheels scales both wheels down to the limit), so a robot
# told to turn away at (0.5 m/s, 10 rad/s) escaped at 0.385 of that and the one behind it
# closed at 0.164 m/s against a barrier of 0.083 m/s.


def executed(cmd, geo=EV3):
    """The twist the agent drives for the command ``cmd``: its wheel speeds, saturated as
    the agent does (agents.drive.saturate_wheels)."""
    from agents.drive import saturate_wheels, twist_to_wheels, wheels_to_twist

    left, right = twist_to_wheels(cmd[0], cmd[1], geo.wheel_radius_m, geo.wheel_separation_m)
    left, right, _ = saturate_wheels(left, right, geo.max_wheel_speed_radps)
    return np.array(wheels_to_twist(left, right, geo.wheel_radius_m, geo.wheel_separation_m))


def test_the_barrier_holds_for_the_command_as_the_agent_executes_it():
    # i drives at j at full rim speed; j, just ahead, is told to turn away past its wheels'
    # limit: as commanded it escapes, as executed it does not
    poses = [[0.0, 0.0, 0.0], [0.36, 0.0, 0.0]]
    cmd = [[0.42, 0.0], [0.5, 10.0]]
    h, dp = pair_h(*poses)
    out, memory, info = filter_step(poses, cmd)
    u = [point_velocity(poses[k], executed(out[k])) for k in range(2)]
    assert -pair_rate(dp, *u) <= GAIN * h + TOL


def test_a_controller_command_past_the_rim_speed_is_planned_as_the_agent_drives_it():
    # nominal wheels at 0.6 m/s (> 0.42): the agent drives it at 0.42, and the filter's
    # change of it stays within the wheels' limit
    pose = WALLS["x_max"][0]
    world = parse_world({"arena": {"bounds": [-1.0, 1.0, -1.0, 1.0]}})
    cmd = [0.6, 0.0]
    out, memory, info = filter_step([pose], [cmd], world=world)
    assert info.active[0] and wheel_limits_hold(cmd, out[0])
    assert np.abs(wheels(out[0])).max() <= RIM_MPS + TOL


def test_a_fixed_robot_is_an_obstacle_at_rest_and_takes_no_command():
    # j is fixed (missing): its command says it drives away, but it is standing there
    poses = [[0.0, 0.0, 0.0], [0.38, 0.0, 0.0]]
    cmd = np.array([[0.3, 0.2], [0.3, -0.0]])
    h, dp = pair_h(*poses)
    u_i = point_velocity(poses[0], cmd[0])
    u_j = point_velocity(poses[1], cmd[1])
    assert -pair_rate(dp, u_i, u_j) <= GAIN * h  # if j moved as commanded: no constraint
    assert -pair_rate(dp, u_i, np.zeros(2)) > GAIN * h  # but j stands still
    out, memory, info = filter_step(poses, cmd, fixed=[False, True])
    assert bits(out[1]) == bits(cmd[1])  # j's row is its own command, untouched
    assert not info.active[1] and info.correction_mps[1] == 0.0
    u = point_velocity(poses[0], out[0])
    # i takes the whole constraint against j at rest (tight: one active row)
    assert -pair_rate(dp, u, np.zeros(2)) == pytest.approx(GAIN * h, abs=1e-9)
    np.testing.assert_allclose(u, project(u_i, -2 * dp, GAIN * h), atol=1e-12)
    # the same scene with j commanded: nothing to do
    out_free, _, info_free = filter_step(poses, cmd)
    assert bits(out_free) == bits(cmd) and not info_free.active.any()


def test_fixed_robots_that_overlap_each_other_are_no_failure():
    poses = [[0.0, 0.0, 0.0], [0.05, 0.0, 1.0], [3.0, 3.0, 0.0]]
    cmd = np.array([[0.0, 0.0], [0.0, 0.0], [0.2, 0.1]])
    out, memory, info = filter_step(poses, cmd, fixed=[True, True, False])
    assert bits(out) == bits(cmd) and not info.failed.any() and memory.failures == 0


# -- random dense scenes: every row holds, and pruning changes nothing ---------------------------
DENSE_WORLD = parse_world(
    {
        "obstacles": [
            {"kind": "circle", "center": [0.0, 0.0], "radius_m": 0.12},
            {"kind": "polygon", "points": [[0.5, 0.4], [0.8, 0.4], [0.65, 0.7]]},
        ],
        "arena": {"bounds": [-1.3, 1.3, -1.3, 1.3]},
    }
)


def dense_scene(rng, n, world=DENSE_WORLD):
    """``n`` robots packed into the arena, every h >= 0 (pairs and obstacles), random radii,
    and commands driving each robot roughly at another one (plus noise; some past the rim)."""
    radii, poses = [], []
    attempts = 0
    while len(poses) < n and attempts < 5000:
        attempts += 1
        r = float(rng.uniform(0.06, 0.14))
        pose = [
            float(rng.uniform(-1.1, 1.1)),
            float(rng.uniform(-1.1, 1.1)),
            float(rng.uniform(-math.pi, math.pi)),
        ]
        if any(pair_h(pose, q, r, rq)[0] < 0 for q, rq in zip(poses, radii)):
            continue
        gaps = obstacle_gaps(world, [point(pose)], [r + L + MARGIN])
        if gaps.size and gaps.min() < 0:
            continue
        poses.append(pose)
        radii.append(r)
    poses = np.array(poses)
    n = len(poses)
    cmd = np.empty((n, 2))
    for k in range(n):
        target = poses[rng.integers(n)][:2] if n > 1 else np.zeros(2)
        direction = math.atan2(target[1] - poses[k, 1], target[0] - poses[k, 0])
        cmd[k, 0] = rng.uniform(0.05, 0.5) * math.cos(direction - poses[k, 2])
        cmd[k, 1] = rng.uniform(-4.0, 4.0)
    geometry = [
        RobotGeometry(body_radius_m=r, max_wheel_speed_radps=float(rng.uniform(10.0, 15.0)))
        for r in radii
    ]
    return poses, cmd, geometry, np.array(radii)


def scenes(count, seed):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield dense_scene(rng, int(rng.integers(2, 13)))


def test_in_random_dense_scenes_every_barrier_and_wheel_row_holds():
    changed = 0
    for poses, cmd, geometry, radii in scenes(150, seed=17):
        n = len(poses)
        fixed = [k == n - 1 and n > 3 for k in range(n)]  # one fixed robot in larger scenes
        out, memory, info = filter_step(
            poses, cmd, world=DENSE_WORLD, geometry=geometry, fixed=fixed
        )
        assert not info.failed.any(), info.failure
        # the barriers hold for the commands as the agents drive them (saturated)
        u = [
            np.zeros(2) if fixed[k] else point_velocity(poses[k], executed(out[k], geometry[k]))
            for k in range(n)
        ]
        for i in range(n):
            for j in range(i + 1, n):
                h, dp = pair_h(poses[i], poses[j], radii[i], radii[j])
                assert -pair_rate(dp, u[i], u[j]) <= GAIN * h + TOL * (1 + GAIN * abs(h))
            if fixed[i]:
                assert bits(out[i]) == bits(cmd[i])
                continue
            for h, normal in world_rows(DENSE_WORLD, poses[i], radii[i]):
                assert -normal @ u[i] <= GAIN * h + TOL * (1 + GAIN * abs(h))
            if info.active[i]:
                changed += 1
                assert wheel_limits_hold(cmd[i], out[i], geometry[i])
            else:
                assert bits(out[i]) == bits(cmd[i])
    assert changed > 80  # the scenes are dense: the filter acted a lot


def test_pruning_gives_the_unpruned_answer_on_dense_safe_scenes():
    acted = pruned_something = 0
    for index, (poses, cmd, geometry, _) in enumerate(scenes(300, seed=1717)):
        # every third scene with its first robot fixed (missing: an obstacle at rest)
        fixed = [k == 0 and index % 3 == 0 for k in range(len(poses))]
        pruned, _, info = filter_step(poses, cmd, world=DENSE_WORLD, geometry=geometry, fixed=fixed)
        full, _, info_full = filter_step(
            poses, cmd, world=DENSE_WORLD, geometry=geometry, fixed=fixed, prune=False
        )
        assert not info.failed.any() and not info_full.failed.any()
        np.testing.assert_allclose(pruned, full, rtol=0, atol=1e-9)
        acted += bool(info.active.any())
        pruned_something += info.constraints < info_full.constraints
    assert acted > 100 and pruned_something > 100  # both sides of the comparison exercised


# -- 3. the closed form ----------------------------------------------------------------------------
def test_one_active_wall_gives_the_half_space_projection():
    world = parse_world({"arena": {"bounds": [-1.0, 1.0, -1.0, 1.0]}})
    pose = [0.75, 0.3, 0.4]
    cmd = [0.25, -0.8]
    rows = world_rows(world, pose)
    u_hat = point_velocity(pose, cmd)
    violated = [(h, n) for h, n in rows if -n @ u_hat > GAIN * h]
    assert len(violated) == 1  # exactly one constraint acts
    ((h, normal),) = violated
    expected = project(u_hat, -normal, GAIN * h)
    assert wheel_limits_hold(cmd, twist(pose, expected))  # the projection is admissible
    out, _, info = filter_step([pose], [cmd], world=world)
    np.testing.assert_allclose(point_velocity(pose, out[0]), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[0], twist(pose, expected), rtol=0, atol=1e-10)
    assert info.correction_mps[0] == pytest.approx(np.linalg.norm(expected - u_hat), abs=1e-12)


def test_one_active_pair_gives_the_half_space_projection_of_both_robots():
    poses = [[0.0, 0.1, 0.2], [0.48, 0.0, 2.9]]
    cmd = [[0.2, 0.3], [0.25, -0.2]]
    h, dp = pair_h(*poses)
    u_hat = np.concatenate([point_velocity(poses[k], cmd[k]) for k in range(2)])
    row = np.concatenate([-2 * dp, 2 * dp])
    assert row @ u_hat > GAIN * h
    expected = project(u_hat, row, GAIN * h)
    for k in range(2):
        assert wheel_limits_hold(cmd[k], twist(poses[k], expected[2 * k : 2 * k + 2]))
    out, _, info = filter_step(poses, cmd)
    got = np.concatenate([point_velocity(poses[k], out[k]) for k in range(2)])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    assert row @ got == pytest.approx(GAIN * h, abs=1e-12)


# -- 4. pass-through -------------------------------------------------------------------------------
FAR_WORLD = parse_world(
    {
        "obstacles": [
            {"kind": "circle", "center": [10.0, 10.0], "radius_m": 0.5},
            {"kind": "polygon", "points": [[-10.0, 8.0], [-9.0, 8.0], [-9.5, 9.0]]},
        ],
        "arena": {"bounds": [-20.0, 20.0, -20.0, 20.0]},
    }
)


def test_a_command_far_from_everything_comes_back_bit_for_bit():
    poses = np.array([[0.0, 0.0, 0.3], [5.0, 5.0, -2.0], [-5.0, 3.0, 1.0], [2.0, -6.0, 3.1]])
    # awkward values: a denormal, a negative zero, more digits than a round trip keeps, and a
    # command past the wheels' limits (the filter only bounds what it changes)
    cmd = np.array(
        [
            [0.1 + 0.2, -1e-310],
            [-0.0, 2.0 / 3.0],
            [0.333333333333333314829616256247, -7.0],
            [1.5, 0.0],
        ]
    )
    for world in (None, FAR_WORLD):
        out, memory, info = filter_step(poses, cmd, world=world)
        assert np.array_equal(out, cmd)
        assert bits(out) == bits(cmd)
        assert all(float(a) == float(b) for a, b in zip(out.ravel(), cmd.ravel()))
        assert not info.active.any() and not info.deadlocked.any() and not info.failed.any()
        assert info.correction_mps.tolist() == [0.0] * 4
        assert memory.active_ticks == 0 and memory.ticks == 1
    # as a flat list, too
    out, _, _ = filter_step(poses.ravel().tolist(), cmd.ravel().tolist(), geometry=[EV3] * 4)
    assert bits(out) == bits(cmd)


def test_robots_far_from_a_changed_group_and_a_feasible_close_group_are_untouched():
    poses = np.array(
        [
            [0.0, 0.0, 0.0],  # 0, 1: head-on, changed
            [0.5, 0.0, math.pi],
            [4.0, 0.0, 0.0],  # 2, 3: close (inside each other's reach) but driving apart
            [4.36, 0.0, 0.0],
            [-4.0, 4.0, 1.0],  # 4: alone
        ]
    )
    cmd = np.array([[0.3, 0.0], [0.3, 0.0], [-0.2, 0.1 + 0.2], [0.2, -0.0], [0.123456789, -3.3]])
    h, dp = pair_h(poses[2], poses[3])
    assert (
        0 < h < 0.1
        and -pair_rate(dp, point_velocity(poses[2], cmd[2]), point_velocity(poses[3], cmd[3])) < 0
    )
    out, memory, info = filter_step(poses, cmd, world=FAR_WORLD)
    assert info.active.tolist() == [True, True, False, False, False]
    assert not np.array_equal(out[:2], cmd[:2])
    assert bits(out[2:]) == bits(cmd[2:])


# -- 5. infeasible and failing ---------------------------------------------------------------------
def test_margins_breached_beyond_the_wheels_get_the_gap_holding_command():
    # look-ahead points 0.10 m apart (D = 0.33 m): the barrier asks for 2 m/s of separation
    poses = [[0.0, 0.0, 0.0], [0.18, 0.0, math.pi]]
    cmd = [[0.2, 0.1], [0.2, -0.3]]
    h, dp = pair_h(*poses)
    assert h < 0
    assert -GAIN * h / (2 * np.linalg.norm(dp)) > 2 * RIM_MPS  # the wheels cannot do it
    out, memory, info = filter_step(poses, cmd)
    assert memory.recoveries == 1 and memory.failures == 0
    assert not info.failed.any() and info.active.all()
    u = [point_velocity(poses[k], out[k]) for k in range(2)]
    assert pair_rate(dp, *u) >= -1e-9  # the gap does not close
    # and it is the closest such command: the projection onto dh >= 0
    u_hat = np.concatenate([point_velocity(poses[k], cmd[k]) for k in range(2)])
    expected = project(u_hat, np.concatenate([-2 * dp, 2 * dp]), 0.0)
    np.testing.assert_allclose(np.concatenate(u), expected, atol=1e-9)
    for k in range(2):
        assert wheel_limits_hold(cmd[k], out[k])


def test_a_breached_obstacle_margin_holds_the_gap_without_closing_it():
    world = parse_world({"obstacles": [{"kind": "circle", "center": [0.3, 0.0], "radius_m": 0.1}]})
    pose = [0.0, 0.0, 0.0]  # p 0.26 m from the centre: 0.16 m from the edge, h = -0.03 m
    cmd = [0.3, 1.0]
    ((h, normal),) = world_rows(world, pose)
    assert h < 0
    # reachable: the barrier asks for 0.12 m/s away, the wheels give 0.42 m/s
    out, memory, info = filter_step([pose], [cmd], world=world)
    assert memory.recoveries == 0 and -normal @ point_velocity(pose, out[0]) <= GAIN * h + TOL
    # unreachable: p 0.06 m from the edge, the barrier asks for 0.52 m/s away
    pose = [0.2, 0.0, 0.0]
    ((h, normal),) = world_rows(world, pose)
    out, memory, info = filter_step([pose], [cmd], world=world)
    assert memory.recoveries == 1 and not info.failed.any()
    assert -normal @ point_velocity(pose, out[0]) <= 1e-9


CONVERGING = [  # three robots driving at one point: three violated pair rows, one group
    ([0.05, 0.0, 0.0], [0.3, 0.0]),
    ([0.55, 0.0, math.pi], [0.3, 0.0]),
    ([0.3, 0.42, -math.pi / 2], [0.3, 0.0]),
]


def test_a_failing_solver_brakes_that_group_only_and_counts_it(monkeypatch):
    calls = []

    def failing_solver(*args, **kwargs):
        calls.append(args)
        return None

    monkeypatch.setattr(safety_module, "solve_qp", failing_solver)
    poses = [p for p, _ in CONVERGING] + [[5.0, 0.0, 0.0], [5.5, 0.0, math.pi], [-5.0, -5.0, 1.0]]
    cmd = np.array([c for _, c in CONVERGING] + [[0.3, 0.0], [0.3, 0.0], [0.2, 0.7]])
    ids = ("a1", "a2", "a3", "b1", "b2", "far")
    out, memory, info = filter_step(poses, cmd, ids=ids)
    assert calls  # the seam was reached
    assert info.failed.tolist() == [True, True, True, False, False, False]
    assert out[:3].tolist() == [[0.0, 0.0]] * 3
    assert memory.failures == 1
    assert "a1" in info.failure and "a2" in info.failure and "a3" in info.failure
    assert "b1" not in info.failure and "far" not in info.failure
    assert bits(out[5]) == bits(cmd[5]) and not info.active[5]
    # the head-on pair b1, b2 has one active row: the closed form, no solver needed
    alone, _, info_alone = filter_step(poses[3:5], cmd[3:5])
    assert bits(out[3:5]) == bits(alone) and info.active[3:5].all()
    # and the next step counts again, still no exception
    filt = SafetyFilter(SETTINGS, None, ids)
    _, memory, _ = filt.step(memory, np.array(poses), cmd, [EV3] * 6)
    assert memory.failures == 2


def test_without_the_failing_solver_the_converging_group_is_solved():
    poses = [p for p, _ in CONVERGING]
    cmd = [c for _, c in CONVERGING]
    out, memory, info = filter_step(poses, cmd)
    assert not info.failed.any() and memory.failures == 0 and info.active.any()
    u = [point_velocity(poses[k], out[k]) for k in range(3)]
    for i in range(3):
        for j in range(i + 1, 3):
            h, dp = pair_h(poses[i], poses[j])
            assert -pair_rate(dp, u[i], u[j]) <= GAIN * h + TOL


# -- 6. deadlock -----------------------------------------------------------------------------------
def unicycle_advance(poses, cmd, dt_s):
    """Exact ideal-unicycle motion of every robot under a held twist for ``dt_s``."""
    out = poses.copy()
    for k, (v, w) in enumerate(cmd):
        x, y, theta = poses[k]
        if abs(w) < 1e-12:
            out[k] = [x + v * dt_s * math.cos(theta), y + v * dt_s * math.sin(theta), theta]
        else:
            t2 = theta + w * dt_s
            out[k] = [
                x + v / w * (math.sin(t2) - math.sin(theta)),
                y - v / w * (math.cos(t2) - math.cos(theta)),
                t2,
            ]
    return out


def go_to_goals(poses, goals, world=None, duration_s=40.0, speed_mps=0.2):
    """Ideal unicycles in closed loop: each look-ahead point driven straight at its goal
    (at most ``speed_mps``), through the filter every 25 ms, integrated exactly in 5 ms
    steps.  Returns ``(reached_at_s or None, memory, closest body gap, closest obstacle
    gap)``, m, over every integration step."""
    poses = np.array(poses, dtype=float)
    goals = np.array(goals, dtype=float)
    n = len(poses)
    filt = SafetyFilter(SETTINGS, world)
    memory = filt.initial_memory()
    period_s, substeps = 0.025, 5
    closest = closest_obstacle = math.inf
    for tick in range(int(duration_s / period_s)):
        p = np.array([point(pose) for pose in poses])
        if np.all(np.linalg.norm(goals - p, axis=1) < 0.02):
            return tick * period_s, memory, closest, closest_obstacle
        cmd = []
        for k in range(n):
            u = goals[k] - p[k]
            u = u * min(1.0, speed_mps / max(np.linalg.norm(u), 1e-12))
            cmd.append(twist(poses[k], u))
        out, memory, info = filt.step(memory, poses, np.array(cmd), [EV3] * n)
        assert not info.failed.any(), info.failure
        for _ in range(substeps):
            poses = unicycle_advance(poses, out, period_s / substeps)
            for i in range(n):
                for j in range(i + 1, n):
                    gap = float(np.linalg.norm(poses[i, :2] - poses[j, :2])) - 2 * EV3.body_radius_m
                    closest = min(closest, gap)
            if world is not None:
                gaps = obstacle_gaps(world, poses[:, :2], [EV3.body_radius_m] * n)
                closest_obstacle = min(closest_obstacle, float(gaps.min()))
    return None, memory, closest, closest_obstacle


def test_two_robots_exactly_head_on_resolve_their_deadlock_and_reach_their_goals():
    # swap places along one line: without a tie-break both stop nose to nose for ever
    reached_at, memory, closest, _ = go_to_goals(
        [[-1.0, 0.0, 0.0], [1.0, 0.0, math.pi]], [[1.0, 0.0], [-1.0, 0.0]]
    )
    assert reached_at is not None, "the robots never reached their goals (deadlock)"
    assert memory.deadlocks >= 1
    assert closest > 0.0  # never touching


def test_four_robots_swapping_antipodal_places_resolve_a_four_way_deadlock():
    angles = [k * math.pi / 2 for k in range(4)]
    poses = [[math.cos(a), math.sin(a), a + math.pi] for a in angles]
    goals = [[-math.cos(a), -math.sin(a)] for a in angles]
    reached_at, memory, closest, _ = go_to_goals(poses, goals)
    assert reached_at is not None, "the robots never reached their goals (deadlock)"
    assert memory.deadlocks >= 1 and closest > 0.0


# Found by these tests and fixed: robots that start inside each other's reach (look-ahead
# discs plus margin overlapping, h < 0) with their bodies apart drive through each other:
# the recovery only asks that the look-ahead points do not close (dh >= 0), and with |dp|
# below r_i + r_j + 2 l that does not keep the bodies apart; nose to nose 1 cm apart,
# ideal unicycles swap places overlapping by 8 cm (5 cm apart: by 4 cm)


@pytest.mark.parametrize("body_gap_m", [0.01, 0.05])
def test_robots_starting_inside_each_others_reach_never_touch(body_gap_m):
    d = 2 * EV3.body_radius_m + body_gap_m
    reached_at, memory, closest, _ = go_to_goals(
        [[0.0, 0.0, 0.0], [d, 0.0, math.pi]], [[d + L, 0.0], [-L, 0.0]], duration_s=20.0
    )
    assert memory.recoveries > 0  # (the premise: the margins start breached)
    assert closest >= 0.0


@pytest.mark.parametrize(
    "obstacle",
    [
        {"kind": "circle", "center": [0.0, 0.0], "radius_m": 0.2},
        {"kind": "polygon", "points": [[-0.2, -0.2], [0.2, -0.2], [0.2, 0.2], [-0.2, 0.2]]},
    ],
    ids=["circle", "square"],
)
def test_a_robot_blocked_exactly_by_an_obstacle_goes_round_it(obstacle):
    world = parse_world({"obstacles": [obstacle]})
    reached_at, memory, _, clearance = go_to_goals([[-1.0, 0.0, 0.0]], [[1.0, 0.0]], world=world)
    assert reached_at is not None, "the robot never got round the obstacle"
    assert memory.deadlocks >= 1 and clearance > 0.0


# -- 7. separating_command -------------------------------------------------------------------------
def cross(a, b):
    return float(a[0] * b[1] - a[1] * b[0])


def area(points):
    (x1, y1), (x2, y2), (x3, y3) = points
    return 0.5 * ((x2 - x1) * (y3 - y1) - (x3 - x1) * (y2 - y1))


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 8])
def test_coincident_robots_each_get_the_separating_speed_in_distinct_directions(n):
    poses = np.array([[0.4, -0.2, 0.7]] * n)
    cmd = separating_command(poses, 0.1, L)
    u = [point_velocity(poses[k], cmd[k]) for k in range(n)]
    for k in range(n):
        assert np.linalg.norm(u[k]) == pytest.approx(0.1, abs=1e-12)
    for i in range(n):
        for j in range(i + 1, n):
            assert np.linalg.norm(u[i] - u[j]) > 0.02  # distinct velocities: they part at once


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 8])
def test_coincident_robots_part_in_closed_loop(n):
    poses = np.array([[0.4, -0.2, 0.7]] * n)
    # closed loop for a second at 40 Hz: every pair ends apart (each point moved 0.1 m)
    for _ in range(40):
        poses = unicycle_advance(poses, separating_command(poses, 0.1, L), 0.025)
    p = [point(pose) for pose in poses]
    assert min(np.linalg.norm(p[i] - p[j]) for i in range(n) for j in range(i + 1, n)) > 0.02


def test_a_collinear_triangle_moves_out_of_collinearity_and_apart():
    poses = np.array([[0.0, 0.0, 0.3], [0.5, 0.0, 0.3], [1.0, 0.0, 0.3]])
    three = make_cluster_for("three", 3)
    assert three.is_singular(poses.ravel())
    cmd = separating_command(poses, 0.1, L)
    p = [point(pose) for pose in poses]
    u = [point_velocity(poses[k], cmd[k]) for k in range(3)]
    d_area = 0.5 * (cross(u[1] - u[0], p[2] - p[0]) + cross(p[1] - p[0], u[2] - u[0]))
    assert abs(d_area) > 1e-3  # the triangle opens at once
    for i in range(3):
        for j in range(i + 1, 3):
            assert pair_rate(p[i] - p[j], u[i], u[j]) >= -1e-12  # nobody closes in
    for _ in range(20):
        poses = unicycle_advance(poses, separating_command(poses, 0.1, L), 0.025)
    assert abs(area([pose[:2] for pose in poses])) > 0.01
    assert not three.is_singular(poses.ravel())


def test_a_separating_command_through_the_filter_stays_safe():
    poses = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.6, 0.0, 0.0]])
    out, memory, info = filter_step(poses, separating_command(poses, 0.1, L))
    assert not info.failed.any()
    u = [point_velocity(poses[k], out[k]) for k in range(3)]
    for i in range(3):
        for j in range(i + 1, 3):
            h, dp = pair_h(poses[i], poses[j])
            assert -pair_rate(dp, u[i], u[j]) <= GAIN * h + TOL


# Found by these tests and fixed: two robots whose look-ahead points coincide (same pose)
# make the closed form divide by |row|^2 = 0 (coordinator/safety.py, 'candidate = target -
# residual / float(row @ row) * row'): a RuntimeWarning 'divide by zero' on every such
# step, an exception where warnings are errors (the test suite's filterwarnings = error);
# the answer itself falls through to the recovery and is right


def test_coincident_robots_through_the_filter_get_their_separating_command():
    # the runtime's escape from a singular configuration: separating_command, then the filter
    poses = np.array([[0.2, 0.1, 0.5], [0.2, 0.1, 0.5]])
    cmd = separating_command(poses, 0.1, L)
    out, memory, info = filter_step(poses, cmd)
    assert not info.failed.any() and memory.failures == 0 and memory.recoveries == 1
    u = [point_velocity(poses[k], out[k]) for k in range(2)]
    assert np.linalg.norm(u[0] - u[1]) > 0.1  # they part


def test_the_empty_world_and_the_default_world_are_the_same():
    poses = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, math.pi]])
    cmd = np.array([[0.3, 0.0], [0.3, 0.0]])
    a, _, _ = filter_step(poses, cmd, world=None)
    b, _, _ = filter_step(poses, cmd, world=World())
    assert bits(a) == bits(b)
