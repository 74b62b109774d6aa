"""Independent numerical checks shared by the cluster-kinematics tests."""

import numpy as np

from protocol.mathutil import wrap_to_pi


def robot_diff(r_a, r_b):
    """``r_a - r_b`` for robot vectors, headings (every third entry) wrapped."""
    d = np.asarray(r_a, float) - np.asarray(r_b, float)
    d[2::3] = wrap_to_pi(d[2::3])
    return d


def numeric_jacobian(cluster, r, h=1e-6):
    """Central finite-difference Jacobian of ``cluster.forward`` at ``r``."""
    size = cluster.size
    jac = np.zeros((size, size))
    for k in range(size):
        e = np.zeros(size)
        e[k] = h
        jac[:, k] = cluster.difference(cluster.forward(r + e), cluster.forward(r - e)) / (2 * h)
    return jac
