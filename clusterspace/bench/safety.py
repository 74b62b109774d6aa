"""Safety-filter benchmark: one :meth:`coordinator.safety.SafetyFilter.step` against the
Robotarium-style anchor (one dense cvxopt QP over all pairs), in the same crowded scenes.

:func:`crowded_scene` puts ``n`` EV3 robots (body radius 0.10 m) on a jittered grid whose
look-ahead points are just farther apart than the filter's safety distance (2 x (0.10 m body +
0.05 m look-ahead) + 0.05 m margin = 0.35 m), headed roughly at the centroid and commanded
straight at it at 0.3 m/s: every neighbour's constraint acts from the first step.
:func:`closed_loop` runs the filter on such a scene, the robots following the filtered
commands exactly (ideal unicycles, 25 ms periods), and times every step; the crowd presses
together, blocks, and the deadlock bias sets it turning, so the timed steps see the
constraints the filter meets in a real crush.  :func:`anchor_times` times
``benchmarks.safety_anchor.robotarium_filter`` on the very inputs (poses, nominal commands)
of those steps, with the same safety distance between look-ahead points, gain and
look-ahead; its magnitude limit is the EV3's wheel-rim speed.

The anchor lives in ``benchmarks/`` (not part of the installed product) and needs cvxopt
(``pip install 'clusterspace[bench]'``): without either, ``safety_anchor_step_us`` is
``{"error": ...}``.
"""

from __future__ import annotations

import functools
import gc
import importlib
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from coordinator.safety import SAFETY, RobotGeometry, SafetyFilter
from coordinator.world import World
from protocol import ev3
from protocol.mathutil import integrate_arc

#: robot counts of ``safety_step_us`` / ``safety_anchor_step_us``
COUNTS = (2, 10, 100)
PERIOD_S = 0.025
NOMINAL_SPEED_MPS = 0.3
BODY_RADIUS_M = 0.10
#: grid spacing of the look-ahead points beyond the filter's safety distance, m; jitter, m
GRID_GAP_M = 0.02
GRID_JITTER_M = 0.005
HEADING_NOISE_RAD = 0.5


def settings():
    """The filter's default ``[safety]`` settings."""
    return SAFETY.parse({})


def safety_distance_m(config=None) -> float:
    """The least distance between two look-ahead points the filter keeps for two EV3
    robots (``2 (r + l) + margin``), m."""
    config = config or settings()
    return 2.0 * (BODY_RADIUS_M + config.lookahead_m) + config.margin_m


def nominal_command(poses: np.ndarray, lookahead_m: float) -> np.ndarray:
    """``(n, 2)`` ``[v_mps, w_radps]`` that move every look-ahead point straight at the
    robots' centroid (m) at 0.3 m/s (a robot already there: at rest)."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    points = poses[:, :2] + lookahead_m * np.column_stack([c, s])
    to_centre = points.mean(axis=0) - points
    dist = np.hypot(to_centre[:, 0], to_centre[:, 1])
    u = np.zeros_like(to_centre)
    moving = dist > 1e-6
    u[moving] = NOMINAL_SPEED_MPS * to_centre[moving] / dist[moving, None]
    return np.column_stack([c * u[:, 0] + s * u[:, 1], (-s * u[:, 0] + c * u[:, 1]) / lookahead_m])


def crowded_scene(n: int, seed: int, config=None) -> np.ndarray:
    """Start poses ``(n, 3)`` ``[x_m, y_m, theta_rad]`` of the crowded scene (see the module
    docstring): look-ahead points on a jittered square grid of spacing
    ``safety_distance_m() + 0.02 m``, headings at the centroid +- 0.5 rad."""
    config = config or settings()
    rng = np.random.default_rng(seed)
    cols = math.ceil(math.sqrt(n))
    spacing = safety_distance_m(config) + GRID_GAP_M
    grid = np.array([(k % cols, k // cols) for k in range(n)], dtype=float) * spacing
    points = grid + rng.uniform(-GRID_JITTER_M, GRID_JITTER_M, size=(n, 2))
    to_centre = points.mean(axis=0) - points
    theta = np.arctan2(to_centre[:, 1], to_centre[:, 0])
    theta += rng.uniform(-HEADING_NOISE_RAD, HEADING_NOISE_RAD, size=n)
    look = config.lookahead_m
    axle = points - look * np.column_stack([np.cos(theta), np.sin(theta)])
    return np.column_stack([axle, theta])


def closed_loop(n: int, seed: int, steps: int, config=None) -> dict[str, Any]:
    """Run the filter ``steps`` periods on the crowded scene ``seed`` of ``n`` robots.

    Returns ``{"times_s": [...] (wall time of each step, s), "inputs": [(poses, nominal)]
    (what each step got), "outputs": [filtered commands], "memory": the last memory}``."""
    config = config or settings()
    geometry = [RobotGeometry(body_radius_m=BODY_RADIUS_M) for _ in range(n)]
    filt = SafetyFilter(config, World())
    memory = filt.initial_memory()
    poses = crowded_scene(n, seed, config)
    filt.step(memory, poses, nominal_command(poses, config.lookahead_m), geometry)  # warm-up
    times, inputs, outputs = [], [], []
    for _ in range(steps):
        nominal = nominal_command(poses, config.lookahead_m)
        t0 = time.perf_counter()
        command, memory, _ = filt.step(memory, poses, nominal, geometry)
        times.append(time.perf_counter() - t0)
        inputs.append((poses.copy(), nominal))
        outputs.append(command)
        poses = np.array(
            [
                integrate_arc(x, y, q, v * PERIOD_S, w * PERIOD_S)
                for (x, y, q), (v, w) in zip(poses.tolist(), command.tolist())
            ]
        )
    return {"times_s": times, "inputs": inputs, "outputs": outputs, "memory": memory}


def load_anchor():
    """``benchmarks.safety_anchor.robotarium_filter``, from the source checkout this package
    sits in when ``benchmarks`` is not importable as it is; ImportError when neither works
    (an installed package has no ``benchmarks/``) or cvxopt is missing."""
    try:
        module = importlib.import_module("benchmarks.safety_anchor")
    except ImportError:
        root = Path(__file__).resolve().parents[2]
        if not (root / "benchmarks" / "safety_anchor.py").is_file():
            raise ImportError(
                "benchmarks/safety_anchor.py is only in a source checkout of clusterspace"
            ) from None
        sys.path.insert(0, str(root))
        try:
            module = importlib.import_module("benchmarks.safety_anchor")
        finally:
            sys.path.remove(str(root))
    importlib.import_module("cvxopt")  # its ImportError says what is missing
    return module.robotarium_filter


def anchor_times(robotarium_filter, inputs, config=None) -> list[float]:
    """Wall times (s) of the anchor on each ``(poses, nominal)`` of ``inputs``."""
    config = config or settings()
    distance = safety_distance_m(config)
    limit = ev3.WHEEL_RADIUS_M * ev3.MAX_WHEEL_SPEED_RADPS
    robotarium_filter(*inputs[0], distance, config.gain, config.lookahead_m, limit)  # warm-up
    times = []
    for poses, nominal in inputs:
        t0 = time.perf_counter()
        robotarium_filter(poses, nominal, distance, config.gain, config.lookahead_m, limit)
        times.append(time.perf_counter() - t0)
    return times


def plan(quick: bool) -> dict[int, tuple[int, int, int]]:
    """Per robot count: ``(scenes, filter steps per scene, anchor steps per scene)``."""
    if quick:
        return {2: (2, 50, 20), 10: (2, 30, 10), 100: (1, 16, 3)}
    return {2: (4, 150, 50), 10: (4, 100, 25), 100: (4, 25, 5)}


def _pcts_us(times_s) -> dict:
    arr = np.asarray(times_s, dtype=float) * 1e6
    return {
        "p50": round(float(np.median(arr)), 1),
        "p99": round(float(np.percentile(arr, 99)), 1),
        "steps": int(arr.size),
    }


@functools.lru_cache(maxsize=1)
def closed_loops(quick: bool) -> dict[int, tuple[list[float], list]]:
    """Per robot count of :func:`plan`: ``(times_s, anchor_inputs)``, every timed step of
    our filter over the count's scenes (the heap collected and frozen before each, as in the
    coordinator service) and the inputs the anchor is timed on (every k-th step's).
    Cached: ``safety_step_us`` and ``safety_anchor_step_us`` of one run share it."""
    from clusterspace.services import settle_heap

    out = {}
    for n, (scenes, steps, anchor_steps) in plan(quick).items():
        times, inputs = [], []
        stride = max(1, steps // anchor_steps)
        for seed in range(scenes):
            settle_heap()  # as the coordinator service does before its loop
            try:
                run = closed_loop(n, seed, steps)
            finally:
                gc.unfreeze()
            times += run["times_s"]
            inputs += run["inputs"][::stride][:anchor_steps]
        out[n] = (times, inputs)
    return out


def safety_step_us(quick: bool, progress=lambda text: None) -> dict:
    """``{"2": {"p50", "p99", "steps"}, "10": ..., "100": ...}``: our filter's step, us."""
    progress("safety filter, %s robots" % "/".join(str(n) for n in COUNTS))
    return {str(n): _pcts_us(times) for n, (times, _) in closed_loops(quick).items()}


def safety_anchor_step_us(quick: bool, progress=lambda text: None) -> dict:
    """The same keys for the Robotarium-style anchor (plus ``pairs``, its QP's rows), timed
    on our filter's closed-loop inputs; ``{"error": ...}`` when it cannot run."""
    try:
        anchor = load_anchor()
    except ImportError as exc:
        return {"error": "the Robotarium-style anchor cannot run: %s" % exc}
    out: dict[str, Any] = {}
    for n, (_, inputs) in closed_loops(quick).items():
        progress("Robotarium-style anchor, %d robots" % n)
        out[str(n)] = dict(_pcts_us(anchor_times(anchor, inputs)), pairs=n * (n - 1) // 2)
    return out
