"""Trust: the paper's view (Figs 5-7: the trust the agent used along an episode's trajectory) beside
the trust map with never-visited cells hatched, animated over episodes in the browser with one
episode control; the zone means over visited cells as a sparkline; side by side for two teachers
(Exp 4) or two runs. Run, teacher, layout, episode and view are in the URL."""

from __future__ import annotations

import streamlit as st

from dashboard import data, teacher_labels, ui, url
from dashboard.components.trust_player import MODES, player_height, player_html
from tirl_core.spec.config import ADVICE_FIELD, ADVICE_MODELS, ADVICE_TRUST_MAP
from tirl_report import registry

st.title("Trust")
k = data.key()
candidates = ui.runs_with_teacher(k)
if candidates is None:
    st.stop()
rows = {r["run_id"]: r for r in candidates.iter_rows(named=True)}
ids = list(rows)


def label(rid: str) -> str:
    return f"{data.run_label(rows[rid])}  ({rid})"


top = st.columns([3, 2, 2])
# Opens on Exp 2 (the swap), the paper's reading, sparsity 0.6, seed 0 when the store has it.
run_id = ui.pick_run(k, candidates, "trust_run", [
    {"experiment": "exp2", "variant": "paper", "sparsity": 0.6, "seed": 0},
    {"experiment": "exp2", "variant": "paper"}, {"experiment": "exp2"}], where=top[0])
row = rows[run_id]

# A trapped run says so before anything heavy is read.
steps_bytes = data.table_bytes(k, run_id, "steps")
trapped = row.get("outcome") == "trapped"
large = steps_bytes is not None and steps_bytes > data.LARGE_STEPS_BYTES
if trapped:
    st.warning(f"This run is **trapped**: training stopped after {row.get('train.stop_after_cut_episodes') or 'several'} "
               f"consecutive episodes cut at the step limit ({row.get('episodes')} episodes, "
               f"{row.get('total_steps') or 0:,} steps). Its last trajectories are the cut ones.",
               icon=":material/block:")

maze_doc = data.attempt(f"the maze of {run_id}", data.maze, k, run_id)
if maze_doc is None:
    st.stop()
names = data.teacher_names(maze_doc)
n_teachers = len(names)

layouts = ["one teacher"] + (["two teachers"] if n_teachers >= 2 else []) + (["two runs"] if len(ids) >= 2 else [])
layout_key = f"trust_layout_{run_id}"
url.init(layout_key, "two teachers" if "two teachers" in layouts else "one teacher", "layout", url.one_of(layouts))
layout = top[1].radio("side by side", layouts, horizontal=True, key=layout_key)
panels: list[tuple[str, int]] = []
published: dict = {"layout": layout}
if layout == "two teachers":
    panels = [(run_id, 0), (run_id, 1)]
    if n_teachers > 2:
        pair = top[2].multiselect("teachers", list(range(n_teachers)), default=[0, 1], max_selections=2,
                                  format_func=lambda t: names[t], key=f"trust_pair_{run_id}")
        panels = [(run_id, t) for t in pair] or panels
else:
    teacher_key = f"trust_teacher_{run_id}"
    url.init(teacher_key, 0, "teacher", url.one_of(range(n_teachers)))
    teacher = top[2].selectbox("teacher", list(range(n_teachers)), format_func=lambda t: names[t], key=teacher_key)
    published["teacher"] = teacher
    panels = [(run_id, teacher)]
    if layout == "two runs":
        # Default partner: same experiment and seed, another sparsity or reading.
        others = [r for r in ids if r != run_id]
        same = [r for r in others if rows[r]["experiment"] == row["experiment"] and rows[r]["seed"] == row["seed"]]
        partner_key = f"trust_partner_{run_id}"
        url.init(partner_key, (same or others)[0], "partner", url.one_of(others))
        partner = st.selectbox("second run", others, format_func=label, key=partner_key)
        published["partner"] = partner
        pdoc = data.attempt(f"the maze of {partner}", data.maze, k, partner)
        if pdoc is None:
            st.stop()
        pnames = data.teacher_names(pdoc)
        if not pnames:
            st.warning(f"{partner} has no teacher.")
            st.stop()
        panels.append((partner, min(teacher, len(pnames) - 1)))


def doc_of(rid: str) -> dict:
    return maze_doc if rid == run_id else data.maze(k, rid)


def panel_title(rid: str, t: int) -> str:
    return f"{data.run_label(rows[rid])} · trust in {data.teacher_names(doc_of(rid))[t]}"


titles = tuple(panel_title(r, t) for r, t in panels)

# An advice model other than TIRL's (docs/advice-models.md) keeps its own value in the map; COACH none.
for rid in dict.fromkeys(r for r, _ in panels):
    advice = rows[rid].get(ADVICE_FIELD) or ADVICE_MODELS[0]
    held = ADVICE_TRUST_MAP.get(advice)
    if held is None:
        st.info(f"{data.md_escape(rid)}: advice model **{advice}** holds no per-state trust (feedback enters the "
                "actor's update directly): its maps have no trust to colour.", icon=":material/block:")
    elif advice != ADVICE_MODELS[0]:
        st.caption(f"{data.md_escape(rid)}: advice model **{advice}**, the map holds the {held}.")

# ----------------------------------------------------------------------------- the player (one episode control)
first_eps = data.attempt(f"the trust maps of {run_id}", data.trust_maps, k, *panels[0])
if first_eps is None:
    st.stop()
episodes_, _ = first_eps
if len(episodes_) == 0:
    st.warning(f"{run_id} has no trust maps (recorded without maps?).")
    st.stop()
swaps = sorted({e for r, t in panels for e in data.swap_episodes(doc_of(r), t)})
lo, hi = int(episodes_.min()), int(episodes_.max())
opening = next((s for s in swaps if lo <= s <= hi), hi)   # Exp 2 opens on its swap (episode 120)
try:
    start = url.int_in(lo, hi)(st.query_params.get("episode", ""))
except (ValueError, TypeError):
    start = opening
try:
    mode = url.one_of(MODES)(st.query_params.get("view", ""))
except ValueError:
    mode = "both"
published.update({"episode": start, "view": mode})

with_trajectory = True
if large:
    mb = steps_bytes / 1e6
    load_key = f"trust_load_steps_{run_id}"
    if not st.session_state.get(load_key):
        st.info(f"The steps table of this run is {mb:,.0f} MB: its trajectories (the visited cells, the paper's "
                "view) are not loaded yet. The player shows the trust maps meanwhile.", icon=":material/hourglass:")
        st.button(f"Load the trajectories ({mb:,.0f} MB of steps)", key=f"{load_key}_button",
                  on_click=lambda: st.session_state.__setitem__(load_key, True))
        with_trajectory = False

for s in swaps:
    st.caption(f"Teacher swap at episode {s}: " + " → ".join(
        f"{lab} from {st_}" for st_, lab, _ in teacher_labels.phases(maze_doc, panels[0][1], row)) + ".")

# The run's end in the registry's numbers: the same values under the same names as Runs, the report's
# run_metrics.csv and the SQL view run_metrics.
TRUST_AT_END = ("traj_own", "map_visited_in", "map_in", "traj_out", "map_visited_out", "map_out")


def end_captions() -> None:
    for rid, t in panels:
        end = data.attempt(f"the metrics of {rid}", data.run_metrics_of, k, rid)
        if not end:
            continue
        shown = [registry.metric(f"{m}_t{t}") for m in TRUST_AT_END]
        parts = " · ".join(f"{m.label} **{m.text(end.get(m.id), end)}**" for m in shown)
        st.caption(f"End of {data.md_escape(rid)} (episode {end.get('last_episode')}), trust in "
                   f"{data.md_escape(data.teacher_names(doc_of(rid))[t])}: {parts}.",
                   help=" ".join(f"{m.label}: {m.help}" for m in shown))


# The player draws square mazes; a gym env's other grids and state lists get the chosen episode as charts.
docs = {r: doc_of(r) for r, _ in panels}
if not all(data.grid_kind(docs[r]) == "square" for r, _ in panels):
    from dashboard.trust_static import episode_panels
    episode = ui.pick_episode("episode", episodes_, start, f"trust_episode_{run_id}")
    st.caption("No animation for this environment (the player draws square grids): the chosen episode below.")
    episode_panels(k, panels, titles, docs, episode)
    end_captions()
    url.publish({**published, "episode": episode}, defaults={"layout": "one teacher", "teacher": 0})
    st.stop()

canvas_px = 380 if len(panels) == 1 else 210     # two panels of two views side by side fit the page
with st.spinner("reading the maps and trajectories…"):
    payload = data.attempt("the trust maps", data.player_payload, k, tuple(panels), titles, with_trajectory, canvas_px)
if payload is not None:
    has_paths = any("trajectory" in p for p in payload["panels"])
    payload = {**payload, "start_episode": start, "fps": 10, "mode": mode if has_paths else "map"}
    st.iframe(player_html(payload), height=player_height(payload), alt="trust map animation over episodes")
    n_frames = len(payload["panels"][0]["episodes"])
    st.caption(f"One control for everything above: the slider, play/pause (space), ← → step. {n_frames} maps per panel "
               f"sent once ({'every episode' if n_frames == hi - lo + 1 else 'subsampled'}). Left: the cells the agent "
               "visited in the episode, coloured by the trust it had in the teacher when it chose its action there "
               "(the paper's Figs 5-7). Right: the trust map after the episode, cells never visited so far grey and "
               "hatched (they still hold the initial trust). The sparkline's means are over visited cells. "
               "Solid outline: the panel teacher's zone; dashed: another teacher's; magenta outline: the optimal path.")

for note in {data.kinds_caption(docs[r]) for r, _ in panels} - {None}:   # the player draws them (holes)
    st.caption(note)
end_captions()
url.publish(published, defaults={"layout": "two teachers" if "two teachers" in layouts else "one teacher",
                                 "teacher": 0, "episode": opening, "view": "both"})
