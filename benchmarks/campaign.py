"""What the campaigns (``benchmarks/safety_campaign.py``, ``benchmarks/reform_campaign.py``)
share: their command line's common options, the check of ``--case`` ids, and the run of
the cases over a pool of worker processes with a progress line per case."""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

__all__ = [
    "campaign_parser",
    "checked_ids",
    "cpu_model",
    "load_average",
    "run_cases",
    "run_facts",
]


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; else ``platform.processor()``)."""
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run_facts(
    name: str,
    mode: str,
    records: Sequence[dict[str, Any]],
    base_seed: int,
    jobs: int,
    wall_s: float,
) -> dict[str, Any]:
    """The head of a campaign's summary: ``campaign`` (``name``), ``mode``, ``base_seed``
    (the records', else ``base_seed``), the UTC date, the machine (``cpu_model``, ``cpus``,
    ``load_average``), ``jobs``, ``python`` and ``wall_s``."""
    return {
        "campaign": name,
        "mode": mode,
        "base_seed": records[0].get("base_seed", base_seed) if records else base_seed,
        "date_utc": time.strftime("%Y-%m-%dT%H:%MZ", time.gmtime()),
        "cpu_model": cpu_model(),
        "cpus": os.cpu_count(),
        "load_average": load_average(),
        "jobs": jobs,
        "python": platform.python_version(),
        "wall_s": round(wall_s, 1),
    }


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the system has none)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover - not on Linux
        return None


def campaign_parser(prog: str, base_seed: int) -> argparse.ArgumentParser:
    """The parser of a campaign ``prog`` with the options every campaign takes: ``--quick``,
    ``--jobs`` (default 2), ``--out``, ``--case`` (repeatable) and ``--seed`` (default
    ``base_seed``); the campaign adds its own."""
    parser = argparse.ArgumentParser(prog=prog)
    parser.add_argument("--quick", action="store_true", help="a handful of each category")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--out", help="also write the JSON summary to this file")
    parser.add_argument(
        "--case", action="append", default=[], help="run only this case id (repeatable)"
    )
    parser.add_argument("--seed", type=int, default=base_seed, help="the campaign's base seed")
    return parser


def checked_ids(
    ids: Iterable[str], build_case: Callable[[str, int], Any], seed: int
) -> list | None:
    """``ids`` as a list once ``build_case(id, seed)`` accepts each; None after printing
    ``error: ...`` (the ValueError of the first it refuses) to stderr."""
    out = list(ids)
    for case_id in out:
        try:
            build_case(case_id, seed)
        except ValueError as exc:
            print("error: %s" % exc, file=sys.stderr)
            return None
    return out


def run_cases(
    work: Sequence[tuple],
    jobs: int,
    worker: Callable[[tuple], dict[str, Any]],
    on_record: Callable[[dict[str, Any]], None] | None = None,
    detail: Callable[[dict[str, Any]], str] = lambda record: "",
) -> tuple[list[dict[str, Any]], int, float]:
    """Run ``worker`` on every item of ``work`` (its records come back in any order) in
    ``jobs`` forked worker processes (1: in this process); ``on_record`` sees each record
    as it arrives.  Prints ``[done/total elapsed] id ok|FAIL <detail> (wall)`` per record
    to stderr.  Returns ``(records, jobs used, wall time s)``."""
    start = time.perf_counter()
    records: list[dict[str, Any]] = []
    jobs = max(1, min(jobs, len(work)))
    pool = multiprocessing.get_context("fork").Pool(jobs) if jobs > 1 else None
    try:
        results = pool.imap_unordered(worker, work) if pool else map(worker, work)
        for done, record in enumerate(results, 1):
            records.append(record)
            if on_record is not None:
                on_record(record)
            print(
                "[%d/%d %.0fs] %s %s%s (%.1fs)%s"
                % (
                    done,
                    len(work),
                    time.perf_counter() - start,
                    record["id"],
                    "FAIL" if record["failed"] else "ok",
                    detail(record),
                    record["wall_s"],
                    ": " + "; ".join(record["failed"]) if record["failed"] else "",
                ),
                file=sys.stderr,
                flush=True,
            )
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return records, jobs, time.perf_counter() - start
