"""Typed, frozen, layered configuration: defaults -> file -> ``--set key=value``.

The one declarative parameter layer of the project.  Every parameter - a process's
config key, a scenario key, a plant parameter, a controller gain - is declared once as a
:class:`Field` (name, kind, default, one-line doc, SI unit, bounds); a :class:`Schema`
groups the fields of one table.  The declaration drives

* validation: :meth:`Field.coerce` (one value), :meth:`Schema.parse` (a whole table:
  unknown keys, missing required keys, defaults) and :func:`load` (a process's layered
  config); every error is a :class:`~protocol.errors.ConfigError` naming the key, and its
  table when there is one (``[plant].mass_kg must be > 0, got -1.0``);
* ``--help``: :meth:`Field.describe` and :meth:`Schema.help_lines`;
* the parameter tables of the docs (``protocol/paramdoc.py``, host side).

:func:`load` builds one immutable process config from, in order of increasing precedence:

1. the field defaults,
2. a TOML or JSON file (flat ``key = value`` pairs),
3. a mapping of flags already parsed by the CLI,
4. ``--set key=value`` strings.

Brick-side module: Python 3.5 compatible, standard library only (TOML files need
``tomllib``/``tomli`` and therefore a host; JSON files work everywhere).
"""

import collections
import json
import math
import numbers
import sys
from collections.abc import Mapping

from protocol.errors import ConfigError

#: False when run (the brick imports no ``typing``); mypy takes any name ``TYPE_CHECKING``
#: as true and reads the names imported under it in ``# type:`` comments (ruff does not
#: read those comments, hence its F401).
TYPE_CHECKING = False
if TYPE_CHECKING:
    from typing import Any, Callable  # noqa: F401

#: ``collections.namedtuple`` for :class:`Schema`, whose namedtuple types are made at run time
#: from the field names: their fields are not known statically, so the type is Any to mypy
#: (a direct call would be checked as a static NamedTuple declaration, which needs literals)
_namedtuple = collections.namedtuple  # type: Callable[..., Any]

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")

FLOAT = "float"
INT = "int"
BOOL = "bool"
STR = "str"
FLOATS = "floats"  # list of floats
INTS = "ints"  # list of integers
STRS = "strs"  # list of strings
TABLE = "table"  # a nested table (a mapping), validated by its own schema
TABLES = "tables"  # an array of tables (a list of mappings)
POINTS = "points"  # a list of [x, y] pairs of floats

_KINDS = (FLOAT, INT, BOOL, STR, FLOATS, INTS, STRS, TABLE, TABLES, POINTS)
_LISTS = (FLOATS, INTS, STRS, TABLES, POINTS)

#: the kind as shown in ``--help`` and the doc tables
KIND_NAMES = {
    FLOAT: "float",
    INT: "int",
    BOOL: "bool",
    STR: "string",
    FLOATS: "list of floats",
    INTS: "list of ints",
    STRS: "list of strings",
    TABLE: "table",
    TABLES: "array of tables",
    POINTS: "list of [x, y] points",
}


def _show_number(value):
    """A bound or a default as text: integers without ``.0``, floats in shortest form."""
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return "%d" % value
    return repr(value)


def _values(n):
    """``"1 value"``, ``"3 values"``."""
    return "%d value%s" % (n, "" if n == 1 else "s")


def _is_mapping(value):
    return isinstance(value, Mapping)


def _is_sequence(value):
    """An ordered collection that is not text or a table (a list, tuple, numpy array...)."""
    if isinstance(value, (str, bytes, bytearray)) or _is_mapping(value):
        return False
    return hasattr(value, "__len__") and hasattr(value, "__getitem__")


class Field(object):
    """One declared parameter.

    ``name`` the key; ``kind`` one of :data:`FLOAT`, :data:`INT`, :data:`BOOL`,
    :data:`STR`, :data:`FLOATS`, :data:`INTS`, :data:`STRS` (lists), :data:`POINTS` (a list
    of ``[x, y]`` pairs), :data:`TABLE` or :data:`TABLES` (nested tables, passed through:
    their own schema validates them);
    ``default`` the value when the key is not given (``None`` and not ``nullable``: the
    key is required); ``doc`` one line saying what it means (no unit: that is ``unit``).

    Keyword arguments:

    * ``unit`` - the SI unit as text (``"m"``, ``"rad/s"``, ``"1/s"``, ``"kg m^2"``;
      ``""`` dimensionless), shown in ``--help`` and the doc tables.
    * ``minimum``/``maximum`` - inclusive bounds; ``greater_than``/``less_than`` -
      strict bounds.  They bound numbers and every element of a list of numbers.
    * ``choices`` - the allowed strings (of a string or of every element of ``strs``); on
      a number, named values accepted besides numbers (``"path"`` for a heading).
    * ``length`` - the exact length of a list (None: any); ``min_length``/``max_length``
      bound a list's length.
    * ``check`` - a callable returning an error text (or None) for a rule the bounds do
      not express; called with the converted value.
    * ``nullable`` - None is a valid value (and then the default may be None).
    """

    __slots__ = (
        "name",
        "kind",
        "default",
        "doc",
        "minimum",
        "maximum",
        "choices",
        "length",
        "check",
        "nullable",
        "unit",
        "greater_than",
        "less_than",
        "min_length",
        "max_length",
    )

    def __init__(
        self,
        name,
        kind,
        default,
        doc,
        minimum=None,
        maximum=None,
        choices=None,
        length=None,
        check=None,
        nullable=False,
        unit="",
        greater_than=None,
        less_than=None,
        min_length=None,
        max_length=None,
    ):
        if kind not in _KINDS:
            raise ValueError("field %r: unknown kind %r" % (name, kind))
        if not isinstance(unit, str):
            raise ValueError("field %r: unit must be a string, got %r" % (name, unit))
        if length is not None and (min_length is not None or max_length is not None):
            raise ValueError("field %r: give length or min_length/max_length, not both" % name)
        self.name = name
        self.kind = kind
        self.doc = doc
        self.unit = unit
        self.minimum = minimum
        self.maximum = maximum
        self.greater_than = greater_than
        self.less_than = less_than
        self.choices = tuple(choices) if choices is not None else None
        self.length = length
        self.min_length = min_length
        self.max_length = max_length
        self.check = check
        self.nullable = nullable
        self.default = None if default is None else self.coerce(default)

    @property
    def required(self):
        """True if the key has no default (``default=None`` and not ``nullable``)."""
        return self.default is None and not self.nullable

    # -- value handling -------------------------------------------------------
    def _label(self, label):
        return "config key %r" % (self.name,) if label is None else label

    def _number(self, value, integer, label, strict):
        raw = value
        if isinstance(value, bool):
            raise ConfigError("%s must be %s, got %r" % (label, self._expected(integer), raw))
        if isinstance(value, str) and not strict:
            try:
                value = int(value, 0) if integer else float(value)
            except ValueError:
                raise ConfigError(
                    "%s must be %s, got %r" % (label, self._expected(integer), raw)
                ) from None
        if integer:
            if not isinstance(value, numbers.Integral):
                if isinstance(value, float) and value.is_integer() and not strict:
                    value = int(value)
                else:
                    raise ConfigError(
                        "%s must be %s, got %r" % (label, self._expected(integer), raw)
                    )
            value = int(value)
        else:
            if not isinstance(value, numbers.Real):
                raise ConfigError("%s must be %s, got %r" % (label, self._expected(integer), raw))
            try:
                value = float(value)
            except OverflowError:
                raise ConfigError("%s is out of range: %r" % (label, raw)) from None
            if not math.isfinite(value):
                raise ConfigError("%s must be finite, got %r" % (label, raw))
        problem = self._bound_problem(value)
        if problem:
            raise ConfigError("%s must be %s, got %r" % (label, problem, raw))
        return value

    def _expected(self, integer):
        text = "an integer" if integer else "a number"
        if self.choices and self.kind in (FLOAT, INT):
            text += " or " + " or ".join(repr(c) for c in self.choices)
        return text

    def _bound_problem(self, value):
        if self.greater_than is not None and not value > self.greater_than:
            return "> %s" % _show_number(self.greater_than)
        if self.minimum is not None and value < self.minimum:
            return ">= %s" % _show_number(self.minimum)
        if self.less_than is not None and not value < self.less_than:
            return "< %s" % _show_number(self.less_than)
        if self.maximum is not None and value > self.maximum:
            return "<= %s" % _show_number(self.maximum)
        return None

    def _string(self, value, label):
        if not isinstance(value, str):
            raise ConfigError("%s must be a string, got %r" % (label, value))
        if self.choices is not None and value not in self.choices:
            raise ConfigError(
                "%s must be one of %s, got %r" % (label, ", ".join(self.choices), value)
            )
        return value

    def _list(self, value, label, strict):
        kind = self.kind
        if isinstance(value, str) and not strict and kind != TABLES:
            text = value.strip().strip("[]")
            value = [p.strip() for p in text.split(",")] if text else []
        if not isinstance(value, (list, tuple)):
            if not _is_sequence(value):
                raise ConfigError("%s must be a list, got %r" % (label, value))
            value = list(value)  # another sequence (a numpy array, a range)
        n = len(value)
        if self.length is not None and n != self.length:
            raise ConfigError("%s must have %s, got %d" % (label, _values(self.length), n))
        if self.min_length is not None and n < self.min_length:
            raise ConfigError(
                "%s must have at least %s, got %d" % (label, _values(self.min_length), n)
            )
        if self.max_length is not None and n > self.max_length:
            raise ConfigError(
                "%s must have at most %s, got %d" % (label, _values(self.max_length), n)
            )
        items = []
        for i, v in enumerate(value):
            where = "%s[%d]" % (label, i)
            if kind == FLOATS:
                items.append(self._number(v, False, where, strict))
            elif kind == INTS:
                items.append(self._number(v, True, where, strict))
            elif kind == STRS:
                items.append(self._string(v, where))
            elif kind == POINTS:
                if not isinstance(v, (list, tuple)) or len(v) != 2:
                    raise ConfigError("%s must be an [x, y] pair, got %r" % (where, v))
                items.append(
                    (
                        self._number(v[0], False, where + "[0]", strict),
                        self._number(v[1], False, where + "[1]", strict),
                    )
                )
            else:
                if not _is_mapping(v):
                    raise ConfigError("%s must be a table, got %r" % (where, v))
                items.append(v)
        return tuple(items)

    def coerce(self, value, label=None, strict=False):
        """Return ``value`` converted to this field's kind, or raise ConfigError.

        ``label`` names the key in error texts (default ``config key 'name'``; a table's
        parser passes ``where.name``).  ``strict``: the value comes typed (TOML, a
        Python call), so strings are not converted to numbers, booleans or lists and an
        integer key takes no float; otherwise (``--set``, JSON, flags) they are.
        Returns a float, int, bool, str, tuple (lists) or the mapping (tables).
        """
        label = self._label(label)
        if value is None:
            if self.nullable:
                return None
            raise ConfigError("%s needs a value" % (label,))
        kind = self.kind
        if self.choices is not None and kind in (FLOAT, INT) and isinstance(value, str):
            if value in self.choices:  # a named value of a number ("path" for a heading)
                return self._checked(value, label)
        if kind == FLOAT:
            out = self._number(value, False, label, strict)
        elif kind == INT:
            out = self._number(value, True, label, strict)
        elif kind == BOOL:
            if isinstance(value, bool):
                out = value
            elif not strict and isinstance(value, str) and value.strip().lower() in _TRUE:
                out = True
            elif not strict and isinstance(value, str) and value.strip().lower() in _FALSE:
                out = False
            else:
                raise ConfigError("%s must be true or false, got %r" % (label, value))
        elif kind == STR:
            out = self._string(value, label)
        elif kind == TABLE:
            if not _is_mapping(value):
                raise ConfigError("%s must be a table, got %r" % (label, value))
            out = value
        else:
            out = self._list(value, label, strict)
        return self._checked(out, label)

    def _checked(self, out, label):
        if self.check is not None:
            problem = self.check(out)
            if problem:
                raise ConfigError("%s: %s" % (label, problem))
        return out

    # -- documentation ----------------------------------------------------------
    def kind_text(self):
        """The kind as text, with a list's length: ``float``, ``list of 3 floats``."""
        text = KIND_NAMES[self.kind]
        if self.kind in _LISTS and self.length is not None:
            text = "list of %d %s" % (self.length, text.split(" of ", 1)[1])
        if self.kind in (FLOAT, INT) and self.choices:
            text += " or " + " or ".join('"%s"' % c for c in self.choices)
        return text

    def bounds_text(self):
        """The bounds, choices and length rules as one short text ('' if none).

        ``(0, 0.5]``-style intervals when both ends are bounded, ``> 0`` / ``>= 0`` /
        ``<= 1`` for one end, ``one of: a, b``, ``at least 1 values``.
        """
        parts = []
        lo = hi = None
        if self.greater_than is not None:
            lo = "(" + _show_number(self.greater_than)
        elif self.minimum is not None:
            lo = "[" + _show_number(self.minimum)
        if self.less_than is not None:
            hi = _show_number(self.less_than) + ")"
        elif self.maximum is not None:
            hi = _show_number(self.maximum) + "]"
        if lo and hi:
            parts.append("%s, %s" % (lo, hi))
        elif lo:
            parts.append(("> " if lo[0] == "(" else ">= ") + lo[1:])
        elif hi:
            parts.append(("< " if hi[-1] == ")" else "<= ") + hi[:-1])
        if self.choices and self.kind not in (FLOAT, INT):  # a number's names are in its kind
            parts.append("one of: " + ", ".join(self.choices))
        if self.min_length is not None and self.max_length is not None:
            parts.append("%d to %s" % (self.min_length, _values(self.max_length)))
        elif self.min_length is not None:
            parts.append("at least " + _values(self.min_length))
        elif self.max_length is not None:
            parts.append("at most " + _values(self.max_length))
        if self.nullable:
            parts.append("may be unset")
        return "; ".join(parts)

    def default_text(self):
        """The default as text: ``0.028``, ``0,0,0`` for lists, ``required``, ``unset``."""
        default = self.default
        if default is None:
            return "unset" if self.nullable else "required"
        if isinstance(default, tuple):
            return ",".join(str(v) for v in default)
        if isinstance(default, bool):
            return "true" if default else "false"
        if self.kind == TABLE:
            return "{}" if not default else str(dict(default))
        return str(default)

    def describe(self):
        """One line for ``--help`` texts: the doc, the unit, the default and the bounds."""
        text = self.doc
        if self.unit:
            text += " [%s]" % self.unit
        default = self.default
        if isinstance(default, tuple):
            default = ",".join(str(v) for v in default)
        text += " (default: %s" % (default,)
        bounds = self.bounds_text()
        if bounds:
            text += "; " + bounds
        return text + ")"


class Schema(object):
    """An ordered set of :class:`Field` objects and the frozen type built from them.

    ``name`` names the namedtuple type (``schema.type``, whose ``schema`` attribute points
    back here); ``where`` the table the fields live in (``"[plant]"``), used by
    :meth:`parse` when no other is given; ``check`` an optional callable taking the parsed
    config and returning an error text (or None) for rules across fields; ``title`` how
    messages about the table itself (unknown or missing keys) name it when there is no
    ``where`` (e.g. ``"the scenario"`` for a file's top level, whose keys are named bare).
    """

    def __init__(self, name, fields, where=None, check=None, title=None):
        self.name = name
        self.where = where
        self.check = check
        self.title = title
        self.fields = collections.OrderedDict()
        for f in fields:
            if f.name in self.fields:
                raise ValueError("duplicate config field %r" % f.name)
            self.fields[f.name] = f
        self.type = _namedtuple(name, list(self.fields))
        self.type.schema = self

    def keys(self):
        """The field names, in declaration order (a tuple)."""
        return tuple(self.fields)

    def extend(self, name, fields, where=None, check=None):
        """A new schema with this one's fields followed by ``fields``."""
        return Schema(name, list(self.fields.values()) + list(fields), where, check)

    def select(self, name, keys, where=None):
        """A new schema with only the fields named in ``keys`` (in this schema's order)."""
        keys = set(keys)
        unknown = keys.difference(self.fields)
        if unknown:
            raise ValueError("no fields %s in %s" % (", ".join(sorted(unknown)), self.name))
        return Schema(name, [f for n, f in self.fields.items() if n in keys], where)

    def defaults(self):
        """Return the config made of every field's default."""
        return self.type(**dict((n, f.default) for n, f in self.fields.items()))

    def field(self, key, where=None):
        """Return the field named ``key`` or raise ConfigError for an unknown key."""
        try:
            return self.fields[key]
        except KeyError:
            if where is None:
                where = self.where
            raise ConfigError(
                "unknown key %r in %s (known: %s)"
                % (key, where or self.title or self.name, ", ".join(self.fields))
            ) from None

    def update(self, config, mapping):
        """Return a copy of ``config`` with the keys of ``mapping`` replaced (validated).

        Values may be strings (``--set``, flags): they are converted; errors name the key as
        ``config key 'name'``.
        """
        changes = {}
        for key, value in mapping.items():
            changes[key] = self.field(key).coerce(value)
        return config._replace(**changes)

    def parse(self, mapping, where=None, strict=True, defaults=None):
        """Validate a whole table ``mapping``; return the frozen ``schema.type`` instance.

        Unknown keys raise ``ConfigError("unknown key 'foo' in [plant] (known: ...)")``; a
        missing required key ``"[plant] needs the key 'x'"``; a bad value names
        ``where.key`` (``robots[1].mass_kg must be > 0, got -1.0``).  Missing keys take
        ``defaults[key]`` if given, else the field default.  ``where`` (default: the
        schema's ``where``) names the table; without one the key alone is named.
        ``strict`` (default): values come typed (TOML), strings are not converted.
        """
        if where is None:
            where = self.where
        table = where or self.title or self.name
        if not _is_mapping(mapping):
            raise ConfigError("%s must be a table, got %r" % (table, mapping))
        for key in mapping:
            if key not in self.fields:
                self.field(key, where)
        values = {}
        for name, f in self.fields.items():
            label = "%s.%s" % (where, name) if where else name
            if name in mapping:
                values[name] = f.coerce(mapping[name], label, strict)
            elif defaults is not None and name in defaults:
                values[name] = f.coerce(defaults[name], label, strict)
            elif f.required:
                raise ConfigError("%s needs the key %r" % (table, name))
            else:
                values[name] = f.default
        config = self.type(**values)
        if self.check is not None:
            problem = self.check(config)
            if problem:
                raise ConfigError("%s: %s" % (where, problem) if where else problem)
        return config

    def help_lines(self):
        """One ``key: description`` line per field, for ``--help`` epilogues."""
        return ["  %s: %s" % (n, f.describe()) for n, f in self.fields.items()]


def parse_overrides(pairs):
    """Turn ``["key=value", ...]`` into an ordered mapping (raises ConfigError)."""
    out = collections.OrderedDict()
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError("--set expects key=value, got %r" % (pair,))
        out[key] = value.strip()
    return out


def _toml():
    """The TOML reader of this Python (``tomllib``, else ``tomli``), or None (the brick)."""
    if sys.version_info >= (3, 11):
        import tomllib  # novermin  (host only; guarded)

        return tomllib
    try:  # Python < 3.11: tomli where installed (a host), none on the brick
        import tomli
    except ImportError:
        return None
    return tomli


def parse_value(text):
    """A ``--set`` value as a typed value: a TOML value (``0.5``, ``[1, 2]``, ``true``,
    ``"x"``; JSON where there is no TOML reader), else the text itself (``pd``, ``path``).

    Used where a dotted ``--set table.key=value`` feeds a table validated strictly (a
    scenario, a controller's gains), so ``controller.kp=[1, 1, 1, 1]`` gives a list.
    """
    toml = _toml()
    if toml is not None:
        try:
            return toml.loads("v = " + text)["v"]
        except ValueError:  # TOMLDecodeError
            return text
    try:
        return json.loads(text)
    except ValueError:
        return text


def read_file(path, tables=()):
    """Read a flat TOML (``.toml``) or JSON (anything else) config file into a dict.

    Only the keys named in ``tables`` (a schema's :data:`TABLE` fields, e.g. the
    coordinator's ``controller_gains``) may hold a table; any other nested table raises
    ConfigError.
    """
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise ConfigError("cannot read config file %r: %s" % (path, exc)) from exc
    if str(path).endswith(".toml"):
        toml = _toml()
        if toml is None:
            raise ConfigError(
                "TOML config files need Python >= 3.11 or tomli; use a JSON file on this machine"
            )
        try:
            mapping = toml.loads(data.decode("utf-8"))
        except (ValueError, UnicodeDecodeError) as exc:
            raise ConfigError("config file %r is not valid TOML: %s" % (path, exc)) from exc
    else:
        try:
            mapping = json.loads(data.decode("utf-8"))
        except (ValueError, UnicodeDecodeError) as exc:
            raise ConfigError("config file %r is not valid JSON: %s" % (path, exc)) from exc
    if not isinstance(mapping, dict):
        raise ConfigError("config file %r must hold a table of keys" % (path,))
    for key, value in mapping.items():
        if isinstance(value, dict) and key not in tables:
            raise ConfigError(
                "config key %r: nested tables are not supported; use flat keys" % (key,)
            )
    return mapping


def load(schema, flags=None, path=None, overrides=None, defaults=None):
    """Build the frozen config: defaults -> file at ``path`` -> ``flags`` -> ``overrides``.

    ``flags`` is a mapping of keys already given on the command line (None values are
    skipped, so argparse defaults of None mean "not given"); ``overrides`` is a list of
    ``key=value`` strings; ``defaults`` a mapping that replaces some schema defaults (a
    program's own defaults, e.g. the brick's 50 Hz loop; still below the file).  Returns an
    instance of ``schema.type``.
    """
    config = schema.defaults()
    if defaults:
        config = schema.update(config, defaults)
    if path:
        tables = [n for n, f in schema.fields.items() if f.kind == TABLE]
        config = schema.update(config, read_file(path, tables))
    if flags:
        config = schema.update(config, dict((k, v) for k, v in flags.items() if v is not None))
    if overrides:
        config = schema.update(config, parse_overrides(overrides))
    return config
