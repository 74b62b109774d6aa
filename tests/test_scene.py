"""clusterspace/scene.py: the Foxglove scene and transforms of a cluster.

Every message is encoded by the foxglove-sdk (its protobuf encoding) and decoded back by
the ``protobuf`` package against the schema the SDK advertises (a FileDescriptorSet), so
what is checked is what Foxglove would read, not the SDK objects' own view of themselves.
"""

import math

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from clusterspace import scene
from coordinator.cluster import NRobotCluster, ThreeRobotCluster, TwoRobotCluster
from coordinator.world import parse_world
from protocol.messages import State, Status

TOL = 1e-9


def decode(msg):
    """``msg`` (a foxglove.messages object) encoded by the SDK and decoded by protobuf
    with the schema the SDK gives for its class."""
    schema = type(msg).get_schema()
    assert schema.encoding == "protobuf"
    files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return cls.FromString(msg.encode())


def yaw(q):
    """The rotation about z of a decoded quaternion (checks it is one), rad."""
    assert abs(q.x) < TOL and abs(q.y) < TOL
    assert abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1.0) < TOL
    return math.atan2(2.0 * q.w * q.z, 1.0 - 2.0 * q.z * q.z)


def angle_diff(a, b):
    return abs(math.remainder(a - b, 2.0 * math.pi))


def state(rid, pose, flags=()):
    return State(rid, 1, 1.0, list(pose), [0.0, 0.0], [0.0, 0.0], -1, list(flags))


def status(robots, mode="running", names=None, cluster=None, reference=None):
    names = names or ["x_c", "y_c", "Q_c", "d_c"]
    cluster = cluster or [0.0] * len(names)
    reference = reference or [0.0] * len(names)
    return Status("coord", 7, 3.0, mode, names, cluster, reference, [0.0] * len(names), robots)


def entities(update):
    """Decoded entities of a scene update by id."""
    decoded = decode(update)
    out = {e.id: e for e in decoded.entities}
    assert len(out) == len(decoded.entities), "entity ids are unique"
    return out


def meta(entity):
    return {kv.key: kv.value for kv in entity.metadata}


def rgba(color):
    return (color.r, color.g, color.b, color.a)


def test_the_schemas_are_foxgloves_own_in_protobuf():
    import foxglove.messages as fm

    assert fm.SceneUpdate.get_schema().name == "foxglove.SceneUpdate"
    assert fm.FrameTransforms.get_schema().name == "foxglove.FrameTransforms"
    update = scene.scene_update(1.0, {}, None, None)
    assert type(update) is fm.SceneUpdate
    assert type(scene.frame_transforms(1.0, {}, None)) is fm.FrameTransforms


def test_timestamps_are_seconds_and_nanoseconds():
    t = scene.timestamp(12.5)
    assert (t.sec, t.nsec) == (12, 500_000_000)
    t = scene.timestamp(3.9999999999)  # rounds up to the next second, not nsec = 1e9
    assert (t.sec, t.nsec) == (4, 0)
    t = scene.timestamp(0.000000123)
    assert (t.sec, t.nsec) == (0, 123)
    for bad in (-0.1, math.inf, math.nan):
        with pytest.raises(ValueError, match="t_s"):
            scene.timestamp(bad)
    decoded = decode(scene.scene_update(7.25, {"r1": state("r1", (0, 0, 0))}, None, None))
    assert (decoded.entities[0].timestamp.seconds, decoded.entities[0].timestamp.nanos) == (
        7,
        250_000_000,
    )
    assert decoded.deletions[0].type == 1  # ALL: the update is the whole scene
    assert decoded.deletions[0].timestamp.seconds == 7


ROBOT_POSES = {
    "r1": (0.5, -0.25, 0.3),
    "r2": (-1.2, 2.0, -2.9),
    "r3": (0.0, 0.7, math.pi),
    "r4": (3.0, 1.0, -1.0),
    "r5": (1.5, 1.5, 2.0),
}


def mixed_status():
    """r1 ok (its pose from a state), r2 watchdog, r3 fault, r4 missing (no token), r5
    present but stale; r6 listed but with no pose yet."""
    return status(
        {
            "r1": {"ok": True, "present": True, "flags": [], "fault": ""},
            "r2": {"ok": False, "present": True, "flags": ["watchdog"], "pose": [-1.2, 2.0, -2.9]},
            "r3": {"ok": True, "present": True, "fault": "loss=0.3", "pose": [0.0, 0.7, math.pi]},
            "r4": {"ok": False, "present": False, "flags": [], "pose": [3.0, 1.0, -1.0]},
            "r5": {"ok": False, "present": True, "flags": [], "pose": [1.5, 1.5, 2.0]},
            "r6": {"ok": False, "present": True},
        }
    )


def test_one_entity_per_robot_at_its_pose_coloured_by_its_condition():
    robots = {"r1": state("r1", ROBOT_POSES["r1"]), "r7": None}
    found = entities(scene.scene_update(3.0, robots, mixed_status(), None))
    drawn = {eid: e for eid, e in found.items() if meta(e)["kind"] == "robot"}
    # r6 (no pose in its entry, no state) and r7 (a state slot, but no state) are not drawn
    assert set(drawn) == set(ROBOT_POSES)
    expected = {"r1": "ok", "r2": "watchdog", "r3": "fault", "r4": "missing", "r5": "missing"}
    for rid, entity in drawn.items():
        x, y, theta = ROBOT_POSES[rid]
        assert entity.frame_id == "world"
        (body,) = entity.cylinders
        (arrow,) = entity.arrows
        for primitive in (body, arrow):
            assert abs(primitive.pose.position.x - x) < TOL
            assert abs(primitive.pose.position.y - y) < TOL
            assert angle_diff(yaw(primitive.pose.orientation), theta) < TOL
        assert abs(body.size.x - 2 * scene.DEFAULT_BODY_RADIUS_M) < TOL
        assert meta(entity)["condition"] == expected[rid]
        assert rgba(body.color) == pytest.approx(scene.COLORS[expected[rid]], abs=TOL)
    assert len({rgba(drawn[r].cylinders[0].color) for r in ("r1", "r2", "r3", "r4")}) == 4


def test_the_state_pose_wins_over_the_status_entry_and_body_radius_is_per_robot():
    st = status({"r1": {"ok": True, "present": True, "pose": [9.0, 9.0, 0.0]}})
    robots = {"r1": state("r1", (1.0, 2.0, 0.5))}
    found = entities(scene.scene_update(3.0, robots, st, None, body_radius_m={"r1": 0.07}))
    body = found["r1"].cylinders[0]
    assert (body.pose.position.x, body.pose.position.y) == (1.0, 2.0)
    assert abs(body.size.x - 0.14) < TOL and abs(body.size.y - 0.14) < TOL


def test_odd_status_values_are_shown_not_fatal():
    # a status entry's list may hold any scalar (docs/protocol.md): shown as text
    st = status({"r1": {"ok": True, "present": True, "pose": [0, 0, 0], "flags": [1, None]}})
    found = entities(scene.scene_update(1.0, {}, st, None))
    assert meta(found["r1"])["flags"] == "1,None"
    assert meta(found["r1"])["condition"] == "ok"


def test_without_a_status_a_robot_is_judged_by_its_own_flags():
    robots = {
        "a": state("a", (0, 0, 0)),
        "b": state("b", (1, 0, 0), ["watchdog"]),
        "c": state("c", (2, 0, 0), ["fault", "watchdog"]),
    }
    found = entities(scene.scene_update(1.0, robots, None, None))
    assert {k: meta(found[k])["condition"] for k in robots} == {
        "a": "ok",
        "b": "watchdog",
        "c": "fault",
    }


def test_robot_condition_precedence():
    assert scene.robot_condition({"present": False, "flags": ["fault"]}) == "missing"
    assert scene.robot_condition({"present": True, "ok": False, "flags": ["watchdog"]}) == (
        "watchdog"
    )
    assert scene.robot_condition({"present": True, "ok": True, "fault": "x=1"}) == "fault"
    # the entry's flags are taken over the state's
    assert scene.robot_condition({"ok": True, "flags": []}, state("a", (0, 0, 0), ["fault"])) == (
        "ok"
    )
    assert scene.robot_condition({"ok": True}, state("a", (0, 0, 0), ["watchdog"])) == "watchdog"


def test_robots_without_a_pose_are_left_out_of_the_scene_and_the_transforms():
    st = status({"r1": {"ok": True, "present": True}, "r2": {"pose": [0.5, 0.5, 0.0]}})
    found = entities(scene.scene_update(1.0, {"r3": None}, st, None))
    assert [eid for eid in found if meta(found[eid])["kind"] == "robot"] == ["r2"]
    tf = decode(scene.frame_transforms(1.0, {"r3": None}, st))
    assert [t.child_frame_id for t in tf.transforms if t.child_frame_id != "cluster"] == ["r2"]
    # a malformed status pose is no pose
    st = status({"r1": {"pose": [0.5, 0.5]}, "r2": {"pose": [0.5, "x", 0.0]}})
    assert scene.robot_poses({}, st) == {}


def test_the_transforms_put_each_robot_and_the_cluster_in_the_world():
    st = status(
        {"r1": {"pose": [0.2, 0.3, 1.0]}},
        cluster=[0.4, -0.6, 2.5, 0.3],
        reference=[9.0, 9.0, 0.0, 0.3],
    )
    robots = {"r2": state("r2", (-1.0, 0.5, -0.4))}
    tf = decode(scene.frame_transforms(4.5, robots, st))
    by_child = {t.child_frame_id: t for t in tf.transforms}
    assert set(by_child) == {"r1", "r2", "cluster"}
    for child, (x, y, theta) in {
        "r1": (0.2, 0.3, 1.0),
        "r2": (-1.0, 0.5, -0.4),
        "cluster": (0.4, -0.6, 2.5),  # the measured cluster, not the reference
    }.items():
        t = by_child[child]
        assert t.parent_frame_id == "world"
        assert abs(t.translation.x - x) < TOL and abs(t.translation.y - y) < TOL
        assert t.translation.z == 0.0
        assert angle_diff(yaw(t.rotation), theta) < TOL
        assert (t.timestamp.seconds, t.timestamp.nanos) == (4, 500_000_000)


@pytest.mark.parametrize("mode", ["waiting", "stopped", "singular"])
def test_no_cluster_frame_when_the_coordinator_computed_no_cluster(mode):
    st = status({}, mode=mode, cluster=[0.4, -0.6, 2.5, 0.3])
    tf = decode(scene.frame_transforms(1.0, {}, st))
    assert [t.child_frame_id for t in tf.transforms] == []
    running = decode(scene.frame_transforms(1.0, {}, st._replace(mode="running")))
    assert [t.child_frame_id for t in running.transforms] == ["cluster"]


def test_the_trail_holds_the_last_20_s():
    trails = scene.Trails()
    assert trails.window_s == 20.0
    for k in range(601):  # 60 s at 10 Hz
        t = k / 10.0
        trails.add(t, "r1", (0.01 * k, 0.0, 0.0))
    points = trails.points("r1")
    assert len(points) == 201  # 40.0 s .. 60.0 s, both ends
    assert points[0][0] == 40.0 and points[-1][0] == 60.0
    found = entities(scene.scene_update(60.0, {}, None, trails))
    (line,) = found["trail/r1"].lines
    assert line.type == 0  # LINE_STRIP
    assert len(line.points) == 201
    assert abs(line.points[0].x - 4.0) < TOL and abs(line.points[-1].x - 6.0) < TOL
    # drawn at a later time, the window is that time's
    later = entities(scene.scene_update(70.0, {}, None, trails))
    assert len(later["trail/r1"].lines[0].points) == 101


def test_the_trail_is_bounded_and_restarts_when_time_goes_back():
    trails = scene.Trails(max_points=50, interval_s=0.0)
    for k in range(200):
        trails.add(k / 1000.0, "r1", (k, 0.0, 0.0))
    assert len(trails.points("r1")) == 50
    assert trails.points("r1")[0][1] == 150.0
    trails.add(0.0, "r1", (0.0, 0.0, 0.0))  # a replay from the start
    assert trails.points("r1") == [(0.0, 0.0, 0.0, 0.0)]
    found = entities(scene.scene_update(0.0, {}, None, trails))
    assert "trail/r1" not in found  # one point is no path
    with pytest.raises(ValueError, match="pose"):
        trails.add(1.0, "r1", (0.0, math.nan, 0.0))
    with pytest.raises(ValueError, match="window_s"):
        scene.Trails(window_s=0.0)


def test_the_trail_keeps_one_pose_per_interval_and_the_newest():
    trails = scene.Trails()
    assert trails.interval_s == 0.1
    for k in range(2401):  # 60 s at 40 Hz
        trails.add(k / 40.0, "r1", (0.001 * k, 0.0, 0.0))
    points = trails.points("r1")
    assert points[-1] == (60.0, 2.4, 0.0, 0.0)  # the head of the path is the robot
    assert points[0][0] >= 40.0
    gaps = [b[0] - a[0] for a, b in zip(points[:-2], points[1:-1])]
    assert min(gaps) >= 0.1 - 1e-9 and max(gaps) <= 0.125 + 1e-9
    assert len(points) <= 20 / 0.1 + 2
    with pytest.raises(ValueError, match="interval_s"):
        scene.Trails(interval_s=-1.0)


def robots_at(cluster, r):
    """Forward map of decoded target places (headings 0) -> pose/shape values."""
    return cluster.forward_values(list(r))[: cluster.n_pose]


@pytest.mark.parametrize(
    "cluster,reference",
    [
        (TwoRobotCluster(), [0.3, -0.2, 0.8, 0.25]),
        (ThreeRobotCluster(), [1.0, 0.5, -0.4, 0.9, 0.6, 0.7]),
        (NRobotCluster(4), [0.2, 0.1, 1.3, -0.3, 0.2, -0.2, -0.4, 0.1]),
    ],
    ids=["two", "three", "n4"],
)
def test_the_reference_and_each_robots_target_place(cluster, reference):
    names = list(cluster.names[: cluster.n_pose])
    ids = ["r%d" % (k + 1) for k in range(cluster.n_robots)]
    st = status(
        {rid: {"ok": True, "present": True} for rid in ids}, names=names, reference=reference
    )
    found = entities(scene.scene_update(2.0, {}, st, None))
    centre = found["reference/cluster"]
    assert abs(centre.spheres[0].pose.position.x - reference[0]) < TOL
    assert abs(centre.spheres[0].pose.position.y - reference[1]) < TOL
    assert angle_diff(yaw(centre.arrows[0].pose.orientation), reference[2]) < TOL
    r = []
    for rid in ids:
        target = found["target/" + rid]
        (ring,) = target.lines
        assert ring.type == 1  # LINE_LOOP
        xs = [p.x for p in ring.points]
        ys = [p.y for p in ring.points]
        x, y = float(meta(target)["x_m"]), float(meta(target)["y_m"])
        assert abs((max(xs) + min(xs)) / 2 - x) < 1e-6 and abs((max(ys) + min(ys)) / 2 - y) < 1e-6
        r += [x, y, 0.0]
    # the places are where the robots must be for the cluster to be at its reference
    values = robots_at(cluster, r)
    for got, want, is_angle in zip(values, reference, cluster.angle_mask):
        assert (angle_diff(got, want) if is_angle else abs(got - want)) < 1e-9


def test_targets_follow_the_members_and_are_left_out_when_unknown():
    names = list(TwoRobotCluster.names[:4])
    ref = [0.0, 0.0, 0.0, 0.5]
    st = status(
        {"a": {"member": False}, "b": {}, "c": {"member": True}}, names=names, reference=ref
    )
    targets = scene.formation_targets(st)
    assert set(targets) == {"b", "c"}
    swapped = scene.formation_targets(st, members=["c", "b"])
    assert swapped["c"] == pytest.approx(targets["b"]) and swapped["b"] == pytest.approx(
        targets["c"]
    )
    assert scene.formation_targets(st._replace(names=["x_c", "y_c", "Q_c", "d_x"])) == {}
    assert scene.formation_targets(st._replace(mode="waiting")) == {}
    assert scene.formation_targets(st, members=["a", "b", "c"]) == {}  # 3 robots, kind two
    assert scene.formation_targets(st._replace(reference=[0.0, 0.0, 0.0, 0.0])) == {}  # singular
    big = st._replace(robots=dict(st.robots, _cluster={"robots": 300}))
    assert scene.formation_targets(big) == {}
    found = entities(scene.scene_update(1.0, {}, st._replace(mode="waiting"), None))
    assert not [eid for eid in found if eid.startswith(("target/", "reference/"))]


def test_ground_truth_is_a_second_faint_set():
    st = status(
        {"r1": {"ok": True, "present": True, "pose": [1.0, 1.0, 0.0], "truth": [1.1, 0.9, 0.2]}}
    )
    truths = {"r2": state("r2", (-0.5, 0.4, 1.5))}
    found = entities(
        scene.scene_update(1.0, {"r2": state("r2", (-0.4, 0.4, 1.5))}, st, None, truths=truths)
    )
    for rid, (x, y, theta) in {"r1": (1.1, 0.9, 0.2), "r2": (-0.5, 0.4, 1.5)}.items():
        body = found["truth/" + rid].cylinders[0]
        assert abs(body.pose.position.x - x) < TOL and abs(body.pose.position.y - y) < TOL
        assert angle_diff(yaw(body.pose.orientation), theta) < TOL
        assert abs(body.color.a - scene.TRUTH_ALPHA) < TOL
        assert body.color.a < found[rid].cylinders[0].color.a
        assert meta(found["truth/" + rid])["kind"] == "truth"


def test_obstacles_and_the_arena_of_a_world():
    world = parse_world(
        {
            "obstacles": [
                {"kind": "circle", "center": [0.55, 1.2], "radius_m": 0.12},
                {"kind": "polygon", "points": [[1.0, 0.0], [1.4, 0.0], [1.4, 0.3], [1.0, 0.3]]},
            ],
            "arena": {"bounds": [-1.5, 2.0, -0.5, 3.5]},
        }
    )
    found = entities(scene.scene_update(1.0, {}, None, None, world))
    circle = found["obstacle/obstacles[0]"].cylinders[0]
    assert (circle.pose.position.x, circle.pose.position.y) == (0.55, 1.2)
    assert abs(circle.size.x - 0.24) < TOL and abs(circle.size.y - 0.24) < TOL
    polygon = found["obstacle/obstacles[1]"]
    assert len(polygon.triangles[0].points) == 6  # a fan of 2 triangles
    assert [(p.x, p.y) for p in polygon.lines[0].points] == [
        (1.0, 0.0),
        (1.4, 0.0),
        (1.4, 0.3),
        (1.0, 0.3),
    ]
    arena = found["world/arena"].lines[0]
    assert arena.type == 1
    assert sorted((p.x, p.y) for p in arena.points) == sorted(
        [(-1.5, -0.5), (2.0, -0.5), (2.0, 3.5), (-1.5, 3.5)]
    )
    assert not [eid for eid in entities(scene.scene_update(1.0, {}, None, None)) if "/" in eid]


def test_no_entity_id_can_clash_with_a_robot_id():
    world = parse_world({"arena": {"bounds": [-1, 1, -1, 1]}})
    trails = scene.Trails()
    trails.add(0.0, "arena", (0, 0, 0))
    trails.add(1.0, "arena", (0.1, 0, 0))
    st = status(
        {"arena": {"ok": True, "present": True, "truth": [0, 0, 0]}, "reference": {}},
        reference=[0.0, 0.0, 0.0, 0.3],
    )
    found = entities(
        scene.scene_update(1.0, {"arena": state("arena", (0, 0, 0))}, st, trails, world)
    )
    robot_ids = {eid for eid, e in found.items() if meta(e)["kind"] == "robot"}
    assert robot_ids == {"arena"}
    assert all("/" in eid for eid in set(found) - robot_ids)


def test_the_messages_go_into_mcap_with_the_sdks_schema_and_read_back(tmp_path):
    """What a recording needs (the mcap library, as protocol/recording.py writes): the
    schema name, encoding and FileDescriptorSet from the SDK, the message bytes from
    ``encode()``; read back with the mcap reader and decoded with protobuf."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    st = status({"r1": {"ok": True, "present": True, "pose": [0.25, -0.5, 1.25]}})
    messages = {
        "/scene": scene.scene_update(2.5, {}, st, None),
        "/tf": scene.frame_transforms(2.5, {}, st),
    }
    path = tmp_path / "scene.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        for topic, msg in messages.items():
            schema = type(msg).get_schema()
            schema_id = writer.register_schema(
                name=schema.name, encoding=schema.encoding, data=schema.data
            )
            channel_id = writer.register_channel(
                topic=topic, message_encoding="protobuf", schema_id=schema_id
            )
            writer.add_message(
                channel_id=channel_id, log_time=2_500_000_000, data=msg.encode(), publish_time=0
            )
        writer.finish()
    with open(path, "rb") as stream:
        read = {
            channel.topic: (schema, channel, message)
            for schema, channel, message in make_reader(stream).iter_messages()
        }
    assert {t: (s.name, s.encoding, c.message_encoding) for t, (s, c, _) in read.items()} == {
        "/scene": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
        "/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf"),
    }
    decoded = {}
    for topic, (schema, _, message) in read.items():  # with the schema the file holds
        pool = descriptor_pool.DescriptorPool()
        for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
            pool.Add(f)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
        decoded[topic] = cls.FromString(message.data)
    robot = {e.id: e for e in decoded["/scene"].entities}["r1"]
    assert robot.cylinders[0].pose.position.x == 0.25
    assert angle_diff(yaw(robot.cylinders[0].pose.orientation), 1.25) < TOL
    assert [t.child_frame_id for t in decoded["/tf"].transforms] == ["r1", "cluster"]
