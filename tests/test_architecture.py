"""The dependency direction of docs/architecture.md §3, enforced by walking imports with ``ast``.

protocol  <-  agents          (agents and coordinator never import each other)
protocol  <-  coordinator
protocol, agents, coordinator  <-  sim;  only tests and the CLI layer import sim.
Brick-side modules import only the standard library, msgpack and each other.
"""

import ast
import pathlib
import sys

import pytest

from agents.brickside import BRICK_MODULES

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("protocol", "agents", "coordinator", "sim", "clusterspace")

#: what each package may import from this repository
ALLOWED = {
    "protocol": {"protocol"},
    "agents": {"agents", "protocol"},
    "coordinator": {"coordinator", "protocol"},
    "sim": {"sim", "agents", "coordinator", "protocol"},
    "clusterspace": {"clusterspace", "sim", "agents", "coordinator", "protocol"},
}


def imported_modules(source):
    """Top-level-qualified names of every module imported by ``source`` (any depth)."""
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                raise AssertionError("relative imports are not used in this project")
            names.add(node.module)
    return names


def violations(package, source):
    """Project packages that ``source`` (a module of ``package``) may not import."""
    bad = set()
    for name in imported_modules(source):
        top = name.split(".")[0]
        if top in PACKAGES and top not in ALLOWED[package]:
            bad.add(name)
    return bad


def project_files():
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            yield package, path


@pytest.mark.parametrize(
    "package,path",
    list(project_files()),
    ids=lambda v: str(v.relative_to(ROOT)) if hasattr(v, "relative_to") else v,
)
def test_module_respects_dependency_direction(package, path):
    assert violations(package, path.read_text()) == set()


def test_checker_catches_agents_importing_coordinator():
    assert violations("agents", "from coordinator.cluster import make_cluster\n") == {
        "coordinator.cluster"
    }
    assert violations("coordinator", "import agents.core\n") == {"agents.core"}
    assert violations("protocol", "def f():\n    import sim.plant\n") == {"sim.plant"}
    assert violations("agents", "import sim\n") == {"sim"}
    assert violations("sim", "import agents.core, coordinator\n") == set()


#: imported only inside ``try/except ImportError`` for TOML files on hosts < 3.11
GUARDED_HOST_IMPORTS = {"tomli"}


def _stdlib(name):
    return name.split(".")[0] in sys.stdlib_module_names


@pytest.mark.parametrize("relpath", BRICK_MODULES)
def test_brick_modules_import_only_stdlib_msgpack_and_brick_modules(relpath):
    brick = {p[:-3].replace("/", ".").replace(".__init__", "") for p in BRICK_MODULES}
    source = (ROOT / relpath).read_text()
    for name in imported_modules(source):
        if _stdlib(name) or name == "msgpack" or name in GUARDED_HOST_IMPORTS:
            continue
        assert name in brick, "%s imports %s, which is not brick-side" % (relpath, name)


def test_every_brick_module_exists_and_nothing_brick_side_is_forgotten():
    for relpath in BRICK_MODULES:
        assert (ROOT / relpath).is_file(), relpath
    # every module that a brick module imports is itself in the list (closure)
    brick = {p[:-3].replace("/", ".").replace(".__init__", "") for p in BRICK_MODULES}
    for relpath in BRICK_MODULES:
        for name in imported_modules((ROOT / relpath).read_text()):
            if name.split(".")[0] in PACKAGES:
                assert name in brick
