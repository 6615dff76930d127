"""Widgets generated from the config tree (``tirl_core.spec.config``): one per field, its doc and allowed
values as help, its bounds as the widget's bounds and its choices as the options, so a value outside
the range cannot be typed in. Bounds a widget cannot hold (``> 0``) are checked by the config's own
validator, whose one-line message the Launch view shows before anything runs.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, get_type_hints

import streamlit as st

from tirl_core.spec.config import BEHAVIOURS, LIST_ITEM_TYPES, PhaseConfig
from tirl_core.spec.config_docs import allowed_text

HIDDEN = {"file", "cells", "zones", "schedule", "row", "col", "edge", "path_fraction", "width", "offset", "kind"}


def _step(value: float, lo: float | None, hi: float | None) -> float:
    if lo is not None and hi is not None and hi - lo <= 1:
        return 0.05
    if value:
        return float(10 ** math.floor(math.log10(abs(value))))
    return 0.1


def field_widget(label: str, value: Any, f: dataclasses.Field, tp: Any, key: str, where=st,
                 choices: tuple | None = None) -> Any:
    meta = f.metadata
    allowed = allowed_text(meta)
    help_text = (meta.get("doc") or "") + (f" (allowed: {allowed})" if allowed else "")
    choices = choices or meta.get("choices")
    if choices:
        options = list(choices)
        return where.selectbox(label, options, index=options.index(value) if value in options else 0,
                               help=help_text, key=key)
    if tp is bool:
        return where.checkbox(label, value=bool(value), help=help_text, key=key)
    if tp is int:
        lo = meta.get("ge") if meta.get("ge") is not None else (meta["gt"] + 1 if meta.get("gt") is not None else None)
        hi = meta.get("le") if meta.get("le") is not None else (meta["lt"] - 1 if meta.get("lt") is not None else None)
        return int(where.number_input(label, value=int(value), step=1, help=help_text, key=key,
                                      min_value=int(lo) if lo is not None else None,
                                      max_value=int(hi) if hi is not None else None))
    if tp is float:
        lo = meta.get("ge") if meta.get("ge") is not None else meta.get("gt")
        hi = meta.get("le") if meta.get("le") is not None else meta.get("lt")
        return float(where.number_input(label, value=float(value), step=_step(float(value), lo, hi), format="%g",
                                        help=help_text, key=key,
                                        min_value=float(lo) if lo is not None else None,
                                        max_value=float(hi) if hi is not None else None))
    return where.text_input(label, value=str(value), help=help_text, key=key, max_chars=meta.get("max_len"))


def section(cls: type, values: dict, key: str, *, columns: int = 3, skip: set = frozenset(),
            choices: dict | None = None) -> dict:
    """Widgets for the plain fields of one config table (``cls``), laid out in ``columns``."""
    hints = get_type_hints(cls)
    out = dict(values)
    fields = [f for f in dataclasses.fields(cls) if f.name not in HIDDEN | set(skip)
              and not dataclasses.is_dataclass(hints[f.name]) and (cls, f.name) not in LIST_ITEM_TYPES]
    cols = st.columns(columns)
    for i, f in enumerate(fields):
        out[f.name] = field_widget(f.name, values.get(f.name, f.default), f, hints[f.name], f"{key}.{f.name}",
                                   where=cols[i % columns], choices=(choices or {}).get(f.name))
    return out


def schedule(phases: list[dict], key: str) -> list[dict]:
    """A teacher's behaviour phases: start episode and behaviour each; add / remove phases."""
    fields = {f.name: f for f in dataclasses.fields(PhaseConfig)}
    hints = get_type_hints(PhaseConfig)
    out = []
    for i, phase in enumerate(phases):
        c1, c2, c3 = st.columns([2, 2, 1])
        start = 0 if i == 0 else field_widget(f"phase {i + 1} from episode", phase["start_episode"],
                                              fields["start_episode"], hints["start_episode"], f"{key}.{i}.start",
                                              where=c1)
        if i == 0:
            c1.caption("phase 1 from episode 0")
        behaviour = field_widget(f"phase {i + 1} behaviour", phase["behaviour"], fields["behaviour"],
                                 hints["behaviour"], f"{key}.{i}.behaviour", where=c2, choices=BEHAVIOURS)
        drop = i > 0 and c3.button("remove", key=f"{key}.{i}.drop", help="remove this phase")
        if not drop:
            out.append({"start_episode": int(start), "behaviour": behaviour})
    if st.button("add a phase", key=f"{key}.add", help="e.g. expert from episode 0, erroneous from episode 120 (Exp 2)"):
        last = out[-1]["start_episode"] if out else 0
        out.append({"start_episode": last + 50, "behaviour": "expert"})
    return out
