"""Tests of the Markdown parameter tables generated from schemas (protocol/paramdoc.py)."""

import math

import pytest

from protocol.config import BOOL, FLOAT, FLOATS, INT, STR, STRS, TABLE, Field, Schema
from protocol.errors import ConfigError
from protocol.paramdoc import markdown_table, region_names, rewrite_regions

SCHEMA = Schema(
    "S",
    [
        Field("mass_kg", FLOAT, 0.5, "total mass", unit="kg", greater_than=0.0),
        Field("pose", FLOATS, (0.0, 0.0, 0.0), "start pose x, y, theta", length=3),
        Field("mode", STR, "hold", "what a | pipe does", choices=("hold", "stop")),
        Field("name", STR, None, "a required key"),
        Field("kp", FLOATS, None, "gains", unit="1/s", nullable=True),
    ],
)


def test_markdown_table_one_row_per_field():
    lines = markdown_table(SCHEMA).splitlines()
    assert lines[0] == "| key | type | default | unit | bounds | description |"
    assert lines[2] == "| `mass_kg` | float | `0.5` | kg | > 0 | total mass |"
    assert (
        lines[3]
        == "| `pose` | list of 3 floats | `[0.0, 0.0, 0.0]` | - | - | start pose x, y, theta |"
    )
    assert (
        lines[4] == '| `mode` | string | `"hold"` | - | one of: hold, stop | what a \\| pipe does |'
    )
    assert lines[5] == "| `name` | string | *required* | - | - | a required key |"
    assert lines[6] == "| `kp` | list of floats | *unset* | 1/s | may be unset | gains |"
    assert len(lines) == 7


def test_defaults_are_written_as_toml_values():
    schema = Schema(
        "D",
        [
            Field("on", BOOL, True, "a flag"),
            Field("angle_rad", FLOAT, 3.0 * math.pi / 180.0, "a long float", unit="rad"),
            Field("heading_rad", FLOAT, "path", "a number or a name", choices=("path",)),
            Field("empty", STRS, (), "an empty list"),
            Field("table", TABLE, {"kind": "pd"}, "a table"),
            Field("count", INT, 3, "an int"),
        ],
    )
    rows = markdown_table(schema).splitlines()[2:]
    cells = [row.split(" | ")[2] for row in rows]
    assert cells == ["`true`", "`0.0523599`", '`"path"`', "`[]`", '`{kind = "pd"}`', "`3`"]
    assert rows[2].split(" | ")[1] == 'float or "path"'


def test_markdown_table_skips_keys():
    text = markdown_table(SCHEMA, skip=("pose", "kp"))
    assert "`pose`" not in text and "`kp`" not in text and "`mass_kg`" in text


DOC = """# Title

<!-- params:body -->
old stuff
<!-- /params:body -->

text between

<!-- params:other -->
<!-- /params:other -->
end
"""


def test_rewrite_regions_replaces_only_the_bodies():
    out = rewrite_regions(DOC, {"body": "| new |\n", "other": lambda: "| other |"})
    assert out == DOC.replace("old stuff\n", "| new |\n").replace(
        "<!-- params:other -->\n", "<!-- params:other -->\n| other |\n"
    )
    assert rewrite_regions(out, {"body": "| new |\n", "other": "| other |\n"}) == out
    assert region_names(DOC) == ["body", "other"]


def test_rewrite_regions_unknown_region_is_an_error_and_extra_tables_are_ignored():
    with pytest.raises(ConfigError, match="'other'"):
        rewrite_regions(DOC, {"body": "x"})
    out = rewrite_regions(DOC, {"body": "", "other": "", "unused": "UNUSED"})
    assert "UNUSED" not in out and "old stuff" not in out
