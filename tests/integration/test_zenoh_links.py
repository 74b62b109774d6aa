"""The zenoh links against a real router process on loopback (no mocked zenoh)."""

import time

import pytest

from protocol import codec
from protocol.messages import Cmd, Info, State
from protocol.zenoh_link import ZenohAgentLink, ZenohCoordinatorLink

pytestmark = pytest.mark.integration


def wait_until(predicate, timeout_s=5.0, step_s=0.01):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(step_s)
    return predicate()


def state(rid, seq):
    return codec.encode(
        State(
            id=rid,
            seq=seq,
            t=0.0,
            pose=[1.0, 2.0, 0.5],
            twist=[0.0, 0.0],
            wheel_speeds=[0.0, 0.0],
            cmd_seq=-1,
            flags=[],
        )
    )


def test_state_cmd_presence_and_info_round_trip(router):
    coord = ZenohCoordinatorLink(cluster="it", router=router)
    agent = ZenohAgentLink("r1", cluster="it", router=router, lease_ms=1000)
    try:
        assert wait_until(lambda: coord.present_robots() == {"r1"})
        assert wait_until(agent.coordinator_present)
        agent.set_info(
            codec.encode(
                Info(
                    id="r1",
                    seq=0,
                    t=0.0,
                    backend="ideal",
                    version="x",
                    wheel_radius_m=0.028,
                    wheel_separation_m=0.118,
                    max_wheel_speed_radps=15.0,
                    fault={},
                )
            )
        )
        got = []
        sent = iter(range(1, 10**6))

        def five_arrived():
            # states are best effort (congestion DROP): a loaded router may drop some, so
            # keep publishing, one every 10 ms, until five have made the round trip
            agent.send("state", state("r1", next(sent)), 0.0)
            got.extend(coord.receive(0.0))
            return len(got) >= 5

        assert wait_until(five_arrived)
        assert {(rid, ch) for rid, ch, _ in got} == {("r1", "state")}
        seqs = [codec.decode(p).seq for _, _, p in got]
        assert seqs == sorted(set(seqs)) and seqs[0] >= 1  # in order, none twice

        cmd = codec.encode(Cmd(id="r1", seq=7, t=0.0, twist=[0.1, 0.0], ttl_s=0.25))
        coord.send("r1", "cmd", cmd, 0.0)
        received = wait_until(lambda: agent.receive(0.0))
        assert received == [("cmd", cmd)]

        info = coord.query_info("r1", timeout_s=2.0)
        assert codec.decode(info, expected_kind="info").backend == "ideal"
    finally:
        agent.close()
    # a closed agent's liveliness token disappears promptly
    assert wait_until(lambda: coord.present_robots() == frozenset(), timeout_s=2.0)
    coord.close()


def test_commands_reach_only_their_robot(router):
    coord = ZenohCoordinatorLink(cluster="it2", router=router)
    a1 = ZenohAgentLink("r1", cluster="it2", router=router)
    a2 = ZenohAgentLink("r2", cluster="it2", router=router)
    try:
        assert wait_until(lambda: coord.present_robots() == {"r1", "r2"})
        cmd = codec.encode(Cmd(id="r2", seq=1, t=0.0, twist=[0.0, 0.5], ttl_s=0.25))
        coord.send("r2", "cmd", cmd, 0.0)
        assert wait_until(lambda: a2.receive(0.0)) == [("cmd", cmd)]
        time.sleep(0.2)
        assert a1.receive(0.0) == []
    finally:
        for link in (a1, a2, coord):
            link.close()
