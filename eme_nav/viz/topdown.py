"""Top-down map pictures: navigable floor, explored area, trajectory (PNG via OpenCV)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from eme_nav.scene.navmap import NavMap

# BGR, for cv2
_WALL = (60, 60, 60)
_FLOOR = (235, 235, 235)
_OTHER_FLOOR = (200, 200, 200)
_EXPLORED = (120, 200, 120)
_PATH = (200, 80, 30)
_START = (40, 160, 40)
_END = (40, 40, 220)


def topdown_image(
    navmap: NavMap,
    storey: int = 0,
    explored: np.ndarray | None = None,
    path: np.ndarray | None = None,
    explorable: np.ndarray | None = None,
    max_pixels: int = 1200,
) -> np.ndarray:
    """An RGB image of one storey, +y up: navigable cells light, the explorable component
    white, explored cells green, the trajectory blue with its start green and end red."""
    s = navmap.storeys[storey]
    img = np.empty((*navmap.shape, 3), np.uint8)
    img[:] = _WALL
    img[s.navigable] = _OTHER_FLOOR
    img[s.navigable if explorable is None else explorable] = _FLOOR
    if explored is not None:
        img[explored] = _EXPLORED
    scale = max(1, min(8, max_pixels // max(navmap.shape)))
    img = np.repeat(np.repeat(img, scale, 0), scale, 1)
    if path is not None and len(path):
        rc = navmap.world_to_cell(np.asarray(path)[:, :2])
        pts = (rc[:, ::-1] * scale + scale // 2).astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, _PATH, max(1, scale // 2), cv2.LINE_AA)
        radius = max(3, scale * 2)
        cv2.circle(img, tuple(int(v) for v in pts[0]), radius, _START, -1, cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in pts[-1]), radius, _END, -1, cv2.LINE_AA)
    return np.ascontiguousarray(img[::-1, :, ::-1])  # rows grow with y: flip so +y is up; BGR -> RGB


def write_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an RGB image as PNG atomically (temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.png")
    if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb[..., ::-1])):
        raise OSError(f"could not write {path}")
    tmp.replace(path)
    return path


def colorize_ids(ids: np.ndarray) -> np.ndarray:
    """A stable colour per id (``-1``, nothing, is black): for semantic images."""
    ids = np.asarray(ids, np.int64)
    h = ((ids + 1) * 2654435761) & 0xFFFFFF
    rgb = np.stack([(h >> 16) & 255, (h >> 8) & 255, h & 255], -1).astype(np.uint8)
    rgb[ids < 0] = 0
    return rgb


def colorize_depth(depth: np.ndarray, max_depth: float) -> np.ndarray:
    """Depth as a grey ramp (near bright), no-hit black."""
    d = np.clip(np.asarray(depth, np.float32) / max_depth, 0, 1)
    g = np.where(depth > 0, 255 - d * 215, 0).astype(np.uint8)
    return np.repeat(g[..., None], 3, -1)
