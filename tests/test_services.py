"""The coordinator service builds any controller kind from its config."""

import pytest

from clusterspace.services import build_controller
from coordinator.cluster import make_cluster_for
from coordinator.config import COORDINATOR_SCHEMA, parse_inline_gains
from coordinator.controllers import CONTROLLER_KINDS
from coordinator.controllers.smc import IntegratorFilter
from protocol.errors import ConfigError

TWO = make_cluster_for("two", 2)
TORQUE_KINDS = ("smc", "asmc", "fasmc")


def config(**changes):
    return COORDINATOR_SCHEMA.update(COORDINATOR_SCHEMA.defaults(), changes)


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
def test_every_kind_builds_for_velocity_agents(kind):
    controller = build_controller(config(controller=kind), TWO)
    assert controller.output == "twist"
    # a torque law reaches velocity agents only through the integrator filter (Fig. 4.8)
    assert isinstance(controller, IntegratorFilter) == (kind in TORQUE_KINDS)
    if kind in TORQUE_KINDS:
        assert controller.controller.output == "torque"


def test_gains_come_from_the_inline_table_and_pd_keys():
    kin = build_controller(
        config(controller="kinematic", controller_gains="{k = [1.0, 20.0, 4.0]}"), TWO
    )
    assert kin.gains.k == (1.0, 20.0, 4.0)
    pd = build_controller(
        config(pd_kp=(1.0, 1.0, 1.0, 1.0), controller_gains="{kd = [0.0, 0.0, 0.0, 0.0]}"), TWO
    )
    assert pd.gains.kp == (1.0,) * 4 and pd.gains.kd == (0.0,) * 4
    assert parse_inline_gains("  ") == {}


def test_the_deprecated_pd_keys_are_the_pds_own_declaration_and_warn(caplog):
    import coordinator.config as coordinator_config
    from coordinator.config import PD_ALIAS_GAINS
    from coordinator.controllers.pd import GAINS

    for gain in PD_ALIAS_GAINS:
        alias, source = COORDINATOR_SCHEMA.fields["pd_" + gain], GAINS.fields[gain]
        assert (alias.kind, alias.unit, alias.greater_than, alias.length, alias.minimum) == (
            source.kind,
            source.unit,
            source.greater_than,
            source.length,
            source.minimum,
        )
        assert alias.default is None and source.doc in alias.doc
    # sized by the cluster, not fixed at four values: a three-robot cluster has six
    three = make_cluster_for("three", 3)
    coordinator_config._alias_logged.clear()  # logged once per process
    with caplog.at_level("WARNING", logger="coordinator.config"):
        pd = build_controller(config(pd_kp=(0.5,) * 6, pd_kd=(0.0,) * 6), three)
    assert pd.gains.kp == (0.5,) * 6
    assert "pd_kp, pd_kd are deprecated: use --set controller.kp=..." in caplog.text
    with pytest.raises(ConfigError, match="pd_kp"):
        config(pd_kp=(0.0, 1.0, 1.0, 1.0))


@pytest.mark.parametrize(
    "kind,gains,named",
    [
        ("pd", "{kq = 1}", "kq"),
        ("bafc", "nonsense", "TOML inline table"),
        ("smc", '{actuation = "torque"}', "lockstep"),
        ("mpc", '{mode = "psychic"}', "mode"),
    ],
)
def test_bad_gains_are_config_errors(kind, gains, named):
    with pytest.raises(ConfigError, match=named):
        build_controller(config(controller=kind, controller_gains=gains), TWO)


def test_the_agent_config_builds_the_ev3dev_backend_on_a_sysfs_tree(tmp_path):
    from agents.config import AGENT_SCHEMA
    from clusterspace.services import build_hardware
    from tests.agents.test_ev3dev_backend import make_tree

    root, _motors = make_tree(tmp_path)
    config = AGENT_SCHEMA.update(
        AGENT_SCHEMA.defaults(),
        {
            "backend": "ev3dev",
            "sysfs_root": str(root),
            "left_port": "C",
            "right_port": "B",
            "left_polarity": -1,
        },
    )
    hardware = build_hardware(config)
    try:
        assert hardware.name == "ev3dev"
        assert (hardware.left.port, hardware.right.port) == ("outC", "outB")
        assert hardware.left.polarity == -1
    finally:
        hardware.close()
    with pytest.raises(ConfigError, match="left_polarity"):
        AGENT_SCHEMA.update(AGENT_SCHEMA.defaults(), {"left_polarity": 0})


def test_a_bad_gain_is_named_once_with_the_controller():
    with pytest.raises(ConfigError) as info:
        build_controller(config(controller_gains={"kp": [1.0, 1.0, 1.0]}), TWO)
    text = str(info.value)
    assert "kp has 3 values but the cluster has 4 pose variables" in text
    assert text.count("controller") == 1, text


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["robots=auto", "max_robots=4"], "robots = auto: the robots join an n formation"),
        (["robots=auto", "kind=n"], "robots = auto needs max_robots >= 2"),
        (["robots=auto", "kind=n", "max_robots=1"], "robots = auto needs max_robots >= 2"),
    ],
)
def test_robots_auto_is_refused_with_the_key_it_needs(overrides, message):
    from clusterspace.services import check_coordinator_config
    from coordinator.config import load_coordinator_config

    with pytest.raises(ConfigError) as info:
        check_coordinator_config(load_coordinator_config(overrides=overrides))
    assert str(info.value).startswith(message)


def test_robots_auto_forms_a_ring_of_max_robots_places_unless_the_shape_fits():
    from clusterspace.services import check_coordinator_config
    from coordinator.config import load_coordinator_config
    from coordinator.formation import body_points

    config = load_coordinator_config(overrides=["robots=auto", "kind=n", "max_robots=5"])
    cluster, reference, _ = check_coordinator_config(config)
    assert cluster.n_robots == 5
    points = body_points(cluster, reference.evaluate(0.0)[0][3 : cluster.n_pose])
    gaps = [
        ((points[i] - points[(i + 1) % 5]) ** 2).sum() ** 0.5 for i in range(5)
    ]  # neighbours on the ring
    assert max(abs(g - 0.5) for g in gaps) < 1e-9
    shape = "reference_shape=0.0,0.4,-0.4,0.0,-0.2,-0.3,0.5"  # 2 * 5 - 3 values
    config = load_coordinator_config(overrides=["robots=auto", "kind=n", "max_robots=5", shape])
    _, reference, _ = check_coordinator_config(config)
    assert reference.evaluate(0.0)[0][3:].tolist() == [0.0, 0.4, -0.4, 0.0, -0.2, -0.3, 0.5]
