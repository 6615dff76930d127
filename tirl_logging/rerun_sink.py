"""The Rerun writer: one RecordingStream per run, saved to ``recording.rrd`` with a default blueprint.

Static things (walls, optimal path, zones, styling, config) are logged once as static. Everything
else goes through ``send_columns`` in batches: per-episode data (maps, curves) every
``episodes_per_batch`` episodes, step data (agent position, trajectories) in blocks of episodes,
never ``log`` per step. Entity paths are documented in ``schema.RERUN_ENTITIES``. Every Rerun call
runs on one background thread, beside the compiled kernel (which releases the GIL).

Size budgets (see ``StepSelection``): the trajectory of an episode (one line strip, ~2 B per step
that moves the agent) is kept for at most ``step_budget`` steps, the agent's position per step (one
row each, ~18 B per step: Rerun's row id and step index cost more than the point) for at most
``agent_budget`` steps; per-episode data (maps as float16 images, curves) is kept for every
episode. The selections are written into the recording (/notes).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tirl_core.spec import records
from tirl_core.spec.records import TRUST_SCALE, UNVISITED_COLOR, rgb
from tirl_core.spec.state_layout import AGGREGATE_RULE, CELL_KINDS, StateLayout, grid_layout

from .errors import StoreError
from .layout import RECORDING, wall_segments
from .parquet_sink import BackgroundWriter, to_float16
from .live import open_recording
from .rerun_file import finish
from .rerun_steps import EpisodeSteps, StepChannel, cut, ranges_text

ACTOR_COLOR = records.rgb(records.ACTOR_COLOR)
# 2-D draw order: heatmaps under the walls, then path, zones, trajectory, agent on top.
DRAW_HEATMAP = 0.0
DRAW_WALLS = 1.0
DRAW_PATH = 2.0
DRAW_ZONES = 3.0
DRAW_TRAJECTORY = 4.0
DRAW_AGENT = 5.0


TRUST_STOPS = np.array([rgb(c) for c in TRUST_SCALE], dtype=np.float64)   # (stops, 3) of the trust scale
WALL_RGB = (45, 45, 45)

# Heatmaps are float16 in the recording (hover shows the value to 3 digits; the maps table holds the
# same float16 values): half the bytes of float32.
IMAGE_CHANNEL = "F16"


def teacher_color(k: int) -> tuple[int, int, int]:
    """Teacher k's colour of the contract's palette (the dashboard and the report draw it the same)."""
    return records.rgb(records.teacher_color(k))


def as_layout(layout: StateLayout | int) -> StateLayout:
    """A layout, or an n x n grid of free cells for ``n`` (the square maze's shape)."""
    return grid_layout(np.zeros((layout, layout), np.uint8)) if isinstance(layout, (int, np.integer)) else layout


def cell_centres(states: np.ndarray, layout: StateLayout | int) -> np.ndarray:
    """(x, y) = (col + 0.5, row + 0.5) of each state's drawing cell, float32 (image pixel (col, row)
    spans [col, col+1]); several states of a factored layout share their cell's centre."""
    return as_layout(layout).centres(states)


def tile_grid(n_actions: int) -> tuple[int, int]:
    """(tile rows, tile cols) of the H mosaic: ceil(sqrt(A)) tiles to a row (the maze's 4: 2 x 2)."""
    cols = max(1, int(np.ceil(np.sqrt(n_actions))))
    return int(np.ceil(n_actions / cols)), cols


def kind_rgba(layout: StateLayout) -> np.ndarray:
    """(rows, cols, 4) uint8: each cell drawn in its kind's colour (walls, holes, cliff, lava,
    padding), transparent where the value beneath shows."""
    rgba = np.zeros(layout.shape + (4,), dtype=np.uint8)
    for code, (_, color) in enumerate(CELL_KINDS.values()):
        if color is not None:
            rgba[layout.kinds == code] = (*rgb(color), 255)
    return rgba


# ----------------------------------------------------------------------------- blueprint

def make_blueprint(meta):
    import rerun.blueprint as rrb
    names = meta.teachers.names
    where = "maze" if meta.env.maze is not None else meta.env.name
    maze_views = []
    for k, name in enumerate(names):
        maze_views.append(rrb.Spatial2DView(
            name=f"{where} · trust in {name}", origin="/maze",
            contents=["+ /maze/**", "- /maze/trust/**", f"+ /maze/trust/t{k}", "- /maze/value"]))
    maze_views.append(rrb.Spatial2DView(name=f"{where} · V", origin="/maze",
                                        contents=["+ /maze/**", "- /maze/trust/**"]))
    tiles = "quadrant" if len(meta.env.action_names) == 4 else "tile"
    h_tabs = [rrb.Spatial2DView(name=f"H · {name} ({tiles} per action)", origin=f"/h/t{k}")
              for k, name in enumerate(names)]
    # the raw length and its log10 on separate axes: log10 values on the raw axis would read as ~0
    curves = [rrb.TimeSeriesView(name="episode length", origin="/curves/episode_length",
                                 contents=["+ /curves/episode_length/steps"]),
              rrb.TimeSeriesView(name="log10 episode length", origin="/curves/episode_length",
                                 contents=["+ /curves/episode_length/log10"])]
    if names:
        curves += [rrb.TimeSeriesView(name="instructions", origin="/curves/instructions"),
                   rrb.TimeSeriesView(name="feedback", origin="/curves/feedback"),
                   rrb.TimeSeriesView(name="mean trust in / out of zone", origin="/curves/trust",
                                      axis_y=rrb.ScalarAxis(range=(0.0, 1.0)))]
    texts = rrb.Tabs(rrb.TextDocumentView(name="config", origin="/config"),
                     rrb.TextDocumentView(name="notes", origin="/notes"))
    # the maze gets most of the space: it is what the recording is watched for
    h_panel = [rrb.Tabs(*h_tabs, name="H")] if h_tabs else []
    left = rrb.Vertical(rrb.Tabs(*maze_views, name="maze"), *h_panel, row_shares=[4, 1] if h_tabs else None)
    right = rrb.Vertical(*curves, texts)
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[7, 3]),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(timeline="episode", state="collapsed"))


# ----------------------------------------------------------------------------- static logging

def log_config(rec, meta) -> None:
    import rerun as rr
    from tirl_core.spec.config import to_dict
    layout = meta.env.layout
    where = (f"maze {meta.env.maze.size}x{meta.env.maze.size}" if meta.env.maze is not None
             else f"{meta.config.env.id}, {meta.env.n_states} states drawn as a {layout.describe()}")
    aggregate = ("" if layout.one_state_per_cell else
                 f"\n\nSeveral states share a drawn cell: {AGGREGATE_RULE}.")
    text = (f"# {meta.run_id}\n\nexperiment `{meta.config.experiment}`, seed {meta.config.seed}, "
            f"{meta.n_teachers} teacher(s), {where}{aggregate}\n\n"
            f"```json\n{json.dumps(to_dict(meta.config), indent=2)}\n```\n")
    rec.log("/config", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)


def path_states(env) -> np.ndarray:
    """The optimal path's states: ``env.path`` holds cells of the env's table shape (s = row * cols + col)."""
    return np.array([r * env.shape[1] + c for r, c in env.path], dtype=np.int64)


def log_maze(rec, meta) -> None:
    """The layout: cells drawn in their kind's colour (the maze's wall cells, FrozenLake's holes, the
    cliff, lava), thin walls, the optimal path, start and goal, the layout's marks (Taxi's R G Y B)."""
    import rerun as rr
    layout = meta.env.layout
    rec.log("/maze/walls", rr.Image(kind_rgba(layout), draw_order=DRAW_WALLS), static=True)
    # Thin walls (between cells) as line strips over the cell grid, the outer border as one closed strip.
    rows, cols = float(layout.rows), float(layout.cols)
    border = np.array([(0, 0), (cols, 0), (cols, rows), (0, rows), (0, 0)], dtype=np.float32)
    segments = (wall_segments(layout.east, layout.south).astype(np.float32).reshape(-1, 2)
                if layout.east is not None else np.zeros((0, 2), np.float32))
    strips = line_strips(np.concatenate([border, segments]), [len(border)] + [2] * (len(segments) // 2))
    rec.log("/maze/wall_lines", rr.LineStrips2D(strips, colors=[WALL_RGB], radii=[0.09],
                                                draw_order=DRAW_WALLS), static=True)
    rec.log("/maze/optimal_path", rr.LineStrips2D([layout.centres(path_states(meta.env))], colors=[(255, 255, 255)],
                                                  radii=[0.08], labels=["optimal path"], draw_order=DRAW_PATH),
            static=True)
    ends = [layout.start] + list(layout.goals)
    labels = ["start"] + ["goal"] * len(layout.goals)
    ends_xy = np.array([(c + 0.5, r + 0.5) for r, c in ends], dtype=np.float32)
    rec.log("/maze/start_goal", rr.Points2D(ends_xy, labels=labels,
                                            colors=[(0, 200, 0)] + [(230, 30, 30)] * len(layout.goals),
                                            radii=[0.4], draw_order=DRAW_AGENT), static=True)
    if layout.marks:
        marks = np.array([(c + 0.5, r + 0.5) for (r, c), _ in layout.marks], dtype=np.float32)
        rec.log("/maze/marks", rr.Points2D(marks, labels=[label for _, label in layout.marks],
                                           colors=[(250, 250, 250)], radii=[0.15], show_labels=True,
                                           draw_order=DRAW_ZONES), static=True)


def zone_boxes(geometries: list, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (mins, sizes) of a teacher's zones: one per square, row runs of the mask otherwise."""
    mins, sizes = [], []
    for g in geometries:
        if g["kind"] == "square":
            mins.append((g["col"], g["row"]))
            sizes.append((g["edge"], g["edge"]))
    if any(g["kind"] != "square" for g in geometries):
        rest = mask.copy()
        for g in geometries:
            if g["kind"] == "square":
                rest[g["row"]:g["row"] + g["edge"], g["col"]:g["col"] + g["edge"]] = False
        for r, row in enumerate(rest):
            padded = np.concatenate(([False], row, [False])).astype(np.int8)
            starts = np.flatnonzero(np.diff(padded) == 1)
            stops = np.flatnonzero(np.diff(padded) == -1)
            for a, b in zip(starts, stops):
                mins.append((a, r))
                sizes.append((b - a, 1))
    return np.array(mins, dtype=np.float32).reshape(-1, 2), np.array(sizes, dtype=np.float32).reshape(-1, 2)


def log_zones(rec, meta) -> None:
    import rerun as rr
    tt, layout, cfg = meta.teachers, meta.env.layout, meta.config
    for k in range(tt.n_teachers):
        # a zone is a set of states: drawn on the cells of its states (boxes of squares on a one-state-per-cell grid)
        geometries = tt.geometries[k] if layout.one_state_per_cell else []
        mins, sizes = zone_boxes(geometries, layout.cell_mask(tt.zone[k]))
        if not len(mins):
            continue
        phases = ", ".join(f"{p.behaviour} from episode {p.start_episode}" for p in cfg.teachers[k].schedule)
        label = f"{tt.names[k]} zone ({phases})"
        rec.log(f"/maze/zones/t{k}", rr.Boxes2D(mins=mins, sizes=sizes, colors=[teacher_color(k)], radii=[0.12],
                                                labels=[label] * len(mins), show_labels=False,
                                                draw_order=DRAW_ZONES), static=True)


def log_styles(rec, meta) -> None:
    """Static styling: heatmap formats and colormaps, agent classes, series names and colours."""
    import rerun as rr
    layout, names = meta.env.layout, meta.teachers.names
    rows, cols = layout.shape
    actions = list(meta.env.action_names)
    tile_rows, tile_cols = tile_grid(len(actions))
    fmt = rr.components.ImageFormat(width=cols, height=rows, color_model="L", channel_datatype=IMAGE_CHANNEL)
    fmt_h = rr.components.ImageFormat(width=tile_cols * cols, height=tile_rows * rows, color_model="L",
                                      channel_datatype=IMAGE_CHANNEL)
    # |H| <= 1 / (1 - gamma_teacher): the discounted sum of +-1 feedback.
    bound = 1.0 / max(1e-6, 1.0 - meta.config.agent.gamma_teacher)
    quadrant_mins = np.array([((a % tile_cols) * cols, (a // tile_cols) * rows) for a in range(len(actions))],
                             dtype=np.float32)
    fmt_rgb = rr.components.ImageFormat(width=cols, height=rows, color_model="RGB", channel_datatype="U8")
    for k, name in enumerate(names):
        rec.log(f"/maze/trust/t{k}", rr.Image.from_fields(format=fmt_rgb, draw_order=DRAW_HEATMAP), static=True)
        rec.log(f"/h/t{k}/values", rr.DepthImage.from_fields(format=fmt_h, colormap=rr.components.Colormap.CyanToYellow,
                                                             depth_range=[-bound, bound]), static=True)
        rec.log(f"/h/t{k}/quadrants", rr.Boxes2D(mins=quadrant_mins, sizes=[(cols, rows)] * len(actions),
                                                 labels=actions,
                                                 colors=[(200, 200, 200)], radii=[0.1], show_labels=True), static=True)
    rec.log("/maze/value", rr.DepthImage.from_fields(format=fmt, colormap="viridis", depth_range=[0.0, 1.0],
                                                     draw_order=DRAW_HEATMAP), static=True)
    classes = [rr.AnnotationInfo(id=0, label="actor", color=ACTOR_COLOR)]
    classes += [rr.AnnotationInfo(id=k + 1, label=name, color=teacher_color(k)) for k, name in enumerate(names)]
    rec.log("/maze/agent", rr.AnnotationContext(classes), static=True)
    rec.log("/maze/agent", rr.Points2D.from_fields(radii=[0.35], draw_order=DRAW_AGENT), static=True)
    rec.log("/maze/trajectory", rr.LineStrips2D.from_fields(colors=[(255, 80, 80)], radii=[0.1],
                                                            draw_order=DRAW_TRAJECTORY), static=True)
    # the run's sparsity group colour, as Compare and the report's Fig 4 draw it
    group = records.group_color(meta.config.teachers[0].sparsity) if meta.config.teachers else records.ACTOR_COLOR
    rec.log("/curves/episode_length/steps", rr.SeriesLines(names=["episode length"], colors=[records.rgb(group)]),
            static=True)
    rec.log("/curves/episode_length/log10", rr.SeriesLines(names=["log10 episode length"], colors=[(200, 60, 60)]),
            static=True)
    for k, name in enumerate(names):
        color = teacher_color(k)
        light = tuple(int(c + (255 - c) * 0.55) for c in color)
        rec.log(f"/curves/instructions/t{k}", rr.SeriesLines(names=[f"{name}: given", f"{name}: followed"],
                                                             colors=[light, color]), static=True)
        rec.log(f"/curves/feedback/t{k}", rr.SeriesLines(names=[f"{name}: +1", f"{name}: -1"],
                                                         colors=[color, light]), static=True)
        if meta.teachers.zone[k].any():
            rec.log(f"/curves/trust/t{k}", rr.SeriesLines(names=[f"{name}: in zone", f"{name}: out of zone"],
                                                          colors=[color, light]), static=True)
        else:
            rec.log(f"/curves/trust/t{k}", rr.SeriesLines(names=[f"{name}: everywhere"], colors=[light]), static=True)


# ----------------------------------------------------------------------------- columnar logging

def h_mosaic(h: np.ndarray, layout: StateLayout | int, weight: np.ndarray | None = None) -> np.ndarray:
    """(E, S, A) teacher values -> (E, tile_rows * rows, tile_cols * cols) images, one layout-shaped
    tile per action in action order, ``tile_grid(A)`` (the maze: top-left up, top-right right,
    bottom-left down, bottom-right left); a tile past the last action is 0. ``weight``: the states
    a shared cell's mean is taken over (``StateLayout.to_cells``)."""
    layout = as_layout(layout)
    h = np.asarray(h)
    cells = np.nan_to_num(layout.to_cells(np.moveaxis(h, 2, 1), weight))     # (E, A, rows, cols)
    return tile_mosaic(cells, layout)


def tile_mosaic(cells: np.ndarray, layout: StateLayout) -> np.ndarray:
    """(E, A, rows, cols) per-action cell images (any dtype) -> the (E, tile_rows * rows, tile_cols *
    cols) mosaic of ``h_mosaic``, zero past the last action: a permutation, so it commutes with an
    elementwise conversion (the recording converts to float16 first and moves half the bytes)."""
    e, n_a = cells.shape[:2]
    tile_rows, tile_cols = tile_grid(n_a)
    pad = np.zeros((e, tile_rows * tile_cols - n_a) + layout.shape, dtype=cells.dtype)
    tiles = np.concatenate([cells, pad], axis=1).reshape(e, tile_rows, tile_cols, *layout.shape)
    return np.ascontiguousarray(tiles.transpose(0, 1, 3, 2, 4)).reshape(
        e, tile_rows * layout.rows, tile_cols * layout.cols)


def half_no_nan(values: np.ndarray) -> np.ndarray:
    """float32 values as float16 bits (uint16), NaN as 0: ``to_float16(np.nan_to_num(values))``
    bit for bit (an infinity stays one either way)."""
    half = to_float16(np.asarray(values, dtype=np.float32)).view(np.uint16)
    return np.where((half & np.uint16(0x7FFF)) > np.uint16(0x7C00), np.uint16(0), half)


def h_mosaic_half(h: np.ndarray, layout: StateLayout) -> np.ndarray:
    """``h_mosaic`` of (E, S, A) float32 values on a one-state-per-cell layout as float16, bit for bit
    ``to_float16(h_mosaic(h, layout))``: converted first (half the bytes to move), NaN set to 0 in
    the float16 bits (``nan_to_num`` there), each action's tile written once into the mosaic."""
    half = half_no_nan(h)
    e, _, n_a = half.shape
    tile_rows, tile_cols = tile_grid(n_a)
    rows, cols = layout.shape
    out = np.zeros((e, tile_rows * rows, tile_cols * cols), np.uint16)
    cells = half.reshape(e, rows, cols, n_a)
    for a in range(n_a):
        r, c = divmod(a, tile_cols)
        out[:, r * rows:(r + 1) * rows, c * cols:(c + 1) * cols] = cells[..., a]
    return out.view(np.float16)


def trust_rgb(maps: np.ndarray, visited: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """(E, n, n) trust in [0, 1] -> (E, n, n, 3) uint8 on the dashboard's scale (records.TRUST_SCALE,
    red 0 to green 1); cells not visited by then UNVISITED_COLOR (their trust is the initial one),
    wall cells the wall colour."""
    # one colour channel at a time, grey and wall cells set before the rounding: the same float64
    # arithmetic per value as interpolating whole (N, 3) rows, without (N, 3) fancy indexing and
    # boolean row assignment (which took most of a recording's map time)
    pos = np.nan_to_num(np.asarray(maps, dtype=np.float64), nan=1.0)
    np.clip(pos, 0.0, 1.0, out=pos)
    pos *= len(TRUST_STOPS) - 1
    lo = np.minimum(np.floor(pos), len(TRUST_STOPS) - 2).astype(np.intp)
    frac = pos - lo
    rest = 1.0 - frac
    unvisited = ~np.broadcast_to(np.asarray(visited, dtype=bool), pos.shape)
    wall = np.broadcast_to(np.asarray(walls, dtype=bool), pos.shape)
    out = np.empty(pos.shape + (3,), dtype=np.uint8)
    for c, (grey, dark) in enumerate(zip(rgb(UNVISITED_COLOR), WALL_RGB)):
        value = np.take(TRUST_STOPS[:, c], lo) * rest
        value += np.take(TRUST_STOPS[:, c], lo + 1) * frac
        np.copyto(value, grey, where=unvisited)
        np.copyto(value, dark, where=wall)
        out[..., c] = np.rint(value)
    return out


def trust_rgb_frames(maps: np.ndarray, visited: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """``trust_rgb`` of E successive frames (E, rows, cols), equal to it value for value, computed only
    where a cell's trust or visited flag differs from the frame before (a few percent of the cells
    per episode) and carried forward elsewhere."""
    maps = np.asarray(maps)
    e = len(maps)
    if e < 2:
        return trust_rgb(maps, visited, walls)
    m = maps.reshape(e, -1)
    v = np.broadcast_to(np.asarray(visited, dtype=bool), maps.shape).reshape(e, -1)
    n = m.shape[1]
    changed = np.ones((e, n), dtype=bool)
    changed[1:] = (m[1:] != m[:-1]) | (v[1:] != v[:-1])   # NaN != NaN: computed again, as it should
    where = np.flatnonzero(changed)
    wall = np.broadcast_to(np.asarray(walls, dtype=bool).reshape(-1), (e, n)).reshape(-1)[where]
    colors = np.zeros((len(where), 4), dtype=np.uint8)
    colors[:, :3] = trust_rgb(m.reshape(-1)[where], v.reshape(-1)[where], wall)
    packed = np.zeros(e * n, dtype=np.uint32)   # RGB and a pad byte as one word: a 1-D gather
    packed[where] = colors.view(np.uint32).reshape(-1)
    # each cell's source: the latest frame at or before this one where it was computed
    source = np.where(changed, np.arange(e * n).reshape(e, n), 0)
    np.maximum.accumulate(source, axis=0, out=source)
    out = packed[source].view(np.uint8).reshape(maps.shape + (4,))
    return np.ascontiguousarray(out[..., :3])


def rgb_buffers(stack: np.ndarray):
    """E uint8 RGB images as Rerun's ImageBuffer column (the trust heatmap's colours), no copy."""
    import pyarrow as pa
    import rerun as rr
    flat = np.ascontiguousarray(stack, dtype=np.uint8).reshape(-1)
    per = flat.size // len(stack)
    offsets = pa.array(np.arange(0, flat.size + 1, per, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, pa.array(flat), type=rr.components.ImageBufferBatch._ARROW_DATATYPE)


def image_buffers(stack: np.ndarray):
    """E images (any shape, float32) as Rerun's float16 ImageBuffer column, one conversion, no other
    copy: ``DepthImage.columns(buffer=ndarray)`` copies each image twice on the way to Arrow."""
    return half_buffers(to_float16(np.asarray(stack, dtype=np.float32)))


def half_buffers(stack: np.ndarray):
    """E float16 images as Rerun's ImageBuffer column, no copy."""
    import pyarrow as pa
    import rerun as rr
    flat = np.ascontiguousarray(stack, dtype=np.float16).reshape(-1).view(np.uint8)
    per = flat.size // len(stack)
    offsets = pa.array(np.arange(0, flat.size + 1, per, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, pa.array(flat), type=rr.components.ImageBufferBatch._ARROW_DATATYPE)


def positions(points: np.ndarray):
    """(N, 2) float32 points as an Arrow fixed-size list array (the items of a line strip column)."""
    import pyarrow as pa
    import rerun as rr
    flat = pa.array(np.ascontiguousarray(points, dtype=np.float32).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, type=rr.components.Position2DBatch._ARROW_DATATYPE)


def line_strips(points: np.ndarray, lengths):
    """Consecutive runs of ``lengths`` points as Rerun's LineStrip2D column, built in Arrow: the SDK
    converts a list of strips one strip at a time (~0.1 ms each; a 60x60 maze has ~1,700 walls)."""
    import pyarrow as pa
    import rerun as rr
    offsets = np.concatenate(([0], np.cumsum(lengths, dtype=np.int64))).astype(np.int32)
    return pa.ListArray.from_arrays(pa.array(offsets), positions(points),
                                    type=rr.components.LineStrip2DBatch._ARROW_DATATYPE)


def log_episode_batch(rec, batch: list[dict], layout: StateLayout | int, zoned: list[bool]) -> None:
    """Maps and curves of a batch of episodes: one send_columns per entity (the Python cost of a
    call is paid per call, not per episode). Per-state tables are drawn on the layout's cells; a cell
    several states share shows the mean over its states visited by then (all of them before any is)."""
    import rerun as rr
    idx = [rr.TimeColumn("episode", sequence=[b["episode"] for b in batch]),
           rr.TimeColumn("step", sequence=[b["steps_total"] for b in batch])]

    def images(path: str, stack: np.ndarray) -> None:
        rec.send_columns(path, indexes=idx, columns=rr.DepthImage.columns(buffer=image_buffers(stack)))

    def half_images(path: str, stack: np.ndarray) -> None:
        rec.send_columns(path, indexes=idx, columns=rr.DepthImage.columns(buffer=half_buffers(stack)))

    def rgb_images(path: str, stack: np.ndarray) -> None:
        rec.send_columns(path, indexes=idx, columns=rr.Image.columns(buffer=rgb_buffers(stack)))

    def scalars(path: str, values: np.ndarray) -> None:
        rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)))

    layout = as_layout(layout)
    shared = not layout.one_state_per_cell
    weights = [b["visited"] if shared and b["visited"].any() else None for b in batch]

    def cells(values: np.ndarray, i: int) -> np.ndarray:
        return layout.to_cells(values, weights[i])

    if shared:
        images("/maze/value", np.nan_to_num(np.stack([cells(b["v"], i) for i, b in enumerate(batch)])))
    else:
        half_images("/maze/value", half_no_nan(np.stack([b["v"] for b in batch]).reshape(
            len(batch), *layout.shape)).view(np.float16))
    visited = np.stack([layout.cell_mask(b["visited"]) for b in batch])
    walls = layout.wall_cells()
    length = np.array([b["length"] for b in batch], dtype=np.float64)
    scalars("/curves/episode_length/steps", length)
    scalars("/curves/episode_length/log10", np.log10(np.maximum(length, 1)))
    for k, has_zone in enumerate(zoned):
        trust = np.stack([cells(b["trust"][k], i) for i, b in enumerate(batch)])
        rgb_images(f"/maze/trust/t{k}", trust_rgb_frames(trust, visited, walls))
        if shared:
            images(f"/h/t{k}/values", np.concatenate([h_mosaic(b["h"][k][None], layout, weights[i])
                                                      for i, b in enumerate(batch)]))
        else:
            half_images(f"/h/t{k}/values", h_mosaic_half(np.stack([b["h"][k] for b in batch]), layout))
        counters = np.stack([b["counters"][k] for b in batch])  # COUNTER_NAMES order
        scalars(f"/curves/instructions/t{k}", counters[:, [0, 1]])
        scalars(f"/curves/feedback/t{k}", counters[:, [3, 4]])
        trust = [[b["trust_in_zone"][k], b["trust_out_zone"][k]] if has_zone else [b["trust_out_zone"][k]]
                 for b in batch]
        scalars(f"/curves/trust/t{k}", np.array(trust, dtype=np.float64))


def log_agent(rec, episodes: list[EpisodeSteps], layout: StateLayout | int) -> None:
    """Agent positions on the step timeline, one row per step; class id = who chose the action."""
    import rerun as rr
    if not episodes:
        return
    states = np.concatenate([ep.states for ep in episodes])
    kept = np.array([ep.kept for ep in episodes], dtype=np.int64)
    before = np.concatenate(([0], np.cumsum(kept)[:-1]))
    # each kept step's global step: its episode's first step plus its position among the episode's kept steps
    first_steps = np.array([ep.first_step for ep in episodes], dtype=np.int64)
    steps = np.repeat(first_steps - before, kept) + np.arange(len(states), dtype=np.int64)
    classes = (np.concatenate([ep.chooser for ep in episodes]).astype(np.int16) + 1).astype(np.uint16)
    # positions as an (N, 2) array: Points2D.columns takes numpy's fast path (an Arrow array here
    # would be shape-probed by numpy, element by element)
    rec.send_columns("/maze/agent", indexes=[rr.TimeColumn("step", sequence=steps)],
                     columns=rr.Points2D.columns(positions=cell_centres(states, layout), class_ids=classes))


def log_trajectories(rec, episodes: list[EpisodeSteps], layout: StateLayout | int) -> None:
    """One line strip per episode: its states, then s' of its last step unless the episode was cut,
    without a point where the agent stayed put (a bump into a wall: 35-59 % of an Exp 3 run's
    steps), which draws the same line."""
    import rerun as rr
    if not episodes:
        return
    paths = np.concatenate([np.append(ep.states, ep.last_state) if ep.kept == ep.length else ep.states
                            for ep in episodes])
    lengths = np.array([ep.kept + (ep.kept == ep.length) for ep in episodes], dtype=np.int64)
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    moved = np.ones(len(paths), dtype=bool)
    moved[1:] = paths[1:] != paths[:-1]
    moved[starts] = True                       # every strip keeps its first point
    strips = line_strips(cell_centres(paths[moved], layout), np.add.reduceat(moved, starts))
    rec.send_columns("/maze/trajectory",
                     indexes=[rr.TimeColumn("episode", sequence=[ep.episode for ep in episodes]),
                              rr.TimeColumn("step", sequence=[ep.first_step for ep in episodes])],
                     columns=rr.LineStrips2D.columns(strips=strips).partition([1] * len(episodes)))


def log_notes(rec, text: str) -> None:
    import rerun as rr
    rec.log("/notes", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)


# ----------------------------------------------------------------------------- the sink

class RerunSink:
    """Writes ``recording.rrd`` into ``directory`` (recording id = run id).

    The engine's thread only copies (states and choosers per chunk, the tables per episode) and
    decides the step selections; a background thread makes every Rerun call.
    """

    def __init__(self, directory: str | Path | None = None, *, step_budget: int = 500_000,
                 agent_budget: int = 16_384, episodes_per_batch: int = 32, steps_per_block: int = 131_072,
                 application_id: str = "tirl", live_url: str | None = None) -> None:
        if step_budget < 0 or agent_budget < 0 or episodes_per_batch < 1 or steps_per_block < 1:
            raise StoreError("step_budget and agent_budget must be >= 0, episodes_per_batch and steps_per_block >= 1")
        self.directory = Path(directory) if directory is not None else None
        self.step_budget, self.agent_budget = step_budget, agent_budget
        self.episodes_per_batch, self.steps_per_block = episodes_per_batch, steps_per_block
        self.application_id, self.live_url = application_id, live_url   # live_url: also stream to a viewer
        self.summary: dict = {}
        self.rec = None
        self.background: BackgroundWriter | None = None

    def start(self, meta) -> None:
        if self.directory is None or not self.directory.is_dir():
            raise StoreError(f"RerunSink: directory {self.directory} does not exist")
        if getattr(meta.env, "layout", None) is None:
            raise StoreError(f"RerunSink: the recording draws the states' layout; {meta.config.env.id} has none "
                             "(--no-rerun)")
        self.meta, self.layout, self.n_teachers = meta, meta.env.layout, meta.n_teachers
        self.zoned = [bool(z.any()) for z in meta.teachers.zone]
        self._visited = np.zeros(meta.env.n_states, dtype=bool)   # states visited so far (trust map colours)
        self.path = self.directory / RECORDING
        self.trajectories = StepChannel(self.step_budget, self._send_trajectories)
        self.agent = StepChannel(self.agent_budget, self._send_agent)
        self._cap = 0   # the most steps of one episode a channel keeps (0: neither records steps)
        if self.step_budget or self.agent_budget:
            self._cap = max(self.trajectories.selection.episode_cap, self.agent.selection.episode_cap)
        self._episode_batch: list[dict] = []
        self._parts: list[tuple[np.ndarray, np.ndarray]] = []
        self._part_steps = 0
        self._first_step: int | None = None
        self._last_state = -1
        self.episodes_logged = 0
        self._sent_all, self.live_lost = False, None
        self.background = BackgroundWriter(f"rerun-{meta.run_id}", what="writing the Rerun recording")
        self.background.submit(self._open, meta)

    def _open(self, meta) -> None:
        import rerun as rr
        rec = rr.RecordingStream(self.application_id, recording_id=meta.run_id, send_properties=True)
        rec.set_log_time_enabled(False)   # static and styling logs are the only row-wise logs
        rec.set_log_tick_enabled(False)
        open_recording(rec, self.path, make_blueprint(meta), self.live_url)   # the file, and a live viewer
        rec.send_recording_name(meta.run_id)
        self.rec = rec
        log_config(rec, meta)
        log_maze(rec, meta)
        log_zones(rec, meta)
        log_styles(rec, meta)

    def chunk(self, columns: dict[str, np.ndarray]) -> None:
        n = len(columns["state"])
        if n == 0:
            return
        if self._first_step is None:
            self._first_step = int(columns["global_step"][0])
        self._last_state = int(columns["next_state"][n - 1])
        states, after = columns["state"], columns["next_state"]
        self._visited[states] = True
        # s' is the next row's state but where an episode ends (and at the chunk's last row): only those
        self._visited[after[np.flatnonzero(after[:-1] != states[1:])]] = True
        self._visited[after[n - 1]] = True
        take = min(n, self._cap - self._part_steps)
        if take > 0:  # copies: the runner's arrays are only valid during the call
            self._parts.append((columns["state"][:take].astype(np.int32), columns["chooser"][:take].copy()))
            self._part_steps += take

    def episode(self, summary) -> None:
        first = self._first_step if self._first_step is not None else summary.steps_total - summary.length
        if self._cap:
            ep = EpisodeSteps(summary.episode, first,
                              np.concatenate([p[0] for p in self._parts]) if self._parts else np.zeros(0, np.int32),
                              np.concatenate([p[1] for p in self._parts]) if self._parts else np.zeros(0, np.int8),
                              self._last_state, summary.length)
            for channel in (self.trajectories, self.agent):
                channel.add(cut(ep, channel.selection.episode_cap), self.steps_per_block, self.background.submit)
        self._parts, self._part_steps, self._first_step = [], 0, None
        # The summary's arrays are fresh per episode, but the protocol says copy what you keep.
        self._episode_batch.append({
            "episode": summary.episode, "steps_total": summary.steps_total, "length": summary.length,
            "counters": summary.counters.copy(), "trust_in_zone": np.array(summary.trust_in_zone, dtype=float),
            "trust_out_zone": np.array(summary.trust_out_zone, dtype=float), "trust": summary.trust.copy(),
            "h": summary.h.copy(), "v": summary.v.copy(), "visited": self._visited.copy()})
        if len(self._episode_batch) >= self.episodes_per_batch:
            self._send_episode_batch()

    def begin_end(self) -> None:
        """Queue what is still buffered; the background thread sends it while other writers close."""
        if self.background is None or self._sent_all:
            return
        self._send_episode_batch()
        for channel in (self.trajectories, self.agent):
            channel.finish(self.background.submit)
        self._sent_all = True

    def end(self, status: str, info: dict) -> None:
        if self.background is None:
            return
        rec = self.rec
        try:
            self.begin_end()
            self.background.submit(self._finish, self._notes(status, info))
        finally:
            try:
                self.background.close()
            finally:
                if self.rec is not None:  # the background thread failed before _finish closed the file
                    self.rec = None
                    finish(rec, self.path)
        traj, agent = self.trajectories.selection, self.agent.selection
        self.summary = {
            "file": RECORDING, "bytes": self.path.stat().st_size if self.path.exists() else None,
            "step_budget": self.step_budget, "agent_budget": self.agent_budget, "episodes": self.episodes_logged,
            "step_episodes": ranges_text(traj.kept_episodes()), "step_rows": traj.head_steps + traj.tail_steps,
            "agent_episodes": ranges_text(agent.kept_episodes()), "agent_rows": agent.head_steps + agent.tail_steps,
            "episodes_without_steps": len(traj.dropped) + (0 if self.step_budget else self.episodes_logged),
            "cut_episodes": ranges_text(traj.cut_kept()), "live": self.live_url, "live_lost": self.live_lost,
        }

    # ------------------------------------------------------------------ background thread
    def _finish(self, notes: str) -> None:
        rec = self.rec
        log_notes(rec, notes)
        self.rec = None
        # flush and close, never hanging on a dead file writer; a lost live viewer costs the stream only
        self.live_lost = finish(rec, self.path, self.live_url)

    def _send_trajectories(self, episodes: list[EpisodeSteps]) -> None:
        log_trajectories(self.rec, episodes, self.layout)

    def _send_agent(self, episodes: list[EpisodeSteps]) -> None:
        log_agent(self.rec, episodes, self.layout)

    def _send_episode_batch(self) -> None:
        if self._episode_batch:
            self.background.submit(lambda batch: log_episode_batch(self.rec, batch, self.layout, self.zoned),
                                   self._episode_batch)
            self.episodes_logged += len(self._episode_batch)
            self._episode_batch = []

    # ------------------------------------------------------------------ notes
    def _notes(self, status: str, info: dict) -> str:
        total = info.get("total_steps")
        lines = [f"# {self.meta.run_id}", "",
                 f"status: **{status}**" + (f" ({info['error']})" if info.get("error") else ""),
                 f"episodes: {self.episodes_logged}" + (f", steps: {total:,}" if isinstance(total, int) else ""), ""]
        channels = (("Trajectories", self.trajectories, "/maze/trajectory, one line strip per episode"),
                    ("Agent per step", self.agent, "/maze/agent, one point per step"))
        for title, channel, what in channels:
            sel, budget = channel.selection, channel.selection.budget
            kept = sel.head_steps + sel.tail_steps
            lines += [f"## {title}", ""]
            if not budget:
                lines.append(f"Off (budget 0): {what} is not recorded.")
            elif not sel.dropped and not sel.cut_kept():
                lines.append(f"Every step is recorded ({what}; {kept:,} steps, budget {budget:,}).")
            else:
                lines += [f"The run exceeds the recording budget of {budget:,} steps for {what}, so it is kept for "
                          "a selection of episodes: the first episodes while they fit in half the budget, then the "
                          "last episodes that fit in the rest. The Parquet steps table, when written, holds every "
                          "step.", "",
                          f"- episodes with step data: {ranges_text(sel.kept_episodes())} ({kept:,} steps)",
                          f"- episodes recorded up to their first {sel.episode_cap:,} steps only: "
                          f"{ranges_text(sel.cut_kept())}",
                          f"- episodes without step data: {ranges_text(sorted(sel.dropped))}"]
            lines.append("")
        lines += ["## Values", "",
                  "Maps (trust, V, H) are float16 images of the tables at the end of each episode, for every "
                  "episode; on the step timeline they appear at the step the next episode starts. Agent class id: "
                  "0 actor, k+1 teacher k chose the action."]
        return "\n".join(lines) + "\n"
