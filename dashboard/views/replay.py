"""Replay: a run's episode lengths at once, its Rerun recording in the embedded Rerun web viewer
(served on 127.0.0.1, started on demand), and the command that opens it in the native viewer."""

from __future__ import annotations

import shlex

import polars as pl
import streamlit as st

from dashboard import data, ui
from dashboard.rerun_viewer import VIEWER
from tirl_core.spec.records import ACTOR_COLOR, group_color
from tirl_logging.viewer import rerun_executable
from tirl_report import figures

st.title("Replay")
k = data.key()
runs = data.runs_or_stop(k, f"`tirl run --preset exp2 --out {k.root}` records one (with its .rrd).")

# Failed runs keep their recording (up to the failure): they can be replayed too.
playable = runs.filter(pl.col("status").is_in([data.COMPLETE, "failed"]))
chosen = set(data.selected_runs())
scope = playable.filter(pl.col("run_id").is_in(list(chosen))) if chosen else playable
if scope.height == 0:
    scope = playable
if scope.height == 0:
    st.info("No complete or failed run to replay yet.", icon=":material/info:")
    st.stop()
if "has_recording" in scope.columns:
    recorded = scope.filter(pl.col("has_recording").fill_null(False))
    st.caption(f"{recorded.height} of {scope.height} run(s) have a recording.")
    prefer = [{"has_recording": True, "experiment": "exp2"}, {"has_recording": True}]
else:
    prefer = [{"experiment": "exp2"}]
run_id = ui.pick_run(k, scope, "replay_run", prefer)

# The first picture: the run's episode lengths from its episode table (a few KB), drawn while the
# Rerun viewer, a separate process and a WebGL page, starts only when asked.
row = data.run_row(k, run_id)
frame, _ = data.episodes(k, (run_id,), ("length",))
if frame.height and "length" in frame.columns:
    group = data.sparsity_of(row)
    color = group_color(row["sparsity"]) if row.get("sparsity") is not None else ACTOR_COLOR
    lengths = frame.select(pl.lit(run_id).alias("run"), pl.lit(group).alias("group"), "episode", "length")
    st.altair_chart(figures.live_lengths_chart(lengths, title=f"episode length of {run_id}", height=180,
                                               colors={group: color}), key="replay_lengths", theme=None)

path = data.attempt(f"the recording of {run_id}", data.recording_path, k, run_id)
if path is None:
    st.warning(f"Run `{run_id}` has no recording (`recording.rrd`): it was run with `--no-rerun`, or by a sweep "
               "that records only the paper runs. Run the same command again without `--no-rerun` to record it "
               "(the run id, derived from the config and seed, stays the same).", icon=":material/videocam_off:")
    st.stop()

size_mb = path.stat().st_size / 1e6
st.markdown(f"Recording: {data.md_escape(path)} ({size_mb:.1f} MB). Open it in the native viewer:")
st.code(f"rerun {shlex.quote(str(path))}", language="bash")

VIEWER_HEIGHT = 1100          # the maze gets most of it (the recording's blueprint)


def start_viewer(file) -> None:
    """Button callbacks run before the page is drawn again: the buttons below show the new state."""
    st.session_state.pop("replay_error", None)
    if rerun_executable() is None:
        st.session_state["replay_error"] = "The `rerun` command is not installed in this environment (it comes with rerun-sdk)."
        return
    try:
        VIEWER.serve(file)
    except (RuntimeError, OSError) as exc:
        st.session_state["replay_error"] = f"Could not start the Rerun viewer: {data.md_escape(exc)}"


def restart_viewer(file) -> None:
    VIEWER.stop()
    start_viewer(file)


def stop_viewer() -> None:
    VIEWER.stop()


served = VIEWER.served
showing = served is not None and served.file == path.resolve()
c1, c2, _ = st.columns([1.4, 1.4, 3.2])
if showing:
    c1.button("Restart the viewer", key="replay_start", icon=":material/restart_alt:", on_click=restart_viewer,
              args=(path,))
else:
    c1.button("Show in the embedded viewer", key="replay_start", icon=":material/play_circle:", type="primary",
              on_click=start_viewer, args=(path,))
if served is not None:
    c2.button("Stop the viewer", key="replay_stop", icon=":material/stop_circle:", on_click=stop_viewer)
if st.session_state.get("replay_error"):
    st.error(st.session_state["replay_error"])

if showing:
    st.iframe(served.url, height=VIEWER_HEIGHT, alt=f"Rerun web viewer showing {run_id}")
    st.caption(f"Rerun web viewer on http://127.0.0.1:{served.web_port} (recording served on gRPC port "
               f"{served.grpc_port}); one viewer process for the dashboard, reused while this recording is shown. "
               "Software WebGL in a headless browser is slow but correct.")
elif served is not None:
    st.caption(f"The viewer is showing another recording ({served.file.parent.name}); press the button to switch.")
else:
    st.caption("The viewer is stopped. It starts on demand: a separate process that serves the recording to the page.")
