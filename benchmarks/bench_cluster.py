"""Cluster-kinematics benchmark: cost of ``forward`` and of ``J^-1 c_dot`` against n.

Run ``python -m benchmarks.bench_cluster`` (``--help`` for options).  Prints one JSON
document: per cluster kind, robot count ``n`` and operation, the median time of one call
(over ``--repeats`` batches timed with ``time.perf_counter``; each batch is sized to last
about ``--batch-ms``) and that time divided by ``n``.  Operations:

* ``forward`` - ``c = f(r)``;
* ``jacobian_inverse_apply`` - ``r_dot = J^-1(r) c_dot`` without forming ``J^-1`` (O(n));
* ``dense_jacobian_inverse_matvec`` - ``jacobian_inverse(r) @ c_dot``, for comparison
  (building the 3n x 3n matrix is O(n^2)).

The robots are placed at random (seeded) positions with robot 1 well away from the centroid.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from coordinator.cluster import ClusterDefinition, NRobotCluster, ThreeRobotCluster

DEFAULT_SIZES = (3, 10, 100, 1000, 10000)


def _config(cluster: ClusterDefinition, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A seeded non-singular robot vector and a cluster-rate vector for ``cluster``."""
    rng = np.random.default_rng(seed)
    n = cluster.n_robots
    r = np.empty(3 * n)
    r[0::3] = rng.uniform(-5.0, 5.0, n)
    r[1::3] = rng.uniform(-5.0, 5.0, n)
    r[2::3] = rng.uniform(-np.pi, np.pi, n)
    r[0] += 20.0  # robot 1 far from the centroid (and the triangle far from collinear)
    r[1] += 7.0
    if cluster.is_singular(r):
        raise RuntimeError("benchmark configuration is singular; change the seed")
    return r, rng.normal(size=3 * n)


def _dense(cluster: ClusterDefinition, r: np.ndarray, c_dot: np.ndarray) -> np.ndarray:
    return cluster.jacobian_inverse(r) @ c_dot


def time_call(fn: Callable[[], Any], repeats: int, batch_s: float) -> float:
    """Median seconds per call of ``fn`` over ``repeats`` batches of ~``batch_s`` each."""
    fn()  # warm-up
    inner = 1
    while True:
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        elapsed = time.perf_counter() - start
        if elapsed >= batch_s or inner >= 1 << 20:
            break
        inner *= 2
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - start) / inner)
    return statistics.median(samples)


def run(sizes: tuple[int, ...], repeats: int, batch_s: float, seed: int, dense_max_n: int):
    results = []
    cases: list[tuple[str, ClusterDefinition]] = []
    for n in sizes:
        if n == 3:
            cases.append(("three", ThreeRobotCluster()))
        cases.append(("n", NRobotCluster(n)))
    for kind, cluster in cases:
        n = cluster.n_robots
        r, c_dot = _config(cluster, seed)
        ops: list[tuple[str, Callable[[], Any]]] = [
            ("forward", functools.partial(cluster.forward, r)),
            ("jacobian_inverse_apply", functools.partial(cluster.jacobian_inverse_apply, r, c_dot)),
        ]
        if n <= dense_max_n:
            dense = functools.partial(_dense, cluster, r, c_dot)
            ops.append(("dense_jacobian_inverse_matvec", dense))
        for op, fn in ops:
            seconds = time_call(fn, repeats, batch_s)
            results.append(
                {
                    "cluster": kind,
                    "n": n,
                    "op": op,
                    "median_us": round(seconds * 1e6, 3),
                    "us_per_robot": round(seconds * 1e6 / n, 4),
                }
            )
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.bench_cluster", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--sizes",
        type=lambda s: tuple(int(v) for v in s.split(",")),
        default=DEFAULT_SIZES,
        help="comma-separated robot counts (default %(default)s)",
    )
    parser.add_argument("--repeats", type=int, default=51, help="timed batches (default 51)")
    parser.add_argument(
        "--batch-ms", type=float, default=5.0, help="minimum batch length, ms (default 5)"
    )
    parser.add_argument("--seed", type=int, default=1, help="configuration seed (default 1)")
    parser.add_argument(
        "--dense-max-n",
        type=int,
        default=1000,
        help="largest n for the dense J^-1 comparison (default 1000)",
    )
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.batch_ms <= 0 or any(n < 2 for n in args.sizes):
        parser.error("--repeats must be >= 1, --batch-ms > 0 and every size >= 2")
    report = {
        "benchmark": "cluster kinematics",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpus": os.cpu_count(),
        "repeats": args.repeats,
        "batch_ms": args.batch_ms,
        "results": run(args.sizes, args.repeats, args.batch_ms / 1e3, args.seed, args.dense_max_n),
    }
    json.dump(report, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
