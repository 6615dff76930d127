"""docs/config.md is generated from the config dataclasses; it must not drift."""

from pathlib import Path

from tirl_core.spec.config_docs import field_docs, render_config_docs

DOCS = Path(__file__).resolve().parents[1] / "docs" / "config.md"


def test_config_docs_match_the_dataclasses():
    assert DOCS.read_text() == render_config_docs(), "regenerate: tirl config docs > docs/config.md"


def test_every_field_has_a_one_line_doc():
    for name, _, _, doc, _ in field_docs():
        assert doc and "\n" not in doc, name
