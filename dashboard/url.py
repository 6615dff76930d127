"""The page's settings in its URL: a reload or a shared link opens the same view.

Each view reads its controls' starting values with ``init`` before drawing them and writes their
current values back with ``publish``: ``/compare?group=experiment,sparsity&center=median``. A
value only ever enters a widget after ``parse`` accepted it (an unknown column, run or number is
ignored: the view falls back to its default). The shared run selection travels as ``sel``, the
short hashes of the run ids (``exp2-sp0.6-s0-<hash>``), resolved against the store's own list.

Order of precedence for a widget's first draw in a session: its live state (Streamlit), the URL,
the value it had on the last visit of the view in this session (``data.keep``), the default.
"""

from __future__ import annotations

from typing import Any, Callable

import streamlit as st

from dashboard import data

SELECTION_PARAM = "sel"
SEP = ","


def _raw(param: str) -> str | None:
    value = st.query_params.get(param)
    return value if isinstance(value, str) else None


def init(key: str, default: Any, param: str | None = None, parse: Callable[[str], Any] | None = None) -> Any:
    """Put the starting value of widget ``key`` into the session before the widget is drawn (draw it
    without ``value=`` / ``default=`` / ``index=``). ``parse`` turns the URL text into a value, or
    raises ValueError for text it does not accept."""
    if key not in st.session_state:
        value = data.keep(key, default)
        raw = _raw(param) if param else None
        if raw is not None and parse is not None:
            try:
                value = parse(raw)
            except (ValueError, TypeError, KeyError):
                pass
        st.session_state[key] = value
    return st.session_state[key]


def publish(values: dict[str, Any], defaults: dict[str, Any] | None = None) -> None:
    """Write ``param -> value`` into the URL (lists joined by commas, booleans as 0/1); a value equal
    to its default leaves the URL (short links for the usual settings)."""
    defaults = defaults or {}
    for param, value in values.items():
        if param in defaults and value == defaults[param]:
            if param in st.query_params:
                del st.query_params[param]
            continue
        text = text_of(value)
        if st.query_params.get(param) != text:
            st.query_params[param] = text


def text_of(value: Any) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, (list, tuple)):
        return SEP.join(text_of(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


# ----------------------------------------------------------------------------- parsers

def one_of(options) -> Callable[[str], Any]:
    options = list(options)

    def parse(text: str):
        for o in options:
            if text_of(o) == text:
                return o
        raise ValueError(text)
    return parse


def some_of(options) -> Callable[[str], list]:
    pick = one_of(options)

    def parse(text: str) -> list:
        return [pick(t) for t in text.split(SEP) if t] if text else []
    return parse


def flag(text: str) -> bool:
    if text not in ("0", "1"):
        raise ValueError(text)
    return text == "1"


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        v = int(text)
        if not lo <= v <= hi:
            raise ValueError(text)
        return v
    return parse


def int_pair_in(lo: int, hi: int) -> Callable[[str], tuple[int, int]]:
    def parse(text: str) -> tuple[int, int]:
        a, b = (int(t) for t in text.split(SEP))
        if not lo <= a <= b <= hi:
            raise ValueError(text)
        return a, b
    return parse


# ----------------------------------------------------------------------------- the shared selection

def short_id(run_id: str) -> str:
    return run_id.rsplit("-", 1)[-1]


def restore_selection(k: data.StoreKey) -> None:
    """A reload or a shared link: the selection from ``?sel=`` when this session has none yet."""
    if data.SELECTION_KEY in st.session_state:
        return
    raw = _raw(SELECTION_PARAM)
    if not raw:
        return
    runs = data.attempt("the runs of the store", data.runs_table, k)
    if runs is None or runs.height == 0:
        return
    by_short = {short_id(r): r for r in runs["run_id"].to_list()}
    data.set_selected([by_short[h] for h in raw.split(SEP) if h in by_short])


def publish_selection() -> None:
    chosen = data.selected_runs()
    if chosen:
        publish({SELECTION_PARAM: [short_id(r) for r in chosen]})
    elif SELECTION_PARAM in st.query_params:
        del st.query_params[SELECTION_PARAM]
