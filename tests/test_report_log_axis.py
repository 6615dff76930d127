"""The curves chart's log axis (a linear axis over log10, so that the browser can toggle it) is labelled
at every width of view: decade labels alone left a view within one decade (an episode range or a zoom
late in training, lengths 20-45 steps) with no label at all. Drawn by Vega itself (vl-convert), read
back from the SVG."""

from __future__ import annotations

import math
import re

import polars as pl
import pytest
import vl_convert as vlc

from tirl_report import figures, stats
from tirl_report.curves import curves_chart, scale_names


def _episodes(low: float, high: float) -> pl.DataFrame:
    """Two groups of three runs whose lengths fall from ``high`` to about ``low``."""
    return pl.DataFrame([{"g": g, "run_id": f"{g}{s}", "episode": e,
                          "length": (low + (high - low) * math.exp(-e / 12)) * (1 + s / 20)}
                         for g in ("a", "b") for s in range(3) for e in range(60)])


def _axis_labels(chart) -> list[list[str]]:
    svg = figures.spec_bytes(chart.to_json(), "svg").decode()
    return [re.findall(r">([^<]+)</text>", g) for g in re.findall(r'role-axis-label.*?</g>', svg, re.S)]


def _value(label: str) -> float:
    return float(label.replace("k", "e3").replace("M", "e6"))


@pytest.mark.parametrize("low, high", [(20, 23), (20, 45), (20, 300), (20, 3000), (10, 1e6), (0.2, 0.9)])
def test_a_log_axis_has_readable_labels_at_every_width(low, high):
    curves = stats.group_curves(_episodes(low, high), "g")
    drawn_lo, drawn_hi = curves["lo"].min(), curves["hi"].max()
    y = _axis_labels(curves_chart(curves, "g"))[1]
    values = [_value(v) for v in y]
    assert len(values) >= 2 and values == sorted(set(values)), y
    assert all(drawn_lo / 1.5 <= v <= drawn_hi * 1.5 for v in values), y   # ticks of the view
    for decade in (10.0 ** k for k in range(-3, 8) if drawn_lo <= 10.0 ** k <= drawn_hi):
        assert decade in values, (decade, y)                             # a decade in view keeps its label
    assert all(len(v.rstrip("kM").replace(".", "").lstrip("0")) <= 3 for v in y), y   # 3 digits at most
    linear = _axis_labels(curves_chart(curves, "g", log_y=False))[1]
    assert len(linear) >= 2, linear


def test_the_axes_read_scales_the_compiled_chart_has():
    # the axes ask for their scale's domain by name (Vega-Lite names them): a renamed scale would be an
    # error in the browser, so each layout is compiled and the names looked up
    episodes = _episodes(20, 300)
    curves = stats.group_curves(episodes, "g").with_columns(pl.col("g").alias("panel"))   # a panel per group
    for overview in (False, True):
        for facet in (None, "panel"):
            spec = curves_chart(curves, "g", interactive=overview, overview=overview, controls=overview,
                                facet=facet).to_dict()
            vega = vlc.vegalite_to_vega(spec)
            scales = {s["name"] for s in vega["scales"]}
            named = set(re.findall(r"domain\('([^']+)'\)", str(spec)))
            assert named and named <= scales, (overview, facet, named, scales)
            assert named <= set(scale_names(overview).values())
