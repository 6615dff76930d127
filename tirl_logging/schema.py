"""Every column of the run store, once: name, dtype, meaning, and how it is stored.

The step table is built from ``tirl_core.records`` (the kernel's own column list) plus storage
facts added here; the episode and map tables and the key columns every table carries are defined
here. Writers (``parquet_sink``) and readers (``store``) take their Arrow/polars schemas from this
module, and ``docs/schema.md`` is rendered from it::

    python -m tirl_logging > docs/schema.md

A test fails when the file and this module disagree.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import polars as pl
import pyarrow as pa

from tirl_core import records
from tirl_core.records import COUNTER_NAMES
from tirl_core.config import ReadingConfig, RunConfig

SCHEMA_VERSION = 1

# Storage choices (see docs/schema.md, "Encodings and precision").
DICTIONARY = "dictionary"    # RLE_DICTIONARY: few distinct values, constant key columns
DELTA = "delta"              # DELTA_BINARY_PACKED: monotone or slowly varying integers
SPLIT = "byte_stream_split"  # BYTE_STREAM_SPLIT: full-entropy floats, zstd then finds the exponents
PLAIN = "plain"              # booleans (bit-packed) and list values

STEP_FLOAT_CHOICES = ("float16", "float32")


@dataclass(frozen=True)
class Column:
    """One column. ``name`` holds ``{k}`` for per-teacher columns (``trust_t{k}``)."""

    name: str
    dtype: pl.DataType           # the dtype readers return
    meaning: str
    storage: str = DICTIONARY
    half: bool = False           # stored as float16 unless the sink is told step_floats='float32'
    null_for_nan: bool = False   # the engine's NaN ("does not apply") is stored as null

    @property
    def per_teacher(self) -> bool:
        return "{k}" in self.name


@dataclass(frozen=True)
class Table:
    name: str        # file stem: steps.parquet
    title: str
    about: str
    columns: tuple[Column, ...]

    def expanded(self, n_teachers: int) -> list[Column]:
        """Columns for n teachers; each run of per-teacher columns is grouped by teacher
        (instruction_t0, feedback_t0, ..., instruction_t1, ...), the order of records.py."""
        out, block = [], []
        for col in self.columns + (None,):
            if col is not None and col.per_teacher:
                block.append(col)
                continue
            for k in range(n_teachers):
                out += [dataclasses.replace(b, name=b.name.format(k=k)) for b in block]
            block = []
            if col is not None:
                out.append(col)
        return out

    def names(self, n_teachers: int) -> list[str]:
        return [c.name for c in self.expanded(n_teachers)]


# ----------------------------------------------------------------------------- key columns

def _reading_columns() -> list[Column]:
    return [Column(f"reading_{f.name}", pl.String, f"reading option reading.{f.name}: {f.metadata['doc']}")
            for f in dataclasses.fields(ReadingConfig)]


KEY_COLUMNS: tuple[Column, ...] = (
    Column("run_id", pl.String, "run id: <experiment>-sp<sparsity>-s<seed>-<hash of the resolved config>"),
    Column("experiment", pl.String, "experiment name (config `experiment`, the store folder)"),
    Column("seed", pl.Int64, "run seed (agent, teachers, replay)"),
    Column("sparsity", pl.Float64, "sparsity of teacher 0 (the swept value of the presets); null without teacher"),
    Column("n_teachers", pl.Int8, "number of teachers"),
    Column("teacher_setup", pl.String, "teacher names joined by '+' ('none' without teacher)"),
    Column("maze_size", pl.Int16, "edge of the square maze in cells"),
    *_reading_columns(),
)


def key_values(cfg: RunConfig, run_id: str) -> dict:
    """The key column values of one run (same order as KEY_COLUMNS)."""
    values = {
        "run_id": run_id,
        "experiment": cfg.experiment,
        "seed": int(cfg.seed),
        "sparsity": float(cfg.teachers[0].sparsity) if cfg.teachers else None,
        "n_teachers": len(cfg.teachers),
        "teacher_setup": "+".join(t.name for t in cfg.teachers) or "none",
        "maze_size": int(cfg.maze.size),
    }
    for f in dataclasses.fields(ReadingConfig):
        values[f"reading_{f.name}"] = getattr(cfg.reading, f.name)
    assert list(values) == [c.name for c in KEY_COLUMNS]
    return values


# ----------------------------------------------------------------------------- steps

_NP_TO_PL = {np.dtype(np.int8): pl.Int8, np.dtype(np.int16): pl.Int16, np.dtype(np.int32): pl.Int32,
             np.dtype(np.int64): pl.Int64, np.dtype(np.uint8): pl.UInt8, np.dtype(np.float32): pl.Float32,
             np.dtype(np.float64): pl.Float64, np.dtype(np.bool_): pl.Boolean}

_PL_TO_NP = {v: k for k, v in _NP_TO_PL.items()}


def numpy_dtype(col: Column) -> np.dtype:
    return _PL_TO_NP[col.dtype]


# Storage facts about the kernel's columns, by name. The columns themselves come from records.py.
STEP_STORAGE: dict[str, dict] = {
    "step": {"storage": DELTA},
    "global_step": {"storage": DELTA},
    "state": {"storage": DELTA},       # consecutive states differ by 0, +-1 or +-size
    "next_state": {"storage": DELTA},
    "td_agent": {"storage": SPLIT, "half": True},
    "trust": {"storage": SPLIT, "half": True},
    "td_teacher": {"storage": SPLIT, "half": True, "null_for_nan": True},
    "in_zone": {"storage": PLAIN},
    "terminal": {"storage": PLAIN},
    "followed": {"storage": PLAIN},
}


def _step_columns() -> tuple[Column, ...]:
    known = {c[0] for c in records.STEP_COLUMNS + records.TEACHER_COLUMNS + records.DERIVED_TEACHER_COLUMNS}
    unknown = set(STEP_STORAGE) - known
    assert not unknown, f"schema.STEP_STORAGE names columns records.py no longer has: {unknown}"
    cols = []
    for name, dt, meaning in records.STEP_COLUMNS:
        cols.append(Column(name, _NP_TO_PL[np.dtype(dt)], meaning, **STEP_STORAGE.get(name, {})))
    for name, dt, meaning in records.TEACHER_COLUMNS + records.DERIVED_TEACHER_COLUMNS:
        cols.append(Column(records.teacher_column(name, "{k}"), _NP_TO_PL[np.dtype(dt)],
                           f"teacher k: {meaning}", **STEP_STORAGE.get(name, {})))
    return tuple(cols)


STEPS = Table("steps", "Steps", "one row per environment step, every step of the run, in step order",
              KEY_COLUMNS + _step_columns())

# ----------------------------------------------------------------------------- episodes

COUNTER_MEANINGS = {
    "instructions": "instructions given by the teacher",
    "followed": "instructions played (the teacher was chosen and the agent followed)",
    "ignored": "instructions given but not played (trust too low, another teacher, or the IFR draw)",
    "feedback_pos": "positive feedback signals (+1)",
    "feedback_neg": "negative feedback signals (-1)",
    "trust_updates": "replayed samples whose trust gate fired (trust rewritten)",
}
assert set(COUNTER_MEANINGS) == set(COUNTER_NAMES), "records.COUNTER_NAMES changed: update COUNTER_MEANINGS"

# Counts split by where the step's state lies; computed per chunk from the step columns.
ZONE_SPLIT = {
    "steps": "steps taken from a state",
    "instructions": "instructions given at a state",
    "followed": "instructions followed at a state",
    "feedback_pos": "positive feedback on an action taken from a state",
    "feedback_neg": "negative feedback on an action taken from a state",
}


def _episode_columns() -> tuple[Column, ...]:
    cols = [
        Column("episode", pl.Int32, "episode index, 0-based"),
        Column("length", pl.Int64, "steps in the episode"),
        Column("success", pl.Boolean, "the goal was reached within size^2 steps", storage=PLAIN),
        Column("reached_goal", pl.Boolean, "the goal was reached (false: cut after step_cut_factor * size^2 steps)",
               storage=PLAIN),
        Column("return", pl.Float64, "sum of environment rewards of the episode", storage=SPLIT),
        Column("steps_total", pl.Int64, "steps of the run up to the end of this episode (global_step of its last step + 1)",
               storage=DELTA),
        Column("wall_time_s", pl.Float64, "wall time of the episode in the engine (seconds)", storage=SPLIT),
    ]
    for name in COUNTER_NAMES:
        cols.append(Column(f"{name}_t{{k}}", pl.Int64, f"teacher k: {COUNTER_MEANINGS[name]} (engine counter)"))
    for name, meaning in ZONE_SPLIT.items():
        cols.append(Column(f"{name}_in_zone_t{{k}}", pl.Int64, f"teacher k: {meaning} inside the teacher's zones"))
        cols.append(Column(f"{name}_out_zone_t{{k}}", pl.Int64, f"teacher k: {meaning} outside the teacher's zones"))
    cols += [
        Column("phase_t{k}", pl.Int16, "teacher k: index of the schedule phase in force (0-based)"),
        Column("behaviour_t{k}", pl.String, "teacher k: behaviour in force: expert, erroneous or silent"),
        Column("trust_in_zone_t{k}", pl.Float64,
               "teacher k: mean trust over free cells inside the zones at the end of the episode (null without zone)",
               storage=SPLIT, null_for_nan=True),
        Column("trust_out_zone_t{k}", pl.Float64,
               "teacher k: mean trust over free cells outside the zones at the end of the episode", storage=SPLIT,
               null_for_nan=True),
    ]
    return tuple(cols)


EPISODES = Table("episodes", "Episodes", "one row per episode", KEY_COLUMNS + _episode_columns())

# ----------------------------------------------------------------------------- maps

MAP_KINDS = {
    "trust": ("per teacher", "(size, size)", "trust map T_k(s) at the end of the episode"),
    "h": ("per teacher", "(size, size, 4)", "teacher value H_k(s, a) at the end of the episode"),
    "v": ("teacher = -1", "(size, size)", "critic V(s) at the end of the episode"),
    "policy": ("teacher = -1", "(size, size, 4)", "actor policy pi(a | s) at the end of the episode"),
}

MAPS = Table("maps", "Maps", "one row per (episode, map, teacher): the learned tables at the end of the episode",
             KEY_COLUMNS + (
                 Column("episode", pl.Int32, "episode index the maps were taken at (after its last step)"),
                 Column("map", pl.String, "which table: " + ", ".join(MAP_KINDS)),
                 Column("teacher", pl.Int8, "teacher index for trust and h; -1 for v and policy"),
                 Column("size", pl.Int16, "maze edge n, so a row reshapes on its own"),
                 Column("values", pl.Binary,
                        "the table as little-endian float32 bytes, row-major: (n, n) for trust and v, (n, n, 4) "
                        "for h and policy (last axis: action 0 up, 1 right, 2 down, 3 left); walls included. "
                        "Decode: np.frombuffer(value, '<f4').reshape(...)", storage=PLAIN),
             ))

TABLES = {t.name: t for t in (STEPS, EPISODES, MAPS)}


# ----------------------------------------------------------------------------- dtype conversions

def _pa_type(col: Column, step_floats: str) -> pa.DataType:
    if col.dtype == pl.String:
        # Written as Arrow dictionary arrays: a constant column costs a few bytes per row group.
        return pa.dictionary(pa.int32(), pa.string())
    if col.half and step_floats == "float16":
        return pa.float16()
    return {pl.Int8: pa.int8(), pl.Int16: pa.int16(), pl.Int32: pa.int32(), pl.Int64: pa.int64(),
            pl.UInt8: pa.uint8(), pl.Float32: pa.float32(), pl.Float64: pa.float64(), pl.Boolean: pa.bool_(),
            pl.Binary: pa.large_binary()}[col.dtype]


def arrow_schema(table: Table, n_teachers: int, step_floats: str = "float16") -> pa.Schema:
    return pa.schema([pa.field(c.name, _pa_type(c, step_floats)) for c in table.expanded(n_teachers)])


def polars_schema(table: Table, n_teachers: int) -> pl.Schema:
    """The schema readers return (float16 columns read back as Float32)."""
    return pl.Schema({c.name: c.dtype for c in table.expanded(n_teachers)})


def writer_options(table: Table, n_teachers: int) -> dict:
    """pyarrow.parquet.ParquetWriter keyword arguments for the table's encodings."""
    cols = table.expanded(n_teachers)
    encodings = {c.name: {DELTA: "DELTA_BINARY_PACKED", SPLIT: "BYTE_STREAM_SPLIT"}[c.storage]
                 for c in cols if c.storage in (DELTA, SPLIT)}
    return dict(
        use_dictionary=[c.name for c in cols if c.storage == DICTIONARY],
        column_encoding=encodings or None,
        # Statistics let a glob scan skip files and row groups by key or episode; a map blob has none worth keeping.
        write_statistics=[c.name for c in cols if c.dtype != pl.Binary],
    )


# ----------------------------------------------------------------------------- run folder documents

MANIFEST_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("schema_version", "int", f"version of this store layout ({SCHEMA_VERSION})"),
    ("run_id", "str", "the run id (also the folder name)"),
    ("experiment", "str", "experiment (the parent folder name)"),
    ("seed", "int", "run seed"),
    ("status", "str", "running | complete | failed; only complete runs are results"),
    ("outcome", "str", "engine result: converged | fixed_episodes | max_episodes | failed (null while running)"),
    ("key", "dict", "the key column values every table carries"),
    ("config", "dict", "the full resolved config (tirl_core.config.to_dict)"),
    ("episodes", "int", "episodes run"),
    ("total_steps", "int", "environment steps run"),
    ("converged", "bool", "the success streak was reached"),
    ("final_streak", "int", "consecutive successful episodes at the end"),
    ("wall_time_s", "float", "engine wall time of the run (seconds)"),
    ("error", "str", "the failure, one line (failed runs)"),
    ("started", "str", "ISO time the run started (UTC)"),
    ("finished", "str", "ISO time the run ended (UTC)"),
    ("host / pid / pid_start", "str / int / int", "the writing process (tells a live run from a killed one)"),
    ("versions", "dict", "python, numpy, numba, pyarrow, polars, rerun-sdk versions"),
    ("git", "dict", "commit and dirty flag of the source tree, when it is a git checkout"),
    ("writers", "dict", "per writer: its options and what it wrote (files, bytes, step selection of the recording)"),
)

MAZE_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("size", "int", "edge n of the maze"),
    ("model", "str", "wall model: thin (walls between cells, every cell a state) or cells (walls are cells)"),
    ("walls", "list[str]", "n rows of '#' (wall cell) and '.' (free)"),
    ("edge_walls", "list[str]", "n rows of one digit per cell: 1 a wall on its east side, 2 on its south side, 3 both"),
    ("optimal_actions", "list[str]", "n rows of one hex digit per cell: bit a set when action a is optimal there"),
    ("start / goal", "[row, col]", "start and goal cells"),
    ("optimal_path", "list[[row, col]]", "one shortest path from start to goal"),
    ("teachers[k].name", "str", "teacher label"),
    ("teachers[k].zones", "list[dict]", "resolved zone geometries (square: row, col, edge; diagonal: width, offset; mask: cells)"),
    ("teachers[k].zone_mask", "list[str]", "n rows of 'z' (inside a zone) and '.'"),
    ("teachers[k].schedule", "list[dict]", "phases: start_episode, end_episode (exclusive, null = open), behaviour, "
                                           "zones_active (the zones are wrong only in erroneous phases)"),
    ("teachers[k].p_instruction / p_feedback", "float", "probability per step of an instruction / a feedback"),
    ("teachers[k].zone_report", "dict", "cells, path_cells (optimal-path cells inside the zones), optimal_length, "
                                        "avoiding_length and detour_cost (null when no route avoids the zones)"),
)

# Rerun entity paths (the recording sink logs exactly these; {k} = teacher index).
RERUN_ENTITIES: tuple[tuple[str, str, str, str], ...] = (
    ("/config", "TextDocument", "static", "the resolved config (TOML-like markdown)"),
    ("/notes", "TextDocument", "static", "what the recording holds: step-level selection, budget, precision"),
    ("/maze/walls", "Image (RGBA)", "static", "wall cells dark, free cells transparent"),
    ("/maze/wall_lines", "LineStrips2D", "static", "walls between cells and the outer border, as lines over the cell grid"),
    ("/maze/optimal_path", "LineStrips2D", "static", "the optimal path through cell centres"),
    ("/maze/zones/t{k}", "Boxes2D", "static", "teacher k's erroneous zones, in the teacher's colour, schedule in the label"),
    ("/maze/start_goal", "Points2D", "static", "start and goal cells"),
    ("/maze/trust/t{k}", "Image (RGB)", "episode, step",
     "trust map of teacher k at the end of the episode on the dashboard's red-yellow-green scale "
     "(records.TRUST_SCALE, 0 red to 1 green), cells not visited yet grey"),
    ("/maze/value", "DepthImage", "episode, step", "critic V at the end of the episode, viridis in [0, 1]"),
    ("/maze/trajectory", "LineStrips2D", "episode, step", "the episode's path (episodes with step data only)"),
    ("/maze/agent", "Points2D", "step", "agent cell per step; class id = who chose the action (0 actor, k+1 teacher k)"),
    ("/h/t{k}/values", "DepthImage (2n x 2n)", "episode, step",
     "H_k at the end of the episode, one maze-shaped quadrant per action: top-left up, top-right right, "
     "bottom-left down, bottom-right left; colormap cyan-to-yellow in +-1/(1-gamma_teacher)"),
    ("/h/t{k}/quadrants", "Boxes2D", "static", "the four quadrants, labelled with their action"),
    ("/curves/episode_length/steps", "Scalars", "episode, step", "episode length"),
    ("/curves/episode_length/log10", "Scalars", "episode, step", "log10 of the episode length"),
    ("/curves/instructions/t{k}", "Scalars (2)", "episode, step", "instructions given, followed"),
    ("/curves/feedback/t{k}", "Scalars (2)", "episode, step", "positive, negative feedback"),
    ("/curves/trust/t{k}", "Scalars (2 or 1)", "episode, step",
     "mean trust inside, outside the zones (outside only for a teacher without zone)"),
)


# ----------------------------------------------------------------------------- rendering

def _cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def _dtype_text(col: Column) -> str:
    text = str(col.dtype)
    if col.half:
        text += " (stored Float16 by default)"
    if col.null_for_nan:
        text += ", null = n/a"
    return text


def _table_markdown(table: Table) -> list[str]:
    out = [f"### {table.name}.parquet: {table.title}", "", table.about[0].upper() + table.about[1:] + ".", "",
           "| column | dtype | encoding | meaning |", "|---|---|---|---|"]
    for c in table.columns:
        if c in KEY_COLUMNS:
            continue
        out.append(f"| `{c.name}` | {_dtype_text(c)} | {c.storage} | {_cell(c.meaning)} |")
    out.append("")
    return out


def render_markdown() -> str:
    """docs/schema.md, generated from this module."""
    lines = [
        "# Run store schema",
        "",
        "<!-- generated by `python -m tirl_logging > docs/schema.md`; edit tirl_logging/schema.py instead -->",
        "",
        f"Schema version {SCHEMA_VERSION}. Per-teacher columns exist once per teacher, suffixed `_t{{k}}` "
        "(`trust_t0`, `trust_t1`, ...): runs with different numbers of teachers have different columns, and "
        "`tirl_logging.open_store(root).steps()` / `.episodes()` / `.maps()` scan them together (a missing "
        "teacher's columns read as null).",
        "",
        "## Layout",
        "",
        "```",
        "runs/<experiment>/<run_id>/",
        "  run.json          manifest (below); status running | complete | failed",
        "  maze.json         walls, start, goal, optimal path, every teacher's zones and schedule",
        "  steps.parquet     every environment step",
        "  episodes.parquet  one row per episode",
        "  maps.parquet      per (episode, teacher) trust and H; per episode V and policy",
        "  recording.rrd     the Rerun recording with its default blueprint",
        "runs/<experiment>/.tmp-<run_id>-<pid>/   a run being written (or killed while written)",
        "```",
        "",
        "A run is written into `.tmp-<run_id>-<pid>/` (manifest `status: running` from the first moment) and "
        "renamed into place by one `rename` once every file is closed and the manifest says `complete`. While "
        "written, tables are named `*.parquet.part`; a failed run keeps them as `*.parquet.partial` (readable, "
        "but never matched by a `*/steps.parquet` glob). A folder is a result only if it is not hidden and its "
        "manifest says `complete`; readers list the others with their status (`running`, `failed`, or `stale` "
        "for a run whose writing process is gone).",
        "",
        "## Key columns (every table)",
        "",
        "Every table starts with these columns, constant within a run and dictionary-encoded, so one "
        "`pl.scan_parquet(\"runs/*/*/episodes.parquet\")` answers cross-run questions without joins.",
        "",
        "| column | dtype | meaning |", "|---|---|---|",
    ]
    lines += [f"| `{c.name}` | {c.dtype} | {_cell(c.meaning)} |" for c in KEY_COLUMNS]
    lines += ["", "## Tables", ""]
    for table in TABLES.values():
        lines += _table_markdown(table)
    lines += [
        "### Map layout",
        "",
        "| map | teacher | shape | meaning |", "|---|---|---|---|",
        *[f"| `{k}` | {who} | {shape} | {meaning} |" for k, (who, shape, meaning) in MAP_KINDS.items()],
        "",
        "One row holds one whole table as a float32 blob, so an animation of a teacher's trust over the "
        "run is one filtered read (`map == 'trust'`, `teacher == k`, sorted by `episode`) whose bytes are "
        "already the (episodes, n, n) array (`Store.trust_maps`: no per-cell or per-element work). A blob "
        "rather than a Parquet list because a list column carries repetition levels per element, which cost "
        "more to write than the values themselves. Row groups hold 16 episodes, so a single episode is read "
        "through the `episode` statistics. Unchanged cells (walls, unvisited states) repeat between "
        "consecutive episodes and zstd removes them: about 25x smaller than the raw tables on the 60x60 "
        "presets. Maps are written for every episode by default (`ParquetSink(maps_every=N)` keeps every "
        "N-th episode and the last one).",
        "",
        "## Encodings and precision",
        "",
        "Parquet files are written by pyarrow with zstd (level 3), step row groups of 262,144 rows "
        "(100k-1M), step data buffered in the chunks the kernel hands over and written by a background "
        "thread.",
        "",
        "- `dictionary`: RLE_DICTIONARY. Small integer codes and the constant key columns cost almost nothing.",
        "- `delta`: DELTA_BINARY_PACKED for counters and states (consecutive states differ by 0, +-1 or +-n).",
        "- `byte_stream_split`: BYTE_STREAM_SPLIT for floats, which lets zstd compress their exponent bytes.",
        "- `plain`: booleans (bit-packed) and the map blobs.",
        "- Step-level floats (`td_agent`, `trust_t{k}`, `td_teacher_t{k}`) are stored as IEEE float16 by "
        "default and read back as Float32: 11 significant bits, relative error <= 2^-11 (4.9e-4); trust in "
        "[0.5, 1] to within 2.4e-4; magnitudes below 6.1e-5 (subnormal) to within 3e-8 absolute. The decisions "
        "themselves are exact (`chooser`, `followed_t{k}`, `trust_updates_t{k}`), as are the maps and the "
        "episode table (float32 / float64). `ParquetSink(step_floats='float32')` stores them exactly "
        "(the manifest records the choice under `writers.parquet.step_floats`).",
        "- `td_teacher_t{k}` is null where the engine writes NaN (no H update applies): polars aggregations skip it.",
        "",
        "## run.json",
        "",
        "| field | type | meaning |", "|---|---|---|",
        *[f"| `{n}` | {t} | {m} |" for n, t, m in MANIFEST_FIELDS],
        "",
        "## maze.json",
        "",
        "| field | type | meaning |", "|---|---|---|",
        *[f"| `{n}` | {t} | {m} |" for n, t, m in MAZE_FIELDS],
        "",
        "## recording.rrd (Rerun)",
        "",
        "Recording id = run id, application id `tirl`. Cell (row, col) spans [col, col+1] x [row, row+1] in "
        "2-D view coordinates. Timelines: `episode` (per-episode data, logged at the episode index) and "
        "`step` (global step; per-episode data is also logged at the step where the next episode starts).",
        "",
        "| entity | archetype | timelines | content |", "|---|---|---|---|",
        *[f"| `{p}` | {a} | {t} | {c} |" for p, a, t, c in RERUN_ENTITIES],
        "",
        "Size budget: step-level data (`/maze/agent`, `/maze/trajectory`) is kept for at most "
        "`RerunSink(step_budget=500_000)` steps (about 8 MB). Runs within the budget keep every step. Longer runs (a "
        "no-teacher 60x60 run has 3-4 M steps) keep the first episodes while they fit in half the budget "
        "(episode 0 always, cut to half the budget if longer) and the last episodes that fit in the rest; "
        "per-episode data (maps, curves) is kept for every episode. The selection is written into the "
        "recording (`/notes`) and the manifest (`writers.rerun`).",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    print(render_markdown(), end="")
