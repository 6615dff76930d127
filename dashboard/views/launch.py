"""Launch: design an experiment (a preset, every config field, the maze and each teacher's erroneous
zones drawn on it), choose its grid (sparsities x seeds x --set axes), see the run count and the time
and disk it will take (from the store's own past runs), and start it as a background ``tirl sweep``
(resumable, cancellable here, watched in Live). The design is saved in the store as a config + maze
file and the equivalent CLI command is shown. Safety rules: ``dashboard/launching.py``.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import tomllib
from pathlib import Path

import polars as pl
import streamlit as st

from dashboard import data, design as D, launching as LN
from dashboard.components import config_form as F
from dashboard.components.maze_editor import maze_editor
from tirl_core.spec.config import (AgentConfig, MazeConfig, ReadingConfig, RunConfig, TeacherConfig, TrainConfig,
                                   ZoneConfig, from_dict, preset_names, to_dict, validate)
from tirl_core.spec.text import ConfigError
from tirl_core.spec.toml_file import config_toml
from tirl_logging import StoreError, launch_running

st.title("Launch")
root = data.store_root()
STATE = "launch_design"


def fresh(config: dict, preset: str | None) -> dict:
    old = st.session_state.get(STATE, {})
    return {"config": config, "edited": None, "preset": preset, "gen": old.get("gen", 0) + 1,
            "revision": old.get("revision", 0) + 1, "checked": None}




def store_experiments() -> set[str]:
    """The experiments the store holds (a new design's name is none of them)."""
    k_ = data.key()
    runs_ = data.runs_table(k_) if Path(k_.root).is_dir() else pl.DataFrame()
    return set(runs_["experiment"].to_list()) if runs_.height else set()


if STATE not in st.session_state:
    st.session_state[STATE] = fresh(D.from_preset("exp3", store_experiments()), "exp3")
S = st.session_state[STATE]
gen = S["gen"]


def changed(rerun: bool = True) -> None:
    """The design's structure changed: widgets are rebuilt from it (new keys), the check is stale."""
    S["gen"] += 1
    S["revision"] += 1
    if rerun:
        st.rerun()


# ----------------------------------------------------------------------------- design: preset and fields

top = st.columns([2, 1, 3])
presets = preset_names()
preset = top[0].selectbox("preset", presets, index=presets.index(S["preset"]) if S["preset"] in presets else 0,
                          key=f"{gen}.preset", help="a starting point: every field below can be changed")
if preset != S["preset"]:
    st.session_state[STATE] = fresh(D.from_preset(preset, store_experiments()), preset)
    st.rerun()
cfg = S["config"]
cfg["experiment"] = top[1].text_input("experiment", cfg["experiment"], key=f"{gen}.experiment",
                                      help="the store folder of the runs (letters, digits, . _ + = -); a new name "
                                           "by default, so the runs never join a paper preset's experiment")
if cfg["experiment"] in preset_names():
    top[2].warning(f"`{cfg['experiment']}` is a preset's experiment: these runs will sit beside its paper runs "
                   "(Compare tells them apart by what differs, but the report reads them as the paper's).",
                   icon=":material/warning:")

with st.expander("Config fields (every field of the config tree, with its doc and range)", expanded=False):
    tabs = st.tabs(["maze", "agent", "reading", "train", "teachers", "as TOML"])
    with tabs[0]:
        cfg["maze"] = F.section(MazeConfig, cfg["maze"], f"{gen}.maze",
                                choices={"generator": ("dfs", "walls", "open")})
    with tabs[1]:
        cfg["agent"] = F.section(AgentConfig, cfg["agent"], f"{gen}.agent")
    with tabs[2]:
        cfg["reading"] = F.section(ReadingConfig, cfg["reading"], f"{gen}.reading", columns=2)
    with tabs[3]:
        cfg["train"] = F.section(TrainConfig, cfg["train"], f"{gen}.train")
    with tabs[4]:
        for k, teacher in enumerate(list(cfg["teachers"])):
            st.markdown(f"**teacher {k + 1}**")
            cfg["teachers"][k] = F.section(TeacherConfig, teacher, f"{gen}.teachers.{k}", columns=4)
            phases = F.schedule(teacher["schedule"], f"{gen}.teachers.{k}.schedule")
            if len(phases) != len(teacher["schedule"]):
                cfg["teachers"][k]["schedule"] = phases
                changed()
            cfg["teachers"][k]["schedule"] = phases
            if st.button("remove this teacher", key=f"{gen}.teachers.{k}.drop"):
                del cfg["teachers"][k]
                changed()
        if len(cfg["teachers"]) < 8 and st.button("add a teacher", key=f"{gen}.teachers.add"):
            cfg["teachers"].append(D.new_teacher(cfg))
            changed()
    with tabs[5]:
        st.caption("The whole config as TOML: edit and apply (a bad TOML or value shows one message).")
        try:
            current = config_toml(from_dict(RunConfig, copy.deepcopy(cfg)))
        except ConfigError as exc:
            current = f"# {exc}\n"
        text = st.text_area("config.toml", current, height=300, key=f"{gen}.toml")
        if st.button("apply TOML", key=f"{gen}.toml.apply"):
            try:
                parsed = to_dict(validate(from_dict(RunConfig, tomllib.loads(text))))
            except tomllib.TOMLDecodeError as exc:
                st.error(f"TOML syntax error: {exc}", icon=":material/error:")
            except ConfigError as exc:
                st.error(str(exc), icon=":material/error:")
            else:
                if parsed["maze"]["generator"] == "file":
                    st.error("a file maze is drawn here from its walls: load the file's preset and edit the walls "
                             "instead", icon=":material/error:")
                else:
                    st.session_state[STATE] = {**fresh(parsed, S["preset"]), "edited": None}
                    st.rerun()

# ----------------------------------------------------------------------------- the maze and the zones

preview = D.preview(cfg, S["edited"])
st.subheader("Maze and zones")
if S["preset"] in preset_names():
    for line in D.zone_fit_warnings(cfg, S["preset"]):
        st.warning(line, icon=":material/aspect_ratio:")
if preview.n == 0:
    st.error(preview.error, icon=":material/error:")
    st.stop()
names = [t["name"] for t in cfg["teachers"]]
ctl, board = st.columns([2, 3])
with ctl:
    tools = ["zones"] + (["walls"] if cfg["maze"]["model"] == "thin" else [])
    tool = st.radio("edit", tools, horizontal=True, key="launch_tool",
                    help="zones: draw the selected zone of the selected teacher; walls: click near a cell edge")
    teacher, zone = 0, 0
    if names:
        teacher = st.radio("teacher", list(range(len(names))), format_func=lambda k: names[k], horizontal=True,
                           key=f"{gen}.editor.teacher")
        zones = cfg["teachers"][teacher]["zones"]
        kinds = {v: k for k, v in D.ZONE_KINDS.items()}
        if zones:
            zone = st.selectbox("zone", list(range(len(zones))), key=f"{gen}.editor.zone.{teacher}",
                                format_func=lambda z: f"zone {z + 1}: {kinds.get(zones[z]['kind'], zones[z]['kind'])}")
            z = zones[zone]
            zfields = {f.name: f for f in dataclasses.fields(ZoneConfig)}
            if z["kind"] == "square":
                z["edge"] = F.field_widget("edge", z["edge"], zfields["edge"], int, f"{gen}.z.{teacher}.{zone}.edge")
                if z["row"] < 0 or z["col"] < 0:
                    z["path_fraction"] = F.field_widget("on the optimal path at", z["path_fraction"],
                                                        zfields["path_fraction"], float, f"{gen}.z.{teacher}.{zone}.pf")
                    st.caption("Placed by the engine on the optimal path; click or drag on the maze to place it.")
            elif z["kind"] == "diagonal":
                z["width"] = F.field_widget("width", z["width"], zfields["width"], int, f"{gen}.z.{teacher}.{zone}.w")
            if st.button("delete this zone", key=f"{gen}.editor.delete"):
                del zones[zone]
                changed()
        add = st.columns(3)
        for i, (label, kind) in enumerate(D.ZONE_KINDS.items()):
            if add[i].button(f"+ {label}", key=f"{gen}.editor.add.{kind}", help=f"add a {label} zone to {names[teacher]}"):
                zones.append(D.new_zone(kind, preview.n))
                st.session_state[f"{gen + 1}.editor.zone.{teacher}"] = len(zones) - 1
                st.session_state[f"{gen + 1}.editor.teacher"] = teacher
                changed()
    else:
        st.caption("No teacher: add one under Config fields → teachers to draw its zones.")
    if S["edited"] and st.button("undo wall edits", key=f"{gen}.walls.reset"):
        S["edited"] = None
        changed()
    preview = D.preview(cfg, S["edited"])
    rows = []
    for k, name in enumerate(names):
        rep = preview.reports[k] if k < len(preview.reports) else None
        rows.append({"teacher": name, "zone cells": rep["cells"] if rep else 0,
                     "on the optimal path": f"{rep['path_cells']} of {rep['optimal_length'] + 1}" if rep else "-",
                     "detour to avoid it": ("none possible" if rep["detour_cost"] is None else
                                            f"+{rep['detour_cost']} moves") if rep else "-"})
    if rows:
        st.table(pl.DataFrame(rows))
    st.caption(f"{preview.n}x{preview.n} {cfg['maze']['model']}-wall maze, optimal path "
               f"{max(0, len(preview.path) - 1)} moves" + (" · walls edited" if S["edited"] else ""))
with board:
    cell_px = max(6, min(32, 560 // preview.n))
    edit = maze_editor(D.editor_payload(preview, teacher, zone, "walls" if tool == "walls" else "zone",
                                        S["revision"], cell_px), key="launch_editor")
    # an edit made on a drawing of another teacher's or zone's selection is dropped (it was aimed elsewhere)
    if edit is not None and edit.get("target") == [teacher, zone]:
        cfg, S["edited"] = D.apply_edit(cfg, S["edited"], preview, teacher, zone, edit)
        S["config"] = cfg
        S["revision"] += 1
        st.rerun()
if preview.error:
    st.error(preview.error, icon=":material/error:")

# ----------------------------------------------------------------------------- the grid

st.subheader("Grid")
g = st.columns([2, 1, 1, 1])
sp_text = g[0].text_input("sparsities", "0.6" if cfg["teachers"] else "", key="launch_sparsities",
                          help="comma-separated, each teacher's sparsity for that part of the grid; empty: the "
                               "teachers' own sparsity")
seeds = int(g[1].number_input("seeds", 1, 10_000, 2, key="launch_seeds", help="seeds per condition (the paper: 20)"))
seed_start = int(g[2].number_input("first seed", 0, 2**31, 0, key="launch_seed_start"))
jobs = int(g[3].number_input("parallel runs", 1, 64, 1, key="launch_jobs",
                             help="worker processes of the sweep (1: in the sweep's own process)"))
axes_text = st.text_area("more axes (one --set per line: key=value1,value2)", "", key="launch_axes", height=80,
                         help="any config field, e.g. agent.tau=2.0,2.5 or reading.td_gate=signed,abs")
o = st.columns(2)
record = o[0].checkbox("record the Rerun recording of each run", True, key="launch_rerun")
live = o[1].checkbox("stream live to a Rerun viewer (opened from Live)", False, key="launch_live",
                     disabled=not record)

problems = []
try:
    sparsities = tuple(float(v) for v in sp_text.split(",") if v.strip())
except ValueError:
    sparsities, _ = (), problems.append(f"sparsities {sp_text!r}: expected numbers like 0,0.2,0.6")
grid = LN.Grid(sparsities, seeds, seed_start, tuple(a.strip() for a in axes_text.splitlines() if a.strip()), jobs,
               record)
if preview.error:
    problems.append("the design above cannot run yet (see the message under the maze)")
fingerprint = hashlib.sha256(json.dumps([cfg, S["edited"], grid.__dict__], sort_keys=True, default=str).encode()
                             ).hexdigest()


@st.cache_data(ttl=60, show_spinner="expanding the grid with `tirl sweep --dry-run` ...")
def dry(argv: tuple[str, ...], signature: str) -> dict:
    return LN.dry_run(list(argv))


@st.cache_data(show_spinner=False)
def learned(k: data.StoreKey) -> pl.DataFrame:
    return LN.past_runs(data.runs_table(k))


if st.button("Check the grid and estimate", key="launch_check", disabled=bool(problems), type="secondary"):
    try:
        saved = D.save_design(root, cfg, S["edited"], preview)
        argv = LN.sweep_argv(saved, grid, root, cfg)
        k = data.key()
        result = dry(tuple(argv), k.signature)
        S["checked"] = {"fingerprint": fingerprint, "saved": saved, "argv": argv, "grid": result,
                        "estimate": LN.estimate(result["runs"], learned(k) if root.is_dir() else
                                                LN.past_runs(pl.DataFrame()), jobs, record)}
    except (LN.LaunchError, ConfigError, StoreError, OSError) as exc:
        S["checked"] = None
        problems.append(str(exc))
for p in dict.fromkeys(problems):
    st.error(p, icon=":material/error:")

checked = S.get("checked")
if checked and checked["fingerprint"] != fingerprint:
    st.info("The design or the grid changed since the last check: check again before launching.",
            icon=":material/refresh:")
    checked = None
if checked:
    est, saved = checked["estimate"], checked["saved"]
    m = st.columns(4)
    m[0].metric("runs in the grid", est["runs"])
    m[1].metric("already complete", est["complete"])
    m[2].metric("estimated time", "unknown" if est["basis"]["none"] == est["todo"] and est["todo"]
                else f"{est['seconds']:.0f} s" if est["seconds"] < 120 else f"{est['seconds'] / 60:.1f} min")
    m[3].metric("estimated disk", "unknown" if est["basis"]["none"] == est["todo"] and est["todo"]
                else f"{est['bytes'] / 2**20:.1f} MB")
    basis = ", ".join(f"{v} {k}" for k, v in est["basis"].items() if v)
    st.caption(f"Estimated from the store's past runs ({basis or 'nothing to run'}); each run also pays the "
               "sweep's start-up (a few seconds).")
    st.caption(f"Saved in the store: `{saved.config_path}` and `{saved.maze_path}`. The same grid from a terminal:")
    st.code(LN.cli_command(checked["argv"]), language="bash", wrap_lines=True)
    busy = LN.starting(root) or (root.is_dir() and launch_running(root))
    if busy:
        st.warning("A launch is running on this store: one at a time (cancel it below or wait).",
                   icon=":material/hourglass_top:")
    if st.button("Launch", type="primary", key="launch_go", disabled=busy or est["todo"] == 0,
                 icon=":material/rocket_launch:"):
        launch_id = LN.new_launch_id()
        try:
            live_url = LN.LIVE.get(root / D.LAUNCHES / "rerun-live.log").live["grpc"] if live else None
            LN.start_launch(root, saved, grid, launch_id, config=cfg, live_url=live_url)
            st.toast(f"{launch_id} started: watch it in Live", icon=":material/rocket_launch:")
        except (LN.LaunchError, ConfigError, StoreError, OSError) as exc:
            st.error(str(exc), icon=":material/error:")

# ----------------------------------------------------------------------------- the launches of this store


@st.fragment(run_every=2)
def launches_panel() -> None:
    st.subheader("Launches")
    found = LN.launches(root) if root.is_dir() else []
    if not found:
        st.caption("None yet.")
        return
    st.page_link(str(Path(__file__).with_name("live.py")), label="Watch them in Live", icon=":material/monitoring:")
    for rec in found[:5]:
        with st.container(border=True):
            c = st.columns([4, 1, 1])
            c[0].markdown(f"**{rec['launch_id']}** · `{rec['state']}`"
                          + (f" · exit {rec['exit_code']}" if rec["exit_code"] is not None else ""))
            if rec["problem"]:
                c[0].caption(f"Not resumable: {rec['problem']}")
            else:
                c[0].code(rec["command"], language="bash", wrap_lines=True)
            if rec["state"] in ("starting", "running"):
                if c[1].button("Cancel", key=f"cancel.{rec['launch_id']}",
                               help="start no further run; the runs in flight land (Ctrl-C)"):
                    LN.cancel_launch(root, rec["launch_id"])
                    st.rerun(scope="fragment")
            elif rec["state"] == "cancelling":
                if c[1].button("Stop now", key=f"stop.{rec['launch_id']}",
                               help="interrupt the runs in flight too: they are stored as failed"):
                    LN.cancel_launch(root, rec["launch_id"])
            elif rec["state"] in ("interrupted", "stopped", "failed") and not rec["problem"] and c[2].button(
                    "Resume", key=f"resume.{rec['launch_id']}", help="the same grid: complete runs are skipped"):
                try:
                    LN.resume_launch(root, rec)      # the argv rebuilt from the record's checked fields
                except (LN.LaunchError, StoreError, OSError) as exc:
                    st.error(str(exc), icon=":material/error:")
                else:
                    st.rerun(scope="fragment")
            tail = LN.log_tail(root, rec["launch_id"])
            if tail:
                st.code(tail, language=None)


launches_panel()
