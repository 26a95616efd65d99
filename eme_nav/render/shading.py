"""Turn ray hits into pixels: z-depth, textured colour, instance and category ids.

One compiled pass over the hits (numba): the equivalent numpy gathers (barycentric UV, texture
lookup, per-face ids) cost about 2.5x the ray cast itself, measured on aws_small_house with 8 views
of 128x128 on 2 cores (about 550 frames/s against 1,200-1,300 compiled; docs/benchmarks.md), which
would make shading the bottleneck.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from eme_nav.errors import SceneError
from eme_nav.scene.accel import INVALID_ID
from eme_nav.scene.mesh import Scene


class TextureAtlas:
    """All of a scene's textures in one flat buffer, addressed by per-texture offset and size
    (the loader has already shrunk them, ``LoadConfig.texture_max_size``)."""

    def __init__(self, scene: Scene):
        textures: list[np.ndarray] = []
        for m in scene.materials:
            if m.texture is None:  # the loader only makes materials for decoded textures
                raise SceneError(f"material {m.name!r} of {scene.path} has no texture image")
            textures.append(m.texture)
        sizes = np.array([t.shape[:2] for t in textures], np.int64).reshape(-1, 2)
        self.height = sizes[:, 0].copy()
        self.width = sizes[:, 1].copy()
        self.offset = (
            np.concatenate([[0], np.cumsum(self.height * self.width * 3)[:-1]]).astype(np.int64)
            if len(textures)
            else np.zeros(0, np.int64)
        )
        self.data = np.concatenate([t.reshape(-1) for t in textures]) if textures else np.zeros(1, np.uint8)


@njit(cache=True, fastmath=True, nogil=True)
def shade(
    t,
    prim,
    bary,
    corner_uv,
    corner_color,
    face_material,
    plain,
    tex_data,
    tex_offset,
    tex_w,
    tex_h,
    face_instance,
    face_category,
    max_depth,
    want_rgb,
    want_semantic,
    rgb,
    depth,
    instance,
    category,
):  # pragma: no cover - compiled
    """One serial pass over the hits.

    Serial on purpose: Embree's own thread pool does the parallel part (the cast); OpenMP
    threads spinning after this loop fight it for the cores (on 2 cores, two threads here
    made a whole render slower than one), and chunks on Python threads gained nothing at 64 px
    (docs/benchmarks.md). It releases the GIL, so a rollout collected beside the update
    (``--overlap``) leaves the learner's Python free meanwhile. ``plain[f]`` marks faces whose
    corner colours are all equal (textured: all white), which skip the colour interpolation.
    """
    invalid = np.uint32(INVALID_ID)
    one = np.float32(1.0)
    for i in range(t.shape[0]):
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
        b0 = one - b1 - b2
        m = face_material[f]
        if m >= 0:
            u = b0 * corner_uv[f, 0, 0] + b1 * corner_uv[f, 1, 0] + b2 * corner_uv[f, 2, 0]
            v = one - (b0 * corner_uv[f, 0, 1] + b1 * corner_uv[f, 1, 1] + b2 * corner_uv[f, 2, 1])
            w = tex_w[m]
            h = tex_h[m]
            col = min(int((u - np.floor(u)) * w), w - 1)  # nearest texel, wrapping; glTF rows run down
            row = min(int((v - np.floor(v)) * h), h - 1)
            k = tex_offset[m] + (row * w + col) * 3
            if plain[f]:
                rgb[i, 0] = tex_data[k]
                rgb[i, 1] = tex_data[k + 1]
                rgb[i, 2] = tex_data[k + 2]
                continue
            tr = np.float32(tex_data[k]) / np.float32(255.0)
            tg = np.float32(tex_data[k + 1]) / np.float32(255.0)
            tb = np.float32(tex_data[k + 2]) / np.float32(255.0)
        elif plain[f]:
            rgb[i, 0] = corner_color[f, 0, 0]
            rgb[i, 1] = corner_color[f, 0, 1]
            rgb[i, 2] = corner_color[f, 0, 2]
            continue
        else:
            tr = one
            tg = one
            tb = one
        r = (b0 * corner_color[f, 0, 0] + b1 * corner_color[f, 1, 0] + b2 * corner_color[f, 2, 0]) * tr
        g = (b0 * corner_color[f, 0, 1] + b1 * corner_color[f, 1, 1] + b2 * corner_color[f, 2, 1]) * tg
        b = (b0 * corner_color[f, 0, 2] + b1 * corner_color[f, 1, 2] + b2 * corner_color[f, 2, 2]) * tb
        rgb[i, 0] = min(max(r + 0.5, 0.0), 255.0)
        rgb[i, 1] = min(max(g + 0.5, 0.0), 255.0)
        rgb[i, 2] = min(max(b + 0.5, 0.0), 255.0)
