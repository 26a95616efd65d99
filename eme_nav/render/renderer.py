"""Batched RGB / depth / semantic rendering: one ray cast for every agent's view."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eme_nav.render.camera import CameraConfig, world_rays
from eme_nav.render.shading import TextureAtlas, shade
from eme_nav.scene.accel import RayCaster
from eme_nav.scene.mesh import Scene


@dataclass
class Views:
    """Rendered views of N agents: ``rgb`` (N,H,W,3) uint8, ``depth`` (N,H,W) float32 metres
    (z-depth, 0 where nothing is hit), ``instance`` and ``category`` (N,H,W) int32 (-1: none)."""

    rgb: np.ndarray | None
    depth: np.ndarray
    instance: np.ndarray | None
    category: np.ndarray | None


class Renderer:
    """Ray-cast sensors over one shared :class:`RayCaster`."""

    def __init__(self, scene: Scene, caster: RayCaster, camera: CameraConfig = CameraConfig()):
        self.scene = scene
        self.caster = caster
        self.camera = camera
        self._offsets = camera.camera_rays()
        self._rays: np.ndarray | None = None  # reused between renders of the same batch size
        self._atlas = TextureAtlas(scene)
        self._face_category = scene.face_category.astype(np.int32)
        self._face_instance = scene.face_instance.astype(np.int32)
        self._face_material = scene.face_material.astype(np.int32)
        self._corner_uv = np.ascontiguousarray(scene.corner_uv, np.float32)
        self._corner_color = np.ascontiguousarray(scene.corner_color, np.uint8)
        textured = self._face_material >= 0
        self._plain = np.where(
            textured,
            (self._corner_color == 255).all(axis=(1, 2)),
            (self._corner_color == self._corner_color[:, :1]).all(axis=(1, 2)),
        )

    def set_texture(self, material: int, image: np.ndarray) -> None:
        """Overwrite texture ``material`` in place (same size): how the Noisy-TV screen changes."""
        a = self._atlas
        size = int(a.height[material] * a.width[material] * 3)
        start = int(a.offset[material])
        a.data[start : start + size] = np.asarray(image, np.uint8).reshape(-1)[:size]

    def texture(self, material: int) -> np.ndarray:
        """A copy of texture ``material`` as it is now (H, W, 3)."""
        a = self._atlas
        h, w = self.texture_shape(material)
        start = int(a.offset[material])
        return a.data[start : start + h * w * 3].reshape(h, w, 3).copy()

    def texture_shape(self, material: int) -> tuple[int, int]:
        return int(self._atlas.height[material]), int(self._atlas.width[material])

    def rays(self, positions: np.ndarray, yaws: np.ndarray) -> np.ndarray:
        """The ``(N, H*W, 6)`` rays of the agents' cameras."""
        return world_rays(self.camera, positions, yaws, self._offsets)

    def render(self, positions: np.ndarray, yaws: np.ndarray, rgb: bool = True, semantic: bool = True) -> Views:
        """Views of agents at base ``positions`` (N, 3) looking along ``yaws`` (N,) degrees.

        Depth is always produced; ``rgb`` and ``semantic`` can be skipped when not needed.
        """
        rays = self._rays = world_rays(self.camera, positions, yaws, self._offsets, out=self._rays)
        n = rays.shape[0]
        t, prim, bary = self.caster.cast_raw(rays.reshape(-1, 6))
        t, prim, bary = t.reshape(-1), prim.reshape(-1), bary.reshape(-1, 2)
        count = t.shape[0]
        colour = np.empty((count if rgb else 1, 3), np.uint8)
        depth = np.empty(count, np.float32)
        instance = np.empty(count if semantic else 1, np.int32)
        category = np.empty(count if semantic else 1, np.int32)
        a = self._atlas
        shade(
            t,
            prim,
            bary,
            self._corner_uv,
            self._corner_color,
            self._face_material,
            self._plain,
            a.data,
            a.offset,
            a.width,
            a.height,
            self._face_instance,
            self._face_category,
            np.float32(self.camera.max_depth),
            rgb,
            semantic,
            colour,
            depth,
            instance,
            category,
        )
        h, w = self.camera.height, self.camera.width
        return Views(
            rgb=colour.reshape(n, h, w, 3) if rgb else None,
            depth=depth.reshape(n, h, w),
            instance=instance.reshape(n, h, w) if semantic else None,
            category=category.reshape(n, h, w) if semantic else None,
        )
