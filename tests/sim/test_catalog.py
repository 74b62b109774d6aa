"""The shipped scenarios (package data under sim/scenarios/) and name resolution."""

import pathlib

import pytest

from protocol.errors import ConfigError
from sim import catalog
from sim.scenario import load_scenario, read_toml

ROOT = pathlib.Path(__file__).resolve().parents[2]
FOLDER = ROOT / "sim" / "scenarios"


def test_every_file_under_sim_scenarios_is_listed_by_its_name():
    files = sorted(FOLDER.rglob("*.toml"))
    names = [p.relative_to(FOLDER).with_suffix("").as_posix() for p in files]
    assert catalog.list_scenarios() == sorted(names)
    assert "line-pd" in names and "thesis/line-bafc-hold" in names
    assert len([n for n in names if n.startswith("thesis/")]) == 8


def test_a_shipped_name_resolves_to_its_file_and_loads():
    for name in catalog.list_scenarios():
        path = pathlib.Path(catalog.resolve(name))
        assert path.samefile(FOLDER / (name + ".toml"))
        assert catalog.resolve(name + ".toml") == str(path)
        # the file's own name is its stem, so `cluster sim run NAME` reports what was asked
        assert read_toml(str(path), "scenario")["name"] == name.split("/")[-1]
        assert catalog.describe(name) == read_toml(str(path), "scenario")["description"]
    assert load_scenario("thesis/line-bafc-two", overrides=["duration_s=1"]).duration_s == 1.0


def test_an_existing_file_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "line-pd").write_text("x = 1\n")
    assert catalog.resolve("line-pd") == "line-pd"
    assert catalog.resolve(tmp_path / "line-pd") == str(tmp_path / "line-pd")


@pytest.mark.parametrize("name", ["nope", "thesis/nope", "thesis", "../sim/scenarios/line-pd", ""])
def test_unknown_names_raise_one_line_naming_it_and_the_list_command(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as info:
        catalog.resolve(name)
    text = str(info.value)
    assert "\n" not in text and "cannot read scenario %s:" % name in text
    assert "cluster sim list" in text
    with pytest.raises(ConfigError, match="cluster sim list"):
        load_scenario(name)
