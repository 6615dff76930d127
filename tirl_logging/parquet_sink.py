"""The Parquet writer: steps, episodes and maps tables of one run, written into a run folder.

Step data is copied once per chunk into a row-group buffer (never row by row); everything else
(quantization, Arrow tables, zone counts, float16 maps, encoding) happens on a background thread,
which runs beside the compiled kernel (it releases the GIL). Columns, encodings and quantization
come from ``schema`` (see docs/schema.md).
"""

from __future__ import annotations

import dataclasses
import os
import queue
import threading
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from . import schema as S
from .errors import StoreError
from .layout import PART_SUFFIX, PARTIAL_SUFFIX, TABLE_FILES


class BackgroundWriter:
    """Runs write jobs in order on one thread; a bounded queue keeps memory bounded on slow disks."""

    def __init__(self, name: str, depth: int = 3, what: str = "writing Parquet") -> None:
        self.what = what
        self._jobs: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            if self._error is None:
                fn, args = job
                try:
                    fn(*args)
                except BaseException as exc:  # reported to the caller by submit() or close()
                    self._error = exc

    def _raise(self) -> None:
        if self._error is not None:
            first = (str(self._error).splitlines() or [""])[0]
            raise StoreError(f"{self.what} failed: {type(self._error).__name__}: {first}")

    def submit(self, fn, *args) -> None:
        self._raise()
        self._jobs.put((fn, args))

    def close(self) -> None:
        if self._thread.is_alive():
            self._jobs.put(None)
            self._thread.join()
        self._raise()


def float16_bits(values: np.ndarray) -> np.ndarray:
    """float32 -> float16, round half to even, bit-identical to ``astype(np.float16)``.

    numpy converts values that become float16 subnormals (|x| < 6.1e-5, most TD errors here) one
    at a time, ~70 ns each; this integer version (after F. Giesen's float_to_half_fast3_rtne)
    takes ~10 ns for every value."""
    f = np.ascontiguousarray(values, dtype=np.float32).view(np.uint32)
    sign = f & np.uint32(0x80000000)
    a = f ^ sign
    magic = np.uint32(((127 - 15) + (23 - 10) + 1) << 23)
    with np.errstate(invalid="ignore", over="ignore"):
        # subnormal or zero result: a float add aligns the 10 mantissa bits (hardware RNE rounds)
        small = (a.view(np.float32) + magic.view(np.float32)).view(np.uint32) - magic
    # normal result: rebias the exponent, add the round-half-to-even bias, drop 13 bits
    rebias = np.uint32((((15 - 127) << 23) + 0xFFF) & 0xFFFFFFFF)
    odd = (a >> np.uint32(13)) & np.uint32(1)
    normal = (a + rebias + odd) >> np.uint32(13)
    out = np.where(a < np.uint32(113 << 23), small, normal)
    out = np.where(a >= np.uint32((127 + 16) << 23),
                   np.where(a > np.uint32(255 << 23), np.uint32(0x7E00), np.uint32(0x7C00)), out)
    return (out | (sign >> np.uint32(16))).astype(np.uint16).view(np.float16)


def to_float16(values: np.ndarray) -> np.ndarray:
    """float32 -> float16 like ``astype`` (round half to even, NaN payloads and infinities as numpy
    makes them), through Arrow's cast: ~1 ns a value against numpy's 5-10 ns (~70 ns for values that
    become subnormals). Checked bit for bit against ``astype`` on every float32 whose low 13 bits
    are a rounding boundary, for every sign, exponent and kept mantissa, and 20 M random patterns."""
    import pyarrow.compute as pc
    x = np.ascontiguousarray(values, dtype=np.float32)
    if x.size == 0:
        return np.zeros(x.shape, np.float16)
    half = pc.cast(pa.array(x.reshape(-1)), pa.float16(), safe=False)
    return np.frombuffer(half.buffers()[1], np.float16, count=x.size, offset=2 * half.offset).reshape(x.shape)


def to_arrow(values: np.ndarray, typ: pa.DataType, null: np.ndarray | None = None) -> pa.Array:
    """A numpy column as an Arrow array; ``null`` marks missing values. float16 goes through the
    buffers: ``pa.array`` converts half floats one by one."""
    if not pa.types.is_float16(typ):
        return pa.array(values, type=typ, mask=null if null is not None and null.any() else None)
    half = float16_bits(values)
    validity, nulls = None, 0
    if null is not None and null.any():
        validity = pa.py_buffer(np.packbits(~null, bitorder="little"))
        nulls = int(null.sum())
    return pa.Array.from_buffers(pa.float16(), len(half), [validity, pa.py_buffer(half)], null_count=nulls)


def key_arrays(values: dict, n: int, schema: pa.Schema) -> dict[str, pa.Array]:
    """The constant key columns of a table's schema for n rows (dictionary arrays: one value, n int32 zeros)."""
    out = {}
    for col in S.KEY_COLUMNS:
        if col.name not in schema.names:
            continue
        typ, value = schema.field(col.name).type, values[col.name]
        if value is None:
            out[col.name] = pa.nulls(n, typ)
        elif pa.types.is_dictionary(typ):
            out[col.name] = pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, np.int32)), pa.array([value]))
        else:
            out[col.name] = pa.array(np.full(n, value, dtype=S.numpy_dtype(col)), type=typ)
    return out


class ParquetSink:
    """Writes ``steps.parquet``, ``episodes.parquet`` and ``maps.parquet`` into ``directory``.

    Options: ``step_floats`` quantized (default: the documented rounding of ``schema.Quantum``) or
    float32 (exact); ``row_group_rows`` rows per row group (steps, and map changes); ``maps_every``
    keeps maps of every N-th episode (and the last), diffed ``maps_batch`` taken episodes at a time (one
    background job and a few numpy calls per map for the batch: the rows are those of one episode at a
    time); ``tables`` the tables written (a shared run keeps
    no steps of its own, a stored trajectory only its steps: docs/schema.md, "Shared runs").

    Per call the sink only copies: step columns into the row-group buffer, episode summaries into a
    list, maps into a job for the background thread. Everything computed (quantization, the
    in/out-of-zone counts, the maps' changed values, Arrow tables) is computed there.
    """

    def __init__(self, directory: str | Path | None = None, *, step_floats: str = "quantized",
                 row_group_rows: int = 262_144, maps_every: int = 1, maps_batch: int = 32, compression_level: int = 3,
                 tables: tuple[str, ...] = tuple(TABLE_FILES)) -> None:
        if not tables or set(tables) - set(TABLE_FILES):
            raise StoreError(f"tables={tables!r}: a non-empty subset of {', '.join(TABLE_FILES)}")
        self.tables = tuple(tables)
        if step_floats not in S.STEP_FLOAT_CHOICES:
            raise StoreError(f"step_floats={step_floats!r} is not one of {', '.join(S.STEP_FLOAT_CHOICES)}")
        if not 1 <= row_group_rows <= 16_777_216 or maps_every < 1 or maps_batch < 1:
            raise StoreError("row_group_rows, maps_every and maps_batch must be positive")
        self.directory = Path(directory) if directory is not None else None
        self.step_floats, self.row_group_rows = step_floats, row_group_rows
        self.maps_every, self.maps_batch = maps_every, maps_batch
        self.compression_level = compression_level
        self.summary: dict = {}
        self.background: BackgroundWriter | None = None

    # ------------------------------------------------------------------ sink protocol
    def start(self, meta) -> None:
        if self.directory is None or not self.directory.is_dir():
            raise StoreError(f"ParquetSink: directory {self.directory} does not exist")
        self.meta, n_k = meta, meta.n_teachers
        self.n_teachers, self.size = n_k, meta.env.size   # the maze edge (0: a gym env without a square grid)
        self.n_states, self.n_actions = meta.env.n_states, meta.env.n_actions
        self.key = S.key_values(meta.config, meta.run_id)
        self._key_cache: dict[int, dict] = {}
        self._step_cols = [c for c in S.STEPS.stored(n_k) if c not in S.KEY_COLUMNS]
        expected = [c.name for c in S.STEPS.expanded(n_k) if c not in S.KEY_COLUMNS]
        if sorted(expected) != sorted(meta.column_names):
            raise StoreError("the engine's step columns differ from tirl_logging.schema: "
                             f"{sorted(set(expected) ^ set(meta.column_names))}")
        self.quanta = S.quanta(meta.config, n_k) if self.step_floats == "quantized" else {}
        self.schemas = {name: S.arrow_schema(t, n_k) for name, t in S.TABLES.items()}
        self.paths = {name: self.directory / (TABLE_FILES[name] + PART_SUFFIX) for name in self.tables}
        self.writers = {name: pq.ParquetWriter(self.paths[name], self.schemas[name], compression="zstd",
                                               compression_level=self.compression_level,
                                               store_schema=False,
                                               **S.writer_options(S.TABLES[name], n_k))
                        for name in self.tables}
        self.background = BackgroundWriter(f"parquet-{meta.run_id}")
        self._new_step_buffer()
        self.steps_written = 0
        # (episode, teacher, ZONE_SPLIT, inside/outside), grown as episodes arrive (background thread)
        self._zone_counts = np.zeros((64, n_k, len(S.ZONE_SPLIT), 2), np.int64)
        self._sources = sorted({c.source[0] for c in S.EPISODES.columns if c.source} - {S.ZONE_COUNTS})
        self._episodes: list[dict] = []
        # (kind, teacher) -> float32 values of the map's previous taken episode
        self._maps_previous: dict[tuple[str, int], np.ndarray] = {}
        self._maps_rows: list[dict[str, np.ndarray]] = []  # change rows not written yet (background thread)
        self._maps_pending = 0
        self._maps_kinds: list[tuple[str, int]] = []   # (kind, teacher) of each map, in row order
        self._maps_batch: dict[tuple[str, int], np.ndarray] = {}   # (batch, cells x width) float32 per map
        self._maps_episodes: list[int] = []   # the taken episodes in the batch being filled
        self._held_maps = None   # the latest thinned-out episode, so the last episode always has maps
        self._last_maps_episode = -1

    def chunk(self, columns: dict[str, np.ndarray]) -> None:
        n = len(columns["episode"])
        if n == 0:
            return
        # next_state is kept where the next row of the episode does not give it back: every episode's
        # last step (the chunk's last row may be one), and any row whose s' is not the next row's state
        keep = np.ones(n, dtype=bool)
        episode = columns["episode"]
        keep[:-1] = (columns["next_state"][:-1] != columns["state"][1:]) | (episode[:-1] != episode[1:])
        done = 0
        while done < n:  # copy into the row-group buffer, splitting a chunk across row groups
            take = min(n - done, self.row_group_rows - self._fill)
            end = self._fill + take
            for name, buf in self._buf.items():
                buf[self._fill:end] = columns[name][done:done + take]
            self._keep_next[self._fill:end] = keep[done:done + take]
            self._fill = end
            done += take
            if self._fill == self.row_group_rows:
                self._flush_steps()

    def episode(self, summary) -> None:
        # The summary's arrays are fresh per episode, but the protocol says copy what you keep.
        self._episodes.append({name: np.copy(getattr(summary, name)) for name in self._sources})
        if "maps" not in self.tables:
            return
        if summary.episode % self.maps_every == 0:
            self._add_maps(summary.episode, summary)
        else:
            self._held_maps = (summary.episode, _copy_maps(summary))

    def begin_end(self) -> None:
        """Hand the last row groups to the background thread (so it works while other writers close)."""
        if self._held_maps is not None and self._held_maps[0] > self._last_maps_episode:
            self._add_maps(*self._held_maps)
            self._held_maps = None
        self._submit_maps()
        if self._fill:
            self._flush_steps()
        self.background.submit(self._write_maps)

    def end(self, status: str, info: dict) -> None:
        """Close every table. A complete run gets its final file names; a failed one ``*.partial``.

        On a failed run this never raises (the run's own error is what matters); on a complete run
        a writing error is raised after the files are closed and marked partial.
        """
        error = None
        try:
            self.begin_end()
            if self._episodes and "episodes" in self.tables:
                self.background.submit(self._write_episodes, self._episodes)
            self.background.close()
        except BaseException as exc:
            error = exc
        self._close_writers()
        suffix = PARTIAL_SUFFIX if (status == "failed" or error is not None) else ""
        files = {}
        for name, part in self.paths.items():
            final = self.directory / (TABLE_FILES[name] + suffix)
            if part.exists():
                os.replace(part, final)
                files[final.name] = final.stat().st_size
        steps_bytes = files.get(TABLE_FILES["steps"] + suffix, 0)
        self.summary = {"step_floats": self.step_floats, "row_group_rows": self.row_group_rows,
                        "maps_every": self.maps_every, "steps_written": self.steps_written, "files": files,
                        "steps_bytes_per_step": steps_bytes / self.steps_written if self.steps_written else None,
                        "quantization": {name: {"mantissa_bits": m, "floor": 2.0 ** fe}
                                         for name, (m, fe) in self.quanta.items()}}
        if error is not None and status != "failed":
            raise error if isinstance(error, StoreError) else StoreError(
                f"writing Parquet failed: {type(error).__name__}: {error}") from error

    # ------------------------------------------------------------------ steps
    def _new_step_buffer(self) -> None:
        # A fresh buffer per row group: the previous one belongs to the background writer now.
        rows = self.row_group_rows
        self._buf = {c.name: np.empty(rows, dtype=S.numpy_dtype(c)) for c in self._step_cols}
        self._keep_next = np.empty(rows, dtype=bool)
        self._fill = 0

    def _flush_steps(self) -> None:
        buf, keep, n = self._buf, self._keep_next, self._fill
        self._new_step_buffer()
        self.steps_written += n
        self.background.submit(self._write_steps, buf, keep, n)

    def _write_steps(self, buf: dict[str, np.ndarray], keep_next: np.ndarray, n: int) -> None:
        """Background thread: zone counts, quantization, one row group."""
        self._count_zones(buf, n)
        if "steps" not in self.writers:
            return
        schema = self.schemas["steps"]
        arrays = self._key_arrays(n, schema)
        for col in self._step_cols:
            values = buf[col.name][:n]
            null = None
            if col.null_for_nan:
                null = np.isnan(values)
            elif col.give_back is not None:  # partial: null where readers give it back
                null = ~keep_next[:n]
            if col.name in self.quanta:
                values = S.quantize(values, *self.quanta[col.name])
            arrays[col.name] = to_arrow(values, schema.field(col.name).type, null)
        self._write("steps", pa.Table.from_pydict(arrays, schema=schema))

    def _count_zones(self, buf: dict[str, np.ndarray], n: int) -> None:
        """Per episode and teacher, the ZONE_SPLIT counts inside / outside the zone of one row group."""
        if self.n_teachers == 0 or n == 0:
            return
        episode = buf["episode"][:n]
        first, last = int(episode[0]), int(episode[n - 1])
        self._grow_zone_counts(last)
        local = (episode - first).astype(np.intp)
        width = last - first + 1
        chooser = buf["chooser"][:n]
        for k in range(self.n_teachers):
            where = 2 * local + ~buf[f"in_zone_t{k}"][:n]  # per episode: 0 inside the zone, 1 outside
            feedback = buf[f"feedback_t{k}"][:n]
            events = (buf[f"instruction_t{k}"][:n] >= 0, chooser == k, feedback > 0, feedback < 0)
            counts = [np.bincount(where, minlength=2 * width)]  # ZONE_SPLIT order: steps, then the events
            counts += [np.bincount(where, weights=event, minlength=2 * width) for event in events]
            per_episode = np.stack(counts).reshape(len(counts), width, 2).transpose(1, 0, 2)
            self._zone_counts[first:last + 1, k] += per_episode.astype(np.int64)

    def _grow_zone_counts(self, last_episode: int) -> None:
        if last_episode >= len(self._zone_counts):
            grown = np.zeros((max(2 * len(self._zone_counts), last_episode + 1),) + self._zone_counts.shape[1:],
                             np.int64)
            grown[:len(self._zone_counts)] = self._zone_counts
            self._zone_counts = grown

    # ------------------------------------------------------------------ episodes
    def _write_episodes(self, rows: list[dict]) -> None:
        """Background thread (after the last step row group): every column from its schema source."""
        n, n_k = len(rows), self.n_teachers
        schema = self.schemas["episodes"]
        arrays = self._key_arrays(n, schema)
        stacked = {name: np.array([r[name] for r in rows]) for name in self._sources}
        episodes = stacked["episode"].astype(np.int64)
        self._grow_zone_counts(int(episodes.max()))
        stacked[S.ZONE_COUNTS] = self._zone_counts[episodes]
        for col in S.EPISODES.stored(n_k):
            if col in S.KEY_COLUMNS:
                continue
            name, *index = col.source
            index = tuple(col.teacher if i == S.K else i for i in index)
            values = stacked[name][(slice(None),) + index]
            typ = schema.field(col.name).type
            if pa.types.is_dictionary(typ):
                arrays[col.name] = pa.array(values.tolist(), type=pa.string()).dictionary_encode()
            else:
                values = values.astype(S.numpy_dtype(col), copy=False)
                arrays[col.name] = to_arrow(values, typ, np.isnan(values) if col.null_for_nan else None)
        self._write("episodes", pa.Table.from_pydict(arrays, schema=schema))

    # ------------------------------------------------------------------ maps
    def _map_tables(self, summary) -> list[tuple[str, int, np.ndarray]]:
        """(kind, teacher, table) of an episode, in the order rows are written."""
        out = []
        for k in range(self.n_teachers):
            out += [("trust", k, summary.trust[k]), ("h", k, summary.h[k])]
        return out + [("v", -1, summary.v), ("policy", -1, summary.policy)]

    def _add_maps(self, episode: int, summary) -> None:
        # copied into the batch's buffers: the background thread diffs them against the previous taken episode
        tables = self._map_tables(summary)
        if not self._maps_episodes:
            self._maps_kinds = [(kind, k) for kind, k, _ in tables]
            self._maps_batch = {(kind, k): np.empty((self.maps_batch, np.size(table)), np.float32)
                                for kind, k, table in tables}
        row = len(self._maps_episodes)
        for kind, k, table in tables:
            self._maps_batch[(kind, k)][row] = np.reshape(table, -1)
        self._maps_episodes.append(episode)
        self._last_maps_episode = episode
        if len(self._maps_episodes) == self.maps_batch:
            self._submit_maps()

    def _submit_maps(self) -> None:
        if self._maps_episodes:
            n = len(self._maps_episodes)
            batch = {key: values[:n] for key, values in self._maps_batch.items()}
            self.background.submit(self._diff_maps, np.array(self._maps_episodes, np.int32), batch)
            self._maps_episodes, self._maps_batch = [], {}

    def _diff_maps(self, episodes: np.ndarray, batch: dict[tuple[str, int], np.ndarray]) -> None:
        """Background thread: per taken episode of the batch, the values whose float16 changed since the
        map's previous taken episode (every value the first time, cell 0 always: its rows say which
        episodes have maps), in the order of one episode at a time: episode, map, cell, action."""
        rows_of, pos_of, bits_of, key_of = [], [], [], []   # the rows' batch row, position, float16, sort key
        n_maps = len(self._maps_kinds)
        key_type = np.int16 if len(episodes) * n_maps < 2 ** 15 else np.int64   # int16: numpy's radix sort

        def add(row: np.ndarray, pos: np.ndarray, bits: np.ndarray, index: int) -> None:
            rows_of.append(row)
            pos_of.append(pos)
            bits_of.append(bits)
            key_of.append((row * n_maps + index).astype(key_type))

        for index, key in enumerate(self._maps_kinds):
            values = batch[key]
            n, width = values.shape[1], S.map_width(key[0], self.n_actions)
            old = self._maps_previous.get(key)
            first = 0
            if old is None:   # the first taken episode: every value
                add(np.zeros(n, np.intp), np.arange(n), to_float16(values[0]).view(np.uint16), index)
                old, first = values[0], 1
            rows = values[first:]
            if len(rows):
                # only values that changed in float32 can have changed in float16 (a pure function of
                # the value: the one before is converted again rather than looked up)
                stacked = np.concatenate((old[None], rows))
                moved = np.flatnonzero(stacked[1:] != stacked[:-1])
                now = to_float16(rows.reshape(-1)[moved]).view(np.uint16)
                before = to_float16(stacked.reshape(-1)[moved]).view(np.uint16)
                row, pos = np.divmod(moved, n)
                keep = (now != before) & (pos >= width)
                every = np.arange(len(rows))
                # cell 0 of every episode, whether it changed or not, ahead of the episode's changes
                add(np.repeat(every, width) + first, np.tile(np.arange(width), len(rows)),
                    to_float16(rows[:, :width]).view(np.uint16).reshape(-1), index)
                add(row[keep] + first, pos[keep], now[keep], index)
                old = rows[-1].copy()
            self._maps_previous[key] = old
        # a stable sort on (row, map) keeps each map's cell 0 first and its changes in cell order
        order = np.argsort(np.concatenate(key_of), kind="stable")
        row = np.concatenate(rows_of)[order]
        table = np.concatenate(key_of)[order] % n_maps
        pos = np.concatenate(pos_of)[order]
        widths = np.array([S.map_width(kind, self.n_actions) for kind, _ in self._maps_kinds])
        width = widths[table]
        kinds = list(S.MAP_KINDS)
        block = {"episode": episodes[row],
                 "map": np.array([kinds.index(kind) for kind, _ in self._maps_kinds], np.int32)[table],
                 "teacher": np.array([k for _, k in self._maps_kinds], np.int8)[table],
                 "cell": (pos // width).astype(np.int32),
                 "action": np.where(width > 1, pos % width, -1).astype(np.int8),
                 "value": np.concatenate(bits_of)[order]}
        # a row group ends after the first episode that brings it to row_group_rows (as one at a time did)
        cut = 0
        for end in np.searchsorted(row, np.arange(len(episodes)), side="right").tolist():
            if self._maps_pending + end - cut >= self.row_group_rows:
                self._add_map_rows(block, cut, end)
                self._write_maps()
                cut = end
        if cut < len(row):
            self._add_map_rows(block, cut, len(row))

    def _add_map_rows(self, block: dict[str, np.ndarray], start: int, stop: int) -> None:
        self._maps_rows.append({name: values[start:stop] for name, values in block.items()})
        self._maps_pending += stop - start

    def _write_maps(self) -> None:
        """Background thread: the change rows gathered so far as one row group."""
        if not self._maps_rows:
            return
        rows, self._maps_rows, n = self._maps_rows, [], self._maps_pending
        self._maps_pending = 0
        schema = self.schemas["maps"]
        arrays = self._key_arrays(n, schema)
        kinds = list(S.MAP_KINDS)
        column = {name: np.concatenate([r[name] for r in rows]) for name in rows[0]}
        arrays["episode"] = pa.array(column["episode"])
        arrays["map"] = pa.DictionaryArray.from_arrays(pa.array(column["map"]), pa.array(kinds))
        arrays["teacher"] = pa.array(column["teacher"])
        arrays["size"] = pa.array(np.full(n, self.size, np.int16))
        arrays["cell"] = pa.array(column["cell"])
        arrays["action"] = to_arrow(column["action"], pa.int8(), column["action"] < 0)
        arrays["value"] = pa.Array.from_buffers(pa.float16(), n, [None, pa.py_buffer(column["value"])])
        self._write("maps", pa.Table.from_pydict(arrays, schema=schema))

    def _key_arrays(self, n: int, schema: pa.Schema) -> dict[str, pa.Array]:
        """key_arrays, built once per row count and table (full row groups repeat)."""
        cache = (n, tuple(name for name in schema.names if name in self.key))
        if cache not in self._key_cache:
            self._key_cache[cache] = key_arrays(self.key, n, schema)
        return dict(self._key_cache[cache])

    # ------------------------------------------------------------------ files
    def _write(self, name: str, table: pa.Table) -> None:
        if name in self.writers:   # a table not written (``tables``) is still computed: zone counts need the steps
            self.writers[name].write_table(table, row_group_size=max(1, table.num_rows))

    def _close_writers(self) -> None:
        for writer in getattr(self, "writers", {}).values():
            try:
                writer.close()
            except Exception:  # already closed, or the disk failed: the run's status says so
                pass


def _copy_maps(summary):
    """A copy of a summary's tables (the runner's arrays are only valid during the call)."""
    return dataclasses.replace(summary, trust=summary.trust.copy(), h=summary.h.copy(), v=summary.v.copy(),
                               policy=summary.policy.copy())
