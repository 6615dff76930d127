"""The maze and zone editor of the Launch view: a Streamlit v2 component drawing the maze as cells
with thin walls, the optimal path, every teacher's erroneous zones and the cells that cannot reach
the goal, on a ``<canvas>``.

The pointer edits what the page selected (one zone of one teacher, or the walls): a square is
placed where you click and moved by dragging it, a diagonal strip follows the pointer, a free mask
is painted by clicking or dragging over cells (starting on a zone cell erases), a click near a cell
edge toggles the wall there. The drawing follows the pointer at once; on release the component
sends one edit (``{"kind": ..., ...}``) to Python, which applies it to the design with the engine's
own geometry (``dashboard.design``) and draws the result. Nothing here decides what a zone covers.
"""

from __future__ import annotations

import json

import streamlit as st

CSS = """
.tirl-maze-editor { font: 12px sans-serif; color: #333; user-select: none; }
.tirl-maze-editor canvas { cursor: crosshair; touch-action: none; border: 1px solid #ccc; }
.tirl-maze-editor .hint { margin-top: 4px; }
"""

HTML = '<div class="tirl-maze-editor"><canvas></canvas><div class="hint"></div></div>'

JS = r"""
export default function(component) {
  const { data, setTriggerValue, parentElement } = component;
  const root = parentElement.querySelector('.tirl-maze-editor');
  const canvas = root.querySelector('canvas');
  const hint = root.querySelector('.hint');
  const d = data;
  const n = d.n, cell = d.cell, px = n * cell;
  const dpr = window.devicePixelRatio || 1;
  canvas.width = px * dpr; canvas.height = px * dpr;
  canvas.style.width = px + 'px'; canvas.style.height = px + 'px';
  canvas.dataset.n = n; canvas.dataset.cell = cell; canvas.dataset.revision = d.revision;
  const ctx = canvas.getContext('2d');
  const bits = (rows) => rows.map(r => Array.from(r, ch => ch === '1'));
  const east = bits(d.east), south = bits(d.south), wallCells = bits(d.walls);
  const unreachable = d.unreachable ? bits(d.unreachable) : null;
  const masks = d.teachers.map(t => bits(t.mask));
  const zone = d.zone ? JSON.parse(JSON.stringify(d.zone)) : null;   // the selected zone, edited locally
  let paint = null;            // mask painting: {add: bool, cells: Set}
  let drag = null;             // square drag: {dr, dc}
  hint.textContent = d.hint || '';

  function zoneCells(z) {      // the selected zone while it moves (Python redraws the exact cells after)
    const out = [];
    if (!z) return out;
    if (z.kind === 'square') {
      for (let r = z.row; r < z.row + z.edge; r++) for (let c = z.col; c < z.col + z.edge; c++) out.push([r, c]);
    } else if (z.kind === 'diagonal') {
      const lo = -Math.floor(z.width / 2), hi = z.width - Math.floor(z.width / 2);
      for (let r = 0; r < n; r++) for (let c = 0; c < n; c++) { const x = c - r - z.offset; if (x >= lo && x < hi) out.push([r, c]); }
    } else if (z.kind === 'mask') {
      for (const key of paint ? paint.cells : (z.cells || []).map(([r, c]) => r * n + c)) out.push([Math.floor(key / n), key % n]);
    }
    return out;
  }

  function draw() {
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.fillStyle = '#f6f6f6'; ctx.fillRect(0, 0, px, px);
    for (let r = 0; r < n; r++) for (let c = 0; c < n; c++) {
      if (wallCells[r][c]) { ctx.fillStyle = '#2b2b2b'; ctx.fillRect(c * cell, r * cell, cell, cell); }
      else if (unreachable && unreachable[r][c]) { ctx.fillStyle = '#c9c9c9'; ctx.fillRect(c * cell, r * cell, cell, cell);
        ctx.strokeStyle = '#8a8a8a'; ctx.lineWidth = 1; ctx.beginPath(); ctx.moveTo(c * cell, r * cell); ctx.lineTo((c + 1) * cell, (r + 1) * cell); ctx.stroke(); }
    }
    d.teachers.forEach((t, k) => {
      if (k === d.active && zone) return;          // the active teacher's selected zone is drawn live below
      ctx.fillStyle = t.fill;
      for (let r = 0; r < n; r++) for (let c = 0; c < n; c++) if (masks[k][r][c]) ctx.fillRect(c * cell, r * cell, cell, cell);
    });
    if (zone) {
      const t = d.teachers[d.active];
      ctx.fillStyle = t.fill;
      const others = bits(t.others);
      for (let r = 0; r < n; r++) for (let c = 0; c < n; c++) if (others[r][c]) ctx.fillRect(c * cell, r * cell, cell, cell);
      ctx.fillStyle = t.strong;
      for (const [r, c] of zoneCells(zone)) if (r >= 0 && c >= 0 && r < n && c < n) ctx.fillRect(c * cell, r * cell, cell, cell);
    }
    ctx.strokeStyle = '#d6249f'; ctx.lineWidth = Math.max(1.5, cell / 5); ctx.beginPath();
    d.path.forEach(([r, c], i) => { const x = (c + 0.5) * cell, y = (r + 0.5) * cell; i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
    ctx.stroke();
    ctx.strokeStyle = '#2b2b2b'; ctx.lineWidth = Math.max(1, cell / 6); ctx.lineCap = 'square'; ctx.beginPath();
    for (let r = 0; r < n; r++) for (let c = 0; c < n; c++) {
      if (east[r][c] && c < n - 1) { ctx.moveTo((c + 1) * cell, r * cell); ctx.lineTo((c + 1) * cell, (r + 1) * cell); }
      if (south[r][c] && r < n - 1) { ctx.moveTo(c * cell, (r + 1) * cell); ctx.lineTo((c + 1) * cell, (r + 1) * cell); }
    }
    ctx.rect(0, 0, px, px); ctx.stroke();
    for (const [[r, c], color] of [[d.start, '#00a000'], [d.goal, '#e61e1e']]) {
      ctx.fillStyle = color; ctx.beginPath(); ctx.arc((c + 0.5) * cell, (r + 0.5) * cell, Math.max(2, cell * 0.35), 0, 7); ctx.fill();
    }
  }

  function at(ev) {
    const b = canvas.getBoundingClientRect();
    const x = (ev.clientX - b.left) * px / b.width, y = (ev.clientY - b.top) * px / b.height;
    const c = Math.min(n - 1, Math.max(0, Math.floor(x / cell))), r = Math.min(n - 1, Math.max(0, Math.floor(y / cell)));
    return { r, c, fx: x / cell - c, fy: y / cell - r };
  }
  const send = (edit) => setTriggerValue('edit', { ...edit, target: d.target, seq: Date.now() });
  const clamp = (v, lo, hi) => Math.min(hi, Math.max(lo, v));

  function down(ev) {
    ev.preventDefault();
    canvas.setPointerCapture && ev.pointerId !== undefined && canvas.setPointerCapture(ev.pointerId);
    const p = at(ev);
    if (d.tool === 'walls') {
      const dist = { east: 1 - p.fx, west: p.fx, south: 1 - p.fy, north: p.fy };
      const side = Object.keys(dist).reduce((a, b) => dist[a] <= dist[b] ? a : b);
      let edit = null;
      if (side === 'east' && p.c < n - 1) edit = { kind: 'wall', side: 'east', row: p.r, col: p.c };
      if (side === 'west' && p.c > 0) edit = { kind: 'wall', side: 'east', row: p.r, col: p.c - 1 };
      if (side === 'south' && p.r < n - 1) edit = { kind: 'wall', side: 'south', row: p.r, col: p.c };
      if (side === 'north' && p.r > 0) edit = { kind: 'wall', side: 'south', row: p.r - 1, col: p.c };
      if (edit) { (edit.side === 'east' ? east : south)[edit.row][edit.col] ^= true; draw(); send(edit); }
      return;
    }
    if (!zone) return;
    if (zone.kind === 'square') {
      const inside = p.r >= zone.row && p.r < zone.row + zone.edge && p.c >= zone.col && p.c < zone.col + zone.edge;
      drag = inside ? { dr: p.r - zone.row, dc: p.c - zone.col } : { dr: Math.floor(zone.edge / 2), dc: Math.floor(zone.edge / 2) };
      move(ev);
    } else if (zone.kind === 'diagonal') {
      drag = {}; move(ev);
    } else if (zone.kind === 'mask') {
      const cells = new Set((zone.cells || []).map(([r, c]) => r * n + c));
      paint = { add: !cells.has(p.r * n + p.c), cells };
      move(ev);
    }
  }
  function move(ev) {
    if (!drag && !paint) return;
    const p = at(ev);
    if (zone.kind === 'square') {
      zone.row = clamp(p.r - drag.dr, 0, n - zone.edge); zone.col = clamp(p.c - drag.dc, 0, n - zone.edge);
    } else if (zone.kind === 'diagonal') {
      zone.offset = p.c - p.r;
    } else if (paint) {
      paint.add ? paint.cells.add(p.r * n + p.c) : paint.cells.delete(p.r * n + p.c);
    }
    draw();
  }
  function up() {
    if (drag && zone.kind === 'square') send({ kind: 'square', row: zone.row, col: zone.col });
    else if (drag && zone.kind === 'diagonal') send({ kind: 'diagonal', offset: zone.offset });
    else if (paint) {
      zone.cells = Array.from(paint.cells).sort((a, b) => a - b).map(k => [Math.floor(k / n), k % n]);
      send({ kind: 'mask', cells: zone.cells });
    }
    drag = null; paint = null;
  }
  canvas.onpointerdown = down; canvas.onpointermove = move; canvas.onpointerup = up; canvas.onpointercancel = up;
  draw();
  return () => { canvas.onpointerdown = canvas.onpointermove = canvas.onpointerup = canvas.onpointercancel = null; };
}
"""

_EDITOR = st.components.v2.component("tirl_maze_editor", html=HTML, css=CSS, js=JS)


def maze_editor(payload: dict, key: str) -> dict | None:
    """Draw the editor with ``payload`` (``design.editor_payload``); returns the edit the pointer just
    made (once), else None."""
    result = _EDITOR(key=key, data=json.loads(json.dumps(payload)), on_edit_change=lambda: None, height="content")
    edit = getattr(result, "edit", None) if result is not None else None
    return edit if isinstance(edit, dict) else None
