"""The dependency direction of docs/architecture.md §3, enforced by walking imports with ``ast``.

protocol  <-  agents          (agents and coordinator never import each other)
protocol  <-  coordinator
protocol, agents, coordinator  <-  sim;  only tests and the CLI layer import sim.
everything  <-  benchmarks    (developer scripts; only tests import them)
Brick-side modules import only the standard library, msgpack and each other.
No import cycle between files, in any package; ``clusterspace.cli`` is the top (only
``clusterspace/__main__.py`` imports it).  The defaults every process shares (router
endpoint, cluster name) are written in ``protocol/defaults.py`` only.
"""

import ast
import pathlib
import sys

import pytest

from agents.brickside import BRICK_MODULES

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("protocol", "agents", "coordinator", "sim", "clusterspace", "benchmarks")

#: what each package may import from this repository
ALLOWED = {
    "protocol": {"protocol"},
    "agents": {"agents", "protocol"},
    "coordinator": {"coordinator", "protocol"},
    "sim": {"sim", "agents", "coordinator", "protocol"},
    "clusterspace": {"clusterspace", "sim", "agents", "coordinator", "protocol"},
    "benchmarks": set(PACKAGES),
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
    assert violations("clusterspace", "from benchmarks.bench_mpc import run\n") == {
        "benchmarks.bench_mpc"
    }
    assert violations("benchmarks", "import clusterspace.up, sim.runner\n") == set()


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


# -- the file-level import graph -----------------------------------------------------------
def module_file(name, root=ROOT):
    """The file of module ``name`` (``a/b.py`` or ``a/b/__init__.py`` under ``root``), or None."""
    base = root.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def imported_files(source, root=ROOT):
    """Files of the project modules ``source`` imports, at module level or inside functions.

    ``import a.b`` gives ``a/b.py`` (not ``a/__init__.py``: the parent package's
    ``__init__`` is no edge); ``from a import b`` gives ``a/b.py`` when ``b`` is a module,
    else ``a/__init__.py``, the module that defines ``b``.  An import of a project module
    with no file raises AssertionError.
    """
    files = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                raise AssertionError("relative imports are not used in this project")
            targets = [node.module + "." + alias.name for alias in node.names]
            targets = [t if module_file(t, root) else node.module for t in targets]
        else:
            continue
        for name in targets:
            if name.split(".")[0] not in PACKAGES:
                continue
            path = module_file(name, root)
            assert path is not None, "import of %s, which has no file" % name
            files.add(path.relative_to(root).as_posix())
    return files


def import_graph(root=ROOT):
    """``{file: {imported files}}`` of every module of :data:`PACKAGES` (posix paths
    relative to ``root``; a file importing itself through its package is no edge)."""
    graph = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            graph[rel] = imported_files(path.read_text(), root) - {rel}
    return graph


def find_cycles(graph):
    """One cycle ``[a, b, ..., a]`` per strongly connected component of ``graph`` (a
    ``{node: iterable of nodes}`` mapping) that has one, self-loops included; ``[]`` when
    the graph is acyclic."""
    index, low, stack, on_stack, components = {}, {}, [], set(), []

    def strongconnect(node):  # Tarjan's algorithm
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in sorted(graph.get(node, ())):
            if succ not in index:
                strongconnect(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.add(member)
                if member == node:
                    break
            components.append(component)

    for node in sorted(graph):
        if node not in index:
            strongconnect(node)
    cycles = []
    for component in components:
        start = min(component)
        if len(component) == 1 and start not in graph.get(start, ()):
            continue
        # breadth-first inside the component: the shortest way from start back to start
        came_from, frontier, end = {}, [start], None
        while end is None:
            nxt = []
            for node in frontier:
                for succ in sorted(graph.get(node, ())):
                    if succ == start:
                        end = node
                        break
                    if succ in component and succ not in came_from:
                        came_from[succ] = node
                        nxt.append(succ)
                if end is not None:
                    break
            frontier = nxt
        path = [start, end]
        while path[-1] != start:
            path.append(came_from[path[-1]])
        cycles.append(path[::-1] if len(path) > 2 else [start, start])
    return cycles


def test_no_import_cycle_between_files():
    cycles = find_cycles(import_graph())
    assert cycles == [], "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_cycle_checker_finds_a_cycle_in_a_small_graph():
    graph = {
        "a.py": {"b.py"},
        "b.py": {"c.py", "d.py"},
        "c.py": {"a.py"},
        "d.py": set(),
        "e.py": {"e.py"},
        "f.py": {"d.py"},
    }
    assert find_cycles(graph) == [["a.py", "b.py", "c.py", "a.py"], ["e.py", "e.py"]]
    graph["c.py"] = set()
    del graph["e.py"]
    assert find_cycles(graph) == []


def test_import_graph_edges_go_to_files_not_to_parent_packages(tmp_path):
    for rel in ("protocol/__init__.py", "protocol/keys.py", "sim/__init__.py", "sim/a.py"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("")
    (tmp_path / "sim/__init__.py").write_text("X = 1\n")
    (tmp_path / "sim/a.py").write_text(
        "import json\nfrom protocol import keys\n"
        "def f():\n    import protocol.keys\n    from sim import X\n"
    )
    assert imported_files((tmp_path / "sim/a.py").read_text(), tmp_path) == {
        "protocol/keys.py",
        "sim/__init__.py",
    }
    # a module that imports its own package's __init__ and back: a cycle of two files
    (tmp_path / "sim/__init__.py").write_text("from sim.a import f\n")
    graph = {
        "sim/a.py": imported_files((tmp_path / "sim/a.py").read_text(), tmp_path),
        "sim/__init__.py": imported_files((tmp_path / "sim/__init__.py").read_text(), tmp_path),
    }
    assert find_cycles(graph) == [["sim/__init__.py", "sim/a.py", "sim/__init__.py"]]


def test_the_cli_is_the_top_nothing_imports_it():
    importers = sorted(
        path for path, deps in import_graph().items() if "clusterspace/cli.py" in deps
    )
    assert importers == ["clusterspace/__main__.py"]


# -- defaults written once -----------------------------------------------------------------
DEFAULTS_MODULE = "protocol/defaults.py"


def test_router_port_literal_only_in_the_defaults_module():
    from protocol import defaults

    assert defaults.ROUTER.endswith(":7447") and defaults.SECURE_ROUTER.endswith(":7447")
    found = sorted(
        path
        for path in import_graph()
        if path != DEFAULTS_MODULE and "7447" in (ROOT / path).read_text()
    )
    assert found == [], "write protocol.defaults.ROUTER instead of the literal in %s" % found


def test_cluster_name_literal_only_in_the_defaults_module():
    from protocol import defaults

    found = []
    for path in import_graph():
        if path == DEFAULTS_MODULE:
            continue
        for node in ast.walk(ast.parse((ROOT / path).read_text())):
            if isinstance(node, ast.Constant) and node.value == defaults.CLUSTER:
                found.append("%s:%d" % (path, node.lineno))
    assert found == [], "write protocol.defaults.CLUSTER instead of the literal in %s" % found
