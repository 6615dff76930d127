"""A synthetic run store of realistic shape, made from real runs without running the engine.

    python bench/make_store.py 1370 --out /tmp/store-full          # the full grid's shape (tirl reproduce)
    python bench/make_store.py 300 --out /tmp/store-300 --from /work/store-quick-readonly

The grid points are ``tirl reproduce``'s (``reproduction_points``: the full grid has 1,370; more
than that adds seeds 1000, 1001, ... to the grid, fewer takes an even spread of it). Each point gets
the real run of a template store (default: the quick-reproduce store) whose config differs from the
point's at most in its seed and teacher sparsity (the nearest sparsity, the seed modulo the
template's seeds), copied under the point's run id: its manifest (run id, seed, key columns and
resolved config of the point), its maze document, and its Parquet tables with the point's run id
(every key column in episodes.parquet) rewritten row group by row group with the sink's encodings,
so the store lists and validates every copy as a complete run (``Store`` checks that a table's
rows belong to its folder's run). Recordings are hard links (``--recordings``) or left out.

``--small`` (a store of many runs in minutes: ``bench/bench_store.py``'s 100,000) takes any template
store's complete runs as they are, copy i under seed 1000 + i (run ids of its own config), its tables
the template's bytes with the copy's run id and seed put in (``PatchTemplate``: ~1 ms a run, ``--jobs``
worker processes; 100,000 runs in 139 s with --jobs 2, measured), its maze document hard-linked. The shape
is the template's (a 12x12 quick store: ~170 KB a run, 17 GB for 100,000).

A copy's numbers are its template's: the shape (runs per condition, rows per table, row groups,
bytes) is the real grid's, the answers to a question are not. A sparsity the template store lacks
takes its nearest one's runs (the full grid's 0.2 and 0.4 take the quick store's 0.6: real runs there
are longer, so the copy has fewer steps than `tirl reproduce` would write). One core, ~0.35 s of CPU
per run (1,370 runs: 8 min of CPU, 2.7 GB without recordings).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import pyarrow as pa  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from tirl_core.experiments.reproduce import reproduction_points  # noqa: E402
from tirl_core.spec.config import to_dict  # noqa: E402
from tirl_logging import layout as L  # noqa: E402
from tirl_logging import schema as S  # noqa: E402
from tirl_logging.store import open_store  # noqa: E402

QUICK_STORE = Path("/work/store-quick-readonly")
EXTRA_SEED = 1000  # seeds of the points beyond the full grid (no real grid point has them)


def shape_key(config: dict) -> str:
    """A config without what varies inside a condition (seed, teacher sparsities): the template match."""
    cfg = json.loads(json.dumps(config))
    cfg.pop("seed", None)
    for t in cfg.get("teachers", []):
        for name in ("sparsity", "instruction_sparsity", "feedback_sparsity"):
            t.pop(name, None)
    return json.dumps(cfg, sort_keys=True)


def grid_points(n: int) -> list:
    """n points of the full grid's shape: all of it, an even spread of it, or it with more seeds."""
    full = reproduction_points(quick=False, rerun=False)
    if n <= len(full):
        return [full[round(i * len(full) / n)] for i in range(n)]
    points, extra = list(full), 0
    while len(points) < n:
        for p in full:
            if len(points) == n:
                break
            points.append(_with_seed(p, EXTRA_SEED + extra))
        extra += 1
    return points


def _with_seed(point, seed: int):
    import dataclasses
    from tirl_core.engine.runner import run_id_for
    cfg = dataclasses.replace(point.config, seed=seed)
    return dataclasses.replace(point, seed=seed, config=cfg, run_id=run_id_for(cfg))


def templates(root: Path) -> dict[str, list]:
    """shape key -> the template store's complete runs of that condition (entries)."""
    store = open_store(root)
    out: dict[str, list] = {}
    for e in store._results(None):
        out.setdefault(shape_key(e.manifest["config"]), []).append(e)
    return out


def pick(point, by_shape: dict[str, list]):
    """The template run for a point: the same condition, the nearest teacher sparsity (a silent
    teacher, sparsity 0, only for sparsity 0), the seed modulo the template's seeds."""
    cfg = to_dict(point.config)
    runs = by_shape.get(shape_key(cfg))
    if not runs:
        raise SystemExit(f"make_store: no template run for {point.run_id} (a condition the template store lacks)")
    want = point.sparsity if point.config.teachers else None
    def distance(e) -> tuple:
        sp = e.manifest["key"].get("sparsity")
        if want is None or sp is None:
            return (0.0,)
        return ((sp == 0) != (want == 0), abs(sp - want), -sp)
    best = min(distance(e) for e in runs)
    near = sorted((e for e in runs if distance(e) == best), key=lambda e: e.manifest["seed"])
    return near[point.seed % len(near)]


def _column(value, n: int, field: pa.Field) -> pa.Array:
    if pa.types.is_dictionary(field.type):
        return pa.DictionaryArray.from_arrays(pa.array([0] * n, pa.int32()), pa.array([value], pa.string()))
    return pa.array([value] * n, field.type)


def rewrite_table(src: Path, dst: Path, table: S.Table, n_teachers: int, key: dict) -> None:
    """src's rows with the key columns the file holds set to ``key``, one row group per row group."""
    file = pq.ParquetFile(src)
    schema = file.schema_arrow
    keys = [c for c in table.keys_in_file if c in schema.names]
    writer = pq.ParquetWriter(dst, schema, compression="zstd", compression_level=3, store_schema=False,
                              **S.writer_options(table, n_teachers))
    try:
        for g in range(file.num_row_groups):
            rows = file.read_row_group(g)
            for name in keys:
                i = schema.get_field_index(name)
                rows = rows.set_column(i, schema.field(i), _column(key[name], rows.num_rows, schema.field(i)))
            writer.write_table(rows, row_group_size=max(1, rows.num_rows))
    finally:
        writer.close()


def _start(point, out: Path) -> Path | None:
    """The hidden folder the point's run is written into (None: the run is in the store already)."""
    final = out / point.config.experiment / point.run_id
    if final.exists():
        return None
    tmp = final.with_name(f"{L.TMP_PREFIX}{point.run_id}-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    return tmp


def _finish(point, manifest: dict, tmp: Path) -> None:
    """The template's manifest (``manifest``) as the point's, then the folder renamed into place."""
    cfg = point.config
    manifest = dict(manifest, run_id=point.run_id, experiment=cfg.experiment, seed=int(cfg.seed),
                    key=S.key_values(cfg, point.run_id), config=to_dict(cfg))
    (tmp / L.MANIFEST).write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, tmp.with_name(point.run_id))


def copy_run(point, template, out: Path, recordings: bool) -> None:
    """The template run as the point's run, written into a hidden folder and renamed into place."""
    tmp = _start(point, out)
    if tmp is None:
        return
    key = S.key_values(point.config, point.run_id)
    n_k = template.n_teachers
    for name, file in L.TABLE_FILES.items():
        if not (template.path / file).is_file():
            continue
        if template.run_id == point.run_id:  # the template is this very grid point: the same files
            os.link(template.path / file, tmp / file)
        else:
            rewrite_table(template.path / file, tmp / file, S.TABLES[name], n_k, key)
    shutil.copyfile(template.path / L.MAZE, tmp / L.MAZE)
    if recordings and (template.path / L.RECORDING).is_file():
        os.link(template.path / L.RECORDING, tmp / L.RECORDING)
    _finish(point, json.loads((template.path / L.MANIFEST).read_text()), tmp)


def small_copies(templates_: list, start: int, stop: int):
    """(point-like, template) pairs ``start`` to ``stop`` of the small store: the templates in turn,
    copy i under seed 1000 + i (templates that differ only in their seed are one config: a seed per
    copy keeps every run id distinct)."""
    import dataclasses
    from types import SimpleNamespace

    from tirl_core.engine.runner import run_id_for
    from tirl_core.spec.config import RunConfig, from_dict, validate
    configs = [validate(from_dict(RunConfig, e.manifest["config"])) for e in templates_]
    for i in range(start, stop):
        cfg = dataclasses.replace(configs[i % len(configs)], seed=EXTRA_SEED + i)
        yield SimpleNamespace(run_id=run_id_for(cfg), config=cfg), templates_[i % len(templates_)]


# A small store's tables are its template's bytes with two values swapped: each template table is
# written once per run-id length with a placeholder run id and seed whose columns are left
# uncompressed (their values then stand in the file as plain bytes: the dictionary page, the
# statistics), and every copy is those bytes with the copy's run id and seed put in their place.
# A copy is then what pyarrow would write for it (the same pages, one uncompressed page of one
# value more), at ~1 ms a run instead of ~17 ms of encoding.
SEED_PLACEHOLDER = 0x5A17C0DE5EED0001   # an int64 no table holds by chance (checked: it occurs as often as expected)
PATCHED = ("run_id", "seed")


class PatchTemplate:
    """One template run's tables, ready to be stamped with a copy's run id and seed."""

    def __init__(self, template) -> None:
        self.template = template
        self.tables = {name: pq.read_table(template.path / file) for name, file in L.TABLE_FILES.items()
                       if (template.path / file).is_file()}
        self.manifest = json.loads((template.path / L.MANIFEST).read_text())
        self._bytes: dict[int, tuple[str, dict[str, bytes]]] = {}   # run-id length -> (placeholder, tables)

    def _written(self, length: int) -> tuple[str, dict[str, bytes]]:
        if length not in self._bytes:
            placeholder = os.urandom(length).hex()[:length]
            out = {}
            for name, rows in self.tables.items():
                spec = S.TABLES[name]
                for c in PATCHED:
                    if c in rows.schema.names:
                        i = rows.schema.get_field_index(c)
                        value = placeholder if c == "run_id" else SEED_PLACEHOLDER
                        rows = rows.set_column(i, rows.schema.field(i), _column(value, rows.num_rows, rows.schema.field(i)))
                compression = {c: ("none" if c in PATCHED else "zstd") for c in rows.schema.names}
                buffer = pa.BufferOutputStream()
                pq.write_table(rows, buffer, compression=compression, store_schema=False,
                               **S.writer_options(spec, self.template.n_teachers))
                data = buffer.getvalue().to_pybytes()
                if data.count(placeholder.encode()) < 2 or ("seed" in rows.schema.names
                                                            and data.count(_seed_bytes(SEED_PLACEHOLDER)) < 2):
                    raise SystemExit(f"make_store: the {name} table's run id or seed is not stored as plain bytes")
                out[name] = data
            self._bytes[length] = (placeholder, out)
        return self._bytes[length]

    def write(self, point, out: Path) -> None:
        """The template's run as ``point``'s, written into a hidden folder and renamed into place."""
        tmp = _start(point, out)
        if tmp is None:
            return
        placeholder, tables = self._written(len(point.run_id))
        rid, seed = point.run_id.encode(), _seed_bytes(int(point.config.seed))
        for name, data in tables.items():
            data = data.replace(placeholder.encode(), rid).replace(_seed_bytes(SEED_PLACEHOLDER), seed)
            (tmp / L.TABLE_FILES[name]).write_bytes(data)
        os.link(self.template.path / L.MAZE, tmp / L.MAZE)   # identical in every copy
        _finish(point, self.manifest, tmp)


def _seed_bytes(seed: int) -> bytes:
    return seed.to_bytes(8, "little", signed=True)


def _small_chunk(source: str, out: str, start: int, stop: int) -> int:
    """Write runs ``start`` to ``stop`` of the small store (one worker's share)."""
    runs = open_store(source)._results(None)
    patches = {e.run_id: PatchTemplate(e) for e in runs}
    for point, template in small_copies(runs, start, stop):
        patches[template.run_id].write(point, Path(out))
    return stop - start


def make_small(source: Path, out: Path, n: int, jobs: int = 1, chunk: int = 2000) -> None:
    if not open_store(source)._results(None):
        raise SystemExit(f"make_store: no complete run in {source}")
    t0, done = time.perf_counter(), 0
    chunks = [(str(source), str(out), a, min(n, a + chunk)) for a in range(0, n, chunk)]
    if jobs <= 1:
        results = (_small_chunk(*c) for c in chunks)
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        # spawned, not forked: a fork of a process whose polars / pyarrow thread pools ran deadlocks
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))
        results = (f.result() for f in [pool.submit(_small_chunk, *c) for c in chunks])
    for made in results:
        done += made
        print(f"{done}/{n} runs, {time.perf_counter() - t0:.0f} s", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=int, nargs="?", default=1370, help="runs to make (1370: the full grid)")
    p.add_argument("--out", required=True, help="store root to fill (existing runs are kept)")
    p.add_argument("--from", dest="source", default=str(QUICK_STORE), help="template store (real runs)")
    p.add_argument("--recordings", action="store_true", help="hard-link the templates' recording.rrd")
    p.add_argument("--small", action="store_true", help="copies of the template store's runs under new seeds "
                                                        "(~1 ms a run: 100,000 runs in minutes)")
    p.add_argument("--jobs", type=int, default=1, help="--small: worker processes")
    args = p.parse_args(argv)
    if args.runs < 1:
        p.error("runs must be >= 1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.small:
        make_small(Path(args.source), out, args.runs, args.jobs)
        print(f"{out}: {args.runs} runs written (not yet listed: the first listing checks and catalogues them)")
        return 0
    by_shape = templates(Path(args.source))
    points = grid_points(args.runs)
    t0 = time.perf_counter()
    for i, point in enumerate(points, 1):
        copy_run(point, pick(point, by_shape), out, args.recordings)
        if i % 100 == 0 or i == len(points):
            print(f"{i}/{len(points)} runs, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    listed = open_store(out)._results(None)
    print(f"{out}: {len(listed)} complete runs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
