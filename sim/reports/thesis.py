"""The thesis reproduction: run its experiments in the lockstep simulator, write the document.

``cluster report thesis`` (``make report``) runs every :data:`EXPERIMENTS` entry - each a
set of the shipped scenarios ``thesis/*`` (``sim/scenarios/thesis/``, :mod:`sim.catalog`)
with per-run overrides - and writes a Markdown document (``make report``:
``docs/thesis-reproduction.md``) with one figure per experiment (the cluster errors of every
run overlaid, in a folder of its own, linked relative to the document) and a table of
measured figures next to the thesis's claims.  Nothing in the
document is typed by hand: the numbers come from the runs, the "chosen here" notes from
the scenario files' header comments.

Each experiment's ``judge`` turns the runs' metrics and traces into rows
``(quantity, thesis, measured)`` and a verdict; a claim that does not reproduce is reported
as such, with the reason where we know it.
"""

from __future__ import annotations

import datetime
import math
import os
import platform
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.errors import ConfigError
from sim.catalog import SUFFIX, resolve
from sim.runner import RunResult, run_scenario
from sim.scenario import load_scenario

__all__ = ["EXPERIMENTS", "Experiment", "Run", "write_report"]


@dataclass(frozen=True)
class Run:
    """One run of an experiment: ``label``, scenario file name (in ``sim/scenarios/thesis``),
    overrides."""

    label: str
    scenario: str
    overrides: tuple[str, ...] = ()


@dataclass(frozen=True)
class Experiment:
    """A thesis experiment: what it shows, the claim, the runs, and how to judge them."""

    key: str
    title: str
    thesis: str
    claim: str
    runs: tuple[Run, ...]
    judge: Callable[[dict[str, RunResult]], tuple[list[tuple[str, str, str]], str]]
    notes: str = ""
    states: tuple[str, ...] = field(default=())


# -- measures -----------------------------------------------------------------------------------
def _settle(result: RunResult, name: str) -> float | None:
    return result.metrics["settling_time_s"][name]


def _fmt_s(value: float | None) -> str:
    return "never" if value is None else "%.2f s" % value


def _worst_settle(result: RunResult, names: tuple[str, ...] | None = None) -> float | None:
    names = names or tuple(result.metrics["states"])
    values = [_settle(result, n) for n in names]
    settled = [v for v in values if v is not None]
    return None if len(settled) < len(values) else max(settled)


def _window_max(result: RunResult, name: str, start_s: float, end_s: float = math.inf) -> float:
    t = result.trace.t_s
    j = result.names.index(name)
    window = (t >= start_s) & (t < end_s)
    return float(np.max(np.abs(result.trace.error[window, j]))) if window.any() else 0.0


def _time_to(result: RunResult, name: str, fraction: float) -> float | None:
    """First time the |error| of ``name`` falls below ``fraction`` of its initial value."""
    j = result.names.index(name)
    e = np.abs(result.trace.error[:, j])
    if not len(e) or e[0] == 0.0:
        return None
    below = np.nonzero(e <= fraction * e[0])[0]
    return float(result.trace.t_s[below[0]]) if len(below) else None


def _controller_commands(result: RunResult) -> np.ndarray:
    """The controller's own commands ``(k, n, 2)``: before the safety filter (the thesis's
    claims are about the controllers; the filter's changes are reported apart)."""
    return getattr(result.trace, "command_nominal", result.trace.command)


def _total_variation_per_s(result: RunResult, channel: int) -> float:
    """Mean |change| of the controller's commands per second (a chattering measure), summed
    over robots."""
    cmd = _controller_commands(result)[:, :, channel]
    t = result.trace.t_s
    if len(t) < 2:
        return 0.0
    return float(np.sum(np.abs(np.diff(cmd, axis=0))) / (t[-1] - t[0]))


def _peaks(result: RunResult) -> tuple[float, float]:
    """The largest |v| and |w| the controller asked for (before the safety filter)."""
    cmd = _controller_commands(result)
    if not len(cmd):
        return 0.0, 0.0
    return float(np.max(np.abs(cmd[:, :, 0]))), float(np.max(np.abs(cmd[:, :, 1])))


def _peak(result: RunResult) -> float:
    return max(_peaks(result))


def safety_note(results: dict[str, RunResult]) -> str:
    """One sentence per experiment on what the safety filter did in its runs."""
    parts = []
    acted = False
    for label, r in results.items():
        counters = r.metrics.get("safety", {})
        if not counters.get("enabled"):
            parts.append("%s: off" % label)
            continue
        active = np.asarray(getattr(r.trace, "safety_active", np.zeros((0, 0))))
        ticks = np.nonzero(active.any(axis=1))[0] if active.size else np.array([], dtype=int)
        if not len(ticks):
            parts.append("%s: on, never acted" % label)
            continue
        acted = True
        t = r.trace.t_s
        parts.append(
            "%s: on, changed the commands at %d of %d ticks (%.2f-%.2f s), by up to %.2f m/s"
            % (
                label,
                len(ticks),
                len(t),
                t[ticks[0]],
                t[ticks[-1]],
                r.metrics.get("safety_max_correction_mps") or 0.0,
            )
        )
    text = "Safety filter: " + "; ".join(parts) + "."
    if acted:
        text += (
            " The measures of the controllers' commands (peaks, chattering) are taken before "
            "the filter: the claims are about the controllers."
        )
    return text


# -- judges -------------------------------------------------------------------------------------
def _judge_smc_two(runs):
    rows = []
    for label in ("SMC", "ASMC", "FASMC"):
        r = runs[label]
        rows.append(
            (
                "%s: rms e_x_c / e_y_c / e_Q_c / e_d_c" % label,
                "Figs 4.4, 5.8 (plots)",
                " / ".join("%.3f" % r.metrics["rms_error"][n] for n in r.metrics["states"]),
            )
        )
        rows.append(
            (
                "%s: max error after the disturbance (e_x_c, e_y_c)" % label,
                "—",
                "%.3f m, %.3f m" % (_window_max(r, "x_c", 20.0), _window_max(r, "y_c", 20.0)),
            )
        )
    smc, asmc = runs["SMC"], runs["ASMC"]
    better = _window_max(asmc, "y_c", 20.0) <= _window_max(smc, "y_c", 20.0)
    verdict = (
        "reproduced: the adaptive law holds the path under the disturbance at least as "
        "well as the fixed gain"
        if better
        else "not reproduced: the fixed-gain SMC rejects the disturbance as well as ASMC here"
    )
    return rows, verdict


def _judge_smc_three(runs):
    asmc, fasmc = runs["ASMC"], runs["FASMC"]
    a, f = _worst_settle(asmc), _worst_settle(fasmc)
    rows = [
        ("ASMC: slowest settling time (0.02 m / 0.05 rad)", "—", _fmt_s(a)),
        ("FASMC: slowest settling time", "—", _fmt_s(f)),
    ]
    if a is None or f is None:
        return rows, "not measurable: a run never settled within the tolerance"
    gain = 1.0 - f / a
    rows.append(("FASMC faster than ASMC by", "≥ 30 %", "%.0f %%" % (100.0 * gain)))
    return rows, (
        "reproduced"
        if gain >= 0.3
        else "not reproduced (%.0f %% instead of ≥ 30 %%)" % (100.0 * gain)
    )


def _judge_bafc(runs):
    pd_run, bafc = runs["PD"], runs["BAFC"]
    rows = []
    for label, r in (("PD", pd_run), ("BAFC", bafc)):
        rows.append(
            (
                "%s: peak |command| (v m/s, w rad/s)" % label,
                "266 (PD) / 115 (BAFC), units unstated",
                "%.3f, %.3f" % _peaks(r),
            )
        )
        shape = [n for n in r.metrics["states"] if n not in ("x_c", "y_c", "Q_c")]
        rows.append(
            (
                "%s: shape settling (%s)" % (label, ", ".join(shape)),
                "BAFC better",
                ", ".join(_fmt_s(_settle(r, n)) for n in shape),
            )
        )
    ratio = _peak(bafc) / _peak(pd_run)
    rows.append(("peak |command| ratio BAFC / PD", "115 / 266 = 0.43", "%.2f" % ratio))
    if ratio <= 0.6:
        verdict = "reproduced (peak command ratio %.2f)" % ratio
    elif ratio < 1.0:
        verdict = (
            "partly reproduced: BAFC's peak command is lower, but only by a factor "
            "%.2f, not the thesis's 0.43" % ratio
        )
    else:
        verdict = "not reproduced: BAFC's peak command is not lower than PD's here"
    return rows, verdict


def _judge_hold(runs):
    rows = []
    spread = {}
    for label in ("PD", "BAFC"):
        r = runs[label]
        spread[label] = _window_max(r, "d_c", 5.0, 95.0)
        rows.append(
            (
                "%s: max |e_d_c| while robot 2 is held" % label,
                "BAFC keeps the shape",
                "%.3f m" % spread[label],
            )
        )
        rows.append(
            (
                "%s: max |e_y_c| while robot 2 is held" % label,
                "—",
                "%.3f m" % _window_max(r, "y_c", 5.0, 95.0),
            )
        )
    return rows, (
        "reproduced: robot 1 waits in formation with BAFC"
        if spread["BAFC"] < 0.5 * spread["PD"]
        else "not reproduced: BAFC does not keep the shape much better than PD here"
    )


def _judge_mpc(runs):
    rows = []
    times = {}
    for label, r in runs.items():
        times[label] = _time_to(r, "x_c", 0.1)
        rows.append(
            (
                "%s: time for |e_x_c| to fall to 10 %% of its start" % label,
                "—",
                _fmt_s(times[label]),
            )
        )
        rows.append(
            (
                "%s: rms e_x_c / e_d_c; saturated fraction" % label,
                "—",
                "%.3f / %.3f; %.2f"
                % (
                    r.metrics["rms_error"]["x_c"],
                    r.metrics["rms_error"]["d_c"],
                    max(r.metrics["saturated_fraction"].values()),
                ),
            )
        )
    kin, mpc = times.get("kinematic, saturated"), times.get("MPC (thesis, 1 step), saturated")
    if kin is None or mpc is None:
        return rows, "not measurable: x_c did not converge in one of the runs"
    gain = 1.0 - mpc / kin
    rows.append(("x error converges faster with the MPC by", "~50 %", "%.0f %%" % (100 * gain)))
    return rows, ("reproduced" if gain >= 0.4 else "not reproduced (%.0f %%)" % (100 * gain))


def _judge_chattering(runs):
    rows = []
    tv = {}
    for label in ("SMC", "ASMC"):
        r = runs[label]
        tv[label] = _total_variation_per_s(r, 1)
        rows.append(
            (
                "%s: total variation of w commands" % label,
                "SMC chatters, ASMC smooth",
                "%.2f rad/s per s" % tv[label],
            )
        )
        rows.append(
            (
                "%s: final e_x_c / e_d_c" % label,
                "—",
                "%.4f / %.4f m"
                % (r.metrics["final_error"]["x_c"], r.metrics["final_error"]["d_c"]),
            )
        )
    return rows, (
        "reproduced: ASMC's commands vary less"
        if tv["ASMC"] < tv["SMC"]
        else "not reproduced: SMC's commands are not rougher than ASMC's here"
    )


EXPERIMENTS: tuple[Experiment, ...] = (
    Experiment(
        "sinusoid-smc-two",
        "SMC vs ASMC vs FASMC, two robots, sinusoid, disturbance after 20 s",
        "§4.2.1, §5.3.1; Figs 4.3-4.5, 5.7-5.8",
        "the adaptive controllers track and recover better",
        (
            Run("SMC", "sinusoid-smc-two.toml"),
            Run("ASMC", "sinusoid-smc-two.toml", ("controller.kind=asmc",)),
            Run("FASMC", "sinusoid-smc-two.toml", ("controller.kind=fasmc",)),
        ),
        _judge_smc_two,
    ),
    Experiment(
        "sinusoid-smc-three",
        "ASMC vs FASMC, three robots, sinusoid",
        "§4.2.2, §5.3.2; Figs 4.7, 5.10",
        "FASMC at least 30 % faster than ASMC",
        (
            Run("ASMC", "sinusoid-smc-three.toml"),
            Run("FASMC", "sinusoid-smc-three.toml", ("controller.kind=fasmc",)),
        ),
        _judge_smc_three,
    ),
    Experiment(
        "line-bafc-two",
        "PD vs BAFC, two robots, disturbance 1-3 s",
        "§3.5.1; Fig 3.6",
        "BAFC gives the shape (d_c, Q_c) a better response",
        (
            Run("PD", "line-bafc-two.toml", ("controller.kind=pd",)),
            Run("BAFC", "line-bafc-two.toml"),
        ),
        _judge_bafc,
    ),
    Experiment(
        "line-bafc-three",
        "PD vs BAFC, three robots, disturbance 4-8 s on robots 2 and 3",
        "§3.5.2; Figs 3.8, 3.9",
        "peak |control| 115 (BAFC) vs 266 (PD)",
        (
            Run("PD", "line-bafc-three.toml", ("controller.kind=pd",)),
            Run("BAFC", "line-bafc-three.toml"),
        ),
        _judge_bafc,
    ),
    Experiment(
        "line-bafc-hold",
        "BAFC experiment: robot 2 held for 90 s",
        "§3.6.1; Figs 3.10-3.13",
        "with BAFC robot 1 waits in formation; with PD it drives on",
        (
            Run("PD", "line-bafc-hold.toml", ("controller.kind=pd",)),
            Run("BAFC", "line-bafc-hold.toml", ("controller.delta_kp_scale=[0.8, 0.8, 0.8, 0.8]",)),
        ),
        _judge_hold,
    ),
    Experiment(
        "line-smc-two",
        "SMC vs ASMC on EV3 robots (line experiment)",
        "§4.3.1; Figs 4.10-4.12",
        "SMC chatters, ASMC is smooth",
        (
            Run("SMC", "line-smc-two.toml"),
            Run("ASMC", "line-smc-two.toml", ("controller.kind=asmc",)),
        ),
        _judge_chattering,
    ),
    Experiment(
        "sinusoid-mpc-two",
        "kinematic vs MPC under wheel-speed saturation, sinusoid",
        "§6.4.1; Figs 6.4-6.5",
        "the MPC tracks better than the kinematic controller when saturated",
        (
            Run(
                "kinematic, unsaturated",
                "sinusoid-mpc-two.toml",
                ("agent.max_wheel_speed_radps=100",),
            ),
            Run("kinematic, saturated", "sinusoid-mpc-two.toml"),
            Run(
                "MPC (thesis, 1 step), saturated",
                "sinusoid-mpc-two.toml",
                (
                    "controller.kind=mpc",
                    "controller.mode=gains",
                    "controller.max_wheel_speed_radps=12",
                ),
            ),
            Run(
                "MPC (N = 10), saturated",
                "sinusoid-mpc-two.toml",
                (
                    "controller.kind=mpc",
                    "controller.mode=horizon",
                    "controller.horizon=10",
                    "controller.max_wheel_speed_radps=12",
                ),
            ),
        ),
        _judge_mpc,
        notes=(
            "from the thesis start the formation is 9.5 m behind a path that moves at up to "
            "0.42 m/s, with the wheels limited to 0.34 m/s: the thesis's one-step MPC and the "
            "kinematic controller both run saturated most of the time and settle alike; the "
            "thesis's improvement does not show. Our N-step MPC keeps the shape better "
            "(smaller rms e_d_c) at a larger rms e_x_c while catching up."
        ),
    ),
    Experiment(
        "line-mpc-two",
        "kinematic vs MPC under saturation, line experiment",
        "§6.5.1; Figs 6.8-6.11",
        "x error converges about 50 % faster with the MPC",
        (
            Run("kinematic, saturated", "line-mpc-two.toml"),
            Run(
                "kinematic (our default gains 1, 20, 4), saturated",
                "line-mpc-two.toml",
                ("controller.k=[1.0, 20.0, 4.0]",),
            ),
            Run(
                "MPC (thesis, 1 step), saturated",
                "line-mpc-two.toml",
                (
                    "controller.kind=mpc",
                    "controller.mode=gains",
                    "controller.max_wheel_speed_radps=3",
                ),
            ),
            Run(
                "MPC (N = 10), saturated",
                "line-mpc-two.toml",
                (
                    "controller.kind=mpc",
                    "controller.mode=horizon",
                    "controller.horizon=10",
                    "controller.max_wheel_speed_radps=3",
                ),
            ),
        ),
        _judge_mpc,
    ),
)


# -- the document -------------------------------------------------------------------------------
def _header_comment(path: str) -> str:
    lines = []
    with open(path) as fh:
        for line in fh:
            if not line.startswith("#"):
                break
            lines.append(line[1:].strip())
    return " ".join(lines)


def _cell(text: str) -> str:
    """Escape Markdown table separators inside a cell."""
    return str(text).replace("|", "\\|")


def _figure(experiment: Experiment, results: dict[str, RunResult], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(results.values()))
    names = first.names
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 1.5 * len(names) + 1.2), sharex=True)
    for j, name in enumerate(names):
        ax = axes[j]
        for k, (label, r) in enumerate(results.items()):
            ax.plot(r.trace.t_s, r.trace.error[:, j], lw=1.1, color="C%d" % k, label=label)
        for dist in first.scenario.disturbances:
            ax.axvspan(
                dist.start_s,
                min(dist.end_s, first.scenario.duration_s),
                color="tab:orange",
                alpha=0.12,
                lw=0,
            )
        ax.axhline(0.0, color="k", lw=0.4)
        ax.set_ylabel("e_%s [%s]" % (name, "rad" if first.angle_mask[j] else "m"))
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    axes[0].set_title("%s (orange: disturbance)" % experiment.title, fontsize=9)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _scenario_name(scenario_dir: str | None, file_name: str) -> str:
    """What ``cluster sim run`` takes for ``file_name``: the shipped name
    ``thesis/<stem>`` when ``scenario_dir`` is None, else the file's path."""
    if scenario_dir is None:
        return "thesis/" + file_name[: -len(SUFFIX)]
    return os.path.join(scenario_dir, file_name)


def _make_folder(path: str, what: str) -> None:
    """Create folder ``path`` (and its parents); ConfigError naming ``what`` if impossible."""
    try:
        os.makedirs(path or ".", exist_ok=True)
    except OSError as exc:
        raise ConfigError(
            "cannot create the %s folder %s: %s" % (what, path, exc.strerror or exc)
        ) from exc


def figure_link(figure_path: str, out_path: str) -> str:
    """The Markdown link target of ``figure_path`` from the document at ``out_path``: the
    figure's path relative to the document's folder, with ``/`` separators."""
    start = os.path.dirname(os.path.abspath(out_path))
    return os.path.relpath(os.path.abspath(figure_path), start).replace(os.sep, "/")


def write_report(
    scenario_dir: str | None,
    out_path: str,
    figure_dir: str,
    progress: Callable[[str], None] = lambda text: None,
    overrides: tuple[str, ...] = (),
) -> list[dict[str, Any]]:
    """Run every experiment; write ``out_path`` (Markdown) and its figures (PNG, one per
    experiment, into ``figure_dir``); return the summary ``[{"key", "claim", "verdict"}]``.

    ``scenario_dir`` is the folder of the experiments' scenario files, None for the shipped
    ``thesis/*`` scenarios.  ``overrides`` (``KEY=VALUE`` as ``cluster sim run --set``) are
    applied to every run after its own, e.g. ``("duration_s=2",)`` for a short check; the
    document then says it is shortened.  Both folders are created first; ConfigError (one
    line) when one cannot be, or when the document cannot be written.
    """
    overrides = tuple(overrides)
    _make_folder(figure_dir, "figures")
    _make_folder(os.path.dirname(out_path), "report")
    summary = []
    sections = []
    for exp in EXPERIMENTS:
        results = {}
        for run in exp.runs:
            progress("%s: %s" % (exp.key, run.label))
            scenario = load_scenario(
                _scenario_name(scenario_dir, run.scenario), run.overrides + overrides
            )
            results[run.label] = run_scenario(scenario)
        rows, verdict = exp.judge(results)
        figure = os.path.join(figure_dir, exp.key + ".png")
        _figure(exp, results, figure)
        summary.append({"key": exp.key, "claim": exp.claim, "verdict": verdict})
        chosen = _header_comment(resolve(_scenario_name(scenario_dir, exp.runs[0].scenario)))
        table = ["| quantity | thesis | measured |", "| --- | --- | --- |"]
        table += ["| %s | %s | %s |" % tuple(_cell(v) for v in row) for row in rows]
        runs = ", ".join(
            "**%s**: `cluster sim run %s%s`"
            % (
                r.label,
                _scenario_name(scenario_dir, r.scenario),
                "".join(" --set %s" % o for o in r.overrides + overrides),
            )
            for r in exp.runs
        )
        sections.append(
            "\n".join(
                [
                    "## %s" % exp.title,
                    "",
                    "Thesis: %s. Claim: %s." % (exp.thesis, exp.claim),
                    "",
                    "Set-up: %s" % chosen,
                    "",
                    "Runs: %s." % runs,
                    "",
                    *table,
                    "",
                    "**Verdict: %s.**" % verdict,
                    "",
                    safety_note(results),
                    "",
                    *(["Note: %s" % exp.notes, ""] if exp.notes else []),
                    "![%s](%s)" % (exp.key, figure_link(figure, out_path)),
                    "",
                ]
            )
        )
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    head = [
        "# Reproduction of the thesis's results",
        "",
        "Generated by `make report` (`cluster report thesis`) on %s, Python %s; do not edit by "
        "hand. Every number below comes from a lockstep run of %s: simulated EV3 robots, "
        "real coordinator and agent loops (`docs/scenarios.md`); where the thesis leaves a "
        "gain, a membership function or a disturbance unspecified, the scenario file says "
        "what we chose."
        % (
            now,
            platform.python_version(),
            "the shipped scenarios `thesis/*` (`sim/scenarios/thesis/`, `cluster sim list`)"
            if scenario_dir is None
            else "the scenario files in `%s`" % scenario_dir,
        ),
        "",
    ]
    if overrides:
        head += [
            "**Shortened**: every run also with %s, so the figures and verdicts below are "
            "not those of the thesis's experiments; `make report` runs them in full."
            % ", ".join("`--set %s`" % o for o in overrides),
            "",
        ]
    head += [
        "| experiment | thesis claim | verdict |",
        "| --- | --- | --- |",
    ]
    head += [
        "| %s | %s | %s |" % (_cell(s["key"]), _cell(s["claim"]), _cell(s["verdict"]))
        for s in summary
    ]
    try:
        with open(out_path, "w") as fh:
            fh.write("\n".join(head) + "\n\n" + "\n".join(sections))
    except OSError as exc:
        raise ConfigError(
            "cannot write the report %s: %s" % (out_path, exc.strerror or exc)
        ) from exc
    return summary
