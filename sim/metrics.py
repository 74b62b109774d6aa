"""Scenario metrics, computed from ground truth (never from odometry).

:func:`compute_metrics` turns a :class:`sim.runner.Trace` into the JSON summary of
``cluster sim run --json`` (see ``docs/scenarios.md`` for every key).  Per cluster variable
(``states``: the pose/shape variables, i.e. all but the per-robot headings):

* ``rms_error`` - root mean square of the error over the whole run;
* ``max_abs_error`` - largest absolute error;
* ``final_error`` - mean absolute error over the last 10 % of the samples;
* ``settling_time_s`` - the first sample time after which the absolute error stays within
  ``SETTLING_TOLERANCE`` (0.02 m for lengths, 0.05 rad for angles) to the end; ``None`` if the
  last sample is outside it.

Control effort is that of the commands the coordinator sent (``[v_mps, w_radps]`` per
robot; wheel torques ``[tau_left_nm, tau_right_nm]`` under torque actuation):
``max_abs_control`` the peak absolute value per channel over all robots, ``control_energy``
the sum over robots of the time integral of its square (m^2/s for ``v``, rad^2/s for ``w``,
N^2 m^2 s for torques).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["SETTLING_TOLERANCE", "compute_metrics", "settling_time"]

#: (length tolerance m, angle tolerance rad) of ``settling_time_s``
SETTLING_TOLERANCE = (0.02, 0.05)


def settling_time(t_s: np.ndarray, abs_error: np.ndarray, tolerance: float) -> float | None:
    """First time after which ``abs_error`` stays ``<= tolerance``; None if it ends outside."""
    if len(t_s) == 0 or abs_error[-1] > tolerance:
        return None
    outside = np.nonzero(abs_error > tolerance)[0]
    if len(outside) == 0:
        return float(t_s[0])
    return float(t_s[outside[-1] + 1])


def _clean(value: float) -> float | None:
    return None if not math.isfinite(value) else float(value)


def compute_metrics(
    trace: Any,
    names: Sequence[str],
    angle_mask: Sequence[bool],
    dt_s: float,
    robot_ids: Sequence[str],
    watchdog_trips: Mapping[str, int],
    saturated_fraction: Mapping[str, float],
    network: Mapping[str, int],
    control_names: Sequence[str] = ("v_mps", "w_radps"),
) -> dict[str, Any]:
    """The metrics dict (JSON-ready: floats, ints, None, lists and dicts only)."""
    t = trace.t_s
    err = np.abs(trace.error)
    n = len(t)
    tail = max(1, int(math.ceil(0.1 * n)))
    rms, peak, final, settle = {}, {}, {}, {}
    for j, name in enumerate(names):
        e = err[:, j]
        tol = SETTLING_TOLERANCE[1] if angle_mask[j] else SETTLING_TOLERANCE[0]
        rms[name] = _clean(math.sqrt(float(np.mean(e * e)))) if n else None
        peak[name] = _clean(float(np.max(e))) if n else None
        final[name] = _clean(float(np.mean(e[-tail:]))) if n else None
        settle[name] = settling_time(t, e, tol)
    cmd = trace.command
    max_abs = {
        name: float(np.max(np.abs(cmd[:, :, j]))) if n else 0.0
        for j, name in enumerate(control_names)
    }
    energy = {name: float(np.sum(cmd[:, :, j] ** 2) * dt_s) for j, name in enumerate(control_names)}
    drift = {}
    for i, rid in enumerate(robot_ids):
        if n:
            dx, dy = trace.odometry[-1, i, :2] - trace.truth[-1, i, :2]
            drift[rid] = float(math.hypot(dx, dy))
        else:
            drift[rid] = 0.0
    return {
        "states": list(names),
        "rms_error": rms,
        "max_abs_error": peak,
        "final_error": final,
        "settling_time_s": settle,
        "max_abs_control": max_abs,
        "control_energy": energy,
        "watchdog_trips": dict(watchdog_trips),
        "saturated_fraction": dict(saturated_fraction),
        "odometry_drift_m": drift,
        "network": dict(network),
    }
