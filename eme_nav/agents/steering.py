"""Following a grid path with the learner's actions: what the planning reference agents share."""

from __future__ import annotations

import math

import numpy as np

from eme_nav.scene.navmap import NavMap
from eme_nav.sim.agent import ACTIONS

FORWARD, LEFT, RIGHT = ACTIONS["move_forward"], ACTIONS["turn_left"], ACTIONS["turn_right"]
STOP = ACTIONS["stop"]


def continuous_cell(nav: NavMap, position: np.ndarray) -> np.ndarray:
    """``position`` as continuous (row, col) on the map's grid (cell centres at integer + 0.5)."""
    return (np.asarray(position)[1::-1] - nav.origin[::-1]) / nav.config.cell_size


def steer(pos_rc: np.ndarray, yaw_deg: float, ends: np.ndarray, mask: np.ndarray, turn_angle: float) -> int:
    """Forward when facing the farthest of ``ends`` (continuous row, col, in path order) seen in a straight
    line on ``mask`` (the first when none is), within half a turn; else the turn toward it."""
    visible = line_of_sight(mask, pos_rc, ends)
    target = ends[np.flatnonzero(visible)[-1]] if visible.any() else ends[0]
    dr, dc = target - pos_rc
    error = (math.degrees(math.atan2(dr, dc)) - yaw_deg + 180.0) % 360.0 - 180.0
    if abs(error) <= 0.5 * turn_angle:
        return FORWARD
    return LEFT if error > 0 else RIGHT


def line_of_sight(mask: np.ndarray, start: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(M,) whether the straight segments from ``start`` to ``ends`` (continuous row, col) stay on ``mask``.

    Sampled every half cell, the resolution of the mover's own map check.
    """
    span = np.linalg.norm(ends - start, axis=1).max()
    t = np.linspace(0.0, 1.0, int(math.ceil(2 * span)) + 2)
    pts = np.floor(start + t[None, :, None] * (ends - start)[:, None, :]).astype(np.int64)
    return mask[pts[..., 0], pts[..., 1]].all(axis=1)
