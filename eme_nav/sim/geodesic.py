"""Geodesic distances to a goal on the navigable grid, for the goal-reaching tasks.

Habitat asks its NavMesh for the shortest path (``habitat_sim.PathFinder``, any angle on the
mesh's polygons). On a grid the 8-neighbour graph overestimates a straight line by up to 8 %
(the octile metric), which would bias habitat's episode rule (geodesic / Euclidean >= 1.1) and
SPL; the graph here adds the 8 knight moves (1, 2), crossing the two cells between, so a path's
length is within 2.8 % of the straight line (1 / cos 13.3°) in the open and the shortest path is exact on that
graph. The 8 base steps are those of the map's own graph (:func:`eme_nav.scene.navmap.build_navmap`),
so the graph connects exactly the map's components.

A goal is a set of goal cells on one storey (a PointGoal's cell, an ObjectGoal's view points);
its field is one multi-source Dijkstra over the storey, made when an episode starts and cached
by goal, so a step's distance to the goal is one lookup.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra

from eme_nav.errors import NavigationError
from eme_nav.scene.navmap import NavMap, Storey

# (row, col) offset of each undirected move, and the cells it crosses on the way (as offsets from its start)
_MOVES: tuple[tuple[tuple[int, int], tuple[tuple[int, int], ...]], ...] = (
    ((0, 1), ()),
    ((1, 0), ()),
    ((1, 1), ()),
    ((1, -1), ()),
    ((1, 2), ((0, 1), (1, 1))),
    ((2, 1), ((1, 0), (1, 1))),
    ((2, -1), ((1, 0), (1, -1))),
    ((1, -2), ((0, -1), (1, -1))),
)


def path_graph(storey: Storey, max_climb: float) -> csr_matrix:
    """The storey's 16-neighbour graph over flat cell indices, edge weights in metres: a move joins two
    navigable cells when every cell along it is navigable and consecutive heights differ by at most
    ``max_climb``."""
    nav, height = storey.navigable, storey.height
    h, w = nav.shape
    rows, cols = np.nonzero(nav)
    srcs, dsts, wgts = [], [], []
    for (di, dj), between in _MOVES:
        ok = _inside(rows + di, cols + dj, h, w)
        r, c = rows[ok], cols[ok]
        ok = nav[r + di, c + dj]
        chain = [(0, 0), *between, (di, dj)]
        for (ai, aj), (bi, bj) in zip(chain, chain[1:]):
            ok &= nav[r + bi, c + bj] & (np.abs(height[r + ai, c + aj] - height[r + bi, c + bj]) <= max_climb)
        r, c = r[ok], c[ok]
        srcs.append(r * w + c)
        dsts.append((r + di) * w + (c + dj))
        wgts.append(np.full(r.size, np.hypot(di, dj) * storey.cell_size))
    src, dst, wgt = np.concatenate(srcs), np.concatenate(dsts), np.concatenate(wgts)
    both = coo_matrix((np.concatenate([wgt, wgt]), (np.concatenate([src, dst]), np.concatenate([dst, src]))),
                      shape=(h * w, h * w))  # fmt: skip
    return both.tocsr()


def _inside(r: np.ndarray, c: np.ndarray, h: int, w: int) -> np.ndarray:
    return (r >= 0) & (r < h) & (c >= 0) & (c < w)


@dataclass(frozen=True)
class GoalField:
    """Geodesic metres from every cell of ``storey`` to the nearest goal cell (inf where no path leads),
    and each cell's next cell on a shortest path (-1 at the goal cells and where no path leads)."""

    storey: int
    goal_cells: np.ndarray  # (K, 2) rows and columns
    distance: np.ndarray  # (H, W) float64 metres
    next_cell: np.ndarray  # (H, W) int64 flat index of the next cell towards the goal

    def distance_at(self, navmap: NavMap, position: np.ndarray) -> float:
        """Metres to the goal from ``position`` (its cell's), inf from another storey or off the map."""
        try:
            storey = navmap.storey_of(position)
        except NavigationError:
            return float("inf")
        rc = navmap.world_to_cell(position)
        if storey != self.storey or not navmap.in_grid(rc):
            return float("inf")
        return float(self.distance[rc[0], rc[1]])

    def path(self, navmap: NavMap, position: np.ndarray) -> np.ndarray:
        """The cells of a shortest path from ``position``'s cell to the goal, both ends included; empty
        where no path leads."""
        if not np.isfinite(self.distance_at(navmap, position)):
            return np.zeros((0, 2), np.int64)
        w = self.distance.shape[1]
        rc = navmap.world_to_cell(position)
        flat, cells = int(rc[0] * w + rc[1]), []
        nxt = self.next_cell.ravel()
        while flat >= 0:
            cells.append(flat)
            flat = int(nxt[flat])
        return np.stack(np.divmod(np.array(cells), w), axis=1)


class Geodesics:
    """A world's geodesic fields: each storey's path graph built once, the goals' fields cached (the
    ``cache_size`` goals used last), so an episode set that repeats goals computes each once."""

    def __init__(self, navmap: NavMap, cache_size: int = 64):
        self.navmap = navmap
        self.cache_size = cache_size
        self._graphs: dict[int, csr_matrix] = {}
        self._fields: OrderedDict[tuple[int, bytes], GoalField] = OrderedDict()

    def graph(self, storey: int) -> csr_matrix:
        if storey not in self._graphs:
            self._graphs[storey] = path_graph(self.navmap.storeys[storey], self.navmap.config.max_climb)
        return self._graphs[storey]

    def to_cells(self, storey: int, cells: np.ndarray) -> GoalField:
        """The field of goal ``cells`` (``(K, 2)``, navigable cells of ``storey``)."""
        cells = np.unique(np.asarray(cells, np.int64).reshape(-1, 2), axis=0)
        s = self.navmap.storeys[storey]
        if cells.size == 0 or not (self.navmap.in_grid(cells).all() and s.navigable[cells[:, 0], cells[:, 1]].all()):
            raise NavigationError(f"a goal needs navigable cells of storey {storey}; got {cells.tolist()[:4]}")
        key = (storey, cells.tobytes())
        if key in self._fields:
            self._fields.move_to_end(key)
            return self._fields[key]
        h, w = self.navmap.shape
        sources = cells[:, 0] * w + cells[:, 1]
        # from the goals outwards; the graph holds both directions of every move (directed: no symmetrising copy
        # per search), so a cell's predecessor is its next cell towards them
        dist, pred, _ = dijkstra(self.graph(storey), directed=True, indices=sources, min_only=True,
                              return_predecessors=True)  # fmt: skip
        pred = np.where(pred < 0, -1, pred).astype(np.int64)
        field = GoalField(storey, cells, dist.reshape(h, w), pred.reshape(h, w))
        self._fields[key] = field
        if len(self._fields) > self.cache_size:
            self._fields.popitem(last=False)
        return field

    def to_point(self, goal: np.ndarray) -> GoalField:
        """The field of a point goal: a navigable position (a NavigationError says why it is not)."""
        storey, rc = self.navmap.locate(goal)
        return self.to_cells(storey, rc[None])

    def near_point(self, goal: np.ndarray, limit: float) -> GoalField:
        """The field of a point goal out to ``limit`` metres only (inf beyond, no next cells): exact within
        it, and a search of the cells within ``limit`` rather than the storey, for checking candidate
        starts against a distance range; not cached."""
        storey, rc = self.navmap.locate(goal)
        h, w = self.navmap.shape
        dist = dijkstra(self.graph(storey), directed=True, indices=int(rc[0] * w + rc[1]), limit=limit)
        return GoalField(storey, rc[None], dist.reshape(h, w), np.empty((0, 0), np.int64))

    def distance(self, a: np.ndarray, b: np.ndarray) -> float:
        """Shortest-path metres between two navigable positions; inf where no path leads."""
        return self.to_point(b).distance_at(self.navmap, a)
