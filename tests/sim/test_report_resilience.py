"""The section of docs/resilience.md (sim/reports/resilience.py), written from a sweep."""

import json
import pathlib

import pytest

from sim.reports import resilience

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_doc_section_keeps_the_rest_of_the_document(tmp_path, tiny):
    doc = tmp_path / "resilience.md"
    resilience.write_doc_section(tiny, str(doc), [], "cluster sim grid")
    text = doc.read_text()
    assert text.startswith(resilience.DOC_TITLE + "\n")
    assert resilience.SECTION_TITLE in text
    # hand-written notes and other sections survive a rewrite
    text = text.replace("(to be written after looking at the numbers)", "my notes")
    doc.write_text(text + "\n## Live runs\n\nsomeone else's section\n")
    resilience.write_doc_section(tiny, str(doc), [], "cluster sim grid")
    text = doc.read_text()
    assert "my notes" in text
    assert text.count(resilience.SECTION_TITLE) == 1
    assert text.rstrip().endswith("## Live runs\n\nsomeone else's section")


def test_the_section_shows_the_grid_and_links_the_figures(tmp_path, tiny):
    doc = tmp_path / "docs" / "resilience.md"
    figures = [
        str(tmp_path / "docs" / "fig" / n) for n in ("heatmap-pd-comp-off.png", "summary.png")
    ]
    resilience.write_doc_section(tiny, str(doc), figures, "cluster sim grid --x", None)
    text = doc.read_text()
    assert "* Command: `cluster sim grid --x`" in text
    assert "](fig/summary.png)" in text and "](fig/heatmap-pd-comp-off.png)" in text
    assert "In the tables every cell reads *compensation off / compensation on*." in text
    # one row per (controller, loss) in each error table: pd at 0 % and 20 %
    assert text.count("| pd | 0 % |") == 5 and text.count("| pd | 20 % |") == 5
    assert "8 runs, 0 did not complete, 0 diverged" in text


def test_rerendering_the_stored_sweep_reproduces_the_committed_section(tmp_path):
    # docs/resilience.md is generated from docs/figures/resilience/sweep.json: rendering the
    # JSON again (into a copy) changes nothing in the document
    committed = (ROOT / "docs" / "resilience.md").read_text()
    copy = tmp_path / "docs" / "resilience.md"
    copy.parent.mkdir()
    copy.write_text(committed)
    data = json.loads((ROOT / "docs" / "figures" / "resilience" / "sweep.json").read_text())
    figure_dir = tmp_path / "docs" / "figures" / "resilience"
    figures = [
        str(figure_dir / p.name) for p in sorted((ROOT / "docs/figures/resilience").glob("*.png"))
    ]
    resilience.write_doc_section(
        data, str(copy), figures, data["command"], str(figure_dir / "sweep.json")
    )
    assert copy.read_text() == committed
