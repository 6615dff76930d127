"""Every column of the run store, once: name, dtype, meaning, and how it is stored.

The step table is built from ``tirl_core.spec.records`` (the kernel's own column list) plus storage
facts added here; the episode and map tables and the key columns every table carries are defined
here. Writers (``parquet_sink``), readers (``store``) and the DuckDB views (``query``) take their
schemas, quantization and derived columns from this module, and ``docs/schema.md`` is rendered
from it (``schema_doc``)::

    python -m tirl_logging > docs/schema.md

A test fails when the file and this module disagree.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import polars as pl
import pyarrow as pa

from tirl_core.spec import records
from tirl_core.spec.records import COUNTER_NAMES
from tirl_core.spec.config import ReadingConfig, RunConfig

SCHEMA_VERSION = 2
# What changed in each version, for the one-line hint readers give about a run of another version.
SCHEMA_HISTORY = {
    1: "float16 step columns written with BYTE_STREAM_SPLIT (DuckDB cannot read them) and maps as float32 blobs",
    2: "quantized float32 step columns; next_state, followed and the key columns of steps and maps given back "
       "by readers; maps as float16 rows of the values that changed per episode",
}

# Storage choices (see docs/schema.md, "Encodings and precision").
DICTIONARY = "dictionary"    # RLE_DICTIONARY: few distinct values, constant key columns
DELTA = "delta"              # DELTA_BINARY_PACKED: monotone or slowly varying integers
SPLIT = "byte_stream_split"  # BYTE_STREAM_SPLIT: float32 only (DuckDB reads no other split type)
PLAIN = "plain"              # booleans (bit-packed) and float16 map values

STEP_FLOAT_CHOICES = ("quantized", "float32")


@dataclass(frozen=True)
class Quantum:
    """Rounding of a float column before it is stored (as float32, so every reader gets Float32).

    Values keep ``mantissa_bits`` significant bits; below ``2**(floor_exp + mantissa_bits)`` they
    are multiples of ``2**floor_exp`` instead. Error bound: ``max(|x| * 2**-(mantissa_bits + 1),
    2**(floor_exp - 1))``. ``floor_of`` names a config threshold: the floor is then the largest
    power of two <= threshold / 100, so a gate comparison is off only within 1 % of the threshold.
    """

    mantissa_bits: int
    floor_exp: int | None = None
    floor_of: str | None = None      # "agent.delta_agent_threshold"

    def resolve(self, cfg: RunConfig | None) -> tuple[int, int]:
        """(mantissa_bits, floor_exp) for a run."""
        if self.floor_of is None:
            return self.mantissa_bits, int(self.floor_exp)
        section, name = self.floor_of.split(".")
        threshold = float(getattr(getattr(cfg, section), name)) if cfg is not None else 0.0
        exp = math.floor(math.log2(threshold / 100)) if threshold > 0 else -40
        return self.mantissa_bits, max(-40, min(-7, exp))

    def text(self) -> str:
        m = self.mantissa_bits
        if self.floor_of is None:
            return f"{m} significant bits, multiples of 2^{self.floor_exp}; error <= 2^{self.floor_exp - 1}"
        return (f"{m} significant bits (relative error <= 2^-{m + 1}); below 2^{m} floors, multiples of the floor "
                f"(absolute error <= floor/2), floor = largest power of two <= {self.floor_of} / 100")


def quantize(values: np.ndarray, mantissa_bits: int, floor_exp: int) -> np.ndarray:
    """float32 values rounded as ``Quantum`` describes (round half to even; NaN and inf kept)."""
    x = np.ascontiguousarray(values, dtype=np.float32)
    bits = x.view(np.uint32)
    shift = np.uint32(23 - mantissa_bits)
    half = np.uint32((1 << (23 - mantissa_bits - 1)) - 1)
    odd = (bits >> shift) & np.uint32(1)
    rounded = (((bits + half + odd) >> shift) << shift).view(np.float32)
    floor = np.float32(2.0 ** floor_exp)
    with np.errstate(invalid="ignore", over="ignore"):  # huge values (a diverging run) take the other branch
        small = np.abs(x) < np.float32(2.0 ** (floor_exp + mantissa_bits))
        out = np.where(small, np.rint(x / floor) * floor, rounded)
    return np.where(np.isfinite(x), out, x).astype(np.float32, copy=False)


def quantum_error_bound(values: np.ndarray, mantissa_bits: int, floor_exp: int) -> np.ndarray:
    """The documented bound on |stored - exact| for each value."""
    return np.maximum(np.abs(values) * 2.0 ** -(mantissa_bits + 1), 2.0 ** (floor_exp - 1))


@dataclass(frozen=True)
class GiveBack:
    """A column readers compute instead of reading it from disk, the same in SQL and in polars.

    ``partial``: the column is on disk where it cannot be derived and null elsewhere; readers fill the
    nulls. ``{k}`` in ``sql`` is the teacher index."""

    sql: str
    polars: Callable[[int | None], pl.Expr]
    partial: bool = False


@dataclass(frozen=True)
class Column:
    """One column. ``name`` holds ``{k}`` for per-teacher columns (``trust_t{k}``)."""

    name: str
    dtype: pl.DataType           # the dtype readers return
    meaning: str
    storage: str = DICTIONARY
    quantum: Quantum | None = None   # float columns rounded before storage (unless step_floats='float32')
    half: bool = False           # map values: stored as float16, read back as Float32
    null_for_nan: bool = False   # the engine's NaN ("does not apply") is stored as null
    give_back: GiveBack | None = None
    source: tuple = ()           # episodes: where the sink takes the value (summary attribute, indexes)
    teacher: int | None = None   # set by Table.expanded for per-teacher columns

    @property
    def per_teacher(self) -> bool:
        return "{k}" in self.name

    @property
    def on_disk(self) -> bool:
        return self.give_back is None or self.give_back.partial


@dataclass(frozen=True)
class Table:
    name: str        # file stem: steps.parquet
    title: str
    about: str
    columns: tuple[Column, ...]
    # Key columns in the file; readers join the others from the manifests. A constant column costs
    # ~1.5 ms per 262,144 rows to encode (measured): the 14 of them were half of a step row group.
    keys_in_file: tuple[str, ...] = ()

    def expanded(self, n_teachers: int) -> list[Column]:
        """Columns for n teachers; each run of per-teacher columns is grouped by teacher
        (instruction_t0, feedback_t0, ..., instruction_t1, ...), the order of records.py."""
        return list(_expanded(self, n_teachers))

    def names(self, n_teachers: int) -> list[str]:
        return [c.name for c in _expanded(self, n_teachers)]

    def stored(self, n_teachers: int) -> list[Column]:
        """The columns in the file, in file order."""
        return list(_stored(self, n_teachers))

    @property
    def joined_keys(self) -> list[Column]:
        """Key columns readers give back from the runs' manifests."""
        return [c for c in KEY_COLUMNS if c.name not in self.keys_in_file]


# A table's columns for n teachers, made once: every read of a run's file asks for them (its check,
# its scan's schema), and building them compares and copies column records (~a fifth of the per-run
# metrics of a store read afresh).
@functools.lru_cache(maxsize=None)
def _expanded(table: Table, n_teachers: int) -> tuple[Column, ...]:
    out, block = [], []
    for col in table.columns + (None,):
        if col is not None and col.per_teacher:
            block.append(col)
            continue
        for k in range(n_teachers):
            out += [dataclasses.replace(b, name=b.name.format(k=k), teacher=k) for b in block]
        block = []
        if col is not None:
            out.append(col)
    return tuple(out)


@functools.lru_cache(maxsize=None)
def _stored(table: Table, n_teachers: int) -> tuple[Column, ...]:
    return tuple(c for c in _expanded(table, n_teachers)
                 if c.on_disk and (c not in KEY_COLUMNS or c.name in table.keys_in_file))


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
    Column("error_model", pl.String,
           "every teacher's error model (teachers.N.error.model) joined by '+' ('none' without teacher)"),
    Column("error_setup", pl.String,
           "every teacher's error model with its parameters, joined by '+': 'mistake(eps=0.2)', 'zone/feedback' "
           "('none' without teacher)"),
    Column("maze_size", pl.Int16, "edge of the square maze in cells (0 for a gym:<ID> env)"),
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
        "error_model": "+".join(t.error.model for t in cfg.teachers) or "none",
        "error_setup": "+".join(records.error_label(t.error) for t in cfg.teachers) or "none",
        "maze_size": 0 if cfg.env.is_gym else int(cfg.maze.size),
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


# The next row's state within the episode; the file keeps next_state itself at each episode's last
# step (and wherever else the next row does not give it). Partitioned by (run_id, episode), so a
# filter on run_id or episode still reaches the Parquet scan (polars and DuckDB push it through).
NEXT_STATE = GiveBack("coalesce(next_state, lead(state) over (partition by run_id, episode order by step))",
                      lambda k: pl.coalesce(pl.col("next_state"),
                                            pl.col("state").shift(-1).over(["run_id", "episode"], order_by="step")),
                      partial=True)
# Null for a run without teacher k (its instruction column is missing, so null) in a cross-run scan.
FOLLOWED = GiveBack("(case when instruction_t{k} is not null then chooser = {k} end)",
                    lambda k: pl.when(pl.col(f"instruction_t{k}").is_not_null()).then(pl.col("chooser") == k))

# Storage facts about the kernel's columns, by name. The columns themselves come from records.py.
STEP_STORAGE: dict[str, dict] = {
    "step": {"storage": DELTA},
    "global_step": {"storage": DELTA},
    "state": {"storage": DELTA},       # consecutive states differ by 0, +-1 or +-size
    "next_state": {"storage": DELTA, "give_back": NEXT_STATE},
    "td_agent": {"storage": SPLIT, "quantum": Quantum(7, floor_of="agent.delta_agent_threshold")},
    "trust": {"storage": SPLIT, "quantum": Quantum(9, floor_exp=-9)},
    "td_teacher": {"storage": SPLIT, "quantum": Quantum(7, floor_of="agent.delta_teacher_threshold"),
                   "null_for_nan": True},
    "in_zone": {"storage": PLAIN},
    "terminal": {"storage": PLAIN},
    "followed": {"storage": PLAIN, "give_back": FOLLOWED},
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
              KEY_COLUMNS + _step_columns(), keys_in_file=("run_id",))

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

# Counts split by where the step's state lies; computed per row group from the step columns.
ZONE_SPLIT = {
    "steps": "steps taken from a state",
    "instructions": "instructions given at a state",
    "followed": "instructions followed at a state",
    "feedback_pos": "positive feedback on an action taken from a state",
    "feedback_neg": "negative feedback on an action taken from a state",
}

K = "k"  # in a column's source: the teacher index
ZONE_COUNTS = "zone_counts"  # a source the Parquet sink computes (per episode, teacher, ZONE_SPLIT, in/out)


def _episode_columns() -> tuple[Column, ...]:
    cols = [
        Column("episode", pl.Int32, "episode index, 0-based", source=("episode",)),
        Column("length", pl.Int64, "steps in the episode", source=("length",)),
        Column("success", pl.Boolean, "the goal was reached within size^2 steps", storage=PLAIN, source=("success",)),
        Column("reached_goal", pl.Boolean, "the goal was reached (false: cut after step_cut_factor * size^2 steps)",
               storage=PLAIN, source=("reached_goal",)),
        Column("return", pl.Float64, "sum of environment rewards of the episode", storage=SPLIT,
               source=("episode_return",)),
        Column("steps_total", pl.Int64,
               "steps of the run up to the end of this episode (global_step of its last step + 1)",
               storage=DELTA, source=("steps_total",)),
        Column("wall_time_s", pl.Float64, "wall time of the episode in the engine (seconds)", storage=SPLIT,
               source=("wall_time_s",)),
    ]
    for i, name in enumerate(COUNTER_NAMES):
        cols.append(Column(f"{name}_t{{k}}", pl.Int64, f"teacher k: {COUNTER_MEANINGS[name]} (engine counter)",
                           source=("counters", K, i)))
    for i, (name, meaning) in enumerate(ZONE_SPLIT.items()):
        cols.append(Column(f"{name}_in_zone_t{{k}}", pl.Int64, f"teacher k: {meaning} inside the teacher's zones",
                           source=(ZONE_COUNTS, K, i, 0)))
        cols.append(Column(f"{name}_out_zone_t{{k}}", pl.Int64, f"teacher k: {meaning} outside the teacher's zones",
                           source=(ZONE_COUNTS, K, i, 1)))
    cols += [
        Column("phase_t{k}", pl.Int16, "teacher k: index of the schedule phase in force (0-based)",
               source=("phase", K)),
        Column("behaviour_t{k}", pl.String, "teacher k: behaviour in force: expert, erroneous or silent",
               source=("behaviour", K)),
        Column("trust_in_zone_t{k}", pl.Float64,
               "teacher k: mean trust over free cells inside the zones at the end of the episode (null without zone)",
               storage=SPLIT, null_for_nan=True, source=("trust_in_zone", K)),
        Column("trust_out_zone_t{k}", pl.Float64,
               "teacher k: mean trust over free cells outside the zones at the end of the episode", storage=SPLIT,
               null_for_nan=True, source=("trust_out_zone", K)),
    ]
    return tuple(cols)


EPISODES = Table("episodes", "Episodes", "one row per episode", KEY_COLUMNS + _episode_columns(),
                 keys_in_file=tuple(c.name for c in KEY_COLUMNS))

# ----------------------------------------------------------------------------- maps

# kind -> (teacher, one value per action, shape, meaning)
MAP_KINDS = {
    "trust": ("per teacher", False, "(rows, cols)", "trust map T_k(s) at the end of the episode"),
    "h": ("per teacher", True, "(rows, cols, actions)", "teacher value H_k(s, a) at the end of the episode"),
    "v": ("teacher = -1", False, "(rows, cols)", "critic V(s) at the end of the episode"),
    "policy": ("teacher = -1", True, "(rows, cols, actions)", "actor policy pi(a | s) at the end of the episode"),
}


def map_width(kind: str, n_actions: int) -> int:
    """Values per cell of a map: one, or one per action."""
    return n_actions if MAP_KINDS[kind][1] else 1


def _map_columns() -> tuple[Column, ...]:
    return (
        Column("episode", pl.Int32, "episode the value was taken at (after its last step)"),
        Column("map", pl.String, "which table: " + ", ".join(MAP_KINDS)),
        Column("teacher", pl.Int8, "teacher index for trust and h; -1 for v and policy"),
        Column("size", pl.Int16, "maze edge n: cell = row * n + col (a gym env: its square grid's edge, else 0: "
                                 "maze.json's shape and env.n_actions)"),
        Column("cell", pl.Int32, "state s (row * size + col on the maze)", storage=DELTA),
        Column("action", pl.Int8, "h and policy: the action (maze: 0 up, 1 right, 2 down, 3 left); null for trust "
                                  "and v"),
        Column("value", pl.Float32, "the table's value (float16 on disk: relative error <= 2^-11)", storage=PLAIN,
               half=True),
    )


MAPS = Table("maps", "Maps",
             "one row per value of a learned table that changed since the episode before: the table at the end of "
             "an episode is, per cell (and action), the value of its latest row at or before that episode",
             KEY_COLUMNS + _map_columns(), keys_in_file=("run_id",))

TABLES = {t.name: t for t in (STEPS, EPISODES, MAPS)}


# ----------------------------------------------------------------------------- dtype conversions

def _pa_type(col: Column) -> pa.DataType:
    if col.dtype == pl.String:
        # Written as Arrow dictionary arrays: a constant column costs a few bytes per row group.
        return pa.dictionary(pa.int32(), pa.string())
    if col.half:
        return pa.float16()
    return {pl.Int8: pa.int8(), pl.Int16: pa.int16(), pl.Int32: pa.int32(), pl.Int64: pa.int64(),
            pl.UInt8: pa.uint8(), pl.Float32: pa.float32(), pl.Float64: pa.float64(), pl.Boolean: pa.bool_()}[col.dtype]


def arrow_schema(table: Table, n_teachers: int) -> pa.Schema:
    """The schema of the file (stored columns only)."""
    return pa.schema([pa.field(c.name, _pa_type(c)) for c in table.stored(n_teachers)])


def polars_schema(table: Table, n_teachers: int, *, stored: bool = False) -> pl.Schema:
    """The schema readers return (``stored``: only the columns in the file, as readers request them:
    float16 map values as Float32)."""
    cols = table.stored(n_teachers) if stored else table.expanded(n_teachers)
    return pl.Schema({c.name: c.dtype for c in cols})


def writer_options(table: Table, n_teachers: int) -> dict:
    """pyarrow.parquet.ParquetWriter keyword arguments for the table's encodings."""
    cols = table.stored(n_teachers)
    encodings = {c.name: {DELTA: "DELTA_BINARY_PACKED", SPLIT: "BYTE_STREAM_SPLIT"}[c.storage]
                 for c in cols if c.storage in (DELTA, SPLIT)}
    split_floats = all(c.dtype in (pl.Float32, pl.Float64) for c in cols if c.storage == SPLIT)
    assert split_floats, "BYTE_STREAM_SPLIT only on float32/float64: DuckDB reads no other split type"
    return dict(
        use_dictionary=[c.name for c in cols if c.storage == DICTIONARY],
        column_encoding=encodings or None,
        # Statistics let a glob scan skip files and row groups by key or episode; map values have none worth keeping.
        write_statistics=[c.name for c in cols if not c.half],
    )


def quanta(cfg: RunConfig | None, n_teachers: int) -> dict[str, tuple[int, int]]:
    """column -> (mantissa_bits, floor_exp) of a run's quantized step columns."""
    return {c.name: c.quantum.resolve(cfg) for c in STEPS.stored(n_teachers) if c.quantum is not None}


def incompatible_hint(version) -> str:
    """One line: why a run of another schema version is not read, and what to do."""
    what = SCHEMA_HISTORY.get(version, "an unknown layout") if isinstance(version, int) else "no schema version"
    return (f"written with store schema version {version!r} ({what}); this reader reads version {SCHEMA_VERSION}: "
            "re-run it (tirl sweep / tirl reproduce with the same arguments redo such runs)")


# ----------------------------------------------------------------------------- run folder documents

MANIFEST_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("schema_version", "int", f"version of this store layout ({SCHEMA_VERSION})"),
    ("run_id", "str", "the run id (also the folder name)"),
    ("experiment", "str", "experiment (the parent folder name)"),
    ("seed", "int", "run seed"),
    ("status", "str", "running | complete | failed; only complete runs are results"),
    ("outcome", "str", "engine result: converged | fixed_episodes | max_episodes | trapped | diverged | stopped (a "
                       "step-wise session closed by its caller first) | failed (null while running)"),
    ("diverged", "str", "outcome diverged: the learned table that stopped being finite, and after which episode"),
    ("key", "dict", "the key column values every table carries"),
    ("config", "dict", "the full resolved config (tirl_core.spec.config.to_dict)"),
    ("n_teachers", "int", "number of teachers (the per-teacher columns _t0 .. _t{n-1})"),
    ("column_names", "list[str]", "the step columns the engine wrote"),
    ("episodes", "int", "episodes run"),
    ("total_steps", "int", "environment steps run"),
    ("converged", "bool", "the success streak was reached"),
    ("final_streak", "int", "consecutive successful episodes at the end"),
    ("wall_time_s", "float", "engine wall time of the run (seconds)"),
    ("error", "str", "the failure, one line (failed runs)"),
    ("logging_errors", "list[str]", "writers that failed besides the run's own failure"),
    ("started", "str", "ISO time the run started (UTC)"),
    ("finished", "str", "ISO time the run ended (UTC)"),
    ("host / pid / pid_start", "str / int / int", "the writing process (tells a live run from a killed one)"),
    ("versions", "dict", "python, numpy, numba, pyarrow, polars, rerun-sdk versions"),
    ("git", "dict", "commit and dirty flag of the source tree, when it is a git checkout"),
    ("writers", "dict", "per writer: its options and what it wrote (files, bytes, step selection of the recording)"),
    ("shared", "dict", "a shared run only: {trajectory: the stored trajectory id, key: its trajectory key}; its "
                       "steps are that trajectory's (see Shared runs), it has no steps.parquet of its own"),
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
    ("teachers[k].zones", "list[dict]",
     "resolved zone geometries (square: row, col, edge; diagonal: width, offset; mask: cells)"),
    ("teachers[k].zone_mask", "list[str]", "n rows of 'z' (inside a zone) and '.'"),
    ("teachers[k].schedule", "list[dict]", "phases: start_episode, end_episode (exclusive, null = open), behaviour, "
                                           "zones_active (the zones are wrong only in erroneous phases)"),
    ("teachers[k].p_instruction / p_feedback", "float", "probability per step of an instruction / a feedback"),
    ("teachers[k].zone_report", "dict", "cells, path_cells (optimal-path cells inside the zones), optimal_length, "
                                        "avoiding_length and detour_cost (null when no route avoids the zones)"),
    ("teachers[k].error", "dict",
     "the error model: model, label (as the error_setup key column) and its config table (teachers.N.error)"),
    ("teachers[k].correctness", "list[dict]",
     "the teacher's true correctness, the probability that its instruction at a cell is optimal (1 in expert and "
     "silent phases), over the run: segments {start_episode, values}, each in force until the next; values = "
     "base64 of zlib-compressed little-endian float32 (n, n) or the document's shape, row-major "
     "(tirl_logging.layout.decode_map)"),
    ("shape", "[rows, cols]", "a gym:<ID> env: its grid, or [1, S] without one (then every row-list above has that "
                              "shape, cell (0, s) is state s); absent for the maze ([size, size])"),
    ("env", "dict", "a gym:<ID> env (docs/gymnasium.md): id, kwargs, reward_scale, n_states, n_actions, action_names, "
                    "grid (null without one), cells (S start, G goal, H hole, X never entered), optimal_actions "
                    "(per state), stochastic, success_steps, cut_steps; absent for the maze"),
    ("layout", "dict", "how the states are drawn (tirl_core.spec.state_layout, every env; absent in stores written "
                       "before layouts: the grid above, one state per cell): kind (grid, factored, strip), rows, "
                       "cols, describe, kinds (rows of letters: . free, # wall, H hole, C cliff, ~ lava, o object, "
                       "space none), start, goals, cell (the drawing cell of each state; null when state s is cell s), "
                       "n_states, dims [{name, values}] and coords (each state's value of each; Taxi: passenger, "
                       "destination; Minigrid: direction, layer), marks [{cell, label}], edge_walls (thin walls, "
                       "as above), aggregate (the rule a cell several states share is drawn by)"),
)

# Rerun entity paths (the recording sink logs exactly these; {k} = teacher index).
RERUN_ENTITIES: tuple[tuple[str, str, str, str], ...] = (
    ("/config", "TextDocument", "static", "the resolved config (TOML-like markdown)"),
    ("/notes", "TextDocument", "static", "what the recording holds: step-level selections, budgets, precision"),
    ("/maze/walls", "Image (RGBA)", "static",
     "cells of the layout's kinds in their colour (walls, FrozenLake's holes, the cliff, lava; maze.json layout), "
     "free cells transparent. Every map below is drawn on the run's layout: a cell several states share "
     "(Taxi, Minigrid) shows the mean over its states visited so far"),
    ("/maze/marks", "Points2D", "static", "letters the layout draws on cells (Taxi's R G Y B, Minigrid's K key, D door)"),
    ("/maze/wall_lines", "LineStrips2D", "static",
     "walls between cells and the outer border, as lines over the cell grid"),
    ("/maze/optimal_path", "LineStrips2D", "static", "the optimal path through cell centres"),
    ("/maze/zones/t{k}", "Boxes2D", "static",
     "teacher k's erroneous zones, in the teacher's colour, schedule in the label"),
    ("/maze/start_goal", "Points2D", "static", "start and goal cells"),
    ("/maze/trust/t{k}", "Image (RGB)", "episode, step",
     "trust map of teacher k at the end of the episode on the dashboard's red-yellow-green scale "
     "(records.TRUST_SCALE, 0 red to 1 green), cells not visited yet grey"),
    ("/maze/value", "DepthImage (F16)", "episode, step", "critic V at the end of the episode, viridis in [0, 1]"),
    ("/maze/trajectory", "LineStrips2D", "episode, step", "the episode's path (episodes within step_budget; a step that bumps into a wall adds no point)"),
    ("/maze/agent", "Points2D", "step",
     "agent cell per step (episodes within agent_budget); class id = who chose the action (0 actor, k+1 teacher k)"),
    ("/h/t{k}/values", "DepthImage (2n x 2n, F16)", "episode, step",
     "H_k at the end of the episode, one layout-shaped tile per action, ceil(sqrt(A)) tiles to a row (the maze: "
     "top-left up, top-right right, bottom-left down, bottom-right left); colormap cyan-to-yellow in "
     "+-1/(1-gamma_teacher)"),
    ("/h/t{k}/quadrants", "Boxes2D", "static", "the tiles, labelled with their action"),
    ("/curves/episode_length/steps", "Scalars", "episode, step", "episode length"),
    ("/curves/episode_length/log10", "Scalars", "episode, step", "log10 of the episode length"),
    ("/curves/instructions/t{k}", "Scalars (2)", "episode, step", "instructions given, followed"),
    ("/curves/feedback/t{k}", "Scalars (2)", "episode, step", "positive, negative feedback"),
    ("/curves/trust/t{k}", "Scalars (2 or 1)", "episode, step",
     "mean trust inside, outside the zones (outside only for a teacher without zone)"),
)
