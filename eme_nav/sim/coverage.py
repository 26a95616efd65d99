"""Line-of-sight coverage (explored area) on the top-down map, for N agents sharing one grid.

Two modes (``docs/coverage.md``):

* ``"fog"``: habitat-lab's 2D fog of war. Rays from the agent's cell across the HFOV up to
  ``fog_range``; each ray stops at the first non-navigable cell.
* ``"depth"``: Active Neural SLAM's explored map. The depth image is back-projected with the
  true pose; points within ``depth_range`` and inside ``height_band`` above the local floor
  mark the cell they land in.

Only explorable cells are ever marked, so the ratio's numerator is a subset of its denominator
and the ratio cannot exceed 1. E3B's Habitat coverage (Henaff et al., NeurIPS 2022; code at
https://github.com/facebookresearch/e3b, habitat-lab/) divides fog-of-war pixels by navigable
pixels of habitat-lab's top-down map, and its numerator also counts border and trajectory pixels
that the denominator lacks, so it reads slightly high. Each update touches only the cells its rays
or points reach, never the whole grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numba import njit

from eme_nav.errors import ConfigError

MODES = ("fog", "depth")


@dataclass(frozen=True)
class CoverageConfig:
    """How coverage is measured.

    ``height_band`` is (low, high) in metres relative to the floor height of the cell a depth
    point lands in. The default (-0.25, 1.5) keeps floor points (relative height ~0, so the
    floor itself counts as explored, as in ANS's explored map) with 0.25 m of slack for ramps
    and floor-estimate error, and stops at 1.5 m, ANS's obstacle-band top and the agent's
    height, so ceilings seen over a low wall do not mark the room behind it.
    """

    mode: str = "fog"
    fog_range: float = 5.0
    hfov: float = 90.0
    depth_range: float = 3.2
    height_band: tuple[float, float] = (-0.25, 1.5)
    sensor_height: float = 1.25

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"CoverageConfig.mode={self.mode!r}: use one of {MODES}")
        for name in ("fog_range", "depth_range", "sensor_height"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"CoverageConfig.{name}={value!r}: must be a finite number > 0")
        if not (isinstance(self.hfov, (int, float)) and 0 < self.hfov < 180):
            raise ConfigError(f"CoverageConfig.hfov={self.hfov!r}: must be in (0, 180) degrees")
        band = self.height_band
        if (
            not isinstance(band, (tuple, list))
            or len(band) != 2
            or not all(isinstance(b, (int, float)) and math.isfinite(b) for b in band)
            or not band[0] < band[1]
        ):
            raise ConfigError(f"CoverageConfig.height_band={band!r}: must be (low, high) finite metres with low < high")


@dataclass(frozen=True)
class GridFrame:
    """Placement of the top-down grid: cell (i, j) has centre origin + ((j, i) + 0.5) * cell_size."""

    origin: np.ndarray
    cell_size: float
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        origin = np.asarray(self.origin, dtype=np.float64).reshape(-1)
        if origin.shape != (2,) or not np.all(np.isfinite(origin)):
            raise ConfigError(f"GridFrame.origin={self.origin!r}: must be a finite (x, y) pair")
        if not (math.isfinite(self.cell_size) and self.cell_size > 0):
            raise ConfigError(f"GridFrame.cell_size={self.cell_size!r}: must be a finite number > 0")
        if len(self.shape) != 2 or min(self.shape) < 1:
            raise ConfigError(f"GridFrame.shape={self.shape!r}: must be (H, W) with H, W >= 1")
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "shape", (int(self.shape[0]), int(self.shape[1])))

    @classmethod
    def from_navmap(cls, navmap: Any) -> GridFrame:
        """The frame of a ``NavMap`` (duck-typed: ``origin``, ``shape``, ``config.cell_size``)."""
        return cls(np.asarray(navmap.origin), float(navmap.config.cell_size), tuple(navmap.shape))

    def world_to_cell(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) int64 of world points ``xy[..., :2]``; may lie outside the grid."""
        xy = np.asarray(xy, dtype=np.float64)
        col = np.floor((xy[..., 0] - self.origin[0]) / self.cell_size).astype(np.int64)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.cell_size).astype(np.int64)
        return row, col


@lru_cache(maxsize=8)
def _ray_table(radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells crossed by rays over the full circle from a cell centre, radius in cells.

    Exact grid traversal (every cell a ray passes through, 4-connected except at exact
    corners), so a diagonal wall does not leak. Ray k points at angle 2*pi*k/n; n is chosen
    so neighbouring rays are < 1 cell apart at the radius, hence every cell in range is
    crossed by some ray. A cell is kept while its centre lies within the radius. Returns
    (d_row, d_col, valid), each (n, L), read-only: one table per radius serves every episode.
    """
    n = int(math.ceil(2 * math.pi * radius / 0.9)) + 1
    theta = 2 * math.pi * np.arange(n) / n
    c, s = np.cos(theta), np.sin(theta)
    k = np.arange(1, int(math.ceil(radius)) + 2) - 0.5
    with np.errstate(divide="ignore"):
        tx = k[None, :] / np.abs(c)[:, None]
        ty = k[None, :] / np.abs(s)[:, None]
    t = np.sort(np.concatenate([np.zeros((n, 1)), tx, ty], axis=1), axis=1)
    keep = t <= 2 * radius  # the remainder cannot be in range
    t = t[:, keep.any(axis=0)]
    tt = np.where(np.isfinite(t), t + 1e-7, 0.0)
    d_col = np.floor(0.5 + c[:, None] * tt).astype(np.int64)
    d_row = np.floor(0.5 + s[:, None] * tt).astype(np.int64)
    valid = np.isfinite(t) & (d_col**2 + d_row**2 <= radius**2)
    same = np.zeros_like(valid)
    same[:, 1:] = (d_col[:, 1:] == d_col[:, :-1]) & (d_row[:, 1:] == d_row[:, :-1])
    valid &= ~same
    valid[:, 0] = True
    table = d_row.astype(np.int32), d_col.astype(np.int32), valid
    for a in table:  # shared by every episode's coverage (built once per radius)
        a.flags.writeable = False
    return table


@njit(cache=True)
def _march_fog(d_row, d_col, valid, ks, row, col, h, w, navigable, explorable, explored):
    """March the rays ``ks`` of the table from cell (row, col); mark and count new explorable cells.

    A ray stops at the first non-navigable or off-grid cell, which is not marked; the
    agent's own cell never stops it.
    """
    new = 0
    for k in ks:
        for m in range(d_row.shape[1]):
            if not valid[k, m]:
                continue
            r = row + d_row[k, m]
            c = col + d_col[k, m]
            if r < 0 or r >= h or c < 0 or c >= w:
                break
            f = r * w + c
            if m > 0 and not navigable[f]:
                break
            if explorable[f] and not explored[f]:
                explored[f] = True
                new += 1
    return new


@njit(cache=True)
def _mark(cells, explorable, explored):
    """Mark flat cells seen (explorable ones only); return how many were new (duplicates once)."""
    new = 0
    for f in cells:
        if explorable[f] and not explored[f]:
            explored[f] = True
            new += 1
    return new


class CoverageTracker:
    """Explored cells of N agents on one grid; each agent is reset to its own storey's masks.

    The masks passed to :meth:`reset` are kept by reference (no copy): do not mutate them
    during the episode.
    """

    def __init__(self, num_agents: int, frame: GridFrame, config: CoverageConfig | None = None):
        if num_agents < 1:
            raise ConfigError(f"CoverageTracker num_agents={num_agents!r}: must be >= 1")
        self.config = config if config is not None else CoverageConfig()
        self.frame = frame
        self.num_agents = int(num_agents)
        h, w = frame.shape
        self._explored = np.zeros((self.num_agents, h * w), dtype=bool)
        self._explorable: list[np.ndarray | None] = [None] * self.num_agents
        self._navigable: list[np.ndarray | None] = [None] * self.num_agents
        self._floor: list[np.ndarray | None] = [None] * self.num_agents
        self._count = np.zeros(self.num_agents, dtype=np.int64)
        self._total = np.zeros(self.num_agents, dtype=np.int64)
        self._last_new = np.zeros(self.num_agents, dtype=np.int64)
        self._rays: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._intrinsics: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        if self.config.mode == "fog":
            self._rays = _ray_table(self.config.fog_range / frame.cell_size)

    def reset(
        self,
        i: int,
        explorable_mask: np.ndarray,
        navigable_mask: np.ndarray | None = None,
        floor_height: np.ndarray | None = None,
    ) -> None:
        """Start agent ``i``'s episode: nothing explored; masks of its storey, all (H, W).

        ``navigable_mask`` occludes in fog mode (defaults to the explorable mask);
        ``floor_height`` (NaN where no floor) is required in depth mode.
        """
        if not 0 <= i < self.num_agents:
            raise IndexError(f"agent {i} out of range 0..{self.num_agents - 1}")
        shape = self.frame.shape
        explorable = self._flat(explorable_mask, bool, "explorable_mask", shape)
        navigable = explorable if navigable_mask is None else self._flat(navigable_mask, bool, "navigable_mask", shape)
        if self.config.mode == "depth" and floor_height is None:
            raise ConfigError("CoverageTracker.reset: floor_height is required in mode='depth'")
        floor = None if floor_height is None else self._flat(floor_height, np.float32, "floor_height", shape)
        self._explorable[i], self._navigable[i], self._floor[i] = explorable, navigable, floor
        self._explored[i] = False
        self._count[i] = 0
        self._last_new[i] = 0
        self._total[i] = int(np.count_nonzero(explorable))

    @staticmethod
    def _flat(a: np.ndarray, dtype, name: str, shape: tuple[int, int]) -> np.ndarray:
        a = np.asarray(a, dtype=dtype)
        if a.shape != shape:
            raise ConfigError(f"CoverageTracker.reset: {name} has shape {a.shape}, grid is {shape}")
        return np.ascontiguousarray(a).reshape(-1)

    def update(self, positions: np.ndarray, yaws: np.ndarray, depth: np.ndarray | None = None) -> np.ndarray:
        """Mark what each agent sees from its pose; returns the newly explored cell counts (N,).

        ``positions`` (N, 3) base on the floor, ``yaws`` (N,) degrees; ``depth`` (N, h, w)
        z-depth (0 = no hit) is required in depth mode and ignored in fog mode.
        """
        positions = np.asarray(positions, dtype=np.float64)
        yaws = np.asarray(yaws, dtype=np.float64).reshape(-1)
        n = self.num_agents
        if positions.shape != (n, 3) or yaws.shape != (n,):
            raise ValueError(f"positions {positions.shape} / yaws {yaws.shape}: expected ({n}, 3) / ({n},)")
        missing = [i for i in range(n) if self._explorable[i] is None]
        if missing:
            raise RuntimeError(f"CoverageTracker.update: agents {missing} were never reset; call reset(i, ...)")
        if self.config.mode == "depth":
            if depth is None:
                raise ValueError("CoverageTracker.update: depth (N, h, w) is required in mode='depth'")
            depth = np.asarray(depth, dtype=np.float32)
            if depth.ndim != 3 or depth.shape[0] != n:
                raise ValueError(f"CoverageTracker.update: depth shape {depth.shape}, expected ({n}, h, w)")
        for i in range(n):
            if self.config.mode == "fog":
                new = self._fog(i, positions[i], yaws[i])
            else:
                assert depth is not None  # required and converted above in depth mode
                cells = self._depth_cells(i, positions[i], yaws[i], depth[i])
                new = _mark(cells, self._explorable[i], self._explored[i])
            self._last_new[i] = new
            self._count[i] += new
        return self._last_new.copy()

    def _fog(self, i: int, position: np.ndarray, yaw_deg: float) -> int:
        """March the table's rays within +-hfov/2 of the heading from the agent's cell."""
        assert self._rays is not None  # built in __init__ in fog mode
        d_row, d_col, valid = self._rays
        n_rays = d_row.shape[0]
        h, w = self.frame.shape
        row, col = self.frame.world_to_cell(position[:2])
        half = math.radians(self.config.hfov) / 2
        step = 2 * math.pi / n_rays
        yaw = math.radians(yaw_deg)
        ks = np.arange(math.ceil((yaw - half) / step), math.floor((yaw + half) / step) + 1) % n_rays
        return int(
            _march_fog(
                d_row,
                d_col,
                valid,
                ks,
                int(row),
                int(col),
                h,
                w,
                self._navigable[i],
                self._explorable[i],
                self._explored[i],
            )
        )

    def _depth_cells(self, i: int, position: np.ndarray, yaw_deg: float, depth: np.ndarray) -> np.ndarray:
        cfg = self.config
        xn, yn = self._pixel_rays(depth.shape)
        h, w = self.frame.shape
        z = depth.astype(np.float64)
        yaw = math.radians(yaw_deg)
        cy_, sy_ = math.cos(yaw), math.sin(yaw)
        ok = np.isfinite(z) & (z > 0) & (z * z * (1 + xn * xn) <= cfg.depth_range**2)
        z, xs, ys = z[ok], np.broadcast_to(xn, depth.shape)[ok], np.broadcast_to(yn, depth.shape)[ok]
        px = position[0] + z * (cy_ + xs * sy_)
        py = position[1] + z * (sy_ - xs * cy_)
        pz = position[2] + cfg.sensor_height - z * ys
        row, col = self.frame.world_to_cell(np.stack([px, py], axis=-1))
        inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        flat = (row * w + col)[inside]
        floor = self._floor[i]
        assert floor is not None  # reset() requires floor_height in depth mode
        rel = pz[inside] - floor[flat]  # NaN floor -> comparisons False
        lo, hi = cfg.height_band
        return flat[(rel >= lo) & (rel <= hi)]

    def _pixel_rays(self, image_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Normalised pixel offsets ((1, w) right, (h, 1) down) of the pinhole camera."""
        if image_shape not in self._intrinsics:
            ih, iw = image_shape
            f = iw / (2 * math.tan(math.radians(self.config.hfov) / 2))
            xn = ((np.arange(iw) + 0.5 - iw / 2) / f)[None, :]
            yn = ((np.arange(ih) + 0.5 - ih / 2) / f)[:, None]
            self._intrinsics[image_shape] = (xn, yn)
        return self._intrinsics[image_shape]

    @property
    def explored_cells(self) -> np.ndarray:
        """(N,) explored explorable cells."""
        return self._count.copy()

    @property
    def explorable_cells(self) -> np.ndarray:
        """(N,) explorable cells of each agent's episode (the ratio's denominator)."""
        return self._total.copy()

    @property
    def ratio(self) -> np.ndarray:
        """(N,) explored / explorable, in [0, 1]; 0 where nothing is explorable."""
        return self._count / np.maximum(self._total, 1)

    @property
    def explored_m2(self) -> np.ndarray:
        """(N,) explored area in square metres."""
        return self._count * self.frame.cell_size**2

    @property
    def last_new_m2(self) -> np.ndarray:
        """(N,) area newly explored by the last update, square metres (a new-coverage reward)."""
        return self._last_new * self.frame.cell_size**2

    def explored(self, i: int) -> np.ndarray:
        """Agent ``i``'s explored cells, (H, W) bool, a read-only view for drawing."""
        view = self._explored[i].reshape(self.frame.shape)
        view.flags.writeable = False
        return view
