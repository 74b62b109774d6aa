"""Python 3.5 syntax that vermin does not see, and the brick-side list kept in one place.

The brick runs Python 3.5.3.  Its grammar has no trailing comma after the starred part of a
parameter list: ``def f(a, *args,)``, ``def f(*, key=1,)`` and ``def f(**kwargs,)`` are
SyntaxErrors there (allowed from 3.6, bpo-9232), and ``ruff format`` writes exactly that when
it splits a long signature one parameter per line.  ``vermin --target=3.5-`` does not report
it.  The project's brick-side rule bans the same comma after a starred *argument* at the
end of a call or of class bases too; 3.5's call grammar (PEP 448) accepts that one, the rule
keeps one spelling for both.

The per-file sections of pyproject.toml (ruff's py37 target and ignores, mypy's override)
must name exactly the modules of :data:`agents.brickside.BRICK_MODULES`.
"""

import io
import keyword
import os
import tokenize

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from agents.brickside import BRICK_MODULES, repo_root

_SKIP = {
    tokenize.NL,
    tokenize.NEWLINE,
    tokenize.COMMENT,
    tokenize.INDENT,
    tokenize.DEDENT,
    tokenize.ENCODING,
}
_OPEN = {"(": ")", "[": "]", "{": "}"}


class _List:
    """One bracketed (or lambda) list being read: its kind, whether a starred part began
    at its top level, and whether its last argument so far began with a star."""

    def __init__(self, kind, closer):
        self.kind = kind  # "def" (parameters, also lambda), "call", or "other"
        self.closer = closer
        self.starred = False
        self.last_starred = False


def _list_kind(opener, prev):
    """``"def"``, ``"call"`` (also class bases) or ``"other"`` for the list that ``opener``
    opens after the significant tokens ``prev`` (the last two, as (type, string))."""
    if opener != "(":
        return "other"
    if len(prev) == 2 and prev[0][1] == "def" and prev[1][0] == tokenize.NAME:
        return "def"
    if len(prev) == 2 and prev[0][1] == "class" and prev[1][0] == tokenize.NAME:
        return "call"
    if prev and prev[-1][0] == tokenize.NAME and not keyword.iskeyword(prev[-1][1]):
        return "call"
    if prev and prev[-1][1] in (")", "]"):
        return "call"
    return "other"


def trailing_comma_after_star(source, name="<source>"):
    """The places in ``source`` (Python text) that Python 3.5 rejects, or that the brick rule
    bans: a parameter list (``def`` or ``lambda``) with a ``*``/``**`` part ending in a comma,
    and a call (or class bases) whose last argument is ``*x``/``**x`` followed by a comma.

    Returns a list of ``"name:line: ..."`` strings (line of the closing bracket), empty if
    there is none.  Raises ``tokenize.TokenError`` for text that does not tokenize.
    """
    problems = []
    stack = []
    prev = []  # the last two significant tokens as (type, string)
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type in _SKIP:
            continue
        text = tok.string
        is_op = tok.type == tokenize.OP
        top = stack[-1] if stack else None
        if top is not None and is_op and text == top.closer:
            stack.pop()
            if prev[-1][1] == ",":
                if top.kind == "def" and top.starred:
                    problems.append(
                        "%s:%d: trailing comma after the *args/**kwargs part of a parameter "
                        "list (a SyntaxError on Python 3.5)" % (name, tok.start[0])
                    )
                elif top.kind == "call" and top.last_starred:
                    problems.append(
                        "%s:%d: trailing comma after a starred last argument (the brick-side "
                        "rule bans it)" % (name, tok.start[0])
                    )
        else:
            # the first token of a list item: ``prev`` is the list's opener or a comma of it
            # (any bracket inside pushes its own list, so ``top`` is the list it belongs to)
            if top is not None and prev[-1][1] in ("(", "[", "{", ",", "lambda"):
                top.last_starred = is_op and text in ("*", "**")
                top.starred = top.starred or top.last_starred
            if tok.type == tokenize.NAME and text == "lambda":
                stack.append(_List("def", ":"))
            elif is_op and text in _OPEN:
                stack.append(_List(_list_kind(text, prev), _OPEN[text]))
        prev = (prev + [(tok.type, text)])[-2:]
    return problems


def test_the_checker_catches_the_3_5_syntax_errors():
    bad = [
        "def f(\n    a,\n    *args,\n):\n    pass\n",
        "def f(a, **kwargs,):\n    pass\n",
        "def f(a, *, key=1,):\n    pass\n",
        "def f(a, *args, key=1,):\n    pass\n",
        "class C:\n    def m(self, *args: int,) -> None:\n        pass\n",
        "g = lambda *a,: a\n",
        "f(\n    1,\n    *rest,\n)\n",
        "f(x, **options,)\n",
        "obj.method(a)(*args,)\n",
        "class C(Base, *mixins,):\n    pass\n",
        "x = [f(*args,) for f in fs]\n",
    ]
    for snippet in bad:
        found = trailing_comma_after_star(snippet, "bad.py")
        assert len(found) == 1, (snippet, found)
        assert found[0].startswith("bad.py:"), found
    assert trailing_comma_after_star(bad[0], "bad.py")[0].startswith("bad.py:4:")


def test_the_checker_accepts_what_python_3_5_accepts():
    good = [
        "def f(a, *args):\n    pass\n",
        "def f(\n    a,\n    b=1,\n):\n    pass\n",
        "def f(a, *args, **kwargs):\n    pass\n",
        "f(a, b,)\n",
        "f(*args, key=1,)\n",
        "f(a * b,)\n",
        "f(a, b ** 2,)\n",
        "x = (a, *b)\n",
        "x = [*a, *b,]\n",
        "x = {**a, **b,}\n",
        "print(*(1, 2))\n",
        "if (a * b,):\n    pass\n",
        "g = lambda a, b=1,: a\n",
        "h = lambda *a: a\n",
        "def f(a=(1, *b)):\n    return {'k': (x, *y,)}\n",
    ]
    for snippet in good:
        assert trailing_comma_after_star(snippet, "good.py") == [], snippet


def test_no_brick_side_module_has_a_trailing_comma_after_a_star():
    root = repo_root()
    problems = []
    for rel in BRICK_MODULES:
        with open(os.path.join(root, rel), encoding="utf-8") as fh:
            problems.extend(trailing_comma_after_star(fh.read(), rel))
    assert problems == [], "\n".join(problems)


def _pyproject():
    with open(os.path.join(repo_root(), "pyproject.toml"), "rb") as fh:
        return tomllib.load(fh)


def _module_name(rel):
    name = rel[: -len(".py")].replace("/", ".")
    return name[: -len(".__init__")] if name.endswith(".__init__") else name


def test_the_per_file_sections_of_pyproject_name_exactly_the_brick_side_modules():
    tool = _pyproject()["tool"]
    expected = set(BRICK_MODULES)
    assert len(expected) == len(BRICK_MODULES), "BRICK_MODULES lists a module twice"
    targets = tool["ruff"]["per-file-target-version"]
    assert set(targets) == expected, (
        "[tool.ruff.per-file-target-version]: missing %s, not brick-side %s"
        % (sorted(expected - set(targets)), sorted(set(targets) - expected))
    )
    assert set(targets.values()) == {"py37"}
    ignores = tool["ruff"]["lint"]["per-file-ignores"]
    assert set(ignores) == expected, (
        "[tool.ruff.lint.per-file-ignores]: missing %s, not brick-side %s"
        % (sorted(expected - set(ignores)), sorted(set(ignores) - expected))
    )
    assert len({tuple(sorted(v)) for v in ignores.values()}) == 1, "one ignore list for all"
    brick_overrides = [
        o for o in tool["mypy"]["overrides"] if "var-annotated" in o.get("disable_error_code", [])
    ]
    assert len(brick_overrides) == 1
    assert set(brick_overrides[0]["module"]) == {_module_name(rel) for rel in BRICK_MODULES}
