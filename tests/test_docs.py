"""docs/architecture.md is the design the code cites: its citations and names stay true.

* every ``architecture.md §N`` (or ``§N.M``) in the repository names a section heading of
  docs/architecture.md, and no citation of the old out-of-repository design notes remains;
* its sections are numbered 1, 2, 3, ... (and N.1, N.2, ... below §N), so a citation
  cannot silently point at a renumbered section;
* every repository path and every dotted module name it quotes (in backticks) exists, so
  a module that moves or a function that is renamed fails here until the document says so;
* the README's Architecture section links to it.
"""

import ast
import importlib
import os
import pathlib
import re

import pytest

THIS_FILE = pathlib.Path(__file__).resolve()
ROOT = THIS_FILE.parents[1]
ARCHITECTURE = ROOT / "docs" / "architecture.md"
#: file kinds that can cite the design (code, docs, configuration)
CITING_SUFFIXES = (".py", ".md", ".toml", ".cfg", ".txt", ".yaml", ".yml")
#: folders that are not the project's own files
SKIP_DIRS = {"out", "build", "dist", "node_modules", "__pycache__"}
#: the citation form of the design notes that used to live outside the repository
OLD_DESIGN = "design " + "\u00a7"
PACKAGES = ("protocol", "agents", "coordinator", "sim", "clusterspace", "benchmarks")

_HEADING = re.compile(r"^(#{2,3}) §(\d+(?:\.\d+)?) \S", re.M)
_CITATION = re.compile(r"architecture\.md((?:(?:,\s*|\s+and\s+|\s+or\s+|\s*)§\d+(?:\.\d+)*)+)")
_NUMBER = re.compile(r"§(\d+(?:\.\d+)*)")


def headings(text):
    """``[(level, number)]`` of the ``## §N ...`` and ``### §N.M ...`` headings of ``text``
    (level 2 or 3, number as a str), in order."""
    return [(len(hashes), number) for hashes, number in _HEADING.findall(text)]


def cited_sections(text):
    """Every section number ``text`` cites as ``architecture.md §N`` (also the later ones
    of ``architecture.md §N, §M and §K``), in order."""
    out = []
    for group in _CITATION.findall(text):
        out.extend(_NUMBER.findall(group))
    return out


def numbering_problems(found):
    """What is wrong with the numbering of ``found`` (:func:`headings`): sections must be
    1, 2, ... at level 2, and N.1, N.2, ... at level 3 under §N."""
    problems = []
    section, sub = 0, 0
    for level, number in found:
        if level == 2:
            expected = str(section + 1)
            if number != expected:
                problems.append("section §%s where §%s was due" % (number, expected))
            section, sub = int(number.split(".")[0]), 0
        else:
            expected = "%d.%d" % (section, sub + 1)
            if number != expected:
                problems.append("subsection §%s where §%s was due" % (number, expected))
            sub += 1
    return problems


def repository_files():
    """The project's own text files that could cite the design (hidden folders, build
    output and caches pruned)."""
    for folder, dirs, files in os.walk(ROOT):
        dirs[:] = sorted(
            d
            for d in dirs
            if not d.startswith(".") and d not in SKIP_DIRS and not d.endswith(".egg-info")
        )
        for name in sorted(files):
            if name.endswith(CITING_SUFFIXES):
                yield pathlib.Path(folder, name)


def _citations_in_repository():
    cites = []
    for path in repository_files():
        if path == THIS_FILE:  # (its checker test cites sections that do not exist)
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        for number in cited_sections(text):
            cites.append((str(path.relative_to(ROOT)), number))
    return cites


def test_every_citation_names_a_section_of_the_architecture():
    known = {number for _level, number in headings(ARCHITECTURE.read_text(encoding="utf-8"))}
    cites = _citations_in_repository()
    assert cites, "nothing cites docs/architecture.md"
    missing = ["%s: §%s" % (where, number) for where, number in cites if number not in known]
    assert missing == []


def test_no_citation_of_the_old_design_notes_remains():
    left = []
    for path in repository_files():
        for i, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines()):
            if OLD_DESIGN in line and path != THIS_FILE:
                left.append("%s:%d: %s" % (path.relative_to(ROOT), i + 1, line.strip()))
    assert left == []


def test_the_sections_are_numbered_in_order():
    found = headings(ARCHITECTURE.read_text(encoding="utf-8"))
    assert len([1 for level, _ in found if level == 2]) >= 10
    assert numbering_problems(found) == []


def test_the_checkers_catch_what_they_are_for():
    text = "## §1 One\n### §1.1 Sub\n## §2 Two\n### §2.2 Skipped one\n## §4 Gap\n"
    assert headings(text) == [(2, "1"), (3, "1.1"), (2, "2"), (3, "2.2"), (2, "4")]
    assert numbering_problems(headings(text)) == [
        "subsection §2.2 where §2.1 was due",
        "section §4 where §3 was due",
    ]
    assert cited_sections("see docs/architecture.md §6.8 and §3, then architecture.md §12") == [
        "6.8",
        "3",
        "12",
    ]
    assert cited_sections("docs/architecture.md, §2 or §5.1") == ["2", "5.1"]
    assert cited_sections("architecture.md (the design) and thesis §3.1") == []


def _quoted(text):
    return set(re.findall(r"`([^`\n]+)`", text))


def _repository_paths(text):
    tops = {p.name for p in ROOT.iterdir() if not p.name.startswith(".")}
    for token in sorted(_quoted(text)):
        if "<" in token or " " in token or "/" not in token:
            continue
        if token.split("/")[0] in tops:
            yield token


def test_every_path_it_quotes_exists():
    text = ARCHITECTURE.read_text(encoding="utf-8")
    paths = list(_repository_paths(text))
    assert len(paths) > 30
    assert [p for p in paths if not (ROOT / p).exists()] == []


def _names(text, pattern):
    """The quoted names of ``text`` that match ``pattern`` once a call's arguments are cut
    off (``agents.core.AgentCore.tick(now_s)`` -> ``agents.core.AgentCore.tick``)."""
    out = set()
    for token in _quoted(text):
        name = token.split("(", 1)[0] if token.endswith(")") else token
        if pattern.fullmatch(name):
            out.add(name)
    return sorted(out)


_DOTTED = re.compile(r"(%s)(\.[A-Za-z_]\w*)+" % "|".join(PACKAGES))
_MEMBER = re.compile(r"[A-Z]\w*\.[A-Za-z_]\w*")


@pytest.mark.parametrize("name", _names(ARCHITECTURE.read_text(encoding="utf-8"), _DOTTED))
def test_every_dotted_name_it_quotes_resolves(name):
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            assert hasattr(obj, attr), "%s: no %r in %r" % (name, attr, obj)
            obj = getattr(obj, attr)
        return
    raise AssertionError("%s: no such module" % name)


def _class_members():
    """``{class name: names it defines}`` over the project's packages: methods, class
    attributes and the ``self.x`` it assigns or reads."""
    members = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if not isinstance(node, ast.ClassDef):
                    continue
                names = members.setdefault(node.name, set())
                for item in node.body:
                    if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                        names.add(item.name)
                    elif isinstance(item, ast.Assign):
                        names.update(t.id for t in item.targets if isinstance(t, ast.Name))
                    elif isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                        names.add(item.target.id)
                for sub in ast.walk(node):
                    if (
                        isinstance(sub, ast.Attribute)
                        and isinstance(sub.value, ast.Name)
                        and sub.value.id == "self"
                    ):
                        names.add(sub.attr)
    return members


def test_every_class_member_it_quotes_exists():
    wanted = _names(ARCHITECTURE.read_text(encoding="utf-8"), _MEMBER)
    assert len(wanted) > 10
    members = _class_members()
    missing = []
    for name in wanted:
        cls, attr = name.split(".")
        if attr not in members.get(cls, ()) and not (ROOT / name).exists():  # (BENCHMARKS.md)
            missing.append(name)
    assert missing == []


def test_the_readme_architecture_section_links_it():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme.split("\n## Architecture\n", 1)[1].split("\n## ", 1)[0]
    assert "docs/architecture.md" in section
