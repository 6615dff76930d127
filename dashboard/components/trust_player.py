"""Trust-map player: every episode's map sent once, animated in the browser on a <canvas>.

Why a custom component: an ``st.slider`` + rerun per frame costs a server round trip and a Vega
re-render (~0.3-1 s) per episode, so the Exp 2 swap cannot be *watched*. Here the maps of all
episodes are quantised to one byte per cell (``records.trust_codes``), base64-encoded into one
HTML document, and a requestAnimationFrame loop draws them with ``putImageData`` (a few ms per
frame for a 60x60 maze), with walls, optimal path, zones and the trajectory drawn on the canvas.

One episode control drives everything of a panel: the trajectory view (the paper's Figs 5-7: the
cells visited in the episode coloured by the trust the agent used there), the trust map beside it
(cells never visited so far grey and hatched: they hold the initial trust, nothing learned), the
sparkline of the zone means over *visited* cells, and the numbers of the episode.

The HTML is rendered with ``st.iframe(html)``; every string from the store reaches the page
through ``JSON`` + ``textContent`` only, never as markup.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field

import numpy as np

from dashboard.components.trust_frames import MAX_FRAMES, frame_indices, visited_cells
from tirl_core.spec.records import (NO_TRUST_CODE, TRUST_CODE_MAX, TRUST_SCALE, UNVISITED_COLOR, UNVISITED_HATCH,
                                    trust_codes)
from tirl_core.spec.state_layout import CELL_KINDS
from tirl_report.figures import EMPTY_CELL_COLOR, PATH_COLOR, TEACHER_COLORS, WALL_COLOR, path_outline, zone_rects
from tirl_report.metrics import first_visits, visited_means
from tirl_report.registry import metric

RDYLGN = list(TRUST_SCALE)     # the scale of Vega's "redyellowgreen": canvas and Altair agree
MODES = {"both": "trajectory | trust map", "trajectory": "along the trajectory (paper)",
         "map": "trust map", "map+trajectory": "map + trajectory dots"}
# The sparkline's lines: the registry's trust map means over the visited cells, per episode.
SERIES_IN, SERIES_OUT = metric("map_visited_in_t0").label, metric("map_visited_out_t0").label


@dataclass
class PlayerPanel:
    """One maze panel of the player (a teacher of a run). Panels may show different mazes."""

    title: str
    walls: np.ndarray                         # (n, n) bool: wall cells
    episodes: np.ndarray                      # (E,) episode of each map, sorted
    maps: np.ndarray                          # (E, n, n) float trust (NaN = no value)
    path: list = field(default_factory=list)  # optimal path [(r, c)]
    start: tuple | None = None
    goal: tuple | None = None
    teacher: int = 0                          # whose colour the panel's own zone gets
    zones: list = field(default_factory=list)  # per teacher: resolved zone geometries (figures.zone_rects)
    teacher_names: list = field(default_factory=list)
    swaps: list = field(default_factory=list)  # episodes where the panel's teacher changes behaviour
    phases: list = field(default_factory=list)  # [(start_episode, label, wrong)] of the panel's teacher
    series: dict = field(default_factory=dict)  # name -> (episodes, values): extra sparkline lines
    trajectory: tuple | None = None           # (episode_of_step, state_of_step, trust_at_visit) arrays
    segments: np.ndarray | None = None        # (m, 4) walls between cells, x0 y0 x1 y1 in cell units
    zone_mask: np.ndarray | None = None       # (n, n) bool: the panel teacher's zone (sparkline means)
    lengths: tuple | None = None              # (episodes, steps of each episode)
    tthr: float | None = None                 # trust threshold: the line on the sparkline
    note: str = ""                            # a line under the title (e.g. why the trajectories are missing)
    kinds: np.ndarray | None = None           # (n, n) uint8 cell kinds of the run's layout (spec.state_layout):
                                              # holes, the cliff, lava drawn in their colour, like walls


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _rounded(vals) -> list:
    return [None if np.isnan(v) else round(float(v), 4) for v in np.asarray(vals, dtype=np.float64)]


def _panel_payload(p: PlayerPanel, canvas_px: int, max_frames: int) -> dict:
    n = int(p.walls.shape[0])
    keep = frame_indices(p.episodes, p.swaps, max_frames)
    episodes = p.episodes[keep]
    maps = p.maps[keep]
    frames = trust_codes(maps)
    rects = zone_rects(p.zones, n) if p.zones else None
    names = p.teacher_names or [f"teacher {k}" for k in range(len(p.zones))]
    zones = [] if rects is None else [
        {"x0": r["x0"], "y0": r["y0"], "x1": r["x1"], "y1": r["y1"],
         "color": TEACHER_COLORS[r["teacher"] % len(TEACHER_COLORS)], "own": r["teacher"] == p.teacher,
         "label": names[r["teacher"]] if r["teacher"] < len(names) else f"teacher {r['teacher']}"}
        for r in rects.iter_rows(named=True)]
    segments = np.zeros((0, 4)) if p.segments is None else np.asarray(p.segments).reshape(-1, 4)
    outline = path_outline(p.path or [], n) if p.path else np.zeros((0, 4))
    out = {"title": p.title, "note": p.note, "n": n, "cell": max(2, canvas_px // n),
           "walls": _b64(p.walls.astype(np.uint8).ravel()),
           "kinds": None if p.kinds is None else _b64(np.asarray(p.kinds, np.uint8).ravel()),
           "segments": segments.astype(int).ravel().tolist(), "outline": outline.astype(int).ravel().tolist(),
           "start": [int(v) for v in p.start] if p.start is not None else None,
           "goal": [int(v) for v in p.goal] if p.goal is not None else None,
           "episodes": episodes.astype(int).tolist(), "frames": _b64(frames),
           "zones": zones, "swaps": [int(s) for s in p.swaps],
           "phases": [[int(start), str(label), bool(wrong)] for start, label, wrong in p.phases],
           "series": {}, "tthr": None if p.tthr is None else float(p.tthr), "zoned": False}
    if p.trajectory is not None:
        ep_step, st_step, val_step = (np.asarray(a) for a in p.trajectory)
        offsets, cells, values = visited_cells(ep_step, st_step, val_step, episodes)
        cell_dtype = np.uint16 if n * n <= 65535 else np.uint32
        out["trajectory"] = {"offsets": offsets.astype(int).tolist(), "cells": _b64(cells.astype(cell_dtype)),
                             "cell_bytes": np.dtype(cell_dtype).itemsize,
                             "values": _b64(trust_codes(values))}
        first = first_visits(ep_step, st_step, n * n)
        out["first_visit"] = _b64(first)
        free = ~np.asarray(p.walls, dtype=bool)
        if p.zone_mask is not None and np.asarray(p.zone_mask).any():
            mask = np.asarray(p.zone_mask, dtype=bool)
            out["zoned"] = True
            out["series"][SERIES_IN] = {"episodes": out["episodes"],
                                        "values": _rounded(visited_means(maps, episodes, first, mask, free))}
            out["series"][SERIES_OUT] = {"episodes": out["episodes"],
                                         "values": _rounded(visited_means(maps, episodes, first, ~mask, free))}
        else:
            out["series"]["trust (visited cells)"] = {
                "episodes": out["episodes"],
                "values": _rounded(visited_means(maps, episodes, first, np.ones_like(free), free))}
    for name, (eps, vals) in p.series.items():
        out["series"][name] = {"episodes": np.asarray(eps).astype(int).tolist(), "values": _rounded(vals)}
    if p.lengths is not None:
        eps, lens = (np.asarray(a) for a in p.lengths)
        by_ep = dict(zip(eps.astype(int).tolist(), lens.astype(int).tolist()))
        out["lengths"] = [by_ep.get(int(e)) for e in episodes]
    return out


def player_payload(panels: list[PlayerPanel], *, start_episode: int = 0, fps: int = 10, canvas_px: int = 420,
                   max_frames: int = MAX_FRAMES, mode: str = "both") -> dict:
    return {"start_episode": int(start_episode), "fps": int(fps), "mode": mode, "modes": MODES,
            "codes": {"max": TRUST_CODE_MAX, "none": NO_TRUST_CODE},
            "colors": {"wall": WALL_COLOR, "path": PATH_COLOR, "scheme": RDYLGN, "none": EMPTY_CELL_COLOR,
                       "unvisited": UNVISITED_COLOR, "hatch": UNVISITED_HATCH,
                       "kinds": [None if name in ("free", "wall") else color for name, (_, color) in CELL_KINDS.items()]},
            "panels": [_panel_payload(p, canvas_px, max_frames) for p in panels]}


SPARK_PX = 96                  # sparkline canvas height


def player_height(payload: dict) -> int:
    """Iframe height that fits the controls, the titles, the canvas, the sparkline, the numbers and the legend."""
    canvas = max((p["n"] * p["cell"] for p in payload["panels"]), default=0)
    spark = SPARK_PX + 8 if any(p["series"] for p in payload["panels"]) else 0
    narrow = 40 if len(payload["panels"]) > 1 else 0    # titles and numbers wrap in narrower panels
    return canvas + spark + 170 + narrow


def player_html(payload: dict) -> str:
    # Store text (teacher names, titles) inside a <script> element: "</script>" would end it early and
    # "<!--<script>" would make the parser swallow the rest of the page. "\u003c" is the same JSON
    # string with no "<" left for the HTML parser to see (and likewise ">" and "&").
    data = (json.dumps(payload, separators=(",", ":"))
            .replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026"))
    return _TEMPLATE.replace("__PAYLOAD__", data).replace("__SPARK_PX__", str(SPARK_PX))


_TEMPLATE = r"""<!doctype html>
<html><head><meta charset="utf-8">
<style>
  body { margin: 0; font: 13px/1.35 "Source Sans Pro", system-ui, sans-serif; color: #262730; background: #fff; }
  .controls { display: flex; align-items: center; gap: 10px; padding: 4px 2px 8px; flex-wrap: wrap; }
  .controls button { font: inherit; padding: 3px 12px; border: 1px solid #c9cad1; border-radius: 6px; background: #fff; cursor: pointer; min-width: 70px; }
  .controls button:hover { border-color: #ff4b4b; color: #ff4b4b; }
  .controls input[type=range] { flex: 1 1 260px; accent-color: #ff4b4b; }
  .controls select { font: inherit; }
  .episode { font-variant-numeric: tabular-nums; min-width: 120px; font-weight: 600; }
  .fps { color: #808495; font-variant-numeric: tabular-nums; min-width: 54px; }
  .panels { display: flex; gap: 22px; flex-wrap: nowrap; overflow-x: auto; }
  .panel { display: flex; flex-direction: column; gap: 3px; }
  .title { font-weight: 600; }
  .note { color: #a0522d; }
  .phase { color: #808495; min-height: 18px; }
  .phase.erroneous { color: #c0392b; font-weight: 600; }
  .maps { display: flex; gap: 10px; }
  .view { display: flex; flex-direction: column; gap: 2px; align-items: flex-start; }
  .viewtitle { color: #555; font-size: 12px; white-space: nowrap; overflow: hidden; text-overflow: ellipsis; }
  .numbers { font-variant-numeric: tabular-nums; color: #333; min-height: 18px; font-size: 12px; }
  .title, .phase, .note, .numbers { overflow: hidden; }
  canvas { display: block; }
  .legend { display: flex; align-items: center; gap: 6px; color: #555; margin-top: 6px; flex-wrap: wrap; }
  .swatch { display: inline-block; width: 12px; height: 12px; vertical-align: -2px; margin-right: 4px; }
</style></head>
<body>
<div class="controls">
  <button id="play" title="play / pause (space)">&#9654; Play</button>
  <input id="slider" type="range" min="0" max="0" step="1" value="0" aria-label="episode">
  <span class="episode" id="label"></span>
  <label>speed <select id="speed"><option>2</option><option>5</option><option>10</option><option>20</option><option>30</option><option>60</option></select> ep/s</label>
  <label>show <select id="mode"></select></label>
  <label><input id="loop" type="checkbox" checked> loop</label>
  <span class="fps" id="fps"></span>
</div>
<div class="panels" id="panels"></div>
<div class="legend"><span>trust 0</span><canvas id="legend" width="160" height="10"></canvas><span>1</span>
  <span style="margin-left:14px"><canvas id="unvisitedswatch" class="swatch" width="12" height="12"></canvas>never visited (initial trust)</span>
  <span style="margin-left:14px"><span class="swatch" id="offswatch"></span>not on this episode's trajectory</span>
  <span style="margin-left:14px"><span class="swatch" id="pathswatch"></span>optimal path (outline)</span>
  <span id="zonelegend"></span></div>
<script id="payload" type="application/json">__PAYLOAD__</script>
<script>
(function () {
  "use strict";
  const P = JSON.parse(document.getElementById("payload").textContent);
  const b64 = (s) => { const bin = atob(s); const a = new Uint8Array(bin.length); for (let i = 0; i < bin.length; i++) a[i] = bin.charCodeAt(i); return a; };
  const hex = (h) => [parseInt(h.slice(1, 3), 16), parseInt(h.slice(3, 5), 16), parseInt(h.slice(5, 7), 16)];
  // the trust codes (records.trust_codes): CODE_MAX + 1 colours of the scheme, interpolated between its stops
  const CODE_MAX = P.codes.max, NO_CODE = P.codes.none;
  const stops = P.colors.scheme.map(hex), lut = new Uint8ClampedArray((CODE_MAX + 1) * 3);
  for (let v = 0; v <= CODE_MAX; v++) {
    const t = v / CODE_MAX * (stops.length - 1), i = Math.min(stops.length - 2, Math.floor(t)), f = t - i;
    for (let c = 0; c < 3; c++) lut[v * 3 + c] = stops[i][c] + (stops[i + 1][c] - stops[i][c]) * f;
  }
  const WALL = hex(P.colors.wall), NONE = hex(P.colors.none), UNVISITED = hex(P.colors.unvisited);
  const KIND = (P.colors.kinds || []).map((c) => (c ? hex(c) : null));   // a layout's cell kinds drawn instead of a value
  document.getElementById("pathswatch").style.cssText += `border:1.5px solid ${P.colors.path}`;
  document.getElementById("offswatch").style.background = P.colors.none;
  document.getElementById("offswatch").style.border = "1px solid #ccc";
  const modeSel = document.getElementById("mode");
  for (const [value, text] of Object.entries(P.modes)) { const o = document.createElement("option"); o.value = value; o.textContent = text; modeSel.append(o); }

  function makeCanvas(px, kind) { const c = document.createElement("canvas"); c.width = px; c.height = px; c.className = "trustmap"; c.dataset.view = kind; return c; }
  let lo = Infinity, hi = -Infinity;
  const panels = P.panels.map((pp) => {
    const n = pp.n, cell = pp.cell, px = n * cell;
    const el = document.createElement("div"); el.className = "panel"; el.style.width = `${2 * px + 10}px`;
    const title = document.createElement("div"); title.className = "title"; title.textContent = pp.title;
    const phase = document.createElement("div"); phase.className = "phase";
    el.append(title);
    if (pp.note) { const note = document.createElement("div"); note.className = "note"; note.textContent = pp.note; el.append(note); }
    el.append(phase);
    const maps = document.createElement("div"); maps.className = "maps";
    const views = [];
    for (const kind of ["primary", "secondary"]) {
      const v = document.createElement("div"); v.className = "view";
      const vt = document.createElement("div"); vt.className = "viewtitle";
      const c = makeCanvas(px, kind); vt.style.width = `${px}px`; vt.title = ""; v.append(vt, c); maps.append(v);
      views.push({ box: v, title: vt, canvas: c, ctx: c.getContext("2d") });
    }
    el.append(maps);
    const numbers = document.createElement("div"); numbers.className = "numbers"; el.append(numbers);
    let spark = null;
    if (Object.keys(pp.series).length) { spark = document.createElement("canvas"); spark.width = 2 * px + 10; spark.height = __SPARK_PX__; spark.className = "spark"; el.append(spark); }
    document.getElementById("panels").append(el);
    const off = document.createElement("canvas"); off.width = n; off.height = n;
    const walls = b64(pp.walls), kinds = pp.kinds ? b64(pp.kinds) : null;
    if (kinds) for (let i = 0; i < walls.length; i++) if (KIND[kinds[i]]) walls[i] = 1;   // no value, no hatch
    const p = { pp, n, cell, px, walls, kinds, views, off, octx: off.getContext("2d"), img: null, phase, spark, numbers,
                frames: b64(pp.frames), episodes: pp.episodes, traj: null, first: null };
    p.img = p.octx.createImageData(n, n);
    if (pp.trajectory) {
      const raw = b64(pp.trajectory.cells);
      p.traj = { offsets: pp.trajectory.offsets, values: b64(pp.trajectory.values),
                 cells: pp.trajectory.cell_bytes === 2 ? new Uint16Array(raw.buffer) : new Uint32Array(raw.buffer) };
    }
    if (pp.first_visit) p.first = new Int32Array(b64(pp.first_visit).buffer);
    if (p.episodes.length) { lo = Math.min(lo, p.episodes[0]); hi = Math.max(hi, p.episodes[p.episodes.length - 1]); }
    return p;
  });
  if (!isFinite(lo)) { lo = 0; hi = 0; }

  const slider = document.getElementById("slider"), label = document.getElementById("label");
  const playBtn = document.getElementById("play"), speed = document.getElementById("speed");
  slider.min = lo; slider.max = hi;
  slider.value = Math.max(lo, Math.min(hi, P.start_episode));
  speed.value = String(P.fps); if (!speed.value) speed.value = "10";
  modeSel.value = P.mode; if (!modeSel.value) modeSel.value = "both";
  if (!panels.some((p) => p.traj)) { for (const o of modeSel.options) if (o.value !== "map") o.disabled = true; modeSel.value = "map"; }

  // frame index of the last map at or before episode e (binary search)
  function frameAt(p, e) {
    let a = 0, b = p.episodes.length - 1, r = -1;
    while (a <= b) { const m = (a + b) >> 1; if (p.episodes[m] <= e) { r = m; a = m + 1; } else b = m - 1; }
    return r;
  }
  function phaseAt(pp, e) { let b = null; for (const ph of pp.phases) if (ph[0] <= e) b = ph; return b; }
  const VIEW_TITLES = { trajectory: "along the trajectory: trust used at each visited cell", map: "trust map after the episode (hatched: never visited)",
                        "map+trajectory": "trust map, dots: this episode's cells" };

  function drawView(p, v, kind, e, fi) {
    const n = p.n, cell = p.cell, px = p.px, walls = p.walls, d = p.img.data, nn = n * n;
    const base = fi < 0 ? -1 : fi * nn;
    let onTraj = null, trajVal = null;
    if (p.traj && fi >= 0 && kind !== "map") {
      onTraj = new Uint8Array(nn); trajVal = new Uint8Array(nn).fill(NO_CODE);
      const s = p.traj.offsets[fi], t = p.traj.offsets[fi + 1];
      for (let j = s; j < t; j++) { onTraj[p.traj.cells[j]] = 1; trajVal[p.traj.cells[j]] = p.traj.values[j]; }
    }
    const shownEp = fi < 0 ? -1 : p.episodes[fi];
    const hatch = kind !== "trajectory" && p.first;
    for (let i = 0; i < nn; i++) {
      let r, g, b;
      if (walls[i]) { [r, g, b] = p.kinds && KIND[p.kinds[i]] ? KIND[p.kinds[i]] : WALL; }
      else if (kind === "trajectory") {
        const v = onTraj && onTraj[i] ? trajVal[i] : NO_CODE;
        if (v === NO_CODE) { [r, g, b] = NONE; } else { r = lut[v * 3]; g = lut[v * 3 + 1]; b = lut[v * 3 + 2]; }
      } else if (hatch && p.first[i] > shownEp) { [r, g, b] = UNVISITED; }
      else {
        const v = base < 0 ? NO_CODE : p.frames[base + i];
        if (v === NO_CODE) { [r, g, b] = NONE; } else { r = lut[v * 3]; g = lut[v * 3 + 1]; b = lut[v * 3 + 2]; }
      }
      d[i * 4] = r; d[i * 4 + 1] = g; d[i * 4 + 2] = b; d[i * 4 + 3] = 255;
    }
    p.octx.putImageData(p.img, 0, 0);
    const ctx = v.ctx;
    ctx.imageSmoothingEnabled = false;
    ctx.clearRect(0, 0, px, px);
    ctx.drawImage(p.off, 0, 0, px, px);
    if (hatch) {                                     // never-visited cells: a white diagonal per cell
      ctx.strokeStyle = P.colors.hatch; ctx.lineWidth = Math.max(0.8, cell / 7); ctx.beginPath();
      const a = cell * 0.18, z = cell * 0.82;
      for (let i = 0; i < nn; i++) if (!walls[i] && p.first[i] > shownEp) {
        const x = (i % n) * cell, y = Math.floor(i / n) * cell; ctx.moveTo(x + a, y + z); ctx.lineTo(x + z, y + a);
      }
      ctx.stroke();
    }
    if (kind === "map+trajectory" && onTraj) {      // visited cells: a dark dot on top of the map
      ctx.fillStyle = "rgba(20,20,20,0.75)";
      const s = Math.max(1, cell * 0.34);
      for (let i = 0; i < nn; i++) if (onTraj[i]) ctx.fillRect((i % n) * cell + (cell - s) / 2, Math.floor(i / n) * cell + (cell - s) / 2, s, s);
    }
    // the optimal path: a thin outline around its cells (their colour stays visible), under the walls
    const ol = p.pp.outline;
    if (ol.length) {
      ctx.strokeStyle = P.colors.path; ctx.lineWidth = Math.max(1, Math.min(1.6, cell * 0.12)); ctx.beginPath();
      for (let j = 0; j < ol.length; j += 4) { ctx.moveTo(ol[j] * cell, ol[j + 1] * cell); ctx.lineTo(ol[j + 2] * cell, ol[j + 3] * cell); }
      ctx.stroke();
    }
    // walls between cells (thin walls) and the outer border, as lines on top of the cells
    ctx.strokeStyle = P.colors.wall; ctx.lineWidth = Math.max(1.5, cell * 0.16); ctx.lineCap = "square"; ctx.beginPath();
    const sg = p.pp.segments;
    for (let j = 0; j < sg.length; j += 4) { ctx.moveTo(sg[j] * cell, sg[j + 1] * cell); ctx.lineTo(sg[j + 2] * cell, sg[j + 3] * cell); }
    ctx.rect(0.5, 0.5, px - 1, px - 1); ctx.stroke(); ctx.lineCap = "butt";
    for (const z of p.pp.zones) {
      ctx.strokeStyle = z.color; ctx.lineWidth = z.own ? 2.6 : 1.4; ctx.setLineDash(z.own ? [] : [4, 3]);
      ctx.strokeRect(z.x0 * cell + 1, z.y0 * cell + 1, (z.x1 - z.x0) * cell - 2, (z.y1 - z.y0) * cell - 2);
    }
    ctx.setLineDash([]);
    for (const [pt, col] of [[p.pp.start, "#1f77b4"], [p.pp.goal, "#000"]]) {
      if (!pt) continue;
      ctx.fillStyle = col; ctx.beginPath(); ctx.arc((pt[1] + 0.5) * cell, (pt[0] + 0.5) * cell, Math.max(2.5, Math.min(7, cell * 0.32)), 0, 6.3); ctx.fill();
    }
    v.title.textContent = VIEW_TITLES[kind]; v.title.title = VIEW_TITLES[kind];
  }

  function seriesAt(s, fi) { return fi < 0 ? null : s.values[fi]; }
  function drawPanel(p, e) {
    const fi = frameAt(p, e), mode = modeSel.value;
    const kinds = mode === "both" ? ["trajectory", "map"] : [mode];
    p.views.forEach((v, k) => { if (k < kinds.length) { v.box.style.display = ""; drawView(p, v, kinds[k], e, fi); } else v.box.style.display = "none"; });
    const ph = phaseAt(p.pp, e), shown = fi < 0 ? null : p.episodes[fi];
    p.phase.textContent = (shown === null ? "no map yet" : `episode ${shown}`) + (ph ? ` \u00b7 teacher: ${ph[1]}` : "");
    p.phase.className = "phase" + (ph && ph[2] ? " erroneous" : "");
    const parts = [];
    for (const [name, s] of Object.entries(p.pp.series)) { const v = seriesAt(s, fi); parts.push(`${name}: ${v === null || v === undefined ? "\u2013" : v.toFixed(3)}`); }
    if (p.pp.lengths && fi >= 0 && p.pp.lengths[fi] !== null) parts.push(`${p.pp.lengths[fi]} steps`);
    if (p.traj && fi >= 0) parts.push(`${p.traj.offsets[fi + 1] - p.traj.offsets[fi]} cells visited`);
    p.numbers.textContent = parts.join("  \u00b7  ");
    if (p.spark) drawSpark(p, e);
  }

  const SERIES_COLORS = ["#d62728", "#1f77b4", "#555555", "#9467bd"];
  function drawSpark(p, e) {
    const c = p.spark.getContext("2d"), w = p.spark.width, h = p.spark.height, padT = 14, padB = 16, padL = 30, padR = 6;
    c.clearRect(0, 0, w, h); c.font = "11px sans-serif";
    const x = (ep) => padL + (hi > lo ? (ep - lo) / (hi - lo) : 0) * (w - padL - padR), y = (v) => padT + (1 - v) * (h - padT - padB);
    for (let k = 0; k < p.pp.phases.length; k++) {          // phases where the teacher is wrong somewhere: shaded
      const [s, , wrong] = p.pp.phases[k], end = k + 1 < p.pp.phases.length ? p.pp.phases[k + 1][0] : hi + 1;
      if (wrong) { c.fillStyle = "rgba(214,39,40,0.08)"; c.fillRect(x(s), padT, x(Math.min(end, hi)) - x(s), h - padT - padB); }
    }
    // y axis: trust 0, 0.5, 1 with grid lines; x axis: first and last episode
    c.strokeStyle = "#ddd"; c.lineWidth = 1; c.fillStyle = "#666"; c.textAlign = "right"; c.textBaseline = "middle";
    for (const t of [0, 0.5, 1]) { c.beginPath(); c.moveTo(padL, y(t)); c.lineTo(w - padR, y(t)); c.stroke(); c.fillText(String(t), padL - 4, y(t)); }
    c.strokeStyle = "#888"; c.beginPath(); c.moveTo(padL, padT - 2); c.lineTo(padL, h - padB); c.lineTo(w - padR, h - padB); c.stroke();
    c.textBaseline = "alphabetic"; c.textAlign = "left"; c.fillText(String(lo), padL, h - 3); c.textAlign = "right"; c.fillText(`${hi} (episode)`, w - padR, h - 3);
    c.save(); c.translate(9, (padT + h - padB) / 2); c.rotate(-Math.PI / 2); c.textAlign = "center"; c.fillText("trust", 0, 0); c.restore();
    if (p.pp.tthr !== null && p.pp.tthr !== undefined) {
      c.strokeStyle = "#888"; c.setLineDash([2, 3]); c.beginPath(); c.moveTo(padL, y(p.pp.tthr)); c.lineTo(w - padR, y(p.pp.tthr)); c.stroke(); c.setLineDash([]);
      c.textAlign = "left"; c.fillStyle = "#666"; c.fillText(`Tthr ${p.pp.tthr}`, padL + 3, y(p.pp.tthr) - 3);
    }
    let lx = padL + 2, k = 0;
    c.textAlign = "left";
    for (const [name, s] of Object.entries(p.pp.series)) {
      const col = SERIES_COLORS[k++ % SERIES_COLORS.length];
      c.strokeStyle = col; c.lineWidth = 1.5; c.beginPath(); let pen = false;
      s.episodes.forEach((ep, i) => { const v = s.values[i]; if (v === null) { pen = false; return; } pen ? c.lineTo(x(ep), y(v)) : c.moveTo(x(ep), y(v)); pen = true; });
      c.stroke(); c.fillStyle = col; c.fillText(name, lx, 10); lx += c.measureText(name).width + 14;
    }
    c.strokeStyle = "#444"; c.setLineDash([4, 3]); c.lineWidth = 1; c.textAlign = "left";
    for (const s of p.pp.swaps) { c.beginPath(); c.moveTo(x(s), padT - 2); c.lineTo(x(s), h - padB + 2); c.stroke(); c.fillStyle = "#444"; c.fillText(`swap ${s}`, Math.min(w - 50, x(s) + 3), h - 3); }
    c.setLineDash([]); c.strokeStyle = "#ff4b4b"; c.lineWidth = 1.5;
    c.beginPath(); c.moveTo(x(e), padT - 2); c.lineTo(x(e), h - padB + 2); c.stroke();
  }

  let current = Number(slider.value), playing = false, last = 0, acc = 0, fpsT0 = performance.now(), fpsN = 0;
  const stats = { framesDrawn: 0, fps: 0, episode: current, playing: false, drawMs: 0 };
  window.tirlPlayer = stats;                        // read by the browser test
  function render(e) {
    const t0 = performance.now();
    current = e; slider.value = e;
    panels.forEach((p) => drawPanel(p, e));
    const swapNote = panels.some((p) => p.pp.swaps.includes(e)) ? "  \u2190 swap" : "";
    label.textContent = `episode ${e}${swapNote}`;
    stats.framesDrawn++; stats.episode = e; stats.drawMs = performance.now() - t0; fpsN++;
  }
  function tick(now) {
    if (!playing) return;
    acc += now - last; last = now;
    const period = 1000 / Number(speed.value);
    if (acc >= period) {
      acc = Math.min(acc - period, period);
      let e = current + 1;
      if (e > hi) { if (document.getElementById("loop").checked) e = lo; else { setPlaying(false); return; } }
      render(e);
    }
    if (now - fpsT0 >= 1000) { stats.fps = fpsN * 1000 / (now - fpsT0); document.getElementById("fps").textContent = `${stats.fps.toFixed(1)} fps`; fpsT0 = now; fpsN = 0; }
    requestAnimationFrame(tick);
  }
  function setPlaying(on) {
    playing = on; stats.playing = on;
    playBtn.innerHTML = on ? "&#10074;&#10074; Pause" : "&#9654; Play";
    if (on) { last = performance.now(); acc = 0; fpsT0 = last; fpsN = 0; requestAnimationFrame(tick); }
    else document.getElementById("fps").textContent = "";
  }
  playBtn.addEventListener("click", () => setPlaying(!playing));
  slider.addEventListener("input", () => render(Number(slider.value)));
  modeSel.addEventListener("change", () => render(current));
  document.addEventListener("keydown", (ev) => {
    if (ev.code === "Space") { ev.preventDefault(); setPlaying(!playing); }
    else if (ev.code === "ArrowRight") render(Math.min(hi, current + 1));
    else if (ev.code === "ArrowLeft") render(Math.max(lo, current - 1));
  });
  // legend: the colour ramp, the never-visited swatch and one swatch per teacher whose zone is drawn
  const lg = document.getElementById("legend").getContext("2d");
  for (let i = 0; i < 160; i++) { const v = Math.round(i / 159 * CODE_MAX); lg.fillStyle = `rgb(${lut[v * 3]},${lut[v * 3 + 1]},${lut[v * 3 + 2]})`; lg.fillRect(i, 0, 1, 10); }
  const us = document.getElementById("unvisitedswatch").getContext("2d");
  us.fillStyle = P.colors.unvisited; us.fillRect(0, 0, 12, 12); us.strokeStyle = P.colors.hatch; us.lineWidth = 1.5;
  us.beginPath(); us.moveTo(2, 10); us.lineTo(10, 2); us.stroke();
  const seen = new Map(); panels.forEach((p) => p.pp.zones.forEach((z) => seen.set(z.label, z.color)));
  const zl = document.getElementById("zonelegend");
  for (const [name, col] of seen) {
    const s = document.createElement("span"); s.style.marginLeft = "12px";
    const box = document.createElement("span"); box.style.cssText = `display:inline-block;width:10px;height:10px;border:2px solid ${col};vertical-align:-1px;margin-right:4px`;
    s.append(box, document.createTextNode(`zone of ${name}`)); zl.append(s);
  }
  render(current);
})();
</script></body></html>
"""
