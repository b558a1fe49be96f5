"""The generated reference pages are what their scripts make, and the docs' links land somewhere."""

from __future__ import annotations

import re
from pathlib import Path

from device.rig import config
from protocol import topics
from tests import config_reference, schema_reference

ROOT = Path(__file__).resolve().parent.parent


def test_links_into_the_benchmarks_page_land_on_a_section():
    sections = set(re.findall(r"^## (\S+)$", (ROOT / "docs/benchmarks.md").read_text(), re.M))
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for anchor in re.findall(r"benchmarks\.md#([\w-]+)", doc.read_text()):
            assert anchor in sections, f"{doc.name}: no section {anchor} on docs/benchmarks.md"


def test_links_between_the_docs_land_on_a_file():
    for doc in [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]:
        if not doc.exists():
            continue
        for target in re.findall(r"\]\(([^)#:]+\.(?:md|png))(?:#[^)]*)?\)", doc.read_text()):
            assert (doc.parent / target).exists(), f"{doc.relative_to(ROOT)} links to a missing {target}"


def test_configuration_page_is_what_the_script_makes_of_the_schema():
    assert (ROOT / "docs/configuration.md").read_text() == config_reference.page(), (
        "out of date: run python -m tests.config_reference --out docs/configuration.md")


def test_every_configuration_field_has_a_meaning():
    assert config_reference.missing_meanings() == []


def test_the_configuration_page_lists_every_field_with_its_default():
    text = config_reference.page()
    for section, spec in config.SCHEMA.items():
        assert f"\n## {section}\n" in text
        for table, key, f in config_reference.fields(spec, section):
            assert f"| `{key}` | {config_reference.type_name(f.types)} | {config_reference.default_text(f.default)} |" in text


def test_a_field_without_a_meaning_stops_the_script(monkeypatch, capsys):
    monkeypatch.setitem(config.SCHEMA, "extra", {"knob": config.Field(int, 1, None, "an integer")})
    assert config_reference.main([]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "extra.knob" in err


def test_data_page_schemas_are_what_the_script_makes_of_the_protocol():
    assert schema_reference.block() in (ROOT / "docs/data.md").read_text(), (
        "out of date: run python -m tests.schema_reference --doc docs/data.md")


def test_every_rig_schema_and_field_is_on_the_data_page():
    text = schema_reference.block()
    for name, schema in topics.SCHEMAS.items():
        section = text.split(f"### `{name}`")[1].split("\n### ")[0]
        for field in schema.get("properties", {}):
            assert f"| `{field}` |" in section, (name, field)


def test_a_data_page_without_the_schema_markers_is_refused(tmp_path, capsys):
    page = tmp_path / "data.md"
    page.write_text("# no markers\n")
    assert schema_reference.main(["--doc", str(page)]) == 2
    assert "schema block" in capsys.readouterr().err and page.read_text() == "# no markers\n"


def test_the_readme_lists_every_command():
    from host.cli import COMMANDS

    readme = (ROOT / "README.md").read_text()
    for name in COMMANDS:
        assert f"| `phenorig {name}" in readme, f"README.md has no row for phenorig {name}"


def test_the_docs_point_nowhere_outside_the_repository():
    for doc in [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", doc.read_text()):
            resolved = (doc.parent / target).resolve()
            assert resolved.is_relative_to(ROOT), f"{doc.relative_to(ROOT)} points outside the repository: {target}"
