"""The schema is defined once (tirl_logging.schema, built on tirl_core.spec.records) and the docs follow it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import polars as pl

from tirl_core.spec import records
from tirl_core.spec.config import ReadingConfig
from tirl_logging import schema as S
from tirl_logging.schema_doc import render_markdown

ROOT = Path(__file__).resolve().parent.parent


def test_docs_schema_md_is_rendered_from_the_schema():
    doc = (ROOT / "docs" / "schema.md").read_text()
    assert doc == render_markdown(), "docs/schema.md drifted: run `python -m tirl_logging > docs/schema.md`"


def test_the_module_renders_the_docs_as_a_script():
    out = subprocess.run([sys.executable, "-m", "tirl_logging"], capture_output=True, text=True, cwd=ROOT,
                         check=True).stdout
    assert out == render_markdown()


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
        arrow = S.arrow_schema(table, 2)
        stored = S.polars_schema(table, 2, stored=True)
        assert arrow.names == list(stored.names())
        assert set(stored.names()) <= set(S.polars_schema(table, 2).names())
        for col in table.stored(2):
            typ = str(arrow.field(col.name).type)
            if col.half:
                assert "halffloat" in typ
            if col.dtype == pl.String:
                assert typ.startswith("dictionary")
            if col.storage == S.SPLIT:  # DuckDB reads BYTE_STREAM_SPLIT only for these
                assert typ in ("float", "double"), col.name


def test_derived_columns_are_not_in_the_files_and_partial_ones_are():
    names = S.arrow_schema(S.STEPS, 2).names
    assert "followed_t0" not in names and "followed_t1" not in names
    assert "next_state" in names and "global_step" in names
    for col in S.STEPS.expanded(2):
        if col.give_back is not None:
            assert "{k}" not in col.give_back.sql or col.per_teacher or col.teacher is not None
