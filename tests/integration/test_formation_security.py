"""Formation requests under ``--certs``: the router's ACL lets only the operator
identities (``operator``, ``fault``) ask the coordinator, and only the coordinator serve."""

import subprocess
import sys
import threading
import time

import pytest

from clusterspace.certs import client_tls_settings, init_certs
from protocol import keys
from protocol.formation_wire import (
    FormationView,
    read_reply,
    read_request,
    reply_payload,
    request_payload,
)
from protocol.zenoh_link import (
    ZenohCoordinatorLink,
    make_config,
    open_session,
    request_formation,
)
from tests.integration.conftest import free_port, wait_for_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]

CLUSTER = "secf"
VIEW = FormationView("running", ("x_c", "y_c", "Q_c", "d_c"), (0.0, 0.0, 0.0, 0.3),
                     (0.0, 0.0, 0.0, 0.3), ("r1", "r2"), 1.0)  # fmt: skip


def session(router, certs, identity):
    extra = dict(client_tls_settings(certs, identity), **{"connect/timeout_ms": 5000})
    return open_session(make_config("client", connect=[router], extra=extra))


def serve_in_thread(link, stop, coordinator_id):
    def loop():
        while not stop.is_set():
            for payload, reply in link.formation_requests():
                request, error = read_request(payload)
                ok = request is not None
                reply(reply_payload(coordinator_id, 0.0, request, ok, error, VIEW))
            time.sleep(0.01)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    return thread


def ask(s, seq, tries_s=6.0):
    """The reply's decoded id, or None: asked until ``tries_s`` passed (a fresh route)."""
    deadline = time.monotonic() + tries_s
    while time.monotonic() < deadline:
        got = request_formation(s, CLUSTER, request_payload("operator", seq, 0.0), 1.0)
        if got is not None:
            return read_reply(got).id
    return None


def test_only_operators_ask_and_only_the_coordinator_answers(processes, tmp_path):
    certs = str(tmp_path / "certs")
    init_certs(certs, ["r1", "r2"])
    port = free_port()
    router = "tls/127.0.0.1:%d" % port
    processes.start("router", "router", "--listen", router, "--certs", certs, "--cluster", CLUSTER)
    wait_for_port(port)
    sessions = {}
    stop = threading.Event()
    threads = []
    links = []
    try:
        for ident in ("operator", "fault", "r1", "watch"):
            sessions[ident] = session(router, certs, ident)

        # a robot's identity cannot stand in for the coordinator: its queryable is denied
        sessions["forger"] = session(router, certs, "r1")
        forger = ZenohCoordinatorLink(
            cluster=CLUSTER, router=router, announce=False, session=sessions["forger"]
        )
        links.append(forger)
        threads.append(serve_in_thread(forger, stop, "forger"))
        assert ask(sessions["operator"], 1, tries_s=3.0) is None
        assert forger.formation_requests() == []

        coordinator = ZenohCoordinatorLink(
            cluster=CLUSTER, router=router, zenoh_extra=client_tls_settings(certs, "coordinator")
        )
        links.append(coordinator)
        threads.append(serve_in_thread(coordinator, stop, "coordinator"))
        assert ask(sessions["operator"], 2) == "coordinator"
        assert ask(sessions["fault"], 3) == "coordinator"
        # a robot and a read-only tool ask in vain: their queries never reach it
        assert ask(sessions["r1"], 4, tries_s=2.5) is None
        assert ask(sessions["watch"], 5, tries_s=2.5) is None
        assert ask(sessions["operator"], 6) == "coordinator"  # (the coordinator still serves)
        assert keys.formation_key(CLUSTER) == "cs/secf/formation"

        # the CLI presents the operator identity by default; watch's is refused
        def cli(*extra):
            return subprocess.run(
                [sys.executable, "-m", "clusterspace", "formation", "show", "--router", router]
                + ["--cluster", CLUSTER, "--certs", certs, *extra],
                stdin=subprocess.DEVNULL,
                capture_output=True,
                text=True,
                timeout=30.0,
            )

        shown = cli()
        assert shown.returncode == 0 and "members     r1, r2" in shown.stdout, shown.stderr
        denied = cli("--identity", "watch", "--timeout", "1.5s")
        assert denied.returncode == 2 and "no coordinator of cluster secf" in denied.stderr
    finally:
        stop.set()
        for t in threads:
            t.join(5.0)
        for link in links:
            link.close()
        for s in sessions.values():
            s.close()
