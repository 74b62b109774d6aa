"""The gateway holds a UDP robot's fault layer, so it reports that robot's fault itself."""

import socket
import time

import pytest

from clusterspace.gateway import Gateway, load_keys
from clusterspace.linkkeys import new_keys
from protocol import codec
from protocol.messages import Fault, Info, State
from protocol.udp_frames import ROBOT, FrameAuth, load_key
from protocol.zenoh_link import ZenohCoordinatorLink, make_config, open_session

pytestmark = pytest.mark.integration


def state(seq, flags=()):
    return codec.encode(
        State(
            id="r1",
            seq=seq,
            t=0.0,
            pose=[0.0, 0.0, 0.0],
            twist=[0.0, 0.0],
            wheel_speeds=[0.0, 0.0],
            cmd_seq=-1,
            flags=list(flags),
        )
    )


INFO = codec.encode(
    Info(
        id="r1",
        seq=0,
        t=0.0,
        backend="ev3dev",
        version="0.1.0",
        wheel_radius_m=0.028,
        wheel_separation_m=0.118,
        max_wheel_speed_radps=15.0,
        fault={},
    )
)


class Rig:
    def __init__(self, router, tmp_path):
        keys_dir = str(tmp_path / "keys")
        new_keys(["r1"], keys_dir)
        self.session = open_session(make_config("client", connect=[router]))
        self.gateway = Gateway(load_keys(keys_dir), ("127.0.0.1", 0), "itgf", self.session)
        self.coordinator = ZenohCoordinatorLink(cluster="itgf", router=router)
        self.robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.auth = FrameAuth(load_key(keys_dir + "/r1.key"), ROBOT, "r1")
        self.seq = 0
        self.states = []
        self.fault_seq = 0

    def send(self, channel, payload):
        self.robot.sendto(self.auth.seal(channel, payload), self.gateway.address)

    def pump(self, seconds, states=True):
        """Run the gateway in real time; the robot sends a state every 25 ms if ``states``."""
        deadline = time.monotonic() + seconds
        next_state = time.monotonic()
        while time.monotonic() < deadline:
            if states and time.monotonic() >= next_state:
                self.seq += 1
                self.send("state", state(self.seq))
                next_state += 0.025
            self.gateway.step(time.monotonic())
            for _rid, channel, payload in self.coordinator.receive(time.monotonic()):
                if channel == "state":
                    self.states.append((time.monotonic(), codec.decode(payload, "state")))
            time.sleep(0.005)

    def fault(self, spec):
        self.fault_seq += 1
        self.coordinator.send(
            "r1",
            "fault",
            codec.encode(Fault(id="r1", seq=self.fault_seq, t=0.0, spec=spec)),
            time.monotonic(),
        )

    def info_fault(self):
        payload = self.coordinator.query_info("r1", timeout_s=2.0)
        assert payload is not None, "no info reply for r1"
        return codec.decode(payload, "info").fault

    def wait_present(self):
        deadline = time.monotonic() + 5
        while "r1" not in self.coordinator.present_robots() and time.monotonic() < deadline:
            self.pump(0.05)
        assert "r1" in self.coordinator.present_robots()

    def close(self):
        self.robot.close()
        self.coordinator.close()
        self.gateway.close()
        self.session.close()


def pump_until(rig, condition, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        rig.pump(0.05)
        if condition():
            return
    raise AssertionError("%s: not within %.1f s" % (what, timeout_s))


def test_info_and_states_of_a_udp_robot_report_the_gateways_fault(router, tmp_path):
    rig = Rig(router, tmp_path)
    try:
        rig.send("info", INFO)
        rig.wait_present()
        assert rig.info_fault() == {}
        spec = {"direction": "to_robot", "delay_s": 0.01, "for_s": 1.0}
        t_set = time.monotonic()
        rig.fault(spec)
        pump_until(
            rig,
            lambda: rig.gateway.robots["r1"].fault_spec == spec,
            2.0,
            "the gateway applies the fault",
        )
        assert rig.info_fault() == spec
        # the brick re-sends its own info (fault {}): the gateway still reports its layer
        rig.send("info", INFO)
        n = len(rig.states)
        rig.pump(0.2)
        assert rig.info_fault() == spec
        flagged = [m for _, m in rig.states[n:]]
        assert flagged and all("fault" in m.flags for m in flagged)
        # the timed fault runs out: info and states are clean again
        pump_until(
            rig, lambda: rig.gateway.robots["r1"].fault_spec == {}, 2.0, "the timed fault expires"
        )
        assert time.monotonic() - t_set >= 1.0
        assert rig.info_fault() == {}
        n = len(rig.states)
        rig.pump(0.2)
        clean = [m for _, m in rig.states[n:]]
        assert clean and all("fault" not in m.flags for m in clean)
        assert rig.gateway.rejected == {}
    finally:
        rig.close()


def test_the_gateway_keeps_the_bricks_body_radius_echoes_the_fault_seq_and_refuses_replays(
    router, tmp_path
):
    """The brick's info goes out with its optional fields (the body radius the safety
    filter needs was dropped), plus ``fault_seq``, the seq of the fault frame in force (a
    tool confirms *its* request by it); a replayed fault frame is refused, as an agent
    refuses it."""
    brick_info = codec.encode(codec.decode(INFO, "info"), {"body_radius_m": 0.09})
    rig = Rig(router, tmp_path)
    try:
        rig.send("info", brick_info)
        rig.wait_present()

        def info():
            extras = {}
            payload = rig.coordinator.query_info("r1", timeout_s=2.0)
            return codec.decode(payload, "info", extras=extras), extras

        assert info()[1] == {"body_radius_m": 0.09, "fault_seq": -1}
        spec = {"direction": "to_robot", "loss": 0.1}
        rig.fault(spec)
        pump_until(
            rig, lambda: rig.gateway.robots["r1"].fault_spec == spec, 2.0, "the fault applies"
        )
        msg, extras = info()
        assert msg.fault == spec and extras == {"body_radius_m": 0.09, "fault_seq": 1}
        rig.fault({})
        pump_until(rig, lambda: rig.gateway.robots["r1"].fault_spec == {}, 2.0, "cleared")
        rig.fault_seq = 0  # the first frame again: a replay
        rig.fault(spec)
        pump_until(rig, lambda: rig.gateway.rejected.get("fault_replayed") == 1, 2.0, "refused")
        assert rig.gateway.robots["r1"].fault_spec == {} and info()[1]["fault_seq"] == 2
    finally:
        rig.close()


def test_a_cleared_fault_and_a_withdrawn_link_leave_the_robot_clean(router, tmp_path):
    rig = Rig(router, tmp_path)
    try:
        rig.send("info", INFO)
        rig.wait_present()
        rig.fault({"direction": "from_robot", "partition": True})
        pump_until(
            rig,
            lambda: rig.gateway.robots["r1"].fault_spec != {},
            2.0,
            "the gateway applies the partition",
        )
        assert rig.info_fault() == {"direction": "from_robot", "partition": True}
        n = len(rig.states)
        rig.pump(0.3)
        assert len(rig.states) == n  # partitioned: nothing reaches zenoh
        rig.fault({})
        pump_until(rig, lambda: len(rig.states) > n, 2.0, "states after the clear")
        assert rig.info_fault() == {}
        assert all("fault" not in m.flags for _, m in rig.states[n:])
        # a fault, then silence: the link (and its fault layer) is withdrawn
        rig.fault({"loss": 0.5})
        pump_until(
            rig,
            lambda: rig.gateway.robots["r1"].fault_spec != {},
            2.0,
            "the gateway applies the loss",
        )
        rig.gateway.step(time.monotonic() + 5.0)
        assert rig.gateway.robots["r1"].link is None
        assert rig.gateway.robots["r1"].fault_spec == {}
        deadline = time.monotonic() + 5
        while "r1" in rig.coordinator.present_robots() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert "r1" not in rig.coordinator.present_robots()
        rig.send("info", INFO)  # the robot comes back: a new link, a clear fault layer
        rig.wait_present()
        assert rig.info_fault() == {}
    finally:
        rig.close()


def test_an_info_frame_that_does_not_decode_or_names_another_robot_is_dropped(router, tmp_path):
    rig = Rig(router, tmp_path)
    try:
        rig.send("info", INFO)
        rig.wait_present()
        other = codec.encode(codec.decode(INFO, "info")._replace(id="r2", backend="other"))
        rig.send("info", b"junk")
        rig.send("info", other)
        rig.pump(0.2)
        assert rig.gateway.rejected == {"bad_info": 2}
        info = codec.decode(rig.coordinator.query_info("r1", timeout_s=2.0), "info")
        assert info.id == "r1" and info.backend == "ev3dev"  # the last good one stays
    finally:
        rig.close()
