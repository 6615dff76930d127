"""Overview (the dashboard's front page, ``/``): what the store holds, per experiment and reading,
what went wrong (trapped runs, failed ones), and where each question is answered."""

from __future__ import annotations

import polars as pl
import streamlit as st

from dashboard import data

st.title("TIRL workbench")
k = data.key()
VIEWS = [("views/runs.py", "Runs", "every run with its final length, success, trust in / out of the zone, "
                                   "trapped flag; filters and the selection the other views use"),
         ("views/compare.py", "Compare", "episode-length curves per condition with 95% bands (Fig 4), the paper "
                                         "reading by default"),
         ("views/trust.py", "Trust", "trust along the trajectory and the trust map, animated over episodes (Figs 5-7)"),
         ("views/teachers.py", "Teachers", "H and π at a state, greedy policies, the teacher's signals in and "
                                           "out of its zone"),
         ("views/query.py", "Query", "SQL over the store (DuckDB), with the example questions"),
         ("views/replay.py", "Replay", "the run's Rerun recording in the embedded viewer"),
         ("views/report.py", "Report", "the reproduction report: claims, verdicts, figures"),
         ("views/teach.py", "Teach", "be the teacher: instruct and judge the agent with the keys while the trust "
                                     "model judges you; stored as a run, compared with the simulated teachers")]
for path, title, what in VIEWS:
    c1, c2 = st.columns([1, 6])
    c1.page_link(path, label=title)
    c2.caption(what)

runs = data.runs_or_stop(k, f"`tirl reproduce --quick --out {k.root}` fills it with the paper's grid (3 seeds), "
                            f"`tirl run --preset exp2 --out {k.root}` makes one run.")
st.subheader("The store at a glance")
status = dict(runs.group_by("status").len().iter_rows())
m = st.columns(5)
m[0].metric("runs", runs.height)
m[1].metric("complete", status.get(data.COMPLETE, 0))
trapped = runs.filter(pl.col("outcome") == "trapped").height if "outcome" in runs.columns else 0
m[2].metric("trapped", trapped, help="stopped by the guard after consecutive episodes cut at the step limit")
m[3].metric("failed", status.get("failed", 0))
m[4].metric("running / stale", status.get("running", 0) + status.get("stale", 0))
table = (runs.group_by("experiment", "variant")
         .agg(pl.len().alias("runs"), (pl.col("status") == data.COMPLETE).sum().alias("complete"),
              (pl.col("outcome") == "trapped").sum().alias("trapped"),
              pl.col("sparsity").drop_nulls().unique().sort().cast(pl.String).str.join(", ").alias("sparsities"),
              pl.col("seed").n_unique().alias("seeds"))
         .sort("experiment", "variant"))
st.dataframe(table, hide_index=True, width="stretch", key="overview_table")
if trapped:
    st.caption(f"{trapped} trapped run(s): Runs lists them (filter *trapped*); Compare draws them on their own "
               "(dashed lines, x at each cut episode).")
