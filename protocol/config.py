"""Typed, frozen, layered configuration: defaults -> file -> ``--set key=value``.

Every process (router, coordinator, agent, gateway, tools) describes its settings as
a :class:`Schema` of :class:`Field` objects.  :func:`load` builds one immutable
config object from, in order of increasing precedence:

1. the field defaults,
2. a TOML or JSON file (flat ``key = value`` pairs),
3. a mapping of flags already parsed by the CLI,
4. ``--set key=value`` strings.

Unknown keys, ill-typed values and out-of-range values raise
:class:`~protocol.errors.ConfigError` naming the key.

Brick-side module: Python 3.5 compatible, standard library only (TOML files need
``tomllib``/``tomli`` and therefore a host; JSON files work everywhere).
"""

import collections
import json
import math

from protocol.errors import ConfigError

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")

FLOAT = "float"
INT = "int"
BOOL = "bool"
STR = "str"
FLOATS = "floats"  # list of floats
STRS = "strs"  # list of strings

_KINDS = (FLOAT, INT, BOOL, STR, FLOATS, STRS)


class Field(object):
    """One configuration key.

    ``kind`` is one of ``float``, ``int``, ``bool``, ``str``, ``floats`` (list of
    floats) or ``strs`` (list of strings).  ``minimum``/``maximum`` bound numbers
    (and every element of ``floats``); ``choices`` restricts strings; ``length``
    fixes the length of a list; ``check`` is an optional callable returning an error
    text (or None) for values that need a custom rule.  ``doc`` says what the key
    means, with its unit.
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
    ):
        if kind not in _KINDS:
            raise ValueError("field %r: unknown kind %r" % (name, kind))
        self.name = name
        self.kind = kind
        self.doc = doc
        self.minimum = minimum
        self.maximum = maximum
        self.choices = tuple(choices) if choices is not None else None
        self.length = length
        self.check = check
        self.nullable = nullable
        self.default = None if default is None else self.coerce(default)

    # -- value handling -------------------------------------------------------
    def _fail(self, text):
        raise ConfigError("config key %r: %s" % (self.name, text))

    def _number(self, value, integer):
        if isinstance(value, bool):
            self._fail("expected a number, got a boolean")
        if isinstance(value, str):
            try:
                value = int(value, 0) if integer else float(value)
            except ValueError:
                self._fail("expected %s, got %r" % ("an integer" if integer else "a number", value))
        if integer:
            if not isinstance(value, int):
                if isinstance(value, float) and value.is_integer():
                    value = int(value)
                else:
                    self._fail("expected an integer, got %r" % (value,))
        else:
            if not isinstance(value, (int, float)):
                self._fail("expected a number, got %r" % (value,))
            try:
                value = float(value)
            except OverflowError:
                self._fail("number out of range: %r" % (value,))
            if not math.isfinite(value):
                self._fail("expected a finite number, got %r" % (value,))
        if self.minimum is not None and value < self.minimum:
            self._fail("%r is below the minimum %r" % (value, self.minimum))
        if self.maximum is not None and value > self.maximum:
            self._fail("%r is above the maximum %r" % (value, self.maximum))
        return value

    def coerce(self, value):
        """Return ``value`` converted to this field's kind, or raise ConfigError."""
        if value is None:
            if self.nullable:
                return None
            self._fail("a value is required")
        kind = self.kind
        if kind == FLOAT:
            out = self._number(value, False)
        elif kind == INT:
            out = self._number(value, True)
        elif kind == BOOL:
            if isinstance(value, bool):
                out = value
            elif isinstance(value, str) and value.strip().lower() in _TRUE:
                out = True
            elif isinstance(value, str) and value.strip().lower() in _FALSE:
                out = False
            else:
                self._fail("expected true or false, got %r" % (value,))
        elif kind == STR:
            if not isinstance(value, str):
                self._fail("expected a string, got %r" % (value,))
            out = value
            if self.choices is not None and out not in self.choices:
                self._fail("%r is not one of %s" % (out, ", ".join(self.choices)))
        else:
            if isinstance(value, str):
                text = value.strip().strip("[]")
                value = [p.strip() for p in text.split(",")] if text else []
            if not isinstance(value, (list, tuple)):
                self._fail("expected a list, got %r" % (value,))
            if kind == FLOATS:
                out = tuple(self._number(v, False) for v in value)
            else:
                for v in value:
                    if not isinstance(v, str):
                        self._fail("expected a list of strings, got %r" % (v,))
                out = tuple(value)
            if self.length is not None and len(out) != self.length:
                self._fail("expected %d values, got %d" % (self.length, len(out)))
        if self.check is not None:
            problem = self.check(out)
            if problem:
                self._fail(problem)
        return out

    def describe(self):
        """One line for ``--help`` texts: the doc, the default and the bounds."""
        extra = []
        if self.choices:
            extra.append("one of: " + ", ".join(self.choices))
        if self.minimum is not None:
            extra.append("min %g" % self.minimum)
        if self.maximum is not None:
            extra.append("max %g" % self.maximum)
        default = self.default
        if isinstance(default, tuple):
            default = ",".join(str(v) for v in default)
        text = "%s (default: %s" % (self.doc, default)
        if extra:
            text += "; " + "; ".join(extra)
        return text + ")"


class Schema(object):
    """An ordered set of :class:`Field` objects and the frozen type built from them."""

    def __init__(self, name, fields):
        self.name = name
        self.fields = collections.OrderedDict()
        for f in fields:
            if f.name in self.fields:
                raise ValueError("duplicate config field %r" % f.name)
            self.fields[f.name] = f
        self.type = collections.namedtuple(name, list(self.fields))
        self.type.schema = self

    def defaults(self):
        """Return the config made of every field's default."""
        return self.type(**dict((n, f.default) for n, f in self.fields.items()))

    def field(self, key):
        """Return the field named ``key`` or raise ConfigError for an unknown key."""
        try:
            return self.fields[key]
        except KeyError:
            raise ConfigError(
                "unknown config key %r for %s (known: %s)"
                % (key, self.name, ", ".join(self.fields))
            ) from None

    def update(self, config, mapping):
        """Return a copy of ``config`` with the keys of ``mapping`` replaced (validated)."""
        changes = {}
        for key, value in mapping.items():
            changes[key] = self.field(key).coerce(value)
        return config._replace(**changes)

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


def read_file(path):
    """Read a flat TOML (``.toml``) or JSON (anything else) config file into a dict."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise ConfigError("cannot read config file %r: %s" % (path, exc)) from exc
    if str(path).endswith(".toml"):
        try:
            import tomllib as toml  # novermin  (host only; guarded)
        except ImportError:  # Python < 3.11
            try:
                import tomli as toml
            except ImportError as exc:
                raise ConfigError(
                    "TOML config files need Python >= 3.11 or tomli; "
                    "use a JSON file on this machine"
                ) from exc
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
        if isinstance(value, dict):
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
        config = schema.update(config, read_file(path))
    if flags:
        config = schema.update(config, dict((k, v) for k, v in flags.items() if v is not None))
    if overrides:
        config = schema.update(config, parse_overrides(overrides))
    return config
