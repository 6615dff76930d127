"""E3.avoids measured by hand: the route measures on the hand-built 6x6 ring maze (a route that goes
round the zone, one that crosses it), the permutation test and the argmin's bootstrap distribution,
and the control comparison (Exp 3 against Exp 1) on two small stores whose routes are chosen by hand."""

from __future__ import annotations

import math

import numpy as np
import polars as pl
import pytest

import tirl_logging
from report_support import GOAL, LONG, N, SHORT, START, ring_walls, route_policy, scripted_store, state, zone_mask
from tirl_core.env.maze import Maze
from tirl_report import metrics, stats
from tirl_report.claims import REPRODUCED, NOT_REPRODUCED, Context, claim_verdicts, exp3
from tirl_report.claims.common import MEASUREMENT_SCHEMA


def states(route) -> np.ndarray:
    return np.array([state(rc) for rc in route])


# ----------------------------------------------------------------------------- the route measures, by hand

def test_the_ring_maze_is_as_drawn():
    maze = Maze(ring_walls(), START, GOAL)
    assert maze.optimal_path() == SHORT
    assert maze.zone_report(zone_mask()) == {"path_cells": 3, "cells": 3, "optimal_length": 9, "avoiding_length": 11,
                                             "detour_cost": 2}


def test_zone_route_and_the_cells_before_it():
    route = metrics.zone_route(SHORT, zone_mask())
    assert sorted(zip(*np.nonzero(route))) == [(4, 0), (5, 0), (5, 1)]      # the wall cell (4, 1) is on no path
    assert metrics.cells_before_zone(SHORT, zone_mask()) == [(1, 0), (2, 0), (3, 0)]
    assert metrics.cells_before_zone(LONG, zone_mask()) == []


def test_a_route_that_crosses_the_zone_and_one_that_goes_round():
    zone = zone_mask()
    route = metrics.zone_route(SHORT, zone)
    # the short route: 10 distinct cells, 3 of them in the zone, every one of the zone's 3 path cells
    assert metrics.route_measures(states(SHORT), zone, route) == (pytest.approx(3 / 10), pytest.approx(1.0))
    # the long way round: 12 cells, none in the zone
    assert metrics.route_measures(states(LONG), zone, route) == (0.0, 0.0)
    # a trajectory that steps back once is measured on its distinct cells
    wander = states([(0, 0), (1, 0), (0, 0)] + SHORT[1:])
    assert metrics.route_measures(wander, zone, route) == (pytest.approx(3 / 10), pytest.approx(1.0))
    # half-way round then back down the zone side: (0,0)-(0,2) and back, then the short route
    mixed = states([(0, 0), (0, 1), (0, 2), (0, 1)] + SHORT)
    assert metrics.route_measures(mixed, zone, route) == (pytest.approx(3 / 12), pytest.approx(1.0))


def test_greedy_path_and_rollouts_of_a_route_policy():
    walls = ring_walls()
    pi = route_policy(LONG)
    assert metrics.greedy_path(pi.reshape(N, N, 4), walls, START, GOAL) == (LONG, True)
    maze = Maze(walls, START, GOAL)
    done = metrics.policy_rollouts(pi, maze.transitions(), maze.start_state, maze.goal_state, 5, N * N,
                                   np.random.default_rng(0))
    assert len(done) == 5
    for visited, moves in done:
        assert sorted(visited.tolist()) == sorted(states(LONG).tolist()) and moves == 11
    stuck = np.zeros((N * N, 4), dtype=np.float32)
    stuck[:, 0] = 1.0                                     # always up: the start cell never moves
    assert metrics.policy_rollouts(stuck, maze.transitions(), maze.start_state, maze.goal_state, 3, 50,
                                   np.random.default_rng(0)) == []


def test_the_last_success_streak():
    assert metrics.last_streak_start(np.array([True, False, True, True])) == 2
    assert metrics.last_streak_start(np.array([True, True])) == 0
    assert metrics.last_streak_start(np.array([True, False])) is None


def test_route_rows_and_zone_facts_of_a_run_end():
    zone = zone_mask()
    v = np.full((N, N), 0.1)
    v[1:4, 0] = 0.2
    v[zone] = 0.05
    trust = np.where(zone, 0.2, 0.9)
    end = metrics.RunEnd("r", {metrics.GREEDY: [(states(SHORT), 9)], metrics.LAST_EPISODE: [],
                               metrics.STREAK: [(states(SHORT), 9), (states(LONG), 11)],
                               metrics.ROLLOUT: [(states(LONG), 11)]},
                         {metrics.GREEDY: 1, metrics.LAST_EPISODE: 1, metrics.STREAK: 2, metrics.ROLLOUT: 4},
                         SHORT, True, v, trust, SHORT)
    rows = {r["source"]: r for r in metrics.route_rows(end, zone)}
    assert rows[metrics.GREEDY] == {"run_id": "r", "source": metrics.GREEDY, "routes": 1, "reached": 1.0,
                                    "zone_share": pytest.approx(0.3), "zone_route_share": 1.0, "moves": 9.0}
    assert rows[metrics.LAST_EPISODE]["reached"] == 0.0 and math.isnan(rows[metrics.LAST_EPISODE]["zone_share"])
    assert rows[metrics.STREAK]["zone_share"] == pytest.approx(0.15) and rows[metrics.STREAK]["moves"] == 10.0
    assert rows[metrics.STREAK]["zone_route_share"] == pytest.approx(0.5)
    assert rows[metrics.ROLLOUT]["reached"] == 0.25 and rows[metrics.ROLLOUT]["zone_share"] == 0.0
    facts = metrics.zone_facts(end, zone)
    assert facts["v_zone_route"] == pytest.approx(0.05) and facts["v_before_zone"] == pytest.approx(0.2)
    # the greedy route's 10 cells: 3 inside the zone at trust 0.2, 7 outside at 0.9
    assert facts["trust_route_in"] == pytest.approx(0.2) and facts["trust_route_out"] == pytest.approx(0.9)


# ----------------------------------------------------------------------------- statistics

def test_permutation_p_by_hand():
    # 3 against 3, perfectly separated: the observed labelling is 1 of C(6, 3) = 20
    assert stats.permutation_p([0, 0, 0], [1, 1, 1], stats.LESS) == pytest.approx(1 / 20)
    assert stats.permutation_p([0, 0, 0], [1, 1, 1], stats.GREATER) == 1.0
    # a = {1, 2}, b = {3, 4}: the 6 labellings give differences -2, -1, 0, 0, 1, 2
    assert stats.permutation_p([1, 2], [3, 4], stats.LESS) == pytest.approx(1 / 6)
    assert stats.permutation_p([3, 4], [1, 2], stats.GREATER) == pytest.approx(1 / 6)
    assert stats.permutation_p([1, 1], [1, 1], stats.LESS) == 1.0                       # ties count as extreme
    # 10 against 10 (184,756 labellings): N_PERM random ones, seeded, counted with the observed one
    a, b = np.arange(10.0), np.arange(10.0) + 5
    p = stats.permutation_p(a, b, stats.LESS)
    assert p == stats.permutation_p(a, b, stats.LESS) and 1 / (stats.N_PERM + 1) <= p < 0.01
    assert math.isnan(stats.permutation_p([], [1.0]))


def test_argmin_distribution_shares_ties():
    assert stats.argmin_distribution({0: [5.0, 5.0], 1: [1.0, 1.0], 2: [3.0, 3.0]}) == {0: 0.0, 1: 1.0, 2: 0.0}
    assert stats.argmin_distribution({0: [1.0, 1.0], 1: [1.0, 1.0]}) == {0: 0.5, 1: 0.5}
    dist = stats.argmin_distribution({0: [1.0, 3.0], 1: [2.0, 2.0]})
    assert sum(dist.values()) == pytest.approx(1.0) and 0 < dist[0] < 1


def test_the_optimum_is_decided_in_episodes():
    """Fewest total steps at 0.4, fewest episodes at 0.6: the test row is about episodes."""
    rows = []
    for s, eps, steps in ((0.0, 200, 9e6), (0.2, 130, 2e5), (0.4, 112, 1.0e5), (0.6, 101, 1.9e5),
                          (0.8, 104, 3.7e5), (1.0, 120, 1.1e6)):
        rows += [{"sparsity": s, "converged": True, "n_episodes": eps + d, "total_steps": steps + 100 * d}
                 for d in (-1, 0, 1)]
    out = exp3.optimum("E3.optimum", None, "paper", pl.DataFrame(rows))
    tests = [r for r in out if r["test"]]
    assert tests[0]["value"] == 0.6 and tests[0]["passes"] and "episodes" in tests[0]["quantity"]
    assert all(r["passes"] for r in tests)
    steps = [r for r in out if r["test"] is None and r["quantity"].startswith("sparsity with the fewest mean total")]
    assert steps[0]["value"] == 0.4 and "0.4: 1.00" in steps[0]["quantity"]


# ----------------------------------------------------------------------------- against the control, two stores

@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    base = tmp_path_factory.mktemp("avoid")
    return {name: Context(tirl_logging.open_store(scripted_store(base / name / "runs", route)))
            for name, route in (("round", LONG), ("across", SHORT))}


def measured(ctx, measure, claim="E3.avoids") -> pl.DataFrame:
    m = ctx.metrics.filter((pl.col("experiment") == "exp3") & (pl.col("variant") == "paper"))
    return pl.DataFrame(measure(claim, ctx, "paper", m), schema=MEASUREMENT_SCHEMA)


def one(frame: pl.DataFrame, start: str) -> dict:
    hits = frame.filter(pl.col("quantity").str.starts_with(start))
    assert hits.height == 1, (start, hits["quantity"].to_list())
    return hits.row(0, named=True)


def test_a_route_round_the_zone_avoids_it_against_the_control(stores):
    rows = measured(stores["round"], exp3.avoids)
    assert claim_verdicts(rows)["verdict"].to_list() == [REPRODUCED]
    for source in exp3.DECIDING_SOURCES:
        share = one(rows, f"{source}: zone share")          # 0 of 12 cells against 3 of 10
        assert (share["value"], share["lo"], share["hi"]) == pytest.approx((-0.3, -0.3, -0.3))
        assert "p = 0.05" in share["quantity"] and share["passes"]
        visited = one(rows, f"{source}: share of the zone's optimal-path cells")
        assert visited["value"] == 0.0 and visited["passes"]
    moves = one(rows, f"{metrics.GREEDY}: moves to the goal")
    assert moves["value"] == pytest.approx(2.0) and moves["passes"] and moves["n"] == 6
    assert one(rows, f"{metrics.GREEDY}: moves minus the shortest route avoiding")["value"] == 0.0
    v = one(rows, "critic V on the zone's optimal-path cells")         # maps are stored at reduced precision
    assert v["value"] == pytest.approx(0.05 - 0.4, abs=1e-3) and v["test"] is None
    assert one(rows, "critic V, Exp 3:")["value"] == pytest.approx(0.05 - 0.2, abs=1e-3)
    assert one(rows, "critic V, Exp 1 `paper`:")["value"] == pytest.approx(0.4 - 0.2, abs=1e-3)
    strict = measured(stores["round"], exp3.avoids_strict, "E3.avoids-strict")
    assert claim_verdicts(strict)["verdict"].to_list() == [REPRODUCED]       # 0 < half of 0.3


def test_a_route_across_the_zone_does_not_avoid_it(stores):
    rows = measured(stores["across"], exp3.avoids)
    assert claim_verdicts(rows)["verdict"].to_list() == [NOT_REPRODUCED]
    share = one(rows, f"{metrics.GREEDY}: zone share")
    assert (share["value"], share["hi"]) == (0.0, 0.0) and not share["passes"]
    assert one(rows, f"{metrics.GREEDY}: share of the zone's optimal-path cells")["value"] == pytest.approx(1.0)
    strict = measured(stores["across"], exp3.avoids_strict, "E3.avoids-strict")
    assert claim_verdicts(strict)["verdict"].to_list() == [NOT_REPRODUCED]


def test_final_trust_on_the_route_beside_the_control(stores):
    ctx = stores["across"]
    ids = ctx.metrics.filter(pl.col("experiment") == "exp3")["run_id"].to_list()
    trust = exp3.route_trust(ctx, "paper", 0.6, ids).sort("who", "run_id")
    assert trust["who"].to_list() == ["Exp 1 `paper`"] * 3 + ["Exp 3"] * 3
    assert trust["trust_route_in"].to_list() == pytest.approx([0.9] * 3 + [0.2] * 3, abs=1e-3)
    assert trust["trust_route_out"].to_list() == pytest.approx([0.9] * 6, abs=1e-3)
    # the long way round never enters the zone: no trust inside it to show
    ctx = stores["round"]
    ids = ctx.metrics.filter(pl.col("experiment") == "exp3")["run_id"].to_list()
    assert exp3.route_trust(ctx, "paper", 0.6, ids).filter(pl.col("who") == "Exp 3")["trust_route_in"].null_count() == 3


def test_runs_on_different_mazes_are_never_measured_on_one_zone():
    """A store holding Exp 3 on two mazes (a reproduction at another size beside the grid's runs):
    each run's routes are measured on its own maze's zone, largest group first."""
    def doc(n, zone_cell):
        zone = np.zeros((n, n), bool)
        zone[zone_cell] = True
        return {"walls": np.zeros((n, n), bool), "east": np.zeros((n, n), bool), "south": np.zeros((n, n), bool),
                "start": (0, 0), "goal": (n - 1, n - 1), "teachers": [{"zone_mask": zone.tolist()}]}

    docs = {"a": doc(12, (11, 11)), "b": doc(10, (3, 3)), "c": doc(12, (11, 11)), "d": doc(12, (5, 5)),
            "e": {**doc(12, (1, 1)), "teachers": []}}

    class Store:
        mazes = staticmethod(docs.__getitem__)

    groups = exp3.maze_groups(Store, ["a", "b", "c", "d", "e"])
    assert [ids for _, _, ids in groups] == [["a", "c"], ["b"], ["d"]]      # "e" has no zone: left out
    assert [zone.shape for _, zone, _ in groups] == [(12, 12), (10, 10), (12, 12)]
    assert exp3.maze_label(groups[1][0], groups) == "; 10x10 maze, start (0, 0), goal (9, 9)"
    assert exp3.maze_label(groups[0][0], groups[:1]) == ""
