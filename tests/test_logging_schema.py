"""The schema is defined once (tirl_logging.schema, built on tirl_core.records) and the docs follow it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import polars as pl

from tirl_core import records
from tirl_core.config import ReadingConfig
from tirl_logging import schema as S

ROOT = Path(__file__).resolve().parent.parent


def test_docs_schema_md_is_rendered_from_the_schema():
    doc = (ROOT / "docs" / "schema.md").read_text()
    assert doc == S.render_markdown(), "docs/schema.md drifted: run `python -m tirl_logging > docs/schema.md`"


def test_the_module_renders_the_docs_as_a_script():
    out = subprocess.run([sys.executable, "-m", "tirl_logging"], capture_output=True, text=True, cwd=ROOT,
                         check=True).stdout
    assert out == S.render_markdown()


def test_step_table_is_the_records_columns_plus_the_key_columns():
    for n_k in (0, 1, 3):
        data = [c for c in S.STEPS.names(n_k) if c not in {k.name for k in S.KEY_COLUMNS}]
        assert data == records.step_column_names(n_k)
        dtypes = records.step_column_dtypes(n_k)
        for col in S.STEPS.expanded(n_k):
            if col.name in dtypes:
                assert S.numpy_dtype(col) == dtypes[col.name], col.name


def test_every_column_has_a_meaning_and_key_columns_cover_every_reading():
    for table in S.TABLES.values():
        names = table.names(2)
        assert len(names) == len(set(names)), table.name
        assert all(c.meaning for c in table.columns)
    readings = {f"reading_{f}" for f in ReadingConfig.__dataclass_fields__}
    assert readings <= {c.name for c in S.KEY_COLUMNS}


def test_arrow_and_polars_schemas_agree():
    for table in S.TABLES.values():
        arrow = S.arrow_schema(table, 2, "float32")
        polars = S.polars_schema(table, 2)
        assert arrow.names == list(polars.names())
        half = S.arrow_schema(table, 2, "float16")
        for col in table.expanded(2):
            if col.half:
                assert str(half.field(col.name).type) == "halffloat"
            if col.dtype == pl.String:
                assert str(arrow.field(col.name).type).startswith("dictionary")
