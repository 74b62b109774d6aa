"""Formation requests over real zenoh: the coordinator link's queryable, the tool's
request_formation, and the reply sent from the loop's thread after the callback."""

import threading
import time

import pytest

from protocol import codec
from protocol.errors import LinkError
from protocol.formation_wire import (
    FormationView,
    read_reply,
    read_request,
    reply_payload,
    request_payload,
)
from protocol.zenoh_link import (
    FORMATION_PENDING,
    ZenohCoordinatorLink,
    make_config,
    open_session,
    request_formation,
)

pytestmark = pytest.mark.integration

VIEW = FormationView("running", ("x_c", "y_c", "Q_c", "d_c"), (1.0, 2.0, 0.5, 0.3),
                     (1.0, 2.0, 0.5, 0.4), ("r1", "r2"), 1.0)  # fmt: skip


def tool_session(router):
    return open_session(make_config("client", connect=[router], extra={"connect/timeout_ms": 5000}))


def serve(link, stop, answer=True, period_s=0.02):
    """The coordinator's loop in a thread: every period, answer every request."""
    served = []

    def loop():
        while not stop.is_set():
            for payload, reply in link.formation_requests():
                request, error = read_request(payload)
                served.append((request, error, threading.current_thread().name))
                if answer:
                    ok = request is not None and "d_x" not in request.set
                    reason = error if request is None else ("" if ok else "d_x: unknown variable")
                    reply(reply_payload("coord", 3.5, request, ok, reason, VIEW))
            time.sleep(period_s)

    thread = threading.Thread(target=loop, name="coordinator-loop", daemon=True)
    thread.start()
    return thread, served


def ask(session, cluster, payload, timeout_s=5.0):
    """request_formation, retried while the route to a fresh queryable is being learnt."""
    deadline = time.monotonic() + timeout_s
    while True:
        got = request_formation(session, cluster, payload, timeout_s=1.0)
        if got is not None or time.monotonic() > deadline:
            return got


def test_a_request_is_answered_from_the_loop_thread(router):
    link = ZenohCoordinatorLink(cluster="itf", router=router)
    session = tool_session(router)
    stop = threading.Event()
    thread, served = serve(link, stop)
    try:
        got = ask(session, "itf", request_payload("operator", 7, 0.0, {"d_c": 0.4}, 5.0))
        assert got is not None
        reply = read_reply(got)
        assert reply.ok and reply.reason == "" and reply.seq == 7 and reply.id == "coord"
        assert reply.names == ["x_c", "y_c", "Q_c", "d_c"]
        assert reply.targets == [1.0, 2.0, 0.5, 0.4]
        assert reply.members == ["r1", "r2"] and reply.time_scale == 1.0
        request, error, where = served[-1]
        assert request.set == {"d_c": 0.4} and request.over_s == 5.0 and error == ""
        assert where == "coordinator-loop"

        refused = read_reply(ask(session, "itf", request_payload("operator", 8, 0.0, {"d_x": 1})))
        assert not refused.ok and refused.reason == "d_x: unknown variable" and refused.seq == 8

        # garbage is answered too, with the decoder's reason
        bad = read_reply(ask(session, "itf", b"\x81\xa1v\x01"))
        assert not bad.ok and bad.seq == 0 and bad.reason.startswith("bad formation request:")
    finally:
        stop.set()
        thread.join(5.0)
        session.close()
        link.close()


def test_no_coordinator_means_none_and_an_unanswered_request_is_dropped(router):
    session = tool_session(router)
    try:
        t0 = time.monotonic()
        assert (
            request_formation(session, "nobody", request_payload("operator", 1, 0.0), 0.5) is None
        )
        assert time.monotonic() - t0 < 3.0

        # a stalled loop (never asks for its requests): the requester's timeout ends the
        # wait with zenoh's "Timeout" error reply, which is "no answer", not an error
        stalled = ZenohCoordinatorLink(cluster="its", router=router)
        try:
            deadline = time.monotonic() + 10.0
            held = []
            while not held and time.monotonic() < deadline:
                t0 = time.monotonic()
                got = request_formation(session, "its", request_payload("operator", 3, 0.0), 0.8)
                assert got is None
                held = stalled.formation_requests()
            assert held and time.monotonic() - t0 >= 0.7  # it did wait out its timeout
        finally:
            stalled.close()

        # a loop that takes the request and never answers: the next call drops it, so the
        # requester sees no reply and is not kept waiting until its timeout
        link = ZenohCoordinatorLink(cluster="itg", router=router)
        stop = threading.Event()
        thread, served = serve(link, stop, answer=False)
        try:
            deadline = time.monotonic() + 10.0
            while not served and time.monotonic() < deadline:  # until the route is known
                t0 = time.monotonic()
                got = request_formation(session, "itg", request_payload("operator", 2, 0.0), 4.0)
                elapsed_s = time.monotonic() - t0
                assert got is None
            assert served
            assert elapsed_s < 2.0, elapsed_s
        finally:
            stop.set()
            thread.join(5.0)
            link.close()
    finally:
        session.close()


def test_requests_beyond_the_pending_limit_are_refused_and_close_refuses_the_rest(router):
    link = ZenohCoordinatorLink(cluster="ith", router=router)
    sessions = [tool_session(router) for _ in range(2)]
    results = []
    lock = threading.Lock()

    def one(i):
        try:
            got = request_formation(
                sessions[i % 2], "ith", request_payload("operator", i, 0.0), timeout_s=8.0
            )
            outcome = ("reply", got)
        except LinkError as exc:
            outcome = ("error", str(exc))
        with lock:
            results.append(outcome)

    try:
        # the queryable is known to the router once one request is answered
        stop = threading.Event()
        thread, _ = serve(link, stop)
        assert ask(sessions[0], "ith", request_payload("operator", 0, 0.0)) is not None
        stop.set()
        thread.join(5.0)

        n = FORMATION_PENDING + 4  # nobody serves now: 16 wait, 4 are refused at once
        threads = [threading.Thread(target=one, args=(i,)) for i in range(n)]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            with lock:
                if len(results) >= n - FORMATION_PENDING:
                    break
            time.sleep(0.02)
        with lock:
            early = list(results)
        assert len(early) == n - FORMATION_PENDING
        assert all(kind == "error" and "too many requests" in text for kind, text in early)
        link.close()  # the 16 waiting are refused, not left to time out
        for t in threads:
            t.join(10.0)
        closing = results[len(early) :]
        assert len(closing) == FORMATION_PENDING
        assert all(kind == "error" and "coordinator closing" in text for kind, text in closing)
    finally:
        link.close()
        for s in sessions:
            s.close()


def test_the_reply_payload_round_trips_through_the_codec():
    payload = reply_payload("coord", 1.0, None, False, "x\ny " * 100, VIEW)
    reply = codec.decode(payload, expected_kind="formation_reply")
    assert len(reply.reason) == 256 and "\n" not in reply.reason and reply.reason.endswith("...")
