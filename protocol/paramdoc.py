"""Markdown parameter tables generated from :class:`protocol.config.Schema` declarations.

:func:`markdown_table` renders one schema as a table (name | type | default | unit |
bounds | description); :func:`rewrite_regions` replaces the marked regions of a document::

    <!-- params:plant -->
    ...generated, do not edit...
    <!-- /params:plant -->

with freshly generated tables, so the docs cannot drift from the declarations.  Which
schema fills which region of ``docs/scenarios.md`` is decided in ``sim/paramdocs.py``
(``python -m sim.paramdocs --write docs/scenarios.md``).

Host-side module (the brick never renders docs); standard library only.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping

from protocol.config import Schema
from protocol.errors import ConfigError

__all__ = ["REGION", "markdown_table", "region_names", "rewrite_regions"]

#: a marked region: ``<!-- params:NAME -->`` ... ``<!-- /params:NAME -->``
REGION = re.compile(
    r"(?P<open><!-- params:(?P<name>[A-Za-z0-9_.-]+) -->\n)(?P<body>.*?)"
    r"(?P<close><!-- /params:(?P=name) -->)",
    re.S,
)

_HEADER = (
    "| key | type | default | unit | bounds | description |\n"
    "|-----|------|---------|------|--------|-------------|\n"
)


def _cell(text: str) -> str:
    """``text`` safe inside a Markdown table cell (pipes escaped, one line)."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _value_text(value: object) -> str:
    """A default as it would be written in TOML: ``0.5``, ``[0.0, 0.1]``, ``"hold"``, ``true``.

    Floats whose shortest form is long (``3 * pi / 180``) are shown to 6 significant digits.
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = repr(value)
        return text if len(text) <= 10 else "%.6g" % value
    if isinstance(value, str):
        return '"%s"' % value
    if isinstance(value, (tuple, list)):
        return "[%s]" % ", ".join(_value_text(v) for v in value)
    if isinstance(value, Mapping):
        return "{%s}" % ", ".join("%s = %s" % (k, _value_text(v)) for k, v in value.items())
    return str(value)


def markdown_table(schema: Schema, skip: tuple[str, ...] = ()) -> str:
    """The schema's fields as a Markdown table (ends with a newline).

    One row per field, in declaration order, except those named in ``skip``: the key, the
    kind (``list of 3 floats``), the default (``required``/``unset`` if none), the SI unit,
    the bounds (``> 0``, ``[0, 0.5]``, ``one of: a, b``) and the one-line doc.
    """
    rows = [_HEADER]
    for name, f in schema.fields.items():
        if name in skip:
            continue
        if f.default is None:
            default = "*%s*" % f.default_text()
        else:
            default = "`%s`" % _value_text(f.default)
        rows.append(
            "| `%s` | %s | %s | %s | %s | %s |\n"
            % (
                name,
                _cell(f.kind_text()),
                _cell(default),
                _cell(f.unit) if f.unit else "-",
                _cell(f.bounds_text()) if f.bounds_text() else "-",
                _cell(f.doc),
            )
        )
    return "".join(rows)


def region_names(text: str) -> list[str]:
    """The names of the marked regions in ``text``, in order."""
    return [m.group("name") for m in REGION.finditer(text)]


def rewrite_regions(text: str, tables: Mapping[str, str | Callable[[], str]]) -> str:
    """``text`` with the body of every marked region replaced by ``tables[name]``.

    ``tables`` maps a region name to its content (a string, or a callable returning it).
    A region whose name is not in ``tables`` raises ConfigError (a typo in the doc must
    not pass silently); names of ``tables`` without a region are ignored (a controller
    with no declared gains yet has no table to show).  Returns the new text.
    """

    def replace(match: re.Match[str]) -> str:
        name = match.group("name")
        if name not in tables:
            raise ConfigError(
                "no parameter table named %r for the region <!-- params:%s --> (known: %s)"
                % (name, name, ", ".join(sorted(tables)))
            )
        body = tables[name]
        if callable(body):
            body = body()
        if body and not body.endswith("\n"):
            body += "\n"
        return match.group("open") + body + match.group("close")

    return REGION.sub(replace, text)
