"""Figures of docs/formations.md and BENCHMARKS.md's re-forming section, from real runs.

``python -m benchmarks.reform_figures DIR [--summary FILE]`` calls :func:`write_figures`,
which runs three lockstep scenarios (:func:`sim.runner.run_scenario`) and reads the
campaign's summary (``FILE``, default ``benchmarks/results/reform_campaign.json``, written by
``python -m benchmarks.reform_campaign --out FILE``):

* ``reform_paths.png`` - a campaign case (:data:`PATHS_CASE`; ``reform_paths_obstructed.png``
  :data:`OBSTRUCTED_CASE`, where a new slot lies on the lost robot's place): the robots'
  ground-truth paths before the loss (faint), while the lost robot is missing and held
  (dashed) and after the re-forming (solid), their bodies at the loss, at the re-forming
  and at the end, the lost robot's last place (red);
* ``schedule_dc.png`` - a scheduled change of the ``line-pd`` scenario (``d_c`` 0.25 ->
  0.40 m over 5 s from 6 s, as tests/sim/test_formation_runs.py runs it): the reference
  (the quintic) and the truth's ``d_c``, and the error;
* ``time_scale.png`` - two robots on a 0.3 m/s line, ``r2`` told it has 60 % of the EV3's
  top wheel speed (9 of 15 rad/s): the time scale, and r2's wheel duty with and without
  ``[cluster] time_scaling``;
* ``reform_ratios.png`` - the campaign's settle / straight and settle / duration ratios
  (from its summary's ``cases`` rows), split by whether a slot was obstructed by the lost
  robot, with the issue's 1.2 and the quintic's 2.34 marked.

Matplotlib runs headless (Agg).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "OBSTRUCTED_CASE",
    "PATHS_CASE",
    "main",
    "paths_figure",
    "ratios_figure",
    "schedule_figure",
    "write_figures",
]

#: the campaign case drawn in reform_paths.png (a slot clear of the lost robot)
PATHS_CASE = "loss-0010"
#: the campaign case drawn in reform_paths_obstructed.png (a slot on the lost robot's place)
OBSTRUCTED_CASE = "loss-0007"
#: the scheduled change drawn in schedule_dc.png (overrides of the line-pd scenario)
SCHEDULE_OVERRIDES = (
    "duration_s=20",
    "disturbances=[]",
    "faults=[]",
    "schedule=[{at_s=6.0, over_s=5.0, set={d_c=0.40}}]",
)
#: the two-robot line of time_scale.png, starting in shape; r2 has 9 rad/s (60 % of 15)
SLOW_LINE = {
    "name": "slow-robot",
    "duration_s": 12.0,
    "seed": 7,
    "cluster": {"kind": "two", "control_period_s": 0.025},
    "robots": [
        {"id": "r1", "pose": [0.35, 0.0, math.pi / 2.0]},
        {"id": "r2", "pose": [-0.15, 0.0, math.pi / 2.0], "agent": {"max_wheel_speed_radps": 9.0}},
    ],
    "controller": {"kind": "pd"},
    "reference": {
        "kind": "line",
        "origin_m": [0.1, 0.0],
        "velocity_mps": [0.0, 0.3],
        "heading_rad": math.pi / 2.0,
        "shape": [0.25],
    },
}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _bodies(ax, xy: np.ndarray, radius_m: float, color: str, alpha: float) -> None:
    from matplotlib.patches import Circle

    for x, y in xy:
        ax.add_patch(Circle((x, y), radius_m, facecolor=color, edgecolor=color, alpha=alpha))


def paths_figure(case_id: str = PATHS_CASE):
    """The paths figure of campaign case ``case_id`` (a matplotlib Figure)."""
    from benchmarks.reform_campaign import BODY_RADIUS_M, build_case
    from sim.runner import run_scenario
    from sim.scenario import parse_scenario

    plt = _pyplot()
    case = build_case(case_id)
    result = run_scenario(parse_scenario(case["scenario"]))
    trace, metrics = result.trace, result.metrics
    ids = list(result.scenario.robot_ids)
    lost = ids.index(case["lost"])
    t = trace.t_s
    event = metrics["reform_events"][0]
    j_loss = int(np.searchsorted(t, case["loss_s"]))
    j_reform = int(np.searchsorted(t, event["t_s"] - 1e-9))
    xy = trace.truth[:, :, :2]
    fig, ax = plt.subplots(figsize=(7.0, 6.5))
    colors = plt.get_cmap("tab10")
    for i, rid in enumerate(ids):
        color = "tab:red" if i == lost else colors(i % 10)
        ax.plot(*xy[: j_loss + 1, i].T, color=color, alpha=0.35, lw=1.0)
        ax.plot(*xy[j_loss : j_reform + 1, i].T, color=color, ls="--", lw=1.0)
        if i != lost:
            ax.plot(*xy[j_reform:, i].T, color=color, lw=1.6, label=rid)
        ax.annotate(rid, xy[0, i], fontsize=7, xytext=(3, 3), textcoords="offset points")
    others = [i for i in range(len(ids)) if i != lost]
    _bodies(ax, xy[j_loss], BODY_RADIUS_M, "0.6", 0.15)
    _bodies(ax, xy[j_reform, others], BODY_RADIUS_M, "tab:blue", 0.15)
    _bodies(ax, xy[-1, others], BODY_RADIUS_M, "tab:green", 0.3)
    _bodies(ax, xy[-1, lost : lost + 1], BODY_RADIUS_M, "tab:red", 0.5)
    ax.plot(*xy[-1, lost], "x", color="darkred", ms=9, label="%s (lost)" % case["lost"])
    ratio = "never settled"
    if event["settle_after_reform_s"] is not None:
        ratio = "settled %.2f s after (%.2f x straight %.2f s)" % (
            event["settle_after_reform_s"],
            event["settle_after_reform_s"] / event["straight_time_s"],
            event["straight_time_s"],
        )
    ax.set_title(
        "%s: %d-robot %s, %s lost at %.1f s, re-formed at %.1f s over %.2f s\n%s\n"
        "faint: before the loss, dashed: held, solid: after the re-forming\n"
        "bodies: grey at the loss, blue at the re-forming, green at the end"
        % (
            case_id,
            case["n"],
            case["shape"],
            case["lost"],
            case["loss_s"],
            event["t_s"],
            event["duration_s"],
            ratio,
        ),
        fontsize=9,
    )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best", ncol=2)
    return fig


def schedule_figure():
    """The scheduled change's figure (a matplotlib Figure) and its transition row."""
    from sim.runner import run_scenario
    from sim.scenario import load_scenario

    plt = _pyplot()
    result = run_scenario(load_scenario("line-pd", overrides=list(SCHEDULE_OVERRIDES), seed=1))
    trace = result.trace
    d = result.names.index("d_c")
    (change,) = result.metrics["transitions"]
    fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(7.0, 5.0))
    top.plot(trace.t_s, trace.reference[:, d], label="reference (quintic)", color="k", lw=1.0)
    top.plot(trace.t_s, trace.cluster[:, d], label="truth", color="tab:blue", lw=1.4)
    top.set_ylabel("d_c (m)")
    top.legend(fontsize=8)
    top.set_title(
        "line-pd, [[schedule]] d_c 0.25 -> 0.40 m over 5 s at 6 s\novershoot %.1f %% of the "
        "step, settled within 2 %% of it at %.2f s"
        % (100.0 * change["overshoot"]["d_c"], change["settled_s"]["d_c"]),
        fontsize=9,
    )
    bottom.plot(trace.t_s, 1000.0 * trace.error[:, d], color="tab:orange")
    step = abs(change["step"]["d_c"])
    for sign in (-1, 1):
        bottom.axhline(sign * 20.0 * step, color="0.5", ls=":", lw=0.8)
    bottom.set_ylabel("d_c error (mm)")
    bottom.set_xlabel("t (s)")
    for ax in (top, bottom):
        ax.axvspan(6.0, 11.0, color="tab:green", alpha=0.1)
        ax.grid(alpha=0.3)
    return fig, change


def time_scale_figure():
    """The slow robot's figure (a matplotlib Figure) and the saturated fractions, with and
    without time scaling."""
    from sim.runner import run_scenario
    from sim.scenario import parse_scenario

    plt = _pyplot()
    runs = {}
    for scaling in (True, False):
        data = copy.deepcopy(SLOW_LINE)
        data["cluster"]["time_scaling"] = scaling
        runs[scaling] = run_scenario(parse_scenario(data))
    fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(7.0, 5.0))
    on, off = runs[True], runs[False]
    top.plot(on.trace.t_s, on.trace.time_scale, color="tab:blue", label="time_scaling = true")
    top.plot(off.trace.t_s, off.trace.time_scale, color="0.5", ls="--", label="false")
    top.set_ylabel("time scale")
    top.set_ylim(0.0, 1.05)
    top.legend(fontsize=8)
    fractions = {
        "on": on.metrics["saturated_fraction"],
        "off": off.metrics["saturated_fraction"],
    }
    top.set_title(
        "two robots on a 0.3 m/s line, r2 with 9 rad/s (60 %% of 15)\nr2 saturated %.1f %% "
        "of the time with time scaling, %.1f %% without"
        % (100.0 * fractions["on"]["r2"], 100.0 * fractions["off"]["r2"]),
        fontsize=9,
    )
    for run, style, label in ((on, "-", "with"), (off, "--", "without")):
        duty = np.max(np.abs(run.trace.duty[:, 1, :]), axis=1)
        bottom.plot(run.trace.t_s, duty, ls=style, label="r2, %s time scaling" % label)
    bottom.axhline(60.0, color="tab:red", lw=0.8, ls=":", label="r2's limit (9 of 15 rad/s)")
    bottom.set_ylabel("r2 max |duty| (%)")
    bottom.set_xlabel("t (s)")
    bottom.legend(fontsize=8)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    return fig, fractions


def ratios_figure(summary: dict[str, Any]):
    """The campaign's ratio histograms (a matplotlib Figure) from its summary."""
    from benchmarks.reform_campaign import OBSTRUCTED_GAP_M, QUINTIC_FACTOR, RATIO_TARGET

    plt = _pyplot()
    rows = [r for r in summary["cases"] if r.get("loss")]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10.0, 4.2))

    def obstructed(row: dict[str, Any]) -> bool:
        gap = row.get("slot_gap_m")
        return gap is not None and gap < OBSTRUCTED_GAP_M

    groups = {
        "slot clear": [r for r in rows if not obstructed(r)],
        "slot obstructed": [r for r in rows if obstructed(r)],
    }
    for ax, which, title in (
        (left, "straight", "settle / straight-line time"),
        (right, "duration", "settle / planned transition duration"),
    ):
        data = []
        labels = []
        for name, chosen in groups.items():
            values = [
                r["loss"][2] / (r["loss"][0] if which == "straight" else r["loss"][1])
                for r in chosen
                if r["loss"][2] is not None
            ]
            never = sum(1 for r in chosen if r["loss"][2] is None)
            data.append(values)
            labels.append("%s (%d, %d never settled)" % (name, len(values), never))
        top = max([max(v) for v in data if v] + [1.0])
        bins = np.linspace(0.0, top * 1.02, 30)
        ax.hist(data, bins=bins, stacked=True, label=labels, color=["tab:blue", "tab:orange"])
        if which == "straight":
            ax.axvline(RATIO_TARGET, color="tab:red", ls="--", lw=1.0, label="target 1.2")
            ax.axvline(QUINTIC_FACTOR, color="k", ls=":", lw=1.0, label="quintic 2.34")
        else:
            ax.axvline(1.0, color="k", ls=":", lw=1.0, label="1 (settled at the end)")
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("re-formings")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(
        "%d losses (%s campaign): settle time after the re-forming started"
        % (len(rows), summary.get("mode", "?")),
        fontsize=10,
    )
    return fig


def write_figures(directory: str, summary_path: str | None = None) -> Sequence[str]:
    """Write the figures (see the module docstring) to ``directory`` (made if missing);
    ``summary_path`` the campaign's JSON summary (its ratio figure is skipped when the file
    does not exist).  Returns the paths written."""
    plt = _pyplot()
    os.makedirs(directory, exist_ok=True)
    written = []

    def save(fig, name: str) -> None:
        path = os.path.join(directory, name)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    save(paths_figure(PATHS_CASE), "reform_paths.png")
    save(paths_figure(OBSTRUCTED_CASE), "reform_paths_obstructed.png")
    fig, _ = schedule_figure()
    save(fig, "schedule_dc.png")
    fig, _ = time_scale_figure()
    save(fig, "time_scale.png")
    if summary_path and os.path.exists(summary_path):
        with open(summary_path) as handle:
            save(ratios_figure(json.load(handle)), "reform_ratios.png")
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit code."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.reform_figures")
    parser.add_argument("directory", help="where the PNG files go")
    parser.add_argument(
        "--summary",
        default=os.path.join("benchmarks", "results", "reform_campaign.json"),
        help="the campaign's JSON summary (default: %(default)s)",
    )
    args = parser.parse_args(argv)
    import logging

    logging.getLogger("coordinator").setLevel(logging.ERROR)  # (a re-forming logs warnings)
    for path in write_figures(args.directory, args.summary):
        print(path)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
