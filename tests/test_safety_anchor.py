"""The Robotarium-style anchor of ``cluster bench`` (benchmarks/safety_anchor.py) is a working
barrier filter: it keeps two head-on robots apart and leaves a command far from every other
robot (nearly) alone."""

import math

import numpy as np
import pytest

from benchmarks.safety_anchor import robotarium_filter

D_M = 0.35
LOOKAHEAD_M = 0.05
GAIN = 4.0
LIMIT_MPS = 0.4


def _lookahead_distance(poses):
    p = poses[:, :2] + LOOKAHEAD_M * np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
    return float(np.hypot(*(p[0] - p[1])))


def _head_on(filtered: bool, seconds: float = 4.0, dt_s: float = 0.01) -> list[float]:
    """Two unicycles 1 m apart driving at each other at 0.2 m/s (a small lateral offset, as
    in any real run), integrated exactly along arcs; the look-ahead distance at every step."""
    poses = np.array([[-0.5, 0.0, 0.0], [0.5, 0.01, math.pi]])
    nominal = np.array([[0.2, 0.0], [0.2, 0.0]])
    distances = []
    for _ in range(int(round(seconds / dt_s))):
        command = (
            robotarium_filter(poses, nominal, D_M, GAIN, LOOKAHEAD_M, LIMIT_MPS)
            if filtered
            else nominal
        )
        for i, (v, w) in enumerate(command):
            x, y, q = poses[i]
            if abs(w) < 1e-12:
                poses[i] = (x + v * dt_s * math.cos(q), y + v * dt_s * math.sin(q), q)
            else:
                q1 = q + w * dt_s
                r = v / w
                poses[i] = (
                    x + r * (math.sin(q1) - math.sin(q)),
                    y - r * (math.cos(q1) - math.cos(q)),
                    q1,
                )
        distances.append(_lookahead_distance(poses))
    return distances


def test_head_on_robots_stay_apart():
    unfiltered = _head_on(filtered=False)
    assert min(unfiltered) < 0.1  # without the filter they meet
    filtered = _head_on(filtered=True)
    # the Robotarium's loose solver tolerances (feastol 1e-2) allow a hair of slack
    assert min(filtered) >= D_M - 5e-3, min(filtered)
    assert min(filtered) < D_M + 0.05  # it let them come close: not a filter that stops all


def test_far_command_passes_through():
    poses = np.array([[0.0, 0.0, 0.0], [5.0, 0.3, 1.0], [-3.0, 4.0, 2.0]])
    command = np.array([[0.1, 0.5], [0.2, -1.0], [0.05, 0.0]])
    out = robotarium_filter(poses, command, D_M, GAIN, LOOKAHEAD_M, LIMIT_MPS)
    assert out.shape == (3, 2)
    # an interior-point solution at tolerance 1e-2: close to, not equal to, the command
    np.testing.assert_allclose(out, command, atol=1e-3)


def test_magnitude_limit_scales_the_point_velocity():
    poses = np.array([[0.0, 0.0, 0.3]])
    out = robotarium_filter(poses, np.array([[1.0, 2.0]]), D_M, GAIN, LOOKAHEAD_M, LIMIT_MPS)
    # the look-ahead point's speed is sqrt(v^2 + (l w)^2): scaled onto the limit, same direction
    speed = math.hypot(out[0, 0], LOOKAHEAD_M * out[0, 1])
    assert speed == pytest.approx(LIMIT_MPS)
    assert out[0, 1] / out[0, 0] == pytest.approx(2.0)
