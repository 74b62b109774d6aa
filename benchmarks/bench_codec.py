"""Wire-codec benchmark: cost of ``protocol.codec.encode`` and ``decode`` per hot message.

Run ``python benchmarks/bench_codec.py`` or ``python -m benchmarks.bench_codec``
(``--help`` for options).  Prints one JSON document: per message (``state``, ``cmd`` and
``status`` with ``--robots`` robots, 3 by default) and operation, the median time of one
call in microseconds (over ``--repeats`` batches timed with :mod:`timeit`, each sized
to last about ``--batch-ms``) and the frame size in bytes.

The messages are shaped like the ones the agents and the coordinator send every control
period (see ``agents/runtime.py`` and ``coordinator/runtime.py``): a state with a flag, a
velocity command, and a status of the three-robot cluster (nine cluster variables) whose
robot entries carry age, counters, pose, flags, ``cmd_seq`` and the sim ground truth.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import sys
import timeit
from typing import Any

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import msgpack  # noqa: E402

from protocol import codec  # noqa: E402
from protocol.messages import Cmd, State, Status  # noqa: E402

STATUS_NAMES = ("x_c", "y_c", "Q_c", "beta_c", "q_c", "p_c", "q1", "q2", "q3")


def sample_messages(robots: int = 3) -> dict[str, Any]:
    """The benchmarked messages by name: ``state``, ``cmd`` and ``status_<robots>r``."""
    state = State(
        "r1", 12345, 1234.5625, [0.5125, -0.25, 3.0], [0.1, 0.2], [1.5, -2.5], 12340, ["saturated"]
    )
    cmd = Cmd("r1", 777, 1234.55, [0.1, -0.2], 0.2)
    n = len(STATUS_NAMES)
    entries = {}
    for i in range(1, robots + 1):
        entries["r%d" % i] = {
            "age_s": 0.02 * i,
            "states": 4000 + i,
            "rejected": 0,
            "pose": [0.5 * i, -0.25 * i, 0.1 * i],
            "flags": [],
            "cmd_seq": 3990 + i,
            "truth": [0.5 * i + 0.01, -0.25 * i, 0.1 * i - 0.01],
        }
    status = Status(
        "coord",
        4242,
        1234.575,
        "running",
        list(STATUS_NAMES),
        [0.1 * k for k in range(n)],
        [0.1 * k + 0.05 for k in range(n)],
        [-0.05] * n,
        entries,
    )
    return {"state": state, "cmd": cmd, "status_%dr" % robots: status}


def time_call(stmt: str, namespace: dict[str, Any], repeats: int, batch_s: float) -> float:
    """Median seconds per run of ``stmt`` over ``repeats`` batches of ~``batch_s`` each.

    ``stmt`` is compiled into :mod:`timeit`'s loop, so it is timed as a plain call site
    (no wrapper function or ``functools.partial`` in between).  The garbage collector
    stays enabled, as in the agents and the coordinator.
    """
    timer = timeit.Timer(stmt, setup="import gc; gc.enable()", globals=namespace)
    timer.timeit(1)  # warm-up
    inner = 1
    while timer.timeit(inner) < batch_s and inner < 1 << 20:
        inner *= 2
    return statistics.median(timer.timeit(inner) / inner for _ in range(repeats))


def run(module: Any, robots: int, repeats: int, batch_s: float) -> list[dict[str, Any]]:
    """Time ``module.encode`` / ``module.decode`` (a codec module) on the sample messages."""
    results = []
    for name, msg in sample_messages(robots).items():
        data = module.encode(msg)
        if module.decode(data, expected_kind=msg.KIND) != msg:
            raise RuntimeError("%s does not round-trip through %s" % (name, module.__name__))
        namespace = {
            "encode": module.encode,
            "decode": module.decode,
            "msg": msg,
            "data": data,
            "kind": msg.KIND,
        }
        ops = (
            ("encode", "encode(msg)"),
            ("decode", "decode(data, expected_kind=kind)"),
        )
        for op, stmt in ops:
            seconds = time_call(stmt, namespace, repeats, batch_s)
            results.append(
                {
                    "message": name,
                    "op": op,
                    "median_us": round(seconds * 1e6, 3),
                    "frame_bytes": len(data),
                }
            )
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python benchmarks/bench_codec.py", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--robots", type=int, default=3, help="robots in the status message (default 3)"
    )
    parser.add_argument("--repeats", type=int, default=51, help="timed batches (default 51)")
    parser.add_argument(
        "--batch-ms", type=float, default=5.0, help="minimum batch length, ms (default 5)"
    )
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.batch_ms <= 0 or args.robots < 0:
        parser.error("--repeats must be >= 1, --batch-ms > 0 and --robots >= 0")
    report = {
        "benchmark": "wire codec",
        "python": platform.python_version(),
        "msgpack": ".".join(str(part) for part in msgpack.version),
        "msgpack_api": codec.MSGPACK_API,
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpus": os.cpu_count(),
        "repeats": args.repeats,
        "batch_ms": args.batch_ms,
        "results": run(codec, args.robots, args.repeats, args.batch_ms / 1e3),
    }
    json.dump(report, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
