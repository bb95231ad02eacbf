"""Soft visibility of the base path: a route that keeps the target in sight while driving.

The torso's gaze (:mod:`~momagen.tamp.visibility`) turns the eyes to the target, but it cannot see
through the clutter: the shortest base path can run for metres through the shadow that a box on
the table casts over the floor. Here the room is a grid of cells (the base free or not there, the
target in sight or not from the eyes' height there), a route is the cheapest path over the free
cells, where a metre costs one plus ``hidden_weight`` where the target is hidden, and the route is
shortcut wherever a straight segment costs no more than the cells it skips. The planned path is
kept unless the route costs less.

The grid search is networkx's A* (its heuristic, the straight distance, never overestimates a
cost of at least one per metre); OMPL's optimising planners take a state cost too, but they give
a different, unrepeatable answer for each time budget, and a grid of 10 cm cells is exact enough
for a cost that only asks where the shadows are.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import networkx as nx
import numpy as np

XY = np.ndarray  # (N, 2) floor points, m


class SightGrid:
    """Cells of ``cell_m`` over the room ``bounds_xy`` ((xmin, xmax), (ymin, ymax)), the corner cell
    centred on ``origin``; per cell ``free`` (the base fits there: ``free_fn``) and ``seen`` (the
    target is in sight from the eyes above it: ``seen_fn``, asked only for free cells). Both
    functions take (N, 2) cell centres and return (N,) bool.

    A cell is evaluated when it is first needed, so checking a drive that never loses sight of the
    target costs only the cells along it; reading ``free`` or ``seen`` evaluates every cell.
    """

    def __init__(self, bounds_xy: tuple[tuple[float, float], tuple[float, float]], cell_m: float,
                 free_fn: Callable[[XY], np.ndarray], seen_fn: Callable[[XY], np.ndarray]) -> None:
        if cell_m <= 0:
            raise ValueError(f"cell_m must be > 0, got {cell_m}")
        lo = np.array([bounds_xy[0][0], bounds_xy[1][0]], float) + cell_m / 2
        hi = np.array([bounds_xy[0][1], bounds_xy[1][1]], float) - cell_m / 2
        self.origin, self.cell_m = lo, float(cell_m)
        self.shape = tuple(int(n) for n in np.maximum(1, np.floor((hi - lo) / cell_m).astype(int) + 1))
        self._free_fn, self._seen_fn = free_fn, seen_fn
        self._free, self._seen, self._known = (np.zeros(self.shape, bool) for _ in range(3))

    def _evaluate(self, ij: np.ndarray) -> None:
        ij = np.unique(np.asarray(ij, int).reshape(-1, 2), axis=0)
        ij = ij[~self._known[ij[:, 0], ij[:, 1]]]
        if not len(ij):
            return
        xy = self.centres(ij)
        free = np.asarray(self._free_fn(xy), bool)
        seen = np.zeros(len(ij), bool)
        if free.any():
            seen[free] = np.asarray(self._seen_fn(xy[free]), bool)
        self._free[ij[:, 0], ij[:, 1]], self._seen[ij[:, 0], ij[:, 1]] = free, seen
        self._known[ij[:, 0], ij[:, 1]] = True

    def _all(self) -> None:
        self._evaluate(np.argwhere(~self._known))

    @property
    def free(self) -> np.ndarray:
        """(nx, ny) bool, every cell evaluated."""
        self._all()
        return self._free

    @property
    def seen(self) -> np.ndarray:
        """(nx, ny) bool (False where not free), every cell evaluated."""
        self._all()
        return self._seen

    def centres(self, ij: np.ndarray) -> XY:
        return self.origin + np.asarray(ij, float) * self.cell_m

    def index(self, xy: XY) -> np.ndarray:
        """(N, 2) int: the nearest cell of each point (clipped into the grid)."""
        ij = np.rint((np.asarray(xy, float).reshape(-1, 2) - self.origin) / self.cell_m).astype(int)
        return np.clip(ij, 0, np.array(self.shape) - 1)

    def seen_at(self, xy: XY) -> np.ndarray:
        """(N,) bool: the target is in sight from the nearest free cell of each point (not from a
        cell the base cannot reach, nor from outside the grid)."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        ij = self.index(xy)
        self._evaluate(ij)
        inside = np.all(np.abs(self.centres(ij) - xy) <= self.cell_m, axis=1)
        return inside & self._free[ij[:, 0], ij[:, 1]] & self._seen[ij[:, 0], ij[:, 1]]


def densify(path_xy: XY, step_m: float) -> XY:
    """``path_xy`` with points added so that consecutive points are at most ``step_m`` apart."""
    path_xy = np.asarray(path_xy, float).reshape(-1, 2)
    out = [path_xy[:1]]
    for a, b in zip(path_xy[:-1], path_xy[1:]):
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / step_m))
        out.append(a + np.outer(np.arange(1, n + 1) / n, b - a))
    return np.concatenate(out)


def hidden_length(path_xy: XY, grid: SightGrid) -> tuple[float, float]:
    """(length, length with the target hidden) of the polyline ``path_xy``, in m, sampled at
    quarter cells (a segment is hidden in proportion to its hidden end points)."""
    dense = densify(path_xy, grid.cell_m / 4)
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    hidden = ~grid.seen_at(dense)
    return float(seg.sum()), float((seg * 0.5 * (hidden[:-1].astype(float) + hidden[1:])).sum())


def route_cost(path_xy: XY, grid: SightGrid, hidden_weight: float) -> float:
    length, hidden = hidden_length(path_xy, grid)
    return length + hidden_weight * hidden


def _graph(grid: SightGrid, hidden_weight: float) -> nx.Graph:
    """The free cells, 8-connected; an edge costs its length times the mean of its two cells' costs
    (one per m, plus ``hidden_weight`` where the target is hidden)."""
    cost = 1.0 + hidden_weight * (~grid.seen).astype(float)
    graph = nx.Graph()
    free = np.argwhere(grid.free)
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        b = free + (di, dj)
        ok = np.all((b >= 0) & (b < grid.free.shape), axis=1)
        a, b = free[ok], b[ok]
        # Both cells free, and for a diagonal both cells beside it too (no cutting a wall's corner).
        keep = grid.free[b[:, 0], b[:, 1]] & grid.free[a[:, 0] + di, a[:, 1]] & grid.free[a[:, 0], a[:, 1] + dj]
        a, b = a[keep], b[keep]
        w = math.hypot(di, dj) * grid.cell_m * 0.5 * (cost[a[:, 0], a[:, 1]] + cost[b[:, 0], b[:, 1]])
        graph.add_weighted_edges_from(zip(map(tuple, a.tolist()), map(tuple, b.tolist()), w.tolist()))
    return graph


def _cell(grid: SightGrid, xy: np.ndarray) -> tuple[int, int] | None:
    i, j = grid.index(xy)[0]
    return (int(i), int(j)) if grid.free[i, j] else None


def grid_route(grid: SightGrid, start_xy: np.ndarray, goal_xy: np.ndarray, hidden_weight: float) -> XY | None:
    """The cheapest 8-connected path over free cells from the cell nearest ``start_xy`` to the one
    nearest ``goal_xy``, as (K, 2) points from ``start_xy`` to ``goal_xy``; None if they are not
    connected (or either nearest cell is not free)."""
    source, target = _cell(grid, start_xy), _cell(grid, goal_xy)
    if source is None or target is None:
        return None
    if source == target:
        return np.stack([start_xy, goal_xy]).astype(float)
    graph = _graph(grid, hidden_weight)
    if source not in graph or target not in graph:
        return None
    try:
        nodes = nx.astar_path(graph, source, target, lambda u, v: math.dist(u, v) * grid.cell_m, weight="weight")
    except nx.NetworkXNoPath:
        return None
    return np.vstack([start_xy, grid.centres(np.array(nodes))[1:-1], goal_xy]).astype(float)


def shortcut(route_xy: XY, grid: SightGrid, hidden_weight: float, segment_ok: Callable[[np.ndarray, np.ndarray], bool]) -> XY:
    """Greedy shortcutting of ``route_xy``: from each kept point, jump to the furthest later point
    whose straight segment costs no more than the route between them and is ``segment_ok``."""
    route_xy = np.asarray(route_xy, float)
    # The cost of a polyline is the sum of its segments' costs: the route's, once, cumulated.
    along = np.concatenate([[0.0], np.cumsum([route_cost(route_xy[s:s + 2], grid, hidden_weight)
                                              for s in range(len(route_xy) - 1)])])
    keep, k = [0], 0
    while k < len(route_xy) - 1:
        nxt = k + 1
        for j in range(len(route_xy) - 1, k + 1, -1):
            if (route_cost(route_xy[[k, j]], grid, hidden_weight) <= along[j] - along[k] + 1e-9
                    and segment_ok(route_xy[k], route_xy[j])):
                nxt = j
                break
        keep.append(nxt)
        k = nxt
    return route_xy[keep]
