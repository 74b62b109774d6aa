"""Small numeric helpers shared by agents and coordinator.

Brick-side module: Python 3.5 compatible, standard library only.  The functions use
only arithmetic operators, so they also work element-wise on numpy arrays.
"""

import math

TWO_PI = 2.0 * math.pi


def wrap_to_pi(angle_rad):
    """Wrap an angle (float or numpy array, radians) to the interval (-pi, pi].

    ``wrap_to_pi(pi) == pi`` and ``wrap_to_pi(-pi) == pi``; this is the one angle
    wrapping used everywhere in clusterspace (REP-103: counter-clockwise positive).
    """
    return math.pi - (math.pi - angle_rad) % TWO_PI


def integrate_arc(x_m, y_m, theta_rad, ds_m, dq_rad):
    """Exact pose after moving ``ds_m`` (m) along an arc that turns by ``dq_rad`` (rad).

    Takes the start pose ``x_m, y_m, theta_rad`` and returns the end pose as a tuple,
    heading wrapped to (-pi, pi].  Used by the agent's odometry and by the
    coordinator's delay compensation (``ds = v * dt``, ``dq = w * dt``).
    """
    if abs(dq_rad) < 1e-6:
        # second-order series of the exact formula: no 0/0
        mid = theta_rad + 0.5 * dq_rad
        x_m += ds_m * math.cos(mid)
        y_m += ds_m * math.sin(mid)
    else:
        radius = ds_m / dq_rad
        x_m += radius * (math.sin(theta_rad + dq_rad) - math.sin(theta_rad))
        y_m -= radius * (math.cos(theta_rad + dq_rad) - math.cos(theta_rad))
    return x_m, y_m, wrap_to_pi(theta_rad + dq_rad)
