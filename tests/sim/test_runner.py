"""The lockstep runner: real coordinator and agent loops over simulated robots, one clock."""

import copy
import json
import math

import numpy as np
import pytest

from sim.metrics import CONTACT_KEYS, SETTLING_TOLERANCE, settling_time
from sim.runner import run_scenario
from sim.scenario import parse_scenario

HALF_PI = math.pi / 2

#: the thesis's line experiment, two robots (docs/architecture.md §16, "Numbers from the source")
LINE = {
    "name": "line",
    "duration_s": 12.0,
    "seed": 7,
    "cluster": {"kind": "two", "control_period_s": 0.025},
    "robots": [
        {"id": "r1", "pose": [0.2, 0.0, HALF_PI]},
        {"id": "r2", "pose": [0.0, 0.0, HALF_PI]},
    ],
    "controller": {"kind": "pd"},
    "reference": {
        "kind": "line",
        "origin": [0.3, 0.0],
        "velocity_mps": [0.0, 0.1],
        "heading_rad": HALF_PI,
        "shape": [0.25],
    },
}

#: wall-clock fields: the only ones allowed to differ between two runs of one scenario
WALL_CLOCK = ("wall_time_s", "realtime_factor")


def scenario(base=LINE, **changes):
    data = copy.deepcopy(base)
    for key, value in changes.items():
        data[key] = value
    return parse_scenario(data)


def run(base=LINE, **changes):
    return run_scenario(scenario(base, **changes))


def deterministic(metrics):
    return json.dumps({k: v for k, v in metrics.items() if k not in WALL_CLOCK}, sort_keys=True)


def noisy_line():
    """The line with speed-reading noise on both robots and a lossy, jittery link on r2."""
    data = copy.deepcopy(LINE)
    for robot in data["robots"]:
        robot["speed_noise_radps"] = 0.3
    data["faults"] = [
        {
            "robot": "r2",
            "start_s": 2.0,
            "end_s": 6.0,
            "loss": 0.3,
            "delay_s": 0.03,
            "jitter_s": 0.01,
            "direction": "both",
        }
    ]
    return data


# -- the JSON summary -----------------------------------------------------------------------
REQUIRED_KEYS = (
    "scenario",
    "controller",
    "cluster",
    "duration_s",
    "seed",
    "wall_time_s",
    "realtime_factor",
    "states",
    "rms_error",
    "max_abs_error",
    "final_error",
    "settling_time_s",
    "max_abs_control",
    "control_energy",
    "watchdog_trips",
    "saturated_fraction",
    "odometry_drift_m",
    "network",
    *CONTACT_KEYS,
)


def test_metrics_have_every_documented_key_and_are_json():
    result = run(duration_s=3.0)
    m = result.metrics
    for key in REQUIRED_KEYS:
        assert key in m, key
    assert m["states"] == ["x_c", "y_c", "Q_c", "d_c"]  # all but the per-robot headings
    for key in ("rms_error", "max_abs_error", "final_error", "settling_time_s"):
        assert set(m[key]) == set(m["states"])
    assert set(m["network"]) >= {"sent", "delivered", "dropped", "duplicated"}
    assert set(m["odometry_drift_m"]) == {"r1", "r2"}
    assert m["scenario"] == "line" and m["controller"] == "pd" and m["cluster"] == "two"
    assert m["duration_s"] == 3.0 and m["seed"] == 7
    json.loads(json.dumps(m, allow_nan=False))  # strict JSON: no NaN or inf


def test_errors_come_from_ground_truth_not_odometry():
    """With wheel slip the odometry is wrong; the reported error must be the true one."""
    data = copy.deepcopy(LINE)
    data["robots"][1]["left_slip"] = data["robots"][1]["right_slip"] = 0.2
    result = run(data)
    trace = result.trace
    # the coordinator converges its (odometry) view; the truth is off by the slip
    assert result.metrics["odometry_drift_m"]["r2"] > 0.15
    assert result.metrics["odometry_drift_m"]["r1"] < 0.01
    assert result.metrics["final_error"]["y_c"] > 0.05
    # the error trace is reference minus the cluster of the true poses
    k = len(trace.t_s) - 1
    assert trace.error[k, 1] == pytest.approx(trace.reference[k, 1] - trace.cluster[k, 1])


def test_the_pd_cluster_converges_on_simulated_ev3_robots():
    m = run().metrics
    assert m["final_error"]["x_c"] < 0.005
    assert m["final_error"]["y_c"] < 0.005
    assert m["final_error"]["d_c"] < 0.005
    assert m["final_error"]["Q_c"] < 0.02
    assert all(m["settling_time_s"][s] is not None for s in m["states"])
    assert m["watchdog_trips"] == {"r1": 0, "r2": 0}
    assert m["network"]["dropped"] == 0 and m["network"]["duplicated"] == 0
    assert m["network"]["sent"] == m["network"]["delivered"]


@pytest.mark.parametrize(
    "kind,poses,shape",
    [
        ("three", [[0.0, 0.3, 0.0], [-0.2, 0.0, 0.0], [0.2, -0.05, 0.0]], [0.9, 0.35, 0.4]),
        (
            "n",
            [[0.0, 0.0, HALF_PI], [0.3, 0.0, HALF_PI], [0.6, 0.05, HALF_PI], [0.9, 0.0, HALF_PI]],
            None,
        ),
    ],
)
@pytest.mark.slow
def test_three_and_n_robot_clusters_run_and_converge(kind, poses, shape):
    from coordinator.cluster import make_cluster_for

    robots = [{"id": "r%d" % (i + 1), "pose": p} for i, p in enumerate(poses)]
    cluster = make_cluster_for(kind, len(robots))
    r0 = np.array(poses, dtype=float).reshape(-1)
    c0 = cluster.forward(r0)[: cluster.n_pose]
    target = list(c0 + np.r_[0.1, 0.1, 0.1, np.zeros(cluster.n_pose - 3)])
    if shape is not None:
        target[3:] = shape
    reference = {"kind": "constant", "pose": [float(v) for v in target]}
    # a tight formation (10 cm gaps between 20 cm bodies) holds only inside a safety
    # distance below the default 0.33 m (margin 0.05 m + two 0.04 m look-ahead offsets)
    tight = {"margin_m": 0.02, "lookahead_m": 0.02}
    m = run(
        robots=robots, cluster={"kind": kind}, reference=reference, duration_s=15.0, safety=tight
    ).metrics
    assert len(m["states"]) == cluster.n_pose
    for name in m["states"]:
        assert m["final_error"][name] < 0.01, (name, m["final_error"])


# -- reproducibility ------------------------------------------------------------------------
def test_the_same_seed_gives_identical_json():
    data = noisy_line()
    first = run_scenario(parse_scenario(data)).metrics
    second = run_scenario(parse_scenario(data)).metrics
    assert deterministic(first) == deterministic(second)


class _Observed:
    """A recorder that keeps what it is given (the ``frame``/``close`` seam)."""

    def __init__(self):
        self.frames = []

    def frame(self, t_s, robot_id, channel, payload):
        self.frames.append((t_s, robot_id, channel))

    def close(self):
        pass


def test_a_recording_changes_no_number_of_the_run():
    """Recording observes: the ground-truth frames it needs go straight to the recorder,
    they do not cross the simulated lossy link (they drew from its random stream:
    network.sent 3202 -> 4804 and different errors with ``--record``, issue 20)."""
    data = {**noisy_line(), "duration_s": 6.0}
    plain = run_scenario(parse_scenario(data)).metrics
    recorder = _Observed()
    recorded = run_scenario(parse_scenario(data), recorder=recorder).metrics
    assert deterministic(recorded) == deterministic(plain)
    channels = {channel for _t, _rid, channel in recorder.frames}
    assert {"state", "truth", "cmd", "status"} <= channels
    truths = [t for t, rid, channel in recorder.frames if channel == "truth" and rid == "r2"]
    assert len(truths) == pytest.approx(6.0 * 40, abs=2)  # every one, none lost on the link
    times = [t for t, _rid, _channel in recorder.frames]
    assert times == sorted(times)


@pytest.mark.slow
def test_a_different_seed_changes_only_the_noisy_parts():
    data = noisy_line()
    a = run_scenario(parse_scenario({**data, "seed": 1})).metrics
    b = run_scenario(parse_scenario({**data, "seed": 2})).metrics
    assert a["rms_error"] != b["rms_error"]  # noise and losses differ...
    assert a["network"]["dropped"] != b["network"]["dropped"]
    assert a["network"]["sent"] == b["network"]["sent"]  # ...the schedule does not
    for key in ("scenario", "controller", "cluster", "states", "duration_s"):
        assert a[key] == b[key]
    # with no noise source at all, the seed changes nothing
    quiet_a = run(seed=1).metrics
    quiet_b = run(seed=2).metrics
    assert deterministic({**quiet_a, "seed": 0}) == deterministic({**quiet_b, "seed": 0})


# -- faults and disturbances ----------------------------------------------------------------
def test_scenario_faults_show_up_in_the_network_counters():
    clean = run(duration_s=6.0).metrics["network"]
    assert clean["dropped"] == 0
    faults = [
        {
            "robot": "r2",
            "start_s": 1.0,
            "end_s": 4.0,
            "loss": 0.5,
            "duplicate": 0.2,
            "direction": "both",
        }
    ]
    lossy = run(duration_s=6.0, faults=faults).metrics["network"]
    # r2 exchanges 40 states and 40 commands per second: 240 frames in the window
    assert 80 < lossy["dropped"] < 160
    assert lossy["duplicated"] > 10
    assert lossy["delivered"] == lossy["sent"] - lossy["dropped"] + lossy["duplicated"]


def test_a_partition_trips_the_watchdog_and_the_cluster_recovers():
    faults = [{"robot": "r2", "start_s": 4.0, "end_s": 5.0, "partition": True}]
    result = run(faults=faults, duration_s=14.0)
    m = result.metrics
    assert m["watchdog_trips"]["r2"] == 1
    assert m["watchdog_trips"]["r1"] == 0
    modes = result.trace.mode
    assert "degraded" in modes and modes[-1] == "running"
    assert m["final_error"]["d_c"] < 0.005


def test_a_hold_keeps_that_robot_still_while_the_other_moves():
    disturbances = [{"robot": "r2", "start_s": 3.0, "end_s": 6.0, "kind": "hold"}]
    result = run(disturbances=disturbances, duration_s=8.0)
    t, truth = result.trace.t_s, result.trace.truth
    window = (t > 3.0 + 1e-9) & (t < 6.0 - 1e-9)
    held = truth[window, 1]
    assert np.all(held == held[0])  # exactly still
    moving = truth[window, 0]
    assert np.ptp(moving[:, 1]) > 0.05  # robot 1 kept going (holding formation is issue 7)
    after = truth[t > 7.0, 1]
    assert np.ptp(after[:, 1]) > 0.01  # released, robot 2 moves again


@pytest.mark.slow
def test_a_push_shows_in_the_errors_and_is_rejected():
    push = [{"robot": "r2", "start_s": 6.0, "end_s": 8.0, "force_n": -1.0}]
    quiet, pushed = run(duration_s=12.0).trace, run(duration_s=12.0, disturbances=push).trace
    deviation = np.abs(pushed.error - quiet.error)
    window = (quiet.t_s >= 6.0) & (quiet.t_s < 8.0)
    assert np.all(deviation[quiet.t_s < 6.0] == 0.0)  # identical until the push
    # robot 2 is held back by a few mm: the cluster turns (Q_c) and its centre lags (y_c)
    assert np.max(deviation[window, 2]) > 0.005
    assert np.max(deviation[window, 1]) > 0.001
    assert np.all(np.abs(pushed.error[-1]) < 0.005)  # and the loops recover


# -- metric definitions ---------------------------------------------------------------------
def test_settling_time_is_the_first_time_after_which_the_error_stays_inside():
    t = np.arange(6) * 0.5
    assert settling_time(t, np.array([0.5, 0.1, 0.01, 0.03, 0.01, 0.0]), 0.02) == 2.0
    assert settling_time(t, np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]), 0.02) == 0.0
    assert settling_time(t, np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5]), 0.02) is None
    assert SETTLING_TOLERANCE == (0.02, 0.05)


class _Frames:
    """A recorder that keeps every frame: ``frames[channel]`` a list of (robot_id, payload)."""

    def __init__(self):
        self.frames = {}

    def frame(self, t_s, robot_id, channel, payload):
        self.frames.setdefault(channel, []).append((robot_id, payload))

    def close(self):
        pass


def test_a_robots_own_agent_keys_build_its_agent_and_its_info_reports_them():
    """r2 is told it has 60 % of the EV3's top wheel speed (9 of 15 rad/s): its agent
    scales its wheels at 9 rad/s (a 0.3 m/s line needs 10.7 rad/s: it saturates, r1 does
    not), and its info says so."""
    from protocol import codec
    from protocol.link import INFO

    data = copy.deepcopy(LINE)
    data["duration_s"] = 3.0
    data["cluster"]["time_scaling"] = False  # (the scaler would slow the line for r2)
    data["reference"]["velocity_mps"] = [0.0, 0.3]
    data["robots"][1]["agent"] = {"max_wheel_speed_radps": 9.0}
    recorder = _Frames()
    result = run_scenario(parse_scenario(data), recorder=recorder)
    infos = {rid: codec.decode(payload) for rid, payload in recorder.frames[INFO]}
    assert infos["r1"].max_wheel_speed_radps == 15.0
    assert infos["r2"].max_wheel_speed_radps == 9.0
    saturated = result.metrics["saturated_fraction"]
    assert saturated["r1"] < 0.05 and saturated["r2"] > 0.5
