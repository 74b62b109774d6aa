"""The anchor the safety filter is measured against: Robotarium-style barrier certificates.

Re-implemented from the published equations (L. Wang, A. D. Ames, M. Egerstedt, "Safety
barrier certificates for collisions-free multirobot systems", IEEE T-RO 33(3), 2017) as the
Robotarium applies them to its unicycles; no code of theirs is used.  Not part of the
product: ``cluster bench`` times it next to :class:`coordinator.safety.SafetyFilter`
(``safety_anchor_step_us``) when it runs from a source checkout with cvxopt installed
(``pip install 'clusterspace[bench]'``).

One call of :func:`robotarium_filter`:

1. each unicycle command ``[v, w]`` becomes the velocity of the point ``l`` ahead of the axle,
   ``u_hat_i = J(theta_i) [v_i, w_i]``, ``J = [[cos, -l sin], [sin, l cos]]``;
2. every ``u_hat_i`` longer than the magnitude limit is scaled down onto it;
3. ONE dense QP over ALL ``n (n - 1) / 2`` pairs (no pruning, no grouping, no wheel limits):
   ``minimise ||u - u_hat||^2`` (``P = 2 I``, ``q = -2 u_hat``) subject to
   ``-2 dp_ij^T (u_i - u_j) <= gain (|dp_ij|^2 - D^2)``, ``dp_ij = p_i - p_j`` between the
   look-ahead points; solved with ``cvxopt.solvers.qp`` at the Robotarium's solver settings
   (:data:`CVXOPT_OPTIONS`), whose ``x`` is used whatever its status, as the Robotarium does;
4. ``u`` maps back through ``J^-1``: ``v = cos u_x + sin u_y``, ``w = (-sin u_x + cos u_y) / l``.

The barrier is the linear class-K function ``gain * h`` of the paper's derivation (the
Robotarium's simulator uses ``gain * h^3``): the same constraint as our filter's pairs, so the
comparison is about the problem's structure and the solver, not the barrier.
"""

from __future__ import annotations

import numpy as np

#: cvxopt settings of the Robotarium's barrier certificates ("for faster solving"): relative
#: and feasibility tolerances 1e-2, at most 50 iterations, no printing
CVXOPT_OPTIONS = {"show_progress": False, "reltol": 1e-2, "feastol": 1e-2, "maxiters": 50}


def robotarium_filter(
    poses: np.ndarray,
    command: np.ndarray,
    safety_distance_m: float,
    gain: float,
    lookahead_m: float,
    magnitude_limit_mps: float,
    options: dict | None = None,
) -> np.ndarray:
    """The barrier-certified unicycle commands, (n, 2) ``[v_mps, w_radps]``.

    ``poses`` (n, 3) ``[x_m, y_m, theta_rad]``; ``command`` (n, 2) the nominal ``[v_mps,
    w_radps]``; ``safety_distance_m`` D, the least distance between two look-ahead points;
    ``gain`` the barrier gain (1/s); ``lookahead_m`` the projection distance l (> 0);
    ``magnitude_limit_mps`` the largest look-ahead point speed; ``options`` cvxopt's solver
    options (default :data:`CVXOPT_OPTIONS`).  Raises ImportError without cvxopt."""
    from cvxopt import matrix, solvers

    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    command = np.asarray(command, dtype=float).reshape(-1, 2)
    n = poses.shape[0]
    cos, sin = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    points = poses[:, :2] + lookahead_m * np.column_stack([cos, sin])
    v, w = command[:, 0], command[:, 1]
    u_hat = np.column_stack(
        [cos * v - lookahead_m * sin * w, sin * v + lookahead_m * cos * w]
    )  # (n, 2)
    speed = np.hypot(u_hat[:, 0], u_hat[:, 1])
    over = speed > magnitude_limit_mps
    u_hat[over] *= (magnitude_limit_mps / speed[over])[:, None]

    if n >= 2:
        i, j = np.triu_indices(n, k=1)
        dp = points[i] - points[j]  # (pairs, 2)
        pairs = i.shape[0]
        a = np.zeros((pairs, 2 * n))
        rows = np.arange(pairs)
        a[rows, 2 * i] = -2.0 * dp[:, 0]
        a[rows, 2 * i + 1] = -2.0 * dp[:, 1]
        a[rows, 2 * j] = 2.0 * dp[:, 0]
        a[rows, 2 * j + 1] = 2.0 * dp[:, 1]
        b = gain * (np.sum(dp * dp, axis=1) - safety_distance_m**2)
        result = solvers.qp(
            matrix(2.0 * np.eye(2 * n)),
            matrix(-2.0 * u_hat.reshape(-1)),
            matrix(a),
            matrix(b),
            options=dict(CVXOPT_OPTIONS if options is None else options),
        )
        u = np.array(result["x"]).reshape(n, 2)
    else:
        u = u_hat
    out = np.empty((n, 2))
    out[:, 0] = cos * u[:, 0] + sin * u[:, 1]
    out[:, 1] = (-sin * u[:, 0] + cos * u[:, 1]) / lookahead_m
    return out
