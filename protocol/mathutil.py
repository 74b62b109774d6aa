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
