"""Stable colours: a group's colour is a function of its key, never of its rank. Sparsity 0.6 is one
colour in the report's Fig 4 (whatever other sparsities it draws), in Compare's chart and in the
run's Rerun recording (read back from the .rrd)."""

from __future__ import annotations

import polars as pl
import rerun.chunk as rc
from test_dashboard_views import charts, open_view

import tirl_logging
from tirl_core.spec.records import SPARSITY_COLORS, group_color, rgb
from tirl_report.curves import curves_chart, repeat_dashes


def color_scale(spec: dict) -> dict[str, str]:
    """series -> colour of the first colour scale with a domain in a Vega-Lite spec."""
    found = {}

    def walk(node):
        if isinstance(node, dict):
            scale = node.get("scale") if node.get("field") == "series" else None
            if isinstance(scale, dict) and "domain" in scale and "range" in scale and not found:
                found.update(zip(scale["domain"], scale["range"]))
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
    walk(spec)
    return found


def curves_of(groups: list[str]) -> pl.DataFrame:
    return pl.DataFrame({"g": [g for g in groups for _ in range(3)], "episode": [0, 1, 2] * len(groups),
                         "center": [10.0, 5.0, 2.0] * len(groups), "lo": [9.0, 4.0, 1.0] * len(groups),
                         "hi": [11.0, 6.0, 3.0] * len(groups)})


def test_a_sparsity_has_one_colour_whatever_else_is_drawn():
    assert group_color(0.6) == group_color("0.6") == group_color("0.60") == SPARSITY_COLORS[0.6]
    assert len(set(SPARSITY_COLORS.values())) == len(SPARSITY_COLORS)
    alone = color_scale(curves_chart(curves_of(["0.6"]), "g").to_dict())
    among = color_scale(curves_chart(curves_of(["0", "0.2", "1", "0.6"]), "g").to_dict())
    assert alone["0.6"] == among["0.6"] == SPARSITY_COLORS[0.6]
    assert group_color("exp3 · 0.6 · paper") == group_color("exp3 · 0.6 · paper")      # a hash, not a rank
    assert repeat_dashes(["#a", "#b", "#a"]) == [[1, 0], [1, 0], [6, 4]]


def test_compare_and_the_recording_draw_sparsity_06_in_its_colour(small_store, store_root, monkeypatch):
    at = open_view(store_root, "compare", monkeypatch, query={"exp": "exp2"})
    scale = color_scale(charts(at)[0])
    zero_six = [c for s, c in scale.items() if s.startswith("0.6 ")]
    assert zero_six == [SPARSITY_COLORS[0.6]], scale
    rid = next(r for r in small_store.by_preset["exp2"] if "-sp0.6-s0-" in r)
    reader = rc.RrdReader(tirl_logging.open_store(store_root).recording_path(rid))
    colors = []
    for chunk in reader.stream().to_chunks():
        if chunk.entity_path == "/curves/episode_length/steps":
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith(":colors") and batch.column(name)[0].as_py():
                    colors.append(batch.column(name)[0].as_py()[0])
    assert colors, "no colour logged for the episode length series"
    packed = colors[0]          # Rerun packs 0xRRGGBBAA
    assert ((packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255) == rgb(SPARSITY_COLORS[0.6])
