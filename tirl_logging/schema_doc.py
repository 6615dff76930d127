"""docs/schema.md, rendered from ``tirl_logging.schema`` (``python -m tirl_logging > docs/schema.md``).

The tables come from the schema; the prose around them states the storage decisions and the
measurements behind them (bench/bench_logging.py, bench/bench_maps_layout.py, bench/bench_partitioning.py).
"""

from __future__ import annotations

import numpy as np

from tirl_core.spec.signal_log import SIGNAL_COLUMNS

from .catalog import COMPACT_AFTER
from .query import QUERY_MEMORY, QUERY_THREADS
from .schema import (KEY_COLUMNS, MANIFEST_FIELDS, MAP_KINDS, MAZE_FIELDS, RERUN_ENTITIES, SCHEMA_HISTORY,
                     SCHEMA_VERSION, TABLES, Column, Table)


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def _dtype_text(col: Column) -> str:
    text = str(col.dtype)
    if col.half:
        text += " (Float16 on disk)"
    if col.null_for_nan:
        text += ", null = n/a"
    return text


def _disk_text(col: Column) -> str:
    if col.give_back is None:
        text = col.storage
        if col.quantum is not None:
            text += f", quantized: {col.quantum.text()}"
        return _cell(text)
    how = f"`{_cell(col.give_back.sql)}`"
    if col.give_back.partial:
        return f"{col.storage}, partial: null where readers give back {how}"
    return f"not on disk: readers give back {how}"


def _table_markdown(table: Table) -> list[str]:
    keys = ("every key column" if not table.joined_keys else
            "key columns in the file: " + ", ".join(f"`{k}`" for k in table.keys_in_file) +
            "; readers and views join the others from the manifests")
    out = [f"### {table.name}.parquet: {table.title}", "", table.about[0].upper() + table.about[1:] + f" ({keys}).", "",
           "| column | dtype | on disk | meaning |", "|---|---|---|---|"]
    for c in table.columns:
        if c in KEY_COLUMNS:
            continue
        out.append(f"| `{c.name}` | {_dtype_text(c)} | {_disk_text(c)} | {_cell(c.meaning)} |")
    out.append("")
    return out


LAYOUT = [
    "## Layout",
    "",
    "```",
    "runs/<experiment>/<run_id>/",
    "  run.json          manifest (below); status running | complete | failed",
    "  maze.json         walls, start, goal, optimal path, every teacher's zones and schedule",
    "  steps.parquet     every environment step",
    "  episodes.parquet  one row per episode",
    "  maps.parquet      the learned tables (trust, H per teacher; V, policy) per cell, as changes per episode",
    "  recording.rrd     the Rerun recording with its default blueprint",
    "  progress.json     what the run published while in flight (tirl_logging/live.py), its last version",
    "  human_signals.parquet, counterpart.toml   a teaching session only (docs/human-teacher.md): below",
    "runs/<experiment>/.tmp-<run_id>-<pid>/   a run being written (or killed while written)",
    "runs/.sweeps/<sweep_id>.json   a sweep's grid, outcomes so far and state "
    "(running | complete | interrupted | failed)",
    "runs/.launches/                designs (config.toml + maze.txt) and launches of the dashboard's Launch view",
    "runs/.locks/                   run locks (<run_id>.lock) and the launch lock (.launch.lock)",
    "runs/.teach/<run_id>.json      the signal log of a teaching session in flight (or whose process died)",
    "runs/.trajectories/<trajectory_id>/   trajectory.json + steps.parquet: the steps shared runs read (below)",
    "runs/.catalog/                 the store's index of its settled run folders: catalog.parquet and "
    "delta-*.parquet (below)",
    "```",
    "",
    "`progress.json` is rewritten whole (write, then rename) at most once a second while the run trains: "
    "episodes so far, each episode's length, the mean trust in and out of each teacher's zones per episode, "
    "steps, wall time, the latest trust map of each teacher (base64 of zlib float32, NaN = no value: "
    "`layout.encode_map`, as maze.json's correctness) and "
    "where the run streams live (`live.grpc`, `live.web`). Readers: `Store.progress(run_id)`, and "
    "`Store.runs()` fills `episodes` / `total_steps` / `wall_time_s` of running runs from it.",
    "",
    "A run is written into `.tmp-<run_id>-<pid>/` (manifest `status: running` from the first moment) and "
    "renamed into place by one `rename` once every file is closed and the manifest says `complete`. While "
    "written, tables are named `*.parquet.part`; a failed run keeps them as `*.parquet.partial` (readable, "
    "but never matched by a `*/steps.parquet` glob). A folder is a result only if it is not hidden and its "
    "manifest says `complete`; readers list the others with their status (`running`, `failed`, `stale` "
    "for a run whose writing process is gone, `incompatible` for another schema version).",
    "",
    "A store is anyone's folder, so readers trust none of it (`tirl_logging/validate.py`): a run is its "
    "folder `<experiment>/<run_id>` (a manifest naming another run is `corrupt`); every field of the manifest "
    "and the maze document is checked for type and range before use; every file is opened below the store "
    "root without following a symlink (the writer refuses symlinked folders by the same rule), must be a "
    "regular file and is read up to a cap; every table of a complete run must be Parquet whose row groups "
    "all belong to that run and whose column statistics fit it. A run failing any check is listed `corrupt` "
    "with a one-line reason, never read as a result, and redone by a resumed sweep. A run whose learned "
    "values overflowed ends with the outcome `diverged` (a complete result up to the divergence). On a full "
    "disk the attempt's files are removed and the run is marked `failed` when its manifest still fits.",
    "",
    "**The catalog** (`tirl_logging/catalog.py`): checking a run costs ~3 ms (its manifest and every "
    "Parquet footer) and even a stat of each of its files ~7 system calls, so the store keeps an index of its "
    "settled run folders (complete, failed, of another schema version): one row per folder with what "
    "`Store.runs()` shows of it and its grid, and the folder's *stamp* when it was checked (the inode and "
    "mtime of the folder and the inode, size, mtime and type of every file a reader opens). Each finalized "
    "run appends a one-row `delta-*.parquet` (write, rename), a listing that checked folders the index "
    f"lacked appends theirs, and past {COMPACT_AFTER} deltas a listing folds them into `catalog.parquet` under "
    "`.catalog/.lock` (taken without waiting). **The trust rule.** A row stands for its folder only "
    "while the folder's stamp now is the row's and the row names the run the folder's name stands for (a "
    "row naming another run would hide that run from a reader asking for it by id): a listing stats each "
    "run folder and every file a reader "
    "opens (~8 calls a run instead of reading the manifest and every footer), and a folder the index "
    "lacks or whose stamp differs (copied in by hand, replaced, changed in place, written by an older "
    "version) is checked as before and catalogued again. A reader's first use of a catalogued run proves "
    "the stamp again and the folder's run.json against the row (run id, status), and the SQL views prove "
    "the stamps of the runs a statement reads before DuckDB opens their files: the folder may have "
    "changed since it was listed (one written again as another complete result than the connection "
    "listed, its grid, teachers or episodes changed, stops the statement with one line: connect again). "
    "On any difference the run is checked again from its folder, a one-line "
    "reason if it is no longer a result, and catalogued so (a corrupt run is then read from its folder at "
    "every listing). A sweep's resume takes a run as done while its row is complete and its folder's "
    "stamp is the row's. Running, stale and corrupt folders are read at every "
    "listing. The catalog is store content like the rest: a symlinked `.catalog` is neither followed nor "
    "written, an unreadable or mistyped catalog file is skipped (its runs checked from their folders) and "
    "removed at the next compaction, and a forged row's status and stamp are proven by the same "
    "first use (what else it says of its run, counts and config, is read as it stands). "
    "`tirl store reindex` rebuilds the index from the folders. An experiment folder never starts "
    "with a dot: `.catalog`, `.locks`, `.sweeps`, `.launches` and `.teach` are never listed as runs.",
    "",
    "**Not hive-partitioned** (`experiment=exp3/run_id=.../`), by measurement (`bench/bench_partitioning.py`, "
    "200 runs on 2 cores; median ms plain / hive): DuckDB, episodes of one experiment 137 / 120, steps of one "
    "run 77 / 48, all steps 94 / 104; polars 24 / 18, 20 / 3, 55 / 59. Hive folders only save the few tens "
    "of ms of opening the footers of files a filter rejects, and only for raw globs: the readers "
    "(`Store`, `tirl query`) already pick the files of complete runs from the manifests before opening "
    "any. Keeping the layout keeps every existing store and tool (sweep resume, dashboard) as they are.",
    "",
]

SHARED = [
    "## Shared runs",
    "",
    "A teacher that never speaks (sparsity 0, or a schedule of silent phases only) draws no random number, so a "
    "run whose teachers are all silent is, step for step, the run without them: in the paper grid Exp 1-4 at "
    "sparsity 0 and the no-teacher baseline of one seed are one trajectory. `tirl sweep` / `tirl reproduce` "
    "compute such a trajectory once (`tirl_core/engine/shared_runs.py`). Its *trajectory key* is the digest "
    "of the resolved config (seed, maze, env, agent, the `replay_*` reading fields, the step cut) without "
    "what cannot act: the experiment name, the silent teachers, the reading fields that act only through "
    "teachers' signals (`td_gate`, `no_feedback`, `trust_state`, `wrong_instruction`, `trust`) and the "
    "stopping fields (`train.episodes`, `success_streak`, `max_episodes`, `stop_after_cut_episodes`: they "
    "decide where a run stops, never what it does before). A run is shared only under a reading where a "
    "silent teacher's records are constants (`no_feedback = \"skip\"`, `trust` `model` or `off`); under "
    "`no_feedback = \"zero\"` or `trust = \"oracle\"` it is computed on its own, as is every run with a "
    "teacher that speaks and a grid point no other point shares a key with.",
    "",
    "The trajectory runs until every run of the group has stopped by its own rule (counted on its own "
    "episodes), so the longest (Exp 2's fixed 240 episodes) is computed once and each other run is its "
    "prefix. Its steps are stored once, in `runs/.trajectories/<trajectory_id>/steps.parquet` (`run_id` = "
    "the trajectory id, no teacher columns; `trajectory.json`: id, key, status, episodes, total steps, the "
    "computed config, versions), written in a hidden working folder and renamed into place before any run "
    "that reads it is complete. Every run of the group is still a run folder of its own experiment with "
    "its own manifest, maze, episodes, maps and recording, exactly as computed alone; its manifest says "
    "`\"shared\": {\"trajectory\": id, \"key\": key}` and it has no `steps.parquet`. Readers (`Store.steps`, "
    "the SQL `steps` view and every view built on it) give back its steps as the trajectory's rows of "
    "episodes `< episodes` of its manifest, `run_id` its own, and its silent teachers' columns added: "
    "`instruction` -1, `feedback` 0, `trust` 1, `td_teacher` null, `trust_updates` 0, `followed` false, "
    "`in_zone` its zones at the row's state (`records.SILENT_TEACHER_VALUES`). `tests/test_shared_runs.py` "
    "checks that this reads back bitwise as the run computed on its own. The reference is checked as every "
    "file: below the store root, no symlink, a complete trajectory of the same key at least as long as "
    "the run; a reference that does not check out makes the run `corrupt` with the reason, and a resumed "
    "sweep computes it again. `tirl runs` and the report's grid table say which runs are shared.",
    "",
]

READING = [
    "## Reading the store",
    "",
    "- **DuckDB**: `tirl query \"SQL\" --out runs [--format table|csv|parquet|json] [--to FILE]` runs SQL over "
    "ready views (`tirl_logging/query.py`): `runs` (one row per run: manifest, outcome, config flattened as "
    "`\"agent.tau\"`), `steps`, `episodes`, `maps` (per cell and episode), `map_changes` (the maps rows as "
    "stored), `episode_teachers` (one row per episode and teacher), `cells` and `zone_cells` (from maze.json). "
    "Every view carries the key columns and the run labels `variant` (the reading: `paper`, a "
    "`records.VARIANTS` label, `no-teacher`, `custom`) and, for a run a person taught, "
    "`measured_sparsity`, `measured_instruction_sparsity`, `measured_feedback_sparsity` "
    "(`tirl_logging/labels.py`). Each statement reads only the runs its conditions on run columns (or on "
    "`runs`, joined on `run_id`) leave, with its `episode` conditions applied in the scans; a LIMIT stops "
    "the scan early, and a plain scan of one view (`maps` included) is answered a slice of runs at a time "
    f"(`tirl_logging/query_scope.py`). DuckDB runs with `memory_limit` {QUERY_MEMORY}, {QUERY_THREADS} threads "
    "and no spilling to disk: a result that does not fit is a one-line error naming the limit "
    "(`set memory_limit = '8GB';` first raises it). "
    "`docs/queries.sql` holds worked questions (for the paper reading); `tirl query docs/queries.sql` runs "
    "them all.",
    "- **polars**: `tirl_logging.open_store(root).steps()` / `.episodes()` / `.maps()` are LazyFrames over "
    "the complete runs with every column of the tables below (derived and key columns given back); "
    "`trust_map`, `trust_maps`, `h_table`, `v_map`, `policy` return numpy tables.",
    "- **Raw files** (pandas with the pyarrow engine, pyarrow.dataset, DuckDB `read_parquet(..., "
    "union_by_name = true)`, `pl.scan_parquet(..., missing_columns=\"insert\")`): every file reads with plain "
    "types (strings, integers, booleans, float32; map values float16). They hold the columns marked *on disk*: "
    "a raw read of `steps.parquet` has no `followed_t{k}`, `next_state` only where it is not the next row's "
    "state, and of the key columns only `run_id` (join `episodes.parquet` for the rest). A glob also matches "
    "runs of another schema version (check `run.json`); the readers above never do.",
    "",
]

MAP_LAYOUT = [
    "### Map layout",
    "",
    "| map | teacher | values per cell | shape | meaning |", "|---|---|---|---|---|",
    *[f"| `{k}` | {who} | {width} | {shape} | {meaning} |" for k, (who, width, shape, meaning) in MAP_KINDS.items()],
    "",
    "A map is stored as the values (float16) that changed since the map's previous episode: every value at "
    "the first episode, then only the changed ones, and cell 0 at every episode (so its rows list the "
    "episodes a map was taken at). The table at the end of episode e is, per (cell, action), the value of "
    "its latest row at or before e:",
    "",
    "```sql",
    "-- trust of teacher 0 in cell 1234 at the end of episode 130 (the maps view does this per cell)",
    "select value from maps where run_id = 'R' and map = 'trust' and teacher = 0 and episode = 130 and cell = 1234;",
    "select arg_max(value, episode) from map_changes",
    "where run_id = 'R' and map = 'trust' and teacher = 0 and cell = 1234 and episode <= 130;",
    "```",
    "",
    "```python",
    '(store.maps("R").filter((pl.col("map") == "trust") & (pl.col("teacher") == 0) & (pl.col("cell") == 1234)',
    '                         & (pl.col("episode") <= 130)).sort("episode").select(pl.col("value").last()).collect())',
    "```",
    "",
    "Chosen by measurement (`bench/bench_maps_layout.py`, default Exp 3, 121 episodes, 138,504 steps): "
    "one list of cells per (episode, map) 5.6 B/step, 154-223 ms to write; one row per cell and episode "
    "29 B/step, 3.9 s; the changed values 4.6 B/step, 75-128 ms, and the fastest per-cell questions in "
    "DuckDB and polars (3-7 ms for a cell at an episode, a whole map, a cell over the run). Only 2-5 % of "
    "the cells change per episode; a list column also pays Parquet's repetition levels per value, which "
    "cost more to write than the values. `ParquetSink(maps_every=N)` keeps every N-th episode and the last.",
    "",
]

PRECISION = [
    "## Encodings and precision",
    "",
    "Parquet files are written by pyarrow with zstd (level 3); steps and map rows in row groups of 262,144 "
    "rows; everything but the copy of each chunk runs on a background thread beside the compiled kernel.",
    "",
    "- `dictionary`: RLE_DICTIONARY. Small integer codes and constant columns cost almost nothing on disk.",
    "- `delta`: DELTA_BINARY_PACKED for counters, steps, states and cells.",
    "- `byte_stream_split`: BYTE_STREAM_SPLIT, only on float32/float64 columns (DuckDB reads no other "
    "split type; schema version 1 wrote float16 with it, which DuckDB cannot read).",
    "- `plain`: booleans (bit-packed) and the float16 map values.",
    "- **Quantized step floats** (float32 on disk, so every reader gets Float32): `trust_t{k}` on a grid of "
    "2^-9, error <= 2^-10 = 0.00098 (within +-0.001); `td_agent` and `td_teacher_t{k}` with 8 significant "
    "bits (relative error <= 2^-8 = 0.39 %) and, below 2^7 floors, on multiples of a floor, the largest "
    "power of two <= the run's gate threshold / 100 (`agent.delta_agent_threshold`, "
    "`agent.delta_teacher_threshold`; 2^-20 and 2^-17 for the Table I thresholds): absolute error <= "
    "threshold / 200, so the gate's comparison reads the same except within 1 % of the threshold. The "
    "manifest records the rounding (`writers.parquet.quantization`); `ParquetSink(step_floats='float32')` "
    "stores them exactly. The decisions are exact (`chooser`, `instruction_t{k}`, `trust_updates_t{k}`), as is "
    "the episode table (float64).",
    "- **Maps** are float16: relative error <= 2^-11; trust and V (in [0, 1]) within 2.5e-4.",
    "- `td_teacher_t{k}` is null where the engine writes NaN (no H update applies): aggregations skip it.",
    "- Bytes per step (default presets, thin-wall 60x60 maze, seed 0, `make bench`): steps.parquet 4.6 (Exp 3), "
    "5.1 (Exp 2), 8.3 (Exp 4), 1.15 (no teacher); maps.parquet 3.7 on Exp 3. What is left in a teacher run's "
    "step row is information: per teacher the three floats at their documented precision take ~0.8-1.1 B "
    "each and the integer columns ~1 B; the order-0 entropy of these columns, measured, allows no "
    "generic encoding much below that.",
    "",
]


HUMAN_SIGNALS = [
    "## human_signals.parquet (teaching sessions)",
    "",
    "A run whose teacher 0 is a person (`config.teachers[0].kind = \"human\"`, the Teach view) holds every "
    "instruction, feedback and stop the person gave, one row per event, with `run_id` first; the manifest's "
    "`teaching` section sums it up (counts, sittings, measured sparsities, which also stand in the human "
    "teacher's config fields and so in `key.sparsity`). The run's tables are a replay of these events through "
    "the Session (`tirl teach verify RUN_ID` checks it); `counterpart.toml` is the run's config with teacher 0 "
    "simulated at the measured sparsities (`tirl sweep --config` it to compare). When each event applies: "
    "docs/human-teacher.md.",
    "",
    "| column | dtype | meaning |", "|---|---|---|",
    *[f"| `{n}` | {'string' if dt is str else np.dtype(dt).name} | {_cell(m)} |" for n, dt, m in SIGNAL_COLUMNS],
    "",
]


def render_markdown() -> str:
    """docs/schema.md, generated from the schema module."""
    old = "; ".join(f"version {v}: {what}" for v, what in SCHEMA_HISTORY.items() if v != SCHEMA_VERSION)
    lines = [
        "# Run store schema",
        "",
        "<!-- generated by `python -m tirl_logging > docs/schema.md`; edit tirl_logging/schema.py instead -->",
        "",
        f"Schema version {SCHEMA_VERSION} ({SCHEMA_HISTORY[SCHEMA_VERSION]}). Runs of another version ({old}) "
        "are listed `incompatible` with a one-line hint and never read; `tirl sweep` / `tirl reproduce` with "
        "the same arguments redo them. Per-teacher columns exist once per teacher, suffixed `_t{k}` "
        "(`trust_t0`, `trust_t1`, ...): runs with different numbers of teachers have different columns, and "
        "the readers scan them together (a missing teacher's columns read as null).",
        "",
        *LAYOUT,
        *SHARED,
        *READING,
        "## Key columns",
        "",
        "Constant within a run. `episodes.parquet` carries all of them, so one `pl.scan_parquet"
        "(\"runs/*/*/episodes.parquet\")` answers cross-run questions without joins; `steps.parquet` and "
        "`maps.parquet` carry `run_id` only and the readers and views join the rest from the manifests: a "
        "constant column costs ~1.5 ms per 262,144 rows to encode (measured), and the other 14 were half of "
        "a step row group's encoding time.",
        "",
        "| column | dtype | meaning |", "|---|---|---|",
    ]
    lines += [f"| `{c.name}` | {c.dtype} | {_cell(c.meaning)} |" for c in KEY_COLUMNS]
    lines += ["", "## Tables", ""]
    for table in TABLES.values():
        lines += _table_markdown(table)
    lines += MAP_LAYOUT + PRECISION
    lines += [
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
        *HUMAN_SIGNALS,
        "## recording.rrd (Rerun)",
        "",
        "Recording id = run id, application id `tirl`. Cell (row, col) spans [col, col+1] x [row, row+1] in "
        "2-D view coordinates. Timelines: `episode` (per-episode data, logged at the episode index) and "
        "`step` (global step; per-episode data is also logged at the step where the next episode starts).",
        "",
        "| entity | archetype | timelines | content |", "|---|---|---|---|",
        *[f"| `{p}` | {a} | {t} | {c} |" for p, a, t, c in RERUN_ENTITIES],
        "",
        "Size budgets: trajectories (`/maze/trajectory`, one line strip per episode, ~2 B per step that moves the agent: a bump into a wall adds no point) are kept "
        "for at most `RerunSink(step_budget=500_000)` steps, the agent's position per step (`/maze/agent`, "
        "one row per step, ~18 B: Rerun's row id and step index cost more than the point) for at most "
        "`RerunSink(agent_budget=16_384)` steps. A run within a budget keeps every step; a longer one keeps "
        "the first episodes while they fit in half the budget (episode 0 always, cut to half the budget if "
        "longer) and the last episodes that fit in the rest. Per-episode data (maps as float16 images, curves) "
        "is kept for every episode. The selections are written into the recording (`/notes`) and the manifest "
        "(`writers.rerun`). Default Exp 3 at sparsity 0.6: 8.8 B per step (`bench/bench_logging.py`).",
        "",
    ]
    return "\n".join(lines)
