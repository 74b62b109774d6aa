"""``cluster formation set/show`` as a real process against a real router, with a
test-side coordinator link answering the requests (the coordinator's end-to-end test
lives with the coordinator)."""

import json
import subprocess
import sys
import threading
import time

import pytest

from protocol.formation_wire import FormationView, read_request, reply_payload
from protocol.zenoh_link import ZenohCoordinatorLink

pytestmark = pytest.mark.integration

NAMES = ("x_c", "y_c", "Q_c", "d_c")


class StandIn:
    """A coordinator's formation loop: accepts shape changes of d_c and Q_c (the targets
    become the values asked), refuses anything else with a reason."""

    def __init__(self, router, cluster):
        self.link = ZenohCoordinatorLink(cluster=cluster, router=router, announce=False)
        self.targets = {"x_c": 1.0, "y_c": 2.0, "Q_c": 0.5, "d_c": 0.3}
        self.requests = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self):
        while not self._stop.is_set():
            for payload, reply in self.link.formation_requests():
                request, error = read_request(payload)
                self.requests.append(request)
                ok, reason = request is not None, error
                if request is not None:
                    unknown = sorted(set(request.set) - {"d_c", "Q_c"})
                    if unknown:
                        ok, reason = (
                            False,
                            "%s: not settable (shape: d_c; heading: Q_c)" % (unknown[0]),
                        )
                    else:
                        self.targets.update(request.set)
                view = FormationView(
                    "running",
                    NAMES,
                    (1.0, 2.0, 0.5, 0.3),
                    tuple(self.targets[n] for n in NAMES),
                    ("r1", "r2"),
                    0.9,
                )
                reply(reply_payload("coord", time.monotonic(), request, ok, reason, view))
            time.sleep(0.01)

    def close(self):
        self._stop.set()
        self._thread.join(5.0)
        self.link.close()


def formation(router, cluster, *args, timeout_s=30.0):
    argv = [sys.executable, "-m", "clusterspace", "formation", *args]
    argv += ["--router", router, "--cluster", cluster]
    return subprocess.run(
        argv, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout_s
    )


def test_set_show_refuse_and_no_coordinator(router):
    stand_in = StandIn(router, "itcli")
    try:
        done = formation(router, "itcli", "set", "d_c=0.45", "Q_c=1.25", "--over", "2s")
        assert done.returncode == 0, done.stderr
        assert "accepted: d_c=0.45 Q_c=1.25 over 2 s" in done.stdout
        row = [line.split() for line in done.stdout.splitlines() if line.startswith("d_c")]
        assert row == [["d_c", "0.3000", "0.4500"]]
        request = stand_in.requests[-1]
        assert request.set == {"d_c": 0.45, "Q_c": 1.25} and request.over_s == 2.0
        assert request.id == "operator"

        shown = formation(router, "itcli", "show", "--json")
        assert shown.returncode == 0, shown.stderr
        reply = json.loads(shown.stdout)
        assert reply["ok"] and reply["members"] == ["r1", "r2"] and reply["time_scale"] == 0.9
        assert dict(zip(reply["names"], reply["targets"]))["Q_c"] == 1.25
        assert stand_in.requests[-1].set == {}
        table = formation(router, "itcli", "show")
        assert table.returncode == 0 and "members     r1, r2" in table.stdout
        assert "time scale  0.900" in table.stdout

        refused = formation(router, "itcli", "set", "x_c=3")
        assert refused.returncode == 1
        assert refused.stderr.strip().splitlines()[-1] == (
            "cluster formation: refused: x_c: not settable (shape: d_c; heading: Q_c)"
        )
        assert refused.stdout == ""

        bad = formation(router, "itcli", "set", "d_c=wide")
        assert bad.returncode == 2 and "not a finite number" in bad.stderr
    finally:
        stand_in.close()

    t0 = time.monotonic()
    nobody = formation(router, "itcli", "show", "--timeout", "1s")
    assert nobody.returncode == 2
    assert "no coordinator of cluster itcli answered within 1 s" in nobody.stderr
    assert time.monotonic() - t0 < 20.0
