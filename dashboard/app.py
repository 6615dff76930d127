"""TIRL workbench dashboard: ``streamlit run dashboard/app.py -- --runs DIR`` (or ``TIRL_RUNS=DIR``).

Views live in ``dashboard/views/`` (Streamlit ignores ``pages/`` under ``st.navigation``); each has
a stable URL (``/runs``, ``/compare``, ...; the overview is ``/``). The selection of runs made in
Runs is kept in ``st.session_state``, read by every other view, and carried in the URL as ``?sel=``
(dashboard/url.py) so a reload or a shared link keeps it.
"""

from __future__ import annotations

import sys
from pathlib import Path

# `streamlit run dashboard/app.py` puts dashboard/ on sys.path, not the repository root.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import streamlit as st  # noqa: E402

from dashboard import data, url  # noqa: E402

VIEWS = Path(__file__).resolve().parent / "views"

st.set_page_config(page_title="TIRL workbench", page_icon=":material/grid_on:", layout="wide")

PAGES = [
    st.Page(VIEWS / "overview.py", title="Overview", icon=":material/home:", url_path="overview", default=True),
    st.Page(VIEWS / "runs.py", title="Runs", icon=":material/table_rows:", url_path="runs"),
    st.Page(VIEWS / "compare.py", title="Compare", icon=":material/monitoring:", url_path="compare"),
    st.Page(VIEWS / "trust.py", title="Trust", icon=":material/grid_on:", url_path="trust"),
    st.Page(VIEWS / "teachers.py", title="Teachers", icon=":material/school:", url_path="teachers"),
    st.Page(VIEWS / "query.py", title="Query", icon=":material/database:", url_path="query"),
    st.Page(VIEWS / "replay.py", title="Replay", icon=":material/play_circle:", url_path="replay"),
    st.Page(VIEWS / "report.py", title="Report", icon=":material/article:", url_path="report"),
    st.Page(VIEWS / "launch.py", title="Launch", icon=":material/rocket_launch:", url_path="launch"),
    st.Page(VIEWS / "live.py", title="Live", icon=":material/monitoring:", url_path="live"),
    st.Page(VIEWS / "teach.py", title="Teach", icon=":material/touch_app:", url_path="teach"),
]
page = st.navigation(PAGES)

root = data.store_root()
if root.is_dir():
    url.restore_selection(data.key(root))
with st.sidebar:
    st.caption("Store")
    st.code(str(root), language=None, wrap_lines=True)
    if not root.is_dir():
        st.warning(f"{root} does not exist yet.")
    selected = data.selected_runs()
    st.caption(f"{len(selected)} run{'s' if len(selected) != 1 else ''} selected in Runs (kept in the URL)"
               if selected else "No runs selected: views use every run of the store.")
    if st.button(data.RELOAD_LABEL, icon=":material/refresh:", help="forget cached reads"):
        st.cache_data.clear()
        data.forget_store()

page.run()
url.publish_selection()
