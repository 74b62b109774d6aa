"""Figures of a lockstep run (``cluster sim run --plot DIR``) and of a resilience sweep.

:func:`write_run_figures` writes, from a :class:`sim.runner.RunResult`:

* ``paths.png`` - ground-truth robot paths (solid), odometry (dashed), the reference
  robot positions (black dotted, above the paths) and the reference cluster centre; the
  robot bodies (discs of their body radius) at a few instants (faint) and at the end, the
  obstacles (circles, polygons, grey) and the arena's edge (black rectangle);
* ``errors.png`` - each cluster variable's error (reference minus ground truth);
* ``commands.png`` - what the coordinator commanded per robot: ``v`` [m/s] and ``w``
  [rad/s] and the duty cycles the wheel PIDs applied (solid: left wheel, dashed: right)
  under velocity actuation; the left and right wheel torques [N m] under torque
  actuation (which has no motor, hence no duty panel).

Disturbance windows are shaded orange, network-fault windows grey and the intervals in
which the safety filter changed some robot's command purple on every time axis.
:func:`run_figures` builds the same figures without writing them (for tests and
notebooks); :func:`draw_world`, :func:`draw_bodies`, :func:`active_intervals` and
:func:`shade_intervals` are shared with ``cluster plot`` (:mod:`clusterspace.plotrec`).
Every drawn patch has a ``gid``: ``"obstacle"``, ``"arena"``, ``"body"`` or ``"safety"``.

:func:`write_sweep_figures` writes the heatmaps and the summary of a sweep of
:func:`sim.sweep.run_sweep` (``cluster sim grid --figures DIR``).

Matplotlib runs headless (Agg).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from coordinator.cluster import make_cluster_for
from coordinator.safety import DEFAULT_BODY_RADIUS_M  # drawn when nobody gives a radius
from sim.sweep import error_grid, variants

__all__ = [
    "BODY_INSTANTS",
    "COMMAND_LABELS",
    "DEFAULT_BODY_RADIUS_M",
    "SAFETY_COLOR",
    "active_intervals",
    "body_instants",
    "draw_bodies",
    "draw_world",
    "format_number",
    "run_figures",
    "shade_intervals",
    "sweep_heatmap_name",
    "write_run_figures",
    "write_sweep_figures",
]

_ANGLE_UNIT, _LENGTH_UNIT = "rad", "m"
#: how many instants the paths figure draws the bodies at (the first and the last included)
BODY_INSTANTS = 4
#: colour of the intervals in which the safety filter acted
SAFETY_COLOR = "tab:purple"
_RUN_FIGURES = ("paths", "errors", "commands")
#: the y labels of the two command panels by actuation: what the coordinator commanded
COMMAND_LABELS = {
    "velocity": ("v command [m/s]", "w command [rad/s]"),
    "torque": ("left wheel torque [N m]", "right wheel torque [N m]"),
}


def active_intervals(t_s: Sequence[float], active: Any) -> list[tuple[float, float]]:
    """The time intervals ``(start_s, end_s)`` in which ``active`` holds.

    ``t_s`` (k,) the sample times (s, increasing); ``active`` (k,) bool, or (k, n) bool
    (then: any of the n robots).  A sample's truth lasts until the next sample; that of
    the last sample one median sample period.  Empty when nothing is active.
    """
    t = np.asarray(t_s, dtype=float)
    flags: np.ndarray = np.asarray(active, dtype=bool)
    if flags.ndim > 1:
        flags = np.asarray(flags.reshape(len(flags), -1).any(axis=1))
    if len(t) == 0 or not flags.any():
        return []
    step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    ends = np.append(t[1:], t[-1] + step)
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    starts = np.nonzero(edges == 1)[0]
    stops = np.nonzero(edges == -1)[0] - 1  # the last active sample of each run
    return [(float(t[a]), float(ends[b])) for a, b in zip(starts, stops)]


def shade_intervals(ax: Any, intervals: Sequence[tuple[float, float]]) -> None:
    """Shade ``intervals`` (:func:`active_intervals`) purple on the time axis ``ax``."""
    for start, end in intervals:
        ax.axvspan(start, end, color=SAFETY_COLOR, alpha=0.2, lw=0, gid="safety")


def draw_world(ax: Any, world: Any) -> None:
    """Draw the :class:`coordinator.world.World` ``world`` on the x-y axes ``ax``:
    obstacles filled grey, the arena's edge as a black rectangle (None: nothing)."""
    if world is None:
        return
    from matplotlib.patches import Circle, Polygon, Rectangle

    for k, circle in enumerate(world.circles):
        ax.add_patch(
            Circle(
                circle.center_m,
                circle.radius_m,
                facecolor="0.6",
                edgecolor="0.3",
                alpha=0.7,
                gid="obstacle",
                label="obstacle" if k == 0 else None,
            )
        )
    for k, polygon in enumerate(world.polygons):
        ax.add_patch(
            Polygon(
                np.asarray(polygon.points_m, dtype=float),
                closed=True,
                facecolor="0.6",
                edgecolor="0.3",
                alpha=0.7,
                gid="obstacle",
                label="obstacle" if k == 0 and not world.circles else None,
            )
        )
    arena = world.arena
    if arena is not None:
        ax.add_patch(
            Rectangle(
                (arena.x_min_m, arena.y_min_m),
                arena.x_max_m - arena.x_min_m,
                arena.y_max_m - arena.y_min_m,
                fill=False,
                edgecolor="k",
                lw=1.5,
                gid="arena",
                label="arena",
            )
        )


def draw_bodies(
    ax: Any, poses: Any, radii_m: Sequence[float], colors: Sequence[str], final: bool
) -> None:
    """Draw the robot bodies at one instant: a disc of radius ``radii_m[i]`` (m) at
    ``poses[i]`` ``(x_m, y_m[, theta_rad])`` in ``colors[i]``, with a line to its front
    when the heading is given; ``final`` draws them solid, otherwise faint."""
    from matplotlib.patches import Circle

    for pose, radius, color in zip(poses, radii_m, colors):
        if not (math.isfinite(pose[0]) and math.isfinite(pose[1])):
            continue
        ax.add_patch(
            Circle(
                (pose[0], pose[1]),
                radius,
                facecolor=color,
                edgecolor=color,
                alpha=0.35 if final else 0.12,
                lw=1.2 if final else 0.6,
                gid="body",
            )
        )
        if len(pose) > 2 and math.isfinite(pose[2]):
            ax.plot(
                [pose[0], pose[0] + radius * math.cos(pose[2])],
                [pose[1], pose[1] + radius * math.sin(pose[2])],
                "-",
                color=color,
                lw=1.0 if final else 0.5,
                alpha=0.9 if final else 0.4,
            )


def body_instants(k: int, count: int = BODY_INSTANTS) -> list[int]:
    """The sample indices (of ``k``) the bodies are drawn at: ``count`` evenly spaced, the
    first and the last included (fewer when ``k`` is small)."""
    if k <= 0:
        return []
    return sorted({int(round(v)) for v in np.linspace(0, k - 1, max(1, min(count, k)))})


def _shade(ax: Any, scenario: Any, safety: Sequence[tuple[float, float]] = ()) -> None:
    """Shade the disturbance (orange) and fault (grey) windows of ``scenario`` that fall in
    its run (cut at ``duration_s``: a shortened run does not stretch the axis to windows
    it never reached) and the ``safety`` intervals (purple) on the time axis ``ax``."""
    end_s = scenario.duration_s
    for dist in scenario.disturbances:
        if dist.start_s < end_s:
            ax.axvspan(dist.start_s, min(dist.end_s, end_s), color="tab:orange", alpha=0.15, lw=0)
    for window in scenario.faults:
        if window.start_s < end_s:
            ax.axvspan(window.start_s, min(window.end_s, end_s), color="0.5", alpha=0.15, lw=0)
    shade_intervals(ax, safety)


def _run_radii(scenario: Any, radii_m: Sequence[float] | None) -> list[float]:
    if radii_m is not None:
        radii = [float(r) for r in radii_m]
        if len(radii) != len(scenario.robots):
            raise ValueError("radii_m: %d radii for %d robots" % (len(radii), len(scenario.robots)))
        return radii
    return [
        float(getattr(spec, "body_radius_m", None) or DEFAULT_BODY_RADIUS_M)
        for spec in scenario.robots
    ]


def run_figures(
    result: Any, world: Any = None, radii_m: Sequence[float] | None = None
) -> dict[str, Any]:
    """The figures of ``result`` (a :class:`sim.runner.RunResult`), not yet written:
    ``{"paths", "errors", "commands"}`` -> matplotlib Figure (close them when done).

    ``world`` (:class:`coordinator.world.World`; None: the scenario's ``world`` if it
    has one) is drawn on the paths; ``radii_m`` (n,) m are the body radii drawn (None: each
    robot's ``body_radius_m`` in the scenario, else :data:`DEFAULT_BODY_RADIUS_M`).  The
    safety intervals come from the trace's ``safety_active`` (k, n) when it has one.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenario, trace = result.scenario, result.trace
    ids = scenario.robot_ids
    cluster = make_cluster_for(scenario.cluster_kind, len(ids))
    n_pose = cluster.n_pose
    if world is None:
        world = getattr(scenario, "world", None)
    radii = _run_radii(scenario, radii_m)
    colors = ["C%d" % (i % 10) for i in range(len(ids))]
    active = getattr(trace, "safety_active", None)
    safety = active_intervals(trace.t_s, active) if active is not None else []
    safety_note = ",\npurple: the safety filter changed a command" if safety else ""
    out = {}

    # -- paths ---------------------------------------------------------------------------------
    fig, ax = plt.subplots(figsize=(6.5, 7))
    draw_world(ax, world)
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
        color = colors[i]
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
        ax.plot(trace.truth[0, i, 0], trace.truth[0, i, 1], "o", color=color)
    for i in range(len(ids)):  # above the paths, which would hide them
        if len(ref_positions):
            ax.plot(
                ref_positions[:, i, 0],
                ref_positions[:, i, 1],
                ":",
                color="k",
                lw=1.4,
                zorder=4,
                gid="reference",
                label="reference positions" if i == 0 else None,
            )
    instants = body_instants(len(trace.t_s))
    for k in instants:
        draw_bodies(ax, trace.truth[k], radii, colors, final=k == instants[-1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=7)
    ax.set_title(
        "%s: robot paths and reference positions\n(bodies at %s s)"
        % (scenario.name, ", ".join("%.3g" % trace.t_s[k] for k in instants))
    )
    out["paths"] = fig

    # -- errors --------------------------------------------------------------------------------
    names, mask = result.names, result.angle_mask
    fig, axes = plt.subplots(n_pose, 1, figsize=(7.5, 1.6 * n_pose + 1), sharex=True)
    axes = np.atleast_1d(axes)
    for j in range(n_pose):
        ax = axes[j]
        _shade(ax, scenario, safety)
        ax.plot(trace.t_s, trace.error[:, j], lw=1.3)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel("e_%s [%s]" % (names[j], _ANGLE_UNIT if mask[j] else _LENGTH_UNIT))
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(
        "cluster errors, reference - truth (orange: disturbance, grey: faults%s)" % safety_note
    )
    out["errors"] = fig

    # -- commands ------------------------------------------------------------------------------
    # torque actuation: the controller's wheel torques act on the bodies directly (no motor,
    # no duty cycle: that panel would be flat); velocity actuation: the twist sent, and the
    # duty cycles the agents' wheel PIDs applied
    torque = result.metrics.get("actuation") == "torque"
    fig, axes = plt.subplots(
        2 if torque else 3, 1, figsize=(7.5, 5.5 if torque else 7), sharex=True
    )
    labels = COMMAND_LABELS["torque" if torque else "velocity"]
    for j in range(2):
        _shade(axes[j], scenario, safety)
        for i, rid in enumerate(ids):
            axes[j].plot(trace.t_s, trace.command[:, i, j], lw=1, color=colors[i], label=rid)
        axes[j].set_ylabel(labels[j])
        axes[j].grid(True, alpha=0.3)
    if not torque:
        from matplotlib.lines import Line2D

        _shade(axes[2], scenario, safety)
        for i in range(len(ids)):
            axes[2].plot(trace.t_s, trace.duty[:, i, 0], lw=0.8, color=colors[i])
            axes[2].plot(trace.t_s, trace.duty[:, i, 1], lw=0.8, color=colors[i], ls="--")
        axes[2].legend(
            handles=[
                Line2D([], [], color="k", lw=0.8, label="left wheel"),
                Line2D([], [], color="k", lw=0.8, ls="--", label="right wheel"),
            ],
            loc="best",
            fontsize=7,
        )
        axes[2].set_ylabel("duty [%]")
        axes[2].grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].legend(loc="best", fontsize=7)
    axes[0].set_title(
        "%s%s"
        % (
            "wheel torques commanded (torque actuation: no motor, no duty cycle)"
            if torque
            else "commands sent and duty applied",
            " (purple: safety filter)" if safety else "",
        )
    )
    out["commands"] = fig
    return out


def write_run_figures(
    result: Any, out_dir: str, world: Any = None, radii_m: Sequence[float] | None = None
) -> list[str]:
    """Write the figures of ``result`` (:func:`run_figures`, with ``world`` and
    ``radii_m``) into ``out_dir`` (created) as PNG; return the file paths."""
    os.makedirs(out_dir, exist_ok=True)
    figures = run_figures(result, world=world, radii_m=radii_m)  # (selects Agg)
    import matplotlib.pyplot as plt

    out = []
    try:
        for name in _RUN_FIGURES:
            fig = figures[name]
            fig.tight_layout()
            path = os.path.join(out_dir, name + ".png")
            fig.savefig(path, dpi=110)
            out.append(path)
    finally:
        for fig in figures.values():
            plt.close(fig)
    return out


# -- a resilience sweep (sim.sweep) -----------------------------------------------------------
#: (error key, which statistic, title, unit factor, unit label) of the heatmaps
_SWEEP_PANELS = (
    ("shape", "rms", "RMS shape error |e_d_c|", 1e3, "mm"),
    ("shape", "final", "final shape error |e_d_c|", 1e3, "mm"),
    ("centre", "rms", "RMS centre error", 1e3, "mm"),
    ("centre", "final", "final centre error", 1e3, "mm"),
    ("heading", "rms", "RMS heading error |e_Q_c|", 1e3, "mrad"),
    ("heading", "final", "final heading error |e_Q_c|", 1e3, "mrad"),
)


def format_number(value: float) -> str:
    """``value`` with 3 significant digits at most (``"n/a"`` when not finite), as in the
    heatmaps' cells and the document's tables."""
    if not math.isfinite(value):
        return "n/a"
    if value >= 100:
        return "%.0f" % value
    if value >= 10:
        return "%.1f" % value
    return "%.2f" % value


def sweep_heatmap_name(kind: str, comp: bool | None) -> str:
    """File name of controller ``kind``'s heatmap (``comp``: its delay compensation, None
    when the sweep did not compare it)."""
    if comp is None:
        return "heatmap-%s.png" % kind
    return "heatmap-%s-comp-%s.png" % (kind, "on" if comp else "off")


def write_sweep_figures(sweep: Mapping[str, Any], out_dir: str) -> list[str]:
    """Write the sweep's figures (PNG, matplotlib Agg) into ``out_dir``; return their paths.

    Takes a sweep of :func:`sim.sweep.run_sweep` (or its JSON read back).  Per controller
    ``heatmap-<kind>.png`` (``heatmap-<kind>-comp-off.png`` and ``-on.png``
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
    subgrids = variants(sweep)
    loss_pct = [round(100 * v, 3) for v in cfg["loss"]]
    delay_ms = [round(1000 * v, 3) for v in cfg["delay_s"]]
    paths = []

    norms = {}  # (error, stat) -> (its colour scale, the scale's lower end)
    for error, stat, _title, factor, _unit in _SWEEP_PANELS:
        values = np.concatenate(
            [
                error_grid(sweep, k, error, stat, comp).ravel() * factor
                for k in kinds
                for _, comp in subgrids
            ]
        )
        values = values[np.isfinite(values) & (values > 0)]
        lo = float(values.min()) if len(values) else 1e-3
        hi = float(values.max()) if len(values) else 1.0
        norms[(error, stat)] = (LogNorm(vmin=lo, vmax=max(hi, lo * 10)), lo)

    for kind in kinds:
        for label, comp in subgrids:
            fig, axes = plt.subplots(3, 2, figsize=(10, 11.5))
            for ax, (error, stat, title, factor, unit) in zip(axes.ravel(), _SWEEP_PANELS):
                grid = error_grid(sweep, kind, error, stat, comp) * factor
                norm, floor = norms[(error, stat)]
                shown = np.where(np.isfinite(grid), np.maximum(grid, floor), np.nan)
                image = ax.imshow(shown, origin="lower", aspect="auto", cmap="viridis", norm=norm)
                for i in range(grid.shape[0]):
                    for j in range(grid.shape[1]):
                        value = grid[i, j]
                        shade = norm(max(value, floor)) if math.isfinite(value) else 0.0
                        ax.text(
                            j,
                            i,
                            format_number(value),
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
            path = os.path.join(out_dir, sweep_heatmap_name(kind, comp))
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
                for _label, comp in subgrids:
                    grid = error_grid(sweep, kind, error, "rms", comp) * 1e3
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
    compared = len(subgrids) > 1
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
