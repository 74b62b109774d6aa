"""Resilience sweep: every controller over a grid of network loss and delay, lockstep.

:func:`run_sweep` takes a base scenario (default ``sim/scenarios/line-pd.toml``, the thesis's
two-robot line: ``x_c = 0.3 m``, ``y_c = 0.1 t m``, ``Q_c = pi/2``, ``d_c = 0.25 m``) and
runs one lockstep simulation (:func:`sim.runner.run_scenario`) per cell
``(controller, loss, delay)``.  In every cell:

* the base scenario's own ``[[faults]]`` are removed, and so are its ``[[disturbances]]``
  unless ``keep_disturbances`` (the network is the only thing the sweep varies);
* the controller is ``{"kind": kind, "actuation": "velocity"}`` - commands go over the
  faulty links as twists to the agents' wheel PIDs, the way live agents are driven (torque
  controllers through their integrator filter); the base scenario's gains are kept for its
  own controller kind only;
* one fault window per robot from 0 s to past the end of the run, ``direction = "both"``,
  with ``loss`` (independent Bernoulli, long-run mean), ``delay_s`` and
  ``jitter_s = jitter_fraction * delay_s`` (uniform +-jitter, never reordering by itself;
  ``protocol/faults.py``).  Every robot's link, both directions, the whole run.
* the seed is fixed per ``(loss, delay)`` (:func:`cell_seed`): the same for every
  controller, so controllers meet the same random losses (every robot's link traffic is
  the same 40 Hz states + 40 Hz commands whatever the controller), and the grid is
  reproducible bit for bit.

Formation error, from ground truth (``RunResult.trace.error``, reference minus truth at
every coordinator tick, angles wrapped), per sample:

* centre error ``hypot(e_x_c, e_y_c)``, m;
* heading error ``|e_Q_c|``, rad;
* shape error: ``|e_d_c|`` for two robots, m (for larger clusters the Euclidean norm of the
  shape-variable errors, mixed units);

and per cell, per error: ``rms`` - root mean square over the samples with
``t >= settle_s`` (default 10 s: the initial formation error is not the network's doing);
``final`` - mean over the samples of the last ``final_window_s`` (default 2 s).

A cell also reports the watchdog trips (per robot and total), ``completed`` (the run
returned and every error sample is finite; otherwise ``error`` says why), ``diverged``
(completed and a final centre error above :data:`DIVERGED_CENTRE_M` or a final shape
error above :data:`DIVERGED_SHAPE_M`, or not completed), the fraction of coordinator ticks
in ``degraded`` mode, the network counters over every link and direction (``sent``,
``delivered``, ``dropped``, ``duplicated`` and ``in_flight`` = frames still held by the
delay queues at the end, non-zero only when frames are being delayed), the frames the
receivers rejected, the peak commands sent (``max_abs_control``: ``v_mps``, ``w_radps``), the
fraction of agent ticks whose wheel set-points were scaled down to the wheel-speed limit
(``saturated_fraction``, per robot), and the cell's wall time (the only value that differs
between two runs).

Cells run in a ``multiprocessing`` pool (spawn start method, ``workers`` processes,
default 2); the result does not depend on the number of workers.

CLI: ``python -m sim.sweep --help`` (writes the JSON, the figures of :mod:`sim.sweep` and
the section "Lockstep sweep: loss and delay" of ``docs/resilience.md``).
"""

from __future__ import annotations

import argparse
import copy
import datetime
import json
import math
import multiprocessing
import os
import platform
import shlex
import subprocess
import sys
import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from coordinator.controllers import CONTROLLER_KINDS
from protocol.errors import ConfigError
from sim.catalog import resolve
from sim.runner import run_scenario
from sim.scenario import apply_overrides, parse_scenario, read_toml

__all__ = [
    "DEFAULT_CONTROLLERS",
    "DEFAULT_DELAY_S",
    "DEFAULT_LOSS",
    "DEFAULT_SCENARIO",
    "DIVERGED_CENTRE_M",
    "DIVERGED_SHAPE_M",
    "cell_seed",
    "formation_errors",
    "main",
    "run_sweep",
    "write_doc_section",
    "write_figures",
]

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: the thesis's two-robot line (x_c = 0.3, y_c = 0.1 t, Q_c = pi/2, d_c = 0.25)
DEFAULT_SCENARIO = resolve("line-pd")
DEFAULT_CONTROLLERS = ("pd", "bafc", "kinematic", "smc", "asmc", "fasmc", "mpc")
#: loss probabilities (fractions) and one-way delays (s) of the default grid
DEFAULT_LOSS = (0.0, 0.1, 0.2, 0.3, 0.4)
DEFAULT_DELAY_S = (0.0, 0.05, 0.1, 0.15, 0.2)
DEFAULT_DURATION_S = 60.0
DEFAULT_SETTLE_S = 10.0
DEFAULT_FINAL_WINDOW_S = 2.0
DEFAULT_JITTER_FRACTION = 0.2
#: a completed cell whose final centre (or shape) error exceeds this has lost the formation
DIVERGED_CENTRE_M = 0.1
DIVERGED_SHAPE_M = 0.1
#: keys of the base scenario the sweep sets itself (``--set`` may not touch them)
_OWN_KEYS = ("controller.kind", "controller.actuation", "faults", "duration_s", "seed")
#: errors reported per cell: (key, unit)
ERRORS = (("centre", "m"), ("heading", "rad"), ("shape", "m"))


# -- one cell ----------------------------------------------------------------------------------
def cell_seed(base_seed: int, loss: float, delay_s: float) -> int:
    """The scenario seed of the cell ``(loss, delay_s)``: a CRC32 of the three values.

    Independent of the controller and of the cell's position in the grid, so adding a
    controller, a loss or a delay to the grid does not change the other cells.
    """
    text = "%d-%.6f-%.6f" % (base_seed, loss, delay_s)
    return zlib.crc32(text.encode("ascii"))


def formation_errors(
    t_s: np.ndarray,
    error: np.ndarray,
    names: Sequence[str],
    settle_s: float,
    final_window_s: float,
) -> dict[str, dict[str, float | None]]:
    """RMS and final centre, heading and shape errors of one run.

    Takes the sample times ``t_s`` (k,), the error trace ``error`` (k, n_pose) (reference
    minus truth, angles wrapped) with the cluster variable ``names`` (``x_c, y_c, Q_c``
    first, then the shape variables), the settling window ``settle_s`` and the final window
    ``final_window_s``.  Returns ``{"rms": {"centre": m, "heading": rad, "shape": m},
    "final": {...}}``; a value is None when it is not finite (a diverged run).
    """
    names = list(names)
    ix, iy, iq = names.index("x_c"), names.index("y_c"), names.index("Q_c")
    shape_idx = [j for j in range(len(names)) if j not in (ix, iy, iq)]
    per_sample = {
        "centre": np.hypot(error[:, ix], error[:, iy]),
        "heading": np.abs(error[:, iq]),
        "shape": np.sqrt(np.sum(error[:, shape_idx] ** 2, axis=1)),
    }
    settled = t_s >= settle_s - 1e-9
    final = t_s >= t_s[-1] - final_window_s + 1e-9 if len(t_s) else settled
    out: dict[str, dict[str, float | None]] = {"rms": {}, "final": {}}
    for key, e in per_sample.items():
        rms = math.sqrt(float(np.mean(e[settled] ** 2))) if settled.any() else math.nan
        fin = float(np.mean(e[final])) if final.any() else math.nan
        out["rms"][key] = rms if math.isfinite(rms) else None
        out["final"][key] = fin if math.isfinite(fin) else None
    return out


def _cell_data(
    base: Mapping[str, Any],
    kind: str,
    loss: float,
    delay_s: float,
    duration_s: float,
    jitter_fraction: float,
    overrides: Sequence[str],
    keep_disturbances: bool,
    delay_compensation: bool | None = None,
) -> dict[str, Any]:
    """The scenario mapping of one cell (see the module docstring).

    ``delay_compensation`` None leaves ``[cluster].delay_compensation`` to the base
    scenario and the overrides; True or False sets it.
    """
    data = copy.deepcopy(dict(base))
    data.pop("faults", None)
    if not keep_disturbances:
        data.pop("disturbances", None)
    base_controller = dict(data.get("controller", {"kind": "pd"}))
    if base_controller.get("kind", "pd") == kind:
        controller = base_controller
    else:
        controller = {"kind": kind}
    controller["kind"] = kind
    controller["actuation"] = "velocity"
    data["controller"] = controller
    data["duration_s"] = float(duration_s)
    data = apply_overrides(data, overrides)
    if delay_compensation is not None:
        cluster = data.setdefault("cluster", {})
        if not isinstance(cluster, dict):
            raise ConfigError("[cluster] must be a table")
        cluster["delay_compensation"] = bool(delay_compensation)
    data["seed"] = cell_seed(int(base.get("seed", 0)), loss, delay_s)
    if loss > 0.0 or delay_s > 0.0:
        data["faults"] = [
            {
                "robot": robot["id"],
                "start_s": 0.0,
                # past the end: the agents never clear it during the run
                "end_s": float(duration_s) + 1.0,
                "direction": "both",
                "loss": float(loss),
                "delay_s": float(delay_s),
                "jitter_s": float(jitter_fraction * delay_s),
            }
            for robot in data.get("robots", [])
            if isinstance(robot, Mapping) and "id" in robot
        ]
    return data


def _run_cell(job: tuple) -> dict[str, Any]:
    """Run one cell (in a worker process); return its result dict (JSON-ready)."""
    data, kind, loss, delay_s, jitter_s, settle_s, final_window_s = job
    wall_start = time.perf_counter()
    scenario = parse_scenario(data, source="sweep")
    cell: dict[str, Any] = {
        "controller": kind,
        "loss": loss,
        "delay_s": delay_s,
        "jitter_s": jitter_s,
        # None: a scenario schema without the key (older coordinators)
        "delay_compensation": getattr(scenario, "delay_compensation", None),
        "seed": data["seed"],
        "completed": False,
        "error": None,
    }
    try:
        result = run_scenario(scenario)
    except Exception as exc:  # a cell that crashes is a result, not the end of the sweep
        cell.update(
            diverged=True,
            rms={k: None for k, _ in ERRORS},
            final={k: None for k, _ in ERRORS},
            watchdog_trips={},
            watchdog_trips_total=None,
            degraded_fraction=None,
            network=None,
            rejected=None,
            max_abs_control=None,
            saturated_fraction=None,
            error="%s: %s" % (type(exc).__name__, exc),
            wall_time_s=round(time.perf_counter() - wall_start, 3),
        )
        return cell
    trace, metrics = result.trace, result.metrics
    errors = formation_errors(trace.t_s, trace.error, result.names, settle_s, final_window_s)
    finite = bool(np.all(np.isfinite(trace.error)))
    network = dict(metrics["network"])
    network["in_flight"] = (
        network["sent"] - network["dropped"] + network["duplicated"] - network["delivered"]
    )
    fin = errors["final"]
    completed = finite
    diverged = (
        (not completed)
        or (fin["centre"] or 0.0) > DIVERGED_CENTRE_M
        or (fin["shape"] or 0.0) > DIVERGED_SHAPE_M
    )
    modes = trace.mode
    cell.update(
        completed=completed,
        error=None if finite else "non-finite formation error",
        diverged=bool(diverged),
        rms=errors["rms"],
        final=errors["final"],
        watchdog_trips=dict(metrics["watchdog_trips"]),
        watchdog_trips_total=int(sum(metrics["watchdog_trips"].values())),
        degraded_fraction=(sum(1 for m in modes if m == "degraded") / len(modes)) if modes else 0.0,
        network=network,
        rejected=metrics["rejected"],
        max_abs_control=dict(metrics["max_abs_control"]),
        saturated_fraction=dict(metrics["saturated_fraction"]),
        wall_time_s=round(time.perf_counter() - wall_start, 3),
    )
    return cell


# -- the grid ----------------------------------------------------------------------------------
def _read_scenario_file(path: str) -> dict[str, Any]:
    return read_toml(path, "scenario")


def _check_grid(
    controllers: Sequence[str],
    loss: Sequence[float],
    delay_s: Sequence[float],
    duration_s: float,
    settle_s: float,
    final_window_s: float,
    jitter_fraction: float,
    workers: int,
) -> None:
    if not controllers:
        raise ConfigError("the sweep needs at least one controller")
    for kind in controllers:
        if kind not in CONTROLLER_KINDS:
            raise ConfigError(
                "unknown controller %r (known: %s)" % (kind, ", ".join(CONTROLLER_KINDS))
            )
    if len(set(controllers)) != len(controllers):
        raise ConfigError("controllers must not repeat, got %s" % ", ".join(controllers))
    for name, values, top in (("loss", loss, 1.0), ("delay_s", delay_s, None)):
        if not values:
            raise ConfigError("%s needs at least one value" % name)
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError("%s values must be finite numbers, got %r" % (name, v))
            if v < 0.0 or (top is not None and v >= top):
                raise ConfigError(
                    "%s values must be >= 0%s, got %r"
                    % (name, "" if top is None else " and < %g" % top, v)
                )
        if len(set(values)) != len(values):
            raise ConfigError("%s values must not repeat" % name)
    if not (isinstance(duration_s, (int, float)) and duration_s > 0.0):
        raise ConfigError("duration_s must be > 0, got %r" % (duration_s,))
    if not 0.0 <= settle_s < duration_s:
        raise ConfigError("settle_s must be in [0, duration_s), got %r" % (settle_s,))
    if not 0.0 < final_window_s <= duration_s:
        raise ConfigError("final_window_s must be in (0, duration_s], got %r" % (final_window_s,))
    if not 0.0 <= jitter_fraction:
        raise ConfigError("jitter_fraction must be >= 0, got %r" % (jitter_fraction,))
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError("workers must be an integer >= 1, got %r" % (workers,))


def run_sweep(
    scenario_path: str = DEFAULT_SCENARIO,
    controllers: Sequence[str] = DEFAULT_CONTROLLERS,
    loss: Sequence[float] = DEFAULT_LOSS,
    delay_s: Sequence[float] = DEFAULT_DELAY_S,
    duration_s: float = DEFAULT_DURATION_S,
    overrides: Sequence[str] = (),
    settle_s: float = DEFAULT_SETTLE_S,
    final_window_s: float = DEFAULT_FINAL_WINDOW_S,
    jitter_fraction: float = DEFAULT_JITTER_FRACTION,
    keep_disturbances: bool = False,
    workers: int = 2,
    compare_delay_compensation: bool = False,
    progress: Callable[[dict[str, Any], int, int], None] | None = None,
) -> dict[str, Any]:
    """Run every ``(controller, loss, delay)`` cell; return the sweep as a JSON-ready dict.

    Takes the base scenario file ``scenario_path``, the ``controllers`` (kinds of
    :data:`coordinator.controllers.CONTROLLER_KINDS`), the ``loss`` probabilities
    (fractions in [0, 1)) and one-way ``delay_s`` values (s), the simulated ``duration_s``
    of every run, ``overrides`` (``--set key=value`` strings applied to every cell's
    scenario, after the sweep chose its controller; they may not set
    ``controller.kind``, ``controller.actuation``, ``faults``, ``duration_s`` or ``seed``),
    the RMS settling window ``settle_s`` and final window ``final_window_s`` (s), the jitter
    as a fraction of the delay, whether to keep the base scenario's disturbances, the number
    of worker processes, ``compare_delay_compensation`` (run every cell twice, with the
    coordinator's ``[cluster].delay_compensation`` off and on; the same seed for both), and
    an optional ``progress(cell, done, total)`` callback.

    Returns ``{"config": {...}, "code": {...} (:func:`code_state`), "date_utc": start,
    "machine": text, "cells": [cell, ...], "wall_time_s": s}``; ``cells`` in grid
    order (controller, then delay compensation off/on when compared, then loss, then delay),
    each as described in the module docstring.
    Every cell's scenario is validated before any runs (ConfigError names the problem).
    """
    controllers = tuple(controllers)
    loss = tuple(float(v) for v in loss)
    delay_s = tuple(float(v) for v in delay_s)
    _check_grid(
        controllers, loss, delay_s, duration_s, settle_s, final_window_s, jitter_fraction, workers
    )
    own_keys = _OWN_KEYS + (("cluster.delay_compensation",) if compare_delay_compensation else ())
    for item in overrides:
        path = item.partition("=")[0].strip()
        for own in own_keys:
            if path == own or path.startswith(own + "."):
                raise ConfigError(
                    "--set %r: the sweep sets %s itself (use its options)" % (item, own)
                )
    base = _read_scenario_file(scenario_path)
    compensations: tuple[bool | None, ...] = (
        (False, True) if compare_delay_compensation else (None,)
    )
    jobs = []
    effective = set()
    for kind in controllers:
        for comp in compensations:
            for p in loss:
                for d in delay_s:
                    data = _cell_data(
                        base,
                        kind,
                        p,
                        d,
                        duration_s,
                        jitter_fraction,
                        overrides,
                        keep_disturbances,
                        comp,
                    )
                    try:
                        scenario = parse_scenario(data, source=scenario_path)
                    except ConfigError as exc:
                        raise ConfigError(
                            "cell %s, loss %g, delay %g s: %s" % (kind, p, d, exc)
                        ) from exc
                    effective.add(
                        (
                            getattr(scenario, "delay_compensation", None),
                            getattr(scenario, "degraded_mode", None),
                        )
                    )
                    jobs.append((data, kind, p, d, jitter_fraction * d, settle_s, final_window_s))
    code = code_state()  # before the workers import the code
    started = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    wall_start = time.perf_counter()
    cells: list[dict[str, Any]] = []
    if workers == 1:
        for job in jobs:
            cells.append(_run_cell(job))
            if progress is not None:
                progress(cells[-1], len(cells), len(jobs))
    else:
        context = multiprocessing.get_context("spawn")
        with context.Pool(processes=workers) as pool:
            for cell in pool.imap(_run_cell, jobs, chunksize=1):
                cells.append(cell)
                if progress is not None:
                    progress(cell, len(cells), len(jobs))
    config = {
        "scenario": os.path.relpath(scenario_path, _ROOT)
        if os.path.abspath(scenario_path).startswith(_ROOT + os.sep)
        else scenario_path,
        "scenario_name": base.get("name", os.path.splitext(os.path.basename(scenario_path))[0]),
        "base_seed": int(base.get("seed", 0)),
        "controllers": list(controllers),
        "actuation": "velocity",
        "loss": list(loss),
        "delay_s": list(delay_s),
        "jitter_fraction": jitter_fraction,
        "direction": "both",
        "duration_s": float(duration_s),
        "settle_s": float(settle_s),
        "final_window_s": float(final_window_s),
        "keep_disturbances": bool(keep_disturbances),
        "overrides": list(overrides),
        "workers": workers,
        # the values swept ([False, True]), or None: not compared (see "coordinator")
        "compare_delay_compensation": [False, True] if compare_delay_compensation else None,
        # the coordinator settings in force: delay_compensation / degraded_mode (one value
        # each, or a list when they differ between cells; None: not in the schema)
        "coordinator": {
            "delay_compensation": _one_or_all(v for v, _ in effective),
            "degraded_mode": _one_or_all(m for _, m in effective),
        },
        "diverged_centre_m": DIVERGED_CENTRE_M,
        "diverged_shape_m": DIVERGED_SHAPE_M,
    }
    return {
        "config": config,
        "code": code,
        "date_utc": started,
        "machine": _machine(),
        "cells": cells,
        "wall_time_s": round(time.perf_counter() - wall_start, 2),
    }


def code_state() -> dict[str, Any]:
    """The code the runs used: ``{"commit": HEAD or None, "uncommitted": [paths]}``.

    ``uncommitted`` lists the files of ``protocol/``, ``agents/``, ``coordinator/`` and
    ``sim/`` that differ from HEAD (read-only ``git rev-parse`` / ``git diff --name-only``);
    both None when git is not available.
    """

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", *args], cwd=_ROOT, capture_output=True, text=True, timeout=20
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout if done.returncode == 0 else None

    head = git("rev-parse", "HEAD")
    changed = git("diff", "--name-only", "HEAD", "--", "protocol", "agents", "coordinator", "sim")
    return {
        "commit": head.strip() if head else None,
        "uncommitted": None if changed is None else sorted(changed.split()),
    }


def _one_or_all(values: Any) -> Any:
    distinct = sorted(set(values), key=repr)
    return distinct[0] if len(distinct) == 1 else distinct


# -- figures -----------------------------------------------------------------------------------
#: (error key, which statistic, title, unit factor, unit label) of the heatmaps
_PANELS = (
    ("shape", "rms", "RMS shape error |e_d_c|", 1e3, "mm"),
    ("shape", "final", "final shape error |e_d_c|", 1e3, "mm"),
    ("centre", "rms", "RMS centre error", 1e3, "mm"),
    ("centre", "final", "final centre error", 1e3, "mm"),
    ("heading", "rms", "RMS heading error |e_Q_c|", 1e3, "mrad"),
    ("heading", "final", "final heading error |e_Q_c|", 1e3, "mrad"),
)


def _variants(sweep: Mapping[str, Any]) -> list[tuple[str, bool | None]]:
    """``(label, delay_compensation)`` of each sub-grid: two when compared, else one."""
    if sweep["config"].get("compare_delay_compensation"):
        return [("compensation off", False), ("compensation on", True)]
    return [("", None)]


def _cells_of(sweep: Mapping[str, Any], kind: str, comp: bool | None) -> list[dict]:
    return [
        c
        for c in sweep["cells"]
        if c["controller"] == kind and (comp is None or c.get("delay_compensation") == comp)
    ]


def _find(
    sweep: Mapping[str, Any], kind: str, comp: bool | None, loss: float, delay_s: float
) -> dict:
    (cell,) = [
        c for c in _cells_of(sweep, kind, comp) if c["loss"] == loss and c["delay_s"] == delay_s
    ]
    return cell


def _grid(
    sweep: Mapping[str, Any], kind: str, error: str, stat: str, comp: bool | None = None
) -> np.ndarray:
    """(n_loss, n_delay) array of one statistic of one controller (NaN where None)."""
    cfg = sweep["config"]
    out = np.full((len(cfg["loss"]), len(cfg["delay_s"])), np.nan)
    for cell in _cells_of(sweep, kind, comp):
        i, j = cfg["loss"].index(cell["loss"]), cfg["delay_s"].index(cell["delay_s"])
        value = cell[stat][error]
        out[i, j] = np.nan if value is None else value
    return out


def _fmt_number(value: float) -> str:
    if not math.isfinite(value):
        return "n/a"
    if value >= 100:
        return "%.0f" % value
    if value >= 10:
        return "%.1f" % value
    return "%.2f" % value


def _heatmap_name(kind: str, comp: bool | None) -> str:
    if comp is None:
        return "heatmap-%s.png" % kind
    return "heatmap-%s-comp-%s.png" % (kind, "on" if comp else "off")


def write_figures(sweep: Mapping[str, Any], out_dir: str) -> list[str]:
    """Write the sweep's figures (PNG, matplotlib Agg) into ``out_dir``; return their paths.

    Per controller ``heatmap-<kind>.png`` (``heatmap-<kind>-comp-off.png`` and ``-on.png``
    when delay compensation was compared): loss (rows) x delay (columns) heatmaps of the
    RMS and final shape, centre and heading errors, the value written in every cell; one
    logarithmic colour scale per panel type, shared by all controllers.  ``summary.png``:
    RMS shape and centre errors against delay, one panel per loss, one line per controller
    (dashed: compensation off).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    os.makedirs(out_dir, exist_ok=True)
    cfg = sweep["config"]
    kinds = cfg["controllers"]
    variants = _variants(sweep)
    loss_pct = [round(100 * v, 3) for v in cfg["loss"]]
    delay_ms = [round(1000 * v, 3) for v in cfg["delay_s"]]
    paths = []

    norms = {}
    for error, stat, _title, factor, _unit in _PANELS:
        values = np.concatenate(
            [
                _grid(sweep, k, error, stat, comp).ravel() * factor
                for k in kinds
                for _, comp in variants
            ]
        )
        values = values[np.isfinite(values) & (values > 0)]
        lo = float(values.min()) if len(values) else 1e-3
        hi = float(values.max()) if len(values) else 1.0
        norms[(error, stat)] = LogNorm(vmin=lo, vmax=max(hi, lo * 10))

    for kind in kinds:
        for label, comp in variants:
            fig, axes = plt.subplots(3, 2, figsize=(10, 11.5))
            for ax, (error, stat, title, factor, unit) in zip(axes.ravel(), _PANELS):
                grid = _grid(sweep, kind, error, stat, comp) * factor
                norm = norms[(error, stat)]
                shown = np.where(np.isfinite(grid), np.maximum(grid, norm.vmin), np.nan)
                image = ax.imshow(shown, origin="lower", aspect="auto", cmap="viridis", norm=norm)
                for i in range(grid.shape[0]):
                    for j in range(grid.shape[1]):
                        value = grid[i, j]
                        shade = norm(max(value, norm.vmin)) if math.isfinite(value) else 0.0
                        ax.text(
                            j,
                            i,
                            _fmt_number(value),
                            ha="center",
                            va="center",
                            fontsize=8,
                            color="black" if shade > 0.6 else "white",
                        )
                ax.set_xticks(range(len(delay_ms)), ["%g" % d for d in delay_ms])
                ax.set_yticks(range(len(loss_pct)), ["%g" % p for p in loss_pct])
                ax.set_xlabel("one-way delay [ms] (jitter %g %%)" % (100 * cfg["jitter_fraction"]))
                ax.set_ylabel("loss [%]")
                ax.set_title("%s [%s]" % (title, unit), fontsize=9)
                fig.colorbar(image, ax=ax, shrink=0.85)
            fig.suptitle(
                "%s%s, velocity actuation: faults on both directions of every link, %g s runs "
                "(RMS after %g s, final = last %g s)"
                % (
                    kind,
                    ", delay " + label if label else "",
                    cfg["duration_s"],
                    cfg["settle_s"],
                    cfg["final_window_s"],
                ),
                fontsize=10,
            )
            fig.tight_layout()
            path = os.path.join(out_dir, _heatmap_name(kind, comp))
            fig.savefig(path, dpi=90)
            plt.close(fig)
            paths.append(path)

    fig, axes = plt.subplots(
        2,
        len(loss_pct),
        figsize=(3.2 * len(loss_pct) + 1, 6.5),
        sharex=True,
        sharey="row",
        squeeze=False,
    )
    for row, (error, label) in enumerate(
        (("shape", "RMS |e_d_c| [mm]"), ("centre", "RMS centre error [mm]"))
    ):
        for col, p in enumerate(loss_pct):
            ax = axes[row, col]
            for k, kind in enumerate(kinds):
                for _label, comp in variants:
                    grid = _grid(sweep, kind, error, "rms", comp) * 1e3
                    ax.plot(
                        delay_ms,
                        grid[col],
                        "o-" if comp is not False else "o--",
                        ms=3,
                        lw=1.2 if comp is not False else 0.9,
                        color="C%d" % k,
                        label=kind if comp is not False else None,
                    )
            ax.set_yscale("log")
            ax.grid(True, which="both", alpha=0.3)
            if row == 0:
                ax.set_title("loss %g %%" % p, fontsize=9)
            if row == 1:
                ax.set_xlabel("one-way delay [ms]")
            if col == 0:
                ax.set_ylabel(label)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(
        handles, labels, loc="center right", fontsize=8, title="controller", title_fontsize=8
    )
    compared = len(variants) > 1
    fig.suptitle(
        "RMS formation error after %g s against delay, per loss (log scale)%s"
        % (cfg["settle_s"], "; solid: delay compensation on, dashed: off" if compared else ""),
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0, 0.92, 1))
    path = os.path.join(out_dir, "summary.png")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    paths.append(path)
    return paths


# -- the document ------------------------------------------------------------------------------
SECTION_TITLE = "## Lockstep sweep: loss and delay"
DOC_TITLE = "# Resilience: faults, degraded modes and delay compensation"
DOC_INTRO = (
    "How the formation copes when the network between the coordinator and the robots "
    "misbehaves: lost and late frames, the coordinator's degraded mode (what it does while "
    "a robot's state is stale), the agents' command watchdog, and the coordinator's "
    "compensation for the delay. The sections below measure it, first in the lockstep "
    "simulator (real coordinator and agent loops on a virtual clock, the same fault layer "
    "as the live links; `docs/scenarios.md`), then on live runs."
)
#: hand-written notes inside the section between these markers survive a regeneration
NOTES_BEGIN = "<!-- notes: kept when python -m sim.sweep rewrites this section -->"
NOTES_END = "<!-- /notes -->"


def _machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in text.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return "%s, %d CPUs (`os.cpu_count()`), Linux %s; Python %s, numpy %s" % (
        model,
        os.cpu_count() or 0,
        platform.release(),
        platform.python_version(),
        np.__version__,
    )


def _table(sweep: Mapping[str, Any], error: str, stat: str, factor: float) -> list[str]:
    cfg = sweep["config"]
    variants = _variants(sweep)
    head = (
        "| controller | loss | " + " | ".join("%g ms" % (1000 * d) for d in cfg["delay_s"]) + " |"
    )
    lines = [head, "| --- | ---: |" + " ---: |" * len(cfg["delay_s"])]
    for kind in cfg["controllers"]:
        for p in cfg["loss"]:
            cells = []
            for d in cfg["delay_s"]:
                texts = []
                for _, comp in variants:
                    cell = _find(sweep, kind, comp, p, d)
                    value = cell[stat][error]
                    text = _fmt_number(math.nan if value is None else value * factor)
                    texts.append("**%s**" % text if cell["diverged"] else text)
                cells.append(" / ".join(texts))
            lines.append("| %s | %g %% | %s |" % (kind, 100 * p, " | ".join(cells)))
    return lines


def _code_lines(code: Mapping[str, Any] | None) -> list[str]:
    if not code or not code.get("commit"):
        return []
    changed = code.get("uncommitted") or []
    return [
        "* Code: commit `%s`%s."
        % (
            code["commit"][:12],
            ""
            if not changed
            else " with uncommitted changes in %s (the numbers belong to that "
            "working tree)" % ", ".join("`%s`" % p for p in changed),
        )
    ]


def _range_table(
    sweep: Mapping[str, Any], value: Callable[[dict], float | None], fmt: str, what: str
) -> list[str]:
    """Markdown table (loss x delay) of the min-max of ``value(cell)`` over every controller
    (and compensation setting) of each (loss, delay) cell."""
    cfg = sweep["config"]
    lines = [
        "| %s | " % what + " | ".join("%g ms" % (1000 * d) for d in cfg["delay_s"]) + " |",
        "| ---: |" + " ---: |" * len(cfg["delay_s"]),
    ]
    for p in cfg["loss"]:
        row = []
        for d in cfg["delay_s"]:
            values = [value(c) for c in sweep["cells"] if c["loss"] == p and c["delay_s"] == d]
            values = [v for v in values if v is not None]
            if not values:
                row.append("n/a")
            elif fmt % min(values) == fmt % max(values):
                row.append(fmt % min(values))
            else:
                row.append("%s–%s" % (fmt % min(values), fmt % max(values)))
        lines.append("| %g %% | %s |" % (100 * p, " | ".join(row)))
    return lines


def _section(
    sweep: Mapping[str, Any],
    doc_path: str,
    figure_paths: Sequence[str],
    command: str,
    json_path: str | None,
    notes: str,
) -> str:
    cfg = sweep["config"]
    cells = sweep["cells"]
    variants = _variants(sweep)
    compared = len(variants) > 1
    coordinator = cfg.get("coordinator", {})
    degraded_mode = coordinator.get("degraded_mode")
    now = sweep.get("date_utc") or datetime.datetime.now(datetime.timezone.utc).strftime(
        "%Y-%m-%d %H:%M UTC"
    )
    rel = lambda p: os.path.relpath(p, os.path.dirname(os.path.abspath(doc_path)))  # noqa: E731
    n_diverged = sum(1 for c in cells if c["diverged"])
    n_failed = sum(1 for c in cells if not c["completed"])
    trips = sum(c["watchdog_trips_total"] or 0 for c in cells)
    worst_degraded = max((c["degraded_fraction"] or 0.0) for c in cells)
    if compared:
        comp_text = (
            "every cell runs twice, with the coordinator's delay compensation "
            "(`[cluster].delay_compensation`) **off and on**, on the same seed"
        )
    else:
        comp_text = "the coordinator's delay compensation: %s" % {
            True: "on",
            False: "off",
            None: "not in this coordinator",
        }.get(coordinator.get("delay_compensation"), str(coordinator.get("delay_compensation")))
    not_ok = (
        "a robot not ok (no state for more than `state_timeout_s` = 0.3 s, or another "
        "reason the coordinator logs; `coordinator/runtime.py`)"
    )
    degraded_text = {
        "hold": "%s: the reference clock paused and the ok robots holding the formation "
        '(`degraded_mode = "hold"`)',
        "stop": "%s: the reference clock paused and every robot commanded to stop "
        '(`degraded_mode = "stop"`)',
    }.get(degraded_mode, "%s: the reference clock paused") % not_ok
    lines = [
        SECTION_TITLE,
        "",
        "Generated by `python -m sim.sweep` (`sim/sweep.py`); the tables and figures come "
        "from the runs, the notes at the end are written by hand.",
        "",
        "* Command: `%s`" % command,
        "* Date: %s; machine: %s; %d worker processes (spawn); wall time of the sweep "
        "%.0f s for %d runs."
        % (
            now,
            sweep.get("machine") or _machine(),
            cfg["workers"],
            sweep["wall_time_s"],
            len(cells),
        ),
        *_code_lines(sweep.get("code")),
        *(
            [
                "* Data: [`%s`](%s) (every cell: errors, watchdog trips, degraded fraction, "
                "network counters, peak commands, saturation, seed)."
                % (os.path.basename(json_path), rel(json_path))
            ]
            if json_path
            else []
        ),
        "",
        "### Set-up",
        "",
        "* Base scenario `%s` (the thesis's two-robot line: x_c = 0.3 m, y_c = 0.1 t m, "
        "Q_c = π/2, d_c = 0.25 m, robots starting at (0.2, 0, π/2) and (0, 0, π/2)), "
        "%g s simulated per run, simulated EV3 robots (motors, 3° gear play, 1° encoders, "
        "1 kHz physics), agents at 100 Hz (states published at 40 Hz), coordinator at "
        "40 Hz. The scenario's own fault window %s."
        % (
            cfg["scenario"],
            cfg["duration_s"],
            "is replaced and its push kept"
            if cfg["keep_disturbances"]
            else "and push are removed: the network is the only thing varied",
        ),
        '* Controllers %s, all with `actuation = "velocity"`: commands travel over the '
        "faulty links as twists to the agents' wheel PIDs, as on live agents (`smc`, `asmc`, "
        "`fasmc` through the thesis's integrator filter, gain 1); default gains."
        % ", ".join("`%s`" % k for k in cfg["controllers"]),
        "* Faults: on **both directions of every robot's link for the whole run**: "
        "independent loss with probability %s; one-way delay %s ms with uniform jitter "
        "±%g %% of the delay (the fault layer never lets jitter reorder frames). Both "
        "directions are delayed, so a robot state reaches the coordinator one delay late "
        "and the command computed from it reaches the wheels another delay later."
        % (
            ", ".join("%g %%" % (100 * p) for p in cfg["loss"]),
            ", ".join("%g" % (1000 * d) for d in cfg["delay_s"]),
            100 * cfg["jitter_fraction"],
        ),
        "* Coordinator: %s." % comp_text,
        '* Seeds: one per (loss, delay) cell, a CRC32 of `"<base seed>-<loss>-<delay>"` '
        "(`sim.sweep.cell_seed`), the same for every controller%s: every run of a cell "
        "meets the same lost frames. Re-running the command reproduces every number."
        % (" and both compensation settings" if compared else ""),
        *(
            [
                "* Overrides on every cell: %s."
                % ", ".join("`--set %s`" % o for o in cfg["overrides"])
            ]
            if cfg["overrides"]
            else []
        ),
        "",
        "### Definitions",
        "",
        "From ground truth (the simulated robots' true poses), at every coordinator tick, "
        "error = reference − truth in cluster space (angles wrapped), against the reference "
        "the coordinator is tracking (its clock pauses while the cluster is degraded):",
        "",
        "* **centre error** = hypot(e_x_c, e_y_c), m; **heading error** = |e_Q_c|, rad; "
        "**shape error** = |e_d_c|, m.",
        "* **RMS** = root mean square over the samples with t ≥ %g s (the first %g s are "
        "the initial formation error closing: d_c starts at 0.1 m and x_c 0.2 m off, which "
        "is not the network's doing); **final** = mean over the last %g s."
        % (cfg["settle_s"], cfg["settle_s"], cfg["final_window_s"]),
        "* **diverged** (bold in the tables): final centre error > %g m or final shape error "
        "> %g m, or a run that did not complete (an exception or a non-finite error)."
        % (cfg["diverged_centre_m"], cfg["diverged_shape_m"]),
        "* **watchdog trips**: times an agent's command watchdog (0.25 s) stopped its "
        "robot after it had been commanded; **degraded fraction**: the share of coordinator "
        "ticks in degraded mode: %s." % degraded_text,
        "",
        "### Results",
        "",
        "%d runs, %d did not complete, %d diverged; %d watchdog trips in all; the largest "
        "degraded fraction of a cell %.1f %%."
        % (len(cells), n_failed, n_diverged, trips, 100 * worst_degraded),
        "",
    ]
    if compared:
        lines += ["In the tables every cell reads *compensation off / compensation on*.", ""]
    figures = {os.path.basename(p): p for p in figure_paths}
    if "summary.png" in figures:
        lines += ["![RMS errors against delay, per loss](%s)" % rel(figures["summary.png"]), ""]
    for title, error, stat, factor, unit in (
        ("RMS shape error |e_d_c|", "shape", "rms", 1e3, "mm"),
        ("Final shape error |e_d_c|", "shape", "final", 1e3, "mm"),
        ("RMS centre error", "centre", "rms", 1e3, "mm"),
        ("Final centre error", "centre", "final", 1e3, "mm"),
        ("RMS heading error |e_Q_c|", "heading", "rms", 1e3, "mrad"),
    ):
        lines += ["#### %s, %s (rows: loss, columns: one-way delay)" % (title, unit), ""]
        lines += _table(sweep, error, stat, factor) + [""]
    lines += [
        "#### Watchdog trips and degraded ticks, all controllers%s (min–max over them; "
        "rows: loss, columns: one-way delay)"
        % (" and both compensation settings" if compared else ""),
        "",
    ]
    lines += _range_table(sweep, lambda c: c["watchdog_trips_total"], "%d", "watchdog trips")
    lines += [""]
    lines += _range_table(
        sweep,
        lambda c: None if c["degraded_fraction"] is None else 100 * c["degraded_fraction"],
        "%.2f",
        "degraded ticks, %",
    )
    lines += [""]
    failed = [c for c in cells if not c["completed"]]
    if failed:
        lines += ["Runs that did not complete:", ""]
        lines += [
            "* %s, compensation %s, loss %g %%, delay %g ms: %s"
            % (
                c["controller"],
                {True: "on", False: "off"}.get(c.get("delay_compensation"), "—"),
                100 * c["loss"],
                1000 * c["delay_s"],
                c["error"],
            )
            for c in failed
        ]
        lines += [""]
    if any(name.startswith("heatmap-") for name in figures):
        lines += [
            "#### Heatmaps per controller",
            "",
            "One logarithmic colour scale per panel, shared by every controller%s; the "
            "numbers are written in the cells."
            % (" and both compensation settings" if compared else ""),
            "",
        ]
        for kind in cfg["controllers"]:
            for label, comp in variants:
                name = _heatmap_name(kind, comp)
                if name in figures:
                    lines += [
                        "![%s%s](%s)" % (kind, ", " + label if label else "", rel(figures[name])),
                        "",
                    ]
    lines += [
        "### What the numbers show",
        "",
        NOTES_BEGIN,
        notes.strip() or "(to be written after looking at the numbers)",
        NOTES_END,
        "",
    ]
    return "\n".join(lines)


def write_doc_section(
    sweep: Mapping[str, Any],
    doc_path: str,
    figure_paths: Sequence[str],
    command: str,
    json_path: str | None = None,
) -> None:
    """Write the section "Lockstep sweep: loss and delay" of ``doc_path`` (Markdown).

    Takes the sweep (:func:`run_sweep`), the document's path, the figure paths
    (:func:`write_figures`), the command line that produced them and the JSON's path.
    A missing document is created with its title and introduction; an existing one keeps
    everything outside the section (from its heading to the next ``## `` heading), and
    the hand-written notes between :data:`NOTES_BEGIN` and :data:`NOTES_END` inside it.
    """
    text = ""
    if os.path.exists(doc_path):
        with open(doc_path, encoding="utf-8") as fh:
            text = fh.read()
    lines = text.splitlines()
    if not lines:
        lines = [DOC_TITLE, "", DOC_INTRO, ""]
    start = next((i for i, line in enumerate(lines) if line.strip() == SECTION_TITLE), None)
    if start is None:
        end = start = len(lines)
        if lines and lines[-1].strip():
            lines.append("")
            end = start = len(lines)
    else:
        end = next(
            (i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines)
        )
    old = "\n".join(lines[start:end])
    notes = ""
    if NOTES_BEGIN in old and NOTES_END in old:
        notes = old.split(NOTES_BEGIN, 1)[1].split(NOTES_END, 1)[0]
    section = _section(sweep, doc_path, figure_paths, command, json_path, notes).splitlines()
    out = lines[:start] + section + lines[end:]
    os.makedirs(os.path.dirname(os.path.abspath(doc_path)), exist_ok=True)
    with open(doc_path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(out).rstrip("\n") + "\n")


# -- CLI ---------------------------------------------------------------------------------------
def _numbers(text: str, what: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise ConfigError("%s: expected comma-separated numbers, got %r" % (what, text)) from exc
    if not values:
        raise ConfigError("%s: no values in %r" % (what, text))
    return values


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m sim.sweep",
        description="Run every (controller, loss, delay) cell of a resilience sweep in the "
        "lockstep simulator, faults on both directions of every robot's link for the whole "
        "run; print one line per cell, optionally write JSON, figures and the section "
        "'Lockstep sweep: loss and delay' of a Markdown document.",
    )
    parser.add_argument(
        "--scenario",
        default=DEFAULT_SCENARIO,
        help="base scenario file (default: the shipped line-pd, sim/scenarios/line-pd.toml)",
    )
    parser.add_argument(
        "--controllers",
        default=",".join(DEFAULT_CONTROLLERS),
        help="comma-separated controller kinds (default: %(default)s)",
    )
    parser.add_argument(
        "--loss",
        default="0,10,20,30,40",
        help="comma-separated loss probabilities, %% (default: %(default)s)",
    )
    parser.add_argument(
        "--delay-ms",
        default="0,50,100,150,200",
        help="comma-separated one-way delays, ms (default: %(default)s)",
    )
    parser.add_argument(
        "--jitter-fraction",
        type=float,
        default=DEFAULT_JITTER_FRACTION,
        help="jitter as a fraction of the delay (default: %(default)s)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=DEFAULT_DURATION_S,
        help="simulated seconds per run (default: %(default)s)",
    )
    parser.add_argument(
        "--settle",
        type=float,
        default=DEFAULT_SETTLE_S,
        help="RMS counts samples from this time on, s (default: %(default)s)",
    )
    parser.add_argument(
        "--final-window",
        type=float,
        default=DEFAULT_FINAL_WINDOW_S,
        help="final error = mean over the last S seconds (default: %(default)s)",
    )
    parser.add_argument(
        "--keep-disturbances",
        action="store_true",
        help="keep the base scenario's [[disturbances]] (default: removed)",
    )
    parser.add_argument(
        "--workers", type=int, default=2, help="worker processes (default: %(default)s)"
    )
    parser.add_argument(
        "--compare-delay-compensation",
        action="store_true",
        help="run every cell twice, with the coordinator's "
        "[cluster].delay_compensation off and on (same seed)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario override applied to every cell (repeatable), e.g. "
        "cluster.state_timeout_s=0.5",
    )
    parser.add_argument("--json", metavar="OUT.json", help="write the sweep as JSON")
    parser.add_argument(
        "--from-json",
        metavar="IN.json",
        help="run nothing: read a sweep written by --json and write its "
        "--figures and --doc (the document keeps the command stored in it)",
    )
    parser.add_argument("--figures", metavar="DIR", help="write the PNG figures into DIR")
    parser.add_argument(
        "--doc",
        metavar="FILE.md",
        help="write the section 'Lockstep sweep: loss and delay' of FILE.md "
        "(created if missing; needs --figures for the images)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sim.sweep``: run the sweep, print a line per cell, write what was asked."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    if args.from_json:
        try:
            with open(args.from_json) as fh:
                sweep = json.load(fh)
        except (OSError, ValueError) as exc:
            print("error: cannot read %s: %s" % (args.from_json, exc), file=sys.stderr)
            return 2
        figures = write_figures(sweep, args.figures) if args.figures else []
        if args.doc:
            write_doc_section(
                sweep,
                args.doc,
                figures,
                sweep.get("command", "python -m sim.sweep"),
                args.from_json,
            )
        return 0
    try:
        controllers = [k.strip() for k in args.controllers.split(",") if k.strip()]
        loss = [v / 100.0 for v in _numbers(args.loss, "--loss")]
        delay = [v / 1000.0 for v in _numbers(args.delay_ms, "--delay-ms")]

        def progress(cell: dict[str, Any], done: int, total: int) -> None:
            rms, fin = cell["rms"], cell["final"]
            fmt = lambda v: "   n/a" if v is None else "%6.1f" % (1e3 * v)  # noqa: E731
            comp = {True: " comp on ", False: " comp off", None: ""}[
                cell.get("delay_compensation") if args.compare_delay_compensation else None
            ]
            print(
                "[%3d/%d] %-9s%s loss %4.0f%% delay %3.0f ms  rms shape %s centre %s mm  "
                "final shape %s centre %s mm  wd %s%s"
                % (
                    done,
                    total,
                    cell["controller"],
                    comp,
                    100 * cell["loss"],
                    1000 * cell["delay_s"],
                    fmt(rms["shape"]),
                    fmt(rms["centre"]),
                    fmt(fin["shape"]),
                    fmt(fin["centre"]),
                    cell["watchdog_trips_total"],
                    "  DIVERGED" if cell["diverged"] else "",
                ),
                flush=True,
            )

        sweep = run_sweep(
            scenario_path=args.scenario,
            controllers=controllers,
            loss=loss,
            delay_s=delay,
            duration_s=args.duration,
            overrides=args.overrides,
            settle_s=args.settle,
            final_window_s=args.final_window,
            jitter_fraction=args.jitter_fraction,
            keep_disturbances=args.keep_disturbances,
            workers=args.workers,
            compare_delay_compensation=args.compare_delay_compensation,
            progress=progress,
        )
    except ConfigError as exc:
        print("error: %s" % exc, file=sys.stderr)
        return 2
    command = "python -m sim.sweep" + ("" if not argv else " " + shlex.join(argv))
    sweep["command"] = command
    print("%d cells in %.1f s wall" % (len(sweep["cells"]), sweep["wall_time_s"]), flush=True)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump(sweep, fh, indent=1, sort_keys=True, allow_nan=False)
            fh.write("\n")
    figures = write_figures(sweep, args.figures) if args.figures else []
    if args.doc:
        write_doc_section(sweep, args.doc, figures, command, args.json)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
