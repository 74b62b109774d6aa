"""The lockstep runner: a whole cluster in one process, on one virtual clock.

Everything that runs in a real deployment runs here too, unchanged: the coordinator runtime
(controller, cluster maps, codec), one :class:`agents.runtime.AgentRuntime` per robot
(watchdog, PID, odometry, codec) over the :class:`~sim.backend.SimBackend`, and between them
the in-process bus with each agent's :class:`~protocol.faulty_link.FaultyAgentLink`.  Only
the clock is virtual: the runner calls every loop's ``step(now_s)`` at its own period on an
integer microsecond timeline, so a run is exactly reproducible from the scenario and seed.

Order inside one instant: scheduled fault frames are sent, then every agent due ticks
(read -> ... -> write, publish), then the coordinator (ingest, control, commands), then the
metrics sample ground truth.  The plants integrate lazily, in fixed RK4 steps, up to the
time of each read.

Randomness is seeded per robot and purpose from the scenario seed (``"<seed>-<id>-plant"``,
``"<seed>-<id>-link"``), so adding a robot does not change another robot's noise.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.config import AGENT_SCHEMA
from agents.core import FLAG_WATCHDOG, AgentCore
from agents.runtime import AgentRuntime
from coordinator.cluster import SingularConfigurationError, make_cluster_for
from coordinator.config import COORDINATOR_SCHEMA
from coordinator.controllers import make_controller
from coordinator.reference import make_reference
from coordinator.runtime import CoordinatorRuntime
from protocol import codec
from protocol.errors import ConfigError
from protocol.faulty_link import FaultyAgentLink
from protocol.inproc import InProcBus
from protocol.link import FAULT, TRUTH
from protocol.messages import Fault
from sim.backend import SimBackend
from sim.metrics import compute_metrics, contact_metrics, formation_metrics
from sim.plant import RobotPlant
from sim.scenario import Scenario

__all__ = ["RunResult", "Trace", "run_scenario"]

_US = 1_000_000


def _period_us(period_s: float, what: str) -> int:
    us = int(round(period_s * _US))
    if us <= 0 or abs(us - period_s * _US) > 1e-3:
        raise ConfigError("%s (%r s) must be a whole number of microseconds" % (what, period_s))
    return us


@dataclass
class Trace:
    """Time series sampled at every coordinator tick (numpy arrays, SI units).

    ``t_s`` (k,); ``mode`` list of str; ``reference`` and ``cluster`` (k, n_pose) - the
    reference and the ground-truth cluster pose; ``error`` (k, n_pose) reference minus
    truth (angles wrapped; cluster and error are NaN where the true configuration is
    singular); ``truth`` and ``odometry`` (k, n_robots, 3) poses; ``command``
    (k, n_robots, 2) the ``[v_mps, w_radps]`` sent (zeros before the first);
    ``command_nominal`` the same as the controller asked for, before the safety filter;
    ``duty`` (k, n_robots, 2) the duty cycles applied (%); ``safety_active`` (k, n_robots)
    bool, the safety filter changed the robot's command at that tick, and
    ``safety_correction`` (k, n_robots) how much (look-ahead point velocity, m/s).
    ``reference``, ``cluster`` and ``error`` are in the configured cluster's variables; where
    the formation re-formed into another cluster they are NaN, and ``formation_error``
    (k,) covers every tick: the largest tracking error of the formation's own cluster at that
    tick, lengths in m (``formation_settled`` (k,) bool: every error within 2 cm and angles
    within 0.05 rad); ``time_scale`` (k,) the reference clock's rate.
    """

    t_s: np.ndarray
    mode: list
    reference: np.ndarray
    cluster: np.ndarray
    error: np.ndarray
    truth: np.ndarray
    odometry: np.ndarray
    command: np.ndarray
    command_nominal: np.ndarray
    duty: np.ndarray
    safety_active: np.ndarray
    safety_correction: np.ndarray
    formation_error: np.ndarray | None = None
    formation_settled: np.ndarray | None = None
    time_scale: np.ndarray | None = None
    #: per tick: (cluster definition, member rows into the robots) of the formation
    formation: list | None = None
    #: per tick: the reference time the tick tracked, s (paused while degraded)
    reference_t_s: np.ndarray | None = None
    #: per tick: the reference values (``n_pose``) of that tick's own cluster
    formation_reference: list | None = None


#: a formation is settled while every error of its cluster is within these (lengths m,
#: angles rad): the issue's 2 cm / 0.05 rad
SETTLED_LENGTH_M = 0.02
SETTLED_ANGLE_RAD = 0.05


@dataclass
class RunResult:
    """What a run produced: ``metrics`` (the JSON summary), ``trace``, and the scenario."""

    scenario: Scenario
    metrics: dict
    trace: Trace
    names: tuple
    angle_mask: tuple


class _TruthToRecorder:
    """A robot's agent link in the lockstep world whose ``truth`` frames go straight to
    the recorder (``recorder.frame(t_s, robot_id, "truth", payload)``) and everything else
    to ``link``.  Ground truth is an observer's view, not traffic of the simulated
    network: over the lossy link it drew from the link's random streams, was counted as
    sent and reached the coordinator, so recording a run changed its numbers."""

    def __init__(self, link, robot_id, recorder):
        self._link = link
        self._robot_id = robot_id
        self._recorder = recorder

    def send(self, channel, payload, now_s):
        """Send ``payload`` on ``channel`` at ``now_s`` (s); truth to the recorder only."""
        if channel == TRUTH:
            self._recorder.frame(now_s, self._robot_id, TRUTH, payload)
        else:
            self._link.send(channel, payload, now_s)

    def __getattr__(self, name):  # the rest of the link (receive, fault layer, info)
        return getattr(self._link, name)


class _Robot:
    """One robot's pieces in the lockstep world; with a ``recorder``, its agent publishes
    ground truth to it (:class:`_TruthToRecorder`)."""

    def __init__(self, spec, scenario, bus, recorder=None):
        seed = scenario.seed
        disturbances = [d for d in scenario.disturbances if d.robot == spec.id]
        self.plant = RobotPlant(
            spec.plant,
            pose=spec.pose,
            seed="%d-%s-plant" % (seed, spec.id),
            disturbances=disturbances,
        )
        self.hardware = SimBackend(self.plant)
        config = AGENT_SCHEMA.update(AGENT_SCHEMA.defaults(), {**scenario.agent, **spec.agent})
        config = config._replace(
            robot_id=spec.id,
            body_radius_m=spec.body_radius_m,
            initial_pose=tuple(spec.pose),
            publish_truth=recorder is not None,
            backend="sim",
        )
        self.config = config
        self.core = AgentCore(config, self.hardware)
        self.link = FaultyAgentLink(bus.agent_link(spec.id), seed="%d-%s-link" % (seed, spec.id))
        agent_link: Any = self.link
        if recorder is not None:
            agent_link = _TruthToRecorder(self.link, spec.id, recorder)
        self.runtime = AgentRuntime(config, self.core, agent_link)
        self.period_us = _period_us(config.control_period_s, "[agent].control_period_s")
        self.watchdog_trips = 0
        self._in_watchdog = True


def _tap(link, recorder):
    """Wrap a coordinator link so every frame it carries is also given to ``recorder``."""
    send, receive, publish = link.send, link.receive, link.publish_status

    def tapped_send(robot_id, channel, payload, now_s):
        recorder.frame(now_s, robot_id, channel, payload)
        send(robot_id, channel, payload, now_s)

    def tapped_receive(now_s):
        items = receive(now_s)
        for robot_id, channel, payload in items:
            recorder.frame(now_s, robot_id, channel, payload)
        return items

    def tapped_publish(payload, now_s):
        recorder.frame(now_s, None, "status", payload)
        publish(payload, now_s)

    link.send, link.receive, link.publish_status = tapped_send, tapped_receive, tapped_publish
    return link


def run_scenario(
    scenario: Scenario,
    recorder: Any = None,
    progress: Callable[[float], None] | None = None,
    controller: Any = None,
) -> RunResult:
    """Run ``scenario`` to its end; return metrics and traces.

    ``recorder`` (optional) receives ``frame(t_s, robot_id, channel, payload)`` for every
    frame on the coordinator's link and ``close()`` at the end (e.g.
    :class:`protocol.recording.McapRecorder`).  ``progress(t_s)`` is called once per
    simulated second.  ``controller`` (optional) replaces the controller the scenario's
    ``[controller]`` table builds: any object with the controller interface of
    :mod:`coordinator.controllers` for this scenario's cluster (e.g. a benchmark's
    per-robot go-to-goal controller); the metrics still name the scenario's kind.
    Default None: the scenario's controller.
    """
    wall_start = time.perf_counter()
    bus = InProcBus()
    robots = [_Robot(spec, scenario, bus, recorder) for spec in scenario.robots]
    ids = scenario.robot_ids
    cluster = make_cluster_for(scenario.cluster_kind, len(ids))
    if controller is None:
        controller = make_controller(scenario.controller, cluster)
    reference = make_reference(scenario.reference, cluster.n_pose)
    coordinator_config = COORDINATOR_SCHEMA.update(
        COORDINATOR_SCHEMA.defaults(),
        {
            "robots": ids,
            "kind": scenario.cluster_kind,
            "controller": scenario.controller_kind,
            "control_period_s": scenario.control_period_s,
            "state_timeout_s": scenario.state_timeout_s,
            "cmd_ttl_s": scenario.cmd_ttl_s,
            "degraded_mode": scenario.degraded_mode,
            "reform_after_s": scenario.reform_after_s,
            "reform_over_s": scenario.reform_over_s,
            "time_scaling": scenario.time_scaling,
            "delay_compensation": scenario.delay_compensation,
            # status is for people and recordings: 10 Hz is plenty and saves ~30 % of a run
            "status_period_s": 0.1,
            "safety": dict(scenario.safety),
        },
    )
    link = bus.coordinator_link()
    if recorder is not None:
        link = _tap(link, recorder)
    torque_actuation = getattr(controller, "output", "twist") == "torque"

    def apply_torques(command, _now_s):
        for robot, (tau_left, tau_right) in zip(robots, command):
            robot.plant.set_wheel_torque(tau_left, tau_right)

    coordinator = CoordinatorRuntime(
        coordinator_config,
        cluster,
        controller,
        reference,
        link,
        torque_sink=apply_torques if torque_actuation else None,
        world=scenario.world,
        controller_spec=scenario.controller,
        schedule=scenario.schedule,
    )
    coordinator_us = _period_us(scenario.control_period_s, "[cluster].control_period_s")

    base_us = coordinator_us
    for robot in robots:
        base_us = math.gcd(base_us, robot.period_us)
    end_us = int(round(scenario.duration_s * _US))
    fault_events = sorted(
        ((int(math.ceil(w.start_s * _US / base_us)) * base_us, w) for w in scenario.faults),
        key=lambda item: item[0],
    )
    fault_seq = 0

    n, n_pose = len(robots), cluster.n_pose
    samples = end_us // coordinator_us + 1
    t_s = np.empty(samples)
    modes = []
    ref_trace = np.empty((samples, n_pose))
    truth_trace = np.empty((samples, n, 3))
    odom_trace = np.empty((samples, n, 3))
    cmd_trace = np.zeros((samples, n, 2))
    nominal_trace = np.zeros((samples, n, 2))
    duty_trace = np.empty((samples, n, 2))
    safety_active = np.zeros((samples, n), dtype=bool)
    safety_correction = np.zeros((samples, n))
    time_scale = np.ones(samples)
    reference_t_s = np.zeros(samples)
    formation: list = []  # per tick: (cluster, member rows), what the tick tracked
    formation_refs: list = []  # per tick: that cluster's reference values
    row_of = dict((rid, i) for i, rid in enumerate(ids))
    members_key: tuple = ()
    member_rows = np.arange(n)
    k = 0
    next_progress_s = 1.0

    for tick in range(end_us // base_us + 1):
        now_us = tick * base_us
        now_s = now_us / _US
        while fault_events and fault_events[0][0] <= now_us:
            _, window = fault_events.pop(0)
            fault_seq += 1
            frame = codec.encode(
                Fault(id=window.robot, seq=fault_seq, t=now_s, spec=dict(window.faults))
            )
            link.send(window.robot, FAULT, frame, now_s)
        for robot in robots:
            if now_us % robot.period_us == 0:
                robot.runtime.step(now_s)
                watchdog = FLAG_WATCHDOG in robot.core.flags
                if watchdog and not robot._in_watchdog and robot.core.cmd_seq >= 0:
                    robot.watchdog_trips += 1
                robot._in_watchdog = watchdog
        if now_us % coordinator_us == 0 and k < samples:
            ref_time = coordinator.reference_time_s  # what this tick tracks (paused if not running)
            coordinator.step(now_s)
            tracked = coordinator.reference.evaluate(ref_time)[0]
            if coordinator.members != members_key:
                members_key = coordinator.members
                member_rows = np.array([row_of[rid] for rid in members_key], dtype=int)
            formation.append((coordinator.cluster, member_rows))
            formation_refs.append(tracked)
            ref_trace[k] = tracked if len(tracked) == n_pose else np.nan
            time_scale[k] = coordinator.time_scale
            reference_t_s[k] = ref_time
            t_s[k] = now_s
            modes.append(coordinator.mode)
            for i, robot in enumerate(robots):
                robot.plant.advance_to(now_s)  # duty is held until the next agent tick
                truth_trace[k, i] = robot.plant.pose
                odom_trace[k, i] = robot.core.pose
                duty_trace[k, i] = robot.plant.duty_pct
            if coordinator.last_command is not None:
                cmd_trace[k] = coordinator.last_command
                nominal_trace[k] = coordinator.last_command
            if coordinator.last_nominal_command is not None:
                nominal_trace[k] = coordinator.last_nominal_command
                coordinator.last_nominal_command = None  # (a stop tick has none)
            safety = coordinator.last_safety
            if safety is not None:
                safety_active[k] = safety.active
                safety_correction[k] = safety.correction_mps
                coordinator.last_safety = None  # (taken: a tick that does not filter has none)
            k += 1
        if progress is not None and now_s >= next_progress_s:
            progress(now_s)
            next_progress_s += 1.0

    t_s, ref_trace = t_s[:k], ref_trace[:k]
    truth_trace, odom_trace = truth_trace[:k], odom_trace[:k]
    cmd_trace, duty_trace = cmd_trace[:k], duty_trace[:k]
    nominal_trace = nominal_trace[:k]
    safety_active, safety_correction = safety_active[:k], safety_correction[:k]
    time_scale, reference_t_s = time_scale[:k], reference_t_s[:k]
    cluster_trace = np.full((k, n_pose), np.nan)
    error_trace = np.full((k, n_pose), np.nan)
    formation_error = np.full(k, np.nan)
    formation_settled = np.zeros(k, dtype=bool)
    tolerance = None
    for j in range(k):
        current, rows = formation[j]
        try:
            full = current.forward(truth_trace[j][rows].reshape(-1))
        except SingularConfigurationError:
            continue  # a singular true configuration has no cluster pose: NaN
        error = current.pose_error(formation_refs[j], full)
        if current.n_pose == n_pose:  # (the configured cluster's variables)
            cluster_trace[j] = full[:n_pose]
            error_trace[j] = error
        if tolerance is None or len(tolerance) != len(error):
            mask = np.asarray(current.angle_mask[: current.n_pose], dtype=bool)
            tolerance = np.where(mask, SETTLED_ANGLE_RAD, SETTLED_LENGTH_M)
            lengths = ~mask
        magnitude = np.abs(error)
        formation_error[j] = float(magnitude[lengths].max())
        formation_settled[j] = bool((magnitude <= tolerance).all())
    trace = Trace(
        t_s=t_s,
        mode=modes,
        reference=ref_trace,
        cluster=cluster_trace,
        error=error_trace,
        truth=truth_trace,
        odometry=odom_trace,
        command=cmd_trace,
        command_nominal=nominal_trace,
        duty=duty_trace,
        safety_active=safety_active,
        safety_correction=safety_correction,
        formation_error=formation_error,
        formation_settled=formation_settled,
        time_scale=time_scale,
        formation=formation,
        reference_t_s=reference_t_s,
        formation_reference=formation_refs,
    )
    if recorder is not None:
        recorder.close()
    wall_s = time.perf_counter() - wall_start

    network = {"sent": 0, "delivered": 0, "dropped": 0, "duplicated": 0}
    for robot in robots:
        for direction in robot.link.stats().values():
            for key in network:
                network[key] += direction[key]
    names = tuple(cluster.names[:n_pose])
    angle_mask = tuple(bool(a) for a in cluster.angle_mask[:n_pose])
    metrics = compute_metrics(
        trace,
        names,
        angle_mask,
        dt_s=scenario.control_period_s,
        control_names=("tau_left_nm", "tau_right_nm") if torque_actuation else ("v_mps", "w_radps"),
        robot_ids=ids,
        watchdog_trips={r.config.robot_id: r.watchdog_trips for r in robots},
        saturated_fraction={
            r.config.robot_id: (r.core.saturated_ticks / r.core.ticks if r.core.ticks else 0.0)
            for r in robots
        },
        network=network,
    )
    metrics.update(formation_metrics(trace, names, angle_mask, coordinator.formation_events))
    counters = coordinator.safety_counters()
    filtered = counters["enabled"]
    metrics.update(
        contact_metrics(
            trace.t_s,
            trace.truth,
            [spec.body_radius_m for spec in scenario.robots],
            scenario.world,
            safety_active=trace.safety_active if filtered else None,
            correction_mps=trace.safety_correction if filtered else None,
            deadlocks=counters["deadlocks"] if filtered else None,
        )
    )
    header = {
        "scenario": scenario.name,
        "controller": scenario.controller_kind,
        "actuation": "torque" if torque_actuation else "velocity",
        "cluster": scenario.cluster_kind,
        "robots": list(ids),
        "duration_s": scenario.duration_s,
        "seed": scenario.seed,
        "wall_time_s": round(wall_s, 4),
        "realtime_factor": round(scenario.duration_s / wall_s, 2) if wall_s > 0 else None,
        "physics_rate_hz": sorted({r.plant.params.physics_rate_hz for r in robots}),
        "safety": counters,
        "rejected": {
            "coordinator": dict(coordinator.rejected),
            **{r.config.robot_id: dict(r.runtime.rejected) for r in robots},
        },
    }
    return RunResult(
        scenario=scenario,
        metrics={**header, **metrics},
        trace=trace,
        names=names,
        angle_mask=angle_mask,
    )
