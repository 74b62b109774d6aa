"""Tests of the layered configuration (protocol/config.py) with the real schemas."""

import json
import math

import pytest

from agents.config import AGENT_SCHEMA
from coordinator.config import COORDINATOR_SCHEMA
from protocol.config import (
    BOOL,
    FLOAT,
    FLOATS,
    INT,
    INTS,
    POINTS,
    STR,
    STRS,
    TABLE,
    TABLES,
    Field,
    Schema,
    load,
    parse_overrides,
    read_file,
)
from protocol.errors import ConfigError

SCHEMAS = [AGENT_SCHEMA, COORDINATOR_SCHEMA]


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return str(path)


def raises_naming(key, *args, **kwargs):
    """Run load(*args, **kwargs); assert ConfigError whose message names ``key``."""
    with pytest.raises(ConfigError) as info:
        load(*args, **kwargs)
    assert repr(key) in str(info.value), str(info.value)
    return info.value


# ------------------------------------------------------------------------ defaults


def test_agent_defaults():
    cfg = load(AGENT_SCHEMA)
    assert cfg.robot_id == "r1"
    assert cfg.cluster == "demo"
    assert cfg.backend == "sim"
    assert cfg.control_period_s == 0.01
    assert cfg.state_period_s == 0.025
    assert cfg.cmd_timeout_s == 0.25
    assert cfg.initial_pose == (0.0, 0.0, 0.0)
    assert cfg.lease_ms == 1000 and type(cfg.lease_ms) is int
    assert cfg.publish_truth is True
    assert cfg == AGENT_SCHEMA.defaults()
    assert isinstance(cfg, AGENT_SCHEMA.type)


def test_coordinator_defaults():
    cfg = load(COORDINATOR_SCHEMA)
    assert cfg.robots == ("r1", "r2")
    assert cfg.kind == "two"
    assert cfg.controller == "pd"
    assert cfg.reference_origin_m == (0.3, 0.0)
    assert cfg.reference_velocity_mps == (0.0, 0.1)
    assert cfg.reference_shape == (0.25,)
    assert cfg.pd_kp is None and cfg.pd_kd is None and cfg.pd_k_low is None
    assert cfg.pd_feedforward is None  # unset: the PD's own default (feed-forward on)
    assert cfg.reference_heading_rad == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("schema", SCHEMAS, ids=lambda s: s.name)
def test_every_default_is_valid_and_typed(schema):
    cfg = schema.defaults()
    for name, field in schema.fields.items():
        value = getattr(cfg, name)
        if value is None:
            assert field.nullable
        else:
            assert field.coerce(value) == value


# ------------------------------------------------------------------------ layering


def test_toml_file_overrides_defaults(tmp_path):
    path = write(
        tmp_path,
        "agent.toml",
        'robot_id = "r7"\nstate_period_s = 0.05\nlease_ms = 2000\n'
        "publish_truth = false\ninitial_pose = [1.0, 2, -0.5]\n",
    )
    cfg = load(AGENT_SCHEMA, path=path)
    assert cfg.robot_id == "r7"
    assert cfg.state_period_s == 0.05
    assert cfg.lease_ms == 2000
    assert cfg.publish_truth is False
    assert cfg.initial_pose == (1.0, 2.0, -0.5)
    assert all(type(v) is float for v in cfg.initial_pose)
    assert cfg.cluster == "demo"  # untouched keys keep their default


def test_json_file_overrides_defaults(tmp_path):
    path = write(
        tmp_path,
        "coord.json",
        json.dumps(
            {
                "robots": ["a", "b", "c"],
                "cmd_ttl_s": 0.5,
                "pd_kp": [1, 2, 3, 4],
                "reference_kind": "constant",
            }
        ),
    )
    cfg = load(COORDINATOR_SCHEMA, path=path)
    assert cfg.robots == ("a", "b", "c")
    assert cfg.cmd_ttl_s == 0.5
    assert cfg.pd_kp == (1.0, 2.0, 3.0, 4.0)
    assert cfg.reference_kind == "constant"
    assert cfg.kind == "two"


def test_flags_override_file_and_none_means_not_given(tmp_path):
    path = write(
        tmp_path,
        "agent.json",
        json.dumps({"robot_id": "file", "cluster": "filecluster", "cmd_timeout_s": 0.5}),
    )
    cfg = load(
        AGENT_SCHEMA, path=path, flags={"robot_id": "flag", "cluster": None, "lease_ms": None}
    )
    assert cfg.robot_id == "flag"
    assert cfg.cluster == "filecluster"  # None flag: the file value stays
    assert cfg.lease_ms == 1000  # None flag: the default stays
    assert cfg.cmd_timeout_s == 0.5


def test_set_overrides_flags_and_file_later_wins(tmp_path):
    path = write(tmp_path, "agent.toml", 'robot_id = "file"\nlease_ms = 300\n')
    cfg = load(
        AGENT_SCHEMA,
        path=path,
        flags={"robot_id": "flag", "lease_ms": 400},
        overrides=["robot_id=set1", "lease_ms=500", "robot_id=set2"],
    )
    assert cfg.robot_id == "set2"
    assert cfg.lease_ms == 500


def test_full_layer_order(tmp_path):
    path = write(
        tmp_path,
        "agent.json",
        json.dumps({"state_period_s": 0.1, "cmd_timeout_s": 0.2, "control_period_s": 0.02}),
    )
    cfg = load(
        AGENT_SCHEMA,
        path=path,
        flags={"cmd_timeout_s": 0.3, "control_period_s": 0.03},
        overrides=["control_period_s=0.04"],
    )
    assert cfg.wheel_radius_m == 0.028  # default
    assert cfg.state_period_s == 0.1  # file
    assert cfg.cmd_timeout_s == 0.3  # flag
    assert cfg.control_period_s == 0.04  # --set


def test_set_strings_are_coerced():
    cfg = load(
        AGENT_SCHEMA,
        overrides=[
            " publish_truth = no ",
            "initial_pose=[1, 2.5, -3]",
            "lease_ms=250",
            "wheel_radius_m=0.03",
            "router=tcp/10.0.0.1:7447",
        ],
    )
    assert cfg.publish_truth is False
    assert cfg.initial_pose == (1.0, 2.5, -3.0)
    assert cfg.lease_ms == 250
    assert cfg.wheel_radius_m == 0.03
    assert cfg.router == "tcp/10.0.0.1:7447"  # only the first '=' splits
    cfg = load(COORDINATOR_SCHEMA, overrides=["robots=a, b,c", "pd_feedforward=off"])
    assert cfg.robots == ("a", "b", "c")
    assert cfg.pd_feedforward is False


@pytest.mark.parametrize(
    "text,expected",
    [
        ("1", True),
        ("true", True),
        ("YES", True),
        ("on", True),
        ("0", False),
        ("False", False),
        ("no", False),
        ("off", False),
    ],
)
def test_bool_spellings(text, expected):
    assert load(AGENT_SCHEMA, overrides=["publish_truth=" + text]).publish_truth is expected


def test_parse_overrides():
    out = parse_overrides(["a=1", "b = x=y ", "a=2"])
    assert list(out.items()) == [("a", "2"), ("b", "x=y")]
    assert parse_overrides(None) == {}
    assert parse_overrides(["empty="]) == {"empty": ""}
    for bad in ("novalue", "=3", " =3"):
        with pytest.raises(ConfigError):
            parse_overrides([bad])


def test_flags_with_values_are_coerced():
    cfg = load(
        AGENT_SCHEMA, flags={"lease_ms": "750", "wheel_radius_m": 0.03, "publish_truth": False}
    )
    assert cfg.lease_ms == 750 and cfg.publish_truth is False


# ------------------------------------------------------------------------ unknown keys


def test_unknown_key_from_file(tmp_path):
    path = write(tmp_path, "agent.toml", 'robot_id = "r1"\nbogus_key = 3\n')
    raises_naming("bogus_key", AGENT_SCHEMA, path=path)
    path = write(tmp_path, "agent.json", '{"bogus_json": 1}')
    raises_naming("bogus_json", AGENT_SCHEMA, path=path)


def test_unknown_key_from_flags():
    raises_naming("bogus_flag", AGENT_SCHEMA, flags={"bogus_flag": 1})


def test_unknown_key_from_set():
    raises_naming("bogus_set", COORDINATOR_SCHEMA, overrides=["bogus_set=1"])


def test_key_of_the_other_schema_is_unknown():
    raises_naming("robots", AGENT_SCHEMA, overrides=["robots=a,b"])
    raises_naming("robot_id", COORDINATOR_SCHEMA, overrides=["robot_id=r1"])


# ------------------------------------------------------------------------ bad values


@pytest.mark.parametrize(
    "key,value",
    [
        ("control_period_s", 0.0),  # below minimum 0.001
        ("control_period_s", 0.5),  # above maximum 0.1
        ("state_period_s", 2.0),
        ("cmd_timeout_s", 0.001),
        ("lease_ms", 99),
        ("lease_ms", 60001),
        ("pid_kp", -1.0),
        ("backlash_rad", 1.5),
        ("stop_decel_radps2", 0.5),
    ],
)
def test_agent_out_of_range(key, value):
    raises_naming(key, AGENT_SCHEMA, flags={key: value})
    raises_naming(key, AGENT_SCHEMA, overrides=["%s=%r" % (key, value)])


def test_bounds_are_inclusive():
    cfg = load(AGENT_SCHEMA, flags={"control_period_s": 0.001, "lease_ms": 60000})
    assert cfg.control_period_s == 0.001 and cfg.lease_ms == 60000


@pytest.mark.parametrize(
    "schema,key,value",
    [
        (AGENT_SCHEMA, "wheel_radius_m", True),  # bool where a number is expected
        (AGENT_SCHEMA, "wheel_radius_m", False),
        (AGENT_SCHEMA, "lease_ms", True),
        (AGENT_SCHEMA, "wheel_radius_m", "abc"),
        (AGENT_SCHEMA, "lease_ms", "abc"),
        (AGENT_SCHEMA, "lease_ms", 1000.5),  # not an integer
        (AGENT_SCHEMA, "lease_ms", "1.5"),
        (AGENT_SCHEMA, "wheel_radius_m", float("nan")),
        (AGENT_SCHEMA, "wheel_radius_m", float("inf")),
        (AGENT_SCHEMA, "pid_kp", float("inf")),  # no maximum: still must be finite
        (AGENT_SCHEMA, "lease_ms", float("nan")),
        (AGENT_SCHEMA, "lease_ms", float("inf")),
        (AGENT_SCHEMA, "wheel_radius_m", [0.03]),
        (AGENT_SCHEMA, "publish_truth", 1),  # number where a bool is expected
        (AGENT_SCHEMA, "publish_truth", "maybe"),
        (AGENT_SCHEMA, "robot_id", 7),  # number where a string is expected
        (AGENT_SCHEMA, "robot_id", None),  # not nullable
        (AGENT_SCHEMA, "initial_pose", (0.0, 0.0)),  # wrong length
        (AGENT_SCHEMA, "initial_pose", (0.0, 0.0, 0.0, 0.0)),
        (AGENT_SCHEMA, "initial_pose", (0.0, float("nan"), 0.0)),
        (AGENT_SCHEMA, "initial_pose", (0.0, True, 0.0)),
        (AGENT_SCHEMA, "initial_pose", 3.0),
        (COORDINATOR_SCHEMA, "reference_origin_m", (1.0,)),
        (COORDINATOR_SCHEMA, "pd_kp", (0.0, 2.0, 3.0, 4.0)),  # kp > 0
        (COORDINATOR_SCHEMA, "pd_k_low", (1.0, "x")),
        (COORDINATOR_SCHEMA, "robots", ["r1", 2]),
        (COORDINATOR_SCHEMA, "robots", "r1"),  # one robot (string form)
        (COORDINATOR_SCHEMA, "reference_heading_follows_path", "sometimes"),
    ],
)
def test_ill_typed_values_from_flags(schema, key, value):
    if value is None:  # a None flag means "not given": check the value path directly
        with pytest.raises(ConfigError) as info:
            schema.update(schema.defaults(), {key: None})
        assert repr(key) in str(info.value)
    else:
        raises_naming(key, schema, flags={key: value})


@pytest.mark.parametrize(
    "schema,pair",
    [
        (AGENT_SCHEMA, "wheel_radius_m=abc"),
        (AGENT_SCHEMA, "wheel_radius_m="),
        (AGENT_SCHEMA, "wheel_radius_m=nan"),
        (AGENT_SCHEMA, "wheel_radius_m=inf"),
        (AGENT_SCHEMA, "pid_kp=-inf"),
        (AGENT_SCHEMA, "lease_ms=abc"),
        (AGENT_SCHEMA, "lease_ms=nan"),
        (AGENT_SCHEMA, "initial_pose=1,2"),
        (AGENT_SCHEMA, "initial_pose=1,x,3"),
        (AGENT_SCHEMA, "initial_pose=1,nan,3"),
        (AGENT_SCHEMA, "publish_truth=2"),
        (COORDINATOR_SCHEMA, "pd_kp=1,-2,3,4"),
        (COORDINATOR_SCHEMA, "reference_shape="),
    ],
)
def test_ill_typed_values_from_set(schema, pair):
    raises_naming(pair.partition("=")[0], schema, overrides=[pair])


@pytest.mark.parametrize("text", ["NaN", "Infinity", "-Infinity", "true", '"abc"', "[1]"])
def test_ill_typed_values_from_json(tmp_path, text):
    path = write(tmp_path, "agent.json", '{"wheel_radius_m": %s}' % text)
    raises_naming("wheel_radius_m", AGENT_SCHEMA, path=path)


@pytest.mark.parametrize("text", ["nan", "inf", "-inf", "true", '"abc"', "[1.0]"])
def test_ill_typed_values_from_toml(tmp_path, text):
    path = write(tmp_path, "agent.toml", "wheel_radius_m = %s\n" % text)
    raises_naming("wheel_radius_m", AGENT_SCHEMA, path=path)


def test_huge_json_integer_is_a_config_error(tmp_path):
    # JSON integers are unbounded; float() of a 400-digit int raises OverflowError.
    # The documented contract is ConfigError naming the key for any bad value.
    path = write(tmp_path, "agent.json", '{"wheel_radius_m": 1%s}' % ("0" * 400))
    raises_naming("wheel_radius_m", AGENT_SCHEMA, path=path)


def test_integral_float_is_accepted_for_int():
    cfg = load(AGENT_SCHEMA, flags={"lease_ms": 1500.0})
    assert cfg.lease_ms == 1500 and type(cfg.lease_ms) is int


@pytest.mark.parametrize("bad_id", ["a/b", "", "a b", "x" * 33, "r*", "r1/state", "é"])
def test_invalid_robot_id(bad_id):
    raises_naming("robot_id", AGENT_SCHEMA, flags={"robot_id": bad_id})
    raises_naming("robot_id", AGENT_SCHEMA, overrides=["robot_id=" + bad_id])


def test_valid_ids():
    cfg = load(AGENT_SCHEMA, overrides=["robot_id=R_1-x", "cluster=" + "c" * 32])
    assert cfg.robot_id == "R_1-x" and cfg.cluster == "c" * 32


def test_invalid_cluster_ids():
    raises_naming("cluster", AGENT_SCHEMA, overrides=["cluster=a/b"])
    raises_naming("cluster", COORDINATOR_SCHEMA, overrides=["cluster=a/b"])
    raises_naming("coordinator_id", COORDINATOR_SCHEMA, overrides=["coordinator_id=*"])


@pytest.mark.parametrize(
    "robots", [["r1", "r1"], ["r1", "r2", "r1"], ["r1"], [], ["r1", "a/b"], ["r1", ""]]
)
def test_invalid_robot_lists(tmp_path, robots):
    raises_naming("robots", COORDINATOR_SCHEMA, flags={"robots": robots})
    raises_naming("robots", COORDINATOR_SCHEMA, overrides=["robots=" + ",".join(robots)])
    path = write(tmp_path, "c.json", json.dumps({"robots": robots}))
    raises_naming("robots", COORDINATOR_SCHEMA, path=path)


@pytest.mark.parametrize(
    "schema,key,value",
    [
        (AGENT_SCHEMA, "backend", "ev4"),
        (AGENT_SCHEMA, "backend", "Ideal"),
        (COORDINATOR_SCHEMA, "kind", "four"),
        (COORDINATOR_SCHEMA, "controller", "lqr"),
        (COORDINATOR_SCHEMA, "reference_kind", "circle"),
    ],
)
def test_bad_choice(schema, key, value):
    err = raises_naming(key, schema, overrides=["%s=%s" % (key, value)])
    assert repr(value) in str(err)


def test_good_choices():
    for backend in ("ideal", "sim", "ev3dev"):
        assert load(AGENT_SCHEMA, flags={"backend": backend}).backend == backend


def test_bad_value_in_file_names_key(tmp_path):
    path = write(tmp_path, "agent.toml", "lease_ms = 5\n")
    raises_naming("lease_ms", AGENT_SCHEMA, path=path)
    path = write(tmp_path, "agent.json", '{"initial_pose": [1, 2]}')
    raises_naming("initial_pose", AGENT_SCHEMA, path=path)


# ------------------------------------------------------------------------ file format


def test_nested_toml_table_rejected(tmp_path):
    path = write(tmp_path, "agent.toml", 'robot_id = "r1"\n[pid]\nkp = 2.0\n')
    err = raises_naming("pid", AGENT_SCHEMA, path=path)
    assert "nested" in str(err)


def test_nested_toml_inline_table_rejected(tmp_path):
    path = write(tmp_path, "agent.toml", "pid = { kp = 2.0 }\n")
    raises_naming("pid", AGENT_SCHEMA, path=path)


def test_nested_json_object_rejected(tmp_path):
    path = write(tmp_path, "agent.json", '{"robot_id": {"x": 1}}')
    raises_naming("robot_id", AGENT_SCHEMA, path=path)


@pytest.mark.parametrize(
    "name,text",
    [
        ("bad.toml", 'robot_id = "r1\n'),
        ("bad.toml", "robot_id = \n"),
        ("bad.toml", "= 3\n"),
        ("bad.toml", 'robot_id = "a"\nrobot_id = "b"\n'),  # duplicate key
        ("bad.json", '{"robot_id": "r1",}'),
        ("bad.json", "{"),
        ("bad.json", ""),
        ("bad.cfg", "robot_id = r1"),  # not .toml: read as JSON
    ],
)
def test_malformed_files_rejected(tmp_path, name, text):
    path = write(tmp_path, name, text)
    with pytest.raises(ConfigError) as info:
        load(AGENT_SCHEMA, path=path)
    assert path in str(info.value)


def test_non_utf8_file_rejected(tmp_path):
    for name in ("bad.toml", "bad.json"):
        path = tmp_path / name
        path.write_bytes(b'{"robot_id": "\xff\xfe"}')
        with pytest.raises(ConfigError):
            load(AGENT_SCHEMA, path=str(path))


@pytest.mark.parametrize("text", ["[1, 2]", '"r1"', "3", "null"])
def test_json_top_level_must_be_a_table(tmp_path, text):
    path = write(tmp_path, "agent.json", text)
    with pytest.raises(ConfigError):
        load(AGENT_SCHEMA, path=path)


def test_missing_file_rejected(tmp_path):
    path = str(tmp_path / "nope.toml")
    with pytest.raises(ConfigError) as info:
        load(AGENT_SCHEMA, path=path)
    assert "nope.toml" in str(info.value)


def test_read_file_returns_flat_mapping(tmp_path):
    path = write(tmp_path, "a.toml", 'a = 1\nb = "x"\nc = [1, 2]\n')
    assert read_file(path) == {"a": 1, "b": "x", "c": [1, 2]}
    path = write(tmp_path, "a.json", '{"a": 1}')
    assert read_file(tmp_path / "a.json") == {"a": 1}


def test_empty_files_give_defaults(tmp_path):
    assert load(AGENT_SCHEMA, path=write(tmp_path, "e.toml", "")) == AGENT_SCHEMA.defaults()
    assert load(AGENT_SCHEMA, path=write(tmp_path, "e.json", "{}")) == AGENT_SCHEMA.defaults()


# ------------------------------------------------------------------------ frozen


@pytest.mark.parametrize("schema", SCHEMAS, ids=lambda s: s.name)
def test_config_is_immutable(schema):
    cfg = load(schema)
    name = next(iter(schema.fields))
    with pytest.raises(AttributeError):
        setattr(cfg, name, "changed")
    with pytest.raises(AttributeError):
        cfg.new_attribute = 1
    assert getattr(cfg, name) == schema.fields[name].default


def test_list_values_are_immutable_tuples(tmp_path):
    path = write(tmp_path, "c.json", json.dumps({"robots": ["a", "b"], "pd_kp": [1, 2, 3, 4]}))
    cfg = load(COORDINATOR_SCHEMA, path=path)
    assert isinstance(cfg.robots, tuple) and isinstance(cfg.pd_kp, tuple)


def test_update_returns_a_new_config():
    base = AGENT_SCHEMA.defaults()
    changed = AGENT_SCHEMA.update(base, {"robot_id": "r9"})
    assert base.robot_id == "r1" and changed.robot_id == "r9"


# ------------------------------------------------------------------------ help


@pytest.mark.parametrize("schema", SCHEMAS, ids=lambda s: s.name)
def test_help_lines_mention_every_key_and_default(schema):
    lines = schema.help_lines()
    assert len(lines) == len(schema.fields)
    for line, (name, field) in zip(lines, schema.fields.items()):
        assert line.strip().startswith(name + ":")
        default = field.default
        if isinstance(default, tuple):
            shown = ",".join(str(v) for v in default)
        else:
            shown = str(default)
        assert "default: %s" % shown in line, line


def test_help_lines_show_bounds_and_choices():
    text = "\n".join(AGENT_SCHEMA.help_lines())
    assert "one of: ideal, sim, ev3dev" in text
    line = [ln for ln in AGENT_SCHEMA.help_lines() if ln.strip().startswith("lease_ms:")][0]
    assert "[100, 60000]" in line


# ------------------------------------------------------------------------ schema


def test_schema_rejects_duplicate_fields_and_bad_kinds():
    with pytest.raises(ValueError):
        Schema("S", [Field("a", FLOAT, 1.0, "a"), Field("a", FLOAT, 2.0, "a")])
    with pytest.raises(ValueError):
        Field("a", "complex", 1.0, "a")


def test_schema_rejects_invalid_default():
    with pytest.raises(ConfigError):
        Field("a", FLOAT, -1.0, "a", minimum=0.0)


def test_custom_check_message_names_key():
    schema = Schema(
        "S",
        [
            Field(
                "even",
                "int",
                2,
                "an even number",
                check=lambda v: None if v % 2 == 0 else "must be even",
            )
        ],
    )
    assert load(schema, overrides=["even=4"]).even == 4
    err = raises_naming("even", schema, overrides=["even=3"])
    assert "must be even" in str(err)


# ------------------------------------------------------------------------ units, strict bounds


def test_unit_is_shown_in_describe_and_not_required_in_doc():
    f = Field("period_s", FLOAT, 0.025, "loop period", unit="s", greater_than=0.0)
    assert f.unit == "s"
    assert f.describe() == "loop period [s] (default: 0.025; > 0)"
    assert Field("gain", FLOAT, 1.0, "a gain").describe() == "a gain (default: 1.0)"
    with pytest.raises(ValueError):
        Field("x", FLOAT, 1.0, "x", unit=1)


@pytest.mark.parametrize(
    "kwargs,good,bad,text",
    [
        ({"greater_than": 0.0}, [1e-12, 5.0], [0.0, -1.0], "must be > 0, got"),
        ({"less_than": 1.0}, [0.999, -5.0], [1.0, 2.0], "must be < 1, got"),
        ({"minimum": 0.5}, [0.5, 3.0], [0.49], "must be >= 0.5, got"),
        ({"maximum": 0.5}, [0.5, -3.0], [0.51], "must be <= 0.5, got"),
        ({"greater_than": 0.0, "less_than": 1.0}, [0.5], [0.0, 1.0], "got"),
    ],
)
def test_bounds_inclusive_and_strict(kwargs, good, bad, text):
    f = Field("x", FLOAT, good[0], "x", **kwargs)
    for v in good:
        assert f.coerce(v) == v
    for v in bad:
        with pytest.raises(ConfigError) as info:
            f.coerce(v)
        assert text in str(info.value) and "'x'" in str(info.value)


def test_strict_bound_on_an_integer_and_an_invalid_default():
    f = Field("n", INT, 3, "a count", greater_than=0)
    assert f.coerce(1) == 1
    with pytest.raises(ConfigError, match="must be > 0, got 0"):
        f.coerce(0)
    with pytest.raises(ConfigError):
        Field("a", FLOAT, 0.0, "a", greater_than=0.0)


def test_bounds_apply_to_every_element_and_name_the_index():
    f = Field("kp", FLOATS, (1.0, 2.0), "gains", unit="1/s", greater_than=0.0)
    assert f.coerce([3, 4, 5]) == (3.0, 4.0, 5.0)  # length None: any length
    with pytest.raises(ConfigError) as info:
        f.coerce([1.0, 0.0, 2.0], label="controller.kp")
    assert str(info.value) == "controller.kp[1] must be > 0, got 0.0"
    g = Field("counts", INTS, (1, 2), "counts", minimum=1)
    assert g.coerce([3, "4"]) == (3, 4)
    with pytest.raises(ConfigError, match=r"\[0\] must be >= 1, got 0"):
        g.coerce([0, 4])


def test_variable_length_lists_with_min_and_max_length():
    f = Field("shape", FLOATS, (0.25,), "shape variables", min_length=1, max_length=3)
    assert f.coerce([1, 2, 3]) == (1.0, 2.0, 3.0)
    with pytest.raises(ConfigError, match="at least 1 value, got 0"):
        f.coerce([])
    with pytest.raises(ConfigError, match="at most 3 values, got 4"):
        f.coerce([1, 2, 3, 4])
    assert f.bounds_text() == "1 to 3 values"
    with pytest.raises(ValueError):
        Field("x", FLOATS, (1.0,), "x", length=1, min_length=1)


def test_choices_apply_to_every_string_of_a_list():
    f = Field("ports", STRS, ("B", "C"), "ports", choices=("A", "B", "C", "D"))
    assert f.coerce("A, D") == ("A", "D")
    with pytest.raises(ConfigError, match=r"ports'\[1\] must be one of A, B, C, D, got 'E'"):
        f.coerce(["A", "E"])


def test_strict_coercion_takes_no_strings_for_numbers_bools_or_lists():
    f = Field("x", FLOAT, 1.0, "x")
    assert f.coerce("2.5") == 2.5
    with pytest.raises(ConfigError, match="x must be a number, got '2.5'"):
        f.coerce("2.5", label="x", strict=True)
    n = Field("n", INT, 1, "n")
    assert n.coerce(3.0) == 3
    with pytest.raises(ConfigError, match="must be an integer, got 3.0"):
        n.coerce(3.0, strict=True)
    b = Field("b", BOOL, False, "b")
    with pytest.raises(ConfigError, match="must be true or false"):
        b.coerce("yes", strict=True)
    lst = Field("v", FLOATS, (1.0,), "v")
    with pytest.raises(ConfigError, match="must be a list"):
        lst.coerce("1,2", strict=True)


def test_tables_and_arrays_of_tables_pass_through_checked_for_shape():
    t = Field("cluster", TABLE, {}, "the cluster table")
    assert t.coerce({"kind": "two"}) == {"kind": "two"}
    with pytest.raises(ConfigError, match="cluster must be a table"):
        t.coerce(3, label="cluster")
    ts = Field("robots", TABLES, None, "the robots", min_length=2)
    assert ts.required
    assert ts.coerce([{"id": "a"}, {"id": "b"}]) == ({"id": "a"}, {"id": "b"})
    with pytest.raises(ConfigError, match=r"robots\[1\] must be a table"):
        ts.coerce([{}, 3], label="robots")


def test_bounds_text_forms():
    def bt(**kw):
        return Field("x", FLOAT, None, "x", nullable=True, **kw).bounds_text()

    assert bt() == "may be unset"
    f = Field("x", FLOAT, 0.1, "x", minimum=0.001, maximum=1.0)
    assert f.bounds_text() == "[0.001, 1]"
    assert Field("x", FLOAT, 0.1, "x", greater_than=0.0, maximum=0.5).bounds_text() == "(0, 0.5]"
    assert Field("x", FLOAT, 0.1, "x", minimum=0.0, less_than=1.0).bounds_text() == "[0, 1)"
    assert Field("x", FLOAT, 0.1, "x", minimum=0.0).bounds_text() == ">= 0"
    assert Field("x", FLOAT, 0.1, "x", less_than=5.0).bounds_text() == "< 5"
    assert Field("x", FLOAT, 0.1, "x", maximum=5.0).bounds_text() == "<= 5"
    assert Field("k", STR, "a", "k", choices=("a", "b")).bounds_text() == "one of: a, b"


def test_kind_and_default_texts():
    assert Field("p", FLOATS, (0.0, 0.0, 0.0), "p", length=3).kind_text() == "list of 3 floats"
    assert Field("p", FLOATS, (0.0,), "p").kind_text() == "list of floats"
    assert Field("p", FLOATS, (0.0, 1.5), "p").default_text() == "0.0,1.5"
    assert Field("b", BOOL, True, "b").default_text() == "true"
    assert Field("r", FLOAT, None, "r").default_text() == "required"
    assert Field("r", FLOAT, None, "r", nullable=True).default_text() == "unset"


# ------------------------------------------------------------------------ Schema.parse

PLANT = Schema(
    "Plant",
    [
        Field("mass_kg", FLOAT, 0.5, "total mass", unit="kg", greater_than=0.0),
        Field("slip", FLOAT, 0.0, "wheel slip", minimum=0.0, maximum=0.49),
        Field("name", STR, None, "a required key"),
        Field("kp", FLOATS, (1.0, 2.0), "gains", unit="1/s", greater_than=0.0, length=2),
    ],
    where="[plant]",
)


def test_parse_returns_the_frozen_type_with_defaults():
    cfg = PLANT.parse({"name": "n", "mass_kg": 2})
    assert isinstance(cfg, PLANT.type)
    assert cfg.mass_kg == 2.0 and type(cfg.mass_kg) is float
    assert cfg.slip == 0.0 and cfg.kp == (1.0, 2.0)
    with pytest.raises(AttributeError):
        cfg.mass_kg = 3.0


def test_parse_unknown_key_names_it_and_the_table():
    with pytest.raises(ConfigError) as info:
        PLANT.parse({"name": "n", "foo": 1})
    assert str(info.value) == "unknown key 'foo' in [plant] (known: mass_kg, slip, name, kp)"
    with pytest.raises(ConfigError, match=r"unknown key 'foo' in robots\[1\] "):
        PLANT.parse({"name": "n", "foo": 1}, where="robots[1]")


def test_parse_bad_value_names_where_and_key():
    with pytest.raises(ConfigError) as info:
        PLANT.parse({"name": "n", "mass_kg": -1.0}, where="robots[1].plant")
    assert str(info.value) == "robots[1].plant.mass_kg must be > 0, got -1.0"
    with pytest.raises(ConfigError) as info:
        PLANT.parse({"name": "n", "kp": [1.0, -2.0]}, where="controller")
    assert str(info.value) == "controller.kp[1] must be > 0, got -2.0"
    with pytest.raises(ConfigError) as info:
        PLANT.parse({"name": "n", "slip": 0.5})
    assert str(info.value) == "[plant].slip must be <= 0.49, got 0.5"
    with pytest.raises(ConfigError, match=r"^kp must have 2 values, got 3$"):
        Schema("S", list(PLANT.fields.values())).parse({"name": "n", "kp": [1, 2, 3]})


def test_parse_missing_required_key_and_non_table():
    with pytest.raises(ConfigError) as info:
        PLANT.parse({"mass_kg": 1.0})
    assert str(info.value) == "[plant] needs the key 'name'"
    with pytest.raises(ConfigError, match=r"^\[plant\] must be a table, got 3$"):
        PLANT.parse(3)


def test_parse_is_strict_by_default_and_takes_strings_when_asked():
    with pytest.raises(ConfigError, match="must be a number, got '2'"):
        PLANT.parse({"name": "n", "mass_kg": "2"})
    assert PLANT.parse({"name": "n", "mass_kg": "2"}, strict=False).mass_kg == 2.0


def test_parse_defaults_replace_field_defaults_and_are_validated():
    assert PLANT.parse({"name": "n"}, defaults={"mass_kg": 3.0}).mass_kg == 3.0
    assert PLANT.parse({"name": "n", "mass_kg": 1.0}, defaults={"mass_kg": 3.0}).mass_kg == 1.0
    with pytest.raises(ConfigError, match=r"\[plant\].mass_kg must be > 0"):
        PLANT.parse({"name": "n"}, defaults={"mass_kg": 0.0})


def test_parse_cross_field_check_names_the_table():
    schema = Schema(
        "W",
        [Field("start_s", FLOAT, 0.0, "start", unit="s"), Field("end_s", FLOAT, 1.0, "end")],
        check=lambda c: None if c.end_s > c.start_s else "end_s must be > start_s",
    )
    assert schema.parse({"start_s": 1.0, "end_s": 2.0}).end_s == 2.0
    with pytest.raises(ConfigError) as info:
        schema.parse({"start_s": 3.0, "end_s": 2.0}, where="faults[0]")
    assert str(info.value) == "faults[0]: end_s must be > start_s"
    with pytest.raises(ConfigError, match="^end_s must be > start_s$"):
        schema.parse({"start_s": 3.0, "end_s": 2.0})


def test_extend_and_select():
    body = Schema("Body", [Field("mass_kg", FLOAT, 0.5, "mass", unit="kg", greater_than=0.0)])
    plant = body.extend("PlantX", [Field("rate_hz", FLOAT, 1000.0, "rate", unit="Hz")])
    assert plant.keys() == ("mass_kg", "rate_hz")
    assert plant.fields["mass_kg"] is body.fields["mass_kg"]
    assert body.keys() == ("mass_kg",)
    sub = plant.select("Only", ["rate_hz"], where="[x]")
    assert sub.keys() == ("rate_hz",) and sub.where == "[x]"
    with pytest.raises(ValueError):
        plant.select("Bad", ["nope"])


def test_update_names_unknown_keys_with_the_schema_table():
    with pytest.raises(ConfigError) as info:
        AGENT_SCHEMA.update(AGENT_SCHEMA.defaults(), {"bogus": 1})
    assert str(info.value).startswith("unknown key 'bogus' in AgentConfig (known: robot_id, ")


def test_a_number_may_have_named_values():
    f = Field("heading_rad", FLOAT, "path", "heading", unit="rad", choices=("path",))
    assert f.coerce("path") == "path" and f.coerce(1) == 1.0
    with pytest.raises(ConfigError) as info:
        f.coerce("paths", label="heading_rad", strict=True)
    assert str(info.value) == "heading_rad must be a number or 'path', got 'paths'"
    assert f.kind_text() == 'float or "path"' and f.bounds_text() == ""


def test_points_are_pairs_with_bounds_on_each_coordinate():
    f = Field("waypoints_m", POINTS, ((0, 0), (1, 0)), "waypoints", unit="m", min_length=2)
    assert f.default == ((0.0, 0.0), (1.0, 0.0))
    assert f.coerce([[1, 2], (3, 4.5)]) == ((1.0, 2.0), (3.0, 4.5))
    with pytest.raises(ConfigError, match=r"^w\[1\] must be an \[x, y\] pair, got \[3\]$"):
        f.coerce([[1, 2], [3]], label="w")
    with pytest.raises(ConfigError, match=r"^w\[0\]\[1\] must be finite"):
        f.coerce([[1, math.inf], [3, 4]], label="w")
    with pytest.raises(ConfigError, match="at least 2 values"):
        f.coerce([[1, 2]], label="w")
    assert f.kind_text() == "list of [x, y] points"


def test_any_real_number_type_is_accepted_and_the_message_shows_the_raw_value():
    import numpy as np

    f = Field("x", FLOAT, 1.0, "x", greater_than=0)
    assert f.coerce(np.int64(3)) == 3.0 and type(f.coerce(np.float32(2.5))) is float
    n = Field("n", INT, 1, "n")
    assert n.coerce(np.int64(4)) == 4 and type(n.coerce(np.int64(4))) is int
    with pytest.raises(ConfigError, match="^x must be > 0, got -1$"):
        f.coerce(-1, label="x")


def test_lists_accept_other_sequences_but_not_text_or_tables():
    import numpy as np

    f = Field("v", FLOATS, (0.0,), "v")
    assert f.coerce(np.array([1.0, 2.0]), strict=True) == (1.0, 2.0)
    assert f.coerce(range(3), strict=True) == (0.0, 1.0, 2.0)
    for bad in ("12", b"12", {"a": 1}, {1.0, 2.0}, 3.0):
        with pytest.raises(ConfigError, match="must be a list"):
            f.coerce(bad, strict=True)


def test_a_title_names_a_top_level_table_whose_keys_are_named_bare():
    schema = Schema(
        "Top", [Field("duration_s", FLOAT, None, "d", greater_than=0.0)], title="the file"
    )
    with pytest.raises(ConfigError, match=r"^unknown key 'x' in the file \(known: duration_s\)$"):
        schema.parse({"duration_s": 1.0, "x": 1})
    with pytest.raises(ConfigError, match=r"^the file needs the key 'duration_s'$"):
        schema.parse({})
    with pytest.raises(ConfigError, match=r"^duration_s must be > 0, got 0$"):
        schema.parse({"duration_s": 0})


def test_read_file_allows_tables_only_for_the_named_keys(tmp_path):
    path = write(tmp_path, "c.toml", "a = 1\ng = {kp = [1, 2]}\n")
    assert read_file(path, tables=["g"]) == {"a": 1, "g": {"kp": [1, 2]}}
    with pytest.raises(ConfigError, match="'g': nested tables are not supported"):
        read_file(path)
