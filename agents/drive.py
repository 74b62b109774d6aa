"""Differential-drive kinematics and wheel-speed saturation (pure math).

Conventions (REP-103): ``v_mps`` forward speed of the wheel-axle midpoint, ``w_radps``
yaw rate counter-clockwise positive; the right wheel is at ``-separation/2`` on the
robot's y axis, so a positive yaw rate turns the right wheel faster than the left.

Brick-side module: Python 3.5 compatible, standard library only.
"""


def twist_to_wheels(v_mps, w_radps, wheel_radius_m, wheel_separation_m):
    """Return ``(left_radps, right_radps)`` wheel speeds for a body twist."""
    half = 0.5 * wheel_separation_m
    return ((v_mps - w_radps * half) / wheel_radius_m, (v_mps + w_radps * half) / wheel_radius_m)


def wheels_to_twist(left_radps, right_radps, wheel_radius_m, wheel_separation_m):
    """Return ``(v_mps, w_radps)`` for wheel speeds (inverse of :func:`twist_to_wheels`)."""
    return (
        0.5 * wheel_radius_m * (left_radps + right_radps),
        wheel_radius_m * (right_radps - left_radps) / wheel_separation_m,
    )


def saturate_wheels(left_radps, right_radps, max_wheel_speed_radps):
    """Scale both wheel speeds by one factor so neither exceeds the limit.

    Scaling both wheels together preserves the curvature ``w/v`` of the commanded
    motion (the diamond-shaped twist limit of thesis eq. 6.2, corrected form
    ``|v|/alpha + theta|w|/alpha <= 1``).  Returns ``(left, right, saturated)`` where
    ``saturated`` is True when the command was scaled down.
    """
    peak = max(abs(left_radps), abs(right_radps))
    if peak <= max_wheel_speed_radps:
        return left_radps, right_radps, False
    scale = max_wheel_speed_radps / peak
    return left_radps * scale, right_radps * scale, True


def ramp_toward(current, target, max_step):
    """Move ``current`` toward ``target`` by at most ``max_step`` (>= 0)."""
    if target > current + max_step:
        return current + max_step
    if target < current - max_step:
        return current - max_step
    return target
