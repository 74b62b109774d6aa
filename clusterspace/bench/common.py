"""Helpers shared by the benchmark scripts (and the integration tests): free loopback
ports, the machine's identity, and a recorder of a live cluster's robot states."""

from __future__ import annotations

import os
import platform
import socket
import threading
import time

#: spacing of the benchmark clusters' robots along their line, m: outside the safety
#: filter's reach (0.33 m with the defaults), so the filter runs its per-tick cost
#: (pruning, pass-through) and no crowd QP; the crowd is ``safety_step_us``'s
SPACING_M = 0.5


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that nothing is bound to right now (TCP, or UDP with
    ``socket.SOCK_DGRAM``)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def machine() -> dict:
    """``{"cpu", "cores", "python", "platform"}`` of this machine (CPU model from
    /proc/cpuinfo when there is one)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


class StateRecorder:
    """Every robot state of cluster ``cluster`` heard on the zenoh ``session``, with its
    local receive time (``time.monotonic``); thread-safe.  ``since(t0)`` gives the
    ``(receive_s, State)`` pairs received at or after ``t0``; ``close()`` undeclares the
    subscriber (the session stays the caller's)."""

    def __init__(self, session, cluster: str):
        from protocol import codec, keys

        self._decode = codec.decode
        self.lock = threading.Lock()
        self.samples: list = []
        self.sub = session.declare_subscriber(keys.robot_wildcard(cluster, "state"), self._on)

    def _on(self, sample) -> None:
        msg = self._decode(sample.payload.to_bytes(), expected_kind="state")
        with self.lock:
            self.samples.append((time.monotonic(), msg))

    def since(self, t0: float) -> list:
        with self.lock:
            return [(t, m) for t, m in self.samples if t >= t0]

    def close(self) -> None:
        self.sub.undeclare()
