"""The scenarios shipped with the package (``sim/scenarios/``), found by name.

A shipped scenario's name is its path under ``sim/scenarios/`` without ``.toml``:
``line-pd``, ``thesis/line-bafc-hold``.  They are package data, read through
:mod:`importlib.resources`, so they work from a wheel as from a source checkout.
:func:`resolve` turns what a user typed (``cluster sim run NAME_OR_PATH``) into a file:
an existing file wins, else a shipped name; anything else is a :class:`ConfigError`
that names it and says where to look (``cluster sim list``).
"""

from __future__ import annotations

import atexit
import contextlib
import os
import sys
from importlib import resources
from pathlib import Path

from protocol.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["SUFFIX", "describe", "list_scenarios", "resolve"]

#: file name suffix of a scenario; a name is written without it
SUFFIX = ".toml"
_PACKAGE = "sim"
_FOLDER = "scenarios"
#: the real files of resources that are not on the file system (a zipped package), kept
#: until the interpreter exits
_files = contextlib.ExitStack()
atexit.register(_files.close)


def _root():
    """The ``sim/scenarios`` folder as an :mod:`importlib.resources` Traversable."""
    return resources.files(_PACKAGE).joinpath(_FOLDER)


def _walk(folder, prefix: str = ""):
    """``(name, traversable)`` of every ``*.toml`` under ``folder``, any depth."""
    for entry in folder.iterdir():
        if entry.is_dir():
            yield from _walk(entry, prefix + entry.name + "/")
        elif entry.name.endswith(SUFFIX):
            yield prefix + entry.name[: -len(SUFFIX)], entry


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios, sorted (e.g. ``["line-pd", "thesis/line-bafc-hold",
    ...]``)."""
    return sorted(name for name, _ in _walk(_root()))


def _shipped(name: str):
    """The Traversable of shipped scenario ``name`` (``.toml`` optional), or None."""
    if name.endswith(SUFFIX):
        name = name[: -len(SUFFIX)]
    parts = name.split("/")
    if any(part in ("", ".", "..") for part in parts):
        return None
    entry = _root()
    for part in parts[:-1]:
        entry = entry.joinpath(part)
    entry = entry.joinpath(parts[-1] + SUFFIX)
    return entry if entry.is_file() else None


def resolve(name_or_path: str | os.PathLike) -> str:
    """The file to read for ``name_or_path``: the path itself when it is an existing file,
    else the shipped scenario of that name (``thesis/line-bafc-hold``, ``.toml``
    optional) as a path on the file system.

    Raises ConfigError (one line, naming it and pointing at ``cluster sim list``) when it
    is neither.
    """
    text = os.fspath(name_or_path)
    if os.path.isfile(text):
        return text
    entry = _shipped(text.replace(os.sep, "/"))
    if entry is None:
        raise ConfigError(
            "cannot read scenario %s: no such file, and no shipped scenario of that name "
            "(`cluster sim list` lists them)" % text
        )
    if isinstance(entry, Path):
        return str(entry)
    return str(_files.enter_context(resources.as_file(entry)))


def describe(name: str) -> str:
    """The ``description`` of shipped scenario ``name`` (``""`` when it has none)."""
    entry = _shipped(name)
    if entry is None:
        raise ConfigError("no shipped scenario %r (`cluster sim list` lists them)" % name)
    try:
        data = tomllib.loads(entry.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("shipped scenario %s is not valid TOML: %s" % (name, exc)) from exc
    description = data.get("description", "")
    return description if isinstance(description, str) else ""
