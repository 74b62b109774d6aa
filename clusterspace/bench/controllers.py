"""Controller step-time benchmark: median and p99 of one ``step`` for every controller kind.

Run ``python -m clusterspace.bench.controllers`` (``--help`` for options); prints one JSON
document.  Each controller closes the loop around ideal unicycles (the robots follow the
commanded twists exactly; torque controllers run behind their integrator filter, as for
velocity-driven agents) from an offset start on a line moving at 0.1 m/s, so the timed
steps see realistic, changing states; every ``step`` call is timed with
``time.perf_counter``.  The MPC is timed in its one-step gains mode (the thesis's) and in
horizon mode for N = 1, 10 and 20.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time

import numpy as np

from coordinator.cluster import make_cluster_for
from coordinator.controllers import Measurement, make_controller
from coordinator.reference import make_reference
from protocol.mathutil import integrate_arc

HALF_PI = math.pi / 2
START = {
    "two": [0.2, 0.0, HALF_PI, 0.0, 0.0, HALF_PI],
    "three": [0.0, 0.35, HALF_PI, -0.2, 0.0, HALF_PI, 0.2, -0.05, HALF_PI],
}
SHAPE = {"two": [0.25], "three": [0.9, 0.4, 0.4]}
ORIGIN = {"two": [0.3, 0.0], "three": [0.1, 0.2]}
CASES = (
    ("pd", {"kind": "pd"}),
    ("bafc", {"kind": "bafc"}),
    ("kinematic", {"kind": "kinematic"}),
    ("smc", {"kind": "smc"}),
    ("asmc", {"kind": "asmc"}),
    ("fasmc", {"kind": "fasmc"}),
    ("mpc_gains_n1", {"kind": "mpc", "mode": "gains"}),
    ("mpc_n1", {"kind": "mpc", "mode": "horizon", "horizon": 1}),
    ("mpc_n10", {"kind": "mpc", "mode": "horizon", "horizon": 10}),
    ("mpc_n20", {"kind": "mpc", "mode": "horizon", "horizon": 20}),
)


def time_steps(spec: dict, kind: str, steps: int, dt_s: float = 0.025) -> list[float]:
    """Per-step wall times (s) of ``steps`` closed-loop steps of the controller ``spec``."""
    cluster = make_cluster_for(kind, len(START[kind]) // 3)
    controller = make_controller(spec, cluster)
    reference = make_reference(
        {
            "kind": "line",
            "origin_m": ORIGIN[kind],
            "velocity_mps": [0.0, 0.1],
            "heading_rad": HALF_PI,
            "shape": SHAPE[kind],
        },
        cluster.n_pose,
    )
    r = np.array(START[kind], dtype=float)
    twist = np.zeros(2 * cluster.n_robots)
    memory = controller.initial_memory()
    times = []
    for k in range(steps):
        sample = reference.evaluate(k * dt_s)
        t0 = time.perf_counter()
        command, memory, _ = controller.step(memory, Measurement(r, twist), sample, dt_s)
        times.append(time.perf_counter() - t0)
        for i, (v, w) in enumerate(command):
            r[3 * i : 3 * i + 3] = integrate_arc(*r[3 * i : 3 * i + 3], v * dt_s, w * dt_s)
        twist = np.asarray(command, dtype=float).reshape(-1)
    return times


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--steps", type=int, default=600, help="closed-loop steps per case (default: 600 = 15 s)"
    )
    args = parser.parse_args(argv)
    out = {
        "machine": {"python": platform.python_version(), "numpy": np.__version__},
        "steps": args.steps,
        "controller_step_us": {},
    }
    for name, spec in CASES:
        for kind in ("two", "three"):
            times = time_steps(spec, kind, args.steps)[20:]  # drop warm-up (imports, caches)
            out["controller_step_us"]["%s/%s" % (name, kind)] = {
                "p50": round(statistics.median(times) * 1e6, 1),
                "p99": round(float(np.percentile(times, 99)) * 1e6, 1),
            }
    json.dump(out, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
