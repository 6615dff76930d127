"""Query: SQL over the store (DuckDB views runs, episodes, steps, maps), the example questions one
click away, the result as a table with CSV / Parquet downloads and a quick chart. Read-only: only
SELECT runs, and the connection cannot touch files outside the store (dashboard/sql.py)."""

from __future__ import annotations

import io

import altair as alt
import polars as pl
import streamlit as st

from dashboard import data, sql, url

st.title("Query")
k = data.key()
data.runs_or_stop(k, f"`tirl reproduce --quick --out {k.root}` makes a store worth asking questions.")
try:
    connection = sql.connect(k.root, k.signature, data.store(k.root))
except Exception as exc:  # noqa: BLE001 - a store DuckDB cannot open: one line, the other views still work
    st.error(f"Could not open the store for SQL: {data.error_line(exc)}", icon=":material/error:")
    st.stop()

examples = sql.examples()
titles = [t for t, _ in examples]
st.caption(f"Views: {', '.join(f'`{v}`' for v in sql.VIEWS)} (`tirl_logging.query`, the views of `tirl query`: "
           "complete runs; `runs` lists every run folder). Read-only: SELECT statements only, no file access outside "
           "the store.")


def use_example() -> None:
    chosen = st.session_state.get("query_example")
    for title, body in examples:
        if title == chosen:
            st.session_state["query_sql"] = body


st.pills("Examples", titles, key="query_example", on_change=use_example, selection_mode="single",
         help="one click puts the question's SQL in the box and runs it")
default_sql = examples[0][1] if examples else "select * from runs limit 20"
url.init("query_sql", default_sql, "sql", str)
text = st.text_area("SQL", key="query_sql", height=180, on_change=data.remember, args=("query_sql",),
                    help="Ctrl+Enter runs it. Names with dots are quoted: \"agent.tau\".")
url.publish({"sql": text}, defaults={"sql": default_sql})
if not text.strip():
    st.stop()

try:
    with st.spinner("running the query…"):
        result, cut = sql.query(k.root, text, signature=k.signature, store=data.store(k.root))
except sql.QueryError as exc:
    st.error(f"SQL: {exc}", icon=":material/error:")
    st.stop()

total = None
if cut:
    with st.spinner("counting the whole result…"):
        total = sql.count_rows(k.root, text, signature=k.signature, store=data.store(k.root))
if cut and cut.message():
    st.warning(cut.message(), icon=":material/content_cut:")
st.caption(sql.shown_rows(result.height, total, bool(cut)))
st.dataframe(result, hide_index=True, width="stretch", key="query_result")


def full_result() -> pl.DataFrame:
    return result if not cut else sql.query(k.root, text, signature=k.signature, limit=sql.MAX_DOWNLOAD_ROWS)[0]


def parquet_bytes() -> bytes:
    buf = io.BytesIO()
    full_result().write_parquet(buf)
    return buf.getvalue()


d1, d2, _ = st.columns([1, 1, 5])
d1.download_button("CSV", lambda: full_result().write_csv(), file_name="query.csv", mime="text/csv",
                   on_click="ignore", icon=":material/table:", key="query_csv")
d2.download_button("Parquet", parquet_bytes, file_name="query.parquet", mime="application/octet-stream",
                   on_click="ignore", icon=":material/download:", key="query_parquet")

# ----------------------------------------------------------------------------- a quick chart
numeric = [c for c, t in result.schema.items() if t.is_numeric()]
if result.height and len(result.columns) >= 2 and numeric:
    with st.expander("Quick chart", expanded=True):
        q1, q2, q3, q4 = st.columns(4)
        x = q1.selectbox("x", result.columns, key="query_x")
        y = q2.selectbox("y", [c for c in numeric if c != x] or numeric, key="query_y")
        others = [c for c in result.columns if c not in (x, y) and not result.schema[c].is_float()]
        color = q3.selectbox("colour", ["none"] + others, key="query_color")
        mark = q4.radio("mark", ["line", "bar", "point"], horizontal=True, key="query_mark")
        shown = result.head(5000).with_columns([pl.col(c).cast(pl.String) for c in (x, color)
                                                 if c in result.columns and not result.schema[c].is_numeric()])
        kind = "Q" if result.schema[x].is_numeric() else "N"
        chart = getattr(alt.Chart(shown), f"mark_{mark}")().encode(
            x=alt.X(f"{x}:{kind}", title=x), y=alt.Y(f"{y}:Q", title=y),
            tooltip=list(shown.columns)[:8], **({"color": alt.Color(f"{color}:N")} if color != "none" else {}))
        st.altair_chart(chart.properties(height=320), key="query_chart")
