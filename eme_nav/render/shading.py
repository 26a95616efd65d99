"""Turn ray hits into pixels: z-depth, textured colour, instance and category ids.

One compiled pass over the hits (numba, parallel): the equivalent numpy gathers cost
about 2.5x the ray cast itself (FIELD_NOTES §7), which would make shading the bottleneck.
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit, prange

from eme_nav.scene.accel import INVALID_ID
from eme_nav.scene.mesh import Scene


class TextureAtlas:
    """All of a scene's textures in one flat buffer, addressed by per-texture offset and size.

    Textures are shrunk (area filter) to at most ``max_size`` texels a side: a 128 px view
    samples a 4k texture so sparsely that the extra texels only add cache misses and aliasing.
    """

    def __init__(self, scene: Scene, max_size: int = 512):
        textures = [_shrink(m.texture, max_size) for m in scene.materials]
        sizes = np.array([t.shape[:2] for t in textures], np.int64).reshape(-1, 2)
        self.height = sizes[:, 0].copy()
        self.width = sizes[:, 1].copy()
        self.offset = np.concatenate([[0], np.cumsum(self.height * self.width * 3)[:-1]]).astype(np.int64) if len(textures) else np.zeros(0, np.int64)
        self.data = np.concatenate([t.reshape(-1) for t in textures]) if textures else np.zeros(1, np.uint8)


def _shrink(texture: np.ndarray, max_size: int) -> np.ndarray:
    h, w = texture.shape[:2]
    factor = max(h, w) / max_size
    if factor <= 1:
        return texture
    size = (max(1, round(w / factor)), max(1, round(h / factor)))
    return np.ascontiguousarray(cv2.resize(texture, size, interpolation=cv2.INTER_AREA))


@njit(parallel=True, cache=True, fastmath=True)
def shade(t, prim, bary, corner_uv, corner_color, face_material, tex_data, tex_offset, tex_w, tex_h,
          face_instance, face_category, max_depth, want_rgb, want_semantic, rgb, depth, instance, category):  # pragma: no cover - compiled
    invalid = np.uint32(INVALID_ID)
    for i in prange(t.shape[0]):
        f = prim[i]
        if f == invalid:
            depth[i] = 0.0
            if want_semantic:
                instance[i] = -1
                category[i] = -1
            if want_rgb:
                rgb[i, 0] = 0
                rgb[i, 1] = 0
                rgb[i, 2] = 0
            continue
        depth[i] = min(t[i], max_depth)
        if want_semantic:
            instance[i] = face_instance[f]
            category[i] = face_category[f]
        if not want_rgb:
            continue
        b1 = bary[i, 0]
        b2 = bary[i, 1]
        b0 = 1.0 - b1 - b2
        m = face_material[f]
        tr = 255.0
        tg = 255.0
        tb = 255.0
        if m >= 0:
            u = b0 * corner_uv[f, 0, 0] + b1 * corner_uv[f, 1, 0] + b2 * corner_uv[f, 2, 0]
            v = b0 * corner_uv[f, 0, 1] + b1 * corner_uv[f, 1, 1] + b2 * corner_uv[f, 2, 1]
            w = tex_w[m]
            h = tex_h[m]
            col = int(np.floor((u - np.floor(u)) * w))
            row = int(np.floor((1.0 - v - np.floor(1.0 - v)) * h))
            if col >= w:
                col = w - 1
            if row >= h:
                row = h - 1
            k = tex_offset[m] + (row * w + col) * 3
            tr = tex_data[k]
            tg = tex_data[k + 1]
            tb = tex_data[k + 2]
        r = (b0 * corner_color[f, 0, 0] + b1 * corner_color[f, 1, 0] + b2 * corner_color[f, 2, 0]) * tr / 255.0
        g = (b0 * corner_color[f, 0, 1] + b1 * corner_color[f, 1, 1] + b2 * corner_color[f, 2, 1]) * tg / 255.0
        b = (b0 * corner_color[f, 0, 2] + b1 * corner_color[f, 1, 2] + b2 * corner_color[f, 2, 2]) * tb / 255.0
        rgb[i, 0] = min(max(r + 0.5, 0.0), 255.0)
        rgb[i, 1] = min(max(g + 0.5, 0.0), 255.0)
        rgb[i, 2] = min(max(b + 0.5, 0.0), 255.0)
