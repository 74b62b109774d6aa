"""Lockstep-simulator benchmark: real-time factor against the number of robots.

Run ``python -m clusterspace.bench.simulators`` (``--help`` for options).  For each robot count the
same experiment runs ``--repeats`` times through :func:`sim.runner.run_scenario` - the full
stack: 1 kHz plants (closed form where linear, RK4 elsewhere) with motor, gear-play and
encoder models, every agent loop at 100 Hz (watchdog, PID, odometry, msgpack), the
coordinator at 40 Hz (decode, cluster maps, PD controller, encode), the in-process bus and
fault layer - and the best and median real-time
factor (simulated seconds per wall second) are printed as one JSON document.

Robots start on a line and hold a formation moving at 0.1 m/s: 2 robots use the ``two``
cluster, 3 the ``three`` cluster, more the ``n`` cluster.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys

import numpy as np

from clusterspace.bench.common import SPACING_M
from clusterspace.bench.common import machine as common_machine
from coordinator.cluster import make_cluster_for
from sim.runner import run_scenario
from sim.scenario import parse_scenario

DEFAULT_COUNTS = (2, 3, 10)


def experiment(n_robots: int, duration_s: float) -> dict:
    """The benchmark scenario for ``n_robots`` (a plain mapping, as read from TOML)."""
    half_pi = math.pi / 2
    if n_robots == 3:
        poses = [[0.0, 0.3, half_pi], [-0.2, 0.0, half_pi], [0.2, -0.05, half_pi]]
        kind = "three"
    else:
        poses = [[-SPACING_M * i, 0.02 * (i % 2), half_pi] for i in range(n_robots)]
        kind = "two" if n_robots == 2 else "n"
    cluster = make_cluster_for(kind, n_robots)
    c0 = cluster.forward(np.array(poses, dtype=float).reshape(-1))[: cluster.n_pose]
    reference = {
        "kind": "line",
        "origin": [float(c0[0]), float(c0[1]) + 0.05],
        "velocity_mps": [0.0, 0.1],
        "heading_rad": float(c0[2]),
        "shape": [float(v) for v in c0[3:]],
    }
    return {
        "name": "bench-%d" % n_robots,
        "duration_s": duration_s,
        "seed": 1,
        "cluster": {"kind": kind},
        "reference": reference,
        "robots": [{"id": "r%d" % (i + 1), "pose": p} for i, p in enumerate(poses)],
    }


def machine() -> dict:
    """The machine's identity (clusterspace.bench.common.machine) plus the numpy version."""
    return dict(common_machine(), numpy=np.__version__)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--robots",
        type=int,
        nargs="+",
        default=list(DEFAULT_COUNTS),
        help="robot counts (default: %s)" % " ".join(map(str, DEFAULT_COUNTS)),
    )
    parser.add_argument(
        "--duration", type=float, default=60.0, help="simulated seconds per run (default: 60)"
    )
    parser.add_argument("--repeats", type=int, default=3, help="runs per count (default: 3)")
    args = parser.parse_args(argv)
    out = {
        "machine": machine(),
        "duration_s": args.duration,
        "physics_rate_hz": 1000.0,
        "sim_rtf": {},
    }
    for n in args.robots:
        scenario = parse_scenario(experiment(n, args.duration))
        rtf = [run_scenario(scenario).metrics["realtime_factor"] for _ in range(args.repeats)]
        out["sim_rtf"][str(n)] = {"best": max(rtf), "median": statistics.median(rtf), "runs": rtf}
    json.dump(out, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
