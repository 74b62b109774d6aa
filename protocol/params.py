"""Declared dataclasses: a frozen dataclass whose fields are :class:`protocol.config.Field`s.

Host-side value objects (plant and body parameters, references, disturbances) declare each
parameter once, as a dataclass field carrying its rules::

    @declared(where="[plant]")
    @dataclass(frozen=True)
    class Body:
        mass_kg: float = param(0.5, "total mass", unit="kg", greater_than=0.0)

        def __post_init__(self) -> None:
            validate(self)

:func:`param` is ``dataclasses.field`` plus the rules of a :class:`~protocol.config.Field`
(kind, doc, unit, bounds, ...); :func:`declared` collects the fields of the class - its
bases' included, so a subclass extends its base's declaration - into ``cls.SCHEMA``, a
:class:`~protocol.config.Schema` that drives validation (:func:`validate`,
:meth:`Schema.parse`), ``--help`` and the doc tables (``protocol/paramdoc.py``).  The class
keeps plain attributes, so code that reads them in a hot loop pays nothing.

Host-side module (dataclasses): the brick-side declarations use :class:`Schema` directly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from protocol.config import FLOAT, Field, Schema
from protocol.errors import ConfigError

__all__ = ["declared", "param", "parse", "validate"]

_KEY = "clusterspace.param"

T = TypeVar("T")


def param(
    default: Any = dataclasses.MISSING, doc: str = "", kind: str = FLOAT, **rules: Any
) -> Any:
    """A dataclass field declared as a parameter.

    ``default`` (omitted: required), ``doc`` (one line, no unit), ``kind`` (default
    ``float``) and ``rules``: the keyword arguments of :class:`~protocol.config.Field`
    (``unit``, ``minimum``, ``greater_than``, ``length``, ``choices``, ``nullable``, ...).
    Returns what ``dataclasses.field`` returns (typed ``Any`` so annotations stay honest).
    """
    if not doc:
        raise ValueError("param: every parameter needs a one-line doc")
    meta = {_KEY: (kind, doc, rules)}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def declared(
    where: str | None = None, check: Callable[[Any], str | None] | None = None
) -> Callable[[type[T]], type[T]]:
    """Class decorator (above ``@dataclass``): attach ``cls.SCHEMA`` built from its params.

    ``where`` names the table the parameters live in (for :meth:`Schema.parse` errors);
    ``check`` takes an instance and returns an error text or None (rules across fields;
    :func:`validate` applies it).  Fields not made with :func:`param` are not parameters.
    """

    def wrap(cls: type[T]) -> type[T]:
        fields = []
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            if _KEY not in f.metadata:
                continue
            kind, doc, rules = f.metadata[_KEY]
            default = None if f.default is dataclasses.MISSING else f.default
            fields.append(Field(f.name, kind, default, doc, **rules))
        cls.SCHEMA = Schema(cls.__name__, fields, where=where, check=check)  # type: ignore[attr-defined]
        return cls

    return wrap


def validate(obj: Any) -> None:
    """Validate and normalise every declared field of ``obj`` in place (``__post_init__``).

    Each value goes through its Field (typed: no string conversion), then the class's
    ``check``; a ConfigError names the field (``mass_kg must be > 0, got -1``).
    """
    schema = type(obj).SCHEMA
    for name, f in schema.fields.items():
        value = f.coerce(getattr(obj, name), label=name, strict=True)
        object.__setattr__(obj, name, value)
    if schema.check is not None:
        problem = schema.check(obj)
        if problem:
            raise ConfigError(problem)


def parse(cls: type[T], mapping: Mapping[str, Any], where: str | None = None) -> T:
    """An instance of the declared class ``cls`` from a table (TOML values).

    Unknown keys, missing required keys and bad values raise ConfigError naming ``where.key``
    (``where`` defaults to the class's table).  Returns ``cls(**validated)``.
    """
    schema: Schema = cls.SCHEMA  # type: ignore[attr-defined]
    if where is None:
        where = schema.where
    values = schema.parse(mapping, where)
    given = {k: getattr(values, k) for k in schema.fields if k in mapping}
    try:
        return cls(**given)
    except ConfigError as exc:  # the class's own cross-field rules: name the table
        if where:
            raise ConfigError("%s: %s" % (where, exc)) from exc
        raise
