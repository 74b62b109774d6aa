"""Agent tick benchmark: CPU time of one ``AgentRuntime.step`` (what the brick runs at 50 Hz).

Run ``python -m clusterspace.bench.agent``; prints JSON.  The real agent runtime (command
intake with msgpack decode, watchdog, backlash compensation, odometry, two wheel PIDs,
state encoding every ``state_period_s``) ticks at 100 Hz of virtual time with a fresh
command every 25 ms, against

* ``ideal`` - the kinematic plant (no I/O: the agent's own code), and
* ``ev3dev`` - the real ev3dev backend on a fake sysfs tree in a temporary folder (the
  file reads and writes a brick does per tick, on this machine's page cache),

timing every step with ``time.process_time`` deltas summed over batches (CPU, not wall).
"""

from __future__ import annotations

import json
import math
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from agents.backends.ev3dev import Ev3devBackend
from agents.backends.ideal import IdealBackend
from agents.config import AGENT_SCHEMA
from agents.core import AgentCore
from agents.runtime import AgentRuntime
from protocol import codec, ev3
from protocol.inproc import InProcBus
from protocol.messages import Cmd


def fake_tree(root: Path) -> None:
    for index, port in ((0, "outB"), (1, "outC")):
        d = root / "tacho-motor" / ("motor%d" % index)
        d.mkdir(parents=True)
        for name, value in (
            ("address", "ev3-ports:" + port),
            ("count_per_rot", "360"),
            ("position", "0"),
            ("speed", "0"),
            ("duty_cycle_sp", "0"),
            ("command", ""),
            ("stop_action", ""),
            ("polarity", "normal"),
        ):
            (d / name).write_text(value + "\n")


def run(hardware, ticks: int) -> list[float]:
    config = AGENT_SCHEMA.defaults()._replace(backlash_rad=math.radians(3.0))
    bus = InProcBus()
    runtime = AgentRuntime(config, AgentCore(config, hardware), bus.agent_link("r1"))
    coordinator = bus.coordinator_link()
    times = []
    for k in range(ticks):
        now = 0.01 * k
        if k % 3 == 0:  # ~40 Hz commands
            cmd = Cmd(id="r1", seq=k + 1, t=now, twist=[0.1, 0.2], ttl_s=0.25)
            coordinator.send("r1", "cmd", codec.encode(cmd), now)
        t0 = time.process_time()
        runtime.step(now)
        times.append(time.process_time() - t0)
        coordinator.receive(now)
    runtime.stop()
    return times[50:]


def summary(times: list[float]) -> dict:
    times = sorted(times)
    return {
        "p50_us": round(statistics.median(times) * 1e6, 1),
        "p99_us": round(times[int(0.99 * (len(times) - 1))] * 1e6, 1),
        "mean_us": round(statistics.fmean(times) * 1e6, 1),
    }


def main() -> int:
    out = {"python": platform.python_version(), "ticks": 20000}
    out["ideal"] = summary(run(IdealBackend(ev3.WHEEL_RADIUS_M, ev3.WHEEL_SEPARATION_M), 20000))
    with tempfile.TemporaryDirectory() as tmp:
        fake_tree(Path(tmp))
        out["ev3dev_fake_sysfs"] = summary(run(Ev3devBackend(sysfs_root=tmp), 20000))
    json.dump(out, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
