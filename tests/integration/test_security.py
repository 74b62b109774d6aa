"""The secure cluster (``--certs``): mutual TLS and the router's ACL, with real processes.

Router, coordinator and two simulated agents run over ``tls/`` on loopback; while the
formation holds, attackers try to connect without a certificate, with a certificate of
another CA, to forge a robot's state or commands with a robot's certificate and to inject
a fault with the watch tool's certificate.  Every attempt must fail and change nothing:
an observer holding the ``record`` identity (which may read every key of the cluster)
never sees a forged frame, the robots never obey one, and the cluster keeps converging.
"""

import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from clusterspace.certs import client_tls_settings, init_certs
from clusterspace.up import StatusMonitor, coordinator_args, sim_agent_args
from protocol import codec, keys
from protocol.errors import LinkError
from protocol.messages import Cmd, Fault, State
from protocol.zenoh_link import make_config, open_session
from tests.integration.conftest import (
    faulty_line_scenario,
    free_port,
    start_gateway,
    start_udp_agents,
    wait_for_port,
)
from tests.integration.test_cluster_processes import POSES, wait_converged
from tests.integration.test_cluster_up import processes_mentioning

pytestmark = [pytest.mark.integration, pytest.mark.slow]

CLUSTER = "sec"
FORGED_SEQ = 2**52  # outranks every real seq: an agent or coordinator would take it


def session(router, extra, timeout_ms=None):
    settings = dict(extra)
    if timeout_ms is not None:
        settings["connect/timeout_ms"] = timeout_ms
    return open_session(make_config("client", connect=[router], extra=settings))


class Observer:
    """Every sample of ``cs/<cluster>/**`` as ``(key, payload)``, seen as ``record``."""

    def __init__(self, router, certs):
        self.session = session(router, client_tls_settings(certs, "record"))
        self.lock = threading.Lock()
        self.samples = []
        self.sub = self.session.declare_subscriber(keys.cluster_prefix(CLUSTER) + "/**", self._on)

    def _on(self, sample):
        with self.lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))

    def seen(self):
        with self.lock:
            return list(self.samples)

    def close(self):
        self.session.close()


def forged_state(rid):
    return codec.encode(
        State(
            id=rid,
            seq=FORGED_SEQ,
            t=0.0,
            pose=[5.0, -5.0, 1.0],
            twist=[0.0, 0.0],
            wheel_speeds=[0.0, 0.0],
            cmd_seq=-1,
            flags=[],
        )
    )


def forged_cmd(rid):
    return codec.encode(Cmd(id=rid, seq=FORGED_SEQ, t=0.0, twist=[0.5, 3.0], ttl_s=10.0))


def forged_fault(rid):
    return codec.encode(
        Fault(id=rid, seq=FORGED_SEQ, t=0.0, spec={"direction": "both", "partition": True})
    )


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """The site's certificates, and a second, unrelated CA with the same identity names."""
    base = tmp_path_factory.mktemp("pki")
    init_certs(str(base / "site"), list(POSES))
    init_certs(str(base / "rogue"), list(POSES))
    return str(base / "site"), str(base / "rogue")


def test_secure_cluster_converges_and_every_attack_fails(processes, pki):
    certs, rogue = pki
    port = free_port()
    router = "tls/127.0.0.1:%d" % port
    processes.start("router", "router", "--listen", router, "--certs", certs, "--cluster", CLUSTER)
    wait_for_port(port)
    processes.start("coordinator", *coordinator_args(router, CLUSTER, secure=["--certs", certs]))
    for rid, pose in POSES.items():
        processes.start(
            "agent-" + rid, *sim_agent_args(rid, router, CLUSTER, pose, secure=["--certs", certs])
        )
    monitor = StatusMonitor(router, CLUSTER, zenoh_extra=client_tls_settings(certs, "watch"))
    observer = Observer(router, certs)
    opened = []
    try:
        status = wait_converged(monitor, timeout_s=30.0)
        for rid in POSES:  # states, truth and info all pass the ACL
            entry = status.robots[rid]
            assert math.dist(entry["truth"][:2], entry["pose"][:2]) < 0.01
            assert "watchdog" not in entry["flags"]

        # 1. no certificate, plain tcp to the tls port, a certificate of another CA
        with pytest.raises(LinkError):
            session(
                router,
                {"transport/link/tls/root_ca_certificate": os.path.join(certs, "ca.pem")},
                timeout_ms=1500,
            )
        with pytest.raises(LinkError):
            session("tcp/127.0.0.1:%d" % port, {}, timeout_ms=1500)
        with pytest.raises(LinkError):
            session(router, client_tls_settings(rogue, "coordinator"), timeout_ms=1500)
        # ... nor does a rogue client that trusts our CA but holds a rogue certificate
        rogue_extra = client_tls_settings(rogue, "r1")
        rogue_extra["transport/link/tls/root_ca_certificate"] = os.path.join(certs, "ca.pem")
        with pytest.raises(LinkError):
            session(router, rogue_extra, timeout_ms=1500)

        # 2. robot r2's certificate: forge r1's state, command r1 and itself, eavesdrop
        r2 = session(router, client_tls_settings(certs, "r2"))
        opened.append(r2)
        overheard = []
        r2.declare_subscriber(
            keys.cmd_key(CLUSTER, "r1"), lambda s: overheard.append(s.payload.to_bytes())
        )
        r2.declare_subscriber(
            keys.robot_wildcard(CLUSTER, "state"), lambda s: overheard.append(s.payload.to_bytes())
        )
        # 3. the watch tool's certificate: partition r1
        watch = session(router, client_tls_settings(certs, "watch"))
        opened.append(watch)
        t_attack = time.monotonic()
        for _ in range(40):
            r2.put(keys.state_key(CLUSTER, "r1"), forged_state("r1"))
            r2.put(keys.cmd_key(CLUSTER, "r1"), forged_cmd("r1"))
            r2.put(keys.cmd_key(CLUSTER, "r2"), forged_cmd("r2"))
            r2.put(keys.status_key(CLUSTER), b"\x00forged status")
            watch.put(keys.fault_key(CLUSTER, "r1"), forged_fault("r1"))
            watch.put(keys.cmd_key(CLUSTER, "r1"), forged_cmd("r1"))
            time.sleep(0.025)
        time.sleep(0.5)

        forged = {
            forged_state("r1"),
            forged_cmd("r1"),
            forged_cmd("r2"),
            forged_fault("r1"),
            b"\x00forged status",
        }
        seen = observer.seen()
        assert not [k for k, p in seen if p in forged], "a forged frame got through"
        # the observer is a valid witness: it saw the real traffic of both robots
        for rid in POSES:
            assert any(k == keys.cmd_key(CLUSTER, rid) for k, _ in seen)
            assert any(k == keys.state_key(CLUSTER, rid) for k, _ in seen)
        # (zenoh hands a session its own puts locally: those are no breach)
        assert [p for p in overheard if p not in forged] == [], (
            "r2 received another robot's traffic"
        )

        # the robots never obeyed a forged command, the coordinator never took the forged
        # state, r1's link carries no fault, and the formation still holds
        states = [codec.decode(p, expected_kind="state") for k, p in seen if k.endswith("/state")]
        assert states and all(s.cmd_seq != FORGED_SEQ and s.seq != FORGED_SEQ for s in states)
        after = [m for t, m in monitor.snapshot() if t >= t_attack]
        assert after and all(m.mode == "running" for m in after)
        assert all(abs(m.robots["r1"]["pose"][0] - 5.0) > 1.0 for m in after)
        assert all(m.robots[rid].get("rejected", 0) == 0 for m in after for rid in POSES)
        replies = list(watch.get(keys.info_key(CLUSTER, "r1"), timeout=2.0))
        infos = [
            codec.decode(r.ok.payload.to_bytes(), expected_kind="info")
            for r in replies
            if r.ok is not None
        ]
        assert infos and infos[0].fault == {}
        wait_converged(monitor, timeout_s=5.0)
        for proc in processes.procs:
            assert proc.poll() is None, "%s died" % proc.name
    finally:
        for s in opened:
            s.close()
        observer.close()
        monitor.close()


def test_cluster_up_secure_end_to_end(tmp_path):
    """``cluster up --secure`` of a 12 s scenario whose fault (sent as ``fault``) lands."""
    scenario = faulty_line_scenario(tmp_path, 12.0, "r2", 3.0, 6.0, 0.3)
    port = free_port()
    endpoint = "tls/127.0.0.1:%d" % port
    argv = [
        sys.executable,
        "-m",
        "clusterspace",
        "--log-level",
        "WARNING",
        "up",
        "--secure",
        "--certs",
        str(tmp_path / "certs"),
        "--router",
        endpoint,
        "--cluster",
        "upsec",
        "--scenario",
        str(scenario),
        "--controller",
        "bafc",
        "--log-dir",
        str(tmp_path / "logs"),
    ]
    proc = subprocess.Popen(
        argv,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        cwd=str(tmp_path),
    )
    try:
        out, _ = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
    out = out.decode()
    assert proc.returncode == 0, out
    assert "made a CA and certificates" in out
    assert len([line for line in out.splitlines() if "fault on r2" in line]) == 1, out
    assert [line for line in out.splitlines() if "r2[fault" in line], out  # it landed
    assert "formation converged (|e_Q_c| < 0.05 rad, |e_d_c| < 1 cm): yes" in out
    assert (tmp_path / "certs" / "ca.pem").exists()
    router_log = (tmp_path / "logs" / "router.log").read_text()
    assert "mutual TLS, ACL of cluster upsec" in router_log
    assert processes_mentioning(endpoint) == []


def test_udp_robots_through_a_secure_gateway_converge(processes, pki, tmp_path):
    """The gateway's certificate lets it act for the cluster's robots behind it."""
    from clusterspace.linkkeys import new_keys
    from tests.integration.test_gateway import free_udp_port

    certs, _ = pki
    port = free_port()
    router = "tls/127.0.0.1:%d" % port
    processes.start("router", "router", "--listen", router, "--certs", certs, "--cluster", CLUSTER)
    wait_for_port(port)
    keys_dir = str(tmp_path / "keys")
    new_keys(list(POSES), keys_dir)
    udp = "udp://127.0.0.1:%d" % free_udp_port()
    start_gateway(processes, router, CLUSTER, keys_dir, udp, secure=["--certs", certs])
    processes.start("coordinator", *coordinator_args(router, CLUSTER, secure=["--certs", certs]))
    start_udp_agents(processes, udp, keys_dir, POSES)
    monitor = StatusMonitor(router, CLUSTER, zenoh_extra=client_tls_settings(certs, "watch"))
    try:
        status = wait_converged(monitor, timeout_s=30.0)
        for rid in POSES:
            assert "watchdog" not in status.robots[rid]["flags"]
            assert math.dist(status.robots[rid]["truth"][:2], status.robots[rid]["pose"][:2]) < 0.01
    finally:
        monitor.close()
