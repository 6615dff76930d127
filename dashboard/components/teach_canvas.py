"""The Teach view's canvas: a Streamlit v2 component where the agent moves step by step, the trust
in the person is drawn as a map, and the keys (or buttons) teach.

No server rerun per step. The browser keeps a queue of steps the engine has played and shows them
at the chosen speed (1-20 steps/s); it asks for the next batch (one trigger value ``request``:
``{seq, n, events, stop}``) about one measured round trip before the queue runs dry, with
``n`` = the steps that round trip lasts at this speed (at least 1), and the key presses since the
last request as ``events``. The Teach view's fragment passes the request to the engine process
and renders the component again with the reply (``data.reply``, same ``seq``), which the browser
appends to its queue; the component's DOM and state survive the rerun (kept on its root element).

When a signal applies (``tirl_core.spec.signal_log``): an instruction to the first step the engine plays
after the request carrying it; a feedback to the last step the engine played when it arrives. With
the queue empty (paused, single steps, or the last step of a batch shown) that is the step the
page shows; while playing fast, the page may show a step or two behind the engine, and the stored
``shown_step`` says by how much. A feedback key while paused is sent at once (exact). *Exact
timing* (a checkbox) turns the look-ahead off: each step is asked for one interval after the last
one is shown, so signals land on the step shown / the next one, at the cost of speed.
"""

from __future__ import annotations

import streamlit as st

CSS = """
.tirl-teach { font: 13px/1.35 "Source Sans Pro", system-ui, sans-serif; color: #262730; user-select: none; }
.tirl-teach .row { display: flex; gap: 14px; align-items: flex-start; flex-wrap: wrap; }
.tirl-teach canvas { border: 1px solid #ccc; }
.tirl-teach .controls { display: flex; gap: 6px; align-items: center; flex-wrap: wrap; margin: 6px 0; }
.tirl-teach button { font: inherit; padding: 3px 10px; border: 1px solid #c9cad1; border-radius: 6px;
  background: #fff; cursor: pointer; min-width: 34px; }
.tirl-teach button:hover { border-color: #ff4b4b; color: #ff4b4b; }
.tirl-teach button.on { background: #ff4b4b; color: #fff; border-color: #ff4b4b; }
.tirl-teach .pad { display: grid; grid-template-columns: repeat(3, 38px); gap: 3px; }
.tirl-teach .status { font-variant-numeric: tabular-nums; color: #444; min-height: 18px; }
.tirl-teach .log { font: 12px/1.3 ui-monospace, monospace; white-space: pre; color: #333; min-height: 120px; }
.tirl-teach .side { min-width: 260px; }
.tirl-teach .muted { color: #808495; }
"""

HTML = """<div class="tirl-teach" tabindex="0">
  <div class="controls">
    <button class="play" title="space">Play</button><button class="step" title="period key">Step</button>
    <label>speed <input class="speed" type="range" min="1" max="20" value="5"> <span class="speedv">5</span> steps/s</label>
    <label title="no look-ahead: each step is asked for when it is due, so a feedback judges the step shown and an instruction the next one (slower by a round trip per step)"><input class="exact" type="checkbox"> exact timing</label>
    <button class="stop" title="store the session as a run">Stop and store</button>
    <span class="status"></span>
  </div>
  <div class="row">
    <div><div class="muted">agent (who chose the action: its colour)</div><canvas class="maze"></canvas></div>
    <div><div class="muted">trust in you (red 0 .. green 1; grey: not visited yet)</div><canvas class="trust"></canvas></div>
    <div class="side">
      <div class="muted">your instruction (arrow keys)</div>
      <div class="pad"><span></span><button data-a="0">↑</button><span></span>
        <button data-a="3">←</button><span></span><button data-a="1">→</button>
        <span></span><button data-a="2">↓</button><span></span></div>
      <div class="muted" style="margin-top:6px">feedback on the last action (+ / -)</div>
      <div class="controls"><button class="fb" data-f="1">+ good</button><button class="fb" data-f="-1">- bad</button></div>
      <div class="muted">the agent's action probabilities here</div>
      <canvas class="probs" width="250" height="70"></canvas>
      <div class="why"></div>
    </div>
  </div>
  <div class="log"></div>
</div>"""

JS = r"""
export default function(component) {
  const { data, setTriggerValue, parentElement } = component;
  const root = parentElement.querySelector('.tirl-teach');
  const d = data;
  let S = root.__teach;
  if (!S || S.session !== d.session) {
    S = root.__teach = { session: d.session, nonce: Math.random().toString(36).slice(2), queue: [], events: [], seq: 0, lastSeq: 0, inFlight: false,
      sentAt: 0, rtt: 150, paused: true, nextDue: 0, shown: null, shownG: (d.global || 0) - 1, trust: null, pendingTrust: null,
      log: [], speed: d.speed || 5, done: false, stopped: false, timer: null, keys: null, stepOnce: false };
  }
  S.d = d;
  const n = d.n, cell = d.cell, px = n * cell, dpr = window.devicePixelRatio || 1;
  const maze = root.querySelector('canvas.maze'), trustC = root.querySelector('canvas.trust');
  const probsC = root.querySelector('canvas.probs');
  for (const c of [maze, trustC]) {
    c.width = px * dpr; c.height = px * dpr; c.style.width = px + 'px'; c.style.height = px + 'px';
  }
  const bits = (rows) => rows.map(r => Array.from(r, ch => ch === '1'));
  const east = bits(d.east), south = bits(d.south), wallCells = bits(d.walls);
  const zones = d.zones.map(z => ({ fill: z.fill, mask: bits(z.mask) }));
  const A = d.arrows, col = d.colors, CODE_MAX = d.codes.max, NO_CODE = d.codes.none;   // records.trust_codes

  function decode(b64) { const s = atob(b64); const u = new Uint8Array(s.length); for (let i = 0; i < s.length; i++) u[i] = s.charCodeAt(i); return u; }
  function scheme(v) {            // a trust code 0..CODE_MAX -> the RdYlGn stops, interpolated
    const stops = col.scheme, x = v / CODE_MAX * (stops.length - 1), i = Math.min(stops.length - 2, Math.floor(x)), t = x - i;
    const a = stops[i], b = stops[i + 1], h = (s, k) => parseInt(s.slice(k, k + 2), 16);
    const m = (k) => Math.round(h(a, k) * (1 - t) + h(b, k) * t);
    return `rgb(${m(1)},${m(3)},${m(5)})`;
  }
  function walls(ctx) {
    ctx.strokeStyle = col.wall; ctx.lineWidth = Math.max(1, cell / 6); ctx.lineCap = 'square'; ctx.beginPath();
    for (let r = 0; r < n; r++) for (let c = 0; c < n; c++) {
      if (east[r][c] && c < n - 1) { ctx.moveTo((c + 1) * cell, r * cell); ctx.lineTo((c + 1) * cell, (r + 1) * cell); }
      if (south[r][c] && r < n - 1) { ctx.moveTo(c * cell, (r + 1) * cell); ctx.lineTo((c + 1) * cell, (r + 1) * cell); }
    }
    ctx.rect(0, 0, px, px); ctx.stroke();
    ctx.fillStyle = col.wall;
    for (let r = 0; r < n; r++) for (let c = 0; c < n; c++) if (wallCells[r][c]) ctx.fillRect(c * cell, r * cell, cell, cell);
  }
  function mark(ctx, [r, c], color, rad) {
    ctx.fillStyle = color; ctx.beginPath(); ctx.arc((c + 0.5) * cell, (r + 0.5) * cell, Math.max(2, cell * rad), 0, 7); ctx.fill();
  }
  const rc = (s) => [Math.floor(s / n), s % n];

  // Static layers, drawn once per session: the maze (zones, path, walls, start, goal) and the walls
  // alone (over the trust map); the trust map is an n x n image scaled up, redrawn when a new map
  // arrives. A frame is then three drawImage calls and the agent: a few ms even at 60 x 60.
  function layer(paint) {
    const c = document.createElement('canvas'); c.width = px * dpr; c.height = px * dpr;
    const ctx = c.getContext('2d'); ctx.setTransform(dpr, 0, 0, dpr, 0, 0); paint(ctx); return c;
  }
  const key = `${d.session}/${n}/${cell}`;
  if (!S.layers || S.layers.key !== key) {
    S.layers = { key,
      maze: layer(ctx => {
        ctx.fillStyle = col.free; ctx.fillRect(0, 0, px, px);
        for (const z of zones) { ctx.fillStyle = z.fill;
          for (let r = 0; r < n; r++) for (let c = 0; c < n; c++) if (z.mask[r][c]) ctx.fillRect(c * cell, r * cell, cell, cell); }
        if (d.path.length) {
          ctx.strokeStyle = col.path; ctx.lineWidth = Math.max(1.5, cell / 5); ctx.globalAlpha = 0.5; ctx.beginPath();
          d.path.forEach(([r, c], i) => { const x = (c + 0.5) * cell, y = (r + 0.5) * cell; i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
          ctx.stroke(); ctx.globalAlpha = 1;
        }
        walls(ctx); mark(ctx, d.start, col.start, 0.3); mark(ctx, d.goal, col.goal, 0.3);
      }),
      walls: layer(walls), trust: document.createElement('canvas'), trustOf: null };
    S.layers.trust.width = n; S.layers.trust.height = n;
    S.layers.unvisited = [1, 3, 5].map(k => parseInt(col.unvisited.slice(k, k + 2), 16));   // NO_CODE: never visited
    S.layers.palette = Array.from({ length: CODE_MAX + 1 }, (_, v) => { const m = scheme(v).match(/\d+/g).map(Number); return m; });
  }
  const L = S.layers;
  function trustImage() {
    if (!S.trust || L.trustOf === S.trust) return;
    const ctx = L.trust.getContext('2d'), img = ctx.createImageData(n, n);
    for (let s = 0; s < n * n; s++) { const [r, g, b] = S.trust[s] === NO_CODE ? L.unvisited : L.palette[S.trust[s]];
      img.data[4 * s] = r; img.data[4 * s + 1] = g; img.data[4 * s + 2] = b; img.data[4 * s + 3] = 255; }
    ctx.putImageData(img, 0, 0); L.trustOf = S.trust;
  }
  function drawMaze() {
    const ctx = maze.getContext('2d'); ctx.setTransform(1, 0, 0, 1, 0, 0); ctx.drawImage(L.maze, 0, 0);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const st = S.shown;
    const where = st ? rc(st.next) : rc(d.state);
    const who = st ? (st.chooser < 0 ? col.actor : col.teachers[st.chooser]) : col.actor;
    mark(ctx, where, who, 0.42);
    if (st && st.instruction >= 0) {          // the instruction given at the state the step left
      const [r, c] = rc(st.state), [dr, dc] = d.deltas[st.instruction];
      ctx.strokeStyle = col.teachers[d.human]; ctx.lineWidth = Math.max(1.5, cell / 5); ctx.beginPath();
      ctx.moveTo((c + 0.5) * cell, (r + 0.5) * cell); ctx.lineTo((c + 0.5 + dc * 0.9) * cell, (r + 0.5 + dr * 0.9) * cell); ctx.stroke();
    }
  }
  function drawTrust() {
    trustImage();
    const ctx = trustC.getContext('2d'); ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = col.free; ctx.fillRect(0, 0, trustC.width, trustC.height);
    ctx.imageSmoothingEnabled = false;
    if (S.trust) ctx.drawImage(L.trust, 0, 0, trustC.width, trustC.height);
    ctx.drawImage(L.walls, 0, 0);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const where = S.shown ? rc(S.shown.next) : rc(d.state);
    ctx.strokeStyle = col.wall; ctx.lineWidth = 2; ctx.strokeRect(where[1] * cell + 1, where[0] * cell + 1, cell - 2, cell - 2);
  }
  function drawProbs() {
    const p = S.shown ? S.shown.probs : (S.probs || [0.25, 0.25, 0.25, 0.25]);
    const ctx = probsC.getContext('2d'); ctx.clearRect(0, 0, 250, 70); ctx.font = '12px sans-serif';
    p.forEach((v, a) => { const w = 60; ctx.fillStyle = '#ddd'; ctx.fillRect(a * w + 4, 4, w - 10, 44);
      ctx.fillStyle = col.actor; ctx.fillRect(a * w + 4, 4 + 44 * (1 - v), w - 10, 44 * v);
      ctx.fillStyle = '#262730'; ctx.fillText(`${A[a]} ${(v * 100).toFixed(0)}%`, a * w + 8, 64); });
  }
  function status() {
    const st = S.shown, v = S.view || {};
    root.querySelector('.status').textContent = S.stopped ? 'stopped: storing the run' :
      `step ${S.shownG + 1} · episode ${st ? st.episode : 0} · episodes done ${v.episodes ?? 0} · ` +
      `queue ${S.queue.length} · round trip ${Math.round(S.rtt)} ms` + (S.done ? ' · the stopping rule says done' : '');
    root.querySelector('.play').textContent = S.paused ? 'Play' : 'Pause';
    root.querySelector('.play').classList.toggle('on', !S.paused);
    root.querySelector('.log').textContent = S.log.join('\n');
    root.querySelector('.why').textContent = st && st.why ? st.why : '';
    root.dataset.shown = S.shownG; root.dataset.queue = S.queue.length; root.dataset.pending = S.events.length;
    root.dataset.inflight = S.inFlight ? '1' : '0'; root.dataset.paused = S.paused ? '1' : '0';
  }
  function draw() { drawMaze(); drawTrust(); drawProbs(); status(); }

  function show(st) {
    S.shown = st; S.shownG = st.g;
    if (st.trust_codes) S.trust = decode(st.trust_codes);
    let line = `${String(st.g + 1).padStart(5)}  ${A[st.action]}`;
    if (st.instruction >= 0) line += `  you ${A[st.instruction]}: ${st.why}`;
    if (st.feedback) line += `  feedback ${st.feedback > 0 ? '+' : '-'}`;
    if (st.terminal) line += '  goal reached';
    else if (st.truncated) line += '  episode cut';
    S.log.unshift(line); S.log.length = Math.min(S.log.length, 8);
  }
  function request(n, stop) {
    if (S.inFlight || S.stopped) return false;
    S.seq += 1; S.inFlight = true; S.sentAt = performance.now();
    const events = S.events; S.events = [];
    if (stop) S.stopped = true;
    setTriggerValue('request', { seq: S.seq, n, events, stop: !!stop, session: S.session, nonce: S.nonce });
    status();
    return true;
  }
  // the reply to our last request (rendered again by the fragment with the same seq)
  // (a reply to another mount of the component, e.g. before the page was left and opened again, is not ours)
  if (d.reply && d.reply.nonce === S.nonce && d.reply.seq > S.lastSeq && d.reply.session === S.session) {
    S.lastSeq = d.reply.seq; S.inFlight = false;
    S.rtt = 0.7 * S.rtt + 0.3 * Math.max(1, performance.now() - S.sentAt);
    const steps = d.reply.steps || [];
    if (steps.length) steps[steps.length - 1].trust_codes = d.reply.trust_codes;
    else S.trust = decode(d.reply.trust_codes);
    S.queue.push(...steps); S.view = d.reply; S.probs = d.reply.probs;
    if (d.reply.done && !S.done) { S.done = true; S.paused = true; }
    if (S.stepOnce && S.queue.length) { show(S.queue.shift()); S.stepOnce = false; }
  } else if (!S.trust && d.trust_codes) { S.trust = decode(d.trust_codes); }
  if (d.error) { S.inFlight = false; }

  function tick() {
    if (!root.isConnected) { clearInterval(S.timer); window.removeEventListener('keydown', S.keys, true); return; }
    const now = performance.now(), interval = 1000 / S.speed;
    if (!S.paused && S.queue.length && now >= S.nextDue) {
      // a late frame (the page was busy) shows the next step at once, never a burst of them
      // exact: the next step is asked for a full interval after this one is shown (the person's time to react)
      show(S.queue.shift()); S.nextDue = S.exact ? now + interval : Math.max(S.nextDue + interval, now); draw();
    }
    if (S.exact) {             // no look-ahead: one step, asked for when it is due (shown on arrival)
      if (!S.paused && !S.inFlight && !S.stopped && !S.queue.length && now >= S.nextDue) request(1, false);
    } else if (!S.paused && !S.inFlight && !S.stopped) {
      // ask when what is queued lasts no longer than a round trip (+20 %), for as many steps as that
      // round trip lasts: the engine stays ahead of the page by about one round trip of steps
      const ahead = 1.2 * S.rtt + 20, dueAfterQueue = Math.max(S.nextDue, now) + S.queue.length * interval;
      if (now >= dueAfterQueue - ahead) request(Math.max(1, Math.min(20, Math.ceil(S.rtt / interval))), false);
    }
  }
  function press(kind, value, source) {
    if (S.stopped) return;
    S.events.push({ kind, value, shown: S.shownG, t: Date.now(), source });
    S.log.unshift(`       ${kind === 'instruction' ? 'you: ' + A[value] : 'feedback ' + (value > 0 ? '+' : '-')} (pressed at step ${S.shownG + 1})`);
    S.log.length = Math.min(S.log.length, 8);
    if (kind === 'feedback' && (S.paused || S.exact) && !S.queue.length) request(0, false);   // judged now, exactly
    status();
  }
  function togglePlay() { if (S.done && S.paused) S.done = false; S.paused = !S.paused; S.nextDue = performance.now(); status(); }
  function stepOnce() {
    S.paused = true;
    if (S.queue.length) { show(S.queue.shift()); draw(); return; }
    if (request(1, false)) S.stepOnce = true;
  }
  const KEYS = { ArrowUp: 0, ArrowRight: 1, ArrowDown: 2, ArrowLeft: 3 };
  function onKey(ev) {
    if (!root.isConnected) return;
    const t = ev.target, tag = t && t.tagName;
    if (tag === 'INPUT' && t.type !== 'range' || tag === 'TEXTAREA' || tag === 'SELECT' || (t && t.isContentEditable)) return;
    if (ev.key in KEYS) press('instruction', KEYS[ev.key], 'key');
    else if (ev.key === '+' || ev.key === '=') press('feedback', 1, 'key');
    else if (ev.key === '-' || ev.key === '_') press('feedback', -1, 'key');
    else if (ev.key === ' ') togglePlay();
    else if (ev.key === '.') stepOnce();
    else return;
    ev.preventDefault(); ev.stopPropagation();
  }
  if (!S.timer) S.timer = setInterval(tick, 10);
  if (!S.keys) { S.keys = onKey; window.addEventListener('keydown', onKey, true); }
  root.querySelectorAll('.pad button').forEach(b => b.onclick = () => press('instruction', +b.dataset.a, 'click'));
  root.querySelectorAll('button.fb').forEach(b => b.onclick = () => press('feedback', +b.dataset.f, 'click'));
  root.querySelector('.play').onclick = togglePlay;
  root.querySelector('.step').onclick = stepOnce;
  root.querySelector('.stop').onclick = () => { S.paused = true; S.queue = []; const f = () => request(0, true) || setTimeout(f, 50); f(); };
  const exact = root.querySelector('.exact');
  exact.checked = !!S.exact;
  exact.onchange = () => { S.exact = exact.checked; };
  const speed = root.querySelector('.speed');
  speed.value = S.speed; root.querySelector('.speedv').textContent = S.speed;
  speed.oninput = () => { S.speed = +speed.value; root.querySelector('.speedv').textContent = S.speed; };
  draw();
  return () => {
    clearInterval(S.timer); S.timer = null;
    window.removeEventListener('keydown', S.keys, true); S.keys = null;
  };
}
"""

_TEACH = st.components.v2.component("tirl_teach_canvas", html=HTML, css=CSS, js=JS)


def teach_canvas(payload: dict, key: str, on_request) -> None:
    """Draw the canvas with ``payload`` (``views/teach.py`` builds it); ``on_request`` runs (before the
    fragment reruns) when the browser asks for steps: read the request with ``request_of(key)``."""
    _TEACH(key=key, data=payload, on_request_change=on_request, height="content")


def request_of(key: str) -> dict | None:
    state = st.session_state.get(key)
    value = getattr(state, "request", None) if state is not None else None
    if value is None and isinstance(state, dict):
        value = state.get("request")
    return value if isinstance(value, dict) else None
