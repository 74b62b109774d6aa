"""Every controller drives two- and three-robot clusters on simulated EV3 robots.

The matrix of issue 5: each controller kind x {two, three} robots x {line, sinusoid, circle}
references, from an offset start (centre 10 cm and 8 cm off, heading 0.1 rad off), with and
without a push on robot 2 (1 N against its heading for 2 s), in the lockstep simulator
(velocity actuation: torque controllers through their integrator filter). Asserted through
the run's JSON metrics: the final errors (mean over the last 10 %) are small.
"""

import functools

import numpy as np
import pytest

from coordinator.cluster import make_cluster_for
from coordinator.controllers import CONTROLLER_KINDS
from coordinator.reference import make_reference
from sim.runner import run_scenario
from sim.scenario import parse_scenario

pytestmark = pytest.mark.slow

SHAPES = {"two": [0.25], "three": [0.9, 0.4, 0.4]}
#: final-error bounds: lengths (m), angles (rad)
LENGTH_TOL_M, ANGLE_TOL_RAD = 0.02, 0.03


def reference_spec(kind, cluster_kind):
    shape = SHAPES[cluster_kind]
    if kind == "line":
        return {
            "kind": "line",
            "origin_m": [0.0, 0.0],
            "velocity_mps": [0.0, 0.1],
            "heading_rad": "path",
            "shape": shape,
        }
    if kind == "sinusoid":
        return {
            "kind": "sinusoid",
            "amplitude_m": [0.5, 1.0],
            "angular_rate_radps": [0.1, 0.05],
            "shape": shape,
        }
    return {
        "kind": "circle",
        "center_m": [0.0, 0.0],
        "radius_m": 1.0,
        "angular_rate_radps": 0.08,
        "shape": shape,
    }


def scenario(controller, cluster_kind, reference, pushed, duration_s=20.0):
    n = 2 if cluster_kind == "two" else 3
    cluster = make_cluster_for(cluster_kind, n)
    spec = reference_spec(reference, cluster_kind)
    c_d = np.array(make_reference(spec, cluster.n_pose).evaluate(0.0)[0])
    offset = np.r_[0.1, -0.08, 0.1, np.zeros(cluster.n_pose - 3)]
    c0 = np.concatenate([c_d + offset, np.full(n, c_d[2])])
    poses = cluster.inverse(c0).reshape(n, 3)
    data = {
        "duration_s": duration_s,
        "seed": 1,
        "cluster": {"kind": cluster_kind},
        "robots": [
            {"id": "r%d" % (i + 1), "pose": [float(v) for v in p]} for i, p in enumerate(poses)
        ],
        "controller": {"kind": controller},
        "reference": spec,
        # the matrix checks the controllers' own convergence: the three-robot shape has
        # 15 cm body gaps, where the safety filter (on by default) shapes the turns of the
        # sinusoid; its effect is the safety tests' (tests/sim/test_safety_lockstep.py)
        "safety": {"enabled": False},
    }
    if pushed:
        data["disturbances"] = [{"robot": "r2", "start_s": 5.0, "end_s": 7.0, "force_n": -1.0}]
    return parse_scenario(data)


@functools.cache
def run(controller, cluster_kind, reference, pushed):
    """One run per case, shared by the quiet test and the pushed test's comparison."""
    return run_scenario(scenario(controller, cluster_kind, reference, pushed))


@pytest.mark.parametrize("pushed", [False, True], ids=["quiet", "pushed"])
@pytest.mark.parametrize("reference", ["line", "sinusoid", "circle"])
@pytest.mark.parametrize("cluster_kind", ["two", "three"])
@pytest.mark.parametrize("controller", CONTROLLER_KINDS)
def test_controller_converges(controller, cluster_kind, reference, pushed):
    result = run(controller, cluster_kind, reference, pushed)
    m = result.metrics
    assert m["controller"] == controller
    for name, is_angle in zip(result.names, result.angle_mask):
        tol = ANGLE_TOL_RAD if is_angle else LENGTH_TOL_M
        assert m["final_error"][name] < tol, (name, m["final_error"])
    assert m["watchdog_trips"] == {rid: 0 for rid in m["robots"]}
    if pushed:  # the push did something (the errors moved) and was rejected
        quiet = run(controller, cluster_kind, reference, False).trace
        window = (quiet.t_s >= 5.0) & (quiet.t_s < 8.0)
        assert np.all(result.trace.error[quiet.t_s < 5.0] == quiet.error[quiet.t_s < 5.0])
        assert np.max(np.abs(result.trace.error[window] - quiet.error[window])) > 1e-4
