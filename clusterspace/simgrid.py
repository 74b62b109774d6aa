"""``cluster sim grid``: the resilience grid of :mod:`sim.sweep` from the command line.

Runs every ``(controller, loss, delay)`` cell (:func:`sim.sweep.run_sweep`), prints one
line per cell, and on request writes the sweep as JSON (``--json``), its figures
(``--figures``, :func:`sim.plots.write_sweep_figures`) and the section "Lockstep sweep: loss and
delay" of a Markdown document (``--doc``, :func:`sim.reports.resilience.write_doc_section`);
``--from-json`` re-renders figures and document from a stored sweep without running.

The command line stored in the JSON (and shown in the document) is rebuilt from the
parsed options by :func:`command_line`: ``cluster sim grid`` and every option that differs
from its default, in the order of ``--help``, so it reruns the same grid.

The name is ``grid`` (not ``sweep``): the controllers x loss x delay grid is hard-wired
here; ``cluster sim sweep`` is kept for a general sweep read from a file.
"""

import argparse
import json
import os
import shlex
import sys

from protocol.errors import ConfigError

#: ``(option, dest)`` of the options that take a value, in the order of ``--help``
_VALUE_OPTIONS = (
    ("--scenario", "scenario"),
    ("--controllers", "controllers"),
    ("--loss", "loss"),
    ("--delay-ms", "delay_ms"),
    ("--jitter-fraction", "jitter_fraction"),
    ("--duration", "duration"),
    ("--settle", "settle"),
    ("--final-window", "final_window"),
    ("--keep-disturbances", "keep_disturbances"),
    ("--workers", "workers"),
    ("--compare-delay-compensation", "compare_delay_compensation"),
    ("--set", "overrides"),
    ("--json", "json"),
    ("--figures", "figures"),
    ("--doc", "doc"),
)
PROG = "cluster sim grid"

#: the option defaults: those of :func:`sim.sweep.run_sweep`, written out so that building
#: the ``cluster`` parser does not import the simulator (a test keeps them equal)
DEFAULTS = {
    "scenario": "sim/scenarios/line-pd.toml",
    "controllers": ("pd", "bafc", "kinematic", "smc", "asmc", "fasmc", "mpc"),
    "loss": (0.0, 0.1, 0.2, 0.3, 0.4),
    "delay_s": (0.0, 0.05, 0.1, 0.15, 0.2),
    "duration_s": 60.0,
    "settle_s": 10.0,
    "final_window_s": 2.0,
    "jitter_fraction": 0.2,
    "workers": 2,
}


def _add_options(p):
    p.add_argument(
        "--scenario",
        default=None,
        help="base scenario: a shipped name or a file (default: line-pd, %s)"
        % DEFAULTS["scenario"],
    )
    p.add_argument(
        "--controllers",
        default=",".join(DEFAULTS["controllers"]),
        help="comma-separated controller kinds (default: %(default)s)",
    )
    p.add_argument(
        "--loss",
        default=",".join("%g" % (100 * v) for v in DEFAULTS["loss"]),
        help="comma-separated loss probabilities, %% (default: %(default)s)",
    )
    p.add_argument(
        "--delay-ms",
        default=",".join("%g" % (1000 * v) for v in DEFAULTS["delay_s"]),
        help="comma-separated one-way delays, ms (default: %(default)s)",
    )
    p.add_argument(
        "--jitter-fraction",
        type=float,
        default=DEFAULTS["jitter_fraction"],
        help="jitter as a fraction of the delay (default: %(default)s)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=DEFAULTS["duration_s"],
        help="simulated seconds per run (default: %(default)s)",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=DEFAULTS["settle_s"],
        help="RMS counts samples from this time on, s (default: %(default)s)",
    )
    p.add_argument(
        "--final-window",
        type=float,
        default=DEFAULTS["final_window_s"],
        help="final error = mean over the last S seconds (default: %(default)s)",
    )
    p.add_argument(
        "--keep-disturbances",
        action="store_true",
        help="keep the base scenario's [[disturbances]] (default: removed)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=DEFAULTS["workers"],
        help="worker processes (default: %(default)s)",
    )
    p.add_argument(
        "--compare-delay-compensation",
        action="store_true",
        help="run every cell twice, with the coordinator's "
        "[cluster].delay_compensation off and on (same seed)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario override applied to every cell (repeatable), e.g. "
        "cluster.state_timeout_s=0.5",
    )
    p.add_argument("--json", metavar="OUT.json", help="write the sweep as JSON (default: none)")
    p.add_argument(
        "--from-json",
        metavar="IN.json",
        help="run nothing: read a sweep written by --json and write its "
        "--figures and --doc (the document keeps the command stored in it) (default: none, run "
        "the grid)",
    )
    p.add_argument(
        "--figures", metavar="DIR", help="write the PNG figures into DIR (default: none)"
    )
    p.add_argument(
        "--doc",
        metavar="FILE.md",
        help="write the section 'Lockstep sweep: loss and delay' of FILE.md "
        "(created if missing; needs --figures for the images) (default: none)",
    )


def add_parser(sim_sub, formatter):
    """Add ``grid`` to the ``cluster sim`` sub-parsers ``sim_sub``; return its parser."""
    p = sim_sub.add_parser(
        "grid",
        formatter_class=formatter,
        help="resilience grid: every controller over network loss x delay, lockstep",
        description="Run every (controller, loss, delay) cell of a resilience sweep in the "
        "lockstep simulator, faults on both directions of every robot's link for the whole "
        "run; print one line per cell, optionally write JSON, figures and the section "
        "'Lockstep sweep: loss and delay' of a Markdown document (docs/resilience.md).",
    )
    _add_options(p)
    return p


def _defaults():
    p = argparse.ArgumentParser(add_help=False)
    _add_options(p)
    return vars(p.parse_args([]))


def command_line(args):
    """The ``cluster sim grid ...`` command (str) that reruns the grid of parsed ``args``:
    every option (but ``--from-json``) whose value differs from its default, shell-quoted."""
    defaults = _defaults()
    words = PROG.split()
    for option, dest in _VALUE_OPTIONS:
        value = getattr(args, dest)
        if value == defaults[dest]:
            continue
        if value is True:
            words.append(option)
        elif isinstance(value, list):
            for item in value:
                words += [option, item]
        else:
            words += [option, str(value)]
    return shlex.join(words)


def _numbers(text, what):
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise ConfigError("%s: expected comma-separated numbers, got %r" % (what, text)) from exc
    if not values:
        raise ConfigError("%s: no values in %r" % (what, text))
    return values


def _progress_line(cell, done, total, compared):
    """One line of progress for ``cell`` (a cell of :func:`sim.sweep.run_sweep`), mm."""
    rms, fin = cell["rms"], cell["final"]

    def fmt(v):
        return "   n/a" if v is None else "%6.1f" % (1e3 * v)

    comp = {True: " comp on ", False: " comp off", None: ""}[
        cell.get("delay_compensation") if compared else None
    ]
    return (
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
        )
    )


def run(args, stop):
    """Run ``cluster sim grid`` from parsed ``args``; return the exit code (0).

    Bad arguments raise ConfigError (the CLI prints it and exits with 2).  ``stop`` is not
    polled: the grid runs to its end (Ctrl-C interrupts the worker pool).
    """
    from sim import plots, sweep
    from sim.catalog import resolve
    from sim.reports import resilience

    if args.from_json:
        try:
            with open(args.from_json) as fh:
                data = json.load(fh)
        except (OSError, ValueError) as exc:
            raise ConfigError("--from-json: cannot read %s: %s" % (args.from_json, exc)) from exc
        figures = plots.write_sweep_figures(data, args.figures) if args.figures else []
        if args.doc:
            resilience.write_doc_section(
                data, args.doc, figures, data.get("command", PROG), args.from_json
            )
        return 0
    controllers = [k.strip() for k in args.controllers.split(",") if k.strip()]
    loss = [v / 100.0 for v in _numbers(args.loss, "--loss")]
    delay = [v / 1000.0 for v in _numbers(args.delay_ms, "--delay-ms")]

    def progress(cell, done, total):
        print(_progress_line(cell, done, total, args.compare_delay_compensation), flush=True)

    data = sweep.run_sweep(
        scenario_path=sweep.DEFAULT_SCENARIO if args.scenario is None else resolve(args.scenario),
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
    command = command_line(args)
    data["command"] = command
    print("%d cells in %.1f s wall" % (len(data["cells"]), data["wall_time_s"]), flush=True)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as fh:
            json.dump(data, fh, indent=1, sort_keys=True, allow_nan=False)
            fh.write("\n")
    figures = plots.write_sweep_figures(data, args.figures) if args.figures else []
    if args.doc:
        resilience.write_doc_section(data, args.doc, figures, command, args.json)
    sys.stdout.flush()
    return 0
