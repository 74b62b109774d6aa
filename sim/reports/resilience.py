"""The section "Lockstep sweep: loss and delay" of ``docs/resilience.md``, from a sweep.

:func:`write_doc_section` takes a finished sweep (:func:`sim.sweep.run_sweep`, or its JSON
read back) and its figure paths, renders the section - how the grid was run, the
definitions of the errors, one table per error (rows: controller and loss, columns: delay),
the watchdog and degraded ranges, the figures - and puts it into the document: everything
outside the section, and the hand-written notes between :data:`NOTES_BEGIN` and
:data:`NOTES_END` inside it, are kept.  ``cluster sim grid --doc`` calls it.
"""

from __future__ import annotations

import datetime
import math
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from sim import sweep as sw
from sim.plots import format_number, sweep_heatmap_name

__all__ = [
    "DOC_INTRO",
    "DOC_TITLE",
    "NOTES_BEGIN",
    "NOTES_END",
    "SECTION_TITLE",
    "write_doc_section",
]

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
NOTES_BEGIN = "<!-- notes: kept when cluster sim grid rewrites this section -->"
NOTES_END = "<!-- /notes -->"


def _table(sweep: Mapping[str, Any], error: str, stat: str, factor: float) -> list[str]:
    cfg = sweep["config"]
    variants = sw.variants(sweep)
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
                    cell = sw.find_cell(sweep, kind, comp, p, d)
                    value = cell[stat][error]
                    text = format_number(math.nan if value is None else value * factor)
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
            cells = [c for c in sweep["cells"] if c["loss"] == p and c["delay_s"] == d]
            values = [v for v in map(value, cells) if v is not None]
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
    variants = sw.variants(sweep)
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
        "Generated by `cluster sim grid` (`sim/sweep.py`, `sim/reports/resilience.py`); "
        "the tables and figures come "
        "from the runs, the notes at the end are written by hand.",
        "",
        "* Command: `%s`" % command,
        "* Date: %s; machine: %s; %d worker processes (spawn); wall time of the sweep "
        "%.0f s for %d runs."
        % (
            now,
            sweep.get("machine") or sw.machine_description(),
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
                name = sweep_heatmap_name(kind, comp)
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

    Takes the sweep (:func:`sim.sweep.run_sweep`), the document's path, the figure paths
    (:func:`sim.plots.write_sweep_figures`), the command line that produced them and the
    JSON's path.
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
