"""The figures of a resilience sweep (sim/plots.py: write_sweep_figures)."""

import math

import pytest

from sim import plots


@pytest.mark.slow
def test_one_heatmap_per_controller_and_compensation_and_a_summary(tmp_path, tiny):
    paths = plots.write_sweep_figures(tiny, str(tmp_path / "fig"))
    names = [p.rsplit("/", 1)[-1] for p in paths]
    assert names == ["heatmap-pd-comp-off.png", "heatmap-pd-comp-on.png", "summary.png"]
    for path in paths:
        with open(path, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_heatmap_names_and_cell_numbers():
    assert plots.sweep_heatmap_name("pd", None) == "heatmap-pd.png"
    assert plots.sweep_heatmap_name("mpc", True) == "heatmap-mpc-comp-on.png"
    assert plots.sweep_heatmap_name("mpc", False) == "heatmap-mpc-comp-off.png"
    assert plots.format_number(math.nan) == "n/a"
    assert plots.format_number(123.4) == "123"
    assert plots.format_number(12.34) == "12.3"
    assert plots.format_number(1.234) == "1.23"


@pytest.mark.parametrize("value", [math.inf, -math.inf])
def test_infinite_numbers_are_not_available(value):
    assert plots.format_number(value) == "n/a"
