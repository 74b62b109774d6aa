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

CLI: ``cluster sim grid --help`` (:mod:`clusterspace.simgrid`): writes the JSON, the figures
(:func:`sim.plots.write_sweep_figures`) and the section "Lockstep sweep: loss and delay" of
``docs/resilience.md`` (:mod:`sim.reports.resilience`).
"""

from __future__ import annotations

import copy
import datetime
import math
import multiprocessing
import os
import platform
import subprocess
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
    "run_sweep",
    "cells_of",
    "error_grid",
    "find_cell",
    "machine_description",
    "variants",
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
        "machine": machine_description(),
        "cells": cells,
        "wall_time_s": round(time.perf_counter() - wall_start, 2),
    }


def code_state() -> dict[str, Any]:
    """The code the runs used: ``{"commit": HEAD or None, "uncommitted": [paths]}``.

    ``uncommitted`` lists the files of ``protocol/``, ``agents/``, ``coordinator/`` and
    ``sim/`` that differ from HEAD (read-only ``git rev-parse`` / ``git diff --name-only``);
    both None when git is not available or the code is not a git checkout's top level (an
    installed wheel, even in a venv inside some other git repository).
    """

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", *args], cwd=_ROOT, capture_output=True, text=True, timeout=20
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout if done.returncode == 0 else None

    top = git("rev-parse", "--show-toplevel")
    if top is None or os.path.realpath(top.strip()) != os.path.realpath(_ROOT):
        return {"commit": None, "uncommitted": None}
    head = git("rev-parse", "HEAD")
    changed = git("diff", "--name-only", "HEAD", "--", "protocol", "agents", "coordinator", "sim")
    return {
        "commit": head.strip() if head else None,
        "uncommitted": None if changed is None else sorted(changed.split()),
    }


def _one_or_all(values: Any) -> Any:
    distinct = sorted(set(values), key=repr)
    return distinct[0] if len(distinct) == 1 else distinct


# -- reading a sweep --------------------------------------------------------------------------
def variants(sweep: Mapping[str, Any]) -> list[tuple[str, bool | None]]:
    """``(label, delay_compensation)`` of each sub-grid: two when compared, else one."""
    if sweep["config"].get("compare_delay_compensation"):
        return [("compensation off", False), ("compensation on", True)]
    return [("", None)]


def cells_of(sweep: Mapping[str, Any], kind: str, comp: bool | None) -> list[dict]:
    """The cells of controller ``kind`` (and, unless ``comp`` is None, of that delay
    compensation setting) of ``sweep`` (:func:`run_sweep`), in grid order."""
    return [
        c
        for c in sweep["cells"]
        if c["controller"] == kind and (comp is None or c.get("delay_compensation") == comp)
    ]


def find_cell(
    sweep: Mapping[str, Any], kind: str, comp: bool | None, loss: float, delay_s: float
) -> dict:
    """The one cell ``(kind, comp, loss, delay_s)`` of ``sweep`` (ValueError if not one)."""
    (cell,) = [
        c for c in cells_of(sweep, kind, comp) if c["loss"] == loss and c["delay_s"] == delay_s
    ]
    return cell


def error_grid(
    sweep: Mapping[str, Any], kind: str, error: str, stat: str, comp: bool | None = None
) -> np.ndarray:
    """(n_loss, n_delay) array of the statistic ``stat`` (``"rms"`` or ``"final"``) of the
    error ``error`` (``"centre"``, ``"heading"`` or ``"shape"``; m or rad) of controller
    ``kind`` (compensation ``comp``), rows in the order of ``config["loss"]``, columns of
    ``config["delay_s"]``; NaN where the cell has None."""
    cfg = sweep["config"]
    out = np.full((len(cfg["loss"]), len(cfg["delay_s"])), np.nan)
    for cell in cells_of(sweep, kind, comp):
        i, j = cfg["loss"].index(cell["loss"]), cfg["delay_s"].index(cell["delay_s"])
        value = cell[stat][error]
        out[i, j] = np.nan if value is None else value
    return out


def machine_description() -> str:
    """One line naming this machine's CPU model and count, kernel, Python and numpy."""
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
