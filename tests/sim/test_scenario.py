"""Scenario files: parsing, validation that names the key, and ``--set`` overrides."""

import copy
import math
import pathlib
import re

import pytest

from protocol.errors import ConfigError
from sim.scenario import apply_overrides, load_plant_file, load_scenario, parse_scenario

ROOT = pathlib.Path(__file__).resolve().parents[2]
HALF_PI = math.pi / 2

BASE = {
    "duration_s": 5.0,
    "robots": [
        {"id": "r1", "pose": [0.2, 0.0, HALF_PI]},
        {"id": "r2", "pose": [0.0, 0.0, HALF_PI]},
    ],
    "reference": {
        "kind": "line",
        "origin": [0.3, 0.0],
        "velocity_mps": [0.0, 0.1],
        "heading_rad": HALF_PI,
        "shape": [0.25],
    },
}


def with_changes(*paths_and_values):
    data = copy.deepcopy(BASE)
    for path, value in paths_and_values:
        node = data
        for part in path[:-1]:
            node = node[part]
        node[path[-1]] = value
    return data


def docs_example():
    text = (ROOT / "docs" / "scenarios.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", text, re.S)
    assert blocks, "docs/scenarios.md has no toml example"
    return blocks[0]


def test_the_documented_example_and_the_shipped_scenarios_load(tmp_path):
    example = tmp_path / "example.toml"
    example.write_text(docs_example())
    sc = load_scenario(str(example))
    assert sc.name == "line-pd" and sc.duration_s == 30.0 and sc.seed == 1
    assert sc.robot_ids == ("r1", "r2")
    assert sc.robots[1].plant.right_torque_scale == 0.9
    assert sc.robots[1].agent == {"max_wheel_speed_radps": 12.0} and sc.robots[0].agent == {}
    assert sc.robots[0].plant.backlash_rad == pytest.approx(0.05236)  # from [plant]
    assert sc.reference["origin_m"] == [0.3, 0.0]  # the documented spelling maps to origin_m
    assert sc.faults[0].faults == {
        "loss": 0.2,
        "delay_s": 0.05,
        "jitter_s": 0.01,
        "direction": "both",
        "for_s": 3.0,
    }
    assert sc.disturbances[0].force_n == 0.3
    for path in sorted((ROOT / "sim" / "scenarios").rglob("*.toml")):
        load_scenario(str(path))


def test_defaults():
    sc = parse_scenario(BASE)
    assert sc.cluster_kind == "two" and sc.control_period_s == 0.025
    assert sc.controller_kind == "pd" and sc.seed == 0 and sc.name == "scenario"
    assert sc.disturbances == () and sc.faults == ()


@pytest.mark.parametrize(
    "change,named",
    [
        ((("durations",), 1.0), "durations"),
        ((("cluster",), {"kind": "two", "period": 0.1}), "period"),
        ((("robots", 1, "spped_noise_radps"), 0.1), "spped_noise_radps"),
        ((("plant",), {"mas_kg": 1.0}), "mas_kg"),
        ((("agent",), {"pid_kq": 1.0}), "pid_kq"),
        ((("agent",), {"robot_id": "x"}), "robot_id"),  # the runner owns it
        ((("reference", "velocity"), [0, 1]), "velocity"),
        ((("controller",), {"kind": "pd", "kq": [1, 1, 1, 1]}), "kq"),
        ((("disturbances",), [{"robot": "r1", "start_s": 1, "end_s": 2, "forse_n": 1}]), "forse_n"),
        ((("faults",), [{"robot": "r1", "start_s": 1, "end_s": 2, "los": 0.5}]), "los"),
    ],
)
def test_unknown_keys_are_errors_naming_the_key(change, named):
    with pytest.raises(ConfigError, match=named):
        parse_scenario(with_changes(change))


@pytest.mark.parametrize(
    "change,named",
    [
        ((("duration_s",), -1.0), "duration_s"),
        ((("seed",), -3), "seed"),
        ((("seed",), True), "seed"),
        ((("cluster",), {"kind": "four"}), "kind"),
        ((("cluster",), {"kind": "three"}), "exactly 3 robots"),
        ((("reference", "shape"), [0.25, 0.1]), r"\[reference\]"),
        ((("controller",), {"kind": "mpcc"}), "mpcc"),
        ((("controller",), {"kp": [1.0, 1.0]}), r"\[controller\]"),
        ((("robots", 0, "pose"), [0.0, 0.0]), r"robots\[0\].pose"),
        ((("robots", 0, "mass_kg"), -1.0), "mass_kg"),
        ((("robots", 1, "id"), "r1"), "unique"),
        ((("robots", 1, "id"), "bad id!"), r"robots\[1\].id"),
        ((("robots",), [{"id": "r1", "pose": [0, 0, 0]}]), "^robots must have at least 2 values"),
        ((("agent",), {"pid_kp": -1.0}), "pid_kp"),
        ((("disturbances",), [{"robot": "r9", "start_s": 1, "end_s": 2}]), "r9"),
        ((("disturbances",), [{"robot": "r1", "start_s": 3, "end_s": 2}]), "start_s"),
        ((("faults",), [{"robot": "r1", "start_s": 1, "end_s": 2, "loss": 1.5}]), "loss"),
        ((("faults",), [{"robot": "r1", "start_s": 1, "end_s": 2, "for_s": 1}]), "for_s"),
        ((("faults",), [{"robot": "r1", "start_s": 1}]), "end_s"),
        (
            (
                ("faults",),
                [
                    {"robot": "r1", "start_s": 1, "end_s": 3, "loss": 0.1},
                    {"robot": "r1", "start_s": 2, "end_s": 4, "loss": 0.2},
                ],
            ),
            "overlap",
        ),
    ],
)
def test_bad_values_are_errors_naming_the_key(change, named):
    with pytest.raises(ConfigError, match=named):
        parse_scenario(with_changes(change))


def test_missing_required_keys():
    for key in ("duration_s", "robots", "reference"):
        data = copy.deepcopy(BASE)
        del data[key]
        with pytest.raises(ConfigError, match=key):
            parse_scenario(data)


def test_set_overrides_follow_dotted_paths_ids_and_indices():
    data = copy.deepcopy(BASE)
    data["faults"] = [{"robot": "r2", "start_s": 1.0, "end_s": 2.0, "loss": 0.1}]
    out = apply_overrides(
        data,
        [
            "duration_s=60",
            "robots.r2.speed_noise_radps=0.2",
            "robots.0.pose=[1, 2, 3]",
            "faults.0.loss=0.5",
            "controller.kp=[1, 1, 0.5, 1]",
            "reference.heading_rad=path",
            'name="quoted"',
        ],
    )
    assert out["duration_s"] == 60
    assert out["robots"][1]["speed_noise_radps"] == 0.2
    assert out["robots"][0]["pose"] == [1, 2, 3]
    assert out["faults"][0]["loss"] == 0.5
    assert out["controller"] == {"kp": [1, 1, 0.5, 1]}
    assert out["reference"]["heading_rad"] == "path"  # not TOML: taken as a string
    assert out["name"] == "quoted"
    assert data["duration_s"] == 5.0  # the input is not modified
    sc = parse_scenario(out)
    assert sc.robots[1].plant.speed_noise_radps == 0.2


@pytest.mark.parametrize(
    "bad,named",
    [
        ("duration_s", "key=value"),
        ("robots.r9.pose=[0,0,0]", "r9"),
        ("robots.pose=[0,0,0]", "choose an element"),
        ("duration_s.x=1", "not a table"),
        ("a..b=1", "empty key"),
    ],
)
def test_bad_overrides_are_errors(bad, named):
    with pytest.raises(ConfigError, match=named):
        apply_overrides(BASE, [bad])


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read scenario"):
        load_scenario(str(tmp_path / "missing.toml"))
    broken = tmp_path / "broken.toml"
    broken.write_text("duration_s = = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(str(broken))


def test_load_applies_seed_and_overrides(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(docs_example())
    sc = load_scenario(str(path), overrides=["duration_s=2.5"], seed=42)
    assert sc.seed == 42 and sc.duration_s == 2.5 and sc.name == "line-pd"


def test_plant_file(tmp_path):
    flat = tmp_path / "flat.toml"
    flat.write_text("mass_kg = 0.7\nbacklash_rad = 0.0\n")
    assert load_plant_file(str(flat)).mass_kg == 0.7
    table = tmp_path / "table.toml"
    table.write_text("[plant]\nspeed_noise_radps = 0.1\n")
    assert load_plant_file(str(table)).speed_noise_radps == 0.1
    bad = tmp_path / "bad.toml"
    bad.write_text("masss_kg = 0.7\n")
    with pytest.raises(ConfigError, match="masss_kg"):
        load_plant_file(str(bad))


@pytest.mark.parametrize(
    "change,message",
    [
        ((("robots", 1, "mass_kg"), -1.0), "robots[1].mass_kg must be > 0, got -1.0"),
        ((("plant",), {"left_slip": 0.6}), "[plant].left_slip must be <= 0.49, got 0.6"),
        (
            (("cluster",), {"control_period_s": 0}),
            "[cluster].control_period_s must be >= 0.001, got 0",
        ),
        (
            (("cluster",), {"degraded_mode": "halt"}),
            "[cluster].degraded_mode must be one of hold, stop, reform, got 'halt'",
        ),
        ((("agent",), {"pid_kp": "2"}), "[agent].pid_kp must be a number, got '2'"),
        (
            (("reference", "heading_rad"), "north"),
            "[reference].heading_rad must be a number or 'path', got 'north'",
        ),
        ((("robots", 0, "pose"), [0, 0]), "robots[0].pose must have 3 values, got 2"),
        (
            (("robots", 1, "agent"), {"max_wheel_speed_radps": 0.0}),
            "robots[1].agent.max_wheel_speed_radps must be >= 0.1, got 0.0",
        ),
        (
            (("robots", 1, "agent"), {"max_wheel_speed_radps": "9"}),
            "robots[1].agent.max_wheel_speed_radps must be a number, got '9'",
        ),
        ((("robots", 0, "agent"), 9.0), "robots[0].agent must be a table, got 9.0"),
        ((("duration_s",), 0), "duration_s must be > 0, got 0"),
        ((("seed",), 1.5), "seed must be an integer, got 1.5"),
        (
            (("disturbances",), [{"robot": "r1", "start_s": 0, "end_s": 1, "force_n": "x"}]),
            "disturbances[0].force_n must be a number, got 'x'",
        ),
        (
            (("faults",), [{"robot": "r1", "start_s": 1, "end_s": 2, "loss": 1.5}]),
            "faults[0].loss must be <= 1, got 1.5",
        ),
        (
            (("faults",), [{"robot": "r1", "start_s": 1, "end_s": 2, "direction": "up"}]),
            "faults[0].direction must be one of to_robot, from_robot, both, got 'up'",
        ),
    ],
)
def test_errors_name_the_table_and_the_key_exactly(change, message):
    with pytest.raises(ConfigError) as info:
        parse_scenario(with_changes(change))
    assert str(info.value) == message


def test_unknown_key_lists_the_declared_keys_of_its_table():
    with pytest.raises(ConfigError) as info:
        parse_scenario(with_changes((("cluster",), {"period": 0.1})))
    assert str(info.value) == (
        "unknown key 'period' in [cluster] (known: kind, control_period_s, state_timeout_s, "
        "degraded_mode, reform_after_s, reform_over_s, time_scaling, delay_compensation, "
        "cmd_ttl_s)"
    )


def test_a_robot_takes_agent_keys_for_itself_only():
    data = with_changes(
        (("agent",), {"max_wheel_speed_radps": 12.0, "pid_kp": 3.0}),
        (("robots", 1, "agent"), {"max_wheel_speed_radps": 9.0, "wheel_radius_m": 0.03}),
    )
    sc = parse_scenario(data)
    assert sc.robots[0].agent == {}
    assert sc.robots[1].agent == {"max_wheel_speed_radps": 9.0, "wheel_radius_m": 0.03}
    assert sc.agent == {"max_wheel_speed_radps": 12.0, "pid_kp": 3.0}  # shared, unchanged
    # --set reaches it by the robot's id
    sc = parse_scenario(apply_overrides(BASE, ["robots.r2.agent.max_wheel_speed_radps=7.5"]))
    assert sc.robots[1].agent == {"max_wheel_speed_radps": 7.5}


def test_a_robots_own_agent_keys_are_checked_like_the_agent_table():
    with pytest.raises(ConfigError) as info:
        parse_scenario(with_changes((("robots", 1, "agent"), {"max_wheel_sped_radps": 9.0})))
    assert str(info.value).startswith("unknown key 'max_wheel_sped_radps' in robots[1].agent")
    # the runner's keys are not the robot's to set
    with pytest.raises(ConfigError, match=r"unknown key 'robot_id' in robots\[0\].agent"):
        parse_scenario(with_changes((("robots", 0, "agent"), {"robot_id": "x"})))


def test_a_robots_body_radius_from_its_agent_table():
    sc = parse_scenario(
        with_changes(
            (("agent",), {"body_radius_m": 0.09}),
            (("robots", 1, "agent"), {"body_radius_m": 0.08}),
        )
    )
    assert [r.body_radius_m for r in sc.robots] == [0.09, 0.08]
    with pytest.raises(ConfigError) as info:
        parse_scenario(
            with_changes(
                (("robots", 1, "agent"), {"body_radius_m": 0.08}),
                (("robots", 1, "body_radius_m"), 0.07),
            )
        )
    assert str(info.value) == "robots[1]: give body_radius_m or agent.body_radius_m, not both"


def test_the_shipped_scenarios_that_keep_time_scaling_never_need_it():
    """The thesis's saturation experiments (and its sinusoids, far past the EV3's wheels)
    switch time scaling off; every other shipped scenario asks no robot for more than the
    scaler's headroom, so its scale stays exactly 1.0 and its runs are unchanged by it."""
    from agents.config import AGENT_SCHEMA
    from coordinator.cluster import make_cluster_for
    from coordinator.reference import make_reference
    from coordinator.safety import RobotGeometry
    from coordinator.timescale import TimeScaler

    off = set()
    for path in sorted((ROOT / "sim" / "scenarios").rglob("*.toml")):
        sc = load_scenario(str(path))
        if not sc.time_scaling:
            off.add(sc.name)
            continue
        cluster = make_cluster_for(sc.cluster_kind, len(sc.robots))
        reference = make_reference(sc.reference, cluster.n_pose)
        geometry = []
        for spec in sc.robots:
            agent = AGENT_SCHEMA.update(AGENT_SCHEMA.defaults(), {**sc.agent, **spec.agent})
            geometry.append(
                RobotGeometry(
                    spec.body_radius_m,
                    agent.wheel_radius_m,
                    agent.wheel_separation_m,
                    agent.max_wheel_speed_radps,
                )
            )
        scaler = TimeScaler(cluster)
        memory, tau, dt = scaler.initial_memory(), 0.0, sc.control_period_s
        for _ in range(int(sc.duration_s / dt)):
            scale, rate, memory = scaler.step(memory, reference, tau, geometry, dt)
            assert (scale, rate) == (1.0, 0.0), (sc.name, tau)
            tau += dt
    assert off == {"line-mpc-two", "sinusoid-mpc-two", "sinusoid-smc-two", "sinusoid-smc-three"}
