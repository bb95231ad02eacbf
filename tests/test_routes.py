"""Tests of momagen.tamp.routes on a hand-made room: a wall with two doors, one door in the
target's shadow. The shortest route goes through the shadow; with the hidden cost it takes the
other door, and the shortcut never costs more than the cells it skips."""

from __future__ import annotations

import numpy as np
import pytest

from momagen.tamp.routes import (
    SightGrid,
    densify,
    grid_route,
    hidden_length,
    route_cost,
    shortcut,
)

BOUNDS = ((0.0, 4.0), (0.0, 3.0))
CELL = 0.1
START, GOAL = np.array([0.5, 1.5]), np.array([3.5, 1.5])


def _free(xy: np.ndarray) -> np.ndarray:
    """A wall at x in [1.8, 2.2] with a near door (y in [1.2, 1.8]) and a far one (y in [2.5, 2.9])."""
    x, y = xy[:, 0], xy[:, 1]
    wall = (np.abs(x - 2.0) <= 0.2) & ~((np.abs(y - 1.5) <= 0.3) | (np.abs(y - 2.7) <= 0.2))
    return ~wall


def _seen(xy: np.ndarray) -> np.ndarray:
    """The target is hidden from a band around the near door (x in [1.0, 3.0], y < 2.2)."""
    x, y = xy[:, 0], xy[:, 1]
    return ~((x > 1.0) & (x < 3.0) & (y < 2.2))


@pytest.fixture(scope="module")
def grid() -> SightGrid:
    asked: list[int] = []

    def seen(xy):
        asked.append(len(xy))
        return _seen(xy)

    g = SightGrid(BOUNDS, CELL, _free, seen)
    assert not asked
    g.seen_at(np.array([[0.5, 0.5], [0.46, 0.47], [2.0, 0.5]]))  # one cell twice, one wall cell
    assert asked == [1], "a cell is evaluated when first needed (the wall cell is not free)"
    seen_cells = int(g.seen.sum())  # reading it evaluates every cell
    assert sum(asked) == int(g.free.sum()) > seen_cells, "visibility is asked once per free cell"
    return g


def test_grid_covers_the_room_with_free_and_seen_cells(grid):
    assert grid.free.shape == (40, 30)
    np.testing.assert_allclose(grid.origin, [0.05, 0.05])
    pts = np.array([[0.5, 0.5], [2.0, 0.5], [2.0, 1.5], [1.5, 1.0], [1.5, 2.8], [9.0, 9.0]])
    assert grid.seen_at(pts).tolist() == [True, False, False, False, True, False]  # wall, shadow, outside


def test_shortest_route_crosses_the_shadow_and_the_costed_route_avoids_it(grid):
    plain = grid_route(grid, START, GOAL, hidden_weight=0.0)
    costed = grid_route(grid, START, GOAL, hidden_weight=3.0)
    np.testing.assert_allclose(plain[0], START)
    np.testing.assert_allclose(costed[-1], GOAL)
    (l_plain, h_plain), (l_costed, h_costed) = hidden_length(plain, grid), hidden_length(costed, grid)
    assert l_plain == pytest.approx(3.0, abs=0.15) and h_plain > 1.5
    assert l_costed > l_plain + 1.0, "the route detours through the far door"
    assert h_costed < h_plain - 1.0
    assert route_cost(costed, grid, 3.0) < route_cost(plain, grid, 3.0)
    assert np.all(grid.free[tuple(grid.index(densify(costed, 0.02)).T)]), "the route stays on free cells"


def test_shortcut_keeps_the_cost_and_only_takes_allowed_segments(grid):
    route = grid_route(grid, START, GOAL, 3.0)
    ok = lambda a, b: bool(np.all(_free(densify(np.stack([a, b]), 0.02))))  # noqa: E731
    short = shortcut(route, grid, 3.0, ok)
    assert len(short) < len(route) / 4
    np.testing.assert_allclose(short[[0, -1]], route[[0, -1]])
    assert route_cost(short, grid, 3.0) <= route_cost(route, grid, 3.0) + 1e-9
    assert all(ok(a, b) for a, b in zip(short[:-1], short[1:]))
    never = shortcut(route, grid, 3.0, lambda a, b: False)
    np.testing.assert_array_equal(never, route)


def test_unreachable_goal_has_no_route(grid):
    assert grid_route(grid, START, np.array([2.0, 0.5]), 3.0) is None  # in the wall


def test_densify_spacing():
    pts = densify(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.35]]), 0.1)
    assert len(pts) == 1 + 10 + 4 and np.max(np.linalg.norm(np.diff(pts, axis=0), axis=1)) <= 0.1 + 1e-12
