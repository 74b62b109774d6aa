"""coordinator/formation.py: the quintic, transitions on the reference (values, rates,
accelerations), the fast path of an unchanged formation, [[schedule]] parsing and its
refusals, rebasing onto another cluster, re-spacing, slot assignment, re-form planning,
change checks and gain resizing."""

import itertools
import math

import numpy as np
import pytest

from coordinator.cluster import make_cluster_for
from coordinator.formation import (
    SCHEDULE_SCHEMA,
    FormationError,
    FormationReference,
    ScheduledChange,
    Transition,
    assign_slots,
    body_points,
    check_change,
    parse_schedule,
    plan_reform,
    quintic,
    resize_gains,
    respace,
    settable_names,
)
from coordinator.reference import (
    CircleReference,
    ConstantReference,
    LineReference,
    SinusoidReference,
)
from protocol.errors import ConfigError

TWO = make_cluster_for("two", 2)
THREE = make_cluster_for("three", 3)


def line(shape=(0.25,), heading=math.pi / 2):
    return LineReference(
        origin_m=(0.3, 0.0), velocity_mps=(0.0, 0.1), heading_rad=heading, shape=shape
    )


def sinusoid(shape=(0.25,)):
    return SinusoidReference.thesis_smc(shape=shape)


def central(fun, t, h=1e-5):
    return (fun(t + h) - fun(t - h)) / (2.0 * h)


def s_of(t, start_s, over_s):
    """The quintic's s at reference time t, written out (not through quintic())."""
    tau = min(max((t - start_s) / over_s, 0.0), 1.0)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


# -- quintic --------------------------------------------------------------------------------
def test_quintic_values_and_clamping():
    assert quintic(0.0) == (0.0, 0.0, 0.0)
    assert quintic(1.0) == (1.0, 0.0, 0.0)
    assert quintic(-3.0) == (0.0, 0.0, 0.0)
    assert quintic(7.0) == (1.0, 0.0, 0.0)
    s, ds, dds = quintic(0.5)
    assert s == pytest.approx(0.5, abs=1e-15)
    assert ds == pytest.approx(1.875, abs=1e-15)  # the peak rate
    assert dds == pytest.approx(0.0, abs=1e-15)
    for tau in np.linspace(0.0, 1.0, 101):
        assert quintic(tau)[0] == pytest.approx(10 * tau**3 - 15 * tau**4 + 6 * tau**5, abs=1e-14)
        assert 0.0 <= quintic(tau)[1] <= 1.875 + 1e-15


@pytest.mark.parametrize("tau", [0.01, 0.2, 0.37, 0.5, 0.81, 0.99])
def test_quintic_derivatives_match_finite_differences(tau):
    _, ds, dds = quintic(tau)
    assert ds == pytest.approx(central(lambda x: quintic(x)[0], tau), abs=1e-8)
    assert dds == pytest.approx(central(lambda x: quintic(x)[1], tau), abs=1e-7)


def test_quintic_rate_and_acceleration_vanish_at_both_ends():
    for tau in (0.0, 1.0):
        assert quintic(tau)[1:] == (0.0, 0.0)
    for tau in (1e-6, 1.0 - 1e-6):  # and tend to zero continuously
        _, ds, dds = quintic(tau)
        assert abs(ds) < 1e-9 and abs(dds) < 1e-3


# -- Transition -----------------------------------------------------------------------------
def test_transition_offset_follows_the_quintic():
    tr = Transition(2.0, 4.0, [0.0, 0.0, 0.0, 0.1], [0.0, 0.0, 0.5, 0.3])
    assert tr.end_s == 6.0
    for t in np.linspace(0.0, 8.0, 81):
        value, rate, accel = tr.offset(t)
        s = s_of(t, 2.0, 4.0)
        np.testing.assert_allclose(value, [0.0, 0.0, 0.5 * s, 0.1 + 0.2 * s], atol=1e-12)
        if 2.0 < t < 6.0:
            np.testing.assert_allclose(rate, central(lambda x: tr.offset(x)[0], t), atol=1e-8)
            np.testing.assert_allclose(accel, central(lambda x: tr.offset(x)[1], t), atol=1e-7)
    for t in (0.0, 2.0, 6.0, 9.0):
        _, rate, accel = tr.offset(t)
        assert not rate.any() and not accel.any()
    np.testing.assert_array_equal(tr.offset(1.0)[0], tr.start)
    np.testing.assert_array_equal(tr.offset(6.0)[0], tr.end)


def test_transition_refuses_bad_values():
    with pytest.raises(FormationError, match="duration_s must be > 0"):
        Transition(0.0, 0.0, [0.0], [1.0])
    with pytest.raises(FormationError, match="end must have 2 values"):
        Transition(0.0, 1.0, [0.0, 0.0], [1.0])
    with pytest.raises(FormationError, match="start must be finite"):
        Transition(0.0, 1.0, [math.nan], [1.0])
    with pytest.raises(FormationError, match="start_s must be finite"):
        Transition(math.inf, 1.0, [0.0], [1.0])
    tr = Transition(0.0, 1.0, [0.0], [1.0])
    with pytest.raises(ValueError):
        tr.end[0] = 2.0  # read-only


# -- FormationReference: the fast path -----------------------------------------------------
@pytest.mark.parametrize(
    "base, cluster",
    [
        (line(), TWO),
        (sinusoid(), TWO),
        (ConstantReference((0.1, -0.2, 3.0, 0.3)), TWO),
        (
            CircleReference(
                center_m=(0.0, 0.0), radius_m=1.0, angular_rate_radps=0.2, shape=(1.0, 0.4, 0.4)
            ),
            THREE,
        ),
    ],
)
def test_unchanged_formation_is_bit_identical_to_its_base(base, cluster):
    ref = FormationReference(base, cluster)
    assert ref.n_pose == base.n_pose and ref.names == cluster.names[: cluster.n_pose]
    for t in np.linspace(0.0, 40.0, 97):
        for ours, theirs in zip(ref.evaluate(t), base.evaluate(t)):
            assert ours.dtype == theirs.dtype and ours.tobytes() == theirs.tobytes()
    assert ref.settled_s() == -math.inf
    np.testing.assert_array_equal(ref.final(3.0), base.evaluate(3.0)[0])


def test_shape_given_replaces_the_base_shape_and_offsets_the_heading():
    ref = FormationReference(line(), TWO, shape=(0.4,), heading_offset_rad=0.25)
    c, c_dot, c_ddot = ref.evaluate(5.0)
    np.testing.assert_allclose(c, [0.3, 0.5, math.pi / 2 + 0.25, 0.4])
    np.testing.assert_allclose(c_dot, [0.0, 0.1, 0.0, 0.0])
    assert not c_ddot.any()
    # a heading offset wraps
    ref = FormationReference(line(heading=3.0), TWO, heading_offset_rad=0.5)
    assert ref.evaluate(0.0)[0][2] == pytest.approx(3.5 - 2 * math.pi)


def test_a_base_of_another_size_needs_a_shape():
    with pytest.raises(FormationError, match="give the shape"):
        FormationReference(line(), THREE)
    ref = FormationReference(line(), THREE, shape=(1.2, 0.4, 0.5))  # the path of a 2-robot ref
    assert ref.evaluate(0.0)[0].shape == (6,)
    with pytest.raises(FormationError, match="shape must have 3 values"):
        FormationReference(line(), THREE, shape=(0.4,))


def test_formation_reference_is_immutable():
    ref = FormationReference(line(), TWO)
    with pytest.raises(AttributeError):
        ref.shape = (0.3,)


# -- changes ------------------------------------------------------------------------------
def test_a_change_follows_the_quintic_to_1e_9_and_feeds_its_rates_forward():
    base = sinusoid()
    ref = FormationReference(base, TWO).changed(ScheduledChange(8.0, 6.0, {"d_c": 0.45}))
    assert len(ref.transitions) == 1 and ref.settled_s() == 14.0
    for t in np.linspace(0.0, 20.0, 201):
        c, c_dot, c_ddot = ref.evaluate(t)
        b, b_dot, b_ddot = base.evaluate(t)
        expected = 0.25 + 0.2 * s_of(t, 8.0, 6.0)
        assert abs(c[3] - expected) <= 1e-9
        np.testing.assert_array_equal(c[:3], b[:3])  # the path is untouched
        np.testing.assert_array_equal(c_dot[:3], b_dot[:3])
        if 8.0 < t < 14.0:
            assert c_dot[3] == pytest.approx(central(lambda x: ref.evaluate(x)[0][3], t), abs=1e-8)
            assert c_ddot[3] == pytest.approx(central(lambda x: ref.evaluate(x)[1][3], t), abs=1e-7)
    for t in (8.0, 14.0):  # zero rate and acceleration at both ends
        _, c_dot, c_ddot = ref.evaluate(t)
        assert c_dot[3] == 0.0 and c_ddot[3] == 0.0
    np.testing.assert_allclose(ref.final(), [*base.evaluate(14.0)[0][:3], 0.45])


def test_heading_change_reaches_its_absolute_target_on_a_turning_path():
    base = sinusoid()  # heading = "path": it turns all the time
    ref = FormationReference(base, TWO).changed(ScheduledChange(2.0, 3.0, {"Q_c": 0.5}))
    assert ref.evaluate(5.0)[0][2] == pytest.approx(0.5, abs=1e-12)
    offset = ref.transitions[0].end[2]
    for t in (7.0, 11.0):  # afterwards: the path's heading turned by the same offset
        c = ref.evaluate(t)[0]
        assert c[2] == pytest.approx(
            float(np.angle(np.exp(1j * (base.evaluate(t)[0][2] + offset)))), abs=1e-12
        )
    for t in np.linspace(2.1, 4.9, 15):  # the heading's rate includes the transition's
        c_dot = ref.evaluate(t)[1]
        h = 1e-5
        step = ref.evaluate(t + h)[0][2] - ref.evaluate(t - h)[0][2]
        fd = float(np.angle(np.exp(1j * step))) / (2 * h)
        assert c_dot[2] == pytest.approx(fd, abs=1e-6)


def test_angles_take_the_shortest_way_and_stay_wrapped():
    base = ConstantReference((0.0, 0.0, 3.0, 0.3))
    ref = FormationReference(base, TWO).changed(ScheduledChange(0.0, 1.0, {"Q_c": -3.0}))
    delta = ref.transitions[0].end[2]
    assert delta == pytest.approx(2 * math.pi - 6.0)  # +0.283 through pi, not -6
    for t in np.linspace(0.0, 2.0, 41):
        assert -math.pi < ref.evaluate(t)[0][2] <= math.pi
    assert ref.evaluate(2.0)[0][2] == pytest.approx(-3.0)
    # beta_c of a three-robot cluster is an angle too
    base3 = ConstantReference((0.0, 0.0, 0.0, 3.0, 0.4, 0.4))
    ref3 = FormationReference(base3, THREE).changed(ScheduledChange(0.0, 1.0, {"beta_c": -3.0}))
    assert ref3.transitions[0].end[3] == pytest.approx(2 * math.pi - 6.0)
    assert ref3.final()[3] == pytest.approx(-3.0)


def test_superposed_changes_add_and_the_last_target_wins():
    base = line()
    ref = FormationReference(base, TWO)
    ref = ref.changed(ScheduledChange(1.0, 2.0, {"d_c": 0.4}))  # 0.25 -> 0.4 over [1, 3]
    ref = ref.changed(ScheduledChange(2.0, 3.0, {"d_c": 0.3}))  # from 0.4 -> 0.3 over [2, 5]
    for t in np.linspace(0.0, 6.0, 61):
        expected = 0.25 + 0.15 * s_of(t, 1.0, 2.0) - 0.1 * s_of(t, 2.0, 3.0)
        assert ref.evaluate(t)[0][3] == pytest.approx(expected, abs=1e-12)
    assert ref.final()[3] == pytest.approx(0.3)
    assert ref.settled_s() == 5.0


def test_a_whole_schedule_applied_up_front_holds_from_t_0():
    ref = FormationReference(line(), TWO)
    for change in parse_schedule(
        [entry(at_s=10.0, over_s=1.0, set={"d_c": 0.35}), entry(at_s=1.0, set={"d_c": 0.4})],
        TWO.names,
        TWO.n_pose,
    ):
        ref = ref.changed(change)
    assert len(ref.transitions) == 2
    for t in np.linspace(0.0, 12.0, 121):
        expected = 0.25 + 0.15 * s_of(t, 1.0, 2.0) - 0.05 * s_of(t, 10.0, 1.0)
        assert ref.evaluate(t)[0][3] == pytest.approx(expected, abs=1e-12)


def test_ended_transitions_are_folded_into_the_shape():
    ref = FormationReference(line(), TWO).changed(
        ScheduledChange(1.0, 2.0, {"d_c": 0.4, "Q_c": 2.0})
    )
    assert ref.folded(2.0) is ref  # nothing has ended yet
    later = ref.folded(10.0).changed(ScheduledChange(10.0, 1.0, {"d_c": 0.35}))
    assert len(later.transitions) == 1
    assert later.shape == pytest.approx((0.4,))
    assert later.heading_offset_rad == pytest.approx(2.0 - math.pi / 2)
    unfolded = ref.changed(ScheduledChange(10.0, 1.0, {"d_c": 0.35}))
    assert len(unfolded.transitions) == 2
    for t in np.linspace(10.0, 12.0, 21):
        for a, b in zip(later.evaluate(t), unfolded.evaluate(t)):
            np.testing.assert_allclose(a, b, atol=1e-14)


def test_changed_refuses_what_cannot_be_set():
    ref = FormationReference(line(), TWO)
    with pytest.raises(
        FormationError, match=r"^d_x: unknown variable \(shape variables: d_c; heading: Q_c\)$"
    ):
        ref.changed(ScheduledChange(0.0, 1.0, {"d_x": 0.3}))
    with pytest.raises(FormationError, match="x_c is the path's"):
        ref.changed(ScheduledChange(0.0, 1.0, {"x_c": 0.3}))
    with pytest.raises(FormationError, match="q2 is a robot's own heading"):
        ref.changed(ScheduledChange(0.0, 1.0, {"q2": 0.3}))
    with pytest.raises(FormationError, match="d_c: must be > 0"):
        ref.changed(ScheduledChange(0.0, 1.0, {"d_c": 0.0}))
    with pytest.raises(FormationError, match="is a step"):
        ref.changed(ScheduledChange(0.0, 0.0, {"d_c": 0.3}))
    with pytest.raises(FormationError, match="d_c must be finite"):
        ScheduledChange(0.0, 1.0, {"d_c": math.inf})
    with pytest.raises(FormationError, match="over_s must be >= 0"):
        ScheduledChange(0.0, -1.0, {"d_c": 0.3})


# -- rebased --------------------------------------------------------------------------------
def test_rebased_starts_at_the_measured_values_and_settles_on_the_new_formation():
    base = SinusoidReference.thesis_smc(shape=(1.0, 0.5, 0.5))  # a three-robot reference
    ref = FormationReference(base, THREE)
    c_now = np.array([5.1, 0.6, 2.9, 0.33])  # the two robots left, measured
    new = ref.rebased(TWO, c_now, shape=(0.25,), heading_offset_rad=0.3, t_s=4.0, duration_s=2.5)
    assert new.cluster is TWO and new.n_pose == 4 and len(new.transitions) == 1
    c, c_dot, c_ddot = new.evaluate(4.0)
    np.testing.assert_allclose(c, c_now, atol=1e-12)
    b, b_dot, b_ddot = base.evaluate(4.0)
    np.testing.assert_allclose(c_dot, [*b_dot[:3], 0.0], atol=1e-15)  # the transition's is 0
    np.testing.assert_allclose(c_ddot, [*b_ddot[:3], 0.0], atol=1e-15)
    for t in (6.5, 9.0):
        b = base.evaluate(t)[0]
        expected = [b[0], b[1], float(np.angle(np.exp(1j * (b[2] + 0.3)))), 0.25]
        np.testing.assert_allclose(new.evaluate(t)[0], expected, atol=1e-12)
    assert new.settled_s() == 6.5
    # the full cluster vector works as c_now too
    full = np.concatenate([c_now, [0.1, 0.2]])
    np.testing.assert_allclose(
        ref.rebased(TWO, full, (0.25,), 0.3, 4.0, 2.5).evaluate(4.0)[0], c_now, atol=1e-12
    )


def test_rebased_drops_pending_transitions():
    ref = FormationReference(line(), TWO).changed(ScheduledChange(1.0, 5.0, {"d_c": 0.4}))
    new = ref.rebased(TWO, ref.evaluate(2.0)[0], (0.4,), 0.0, 2.0, 1.0)
    assert len(new.transitions) == 1 and new.transitions[0].start_s == 2.0
    assert new.evaluate(3.0)[0][3] == pytest.approx(0.4)


# -- parse_schedule -------------------------------------------------------------------------
def entry(**keys):
    return {"at_s": 1.0, "over_s": 2.0, **keys}


def test_parse_schedule_sorts_and_builds_changes():
    changes = parse_schedule(
        [entry(at_s=8.0, shape=[0.45]), entry(at_s=2.0, set={"Q_c": 1.0, "d_c": 0.3})],
        TWO.names,
        TWO.n_pose,
    )
    assert [c.at_s for c in changes] == [2.0, 8.0]
    assert dict(changes[0].targets) == {"Q_c": 1.0, "d_c": 0.3}
    assert dict(changes[1].targets) == {"d_c": 0.45} and changes[1].over_s == 2.0
    three = parse_schedule([entry(shape=[1.0, 0.4, 0.5])], THREE.names, THREE.n_pose)
    assert dict(three[0].targets) == {"beta_c": 1.0, "q_c": 0.4, "p_c": 0.5}
    n4 = make_cluster_for("n", 4)
    assert settable_names(n4) == ("u2", "w2", "u3", "w3", "u4", "Q_c")
    (c,) = parse_schedule([entry(set={"w3": -0.2})], n4.names, n4.n_pose)
    assert dict(c.targets) == {"w3": -0.2}
    assert parse_schedule([], TWO.names, TWO.n_pose) == ()
    assert set(SCHEDULE_SCHEMA.keys()) == {"at_s", "over_s", "shape", "set"}


@pytest.mark.parametrize(
    "bad, message",
    [
        (
            entry(set={"d_x": 0.3}),
            r"^\[\[schedule\]\]\[1\]\.set\.d_x: unknown variable "
            r"\(shape variables: d_c; heading: Q_c\)$",
        ),
        (
            entry(set={"x_c": 0.3}),
            r"^\[\[schedule\]\]\[1\]\.set\.x_c: x_c is the path's: "
            r"a formation change sets shape variables and Q_c$",
        ),
        (entry(set={"y_c": 0.3}), r"set\.y_c: y_c is the path's"),
        (entry(set={"q1": 0.3}), r"set\.q1: q1 is a robot's own heading"),
        (
            entry(set={"d_c": 0.3}, shape=[0.3]),
            r"^\[\[schedule\]\]\[1\]: give shape or set, not both$",
        ),
        (entry(), r"^\[\[schedule\]\]\[1\]: give shape \(every shape variable\) or set"),
        (
            entry(shape=[0.3, 0.4]),
            r"^\[\[schedule\]\]\[1\]\.shape must have 1 value \(d_c\), got 2$",
        ),
        (entry(shape=[math.nan]), r"\[1\]\.shape\[0\] must be finite"),
        (entry(set={"d_c": math.inf}), r"\[1\]\.set\.d_c must be finite"),
        (entry(set={"d_c": "wide"}), r"\[1\]\.set\.d_c must be a number"),
        (entry(set={"d_c": -0.3}), r"\[1\]\.set\.d_c: must be > 0 \(a length\)"),
        (entry(shape=[0.0]), r"\[1\]\.shape: must be > 0 \(a length\)"),
        (entry(set={}), r"\[1\]\.set: name at least one variable"),
        (entry(over_s=0.0, shape=[0.3]), r"\[1\]\.over_s must be > 0"),
        (entry(at_s=-1.0, shape=[0.3]), r"\[1\]\.at_s must be >= 0"),
        ({"over_s": 1.0, "shape": [0.3]}, r"\[1\] needs the key 'at_s'"),
        (entry(shape=[0.3], when=3), r"unknown key 'when' in \[\[schedule\]\]\[1\]"),
    ],
)
def test_parse_schedule_refusals_name_the_key(bad, message):
    with pytest.raises(ConfigError, match=message):
        parse_schedule([entry(shape=[0.3]), bad], TWO.names, TWO.n_pose)


def test_parse_schedule_names_many_shape_variables_briefly():
    n = make_cluster_for("n", 50)
    with pytest.raises(ConfigError) as info:
        parse_schedule([entry(set={"d_c": 0.3})], n.names, n.n_pose, where="schedule")
    text = str(info.value)
    assert text.startswith(
        "schedule[0].set.d_c: unknown variable "
        "(shape variables: u2, w2, u3, w3, ..., w49, u50; heading: Q_c)"
    )
    with pytest.raises(ConfigError, match="must be an array of tables"):
        parse_schedule({"at_s": 1.0}, TWO.names, TWO.n_pose)


# -- body points and re-spacing -----------------------------------------------------------
N5 = make_cluster_for("n", 5)


def n_shape(cluster, points):
    """The n-cluster shape of body points ``points`` (robot 1 on +x)."""
    r = np.zeros((len(points), 3))
    r[:, :2] = points
    return cluster.forward(r.reshape(-1))[3 : cluster.n_pose]


def line5():
    return np.array([[0.8, 0.0], [0.4, 0.0], [0.0, 0.0], [-0.4, 0.0], [-0.8, 0.0]])


def circle(n, radius=1.0):
    ang = np.arange(n) * 2 * np.pi / n
    return radius * np.column_stack([np.cos(ang), np.sin(ang)])


def vee5():
    """Tips 1 and 5 ahead, apex 3 behind, arms of two 0.5 m segments at +-45 deg."""
    arm = 0.5 * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])
    pts = np.array([2 * arm, arm, [0.0, 0.0], arm * [1, -1], 2 * arm * [1, -1]])
    return pts - pts.mean(axis=0)


def on_polyline(point, polyline):
    """Distance (m) from ``point`` to the polyline through ``polyline``."""
    best = math.inf
    for a, b in zip(polyline[:-1], polyline[1:]):
        ab = b - a
        t = np.clip(np.dot(point - a, ab) / np.dot(ab, ab), 0.0, 1.0)
        best = min(best, float(np.hypot(*(point - (a + t * ab)))))
    return best


def arc_steps(points, closed):
    pts = np.vstack([points, points[:1]]) if closed else points
    return np.hypot(*np.diff(pts, axis=0).T)


def assert_consistent(plan):
    """The plan's shape and heading offset give back its points (the new cluster's map)."""
    cl = plan.cluster
    c = np.zeros(cl.size)
    c[2] = plan.heading_offset_rad
    c[3 : cl.n_pose] = plan.shape
    np.testing.assert_allclose(cl.inverse(c).reshape(-1, 3)[:, :2], plan.points, atol=1e-12)
    np.testing.assert_allclose(plan.points.mean(axis=0), [0.0, 0.0], atol=1e-12)


def test_body_points_of_each_kind():
    np.testing.assert_allclose(body_points(TWO, (0.3,)), [[0.0, -0.3], [0.0, 0.3]], atol=1e-15)
    pts = body_points(THREE, (1.0, 0.4, 0.5))
    np.testing.assert_allclose(pts.mean(axis=0), [0.0, 0.0], atol=1e-15)
    assert pts[0, 0] > 0.0 and abs(pts[0, 1]) < 1e-15  # robot 1 on +x
    assert math.hypot(*(pts[1] - pts[0])) == pytest.approx(0.4)
    assert math.hypot(*(pts[2] - pts[0])) == pytest.approx(0.5)
    np.testing.assert_allclose(body_points(N5, n_shape(N5, line5())), line5(), atol=1e-15)
    with pytest.raises(ValueError, match="collinear"):
        body_points(THREE, (0.0, 0.4, 0.5))


def test_respace_a_line_keeps_a_line_and_its_ends():
    for n0, k in ((5, 4), (4, 5), (5, 2)):
        template = np.column_stack([np.linspace(0.6, -0.6, n0), np.zeros(n0)])
        plan = respace("n", template, k)
        assert plan.kind == "n" and plan.cluster.n_robots == k
        np.testing.assert_allclose(plan.points[:, 1], 0.0, atol=1e-15)
        np.testing.assert_allclose(plan.points[:, 0], np.linspace(0.6, -0.6, k), atol=1e-12)
        assert plan.heading_offset_rad == pytest.approx(0.0, abs=1e-15)  # slot 1 is on +x
        assert_consistent(plan)


@pytest.mark.parametrize("n0, k", [(5, 4), (4, 5), (5, 3), (6, 9)])
def test_respace_a_circle_goes_round_the_closed_outline(n0, k):
    template = circle(n0)
    plan = respace("n", template, k)
    closed = np.vstack([template, template[:1]])
    offset = template[0] - plan.points[0]  # slot 1 is point 1, before the recentring
    for p in plan.points + offset:
        assert on_polyline(p, closed) < 1e-12
    steps = arc_steps(plan.points, True)
    perimeter = n0 * math.hypot(*(template[1] - template[0]))
    # equal arc length along the outline: each chord at most the arc (corners cut)
    assert steps.max() <= perimeter / k + 1e-12
    assert steps.min() >= 0.5 * perimeter / k
    assert_consistent(plan)


def test_respace_a_vee_stays_open_with_its_tips():
    template = vee5()
    for k in (4, 6):
        plan = respace("n", template, k)
        # recentred: shift back so slot 1 is on tip 1; then the other tip is the last slot
        offset = template[0] - plan.points[0]
        np.testing.assert_allclose(plan.points[-1] + offset, template[-1], atol=1e-12)
        for p in plan.points + offset:
            assert on_polyline(p, template) < 1e-12
        # equal arc length: the V's length / (k - 1) between neighbours (along the V)
        length = float(np.sum(arc_steps(template, False)))
        along = []
        for p in plan.points + offset:
            for i, (a, b) in enumerate(zip(template[:-1], template[1:])):
                if on_polyline(p, np.array([a, b])) < 1e-12:
                    along.append(0.5 * i + math.hypot(*(p - a)))
                    break
        np.testing.assert_allclose(np.diff(along), length / (k - 1), atol=1e-12)
        assert_consistent(plan)


def test_respace_three_becomes_two_side_by_side():
    template = body_points(THREE, (1.0, 0.4, 0.5))
    plan = respace("three", template, 2)
    sides = [math.hypot(*(template[i] - template[(i + 1) % 3])) for i in range(3)]
    d_c = sum(sides) / 3 / 2
    assert plan.kind == "two" and plan.cluster.n_robots == 2
    assert plan.shape == pytest.approx((d_c,)) and plan.heading_offset_rad == 0.0
    np.testing.assert_allclose(plan.points, [[0.0, -d_c], [0.0, d_c]], atol=1e-15)
    assert_consistent(plan)


def test_respace_keeps_the_template_for_its_own_count_and_refuses_the_rest():
    for kind, cluster, shape in (
        ("two", TWO, (0.3,)),
        ("three", THREE, (1.0, 0.4, 0.5)),
        ("n", N5, tuple(n_shape(N5, circle(5)))),
    ):
        template = body_points(cluster, shape)
        plan = respace(kind, template, cluster.n_robots)
        assert plan.kind == kind
        np.testing.assert_array_equal(plan.points, template)
        assert plan.shape == pytest.approx(shape, abs=1e-12)
        assert plan.heading_offset_rad == pytest.approx(0.0, abs=1e-12)
    assert respace("two", body_points(TWO, (0.3,)), 1) is None
    assert respace("two", body_points(TWO, (0.3,)), 3) is None
    assert respace("three", body_points(THREE, (1.0, 0.4, 0.5)), 4) is None
    assert respace("three", body_points(THREE, (1.0, 0.4, 0.5)), 1) is None
    assert respace("n", circle(5), 1) is None
    assert respace("n", np.zeros((3, 2)), 2) is None  # an outline of no length


# -- assignment -----------------------------------------------------------------------------
@pytest.mark.parametrize("k", [1, 2, 3, 4, 5, 6])
def test_assignment_is_optimal_against_brute_force(k):
    rng = np.random.default_rng(k)
    for _ in range(20):
        slots = rng.uniform(-2, 2, size=(k, 2))
        robots = rng.uniform(-2, 2, size=(k, 2))
        perm = assign_slots(slots, robots)
        assert sorted(perm.tolist()) == list(range(k))
        cost = float(np.sum((slots - robots[perm]) ** 2))
        best = min(
            float(np.sum((slots - robots[list(p)]) ** 2)) for p in itertools.permutations(range(k))
        )
        assert cost <= best + 1e-12
    with pytest.raises(ValueError, match="3 slots for 2 robots"):
        assign_slots(np.zeros((3, 2)), np.zeros((2, 2)))


# -- plan_reform ----------------------------------------------------------------------------
def formation_poses(cluster, c_pose):
    c = np.concatenate([c_pose, np.zeros(cluster.n_robots)])
    return cluster.inverse(c).reshape(-1, 3)


def test_plan_reform_five_lose_one_then_get_it_back():
    shape = n_shape(N5, line5())
    base = LineReference(origin_m=(1.0, 2.0), velocity_mps=(0.1, 0.0), heading_rad=0.3, shape=shape)
    ref = FormationReference(base, N5)
    t_s = 3.0
    poses = formation_poses(N5, ref.evaluate(t_s)[0])
    ids = ["a", "b", "c", "d", "e"]
    keep = [0, 1, 3, 4]
    template = body_points(N5, shape)
    plan = plan_reform(ref, t_s, "n", template, [ids[i] for i in keep], poses[keep], [0.3] * 4)
    assert plan.members == ("a", "b", "d", "e")  # the line's order is kept
    cl = plan.slots.cluster
    assert cl.n_robots == 4 and plan.reference.cluster is cl
    # continuity: the rebased reference starts at the robots' cluster values
    r = poses[keep].reshape(-1)
    np.testing.assert_allclose(plan.reference.evaluate(t_s)[0], cl.forward(r)[:8], atol=1e-12)
    # the robots' distances to their slots and the automatic duration
    c, s = math.cos(0.3), math.sin(0.3)
    world = ref.evaluate(t_s)[0][:2] + plan.slots.points @ np.array([[c, s], [-s, c]])
    dist = np.hypot(*(world - poses[keep, :2]).T)
    assert plan.straight_time_s == pytest.approx(dist.max() / 0.3)
    assert plan.duration_s == pytest.approx(max(1.0, 1.875 * dist.max() / (0.8 * 0.3)))
    # at the end the robots of the new reference are on the slots (the path moved on)
    t_end = t_s + plan.duration_s
    end = formation_poses(cl, plan.reference.evaluate(t_end)[0])[:, :2]
    moved = base.evaluate(t_end)[0][:2] - base.evaluate(t_s)[0][:2]
    np.testing.assert_allclose(end, world + moved, atol=1e-12)
    # the robot comes back: five slots, the original line
    back = formation_poses(cl, plan.reference.evaluate(t_end)[0])
    poses5 = np.insert(back, 2, [[1.0 + 0.1 * t_end, 2.5, 0.0]], axis=0)
    again = plan_reform(plan.reference, t_end, "n", template, ids, poses5, [0.3] * 5, over_s=4.0)
    assert again.duration_s == 4.0 and again.slots.cluster.n_robots == 5
    assert again.slots.shape == pytest.approx(tuple(shape), abs=1e-12)
    assert set(again.members) == set(ids)
    np.testing.assert_allclose(again.reference.final(t_end + 4.0)[3:], shape, atol=1e-12)


@pytest.mark.parametrize("lost", [0, 2])
def test_plan_reform_keeps_the_slots_clear_of_the_robot_left_out(lost):
    """A ring of six that loses a robot: re-spaced from point 1, a slot lies at the lost
    robot's own place when it is robot 1; with ``avoid_xy`` the slots move along the ring
    to keep the clearance (before the fix: a slot on the lost robot, 0 m)."""
    cluster = make_cluster_for("n", 6)
    radius_m = 0.6
    points = [
        (radius_m * math.cos(2 * math.pi * k / 6), radius_m * math.sin(2 * math.pi * k / 6))
        for k in range(6)
    ]
    shape = []
    for k in range(1, 6):
        shape += list(points[k]) if k < 5 else [points[k][0]]
    base = ConstantReference((0.0, 0.0, 0.0, *shape))
    ref = FormationReference(base, cluster)
    poses = formation_poses(cluster, ref.evaluate(0.0)[0])
    keep = [i for i in range(6) if i != lost]
    ids = ["r%d" % (i + 1) for i in keep]
    template = body_points(cluster, shape)
    args = (ref, 0.0, "n", template, ids, poses[keep], [0.4] * 5)
    plain = plan_reform(*args)
    avoid = poses[lost, :2]
    clear = plan_reform(*args, avoid_xy=[avoid], clearance_m=0.33)

    def gap(plan):
        return float(np.min(np.hypot(*(plan.slots.points - avoid).T)))

    if lost == 0:
        assert gap(plain) < 0.05  # slot 1 is where robot 1 stopped (recentred: 2.4 cm)
    assert gap(clear) >= min(0.33, gap(plain)) and gap(clear) > 0.3
    # the same outline: every slot on the ring's polygon, recentred
    assert clear.slots.cluster.n_robots == 5
    # and without anything to avoid nothing changes
    same = plan_reform(*args, avoid_xy=[(50.0, 50.0)], clearance_m=0.33)
    np.testing.assert_array_equal(same.slots.points, plain.slots.points)


def test_plan_reform_three_to_two():
    base = ConstantReference((0.5, -0.5, 1.0, 1.0, 0.4, 0.5))
    ref = FormationReference(base, THREE)
    poses = formation_poses(THREE, base.pose)
    template = body_points(THREE, (1.0, 0.4, 0.5))
    plan = plan_reform(ref, 0.0, "three", template, ["r1", "r3"], poses[[0, 2]], [0.2, 0.4])
    assert plan.slots.kind == "two" and plan.reference.n_pose == 4
    assert set(plan.members) == {"r1", "r3"}
    c_end = plan.reference.final()
    assert c_end[:2] == pytest.approx([0.5, -0.5]) and c_end[2] == pytest.approx(1.0)
    assert c_end[3] == pytest.approx(plan.slots.shape[0])


def test_plan_reform_numbers_an_n_cluster_from_another_slot_when_robot_1_is_central():
    template = np.array([[1.0, 0.0], [-0.5, 0.8], [-0.5, -0.8]])
    n3 = make_cluster_for("n", 3)
    ref = FormationReference(ConstantReference((0.0, 0.0, 0.0, *n_shape(n3, template))), n3)
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])  # "a" is central
    # the optimal assignment puts "a" on slot 1 (the cross terms favour it), where robot 1
    # would sit at the centroid: singular, so another slot is numbered 1
    assert assign_slots(template, poses[:, :2])[0] == 0
    plan = plan_reform(ref, 0.0, "n", template, ["a", "b", "c"], poses, [0.3] * 3)
    assert plan is not None and plan.members[0] != "a"
    assert {tuple(p) for p in np.round(plan.slots.points, 12)} == {
        tuple(p) for p in np.round(template, 12)
    }
    assert_consistent(plan.slots)
    # a three-robot cluster cannot: a collinear triangle holds
    three = FormationReference(ConstantReference((0.0, 0.0, 0.0, 1.0, 0.4, 0.5)), THREE)
    tmpl3 = body_points(THREE, (1.0, 0.4, 0.5))
    assert plan_reform(three, 0.0, "three", tmpl3, ["a", "b", "c"], poses, [0.3] * 3) is None


def test_plan_reform_returns_none_when_no_formation_exists():
    ref = FormationReference(line(), TWO)
    template = body_points(TWO, (0.25,))
    assert plan_reform(ref, 0.0, "two", template, ["a"], [[0.0, 0.0, 0.0]], [0.3]) is None
    with pytest.raises(ValueError, match="top_speed_mps"):
        plan_reform(ref, 0.0, "two", template, ["a", "b"], np.zeros((2, 3)), [0.3, 0.0])


# -- check_change ---------------------------------------------------------------------------
RADII2 = (0.1, 0.1)


def test_check_change_accepts_a_safe_change():
    ref = FormationReference(line(), TWO)
    check_change(ref, ScheduledChange(1.0, 3.0, {"d_c": 0.35}), 1.0, RADII2, 0.05)
    check_change(ref, ScheduledChange(1.0, 3.0, {"Q_c": 2.0}), 1.0, RADII2, 0.05)


@pytest.mark.parametrize(
    "targets, over_s, message",
    [
        ({"d_x": 0.3}, 1.0, r"^d_x: unknown variable \(shape variables: d_c; heading: Q_c\)$"),
        ({"x_c": 0.3}, 1.0, r"^x_c: x_c is the path's"),
        ({"y_c": 0.3}, 1.0, r"^y_c: y_c is the path's"),
        ({"q1": 0.3}, 1.0, r"^q1: q1 is a robot's own heading"),
        ({"d_c": -0.3}, 1.0, r"^d_c: must be > 0 \(a length\), got -0.3$"),
        ({"d_c": 0.3}, 0.0, r"is a step: give at least one control period"),
        (
            {"d_c": 0.12},
            2.0,
            r"^robots 1 and 2 would be 0\.240 m apart at t = 3\.000 s, closer than their "
            r"bodies and the margin allow \(0\.100 \+ 0\.100 \+ 0\.050 = 0\.250 m\)$",
        ),
        ({"d_c": 0.0001}, 2.0, r"the formation would be singular at t = "),
    ],
)
def test_check_change_refusals(targets, over_s, message):
    ref = FormationReference(line(), TWO)
    with pytest.raises(FormationError, match=message):
        check_change(ref, ScheduledChange(1.0, over_s, targets), 1.0, RADII2, 0.05)


def test_check_change_says_collinear_for_a_flat_triangle():
    ref = FormationReference(ConstantReference((0.0, 0.0, 0.0, 1.0, 0.5, 0.5)), THREE)
    with pytest.raises(FormationError, match="singular at t = .*collinear triangle"):
        check_change(ref, ScheduledChange(0.0, 2.0, {"beta_c": math.pi}), 0.0, [0.1] * 3, 0.05)
    with pytest.raises(FormationError, match=r"^q_c: must be > 0"):
        check_change(ref, ScheduledChange(0.0, 2.0, {"q_c": 0.0}), 0.0, [0.1] * 3, 0.05)


def test_check_change_finds_a_pair_that_only_meets_half_way():
    # robots 2 and 3 swap sides (w2: +0.5 -> -0.5 and w3 the other way): they cross at the
    # middle, although both ends are wide apart
    n4 = make_cluster_for("n", 4)
    pts = np.array([[1.0, 0.0], [0.0, 0.5], [0.0, -0.5], [-1.0, 0.0]])
    shape = n_shape(n4, pts)
    ref = FormationReference(ConstantReference((0.0, 0.0, 0.0, *shape)), n4)
    swap = dict(zip(n4.names[3:8], shape))
    swap["w2"], swap["w3"] = -swap["w2"], -swap["w3"]
    with pytest.raises(
        FormationError, match=r"^robots 2 and 3 would be 0\.000 m apart at t = 1\.500"
    ):
        check_change(ref, ScheduledChange(0.0, 3.0, swap), 0.0, [0.1] * 4, 0.05)
    # checked at the two ends only, the crossing goes unseen: the samples are what finds it
    check_change(ref, ScheduledChange(0.0, 3.0, swap), 0.0, [0.1] * 4, 0.05, samples=2)


def test_check_change_lets_a_tight_formation_turn():
    ref = FormationReference(line(shape=(0.11,)), TWO)  # 0.22 m apart, 0.25 m needed
    check_change(ref, ScheduledChange(0.0, 2.0, {"Q_c": 0.0}), 0.0, RADII2, 0.05)
    check_change(ref, ScheduledChange(0.0, 2.0, {"d_c": 0.2}), 0.0, RADII2, 0.05)  # opens up
    with pytest.raises(FormationError, match="robots 1 and 2 would be 0.200 m apart"):
        check_change(ref, ScheduledChange(0.0, 2.0, {"d_c": 0.1}), 0.0, RADII2, 0.05)


# -- resize_gains ---------------------------------------------------------------------------
def test_resize_gains_keeps_the_pose_entries_and_averages_the_shape():
    spec = {
        "kind": "bafc",
        "kp_bar": [0.8, 0.9, 1.0, 0.5, 0.6, 0.7],
        "error_scale": (0.1, 0.1, 0.5, 0.5, 0.1, 0.1),
        "priority": [0, 0, 1, 2, 2, 3],
        "kd_limits": [-0.5, 0.5],
        "kp_min": 0.1,
    }
    out = resize_gains(spec, THREE, TWO)
    assert out["kind"] == "bafc" and out["kd_limits"] == [-0.5, 0.5] and out["kp_min"] == 0.1
    assert out["kp_bar"] == pytest.approx([0.8, 0.9, 1.0, 0.6])
    assert isinstance(out["error_scale"], tuple)
    assert out["error_scale"] == pytest.approx((0.1, 0.1, 0.5, 0.7 / 3))
    assert out["priority"] == [0, 0, 1, 2] and all(isinstance(v, int) for v in out["priority"])
    assert spec["kp_bar"] == [0.8, 0.9, 1.0, 0.5, 0.6, 0.7]  # the input is not touched
    n5 = make_cluster_for("n", 5)
    grown = resize_gains({"kind": "pd", "kp": [1.0, 1.0, 2.0, 0.4]}, TWO, n5)
    assert grown["kp"] == [1.0, 1.0, 2.0] + [0.4] * 7
    assert resize_gains(spec, THREE, THREE) == spec
    # the resized spec builds a controller for the new cluster
    from coordinator.controllers import make_controller

    make_controller(
        resize_gains({"kind": "pd", "kp": [0.8] * 6, "kd": [0.05] * 6}, THREE, TWO), TWO
    )


@pytest.mark.parametrize("k0", [3, 4, 7, 12])
def test_plan_reform_starts_at_the_cluster_map_of_the_robots_for_random_scenes(k0):
    rng = np.random.default_rng(k0)
    cluster = make_cluster_for("n", k0)
    template = circle(k0, radius=0.2 * k0) + rng.uniform(-0.05, 0.05, size=(k0, 2))
    template -= template.mean(axis=0)
    base = ConstantReference((1.0, -2.0, 0.7, *n_shape(cluster, template)))
    ref = FormationReference(base, cluster)
    for _ in range(5):
        k = int(rng.integers(2, k0 + 3))
        poses = np.column_stack(
            [rng.uniform(-3, 3, size=(k, 2)), rng.uniform(-math.pi, math.pi, size=k)]
        )
        ids = ["r%d" % i for i in range(k)]
        plan = plan_reform(ref, 0.0, "n", template, ids, poses, rng.uniform(0.1, 0.5, size=k))
        new = plan.slots.cluster
        order = [ids.index(m) for m in plan.members]
        expected = new.forward(poses[order].reshape(-1))[: new.n_pose]
        np.testing.assert_allclose(plan.reference.evaluate(0.0)[0], expected, atol=1e-12)
        assert_consistent(plan.slots)


def test_plan_reform_places_the_slots_where_a_running_heading_change_ends():
    base = ConstantReference((0.0, 0.0, 0.0, 0.25))
    ref = FormationReference(base, TWO).changed(ScheduledChange(0.0, 4.0, {"Q_c": 1.0}))
    two_more = np.array([[0.0, -0.25], [0.0, 0.25]])
    poses = np.array([[0.3, 0.1, 0.0], [-0.2, -0.3, 0.0]])
    plan = plan_reform(ref, 2.0, "two", two_more, ["a", "b"], poses, [0.3, 0.3])
    end = plan.reference.final()
    assert end[2] == pytest.approx(1.0)  # the heading change's target is kept
    c, s = math.cos(1.0), math.sin(1.0)
    world = two_more @ np.array([[c, s], [-s, c]])
    index = {"a": 0, "b": 1}
    slots_of = formation_poses(TWO, end)[:, :2]
    np.testing.assert_allclose(slots_of, world, atol=1e-12)
    # and the slots went to the nearer robots
    cost = np.sum((world - poses[[index[m] for m in plan.members], :2]) ** 2)
    assert cost <= np.sum((world - poses[[index[m] for m in plan.members[::-1]], :2]) ** 2)
