"""Figures of a lockstep run (``cluster sim run --plot DIR``).

:func:`write_run_figures` writes, from a :class:`sim.runner.RunResult`:

* ``paths.png`` - ground-truth robot paths (solid), odometry (dashed), the reference
  robot positions (dotted) and the reference cluster centre;
* ``errors.png`` - each cluster variable's error (reference minus ground truth);
* ``commands.png`` - the commanded ``v`` and ``w`` per robot and the applied duty cycles.

Disturbance windows are shaded orange and network-fault windows grey on every time axis.
Matplotlib runs headless (Agg).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from coordinator.cluster import make_cluster_for

__all__ = ["write_run_figures"]

_ANGLE_UNIT, _LENGTH_UNIT = "rad", "m"


def _shade(ax: Any, scenario: Any) -> None:
    for dist in scenario.disturbances:
        ax.axvspan(dist.start_s, dist.end_s, color="tab:orange", alpha=0.15, lw=0)
    for window in scenario.faults:
        ax.axvspan(window.start_s, window.end_s, color="0.5", alpha=0.15, lw=0)


def write_run_figures(result: Any, out_dir: str) -> list[str]:
    """Write the figures of ``result`` into ``out_dir`` (created); return the file paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    scenario, trace = result.scenario, result.trace
    ids = scenario.robot_ids
    cluster = make_cluster_for(scenario.cluster_kind, len(ids))
    n_pose = cluster.n_pose
    out = []

    # -- paths ---------------------------------------------------------------------------------
    fig, ax = plt.subplots(figsize=(6.5, 7))
    ax.plot(trace.reference[:, 0], trace.reference[:, 1], "k--", lw=1, label="reference centre")
    ref_rows = []
    for k in range(len(trace.t_s)):
        c = np.concatenate([trace.reference[k], trace.truth[k, :, 2]])
        try:
            ref_rows.append(cluster.inverse(c).reshape(-1, 3)[:, :2])
        except ValueError:  # a reference the cluster cannot realise (degenerate shape)
            ref_rows.append(np.full((len(ids), 2), np.nan))
    ref_positions = np.array(ref_rows)
    for i, rid in enumerate(ids):
        color = "C%d" % i
        ax.plot(
            trace.truth[:, i, 0],
            trace.truth[:, i, 1],
            "-",
            color=color,
            lw=2,
            label="%s (truth)" % rid,
        )
        ax.plot(
            trace.odometry[:, i, 0],
            trace.odometry[:, i, 1],
            "--",
            color=color,
            lw=1,
            label="%s (odometry)" % rid,
        )
        if len(ref_positions):
            ax.plot(ref_positions[:, i, 0], ref_positions[:, i, 1], ":", color=color, lw=1)
        ax.plot(trace.truth[0, i, 0], trace.truth[0, i, 1], "o", color=color)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=7)
    ax.set_title("%s: robot paths (dotted: reference positions)" % scenario.name)
    fig.tight_layout()
    path = os.path.join(out_dir, "paths.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    out.append(path)

    # -- errors --------------------------------------------------------------------------------
    names, mask = result.names, result.angle_mask
    fig, axes = plt.subplots(n_pose, 1, figsize=(7.5, 1.6 * n_pose + 1), sharex=True)
    axes = np.atleast_1d(axes)
    for j in range(n_pose):
        ax = axes[j]
        _shade(ax, scenario)
        ax.plot(trace.t_s, trace.error[:, j], lw=1.3)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel("e_%s [%s]" % (names[j], _ANGLE_UNIT if mask[j] else _LENGTH_UNIT))
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title("cluster errors, reference - truth (orange: disturbance, grey: faults)")
    fig.tight_layout()
    path = os.path.join(out_dir, "errors.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    out.append(path)

    # -- commands ------------------------------------------------------------------------------
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7), sharex=True)
    labels = ("v command [m/s]", "w command [rad/s]")
    for j in range(2):
        _shade(axes[j], scenario)
        for i, rid in enumerate(ids):
            axes[j].plot(trace.t_s, trace.command[:, i, j], lw=1, color="C%d" % i, label=rid)
        axes[j].set_ylabel(labels[j])
        axes[j].grid(True, alpha=0.3)
    _shade(axes[2], scenario)
    for i, rid in enumerate(ids):
        axes[2].plot(trace.t_s, trace.duty[:, i, 0], lw=0.8, color="C%d" % i, label=rid + " left")
        axes[2].plot(
            trace.t_s, trace.duty[:, i, 1], lw=0.8, color="C%d" % i, ls="--", label=rid + " right"
        )
    axes[2].set_ylabel("duty [%]")
    axes[2].grid(True, alpha=0.3)
    axes[2].set_xlabel("time [s]")
    axes[0].legend(loc="best", fontsize=7)
    axes[0].set_title("commands sent and duty applied")
    fig.tight_layout()
    path = os.path.join(out_dir, "commands.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    out.append(path)
    return out
