"""The time scaler (coordinator/timescale.py): the scaled sample, the scale each robot's
wheels allow, and the look-ahead's slewed scale."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.cluster import make_cluster_for
from coordinator.controllers.base import desired_robot_velocities
from coordinator.reference import CircleReference, ConstantReference, LineReference
from coordinator.safety import RobotGeometry
from coordinator.timescale import (
    TIME_SCALE,
    TimeScaleMemory,
    TimeScaler,
    allowed_scale,
    scaled_sample,
)
from protocol.errors import ConfigError

EV3 = RobotGeometry()
SLOW = RobotGeometry(max_wheel_speed_radps=9.0)  # 60 % of the EV3's 15 rad/s


class SurgingLine:
    """A two-robot line along +x whose speed surges: ``x_c = v0 t + a sin(w t)``."""

    n_pose = 4

    def __init__(self, v0=0.2, a=0.3, w=1.0, d_c=0.2):
        self.v0, self.a, self.w, self.d_c = v0, a, w, d_c

    def evaluate(self, t_s):
        v0, a, w = self.v0, self.a, self.w
        c = np.array([v0 * t_s + a * math.sin(w * t_s), 0.0, 0.0, self.d_c])
        c_dot = np.array([v0 + a * w * math.cos(w * t_s), 0.0, 0.0, 0.0])
        c_ddot = np.array([-a * w * w * math.sin(w * t_s), 0.0, 0.0, 0.0])
        return c, c_dot, c_ddot


def peak_wheel_ratio(cluster, sample, geometry):
    """max over robots of the fastest wheel (feed-forward) over the robot's top speed."""
    v, w, _ = desired_robot_velocities(cluster, *sample)
    return max(
        (abs(vi) + 0.5 * g.wheel_separation_m * abs(wi))
        / g.wheel_radius_m
        / g.max_wheel_speed_radps
        for vi, wi, g in zip(v, w, geometry)
    )


def run(scaler, reference, geometry, seconds, dt=0.02):
    """Drive the scaler as the runtime does: tau += scale * dt.  Returns arrays of
    (tau, scale, rate, feed-forward peak ratio of the scaled sample)."""
    memory = scaler.initial_memory()
    tau, rows = 0.0, []
    for _ in range(int(round(seconds / dt))):
        scale, rate, memory = scaler.step(memory, reference, tau, geometry, dt)
        sample = scaled_sample(reference.evaluate(tau), scale, rate)
        rows.append((tau, scale, rate, peak_wheel_ratio(scaler.cluster, sample, geometry)))
        tau += scale * dt
    return np.array(rows)


# -- scaled_sample -------------------------------------------------------------------------
def test_scaled_sample_at_scale_one_is_the_sample_itself():
    sample = LineReference(origin_m=(0, 0), velocity_mps=(0.1, 0), shape=(0.2,)).evaluate(1.0)
    assert scaled_sample(sample, 1.0, 0.0) is sample


def test_scaled_sample_is_the_chain_rule_of_a_slowed_clock():
    """c(tau(t)) with tau' = s(t) = 0.6 + 0.1 t: its t-derivatives by finite differences
    equal (c, s c', s^2 c'' + s' c')."""
    ref = CircleReference(center_m=(0, 0), radius_m=1.0, angular_rate_radps=0.4, shape=(0.2,))

    def tau(t):
        return 0.6 * t + 0.05 * t * t

    t, h = 1.3, 1e-4
    s, s_dot = 0.6 + 0.1 * t, 0.1
    c, c_dot, c_ddot = scaled_sample(ref.evaluate(tau(t)), s, s_dot)
    ahead, behind, here = (ref.evaluate(tau(t + h))[0], ref.evaluate(tau(t - h))[0], c)
    np.testing.assert_allclose(c_dot, (ahead - behind) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(c_ddot, (ahead - 2 * here + behind) / (h * h), atol=1e-5)


# -- allowed_scale -------------------------------------------------------------------------
def test_allowed_scale_of_a_straight_line_is_the_wheel_speed_ratio():
    cluster = make_cluster_for("two", 2)
    sample = LineReference(origin_m=(0, 0), velocity_mps=(0.3, 0), shape=(0.2,)).evaluate(0.0)
    # both robots at 0.3 m/s: wheels at 0.3 / 0.028 = 10.7 rad/s
    assert allowed_scale(cluster, sample, [EV3, EV3]) == 1.0  # 10.7 < 0.85 * 15
    expected = 0.85 * 9.0 * EV3.wheel_radius_m / 0.3
    assert allowed_scale(cluster, sample, [EV3, SLOW]) == pytest.approx(expected, rel=1e-12)
    assert allowed_scale(cluster, sample, [SLOW, EV3], headroom=1.0) == pytest.approx(
        9.0 * EV3.wheel_radius_m / 0.3, rel=1e-12
    )


@pytest.mark.parametrize("s_dot", [0.0, 0.3, -0.4])
def test_the_wheel_speed_is_linear_in_the_scale_on_a_turning_formation(s_dot):
    """On a circle the robots turn (the outer one fastest): at the allowed scale the
    fastest wheel of the slow robot is headroom x its top speed, whatever the scale's
    rate (the s_dot c' term does not turn the robots)."""
    cluster = make_cluster_for("two", 2)
    ref = CircleReference(
        center_m=(0, 0), radius_m=0.6, angular_rate_radps=0.5, shape=(0.25,), heading_rad=0.3
    )
    sample = ref.evaluate(2.0)
    geometry = [SLOW, EV3]
    scale = allowed_scale(cluster, sample, geometry)
    assert 0.3 < scale < 1.0
    ratio = peak_wheel_ratio(cluster, scaled_sample(sample, scale, s_dot), geometry)
    assert ratio == pytest.approx(0.85, rel=1e-6)


def test_allowed_scale_for_an_n_cluster_uses_each_robots_own_wheels():
    cluster = make_cluster_for("n", 4)
    # a square of side 0.4 (u2, w2, u3, w3, u4? the body coordinates) spinning at 1 rad/s
    c = cluster.forward(
        np.array([0.2, 0.2, 0, -0.2, 0.2, 0, -0.2, -0.2, 0, 0.2, -0.2, 0], dtype=float)
    )[: cluster.n_pose]
    c_dot = np.zeros(cluster.n_pose)
    c_dot[0], c_dot[2] = 0.1, 1.0
    sample = (c, c_dot, np.zeros(cluster.n_pose))
    fast = allowed_scale(cluster, sample, [EV3] * 4)
    slow_first = allowed_scale(cluster, sample, [SLOW, EV3, EV3, EV3])
    slow_wheels = RobotGeometry(wheel_radius_m=0.6 * EV3.wheel_radius_m)
    small_last = allowed_scale(cluster, sample, [EV3, EV3, EV3, slow_wheels])
    assert slow_first < fast and small_last < fast
    geometry = [SLOW, EV3, EV3, EV3]
    assert peak_wheel_ratio(cluster, scaled_sample(sample, slow_first, 0.0), geometry) == (
        pytest.approx(0.85, rel=1e-6)
    )


def test_a_formation_at_rest_allows_full_speed():
    cluster = make_cluster_for("two", 2)
    sample = ConstantReference(pose=(0, 0, 0, 0.2)).evaluate(3.0)
    assert allowed_scale(cluster, sample, [SLOW, SLOW]) == 1.0


# -- TimeScaler ------------------------------------------------------------------------------
def test_a_reference_every_robot_can_follow_keeps_the_scale_exactly_one():
    cluster = make_cluster_for("two", 2)
    scaler = TimeScaler(cluster)
    ref = SurgingLine(v0=0.1, a=0.1)  # peak 0.2 m/s: 7.1 rad/s, below 0.85 x 9
    rows = run(scaler, ref, [EV3, SLOW], 20.0)
    assert (rows[:, 1] == 1.0).all() and (rows[:, 2] == 0.0).all()


def test_the_slow_robot_is_never_asked_for_more_than_its_headroom():
    """The surge asks 0.5 m/s (17.9 rad/s) at its peak: far more than the slow robot's
    9 rad/s and more than the EV3's 15.  The look-ahead slows the clock before each surge,
    so the scaled feed-forward stays within the headroom (to the look-ahead's sampling),
    the scale changes at most at the rate limit, and it comes back to exactly 1.0 between
    surges."""
    cluster = make_cluster_for("two", 2)
    scaler = TimeScaler(cluster)
    ref = SurgingLine(v0=0.2, a=0.6, w=0.5)  # 0.2 + 0.3 cos(t / 2): from -0.1 to 0.5 m/s
    geometry = [EV3, SLOW]
    # start where the demand is low (cos = -1 at t = 2 pi): the scaler has time to see it
    shifted = SurgingLine()
    shifted.evaluate = lambda t, base=ref: base.evaluate(t + 2 * math.pi)
    rows = run(scaler, shifted, geometry, 60.0)
    tau, scale, rate, ratio = rows.T
    assert ratio.max() <= 0.85 * 1.01
    assert np.abs(rate).max() <= 0.5 + 1e-12
    assert np.abs(np.diff(scale)).max() <= 0.5 * 0.02 + 1e-12  # continuous: no jump
    assert scale.min() == pytest.approx(0.85 * 9.0 * EV3.wheel_radius_m / 0.5, rel=0.02)
    assert (scale == 1.0).any() and ((scale == 1.0) & (rate == 0.0)).any()
    # without the scaler the same robot is asked for up to 0.5 / 0.028 / 9 = 2x its top speed
    unscaled = max(peak_wheel_ratio(cluster, shifted.evaluate(t), geometry) for t in tau)
    assert unscaled > 1.9


def test_the_first_step_starts_at_the_allowed_scale():
    """Before the first step nothing followed the reference: the scale starts where the
    wheels allow (rate 0), not at 1."""
    cluster = make_cluster_for("two", 2)
    scaler = TimeScaler(cluster)
    ref = LineReference(origin_m=(0, 0), velocity_mps=(0.3, 0), shape=(0.2,))
    rows = run(scaler, ref, [EV3, SLOW], 2.0)
    expected = 0.85 * 9.0 * EV3.wheel_radius_m / 0.3
    np.testing.assert_allclose(rows[:, 1], expected, rtol=1e-12)
    assert (rows[:, 2] == 0.0).all() and rows[:, 3].max() == pytest.approx(0.85)


def test_a_demand_seen_late_is_met_by_falling_at_the_rate_limit():
    """A new reference (a live change) that asks for more right now: the scale falls at
    the rate limit (no jump), then holds."""
    cluster = make_cluster_for("two", 2)
    scaler = TimeScaler(cluster)
    slow = LineReference(origin_m=(0, 0), velocity_mps=(0.1, 0), shape=(0.2,))
    fast = LineReference(origin_m=(0, 0), velocity_mps=(0.3, 0), shape=(0.2,))
    geometry, dt = [EV3, SLOW], 0.02
    scale, rate, memory = scaler.step(scaler.initial_memory(), slow, 0.0, geometry, dt)
    assert (scale, rate) == (1.0, 0.0)
    scales = []
    for k in range(100):
        scale, rate, memory = scaler.step(memory, fast, (k + 1) * dt, geometry, dt)
        scales.append(scale)
    expected = 0.85 * 9.0 * EV3.wheel_radius_m / 0.3
    assert scales[0] == pytest.approx(1.0 - 0.5 * dt)  # no jump
    assert np.diff(scales).min() >= -0.5 * dt - 1e-12
    assert scales[-1] == pytest.approx(expected, rel=1e-12) and rate == 0.0


def test_the_look_ahead_cache_gives_what_a_fresh_look_gives():
    cluster = make_cluster_for("two", 2)
    scaler = TimeScaler(cluster)
    ref = SurgingLine(v0=0.2, a=0.3, w=0.5)
    geometry = [EV3, SLOW]
    memory, tau = scaler.initial_memory(), 0.0
    for _ in range(300):
        fresh = scaler.step(memory._replace(reference=None), ref, tau, geometry, 0.02)
        scale, rate, memory = scaler.step(memory, ref, tau, geometry, 0.02)
        assert (scale, rate) == fresh[:2] and memory.allowed == fresh[2].allowed
        tau += scale * 0.02
    # another robot model (or another reference) is looked at afresh
    faster = scaler.step(memory, ref, tau, [EV3, EV3], 0.02)[2]
    assert faster.limits != memory.limits


def test_a_memory_carries_over_to_the_scaler_of_another_cluster():
    """A re-formed formation (three robots become two): the new cluster's scaler takes the
    old memory; the scale goes on from where it was, the look-ahead is the new cluster's."""
    three = TimeScaler(make_cluster_for("three", 3))
    triangle = LineReference(
        origin_m=(0, 0), velocity_mps=(0.3, 0), shape=(math.pi / 3, 0.4, 0.4), heading_rad=0.0
    )
    memory, tau = three.initial_memory(), 0.0
    for _ in range(10):
        scale, _, memory = three.step(memory, triangle, tau, [EV3, SLOW, EV3], 0.02)
        tau += scale * 0.02
    two = TimeScaler(make_cluster_for("two", 2))
    pair = LineReference(origin_m=(0, 0), velocity_mps=(0.1, 0), shape=(0.2,))
    after, rate, new_memory = two.step(memory, pair, tau, [EV3, EV3], 0.02)
    assert after == pytest.approx(scale + 0.5 * 0.02) and rate == pytest.approx(0.5)
    assert new_memory.cluster is two.cluster and len(new_memory.limits) == 2


def test_memory_starts_at_one():
    scaler = TimeScaler(make_cluster_for("two", 2))
    memory = scaler.initial_memory()
    assert memory == TimeScaleMemory(scale=1.0, rate=0.0, started=False)


def test_step_refuses_a_wrong_robot_count_and_a_bad_step():
    scaler = TimeScaler(make_cluster_for("two", 2))
    ref = ConstantReference(pose=(0, 0, 0, 0.2))
    with pytest.raises(ValueError, match="geometry has 1 robots, the cluster 2"):
        scaler.step(scaler.initial_memory(), ref, 0.0, [EV3], 0.02)
    with pytest.raises(ValueError, match="dt_s"):
        scaler.step(scaler.initial_memory(), ref, 0.0, [EV3, EV3], 0.0)


def test_settings_are_validated():
    settings = TIME_SCALE.parse({"max_rate_per_s": 1.0, "horizon_s": 1.0})
    assert TimeScaler(make_cluster_for("two", 2), settings).settings.horizon_s == 1.0
    with pytest.raises(ConfigError, match="max_rate_per_s \\* horizon_s"):
        TIME_SCALE.parse({"max_rate_per_s": 0.2, "horizon_s": 1.0})
    with pytest.raises(ConfigError, match=r"\[time_scaling\].headroom"):
        TIME_SCALE.parse({"headroom": 1.5})


@pytest.mark.parametrize("n", [70, 300])
def test_the_array_path_gives_the_float_paths_scale_on_a_turning_reference(n):
    """Big clusters take the numpy path (ARRAY_ROBOTS): the same scale as the loop of
    floats, on a reference that turns (a path heading along a sinusoid)."""
    import numpy as np

    from coordinator import timescale
    from coordinator.cluster import make_cluster_for
    from coordinator.controllers.base import desired_robot_velocity_values
    from coordinator.reference import SinusoidReference
    from coordinator.safety import RobotGeometry

    assert n >= timescale.ARRAY_ROBOTS
    cluster = make_cluster_for("n", n)
    angle = 2 * np.pi * np.arange(n) / n
    r = np.zeros((n, 3))
    r[:, 0], r[:, 1] = 1.5 * np.cos(angle), 1.5 * np.sin(angle)
    shape = tuple(cluster.forward(r.reshape(-1))[3 : cluster.n_pose].tolist())
    reference = SinusoidReference(
        shape=shape, amplitude_m=(1.0, 2.0), angular_rate_radps=(0.6, 0.2)
    )
    limits = timescale._limits([RobotGeometry(max_wheel_speed_radps=4.0)] * n, 0.85)
    for t_s in (0.3, 1.7, 4.1):
        sample = reference.evaluate(t_s)
        fast = timescale._allowed_arrays(cluster, sample, limits)
        c, cd, cdd = (x.tolist() for x in sample)
        v, w, _ = desired_robot_velocity_values(cluster, c, cd, cdd, 1e-6)
        worst = max((abs(a) + hb * abs(b)) * it for a, b, (it, hb) in zip(v, w, limits))
        assert fast == pytest.approx(1.0 if worst <= 1.0 else 1.0 / worst, rel=1e-9)
