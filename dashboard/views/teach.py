"""Teach: you are the teacher. Pick a preset's maze (and, if you like, some of its simulated teachers
to teach beside you, MTIS), then instruct the agent with the arrow keys and judge its last action
with + / -, while the trust model judges you. Stopping stores the session as a run (teacher kind
``human``) that Runs, Compare, Trust and Replay show like any other; a stopped session resumes.

The engine runs in its own ``tirl teach serve`` process (``dashboard/teaching.py``); the canvas
(``components/teach_canvas.py``) batches steps and key presses so no step costs a page rerun.
Controls, timing and how to compare yourself with the simulated teachers: docs/human-teacher.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import streamlit as st

from dashboard import data, design as D, launching as LN
from dashboard.components.teach_canvas import request_of, teach_canvas
from dashboard.design import SavedDesign
from dashboard.teaching import TeachError, TeachProcess, in_flight, serve_argv
from tirl_core.spec.config import HUMAN, load_config, preset_names
from tirl_core.spec.records import (ACTION_ARROWS, ACTION_DELTAS, ACTOR_COLOR, GOAL_COLOR, NO_TRUST_CODE, START_COLOR,
                                    TRUST_CODE_MAX, TRUST_SCALE, UNVISITED_COLOR, teacher_color)
from tirl_core.spec.signal_log import HUMAN_TEACHER, KIND_COLUMN
import tirl_logging
from tirl_logging import StoreError
from tirl_logging.human_signals import COUNTERPART_FILE, journals
from tirl_report.figures import EMPTY_CELL_COLOR, PATH_COLOR, WALL_COLOR

PROC, REPLY, ERROR, STORED, CANVAS = "teach_proc", "teach_reply", "teach_error", "teach_stored", "teach_canvas"
STATIC = "teach_static"

st.title("Teach")
root = data.store_root()


def teaching_runs(k: data.StoreKey) -> pl.DataFrame:
    """Complete runs whose teacher 0 is a person (from the runs table's flattened config)."""
    runs = data.attempt("the runs of the store", data.runs_table, k)
    if runs is None or runs.height == 0 or KIND_COLUMN not in runs.columns:
        return pl.DataFrame()
    return runs.filter((pl.col(KIND_COLUMN) == HUMAN) & (pl.col("status") == data.COMPLETE))


def start(argv: list[str]) -> None:
    old = st.session_state.get(PROC)
    if old is not None and old.alive():
        old.abandon()                         # what it was taught is stored by the process itself
    st.session_state.pop(REPLY, None)
    st.session_state.pop(ERROR, None)
    st.session_state.pop(STORED, None)
    try:
        with st.spinner("starting the engine (loading the compiled kernel)..."):
            st.session_state[PROC] = TeachProcess(argv)
    except TeachError as exc:
        st.session_state.pop(PROC, None)
        st.session_state[ERROR] = str(exc)


def run_counterparts(stored: dict) -> None:
    """Start the counterpart sweep as the Launch view starts sweeps (one at a time per store, in the
    background, watched in Live)."""
    c = st.columns([1, 3])
    seeds = c[0].number_input("seeds", 1, 100, 10, key="teach_counterpart_seeds")
    if not c[1].button("Run the simulated counterparts now", icon=":material/rocket_launch:",
                       help="a background tirl sweep of counterpart.toml into this store; Live shows it"):
        return
    run_dir = Path(stored["run_dir"]).resolve()
    design = SavedDesign(design_id=stored["run_id"], folder=run_dir, config_path=run_dir / COUNTERPART_FILE,
                         maze_path=run_dir / "maze.json")
    launch_id = LN.new_launch_id()
    try:
        LN.start_launch(root, design, LN.Grid(seeds=int(seeds), jobs=1), launch_id)
    except (LN.LaunchError, StoreError, OSError) as exc:
        st.error(str(exc), icon=":material/error:")
        return
    st.success(f"Started {int(seeds)} counterpart runs: **Live** shows them; then **Compare**.",
               icon=":material/rocket_launch:")


# ----------------------------------------------------------------------------- the set-up

proc: TeachProcess | None = st.session_state.get(PROC)
if proc is None or not proc.alive():
    stored = st.session_state.get(STORED)
    if stored and stored.get("nothing"):
        st.info("Stopped before any step was played: nothing to store.", icon=":material/info:")
    elif stored:
        st.success(f"Stored run `{stored['run_id']}`: {stored['total_steps']} steps, {stored['episodes']} episode(s), "
                   f"outcome {stored['status']}. It is in Runs, Compare, Trust and Replay.", icon=":material/check:")
        if stored.get("dropped"):
            st.warning(f"Stored what was valid: {stored['dropped']}.", icon=":material/warning:")
        summary = data.attempt("the stored session", lambda: tirl_logging.open_store(root).manifest(stored["run_id"]))
        teaching = (summary or {}).get("teaching") or {}
        if teaching:
            st.markdown(f"You gave **{teaching['instructions']} instructions** and **{teaching['feedback']} "
                        f"feedback** in {teaching['steps']} steps: measured sparsity "
                        f"{teaching['instruction_sparsity']:.3f} (instructions), {teaching['feedback_sparsity']:.3f} "
                        f"(feedback), {teaching['sparsity']:.3f} (either) per step.")
        st.markdown("Compare yourself with a simulated expert teaching as often as you did (same maze, agent "
                    "and seed grid; then Compare, this experiment, grouped by `teachers.0.kind`):")
        st.code(f"tirl sweep --config {stored['run_dir']}/counterpart.toml --seeds 10 --out {root}", language="bash",
                wrap_lines=True)
        run_counterparts(stored)
        links = st.columns(4)
        for col, (view, label) in zip(links, [("compare", "Compare"), ("trust", "Trust"), ("teachers", "Teachers"),
                                               ("replay", "Replay")]):
            col.page_link(f"views/{view}.py", label=f"{label} this run", query_params={"run": stored["run_id"]})
        with st.expander("fingerprints of the live session's tables (a replay of the stored signals gives the same)"):
            st.json(stored["fingerprints"])
    if st.session_state.get(ERROR):
        st.error(st.session_state[ERROR], icon=":material/error:")
    flying = in_flight()
    if flying:      # e.g. the page was reloaded mid-session: its process still teaches
        c = st.columns([3, 1])
        rid = c[0].selectbox("a session in flight on this dashboard (the page was left or reloaded)", list(flying),
                             key="teach_reconnect_id")
        if c[1].button("Reconnect", icon=":material/link:"):
            st.session_state[PROC] = flying[rid]
            for key in (REPLY, ERROR, STORED, STATIC):
                st.session_state.pop(key, None)
            st.rerun()
    new, resume = st.tabs(["New session", "Resume a session"])
    with new:
        presets = [p for p in preset_names() if p != "none"]
        c = st.columns([2, 1, 1, 1])
        preset = c[0].selectbox("preset (its maze, agent and teachers)", presets,
                                index=presets.index("exp1") if "exp1" in presets else 0, key="teach_preset")
        base = load_config(preset)
        size = c[1].number_input("maze size", 5, int(base.maze.size), min(15, int(base.maze.size)), key="teach_size",
                                 help="edge of the maze in cells; the preset's zones are placed by the maze's geometry")
        seed = c[2].number_input("seed", 0, 2**31 - 1, 0, key="teach_seed")
        blind = c[3].toggle("blind", value=False, key="teach_blind",
                            help="hide the optimal path and every zone: teach as a person who does not know the way")
        names = [t.name for t in base.teachers]
        keep = st.multiselect("simulated teachers beside you (MTIS)", list(range(len(names))),
                              format_func=lambda k: f"{names[k]} (sparsity {base.teachers[k].sparsity:g}, "
                                                    f"{len(base.teachers[k].zones)} zone(s))", key="teach_keep")
        with_zones = [k for k, t in enumerate(base.teachers) if t.zones]
        zones_of = st.selectbox("play where a simulated teacher errs (its zones become yours)", [None] + with_zones,
                                format_func=lambda k: "no zones" if k is None else f"{names[k]}'s zones",
                                key="teach_zones_of",
                                help="geometry only: the trust in and out of the zone, the zone maps and the "
                                     "Teachers view's in/out-of-zone counts then measure you there; shown in your "
                                     "colour unless blind")
        if st.button("Start teaching", icon=":material/school:", type="primary"):
            sets = {"maze.size": int(size)} if size != base.maze.size else {}
            start(serve_argv(root, preset=preset, sets=sets, keep=list(keep), zones_of=zones_of, seed=int(seed),
                             blind=blind))
            st.rerun()
    with resume:
        k = data.key(root) if root.is_dir() else None
        stopped = teaching_runs(k) if k else pl.DataFrame()
        stored_ids = stopped["run_id"].to_list() if stopped.height else []
        ids = stored_ids + [j for j in journals(root) if j not in stored_ids]
        if not ids:
            st.caption("No stopped teaching session in this store yet.")
        else:
            rid = st.selectbox("session", ids, key="teach_resume_id",
                               help="a stored teaching run, or the journal of a session whose process died")
            busy = journals(root, in_flight=True)
            if rid in busy:
                st.warning("This session is being taught right now (its process is alive): resuming it here "
                           "would make two sessions of one run.", icon=":material/warning:")
            if st.button("Resume", icon=":material/play_arrow:"):
                start(serve_argv(root, resume=rid))      # blind or not, as the session began
                st.rerun()
    st.stop()


# ----------------------------------------------------------------------------- the session

hello = proc.hello
cfg_doc = hello["config"]
preview = D.preview(cfg_doc)
if preview.maze is None:
    st.error(preview.error or "the maze cannot be drawn")
    st.stop()
blind = bool(hello.get("blind"))
n = preview.n
teachers = hello["teachers"]
zones = []
if not blind:
    for k, masks in enumerate(preview.zone_masks):
        union = np.zeros((n, n), bool)
        for m in masks:
            if m is not None:
                union |= m
        if union.any():
            zones.append({"fill": teacher_color(k) + "55", "mask": D.edge_rows(union)})

st.caption(f"Run `{hello['run_id']}` · sitting {hello['sitting'] + 1} · teachers: "
           + ", ".join(f"{t}{' (you)' if k == 0 else ''}" for k, t in enumerate(teachers))
           + f" · Tthr {hello['trust_threshold']:g}, ifr {hello['ifr']:g}"
           + (" · blind: the optimal path and the zones are hidden" if blind else ""))
if hello.get("dropped"):
    st.warning(f"Resumed from what was valid: {hello['dropped']}.", icon=":material/warning:")
st.caption("Keys: arrows instruct the next action · `+`/`-` judge the last action · space plays/pauses · "
           "`.` one step. The agent's colour says who chose its action (grey: its own policy).")


def on_request() -> None:
    req = request_of(CANVAS)
    p: TeachProcess | None = st.session_state.get(PROC)
    if req is None or p is None:
        return
    try:
        if req.get("stop"):
            if req.get("events"):
                p.advance(req["events"], 0)
            st.session_state[STORED] = p.stop() or {"nothing": True}
            return
        view = p.advance(req.get("events") or [], int(req.get("n") or 0))
        st.session_state[REPLY] = {**view, "seq": req.get("seq"), "session": req.get("session"),
                                   "nonce": req.get("nonce")}
        st.session_state.pop(ERROR, None)
    except TeachError as exc:
        st.session_state[ERROR] = str(exc)
        st.session_state[REPLY] = {**(st.session_state.get(REPLY) or {}), "steps": [], "seq": req.get("seq"),
                                   "session": req.get("session"), "nonce": req.get("nonce")}


@st.fragment
def canvas() -> None:
    p: TeachProcess | None = st.session_state.get(PROC)
    if st.session_state.get(STORED) or p is None or not p.alive():
        st.rerun(scope="app")
    if st.session_state.get(ERROR):
        st.error(st.session_state[ERROR], icon=":material/error:")
    session = hello["run_id"] + f"/{hello['sitting']}"
    static = st.session_state.get(STATIC)
    if static is None or static["session"] != session:     # built once per sitting: a round trip sends it as is
        cell = int(max(6, min(24, 360 // n)))     # two maze panels and the side panel side by side
        static = st.session_state[STATIC] = {
            "session": session, "n": n, "cell": cell,
            "east": D.edge_rows(preview.east), "south": D.edge_rows(preview.south), "walls": D.edge_rows(preview.walls),
            "start": list(map(int, preview.start)), "goal": list(map(int, preview.goal)),
            "path": [] if blind else [list(map(int, rc)) for rc in preview.path], "zones": zones,
            "arrows": list(ACTION_ARROWS), "deltas": ACTION_DELTAS.tolist(), "human": HUMAN_TEACHER,
            "codes": {"max": TRUST_CODE_MAX, "none": NO_TRUST_CODE},
            "colors": {"wall": WALL_COLOR, "path": PATH_COLOR, "start": START_COLOR, "goal": GOAL_COLOR,
                       "actor": ACTOR_COLOR, "free": EMPTY_CELL_COLOR, "scheme": list(TRUST_SCALE),
                       "unvisited": UNVISITED_COLOR,
                       "teachers": [teacher_color(k) for k in range(len(teachers))]}}
    payload = {**static, "state": p.view["state"], "global": p.view["global"], "trust_codes": p.view["trust_codes"],
               "reply": st.session_state.get(REPLY), "error": st.session_state.get(ERROR)}
    teach_canvas(payload, CANVAS, on_request)
    v = p.view
    used = v.get("used", v["signals"])
    st.caption(f"{v['global']} steps · {used} signals used (the stored run's count; {v['signals']} presses, "
               f"replaced ones and stops included) · your measured sparsity: instructions "
               f"{v['instruction_sparsity']:.3f}, feedback {v['feedback_sparsity']:.3f} per step")


canvas()
