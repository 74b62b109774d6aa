"""The parameter tables of ``docs/scenarios.md``, generated from the declarations.

Every table between ``<!-- params:NAME -->`` and ``<!-- /params:NAME -->`` in the doc is
rendered by :func:`protocol.paramdoc.markdown_table` from the schema that validates those
keys, so the doc cannot drift from the code (``tests/sim/test_paramdocs.py`` checks that
regenerating gives the committed file).  Regenerate after changing a declaration::

    python -m sim.paramdocs --write docs/scenarios.md
    python -m sim.paramdocs --check docs/scenarios.md     # exit 1 if it is out of date

Regions: ``scenario`` (top level), ``cluster``, ``robots``, ``plant``, ``agent``,
``reference.KIND``, ``disturbances``, ``faults`` and ``controller.KIND``.  A controller's
table comes from the gains schema its module declares (a module-level ``GAINS``
:class:`~protocol.config.Schema`); until it declares one the region says so.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import sys
from collections.abc import Callable

from coordinator.formation import SCHEDULE_SCHEMA
from coordinator.reference import reference_schemas
from coordinator.safety import SAFETY
from coordinator.world import ARENA_SCHEMA, CIRCLE_SCHEMA, POLYGON_SCHEMA
from protocol.config import Schema
from protocol.paramdoc import markdown_table, rewrite_regions
from sim.disturbances import Disturbance
from sim.plant import PlantParams
from sim.scenario import (
    AGENT_TABLE_SCHEMA,
    CLUSTER_SCHEMA,
    FAULT_WINDOW_SCHEMA,
    ROBOT_SCHEMA,
    SCENARIO_SCHEMA,
)

__all__ = ["CONTROLLER_MODULES", "controller_schema", "main", "regenerate", "tables"]

#: doc region -> the module under ``coordinator.controllers`` that declares its gains
CONTROLLER_MODULES = {
    "pd": "pd",
    "bafc": "bafc",
    "kinematic": "kinematic",
    "smc": "smc",  # smc, asmc and fasmc share SMCGains
    "mpc": "mpc",
}


def controller_schema(kind: str) -> Schema | None:
    """The gains :class:`Schema` of controller region ``kind``, or None if not declared.

    Looks for a module-level ``GAINS`` (a Schema, or a mapping of kind to Schema) in
    ``coordinator.controllers.<module>``.
    """
    module = importlib.import_module("coordinator.controllers." + CONTROLLER_MODULES[kind])
    gains = getattr(module, "GAINS", None)
    if isinstance(gains, Schema):
        return gains
    if isinstance(gains, dict) and isinstance(gains.get(kind), Schema):
        return gains[kind]
    return None


def _controller_table(kind: str) -> str:
    schema = controller_schema(kind)
    if schema is None:
        return (
            "*The gains of `%s` are not declared as a schema yet: see its gains class in "
            "`coordinator/controllers/%s.py`.*\n" % (kind, CONTROLLER_MODULES[kind])
        )
    return markdown_table(schema)


def _faults_schema() -> Schema:
    from protocol.faults import FAULT_SCHEMA, LINK_SCHEMA

    return FAULT_WINDOW_SCHEMA.extend(
        "FaultWindowKeys",
        [LINK_SCHEMA.fields["direction"]] + list(FAULT_SCHEMA.fields.values()),
    )


def tables() -> dict[str, str | Callable[[], str]]:
    """Region name -> its Markdown table (or a callable rendering it)."""
    out: dict[str, str | Callable[[], str]] = {
        "scenario": markdown_table(SCENARIO_SCHEMA),
        "cluster": markdown_table(CLUSTER_SCHEMA),
        "robots": markdown_table(ROBOT_SCHEMA),
        "plant": markdown_table(PlantParams.SCHEMA),
        "agent": markdown_table(AGENT_TABLE_SCHEMA),
        "disturbances": markdown_table(Disturbance.SCHEMA),
        "faults": markdown_table(_faults_schema()),
        "safety": markdown_table(SAFETY),
        "obstacles.circle": markdown_table(CIRCLE_SCHEMA),
        "obstacles.polygon": markdown_table(POLYGON_SCHEMA),
        "arena": markdown_table(ARENA_SCHEMA),
        "schedule": markdown_table(SCHEDULE_SCHEMA),
    }
    for kind, schema in reference_schemas().items():
        out["reference." + kind] = markdown_table(schema)
    for kind in CONTROLLER_MODULES:
        out["controller." + kind] = functools.partial(_controller_table, kind)
    return out


def regenerate(text: str) -> str:
    """``text`` (a doc) with every parameter region regenerated."""
    return rewrite_regions(text, tables())


def main(argv: list[str] | None = None) -> int:
    """``--write FILE`` rewrites the regions in place; ``--check FILE`` exits 1 if stale."""
    parser = argparse.ArgumentParser(prog="python -m sim.paramdocs", description=__doc__)
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", metavar="FILE", help="rewrite the regions of FILE")
    group.add_argument("--check", metavar="FILE", help="exit 1 if FILE's regions are stale")
    args = parser.parse_args(argv)
    path = args.write or args.check
    with open(path, encoding="utf-8") as handle:
        text = handle.read()
    new = regenerate(text)
    if args.check:
        if new != text:
            print(
                "%s: parameter tables are out of date; run python -m sim.paramdocs --write %s"
                % (path, path),
                file=sys.stderr,
            )
            return 1
        return 0
    if new != text:
        with open(path, "w", encoding="utf-8") as handle:
            handle.write(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
