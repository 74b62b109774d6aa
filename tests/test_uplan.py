"""What ``cluster up`` starts for --robots N and for a scenario file (clusterspace/uplan.py)."""

import math

import pytest

from agents.config import AGENT_SCHEMA
from clusterspace.uplan import plan_from_robots, plan_from_scenario, toml_value
from coordinator.config import load_coordinator_config
from protocol.config import load
from protocol.errors import ConfigError


def coordinator_config(plan):
    ids = ",".join(rid for rid, _ in plan.robots)
    return load_coordinator_config(overrides=plan.coordinator_set + ["robots=" + ids])


def test_the_default_is_the_thesis_two_robot_line():
    plan = plan_from_robots(2)
    assert [rid for rid, _ in plan.robots] == ["r1", "r2"]
    assert plan.robots[0][1] == pytest.approx((0.2, 0.0, math.pi / 2))
    config = coordinator_config(plan)
    assert config.kind == "two" and config.reference_shape == (0.25,)
    assert plan.faults == [] and plan.duration_s is None


def test_three_or_more_robots_keep_their_start_shape():
    plan = plan_from_robots(4, controller="kinematic")
    config = coordinator_config(plan)
    assert config.kind == "n" and config.controller == "kinematic"
    assert len(config.reference_shape) == 5  # u2, w2, u3, w3, u4
    # the reference starts where the cluster is and moves at 0.1 m/s along its heading
    assert math.hypot(*config.reference_velocity_mps) == pytest.approx(0.1)
    heading = config.reference_heading_rad
    assert config.reference_velocity_mps == pytest.approx(
        (0.1 * math.cos(heading), 0.1 * math.sin(heading))
    )


def test_one_robot_is_not_a_cluster():
    with pytest.raises(ConfigError, match="at least two"):
        plan_from_robots(1)


def test_a_scenario_file_maps_onto_the_live_processes(tmp_path):
    plan = plan_from_scenario("line-pd", plant_dir=str(tmp_path))
    config = coordinator_config(plan)
    assert config.controller == "pd" and config.kind == "two"
    assert config.reference_origin_m == (0.3, 0.0)
    assert config.reference_velocity_mps == (0.0, 0.1)
    assert config.reference_heading_rad == pytest.approx(1.5708)
    assert plan.duration_s == 30.0
    # its [[faults]] window (r2, 5..8 s) becomes one timed fault frame at 5 s
    (fault,) = plan.faults
    assert (fault.at_s, fault.robot) == (5.0, "r2")
    assert fault.spec == {
        "loss": 0.2,
        "delay_s": 0.05,
        "jitter_s": 0.01,
        "direction": "both",
        "for_s": 3.0,
    }
    # the push on r2 cannot happen on live processes: said, not pretended
    assert any("disturbance" in note for note in plan.notes)


def test_scenario_gains_agent_keys_and_per_robot_plants(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text(
        "\n".join(
            [
                'name = "s"',
                "duration_s = 5.0",
                "[cluster]",
                'kind = "two"',
                'degraded_mode = "stop"',
                "delay_compensation = true",
                "[[robots]]",
                'id = "a"',
                "pose = [0.2, 0.0, 1.5708]",
                "[[robots]]",
                'id = "b"',
                "pose = [0.0, 0.0, 1.5708]",
                "wheel_radius_m = 0.03",
                "agent = { max_wheel_speed_radps = 9.0, body_radius_m = 0.08 }",
                "[agent]",
                "cmd_timeout_s = 0.4",
                "[controller]",
                'kind = "pd"',
                "kp = [1.0, 1.0, 2.0, 1.0]",
                "[reference]",
                'kind = "constant"',
                "pose = [0.1, 0.2, 1.0, 0.3]",
                "",
            ]
        )
    )
    plan = plan_from_scenario(str(scenario), plant_dir=str(tmp_path / "plants"))
    config = coordinator_config(plan)
    assert config.reference_kind == "constant" and config.reference_shape == (0.3,)
    assert config.degraded_mode == "stop" and config.delay_compensation is True
    assert config.controller_gains == {"kp": [1.0, 1.0, 2.0, 1.0]}
    assert "controller.kp=[1.0, 1.0, 2.0, 1.0]" in plan.coordinator_set
    assert load(AGENT_SCHEMA, overrides=plan.agent_set).cmd_timeout_s == 0.4
    assert "a" not in plan.robot_set  # default plant: nothing to pass
    radius_set, speed_set, plant_set = plan.robot_set["b"]
    assert plant_set.startswith("plant_file=")
    # b's own agent keys reach b's agent only
    b_config = load(AGENT_SCHEMA, overrides=plan.agent_set + [radius_set, speed_set])
    assert b_config.max_wheel_speed_radps == 9.0 and b_config.body_radius_m == 0.08
    from sim.scenario import load_plant_file

    assert load_plant_file(plant_set.split("=", 1)[1]).wheel_radius_m == 0.03


def test_what_the_live_processes_cannot_do_is_an_error(tmp_path):
    # the thesis's sinusoid runs torque actuation: refused first
    with pytest.raises(ConfigError, match="torque actuation exists only"):
        plan_from_scenario("thesis/sinusoid-smc-two", plant_dir=str(tmp_path))
    # in velocity actuation, the sinusoid reference itself is what the coordinator lacks
    with pytest.raises(ConfigError, match="line and constant"):
        plan_from_scenario(
            "thesis/sinusoid-smc-two",
            overrides=["controller.actuation=velocity"],
            plant_dir=str(tmp_path),
        )


def test_toml_values():
    assert toml_value({"k": [1.0, 2], "s": "x", "b": False}) == '{k = [1.0, 2], s = "x", b = false}'
    with pytest.raises(ConfigError):
        toml_value(float("nan"))


def test_the_sim_agent_and_coordinator_argv_are_what_the_cli_parses():
    from clusterspace.cli import build_parser
    from clusterspace.up import coordinator_args, sim_agent_args

    agent = sim_agent_args("r2", "tls/h:7447", "demo", (0, 0.5, math.pi), ["a=1"], ["--certs", "d"])
    assert agent == [
        "agent",
        "--robot-id",
        "r2",
        "--router",
        "tls/h:7447",
        "--cluster",
        "demo",
        "--backend",
        "sim",
        "--set",
        "initial_pose=0.0,0.5,%r" % math.pi,
        "--certs",
        "d",
        "--set",
        "a=1",
    ]
    coordinator = coordinator_args("tcp/h:1", "demo", ("r1", "r2"), ["controller=pd"], ["-x"])
    assert coordinator == [
        "coordinator",
        "--router",
        "tcp/h:1",
        "--cluster",
        "demo",
        "--robots",
        "r1,r2",
        "-x",
        "--set",
        "controller=pd",
    ]
    assert coordinator_args("tcp/h:1", "demo") == [
        "coordinator",
        "--router",
        "tcp/h:1",
        "--cluster",
        "demo",
    ]
    parsed = build_parser().parse_args(agent)
    assert (parsed.robot_id, parsed.router, parsed.cluster, parsed.backend) == (
        "r2",
        "tls/h:7447",
        "demo",
        "sim",
    )
    assert parsed.overrides == ["initial_pose=0.0,0.5,%r" % math.pi, "a=1"]
