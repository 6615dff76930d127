"""The ``tirl`` command: the composition root, the only module that picks concrete sinks,
executors and the report (it may import every room: tirl_core, tirl_logging, tirl_report).

Every user error ends as one line on stderr and a non-zero exit; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from tirl_core.spec.config import load_config, preset_names, to_dict
from tirl_core.spec.text import ConfigError
from tirl_core.spec.config_docs import field_docs, render_config_docs
from tirl_core.spec.maze_file import MazeError
from tirl_core.env.maze_generators import build_maze
from tirl_core.spec.text import one_line
from .errors import EXIT_USAGE, CliError, _fail, _Parser
from .output import grid_json, progress_line, run_summary, zone_line
from .teach_cli import add_teach_parser
from tirl_core.experiments.progress import ProgressBar
from tirl_core.env import maze_formats

MAX_JOBS = 256      # worker processes of one sweep: each holds a numba engine (~150 MB)
INTERRUPTED = "interrupted; re-run the same command to resume"   # what a sweep says on Ctrl-C


# ----------------------------------------------------------------------------- helpers

def _add_config_args(p: argparse.ArgumentParser, seed_default: int | None = 0) -> None:
    p.add_argument("--preset", help=f"a preset config ({', '.join(preset_names())})")
    p.add_argument("--config", help="a TOML file merged over the preset")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override any field, e.g. --set agent.tau=2.0 --set teachers.0.sparsity=0.2")
    p.add_argument("--sparsity", type=float, help="sparsity of every teacher (instructions and feedback)")
    p.add_argument("--seed", type=int, default=seed_default, help="run seed")
    p.add_argument("--no-teacher", action="store_true", help="drop all teachers (actor-critic baseline)")


def _add_execution_args(p: argparse.ArgumentParser) -> None:
    """Where a grid runs: shared by sweep and reproduce."""
    p.add_argument("--jobs", type=int, default=None, help="parallel processes (default: all cores)")
    p.add_argument("--executor", choices=("local", "ray"), default="local", help="local processes or a Ray cluster")
    p.add_argument("--address", default=None, help="Ray address (auto, ray://host:port); default: a local Ray")


def _config_from(args: argparse.Namespace):
    sets = list(args.sets)
    if getattr(args, "no_teacher", False):
        sets.append("teachers=[]")
    env = getattr(args, "env", None)
    if env is not None:
        sets.insert(0, f"env.id={json.dumps(env)}")
    cfg = load_config(args.preset, args.config, sets, args.sparsity, args.seed)
    kwargs = getattr(args, "env_kwargs", None)
    if kwargs is not None and not cfg.env.is_gym:
        raise CliError("--env-kwargs applies to --env gym:<ID>")
    if cfg.env.is_gym:
        from tirl_core.env.gym_tasks import for_env  # the experiment named after the env, zones fitted to its grid
        cfg = for_env(cfg, kwargs=kwargs)
    return cfg


def _executor(args: argparse.Namespace):
    """The executor ``--executor/--jobs/--address`` ask for (the composition root picks it)."""
    _check_jobs(args.jobs)
    if args.executor == "ray":
        from tirl_core.experiments.executors.ray_cluster import RayExecutor
        return RayExecutor(args.address)
    from tirl_core.experiments.executors.local import LocalExecutor
    return LocalExecutor(args.jobs)


def _store_callables(out: str, **sink_options):
    """The sweep's ways into the store (sink factory, completeness, lock, shared trajectories), with absolute paths:
    Ray workers do not share the driver's working directory."""
    import functools

    import tirl_logging  # the composition root picks the concrete store
    store = tirl_logging.open_store(out, create=True)
    root = os.path.abspath(out)
    # Runs of one trajectory share its stored steps (tirl_logging.trajectories), so only with Parquet.
    shared = sink_options.get("parquet", True)
    return dict(sink_factory=functools.partial(tirl_logging.make_run_sink, root, **sink_options),
                is_complete=functools.partial(tirl_logging.is_complete_in, store.root),
                lock=functools.partial(tirl_logging.run_lock, root),
                trajectory_sink=functools.partial(tirl_logging.make_trajectory_sink, root) if shared else None)


# ----------------------------------------------------------------------------- commands

def cmd_run(args: argparse.Namespace) -> int:
    from tirl_core.engine import runner
    cfg = _config_from(args)
    sink, run_dir = runner.NullSink(), None
    rerun = not args.no_rerun   # every env's recording draws its layout (maze, gym, minigrid)
    live, viewer = _live_target(args, rerun)
    if not (args.no_parquet and not rerun):
        import tirl_logging  # the composition root picks the concrete sinks
        sink = tirl_logging.make_run_sink(args.out, parquet=not args.no_parquet, rerun=rerun, live=live)
    total = cfg.train.episodes or cfg.train.max_episodes
    bar = ProgressBar(total, cfg.experiment, "episodes", enabled=not args.quiet)
    try:
        result = runner.run(cfg, sink, progress=lambda episode, steps, streak: bar.update(
            episode, f"steps {steps:,}  streak {streak}"))
    finally:
        bar.close()
    run_dir = getattr(sink, "run_dir", None)
    if not args.quiet:
        print(run_summary(result, cfg, run_dir))
        if live:
            print(f"live       {live.get('web') or live['grpc']}" + (viewer.stays_open if viewer else ""))
    return 0


def _live_target(args: argparse.Namespace, recorded: bool = True):
    """(live, viewer): where runs stream (``--live``: a new viewer on 127.0.0.1, ``--connect``: a running one)."""
    if (args.live or args.connect) and (args.no_rerun or not recorded):
        raise CliError("--live/--connect stream the Rerun recording: drop --no-rerun")
    import tirl_logging  # the composition root picks the viewer
    return tirl_logging.viewer.live_target(args.live, args.connect, args.out, quiet=args.quiet)


def _add_live_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--live", nargs="?", const="auto", choices=("auto", "native", "web"), help="stream to a new "
                   "Rerun viewer on 127.0.0.1 while training (native with a display, else web); the .rrd is still written")
    p.add_argument("--connect", metavar="URL", help="stream to a running viewer: rerun+http://127.0.0.1:9876/proxy")


def _check_jobs(jobs: int | None) -> None:
    if jobs is not None and not 1 <= jobs <= MAX_JOBS:
        raise CliError(f"--jobs {jobs}: need at least one process and at most {MAX_JOBS}")


def _float_list(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise CliError(f"--sparsity {text!r}: expected comma-separated numbers like 0,0.2,0.6") from None


def cmd_sweep(args: argparse.Namespace) -> int:
    import tirl_logging  # the composition root picks the concrete store

    from tirl_core.experiments.sweep import expand_grid, run_sweep
    presets = [p.strip() for p in ",".join(args.preset or [""]).split(",")] or [None]
    presets = [p or None for p in presets]
    sparsities = _float_list(args.sparsity) if args.sparsity else [None]
    if args.seeds < 1:
        raise CliError(f"--seeds {args.seeds}: need at least one seed")
    executor = _executor(args)
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    fixed = ["teachers=[]"] if args.no_teacher else []
    if args.env is not None:
        fixed.insert(0, f"env.id={json.dumps(args.env)}")
    if args.env_kwargs is not None:   # a TOML literal string keeps the JSON's quotes
        if "'" in args.env_kwargs or "\n" in args.env_kwargs:
            raise CliError("--env-kwargs: a JSON object without single quotes or newlines")
        fixed.append(f"env.kwargs='{args.env_kwargs}'")
    points = expand_grid(presets, sparsities, seeds, args.sets, fixed, args.config)
    if args.dry_run:   # the grid as JSON (run ids, key values, already complete or not), nothing run
        known = tirl_logging.open_store(args.out) if Path(args.out).is_dir() else None
        print(grid_json(points, known))
        return 0
    live, _viewer = _live_target(args)
    store = _store_callables(args.out, parquet=not args.no_parquet, rerun=not args.no_rerun, live=live)
    tirl_logging.check_writable(args.out, (p.experiment for p in points))
    bar = ProgressBar(len(points), "sweep", "runs", enabled=not args.quiet, eta=True)
    try:
        with tirl_logging.live.published_sweep(args.out, points, ["tirl", *args.argv], getattr(executor, "jobs", None),
                                               live=live, sweep_id=args.sweep_id, exclusive=args.exclusive) as published:
            result = run_sweep(points, executor, **store, progress=bar, on_outcome=published.outcome)
            published.finished(result)
    except KeyboardInterrupt:   # outside the executor's care (mostly before the runs start): nothing half-written
        print(f"sweep: {INTERRUPTED}", file=sys.stderr)
        return 130
    ran = len(result.outcomes)
    locked = sum(o.status == "skipped_locked" for o in result.outcomes)
    done_elsewhere = sum(o.status == "skipped_complete" for o in result.outcomes)
    ran -= locked + done_elsewhere
    print(f"sweep: {len(points)} runs in grid, {len(result.skipped_complete) + done_elsewhere} already complete, "
          f"{ran} run ({len(result.failed)} failed, {locked} left to another sweep running them) "
          f"in {result.wall_time_s:.1f} s -> {args.out}")
    for o in result.failed[:10]:
        print(f"  failed {o.run_id}: {one_line(o.error)}", file=sys.stderr)
    if result.interrupted:
        print(f"sweep: {INTERRUPTED}", file=sys.stderr)
        return 130
    return 1 if result.failed else 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    import tirl_logging  # the composition root picks the concrete store

    from tirl_core.experiments.reproduce import reproduction_points, teacher_suite_points
    from tirl_core.experiments.sweep import run_sweep
    t0 = time.perf_counter()
    executor = _executor(args)
    store = _store_callables(args.out, parquet=True)
    if args.suite == "teachers":
        points = teacher_suite_points(args.quick, args.sets, rerun=False)
        what = "error models x levels x sparsities x trust model/off/oracle, advice models, no-teacher baseline"
    else:
        points = reproduction_points(args.quick, args.sets, rerun=not args.no_rerun)
        what = "paper grid, no-teacher baseline, readings and baselines"
    tirl_logging.check_writable(args.out, (p.experiment for p in points))
    if not args.quiet:
        print(f"reproduce: {len(points)} runs ({what})", file=sys.stderr)
    # One sweep over every block: one executor, one progress bar, one resume.
    bar = ProgressBar(len(points), "reproduce", "runs", enabled=not args.quiet, eta=True)
    try:
        with tirl_logging.live.published_sweep(args.out, points, ["tirl", *args.argv],
                                               getattr(executor, "jobs", None)) as published:
            result = run_sweep(points, executor, **store, progress=bar, on_outcome=published.outcome)
            published.finished(result)
    except KeyboardInterrupt:   # outside the executor's care (mostly before the runs start)
        print(f"reproduce: {INTERRUPTED}", file=sys.stderr)
        return 130
    total_runs, failed = len(points), len(result.failed)
    for o in result.failed[:5]:
        print(f"  failed {o.run_id}: {one_line(o.error)}", file=sys.stderr)
    if result.interrupted:
        print(f"reproduce: {INTERRUPTED}", file=sys.stderr)
        return 130
    runs_s = time.perf_counter() - t0
    if args.suite == "teachers":
        from tirl_report.teachers_report import build_teachers_report  # the composition root calls the report
        report_dir = Path(args.report) if args.report else Path(args.out) / "report-teachers"
        report_path = build_teachers_report(args.out, report_dir, quick=args.quick)
    else:
        from tirl_report import build_report
        report_dir = Path(args.report) if args.report else Path(args.out) / "report"
        report_path = build_report(args.out, report_dir, quick=args.quick)
    print(f"reproduce: {total_runs} runs ({failed} failed) in {runs_s:.0f} s, report in "
          f"{time.perf_counter() - t0 - runs_s:.0f} s -> {report_path}")
    return 1 if failed else 0


def cmd_maze(args: argparse.Namespace) -> int:
    from tirl_core.env.tabular import TabularEnv
    from tirl_core.teachers.behaviours import build_teachers
    cfg = _config_from(args)
    maze = build_maze(cfg.maze)
    if args.action == "show":
        env = TabularEnv.from_maze(maze, cfg.train.step_cut_factor)
        tables = build_teachers(cfg.teachers, env, cfg.seed) if cfg.teachers else None
        zones = tables.zone.any(axis=0) if tables is not None else None
        print(maze_formats.render(maze, zones=zones), end="")
        print(f"{maze.size}x{maze.size} {maze.model}-wall maze, {int((~maze.walls).sum())} free cells, optimal path "
              f"{len(maze.optimal_path()) - 1} moves" + ("; z = erroneous zone" if zones is not None else ""))
        for k in range(tables.n_teachers if tables is not None else 0):
            if tables.zone[k].any():
                print(zone_line(tables.names[k], maze.zone_report(tables.zone[k])))
        return 0
    if not args.file:
        raise CliError("maze export needs a FILE (.txt or .npy)")
    path = Path(args.file)
    if path.suffix not in (".txt", ".npy"):
        raise CliError(f"maze export: {path} must end in .txt or .npy")
    maze_formats.save(maze, path)  # atomic: written beside the target, then renamed
    print(f"wrote {path}")
    return 0


def cmd_config(args: argparse.Namespace) -> int:
    if args.action == "fields":
        for name, tp, default, doc, allowed in field_docs():
            print(f"{name:36} {tp:6} {default!r:>14}  {doc}" + (f" [{allowed}]" if allowed else ""))
        return 0
    if args.action == "docs":
        print(render_config_docs(), end="")
        return 0
    print(json.dumps(to_dict(_config_from(args)), indent=2))
    return 0


def cmd_presets(args: argparse.Namespace) -> int:
    for name in preset_names():
        cfg = load_config(name)
        print(f"{name:6} teachers={len(cfg.teachers)} episodes={cfg.train.episodes or 'until converged'} "
              f"maze={cfg.maze.size}x{cfg.maze.size} {cfg.maze.generator}")
    return 0


def cmd_runs(args: argparse.Namespace) -> int:
    import polars as pl

    import tirl_logging
    store = tirl_logging.open_store(args.out)
    table = store.runs()
    if table.height == 0:
        print(f"no runs in {args.out}")
        return 0
    cols = [c for c in ("run_id", "experiment", "status", "outcome", "sparsity", "seed", "episodes", "total_steps")
            if c in table.columns]
    shared = table["shared"].drop_nulls() if "shared" in table.columns else pl.Series([], dtype=pl.String)
    if shared.len():   # runs computed once for many (docs/schema.md, "Shared runs")
        cols.append("shared")
    shown = table.head(args.limit) if 0 <= args.limit < table.height else table
    with pl.Config(tbl_rows=-1, tbl_width_chars=200, fmt_str_lengths=40):
        print(shown.select(cols))
    if shown.height < table.height:
        print(f"(the first {shown.height} of {table.height} run folders: --limit -1 shows all)")
    if shared.len():
        print(f"{shared.len()} runs share {shared.n_unique()} computed trajectories (shared: the trajectory whose "
              "steps they read)")
    # Why each run that is not a plain result is so (failed, corrupt, diverged): one line each.
    for row in table.filter(table["error"].is_not_null()).select("status", "run_id", "error").iter_rows():
        print(f"  {row[0]} {one_line(row[1])}: {row[2]}")
    for row in table.filter(table["status"] == "running").iter_rows(named=True):
        print(progress_line(row["run_id"], store.progress(row["run_id"])))
    return 0


def cmd_store(args: argparse.Namespace) -> int:
    """``tirl store reindex``: the catalog rebuilt from the run folders (every folder checked)."""
    import time

    from tirl_logging.store import reindex
    started = time.perf_counter()
    listed, catalogued = reindex(args.out)
    print(f"catalogued {catalogued} of {listed} run folders in {time.perf_counter() - started:.1f} s "
          f"(running, stale and corrupt runs are checked at every listing)")
    return 0


def cmd_query(args: argparse.Namespace) -> int:
    """SQL (or a .sql file of statements) over the store's DuckDB views; each result printed or written."""
    import polars as pl

    import tirl_logging  # the composition root picks the store's SQL engine
    from tirl_report import registry
    Q = tirl_logging.query
    text = args.sql
    if text.endswith(".sql") and "\n" not in text:
        try:
            text = Path(text).read_text()
        except OSError as exc:
            raise CliError(f"cannot read {args.sql}: {exc.strerror or exc}") from None
    if args.format == "parquet" and not args.to:
        raise CliError("--format parquet writes a file: give --to FILE")
    con = Q.connect(args.out, views=False)   # a SELECT reads views of its own (Q.statement)
    if registry.mentions_sql_view(text):      # the metric registry's per-run table: read only when asked
        registry.register_sql(con, tirl_logging.open_store(args.out))
    results = [(t, r) for t, r in Q.relations(con, text) if r is not None]
    if args.to and len(results) != 1:
        raise CliError(f"--to FILE takes one result, the SQL gave {len(results)}")
    for title, rel in results:
        if args.to:
            Q.write(rel, args.format, Path(args.to), title)
            print(f"wrote {args.to}", file=sys.stderr)
        elif args.format == "table":
            if len(results) > 1:
                print(f"## {title}" if title else "##")
            # Only what is shown is fetched (rows+1 says whether there is more), a batch at a time and
            # capped in bytes: a plain `select * from steps` never materialises the store. (No SQL limit:
            # DuckDB materialises a limit's input vector, 2 GB for the 10 MB x 200 link.)
            cap = Q.CLI_MAX_ROWS if args.rows < 0 else args.rows + 1
            got = Q.fetch(title, Q.capped_fetch, rel, cap)
            more = 0 <= args.rows < got.frame.height
            with pl.Config(tbl_rows=-1, tbl_cols=-1, tbl_width_chars=200):
                print(got.frame.head(args.rows) if more else got.frame)
            if more:
                print(f"(the first {args.rows} rows; the result has more: --rows -1 shows all, --to FILE writes all)")
            elif got.cut:
                print(f"tirl: {got.message() or f'the first {got.frame.height:,} rows shown'}", file=sys.stderr)
        else:
            sys.stdout.write(Q.text(rel, args.format, title))
    return 0


def cmd_open(args: argparse.Namespace) -> int:
    import subprocess

    import tirl_logging
    path = tirl_logging.open_store(args.out).recording_path(args.run_id)
    if path is None:
        raise CliError(f"run {args.run_id!r} has no recording.rrd in {args.out}")
    # The viewer installed next to this interpreter (the venv's), else whatever `rerun` is on PATH.
    local = Path(sys.executable).with_name("rerun")
    cmd = [str(local) if local.is_file() else "rerun", str(path)]
    if args.print_only:
        print(" ".join(cmd))
        return 0
    from tirl_logging.viewer import rerun_env
    return subprocess.call(cmd, env=rerun_env())


# ----------------------------------------------------------------------------- entry point

def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="tirl", description="Trust-based interactive RL workbench")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("run", help="train one agent and store the run")
    _add_config_args(r)
    r.add_argument("--env", help="the environment: maze (default) or gym:<ID>, a Gymnasium env with a known model, "
                                 "e.g. gym:FrozenLake-v1, gym:CliffWalking-v1, gym:Taxi-v4 (docs/gymnasium.md)")
    r.add_argument("--env-kwargs", metavar="JSON", help="gymnasium.make keyword arguments of --env, a JSON object, "
                                                         "e.g. '{\"map_name\": \"8x8\", \"is_slippery\": false}'")
    r.add_argument("--out", default="runs", help="store root (default runs/)")
    r.add_argument("--no-parquet", action="store_true", help="do not write the Parquet tables")
    r.add_argument("--no-rerun", action="store_true", help="do not write the Rerun recording")
    r.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    _add_live_args(r)
    r.set_defaults(func=cmd_run)

    sw = sub.add_parser("sweep", help="run a grid: presets x sparsities x seeds x --set values, in parallel, resumable")
    sw.add_argument("--preset", action="append", help="preset(s), repeat or comma-separate: --preset exp1,exp3")
    sw.add_argument("--config", help="a TOML file merged over each preset")
    sw.add_argument("--sparsity", help="comma-separated sparsities, e.g. 0,0.2,0.6")
    sw.add_argument("--seeds", type=int, default=20, help="seeds per condition (default 20, as in the paper)")
    sw.add_argument("--seed-start", type=int, default=0, help="first seed")
    sw.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=V1,V2",
                    help="a grid axis over any field, e.g. --set agent.tau=2.0,2.5 (cartesian product)")
    sw.add_argument("--no-teacher", action="store_true", help="drop all teachers")
    sw.add_argument("--env", help="gym:<ID>: every run on a Gymnasium env (as tirl run --env)")
    sw.add_argument("--env-kwargs", metavar="JSON", help="gymnasium.make keyword arguments of --env")
    sw.add_argument("--out", default="runs", help="store root (default runs/)")
    _add_execution_args(sw)
    sw.add_argument("--no-parquet", action="store_true", help="do not write the Parquet tables")
    sw.add_argument("--no-rerun", action="store_true", help="do not write Rerun recordings")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_live_args(sw)
    sw.add_argument("--exclusive", action="store_true", help="hold the store's launch lock (one at a time per store)")
    sw.add_argument("--sweep-id", help="name of the sweep's state file <out>/.sweeps/<id>.json (default: time and pid)")
    sw.add_argument("--dry-run", action="store_true", help="print the grid as JSON (run ids, already complete), run nothing")
    sw.set_defaults(func=cmd_sweep)

    rp = sub.add_parser("reproduce", help="run Exp 1-4, baselines and readings (or the teachers suite), then write "
                                          "the report from the store")
    rp.add_argument("--suite", choices=("paper", "teachers"), default="paper",
                    help="paper: Exp 1-4 and the readings; teachers: every error model against trust (docs/teachers.md)")
    rp.add_argument("--quick", action="store_true", help="a small grid (paper: 3 seeds, sparsities 0, 0.6, 1.0; "
                                                         "teachers: 3 seeds)")
    rp.add_argument("--out", default="runs", help="store root (default runs/)")
    rp.add_argument("--report", default=None, help="report folder (default <out>/report, teachers: <out>/report-teachers)")
    rp.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="applied to every run, e.g. --set maze.size=15 for a fast check")
    _add_execution_args(rp)
    rp.add_argument("--no-rerun", action="store_true", help="no Rerun recordings, even for the paper runs")
    rp.add_argument("--quiet", action="store_true", help="no progress output")
    rp.set_defaults(func=cmd_reproduce)

    m = sub.add_parser("maze", help="show or export the maze of a config")
    m.add_argument("action", choices=("show", "export"))
    m.add_argument("file", nargs="?", help="export: output file (.txt or .npy)")
    _add_config_args(m)
    m.set_defaults(func=cmd_maze)

    c = sub.add_parser("config", help="print the resolved config (show), every field with its doc (fields), or docs/config.md (docs)")
    c.add_argument("action", choices=("show", "fields", "docs"))
    _add_config_args(c)
    c.set_defaults(func=cmd_config)

    pr = sub.add_parser("presets", help="list the presets")
    pr.set_defaults(func=cmd_presets)

    ls = sub.add_parser("runs", help="list the runs of a store")
    ls.add_argument("--out", default="runs", help="store root")
    ls.add_argument("--limit", type=int, default=200, help="run folders shown (-1: all); failures and runs in "
                                                           "flight are always named below the table")
    ls.set_defaults(func=cmd_runs)

    stp = sub.add_parser("store", help="the store's own bookkeeping: reindex rebuilds its catalog from the run folders")
    stp.add_argument("action", choices=("reindex",))
    stp.add_argument("--out", default="runs", help="store root")
    stp.set_defaults(func=cmd_store)

    from tirl_logging.query import VIEWS
    q = sub.add_parser("query", help=f"SQL over the store with DuckDB: views {', '.join(VIEWS)}, run_metrics (the "
                                     "metric registry's per-run table; docs/queries.sql)")
    q.add_argument("sql", help="the SQL, or a .sql file of ;-separated statements")
    q.add_argument("--out", default="runs", help="store root")
    q.add_argument("--format", choices=("table", "csv", "parquet", "json"), default="table")
    q.add_argument("--to", metavar="FILE", help="write the result to FILE (atomic) instead of stdout")
    q.add_argument("--rows", type=int, default=40, help="table: rows shown (-1: all)")
    q.set_defaults(func=cmd_query)

    o = sub.add_parser("open", help="open a run's recording in the Rerun viewer")
    o.add_argument("run_id")
    o.add_argument("--out", default="runs", help="store root")
    o.add_argument("--print-only", action="store_true", help="print the viewer command instead of running it")
    o.set_defaults(func=cmd_open)
    add_teach_parser(sub)
    return p


def _known_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [CliError, ConfigError, MazeError]
    try:
        from tirl_logging import StoreError
        errors.append(StoreError)
    except ImportError:
        pass
    return tuple(errors)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv
    try:
        args = build_parser().parse_args(argv)
        args.argv = list(argv)
        return args.func(args)
    except KeyboardInterrupt:
        print("tirl: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `tirl ... | head`: the reader left, nothing to report
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except _known_errors() as exc:
        return _fail(one_line(exc), EXIT_USAGE, debug)
    except OSError as exc:
        return _fail(one_line(f"{exc.strerror or exc}: {exc.filename or ''}".rstrip(": ")), 1, debug)
    except MemoryError:
        return _fail("out of memory (MemoryError): a value of the config or the command line is too large for "
                     "this machine", 1, debug)
    except RecursionError:
        return _fail("input nested too deeply (RecursionError)", 1, debug)
    except Exception as exc:  # noqa: BLE001 - the one-line promise holds for the unforeseen too
        return _fail(f"{type(exc).__name__}: {one_line(exc)}" + ("" if debug else " (--debug shows the traceback)"),
                     1, debug)

