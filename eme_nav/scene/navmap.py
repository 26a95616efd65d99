"""The navigable map: a 2.5D height grid per storey, built by casting rays through the mesh.

Habitat builds a Recast NavMesh; we build its grid equivalent with the shared Embree caster
(no voxeliser needed): vertical rays list every surface over each cell, a surface is floor
when it faces up within ``max_slope`` and has ``agent_height`` of free space above it, short
horizontal rays along cell edges catch thin walls that vertical rays miss, and the free cells
are eroded by the agent radius. Storeys are height bands; within a storey, cells connect
when their heights differ by at most ``max_climb`` (steps). Facing up with head-room does not
make a surface floor (bed and table tops, the tops of ceilings and roofs pass that test too):
being reachable from the floor by such steps does, as Recast's ``walkableClimb`` (habitat-sim's
``NavMeshSettings.agent_max_climb``) decides which ledges an agent can step over
(https://aihabitat.org/docs/habitat-sim/habitat_sim.nav.NavMeshSettings.html).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from eme_nav.errors import ConfigError, NavigationError
from eme_nav.scene.accel import RayCaster

_DEDUPE_M = 1e-3  # hits closer than this along a ray are one surface (shared triangle edges)
_CHUNK_RAYS = 1 << 19
# 8-neighbourhood as 4 forward offsets (each undirected edge once) and their lengths in cells.
_OFFSETS = ((0, 1), (1, 0), (1, 1), (1, -1))
_STEP_LEN = (1.0, 1.0, np.sqrt(2.0), np.sqrt(2.0))


@dataclass(frozen=True)
class NavConfig:
    """Agent body and grid resolution; the defaults are habitat-sim's ``NavMeshSettings.setDefaults()``
    (cell 0.05 m, agent 1.5 m tall with a 0.1 m radius, climb 0.2 m, slope 45°; src/esp/nav/PathFinder.h
    in https://github.com/facebookresearch/habitat-sim)."""

    cell_size: float = 0.05
    agent_height: float = 1.5
    agent_radius: float = 0.1
    max_climb: float = 0.2
    max_slope_deg: float = 45.0
    min_storey_area: float = 1.0  # m²: smaller floor bands are furniture or clutter, not storeys

    def __post_init__(self) -> None:
        checks = {
            "cell_size": self.cell_size > 0,
            "agent_height": self.agent_height > 0,
            "agent_radius": self.agent_radius >= 0,
            "max_climb": 0 <= self.max_climb < self.agent_height,
            "max_slope_deg": 0 <= self.max_slope_deg < 90,
            "min_storey_area": self.min_storey_area >= 0,
        }
        for name, ok in checks.items():
            if not ok or not np.isfinite(getattr(self, name)):
                raise ConfigError(
                    f"NavConfig.{name}={getattr(self, name)!r} is out of range: need cell_size > 0, "
                    "agent_height > 0, agent_radius >= 0, 0 <= max_climb < agent_height, "
                    "0 <= max_slope_deg < 90, min_storey_area >= 0"
                )

    @property
    def probe_heights(self) -> np.ndarray:
        """Heights above the floor where horizontal rays look for walls: the head-room band above a step."""
        lo = min(self.max_climb + 0.1, 0.5 * self.agent_height)
        hi = max(self.agent_height - 0.1, lo)
        return np.linspace(lo, hi, 4)


@dataclass
class Storey:
    """One floor level of the map; all grids are ``(H, W)`` and share the map's cell indexing."""

    index: int
    floor_height: float  # median height of the storey's navigable cells, metres
    height: np.ndarray  # float32 floor height per cell, NaN where this storey has no floor
    navigable: np.ndarray  # bool: the agent's centre may stand here
    component: np.ndarray  # int32 label of navigable cells (0 = largest), -1 elsewhere
    band: tuple[float, float]  # [lo, hi) of base heights z that belong to this storey
    cell_size: float
    graph: csr_matrix = field(repr=False)  # step graph over flat cell indices, edge weights in metres

    @property
    def area_m2(self) -> float:
        return float(self.navigable.sum()) * self.cell_size**2

    @property
    def component_areas_m2(self) -> np.ndarray:
        """Area of each component, indexed by label (sorted largest first)."""
        return np.bincount(self.component[self.component >= 0]).astype(np.float64) * self.cell_size**2

    @property
    def largest_component_area_m2(self) -> float:
        areas = self.component_areas_m2
        return float(areas[0]) if areas.size else 0.0

    @cached_property
    def island_radii(self) -> np.ndarray:
        """Each component's radius (metres from its centre to its farthest cell, habitat-sim's
        ``PathFinder.island_radius``), indexed by label; found once, as an episode draw checks it each time."""
        rows, cols = np.nonzero(self.component >= 0)
        label = self.component[rows, cols]
        xy = np.stack([cols, rows], axis=1) * self.cell_size
        count = np.bincount(label)
        centre = np.stack([np.bincount(label, xy[:, k]) for k in (0, 1)], axis=1) / np.maximum(count, 1)[:, None]
        radii = np.zeros(count.size)
        np.maximum.at(radii, label, np.sqrt(((xy - centre[label]) ** 2).sum(1)))
        return radii


@dataclass
class NavMap:
    """Per-storey navigable grids over one ``(H, W)`` lattice in the world's x-y plane.

    Cell ``(row i, col j)`` has its centre at ``x = origin[0] + (j + 0.5) * cell``,
    ``y = origin[1] + (i + 0.5) * cell``. Positions are agent base points ``(x, y, z)``.
    """

    config: NavConfig
    origin: np.ndarray
    shape: tuple[int, int]
    storeys: list[Storey]
    _snap_index: dict[int, np.ndarray] = field(default_factory=dict, repr=False, compare=False)
    # each storey's largest component, as flat cell indices and its area: what sampling draws from, found once
    _largest: dict[int, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    @property
    def navigable_area_m2(self) -> float:
        return float(sum(s.area_m2 for s in self.storeys))

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)[..., :2]
        col_row = np.floor((xy - self.origin) / self.config.cell_size).astype(np.int64)
        return col_row[..., ::-1]

    def cell_to_world(self, rc: np.ndarray) -> np.ndarray:
        rc = np.asarray(rc, dtype=np.float64)
        return self.origin + (rc[..., ::-1] + 0.5) * self.config.cell_size

    def in_grid(self, rc: np.ndarray) -> np.ndarray:
        rc = np.asarray(rc)
        return (rc[..., 0] >= 0) & (rc[..., 0] < self.shape[0]) & (rc[..., 1] >= 0) & (rc[..., 1] < self.shape[1])

    def storey_of(self, position: np.ndarray) -> int:
        """The storey whose height band holds the base height ``z`` (bands are fixed at build time)."""
        z = float(np.asarray(position, dtype=np.float64)[2])
        for s in self.storeys:
            if s.band[0] <= z < s.band[1]:
                return s.index
        bands = ", ".join(f"[{s.band[0]:.2f}, {s.band[1]:.2f})" for s in self.storeys)
        raise NavigationError(
            f"no storey at height z={z:.3f} m (storey bands: {bands}); is the position a floor point?"
        )

    def is_navigable(self, position: np.ndarray) -> bool:
        """On a navigable cell of its storey with ``z`` within ``max_climb`` of the cell's floor."""
        try:
            self._locate(position)
        except NavigationError:
            return False
        return True

    def snap(self, position: np.ndarray) -> np.ndarray:
        """Nearest navigable cell centre on the position's storey, as ``(x, y, floor z)``."""
        s = self.storeys[self.storey_of(position)]
        if not s.navigable.any():
            raise NavigationError(f"storey {s.index} has no navigable cell to snap to")
        if s.index not in self._snap_index:
            self._snap_index[s.index] = ndimage.distance_transform_edt(
                ~s.navigable, return_distances=False, return_indices=True
            ).astype(np.int32)
        rc = np.clip(self.world_to_cell(position), 0, np.array(self.shape) - 1)
        near = self._snap_index[s.index][:, rc[0], rc[1]]
        return self._point(s, near)

    def _largest_cells(self, storey: int) -> np.ndarray:
        if storey not in self._largest:
            self._largest[storey] = np.flatnonzero(self.storeys[storey].component.ravel() == 0)
        return self._largest[storey]

    def _largest_areas(self) -> np.ndarray:
        return np.array([self._largest_cells(k).size * s.cell_size**2 for k, s in enumerate(self.storeys)], np.float64)

    def sample_navigable_point(self, rng: np.random.Generator, storey: int | None = None) -> np.ndarray:
        """A uniform cell centre of a storey's largest component (storey drawn by that area when None)."""
        if storey is None:
            weights = self._largest_areas()
            storey = int(rng.choice(len(self.storeys), p=weights / weights.sum()))
        if not 0 <= storey < len(self.storeys):
            raise NavigationError(f"storey {storey} does not exist; this map has storeys 0..{len(self.storeys) - 1}")
        s = self.storeys[storey]
        cells = self._largest_cells(storey)
        if cells.size == 0:
            raise NavigationError(f"storey {storey} has no navigable cell to sample")
        flat = int(cells[rng.integers(cells.size)])
        return self._point(s, np.array(np.unravel_index(flat, self.shape)))

    def explorable_mask(self, position: np.ndarray) -> np.ndarray:
        """Navigable cells of the start's storey reachable from it by steps of at most ``max_climb``."""
        s, rc = self._locate(position)
        return s.component == s.component[rc[0], rc[1]]

    def distance_field(self, position: np.ndarray) -> np.ndarray:
        """Geodesic metres (8-connected grid, diagonals √2 cells) to every cell; inf off its component."""
        s, rc = self._locate(position)
        source = int(np.ravel_multi_index(tuple(rc), self.shape))
        keep = np.flatnonzero(s.component.ravel() == s.component[rc[0], rc[1]])
        sub = s.graph[keep][:, keep]  # Dijkstra on the start's component only
        dist = dijkstra(sub, directed=False, indices=int(np.searchsorted(keep, source)))
        out = np.full(self.shape[0] * self.shape[1], np.inf)
        out[keep] = dist
        return out.reshape(self.shape)

    def geodesic_distance(self, a: np.ndarray, b: np.ndarray) -> float:
        """Shortest-path metres between two navigable positions; inf across storeys or components."""
        sa, rca = self._locate(a)
        sb, rcb = self._locate(b)
        if sa.index != sb.index or sa.component[rca[0], rca[1]] != sb.component[rcb[0], rcb[1]]:
            return float("inf")
        return float(self.distance_field(a)[rcb[0], rcb[1]])

    def locate(self, position: np.ndarray) -> tuple[int, np.ndarray]:
        """Storey index and cell of a navigable position; a NavigationError says why it is not one."""
        s, rc = self._locate(position)
        return s.index, rc

    def _locate(self, position: np.ndarray) -> tuple[Storey, np.ndarray]:
        """Storey and cell of a navigable position, or a NavigationError saying why not."""
        p = np.asarray(position, dtype=np.float64)
        s = self.storeys[self.storey_of(p)]
        rc = self.world_to_cell(p)
        if not self.in_grid(rc) or not s.navigable[rc[0], rc[1]]:
            raise NavigationError(
                f"position {np.round(p, 3).tolist()} is not on a navigable cell of storey {s.index}; "
                "use NavMap.snap() or sample_navigable_point() for a valid start"
            )
        if abs(p[2] - s.height[rc[0], rc[1]]) > self.config.max_climb:
            raise NavigationError(
                f"position {np.round(p, 3).tolist()} is {p[2] - s.height[rc[0], rc[1]]:+.3f} m off the floor "
                f"of its cell (max_climb {self.config.max_climb} m); use NavMap.snap()"
            )
        return s, rc

    def _point(self, s: Storey, rc: np.ndarray) -> np.ndarray:
        xy = self.cell_to_world(rc)
        return np.array([xy[0], xy[1], float(s.height[rc[0], rc[1]])])


def build_navmap(
    vertices: np.ndarray,
    faces: np.ndarray,
    caster: RayCaster,
    config: NavConfig = NavConfig(),
    name: str = "the scene",
) -> NavMap:
    """Build the navigable map of a Z-up metric mesh; ``name`` only labels error messages."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.size == 0 or faces.size == 0:
        raise NavigationError(f"{name} has no triangles to build a navigable map from")
    c = config.cell_size
    lo, hi = vertices.min(0), vertices.max(0)
    pad = 2  # floorless border, so erosion treats the scene's outer edge as a wall
    origin = lo[:2] - pad * c
    shape = (int(np.ceil((hi[1] - lo[1]) / c)) + 2 * pad, int(np.ceil((hi[0] - lo[0]) / c)) + 2 * pad)

    cand = _floor_candidates(vertices, faces, caster, config, origin, shape, top=hi[2] + 1.0)
    levels, roofed = _levels(cand, config)
    if levels.size == 0:
        raise NavigationError(
            f"no upward-facing surface with {config.agent_height} m of head-room and at least "
            f"{config.min_storey_area} m² of area found in {name}: is the up axis right (try --up y) "
            "and are the units metres?"
        )
    # Band k runs from half an agent height below level k to half below level k+1: stairs and
    # furniture belong to the storey they rise from. Unroofed upper levels (roof and ceiling tops,
    # wall tops) are bands too, but are dropped.
    edges = np.concatenate([[-np.inf], levels[1:] - 0.5 * config.agent_height, [np.inf]])
    keep = np.flatnonzero(roofed | (np.arange(levels.size) == 0))
    band = np.searchsorted(edges, cand["z"], side="right") - 1

    storeys: list[Storey] = []
    for k in keep:  # a handful of storeys
        sel = band == k
        s = _storey(
            len(storeys),
            {key: v[sel] for key, v in cand.items()},
            caster,
            config,
            origin,
            shape,
            (float(edges[k]), float(edges[k + 1])),
        )
        if s.navigable.any():  # a level of narrow strips can vanish under the radius erosion
            storeys.append(s)
    if not storeys:
        raise NavigationError(
            f"{name} has floor, but none of it stays navigable after keeping {config.agent_radius} m "
            "(agent_radius) from walls and ledges: is the scale right (metres)?"
        )
    return NavMap(config=config, origin=origin, shape=shape, storeys=storeys)


def _floor_candidates(
    vertices: np.ndarray,
    faces: np.ndarray,
    caster: RayCaster,
    config: NavConfig,
    origin: np.ndarray,
    shape: tuple[int, int],
    top: float,
) -> dict[str, np.ndarray]:
    """Every gently sloped surface over each cell: its cell, height, head-room and whether it is roofed."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    nz = np.divide(np.abs(n[:, 2]), norm, out=np.zeros_like(norm), where=norm > 0)
    upward = nz >= np.cos(np.radians(config.max_slope_deg)) - 1e-6  # |n_z|: winding is unreliable

    h, w = shape
    c = config.cell_size
    xs = origin[0] + (np.arange(w) + 0.5) * c
    ys = origin[1] + (np.arange(h) + 0.5) * c
    xy = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    parts = []
    for start in range(0, xy.shape[0], _CHUNK_RAYS):
        chunk = xy[start : start + _CHUNK_RAYS]
        rays = np.zeros((chunk.shape[0], 6), np.float32)
        rays[:, :2], rays[:, 2], rays[:, 5] = chunk, top, -1.0
        splits, t, face = caster.all_hits(rays)
        ray = np.repeat(np.arange(chunk.shape[0]) + start, np.diff(splits))
        parts.append((ray, t.astype(np.float64), face))
    ray = np.concatenate([p[0] for p in parts])
    t = np.concatenate([p[1] for p in parts])
    face = np.concatenate([p[2] for p in parts])

    # Group hits of one ray that lie within _DEDUPE_M: one surface seen twice, or coplanar faces.
    new = np.ones(t.size, bool)
    new[1:] = (ray[1:] != ray[:-1]) | (np.diff(t) > _DEDUPE_M)
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], t.size)[: starts.size] - 1
    g_ray = ray[starts]
    g_top = top - t[starts]
    g_bottom = top - t[ends]
    g_up = np.maximum.reduceat(upward[face].astype(np.int8), starts).astype(bool) if t.size else np.zeros(0, bool)
    has_above = np.zeros(starts.size, bool)
    has_above[1:] = g_ray[1:] == g_ray[:-1]
    gap = np.full(starts.size, np.inf)
    gap[1:] = np.where(has_above[1:], g_bottom[:-1] - g_top[1:], np.inf)
    # Free: nothing at all within an agent height above, so slab undersides and floors under
    # tables are not floor (stricter than Recast's climb allowance, which the step graph handles).
    free = gap >= config.agent_height - 1e-6
    sel = g_up
    return {"cell": g_ray[sel], "z": g_top[sel], "free": free[sel], "roofed": has_above[sel]}


def _levels(cand: dict[str, np.ndarray], config: NavConfig) -> tuple[np.ndarray, np.ndarray]:
    """Storey floor heights (sorted) from an area histogram of free floor, and whether each is roofed.

    Peaks are taken greedily by area, at least ``agent_height`` apart and with at least
    ``min_storey_area``; a level is roofed when most of its floor has some surface above it
    (a real upper storey has a ceiling; the tops of ceilings, roofs and walls do not).
    """
    z = cand["z"][cand["free"]]
    if z.size == 0:
        return np.zeros(0), np.zeros(0, bool)
    bin_m = 0.02
    half = max(1, int(round(config.max_climb / bin_m)))
    edges = np.arange(z.min() - (half + 1) * bin_m, z.max() + (half + 2) * bin_m, bin_m)  # pad past the window
    mass = np.histogram(z, edges)[0] * config.cell_size**2
    centres = 0.5 * (edges[1:] + edges[:-1])
    smooth = np.convolve(mass, np.ones(2 * half + 1), mode="same")  # area within ±max_climb of each bin
    found: list[float] = []
    while smooth.size and smooth.max() >= max(config.min_storey_area, 1e-12):  # one pass per storey
        peak = centres[int(np.argmax(smooth))]
        near = np.abs(z - peak) <= config.max_climb + bin_m
        level = float(np.median(z[near]))
        found.append(level)
        smooth[np.abs(centres - level) < config.agent_height] = -np.inf
    levels = np.sort(np.array(found))
    roofed_z = cand["z"][cand["free"] & cand["roofed"]]
    roofed = np.array(
        [
            np.sum(np.abs(roofed_z - lv) <= config.max_climb) > 0.5 * np.sum(np.abs(z - lv) <= config.max_climb)
            for lv in levels
        ],
        dtype=bool,
    )
    return levels, roofed


def _storey(
    index: int,
    cand: dict[str, np.ndarray],
    caster: RayCaster,
    config: NavConfig,
    origin: np.ndarray,
    shape: tuple[int, int],
    band: tuple[float, float],
) -> Storey:
    """One storey's grids from its candidates: pick a surface per cell, block walls, erode, label."""
    h, w = shape
    c = config.cell_size
    order = np.lexsort((cand["z"], ~cand["free"], cand["cell"]))  # per cell: free first, then lowest
    cell = cand["cell"][order]
    first = np.ones(cell.size, bool)
    first[1:] = cell[1:] != cell[:-1]
    cell, z, free_c = cell[first], cand["z"][order][first], cand["free"][order][first]
    height: np.ndarray = np.full(h * w, np.nan, np.float32)
    height[cell] = z
    free: np.ndarray = np.zeros(h * w, bool)
    free[cell] = free_c
    free = free.reshape(h, w)
    height = height.reshape(h, w)

    free &= ~_wall_cells(free, height, caster, config, origin)
    ledge = np.zeros_like(free)
    for di, dj in _OFFSETS:  # four neighbour directions
        a, b = _pair_views(free, di, dj)
        ha, hb = _pair_views(height, di, dj)
        bad = a & b & (np.abs(ha - hb) > config.max_climb)
        la, lb = _pair_views(ledge, di, dj)
        la |= bad
        lb |= bad
    # Obstacles lie somewhere inside blocked cells (distance ≈ EDT cells); a ledge is exactly
    # on a cell border (EDT + half a cell). Both must leave the agent's radius.
    eps = 1e-9
    to_obstacle = ndimage.distance_transform_edt(free) * c
    to_ledge = ndimage.distance_transform_edt(~ledge) * c + 0.5 * c
    navigable = free & (to_obstacle >= config.agent_radius - eps) & (to_ledge >= config.agent_radius - eps)

    graph = _step_graph(navigable, height, config)
    component = _components(navigable, graph)
    floor = float(np.median(height[navigable])) if navigable.any() else float(np.nanmedian(height))
    return Storey(
        index=index,
        floor_height=floor,
        height=height,
        navigable=navigable,
        component=component,
        band=band,
        cell_size=c,
        graph=graph,
    )


def _pair_views(a: np.ndarray, di: int, dj: int) -> tuple[np.ndarray, np.ndarray]:
    """Views of ``a`` at cells ``(i, j)`` and ``(i + di, j + dj)`` for every pair inside the grid."""
    h, w = a.shape
    rows0, rows1 = slice(0, h - di), slice(di, h)
    cols0, cols1 = (slice(0, w - dj), slice(dj, w)) if dj >= 0 else (slice(-dj, w), slice(0, w + dj))
    return a[rows0, cols0], a[rows1, cols1]


def _wall_cells(
    free: np.ndarray,
    height: np.ndarray,
    caster: RayCaster,
    config: NavConfig,
    origin: np.ndarray,
) -> np.ndarray:
    """Cells crossed by geometry in the head-room band, found with rays along cell edges.

    Each free cell casts its bottom and left edges (extended a millimetre past both ends, so a
    face lying exactly on an edge is still crossed) at every probe height; a hit blocks both
    cells sharing that edge. Thin walls, which vertical rays never hit, are found this way.
    """
    c = config.cell_size
    rows, cols = np.nonzero(free)
    ext = 1e-3
    hz = config.probe_heights
    blocked = np.zeros(free.shape, bool)
    per_cell = 2 * hz.size
    step = max(1, _CHUNK_RAYS // per_cell)
    for start in range(0, rows.size, step):
        r, q = rows[start : start + step], cols[start : start + step]
        x0 = origin[0] + q * c
        y0 = origin[1] + r * c
        z = height[r, q][:, None] + hz[None, :]
        rays = np.zeros((r.size, 2, hz.size, 6), np.float32)
        rays[:, 0, :, 0] = (x0 - ext)[:, None]  # bottom edge, along +x
        rays[:, 0, :, 1] = y0[:, None]
        rays[:, 0, :, 3] = c + 2 * ext
        rays[:, 1, :, 0] = x0[:, None]  # left edge, along +y
        rays[:, 1, :, 1] = (y0 - ext)[:, None]
        rays[:, 1, :, 4] = c + 2 * ext
        rays[:, :, :, 2] = z[:, None, :]
        hit: np.ndarray = np.any(caster.occluded(rays.reshape(-1, 6), tfar=1.0).reshape(r.size, 2, hz.size), axis=2)
        blocked[r, q] |= hit.any(1)
        below = hit[:, 0] & (r > 0)
        blocked[r[below] - 1, q[below]] = True
        left = hit[:, 1] & (q > 0)
        blocked[r[left], q[left] - 1] = True
    return blocked


def _step_graph(navigable: np.ndarray, height: np.ndarray, config: NavConfig) -> csr_matrix:
    """Undirected 8-neighbour graph of navigable cells whose heights differ by at most ``max_climb``."""
    h, w = navigable.shape
    idx = np.arange(h * w).reshape(h, w)
    srcs: list[np.ndarray] = []
    dsts: list[np.ndarray] = []
    wgts: list[np.ndarray] = []
    for (di, dj), length in zip(_OFFSETS, _STEP_LEN):  # four neighbour directions
        na, nb = _pair_views(navigable, di, dj)
        ha, hb = _pair_views(height, di, dj)
        ia, ib = _pair_views(idx, di, dj)
        ok = na & nb & (np.abs(ha - hb) <= config.max_climb)
        srcs.append(ia[ok])
        dsts.append(ib[ok])
        wgts.append(np.full(int(ok.sum()), length * config.cell_size))
    src, dst, wgt = np.concatenate(srcs), np.concatenate(dsts), np.concatenate(wgts)
    sym = coo_matrix(
        (np.concatenate([wgt, wgt]), (np.concatenate([src, dst]), np.concatenate([dst, src]))), shape=(h * w, h * w)
    )
    return sym.tocsr()


def _components(navigable: np.ndarray, graph: csr_matrix) -> np.ndarray:
    """Connected-component labels of navigable cells, relabelled so 0 is the largest."""
    _, labels = connected_components(graph, directed=False)
    labels = labels.reshape(navigable.shape)
    out = np.full(navigable.shape, -1, np.int32)
    if not navigable.any():
        return out
    _, inverse, counts = np.unique(labels[navigable], return_inverse=True, return_counts=True)
    rank = np.empty(counts.size, np.int64)
    rank[np.argsort(-counts, kind="stable")] = np.arange(counts.size)
    out[navigable] = rank[inverse.ravel()]
    return out
