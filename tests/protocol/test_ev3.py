"""The EV3 constants live in protocol/ev3.py only (issue 15: one declaration)."""

import io
import math
import os
import tokenize

import pytest

from agents.brickside import BRICK_MODULES, repo_root
from agents.config import AGENT_SCHEMA
from coordinator.dynamics import RobotParams
from protocol import ev3
from sim.plant import PlantParams

#: the packages whose code must take the EV3 geometry from protocol.ev3
PACKAGES = ("agents", "coordinator", "protocol", "sim", "clusterspace", "benchmarks")
#: files another work package owns and converts (the lead removes an entry when it lands)
PENDING: set[str] = set()


def _code_files():
    root = repo_root()
    for package in PACKAGES:
        for folder, _dirs, files in os.walk(os.path.join(root, package)):
            for name in files:
                if name.endswith(".py"):
                    path = os.path.join(folder, name)
                    yield os.path.relpath(path, root).replace(os.sep, "/"), path


def _geometry_literals(path):
    """(line, text) of every number token equal to the EV3 wheel radius or separation."""
    with open(path, "rb") as handle:
        source = handle.read().decode("utf-8")
    found = []
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type != tokenize.NUMBER:
            continue
        try:
            value = float(tok.string.replace("_", ""))
        except ValueError:  # complex or hex literals
            continue
        if value in (ev3.WHEEL_RADIUS_M, ev3.WHEEL_SEPARATION_M):
            found.append((tok.start[0], tok.string))
    return found


def test_wheel_geometry_literals_appear_only_in_protocol_ev3():
    offenders = []
    seen_ev3 = False
    for rel, path in _code_files():
        hits = _geometry_literals(path)
        if rel == "protocol/ev3.py":
            seen_ev3 = True
            assert len(hits) == 2, hits
            continue
        if rel in PENDING:
            continue
        offenders.extend("%s:%d: %s" % (rel, line, text) for line, text in hits)
    assert seen_ev3
    assert not offenders, "use protocol.ev3 instead of the literal:\n" + "\n".join(offenders)


def test_the_scan_finds_a_literal(tmp_path):
    """The scan itself can fail: a file with the literal in code (not a docstring) is found."""
    path = tmp_path / "m.py"
    path.write_text('"""radius 0.028 m in a docstring"""\nR = 0.0280\nB = 118e-3\n')
    assert _geometry_literals(str(path)) == [(2, "0.0280"), (3, "118e-3")]


def test_defaults_take_the_ev3_constants():
    body = RobotParams()
    assert (body.wheel_radius_m, body.wheel_separation_m) == (0.028, 0.118)
    assert (body.mass_kg, body.inertia_kgm2) == (ev3.MASS_KG, ev3.INERTIA_KGM2)
    plant = PlantParams()
    assert plant.body == body
    assert plant.no_load_speed_radps == ev3.NO_LOAD_SPEED_RADPS
    cfg = AGENT_SCHEMA.defaults()
    assert (cfg.wheel_radius_m, cfg.wheel_separation_m) == (0.028, 0.118)
    assert cfg.max_wheel_speed_radps == ev3.MAX_WHEEL_SPEED_RADPS
    assert cfg.full_duty_speed_radps == ev3.NO_LOAD_SPEED_RADPS
    assert ev3.COUNT_PER_ROT == 360
    assert math.isclose(2.0 * ev3.WHEEL_RADIUS_M, 0.056)


@pytest.mark.parametrize("module", ["protocol/ev3.py"])
def test_ev3_module_is_brick_side(module):
    assert module in BRICK_MODULES
