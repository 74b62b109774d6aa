"""docs/scenarios.md's parameter tables are the declarations, regenerated (sim/paramdocs.py)."""

import pathlib

from protocol.paramdoc import region_names
from sim import paramdocs

DOC = pathlib.Path(__file__).resolve().parents[2] / "docs" / "scenarios.md"


def test_the_committed_tables_are_the_regenerated_ones():
    text = DOC.read_text(encoding="utf-8")
    assert paramdocs.regenerate(text) == text, (
        "docs/scenarios.md is out of date: run python -m sim.paramdocs --write docs/scenarios.md"
    )


def test_every_table_has_its_region_in_the_doc():
    names = region_names(DOC.read_text(encoding="utf-8"))
    assert len(names) == len(set(names))
    assert set(names) == set(paramdocs.tables())


def test_every_declared_key_of_a_table_is_in_the_doc():
    text = DOC.read_text(encoding="utf-8")
    from sim.plant import PlantParams

    for key in PlantParams.keys():
        assert "| `%s` |" % key in text


def test_check_and_write_on_a_stale_copy(tmp_path, capsys):
    stale = DOC.read_text(encoding="utf-8").replace("| `mass_kg` | float | `0.5` |", "| x |")
    path = tmp_path / "scenarios.md"
    path.write_text(stale, encoding="utf-8")
    assert paramdocs.main(["--check", str(path)]) == 1
    assert "out of date" in capsys.readouterr().err
    assert paramdocs.main(["--write", str(path)]) == 0
    assert path.read_text(encoding="utf-8") == DOC.read_text(encoding="utf-8")
    assert paramdocs.main(["--check", str(path)]) == 0


def test_a_controller_without_a_declared_schema_gets_a_note_and_one_with_gets_its_table(
    monkeypatch,
):
    import importlib

    from protocol.config import FLOATS, Field, Schema

    module = importlib.import_module("coordinator.controllers.kinematic")
    monkeypatch.delattr(module, "GAINS", raising=False)
    assert paramdocs.controller_schema("kinematic") is None
    assert "not declared" in paramdocs.tables()["controller.kinematic"]()
    schema = Schema("G", [Field("k", FLOATS, (1.0, 2.0), "gains", unit="1/s", length=2)])
    monkeypatch.setattr(module, "GAINS", schema, raising=False)
    assert paramdocs.controller_schema("kinematic") is schema
    assert "| `k` | list of 2 floats |" in paramdocs.tables()["controller.kinematic"]()
