"""What the engine handed to the sink is what the Parquet readers return: every column, every row."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

import tirl_logging
from tirl_core.engine.runner import MemorySink, MultiSink, run, run_id_for
from tirl_core.spec.records import COUNTER_NAMES
from tirl_logging import schema as S

from conftest import small_config


def _half(values: np.ndarray) -> np.ndarray:
    """What a map holds after the documented float16 storage."""
    return np.asarray(values).astype(np.float16).astype(np.float32)


def _check_steps(store, rid: str, mem: MemorySink, step_floats: str = "quantized") -> None:
    df = store.steps(rid).collect()
    steps = mem.steps
    assert df.height == len(steps["step"]) == mem.info["total_steps"]
    assert df.columns == S.STEPS.names(mem.meta.n_teachers)
    key = S.key_values(mem.meta.config, rid)
    quanta = S.quanta(mem.meta.config, mem.meta.n_teachers) if step_floats == "quantized" else {}
    for col in S.STEPS.expanded(mem.meta.n_teachers):
        got = df[col.name]
        assert got.dtype == col.dtype, col.name
        if col in S.KEY_COLUMNS:
            assert got.n_unique() == 1 and got[0] == key[col.name], col.name
            continue
        want = steps[col.name]
        if col.name in quanta:
            want = S.quantize(want, *quanta[col.name])
        if col.null_for_nan:
            nan = np.isnan(want)
            assert np.array_equal(got.is_null().to_numpy(), nan), col.name
            assert np.array_equal(got.to_numpy()[~nan], want[~nan]), col.name
        else:
            assert got.null_count() == 0, col.name
            assert np.array_equal(got.to_numpy(), want), col.name


def test_steps_round_trip_every_column_every_row(small_store):
    store = tirl_logging.open_store(small_store.root)
    for rid, mem in small_store.memory.items():
        _check_steps(store, rid, mem)


def test_float32_step_storage_is_exact(tmp_path):
    cfg = small_config("exp3", seed=3)
    mem = MemorySink()
    run(cfg, MultiSink(mem, tirl_logging.make_run_sink(tmp_path, rerun=False,
                                                      parquet_options={"step_floats": "float32"})))
    rid = run_id_for(cfg)
    store = tirl_logging.open_store(tmp_path)
    _check_steps(store, rid, mem, step_floats="float32")
    assert store.manifest(rid)["writers"]["parquet"]["step_floats"] == "float32"
    assert store.manifest(rid)["writers"]["parquet"]["quantization"] == {}


def test_quantized_step_floats_stay_within_the_documented_bounds(small_store):
    """trust to within 2^-10 (< 0.001); TD errors to 2^-8 relative or half the floor, the floor being
    the largest power of two <= the gate threshold / 100; what the manifest says is what was done."""
    store = tirl_logging.open_store(small_store.root)
    for rid in small_store.by_preset["exp3"] + small_store.by_preset["exp4"]:
        mem = small_store.memory[rid]
        df = store.steps(rid).collect()
        cfg = mem.meta.config
        recorded = store.manifest(rid)["writers"]["parquet"]["quantization"]
        for name, (bits, floor_exp) in S.quanta(cfg, mem.meta.n_teachers).items():
            assert recorded[name] == {"mantissa_bits": bits, "floor": 2.0 ** floor_exp}
            exact = mem.steps[name].astype(np.float64)
            stored = df[name].to_numpy().astype(np.float64)
            ok = ~np.isnan(exact)
            exact, stored = exact[ok], stored[ok]
            err = np.abs(stored - exact)
            assert (err <= S.quantum_error_bound(exact, bits, floor_exp)).all(), name
            if name.startswith("trust"):
                assert err.max() <= 2 ** -10 < 0.001
                continue
            threshold = cfg.agent.delta_agent_threshold if name == "td_agent" else cfg.agent.delta_teacher_threshold
            assert 2.0 ** floor_exp <= threshold / 100 < 2.0 ** (floor_exp + 1)
            small = np.abs(exact) < 2.0 ** (floor_exp + bits)
            assert err[small].max(initial=0) <= threshold / 200
            assert (err[~small] <= np.abs(exact[~small]) * 2 ** -8).all()
            # the gate's comparison is unchanged except within 1 % of the threshold
            far = np.abs(np.abs(exact) - threshold) > threshold / 100
            assert np.array_equal((np.abs(stored) <= threshold)[far], (np.abs(exact) <= threshold)[far]), name


def test_quantize_bounds_hold_for_any_float():
    rng = np.random.default_rng(1)
    values = np.concatenate([rng.standard_normal(100_000) * 10.0 ** rng.integers(-12, 2, 100_000),
                             [0.0, -0.0, 1.0, 2.0 ** -20, 3 * 2.0 ** -21, 2.0 ** -13, -2.0 ** -13]]).astype(np.float32)
    for bits, floor_exp in ((7, -20), (7, -17), (9, -9), (3, -30)):
        q = S.quantize(values, bits, floor_exp)
        assert q.dtype == np.float32
        err = np.abs(q.astype(np.float64) - values)
        assert (err <= S.quantum_error_bound(values.astype(np.float64), bits, floor_exp)).all()
        assert np.array_equal(S.quantize(q, bits, floor_exp), q)  # rounding twice changes nothing
        assert np.array_equal(np.sign(q[q != 0]), np.sign(values[q != 0]))
    special = np.array([np.nan, np.inf, -np.inf], dtype=np.float32)
    out = S.quantize(special, 7, -20)
    assert np.isnan(out[0]) and out[1] == np.inf and out[2] == -np.inf


def test_episodes_round_trip(small_store):
    store = tirl_logging.open_store(small_store.root)
    for rid, mem in small_store.memory.items():
        df = store.episodes(rid).collect()
        eps = mem.episodes
        assert df.height == len(eps) == mem.info["episodes"]
        assert df["episode"].to_list() == [e.episode for e in eps]
        assert df["length"].to_list() == [e.length for e in eps]
        assert df["success"].to_list() == [e.success for e in eps]
        assert df["reached_goal"].to_list() == [e.reached_goal for e in eps]
        assert df["return"].to_list() == [e.episode_return for e in eps]
        assert df["steps_total"].to_list() == [e.steps_total for e in eps]
        assert df["wall_time_s"].to_list() == [e.wall_time_s for e in eps]
        for k in range(mem.meta.n_teachers):
            for i, name in enumerate(COUNTER_NAMES):
                assert df[f"{name}_t{k}"].to_list() == [int(e.counters[k, i]) for e in eps]
            assert df[f"phase_t{k}"].to_list() == [int(e.phase[k]) for e in eps]
            assert df[f"behaviour_t{k}"].to_list() == [e.behaviour[k] for e in eps]
            for side in ("in", "out"):
                want = np.array([getattr(e, f"trust_{side}_zone")[k] for e in eps])
                got = df[f"trust_{side}_zone_t{k}"]
                assert np.array_equal(got.is_null().to_numpy(), np.isnan(want))
                assert np.array_equal(got.to_numpy()[~np.isnan(want)], want[~np.isnan(want)])


def test_zone_split_counts_match_the_steps_and_the_engine_counters(small_store):
    """The in/out-of-zone counts (computed per row group) equal a per-episode recount of the
    memory steps, and inside + outside equals the engine's own counters."""
    store = tirl_logging.open_store(small_store.root)
    for rid, mem in small_store.memory.items():
        n_k = mem.meta.n_teachers
        if not n_k:
            continue
        df = store.episodes(rid).collect()
        steps = pl.DataFrame(mem.steps)
        for k in range(n_k):
            z = pl.col(f"in_zone_t{k}")
            events = {"steps": pl.lit(True), "instructions": pl.col(f"instruction_t{k}") >= 0,
                      "followed": pl.col(f"followed_t{k}"), "feedback_pos": pl.col(f"feedback_t{k}") > 0,
                      "feedback_neg": pl.col(f"feedback_t{k}") < 0}
            recount = steps.group_by("episode").agg(
                *[(e & z).sum().alias(f"{n}_in") for n, e in events.items()],
                *[(e & ~z).sum().alias(f"{n}_out") for n, e in events.items()]).sort("episode")
            for name in events:
                assert df[f"{name}_in_zone_t{k}"].to_list() == recount[f"{name}_in"].to_list()
                assert df[f"{name}_out_zone_t{k}"].to_list() == recount[f"{name}_out"].to_list()
            for name in ("instructions", "followed", "feedback_pos", "feedback_neg"):
                total = df[f"{name}_in_zone_t{k}"] + df[f"{name}_out_zone_t{k}"]
                assert total.to_list() == df[f"{name}_t{k}"].to_list(), name
            assert (df["steps_in_zone_t0"] + df["steps_out_zone_t0"]).to_list() == df["length"].to_list()


def test_maps_round_trip(small_store):
    """Maps are float16 on disk: what the readers return is the engine's float32 table rounded to
    float16, exactly (relative error <= 2^-11; trust within 2.5e-4)."""
    store = tirl_logging.open_store(small_store.root)
    for rid, mem in small_store.memory.items():
        n = mem.meta.env.maze.size
        for e in mem.episodes[:3] + mem.episodes[-2:]:
            assert np.array_equal(store.v_map(rid, e.episode), _half(e.v.reshape(n, n)))
            assert np.array_equal(store.policy(rid, e.episode), _half(e.policy.reshape(n, n, 4)))
            for k in range(mem.meta.n_teachers):
                trust = store.trust_map(rid, e.episode, k)
                assert trust.dtype == np.float32 and np.array_equal(trust, _half(e.trust[k].reshape(n, n)))
                assert np.abs(trust - e.trust[k].reshape(n, n)).max() <= 2.5e-4
                assert np.array_equal(store.h_table(rid, e.episode, k), _half(e.h[k].reshape(n, n, 4)))
        for k in range(mem.meta.n_teachers):
            episodes, frames = store.trust_maps(rid, k)
            assert episodes.tolist() == [e.episode for e in mem.episodes]
            assert np.array_equal(frames, _half(np.stack([e.trust[k].reshape(n, n) for e in mem.episodes])))
        _check_map_rows(store.maps(rid).collect(), mem)


def _check_map_rows(maps: pl.DataFrame, mem: MemorySink, every: int = 1) -> None:
    """The stored rows are exactly the float16 values that changed since the map's previous taken
    episode, every value at the first, and cell 0 at every taken episode."""
    n = mem.meta.env.maze.size
    assert maps.schema["value"] == pl.Float32 and maps.schema["cell"] == pl.Int32
    last = mem.episodes[-1].episode
    taken = [e for e in mem.episodes if e.episode % every == 0 or e.episode == last]
    kinds = [("trust", k) for k in range(mem.meta.n_teachers)] + [("h", k) for k in range(mem.meta.n_teachers)]
    for kind, k in kinds + [("v", -1), ("policy", -1)]:
        rows = maps.filter((pl.col("map") == kind) & (pl.col("teacher") == k))
        width = 4 if kind in ("h", "policy") else 1
        assert rows.filter(pl.col("cell") == 0)["episode"].unique().sort().to_list() == [e.episode for e in taken]
        previous = None
        for e in taken:
            table = getattr(e, kind) if k < 0 else getattr(e, kind)[k]
            bits = table.reshape(-1).astype(np.float16).view(np.uint16)
            want = np.ones(bits.size, bool) if previous is None else bits != previous
            want[:width] = True
            got = rows.filter(pl.col("episode") == e.episode)
            pos = got["cell"].to_numpy() * width + (got["action"].fill_null(0).to_numpy() if width > 1 else 0)
            assert np.array_equal(np.sort(pos), np.flatnonzero(want)), (kind, k, e.episode)
            assert got["action"].null_count() == (got.height if width == 1 else 0)
            previous = bits
    assert set(maps["size"]) == {n}


def test_derived_step_columns_are_given_back(small_store):
    """next_state (on disk only where the next row does not give it) and followed_t{k} (chooser == k)
    equal the engine's columns; the file itself holds neither in full."""
    import pyarrow.parquet as pq
    store = tirl_logging.open_store(small_store.root)
    for rid, mem in small_store.memory.items():
        df = store.steps(rid).collect()
        assert np.array_equal(df["next_state"].to_numpy(), mem.steps["next_state"])
        raw = pq.read_table(store.run_dir(rid) / "steps.parquet")
        assert not any(name.startswith("followed_t") for name in raw.column_names)
        stored = raw["next_state"]
        assert stored.null_count >= len(stored) - 2 * mem.info["episodes"] - 2
        for k in range(mem.meta.n_teachers):
            assert np.array_equal(df[f"followed_t{k}"].to_numpy(), mem.steps[f"followed_t{k}"])


def test_teacher_by_name_and_key_columns_on_every_table(small_store):
    store = tirl_logging.open_store(small_store.root)
    rid = small_store.by_preset["exp4"][0]
    mem = small_store.memory[rid]
    assert np.array_equal(store.trust_map(rid, 2, "teacher B"), store.trust_map(rid, 2, 1))
    key = S.key_values(mem.meta.config, rid)
    for lf in (store.steps(rid), store.episodes(rid), store.maps(rid)):
        df = lf.select([c.name for c in S.KEY_COLUMNS]).unique().collect()
        assert df.height == 1 and df.row(0, named=True) == key


def test_maze_document_matches_the_engine(small_store):
    store = tirl_logging.open_store(small_store.root)
    rid = small_store.by_preset["exp2"][0]
    mem = small_store.memory[rid]
    doc = store.maze(rid)
    assert np.array_equal(doc["walls"], mem.meta.env.maze.walls)
    assert doc["start"] == mem.meta.env.maze.start and doc["goal"] == mem.meta.env.maze.goal
    assert doc["optimal_path"] == [tuple(c) for c in mem.meta.env.path]
    (teacher,) = doc["teachers"]
    n = mem.meta.env.maze.size
    assert np.array_equal(teacher["zone_mask"], mem.meta.teachers.zone[0].reshape(n, n))
    assert teacher["zones"] == mem.meta.teachers.geometries[0]
    assert [(p["start_episode"], p["end_episode"], p["behaviour"], p["zones_active"]) for p in teacher["schedule"]] \
        == [(0, 120, "expert", False), (120, None, "erroneous", True)]


@pytest.mark.parametrize("every", [3, 7])
def test_thinned_maps_keep_every_nth_and_the_last_episode(tmp_path, every):
    cfg = small_config("exp3", seed=4)
    mem = MemorySink()
    run(cfg, MultiSink(mem, tirl_logging.make_run_sink(tmp_path, rerun=False,
                                                      parquet_options={"maps_every": every})))
    rid = run_id_for(cfg)
    episodes, frames = tirl_logging.open_store(tmp_path).trust_maps(rid, 0)
    last = mem.episodes[-1].episode
    assert episodes.tolist() == sorted(set(range(0, last + 1, every)) | {last})
    assert np.array_equal(frames[-1], _half(mem.episodes[-1].trust[0].reshape(12, 12)))
    assert np.array_equal(frames[1], _half(mem.episodes[every].trust[0].reshape(12, 12)))
    _check_map_rows(tirl_logging.open_store(tmp_path).maps(rid).collect(), mem, every)
    with pytest.raises(tirl_logging.StoreError, match="no trust map at episode 1"):
        tirl_logging.open_store(tmp_path).trust_map(rid, 1, 0)


def test_small_row_groups_split_chunks_without_losing_rows(tmp_path):
    cfg = small_config("exp1", seed=5)
    mem = MemorySink()
    run(cfg, MultiSink(mem, tirl_logging.make_run_sink(tmp_path, rerun=False,
                                                      parquet_options={"row_group_rows": 1000})))
    rid = run_id_for(cfg)
    store = tirl_logging.open_store(tmp_path)
    _check_steps(store, rid, mem)
    import pyarrow.parquet as pq
    meta = pq.read_metadata(store.run_dir(rid) / "steps.parquet")
    assert meta.num_row_groups == -(-mem.info["total_steps"] // 1000)
    _check_map_rows(store.maps(rid).collect(), mem)
    assert pq.read_metadata(store.run_dir(rid) / "maps.parquet").num_row_groups > 1


@pytest.mark.parametrize("options", [{"maps_batch": 7}, {"maps_batch": 5, "maps_every": 3, "row_group_rows": 400}])
def test_maps_diffed_in_batches_are_the_maps_of_one_episode_at_a_time(tmp_path, options):
    """Map changes are diffed maps_batch episodes at a time: the file holds the rows (and row groups)
    of diffing each taken episode alone (maps_batch=1)."""
    import pyarrow.parquet as pq
    cfg = small_config("exp4", seed=2)
    files = []
    for i, batch in enumerate((1, options["maps_batch"])):
        root = tmp_path / f"s{i}"
        run(cfg, tirl_logging.make_run_sink(root, rerun=False, parquet_options={**options, "maps_batch": batch}))
        files.append(tirl_logging.open_store(root).run_dir(run_id_for(cfg)) / "maps.parquet")
    one, batched = (pq.read_table(f) for f in files)
    assert one.num_rows > 0 and batched.equals(one)
    assert pq.read_metadata(files[1]).num_row_groups == pq.read_metadata(files[0]).num_row_groups


def test_float16_conversion_is_bit_identical_to_numpy():
    from tirl_logging.parquet_sink import float16_bits, to_float16
    rng = np.random.default_rng(0)
    bits = rng.integers(0, 2 ** 32, 1_000_000, dtype=np.uint64).astype(np.uint32).view(np.float32)
    special = np.array([0.0, -0.0, np.inf, -np.inf, 65504, 65519, 65520, 6.1e-5, 5.96e-8, 2.98e-8, 2.99e-8,
                        -1e-9, -2.8e-5], dtype=np.float32)
    for values in (bits, special, (rng.standard_normal(10_000) * 1e-5).astype(np.float32)):
        with np.errstate(over="ignore"):
            want = values.astype(np.float16)
        got = float16_bits(values)
        nan = np.isnan(want)
        assert np.array_equal(np.isnan(got), nan)
        assert np.array_equal(got[~nan].view(np.uint16), want[~nan].view(np.uint16))
        # to_float16 (Arrow's cast) gives numpy's bits, NaN payloads included
        assert np.array_equal(to_float16(values).view(np.uint16), want.view(np.uint16))


def test_float16_of_a_diverged_run_is_inf_without_a_warning():
    """A diverged run's map values beyond float16's range are stored as ±inf; the conversion must not
    print numpy's overflow warning into `tirl reproduce`'s output."""
    import warnings

    from tirl_logging.parquet_sink import to_float16
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = to_float16(np.array([1e6, -1e6, 0.5, 65504], dtype=np.float32))
    assert got.dtype == np.float16
    assert got.tolist() == [np.inf, -np.inf, 0.5, 65504]
