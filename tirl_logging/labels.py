"""What a researcher groups runs by besides the key columns, read from a run's manifest: the reading
label (``records.variant_of``) and, for a run a person taught, their measured sparsities.

The SQL views carry these columns next to the key columns (``query``), ``docs/queries.py`` adds them
to ``Store.runs()`` with ``with_labels``, so both answer "the paper reading only" the same way.
"""

from __future__ import annotations

import functools

import polars as pl

from tirl_core.spec.config import HUMAN
from tirl_core.spec.records import variant_of
from . import schema as S

READING_PREFIX = "reading_"
TEACHING = "teaching"   # the manifest section of a run a person taught (tirl teach)
# A person's signal rates per step (tirl_core.spec.signal_log.measured_sparsity), under their names there.
MEASURED = {"measured_sparsity": "sparsity", "measured_instruction_sparsity": "instruction_sparsity",
            "measured_feedback_sparsity": "feedback_sparsity"}

LABEL_COLUMNS: tuple[S.Column, ...] = (
    S.Column("variant", pl.String, "the run's reading: paper, a records.VARIANTS label (one change from the paper "
                                   "reading, literal, the trust=off/oracle baselines), no-teacher or custom"),
    S.Column("measured_sparsity", pl.Float64, "a person taught (teachers.0.kind = human): their measured sparsity, "
                                              "the chance per step of an instruction or a feedback (key.sparsity "
                                              "holds the same); null for simulated teachers"),
    S.Column("measured_instruction_sparsity", pl.Float64, "a person taught: instructions per step; else null"),
    S.Column("measured_feedback_sparsity", pl.Float64, "a person taught: feedback signals per step; else null"),
)


def variant_from_key(key: dict) -> str:
    """The reading label of a run from its key columns (reading_* and n_teachers)."""
    reading = tuple(sorted((name.removeprefix(READING_PREFIX), value) for name, value in key.items()
                           if name.startswith(READING_PREFIX) and value is not None))
    return _variant(reading, int(key.get("n_teachers") or 0))


@functools.lru_cache(maxsize=1024)
def _variant(reading: tuple, n_teachers: int) -> str:   # a store holds a few readings, in 1,000s of runs
    return variant_of(dict(reading), n_teachers)


def _rate(value) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def labels_of(manifest: dict) -> dict:
    """The label column values of one run (LABEL_COLUMNS order) from its checked manifest."""
    key = manifest.get("key") or {}
    teachers = (manifest.get("config") or {}).get("teachers") or []
    taught = bool(teachers) and isinstance(teachers[0], dict) and teachers[0].get("kind") == HUMAN
    teaching = manifest.get(TEACHING) if taught and isinstance(manifest.get(TEACHING), dict) else {}
    values = {"variant": variant_from_key(key)}
    values.update({column: _rate(teaching.get(field)) for column, field in MEASURED.items()})
    assert list(values) == [c.name for c in LABEL_COLUMNS]
    return values


def with_labels(runs: pl.DataFrame) -> pl.DataFrame:
    """``Store.runs()`` with ``variant`` added (from its key columns). The measured sparsities need the
    manifest's teaching section, which ``runs()`` does not flatten: read them with ``labels_of``."""
    if runs.height == 0:
        return runs.with_columns(pl.lit(None, pl.String).alias("variant"))
    names = [c for c in runs.columns if c.startswith(READING_PREFIX)] + ["n_teachers"]
    variants = [variant_from_key(row) for row in runs.select(names).iter_rows(named=True)]
    return runs.with_columns(pl.Series("variant", variants, pl.String))
