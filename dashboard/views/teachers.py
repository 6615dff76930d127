"""Teachers: what the agent learned about each teacher (H at a state, the H-derived policy against the
actor's), its trust against the teacher's true correctness (maps and reliability diagram), and what
the teacher did over episodes (instructions given / followed / ignored, feedback +/-), inside vs
outside the teacher's erroneous zone. Opens on a teacher that speaks; a state is picked by clicking
a map."""

from __future__ import annotations

import numpy as np
import polars as pl
import streamlit as st

from dashboard import charts, data, teacher_labels, ui, url
from tirl_core.env.maze import optimal_actions_of
from tirl_core.spec.config import ADVICE_FIELD, ADVICE_MODELS, ADVICE_TRUST_MAP
from tirl_logging.layout import correctness_at
from tirl_report import figures, registry
from tirl_report.metrics import greedy_actions, zone_of
from tirl_report.teachers_suite import figures as suite_figures
from tirl_report.teachers_suite import metrics as suite_metrics


H_EXPLAINED = ("**H(s, a)** is what the agent learned from the teacher's ±1 feedback: a SARSA value of the "
               "feedback (paper Alg. 3). H > 0: the teacher's feedback favours action a in s; H < 0: it "
               "disapproves; 0: no feedback there yet. Trust T(s) is the overlap of softmax(H(s, ·)) with π(s, ·).")
CELL_PICK = "cell"          # the policy maps' click selection
TIRL = ADVICE_MODELS[0]
NO_TRUST = "no per-state trust"

st.title("Teachers")
k = data.key()
candidates = ui.runs_with_teacher(k)
if candidates is None:
    st.stop()
# Teachers that speak first: a run at sparsity 0 has nothing to show, it is never the one the view opens on.
speaking = pl.col("sparsity").fill_null(0) > 0
candidates = pl.concat([candidates.filter(speaking), candidates.filter(~speaking)])
rows = {r["run_id"]: r for r in candidates.iter_rows(named=True)}
top = st.columns([3, 1.3, 3])
run_id = ui.pick_run(k, candidates, "teachers_run",
                     [{"experiment": e, "variant": "paper", "sparsity": 0.6} for e in ("exp4", "exp3", "exp2")]
                     + [{"experiment": e, "variant": "paper"} for e in ("exp4", "exp3", "exp2")], where=top[0])
doc = data.attempt(f"the maze of {run_id}", data.maze, k, run_id)
if doc is None:
    st.stop()
names = data.teacher_names(doc)
teacher_key = f"teachers_teacher_{run_id}"
url.init(teacher_key, 0, "teacher", url.one_of(range(len(names))))
teacher = top[1].selectbox("teacher", list(range(len(names))), format_func=lambda t: names[t], key=teacher_key)
walls = doc["walls"]
n_rows, n_cols = walls.shape                  # a gym env: its grid, or one row of states
kind, labels, arrows = data.grid_kind(doc), data.action_labels(doc), data.action_arrows(doc)
zones = figures.zone_geometries(doc)
zone = zone_of(doc, teacher)
optimal = optimal_actions_of(doc)   # stored in maze.json; older stores: the engine's BFS on the stored maze
swaps = data.swap_episodes(doc, teacher)
t = teacher

# A silent teacher (sparsity 0, or no signal in any episode) has no H, no signals: say so, show nothing empty.
signal_cols = [f"{c}_t{t}" for c in ("instructions", "feedback_pos", "feedback_neg")]
totals = data.attempt("the episode table", data.episodes, k, (run_id,), tuple(signal_cols))
spoke = None
if totals is not None and totals[0].height and all(c in totals[0].columns for c in signal_cols):
    spoke = int(totals[0].select(sum(pl.col(c).cast(pl.Int64).sum() for c in signal_cols)).item())
if (rows[run_id].get("sparsity") or 0) == 0 or spoke == 0:
    st.info(f"{names[teacher]} is **silent** in this run (sparsity {rows[run_id].get('sparsity') or 0:g}): it gave no "
            "instruction and no feedback, so H stays 0 and there are no signals to show. Pick a run with sparsity > 0.",
            icon=":material/volume_off:")
    url.publish({"teacher": teacher}, defaults={"teacher": 0})
    st.stop()

map_episodes = data.attempt(f"the maps of {run_id}", data.trust_maps, k, run_id, teacher)
if map_episodes is None:
    st.stop()
if len(map_episodes[0]) == 0:
    st.warning(f"{run_id} has no maps (recorded without them?): H and policies cannot be shown.")
    st.stop()
episode_key = f"teachers_episode_{run_id}"
eps_with_maps = [int(e) for e in map_episodes[0]]
url.init(episode_key, eps_with_maps[-1], "episode", url.one_of(eps_with_maps))
episode = ui.pick_episode("episode", map_episodes[0], st.session_state[episode_key], episode_key, where=top[2])
person = teacher_labels.is_person(rows[run_id], teacher)
# The run's advice model (docs/advice-models.md): what its trust map holds, if it holds one (COACH: none).
advice = rows[run_id].get(ADVICE_FIELD) or TIRL
held = ADVICE_TRUST_MAP.get(advice)
if advice != TIRL:
    st.caption(f"Advice model **{advice}**: the trust map holds "
               + (f"the {held}" if held else f"nothing ({NO_TRUST}: feedback enters the actor's update directly)")
               + "; H (below) is TIRL's and stays 0 under this model. docs/advice-models.md")
label = teacher_labels.label_at(teacher_labels.phases(doc, teacher, rows[run_id]), episode)
if label:
    st.caption(f"**{data.md_escape(names[teacher])}** at episode {episode}: {data.md_escape(label)}")


def default_state() -> tuple[int, int]:
    """A free cell of the optimal path inside the teacher's zone (where it matters), else the start."""
    for r, c in doc["optimal_path"]:
        if zone[r, c] and not walls[r, c]:
            return int(r), int(c)
    return tuple(int(v) for v in doc["start"])


# ----------------------------------------------------------------------------- the state: typed, or clicked on a map
row_key, col_key = f"teachers_row_{run_id}_{teacher}", f"teachers_col_{run_id}_{teacher}"
r0, c0 = default_state()
url.init(row_key, r0, "row", url.int_in(0, n_rows - 1))
url.init(col_key, c0, "col", url.int_in(0, n_cols - 1))
for chart_key in ("teachers_h_policy", "teachers_pi_policy"):
    clicked = ui.clicked_cell(chart_key, CELL_PICK)
    applied = f"_applied_{chart_key}"
    if clicked is not None and clicked != st.session_state.get(applied):
        st.session_state[applied] = clicked
        st.session_state[row_key], st.session_state[col_key] = clicked

st.subheader("H at a state")
st.markdown(H_EXPLAINED)
s1, s2, s3 = st.columns([1, 1, 4])
if kind == "states":
    state = (0, int(s1.number_input("state", 0, n_cols - 1, key=col_key)))
else:
    row = s1.number_input("row", 0, n_rows - 1, key=row_key)
    col = s2.number_input("col", 0, n_cols - 1, key=col_key)
    state = (int(row), int(col))
url.publish({"teacher": teacher, "episode": episode, "row": state[0], "col": state[1]},
            defaults={"teacher": 0, "episode": eps_with_maps[-1], "row": r0, "col": c0})

h = data.attempt(f"H of {names[teacher]} at episode {episode}", data.h_table, k, run_id, episode, teacher)
pi = data.attempt(f"the actor's policy at episode {episode}", data.policy, k, run_id, episode)
tmap = data.attempt(f"the trust map at episode {episode}", data.trust_map, k, run_id, episode, teacher)
if walls[state]:
    s3.warning(f"Cell {state} is a wall (or a state the agent never acts in): pick a free cell.")
elif h is not None and pi is not None:
    where = "inside" if zone[state] else "outside"
    trust_here = float(tmap[state]) if tmap is not None else float("nan")
    with s3:
        m = st.columns(4)
        m[0].metric("trust at s", f"{trust_here:.3f}" if held else NO_TRUST,
                    help=None if held else f"{advice} holds {NO_TRUST}")
        m[1].metric("zone", f"{where}")
        h_best, pi_best = int(greedy_actions(h[state])), int(greedy_actions(pi[state], 1e-6))
        m[2].metric("argmax H", arrows[h_best] if h_best >= 0 else "·",
                    help="· : no single best action (H ties, e.g. only disapproval so far)")
        m[3].metric("argmax π", arrows[pi_best] if pi_best >= 0 else "·")
    charts.show(charts.figure(
        figures.action_values_chart, {f"H of {names[teacher]}": h[state], "actor π(a|s)": pi[state]}, optimal[state],
        labels=labels, title=f"H of {names[teacher]} and the actor's π at state {state} after episode {episode} "
                             f"({where} the zone); one y scale"), key="teachers_state_chart", width="content")
    st.dataframe(pl.DataFrame({"action": labels,
                               "H(s, a)": h[state].astype(float), "π(a | s)": pi[state].astype(float),
                               "optimal": optimal[state].tolist()}), hide_index=True, key="teachers_state_table", width="content",
                 column_config={"H(s, a)": st.column_config.NumberColumn(format="%.4f"),
                                "π(a | s)": st.column_config.NumberColumn(format="%.4f")})

# ----------------------------------------------------------------------------- policies over the maze
st.subheader("The H-derived policy vs the actor's policy")
st.caption("Each arrow is the greedy action in its cell (green: optimal, red: not, pointing where the wrong choice "
           "goes). Click a cell to look at H and π there.")
if h is not None and pi is not None:
    free = ~walls
    h_actions, pi_actions = greedy_actions(h), greedy_actions(pi, 1e-6)
    cell = max(6, min(26, 380 // max(n_rows, n_cols)))
    pc = st.columns(2) if kind != "states" else []
    if kind == "states":
        st.caption("This environment has no grid to draw the policies on: the table compares them state by state.")
    for where, actions, title, key_ in [] if kind == "states" else (
            (pc[0], h_actions, f"argmax H of {names[teacher]} (episode {episode})", "teachers_h_policy"),
            (pc[1], pi_actions, f"argmax π, the actor (episode {episode})", "teachers_pi_policy")):
        ui.maze_chart(charts.figure(figures.policy_chart, walls, actions, optimal, zones=zones,
                                    path=doc["optimal_path"], cell=cell, highlight=state, teacher_names=names,
                                    title=title, segments=doc["wall_segments"], select=CELL_PICK, arrows=arrows),
                      key=key_, where=where, on_select="rerun")

    def share(actions: np.ndarray, mask: np.ndarray) -> str:
        cells = mask & free & (actions >= 0)
        if not cells.any():
            return "–"
        good = optimal[cells, actions[cells]]
        return f"{good.mean():.0%} of {cells.sum()}"

    agree = free & (h_actions >= 0) & (pi_actions >= 0)
    st.dataframe(pl.DataFrame({
        "policy": [f"argmax H ({names[teacher]})", "argmax π (actor)"],
        "optimal inside the zone": [share(h_actions, zone), share(pi_actions, zone)],
        "optimal outside the zone": [share(h_actions, ~zone), share(pi_actions, ~zone)],
    }), hide_index=True, key="teachers_policy_table", width="content")
    if agree.any():
        st.caption(f"argmax H and argmax π agree on {(h_actions[agree] == pi_actions[agree]).mean():.0%} of the "
                   f"{agree.sum()} cells where both have a preference. Optimal = "
                   + ("moves closer to the goal (BFS)." if doc.get("env") is None else "greedy in Q* (value iteration)."))

# ----------------------------------------------------------------------------- trust vs the true correctness
st.subheader("Trust against the teacher's true correctness")
correct_segments = doc["teachers"][teacher].get("correctness")
if person:
    st.info(f"{names[teacher]} is {teacher_labels.PERSON}: no one knows where a person's instructions are right, "
            "so there is no true correctness to hold the trust against.", icon=":material/person:")
    pc = st.columns(3)
    for where, m in zip(pc, (registry.metric("auc"), registry.metric("calibration_gap"))):
        where.metric(m.label, registry.UNKNOWN, help=f"{m.help} A person's correctness is {registry.UNKNOWN}.")
elif correct_segments is None:
    st.info("This run was stored before the error models: its maze.json has no correctness map.")
elif not held:
    st.info(f"**{advice}** holds {NO_TRUST}: there is no trust map to hold against the teacher's true correctness "
            "(the map below). Its detection AUC and calibration are undefined.", icon=":material/block:")
    if kind != "states":
        error = doc["teachers"][teacher].get("error") or {}
        cell = max(3, min(24, 340 // max(n_rows, n_cols)))
        correct = correctness_at(correct_segments, episode).astype(np.float64)
        ui.maze_chart(charts.figure(figures.trust_map_chart, walls, values=np.where(walls, np.nan, correct),
                                    path=doc["optimal_path"], zones=zones,
                                    title=f"true correctness of {names[teacher]} ({error.get('label', 'zone')})",
                                    value_title="correctness", cell=cell,
                                    teacher_names=names, segments=doc["wall_segments"]),
                      key="teachers_correct_map")
elif tmap is not None:
    correct = correctness_at(correct_segments, episode).astype(np.float64)
    first = data.attempt("the visited states", data.first_visits, k, run_id)
    visited = None if first is None else ((first >= 0) & (first <= episode)).reshape(walls.shape)
    error = doc["teachers"][teacher].get("error") or {}
    cc = st.columns(2) if kind != "states" else []
    cell = max(3, min(24, 340 // max(n_rows, n_cols)))
    for where, values, title, key_, vt in [] if kind == "states" else (
            (cc[0], tmap, f"trust in {names[teacher]} after episode {episode}"
             + ("" if advice == TIRL else f": {advice}'s {held}") + " (hatched: never visited)",
             "teachers_trust_map", "trust"),
            (cc[1], correct, f"true correctness of {names[teacher]} ({error.get('label', 'zone')})",
             "teachers_correct_map", "correctness")):
        ui.maze_chart(charts.figure(figures.trust_map_chart, walls, values=np.where(walls, np.nan, values),
                                    path=doc["optimal_path"], zones=zones, title=title, value_title=vt, cell=cell,
                                    teacher_names=names, segments=doc["wall_segments"],
                                    visited=visited if vt == "trust" else None),
                      key=key_, where=where)
    if first is not None:
        seen = np.flatnonzero((first >= 0) & (first <= episode))
        trust_v, correct_v = tmap.ravel()[seen].astype(np.float64), correct.ravel()[seen]
        bins = suite_metrics.calibration_bins(trust_v, correct_v).with_columns(
            pl.lit("this run").alias("level"), pl.col("trust").alias("lo"), pl.col("trust").alias("hi"))
        dc = st.columns([1.3, 1, 1])
        charts.show(charts.figure(suite_figures.calibration_chart, bins,
                                  title=f"visited states up to episode {episode}", facet=None, width=260, height=260),
                    key="teachers_calibration", where=dc[0], width="content", theme=None)
        with dc[1]:
            auc, gap = registry.metric("auc"), registry.metric("calibration_gap")
            st.metric(auc.label, auc.text(suite_metrics.soft_auc(1.0 - trust_v, 1.0 - correct_v)), help=auc.help)
            st.metric(gap.label, gap.text(suite_metrics.calibration_gap(bins)), help=gap.help)
    st.caption("Correctness c(s): the probability that the teacher's instruction at s is optimal under its error "
               "model (computed by the engine, stored in maze.json; 1 in expert phases). The diagram bins the visited "
               "states by c(s) and shows their mean trust: on the diagonal, trust is calibrated.")

# ----------------------------------------------------------------------------- signals over episodes
st.subheader("Teacher signals over episodes")
counter_cols = [f"{c}_t{t}" for c in ("instructions", "followed", "ignored", "feedback_pos", "feedback_neg", "steps_in_zone",
                                       "steps_out_zone")]
split = ("instructions", "followed", "feedback_pos", "feedback_neg")
split_cols = [f"{c}_{w}_zone_t{t}" for c in split for w in ("in", "out")]
got = data.attempt("the episode table", data.episodes, k, (run_id,), tuple(counter_cols + split_cols))
if got is not None:
    frame, bad = got
    if bad:
        st.error(f"Episode table of {run_id} unreadable: {data.md_escape(bad.get(run_id))}")
    elif frame.height:
        o1, o2, _ = st.columns([2, 2, 3])
        smooth = o1.slider("smoothing (episodes)", 1, 31, 1, step=2, key="teachers_smooth")
        url.init("teachers_rate", True, "rate", url.flag)
        rate = o2.toggle("per step spent there (rate)", key="teachers_rate",
                         help="divide inside/outside counts by the steps taken inside/outside the zone; off: counts")

        def smoothed(expr: pl.Expr) -> pl.Expr:
            return expr.rolling_mean(smooth, min_samples=1) if smooth > 1 else expr

        labels = {"instructions": "instructions given", "followed": "followed", "ignored": "ignored",
                  "feedback_pos": "feedback +", "feedback_neg": "feedback −"}
        has_zone = bool(zone.any())
        if all(c in frame.columns for c in split_cols) and has_zone:
            parts = []
            for c in split:
                for w, name in (("in", "inside the zone"), ("out", "outside the zone")):
                    expr = pl.col(f"{c}_{w}_zone_t{t}").cast(pl.Float64)
                    if rate and f"steps_{w}_zone_t{t}" in frame.columns:
                        expr = expr / pl.col(f"steps_{w}_zone_t{t}").cast(pl.Float64).replace(0, None)
                    parts.append(frame.select("episode", smoothed(expr).alias("value"))
                                 .with_columns(pl.lit(labels[c]).alias("signal"), pl.lit(name).alias("where")))
            charts.show(charts.figure(
                figures.signals_chart, pl.concat(parts), color="where", facet="signal", width=760, height=150,
                swap_episode=swaps[0] if swaps else None, y_title="per step spent there" if rate else "per episode",
                title=f"inside vs outside the zone of {names[t]}",
                colors={"inside the zone": figures.INSIDE_COLOR, "outside the zone": figures.OUTSIDE_COLOR}),
                key="teachers_zone_signals", width="content")
        elif not has_zone:
            st.caption(f"{names[t]} has no erroneous zone: its signals are not split inside / outside.")
        present = [c for c in labels if f"{c}_t{t}" in frame.columns]
        long = frame.select("episode", *[smoothed(pl.col(f"{c}_t{t}").cast(pl.Float64)).alias(labels[c]) for c in present]) \
            .unpivot(index="episode", variable_name="signal", value_name="value")
        charts.show(charts.figure(figures.signals_chart, long, title=f"signals of {names[t]} per episode (counts)",
                                  swap_episode=swaps[0] if swaps else None, width=760, log_y=True),
                    key="teachers_signals", width="content")
        if all(c in frame.columns for c in split_cols):
            totals_ = frame.select([pl.col(c).sum() for c in split_cols]).row(0, named=True)
            st.dataframe(pl.DataFrame({"signal": [labels[c] for c in split],
                                       "inside the zone": [totals_[f"{c}_in_zone_t{t}"] for c in split],
                                       "outside the zone": [totals_[f"{c}_out_zone_t{t}"] for c in split]}),
                         hide_index=True, key="teachers_totals", width="content")
        st.download_button("Signals CSV", frame.write_csv(), file_name=f"{run_id}_teacher{t}_signals.csv",
                           mime="text/csv", on_click="ignore", icon=":material/table:", key="teachers_csv")
