"""docs/benchmarks.md and the README's headline figures are what tests/bench/report.py makes of the results."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.bench import report

ROOT = Path(__file__).resolve().parent.parent
REMAKE_BENCH = "python -m tests.bench.report docs/benchmarks.json --out docs/benchmarks.md --readme README.md"


def fig(name, value, module="bench_x", unit="%", **extra):
    return {"name": name, "value": value, "unit": unit, "command": f".venv/bin/python -m tests.bench --only {module}",
            "machine": {"cores": 2, "cpu": "Test CPU", "python": "3.11.0"}, **extra}


def test_benchmarks_page_is_what_the_report_makes_of_the_committed_results():
    figures = report.load(ROOT / "docs/benchmarks.json")
    assert (ROOT / "docs/benchmarks.md").read_text() == report.page(figures), f"out of date: run {REMAKE_BENCH}"


def test_readme_headline_figures_are_what_the_report_makes_of_the_committed_results():
    readme = (ROOT / "README.md").read_text()
    figures = report.load(ROOT / "docs/benchmarks.json")
    assert report.headline(figures) in readme, f"out of date: run {REMAKE_BENCH}"


def test_every_figure_of_the_results_is_on_the_page_with_its_command():
    figures = report.load(ROOT / "docs/benchmarks.json")
    text = report.page(figures)
    for f in figures:
        assert f"`{f['name']}`" in text
        assert f["command"] in text


def test_a_figure_of_an_unknown_module_gets_a_section_and_a_missing_one_is_left_out():
    figures = [fig("new_thing_error", 1.5, "bench_new"), fig("turntable_leaf_area_mape", 1.25, "bench_turntable")]
    text = report.page(figures)
    assert "\n## bench_new\n" in text and "`new_thing_error` | 1.5 | %" in text
    assert "\n## bench_row\n" in text  # a known module without figures keeps its section (links stay valid)
    assert "No figures of this benchmark" in text.split("\n## bench_row\n")[1].split("\n## ")[0]
    table = report.headline(figures)
    assert "**1.25 %**" in table and "003: 3.68 %" in table
    assert "row_plant_height" not in table and "maize row" not in table  # not measured: not shown


def test_a_figure_carries_its_own_paper_value_and_its_seeds():
    figures = [fig("seedling_leaf_area_mape", 1.0, "bench_seedling", paper=3.68),
               fig("row_plant_height_mape", 2.5, "bench_row", note="paper 001: R 0.97"),
               fig("row_first_seed", 100, "bench_row", unit="1"), fig("row_seeds", 20, "bench_row", unit="1"),
               fig("row_node_height_mae_m", 0.00238, "bench_row", unit="m")]
    text = report.page(figures)
    assert "| `seedling_leaf_area_mape` | 1 | % | 003: 3.68 % |" in text
    assert "| `row_plant_height_mape` | 2.5 | % | 001: R 0.97 |" in text
    assert "Seeds scored: scene seeds 100-119." in text
    assert "| `row_node_height_mae_m` | 2.38 | mm |" in text
    assert 'Machine: 2 cores of "Test CPU", Python 3.11.0.' in text


def test_figures_from_two_machines_say_which_is_which():
    a = fig("a_error", 1.0, "bench_x")
    b = {**fig("b_error", 2.0, "bench_y"), "machine": {"cores": 8, "cpu": "Other CPU", "python": "3.12.1"}}
    text = report.page([a, b])
    assert text.count('Machine: 8 cores of "Other CPU"') == 1
    assert 'Machine: 2 cores of "Test CPU", Python 3.11.0; 8 cores of "Other CPU", Python 3.12.1.' in text


@pytest.mark.parametrize("content, says", [
    ("{", "not JSON"), ('{"name": 1}', "expected a list"), ('[{"name": "x", "unit": "%"}]', "no numeric value"),
    ('[{"value": 1}]', "no name or unit"),
])
def test_a_bad_results_file_is_one_line_naming_it(tmp_path, capsys, content, says):
    path = tmp_path / "results.json"
    path.write_text(content)
    assert report.main([str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and says in err


def test_a_missing_results_file_is_one_line(tmp_path, capsys):
    assert report.main([str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "none.json" in err and "cannot read" in err


def test_readme_headline_block_is_rewritten_in_place(tmp_path):
    results, readme = tmp_path / "results.json", tmp_path / "README.md"
    results.write_text(json.dumps([fig("capture_max_sustained_pairs_per_s", 41.5, "bench_engine", unit="pairs/s")]))
    readme.write_text(f"# x\n\nbefore\n{report.README_START}\nold\n{report.README_END}\nafter\n")
    assert report.main([str(results), "--readme", str(readme), "--out", str(tmp_path / "page.md")]) == 0
    text = readme.read_text()
    assert text.startswith("# x\n\nbefore\n") and text.endswith("\nafter\n") and "old" not in text
    assert "**41.5 pairs/s**" in text


def test_a_readme_without_the_markers_is_refused(tmp_path, capsys):
    results, readme = tmp_path / "results.json", tmp_path / "README.md"
    results.write_text("[]")
    readme.write_text("# no markers\n")
    assert report.main([str(results), "--readme", str(readme)]) == 2
    assert "headline block" in capsys.readouterr().err
    assert readme.read_text() == "# no markers\n"
