"""The recording is worth watching (issue 13): read back from a real .rrd, the trust heatmap is on the
dashboard's red-yellow-green scale with the unvisited cells grey, the raw episode length and its
log10 have their own axes, and the default blueprint gives the maze most of the space."""

from __future__ import annotations

import numpy as np
import rerun.chunk as rc
from rerun.blueprint.components import PanelState

import tirl_logging
from tirl_core.spec.records import TRUST_SCALE, UNVISITED_COLOR, rgb
from tirl_logging.rerun_sink import trust_rgb


def _reader(small_store):
    store = tirl_logging.open_store(small_store.root)
    rid = next(r for r in small_store.by_preset["exp2"] if "-sp0.6-s0-" in r)
    return rc.RrdReader(store.recording_path(rid)), small_store.memory[rid]


def test_trust_heatmap_uses_the_dashboard_scale_and_greys_unvisited_cells(small_store):
    reader, memory = _reader(small_store)
    n = memory.meta.env.maze.size
    images = []
    for chunk in reader.stream().to_chunks():
        if chunk.entity_path == "/maze/trust/t0":
            batch = chunk.to_record_batch()
            if "Image:buffer" in batch.schema.names:
                for row in range(batch.num_rows):
                    buf = batch.column("Image:buffer")[row].as_py()
                    if buf:
                        images.append((batch.column("episode")[row].as_py(),
                                       np.array(buf[0], dtype=np.uint8).reshape(n, n, 3)))
    images.sort(key=lambda e: e[0])
    assert len(images) == len(memory.episodes), "one RGB trust image per episode"
    grey = np.array(rgb(UNVISITED_COLOR))
    first, last = images[0][1], images[-1][1]
    unvisited_first = int((first == grey).all(axis=2).sum())
    unvisited_last = int((last == grey).all(axis=2).sum())
    assert 0 < unvisited_last < unvisited_first < n * n     # the agent explores; never-visited cells stay grey
    # every other pixel is a colour of the scale: the stored map coloured the dashboard's way
    maps = np.stack([m for m in memory.episodes[-1].trust[0:1]]).reshape(1, n, n)
    visited = ~(last == grey).all(axis=2)
    expected = trust_rgb(maps, visited[None], memory.meta.env.maze.walls)[0]
    assert np.abs(expected.astype(int) - last.astype(int)).max() <= 1
    ends = {rgb(TRUST_SCALE[0]), rgb(TRUST_SCALE[-1])}
    assert not ends & {tuple(grey)}                         # grey is not an end of the scale


def test_blueprint_gives_the_maze_the_space_and_log10_its_own_axis(small_store):
    reader, _ = _reader(small_store)
    shares, panels, views = [], {}, {}
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        row = {name: batch.column(name)[0].as_py() for name in batch.schema.names}
        if "ContainerBlueprint:col_shares" in row:
            shares.append(("col", row["ContainerBlueprint:col_shares"]))
        if "ContainerBlueprint:row_shares" in row:
            shares.append(("row", row["ContainerBlueprint:row_shares"]))
        for key in ("PanelBlueprint:state", "TimePanelBlueprint:state"):
            if key in row:
                panels[chunk.entity_path] = row[key]
        if "ViewBlueprint:display_name" in row:
            views[row["ViewBlueprint:display_name"][0]] = chunk.entity_path
    assert ("col", [7.0, 3.0]) in shares and ("row", [4.0, 1.0]) in shares
    assert {"/blueprint_panel", "/selection_panel", "/time_panel"} <= set(panels)
    collapsed = [int(PanelState.Collapsed.value)]   # the side panels folded, the views get the page
    assert all(v == collapsed for v in panels.values()), panels
    assert "episode length" in views and "log10 episode length" in views
