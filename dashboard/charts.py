"""Altair charts drawn as the Vega-Lite spec ``st.altair_chart`` would send, built once per distinct
input for every session.

``st.altair_chart`` builds the chart and validates the whole spec against the Vega-Lite schema on
every script run (jsonschema: most of the Teachers view's 2-3 s on a warm server, its four maze
charts of a 60x60 maze). Here the chart is built by a ``tirl_report`` figure function inside
``st.cache_data``, keyed by that function and its arguments (the arrays hashed by content), and
converted as Streamlit converts it (its theme off, each table as an Arrow dataset named by its
content's hash), without the validation: the figures' own tests render them (vl-convert). A new
session, or a rerun that does not change a chart's inputs, then sends the same spec without
building anything.
"""

from __future__ import annotations

import threading
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Any, Callable

import altair as alt
import streamlit as st
from streamlit.elements import vega_charts as _st_vega

# Streamlit switches Altair's global theme and data transformer under this lock (another session's
# script may be converting a chart in another thread); it is taken here too for the same reason.
_GLOBALS_LOCK: threading.Lock = getattr(_st_vega, "_altair_globals_lock", threading.Lock())
_TRANSFORMER = "tirl_arrow_dataset"
PAD = alt.AutoSizeParams(type="pad")


def vega_lite_spec(chart: alt.TopLevelMixin) -> dict:
    """The chart as ``st.altair_chart`` sends it (Altair's default theme off, every table an Arrow
    dataset under the hash of its bytes), without Altair's schema validation."""
    datasets: dict[str, Any] = {}
    alt.data_transformers.register(_TRANSFORMER, _st_vega._to_arrow_dataset)
    with _GLOBALS_LOCK:
        theme = alt.theme.enable("none") if alt.theme.active == "default" else nullcontext()
        with theme, alt.data_transformers.enable(_TRANSFORMER, datasets=datasets):
            spec = chart.to_dict(validate=False)
    existing = spec.get("datasets")
    spec["datasets"] = {**existing, **datasets} if isinstance(existing, dict) else datasets
    return spec


@dataclass(frozen=True)
class Figure:
    """A chart not built yet: ``build(*args, **kwargs)``, a ``tirl_report`` figure function."""
    build: Callable[..., alt.TopLevelMixin]
    args: tuple
    kwargs: dict


def figure(build: Callable[..., alt.TopLevelMixin], *args, **kwargs) -> Figure:
    return Figure(build, args, kwargs)


@st.cache_data(max_entries=256, show_spinner=False)
def spec_of(_build: Callable[..., alt.TopLevelMixin], name: str, args: tuple, kwargs: dict,
            pad: bool = False) -> dict:
    """``_build(*args, **kwargs)`` as a Vega-Lite spec (``pad``: autosize "pad", the maze charts' own
    pixel size), once per distinct input: the function by its ``name`` (module and qualified name:
    Streamlit hashes no function), the arguments by content."""
    chart = _build(*args, **kwargs)
    if pad:
        chart = chart.properties(autosize=PAD)
    return vega_lite_spec(chart)


def show(fig: Figure, *, key: str, where=st, pad: bool = False, **options):
    """``where.altair_chart(<the chart>, key=key, **options)`` (width, theme, on_select as there), the
    chart built once for its inputs."""
    name = f"{fig.build.__module__}.{fig.build.__qualname__}"
    return where.vega_lite_chart(spec_of(fig.build, name, fig.args, fig.kwargs, pad), key=key, **options)
