"""ObjectNav's goals: a category's instances in a scene and the navigable cells from which each is seen.

Habitat's ObjectNav episodes list, for every goal object, ``view_points``: navigable agent
positions near the object from which it is visible; success is STOP within 0.1 m of one, and the
distance to the goal is the geodesic distance to the nearest. We make them the same way on the
grid: the navigable cells of the object's storey within ``radius`` (1 m, ObjectNav's success
radius as Batra et al. 2020 "ObjectNav Revisited" define it) of the object's surface, seen from the
camera's height, from which a ray reaches the object unobstructed (one batched cast per object).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from eme_nav.scene.accel import RayCaster
from eme_nav.scene.mesh import Scene
from eme_nav.scene.navmap import NavMap

#: The 21 goal categories of habitat's MP3D ObjectNav task, in its task-id order (mpcat40 names).
OBJECTNAV_CATEGORIES = (
    "chair", "table", "picture", "cabinet", "cushion", "sofa", "bed", "chest_of_drawers", "plant", "sink", "toilet",
    "stool", "towel", "tv_monitor", "shower", "bathtub", "counter", "fireplace", "gym_equipment", "seating", "clothes",
)  # fmt: skip


@dataclass(frozen=True)
class ObjectGoal:
    """One goal instance: its id, category, centre (mesh frame) and view-point cells (on ``storey``)."""

    instance: int
    category: str
    centre: np.ndarray
    storey: int
    view_cells: np.ndarray  # (K, 2) rows and columns


def instances_of(scene: Scene, category: str) -> list[int]:
    """The scene's instance ids of ``category`` (by name), sorted."""
    return sorted(i for i, c in scene.instance_category.items() if scene.category_names.get(c) == category)


def object_goal(
    scene: Scene,
    navmap: NavMap,
    caster: RayCaster,
    instance: int,
    eye_height: float = 1.25,
    radius: float = 1.0,
    samples: int = 24,
) -> ObjectGoal | None:
    """The goal made of instance ``instance``, or None when no navigable cell sees it (an object inside a
    wall, or on no storey the agent reaches)."""
    faces = np.flatnonzero(scene.face_instance == instance)
    if faces.size == 0:
        return None
    corners = scene.vertices[scene.faces[faces]].astype(np.float64)  # (F, 3, 3)
    surface = np.concatenate([corners.reshape(-1, 3), corners.mean(1)])
    storey = _storey_below(navmap, float(surface[:, 2].min()))
    if storey is None:
        return None
    s = navmap.storeys[storey]
    rows, cols = np.nonzero(s.navigable)
    centres = navmap.cell_to_world(np.stack([rows, cols], axis=1))
    near, _ = cKDTree(surface[:, :2]).query(centres, distance_upper_bound=radius)
    keep = np.isfinite(near)
    rows, cols, centres = rows[keep], cols[keep], centres[keep]
    if rows.size == 0:
        return None
    # sight lines from the eye to points spread over the object's faces (centroids, the largest first)
    area = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    targets = corners.mean(1)[np.argsort(-area, kind="stable")[:samples]]
    eyes = np.column_stack([centres, s.height[rows, cols] + eye_height])
    seen = _sees(caster, scene, eyes, targets, instance)
    if not seen.any():
        return None
    category = scene.category_names[scene.instance_category[instance]]
    return ObjectGoal(instance, category, surface.mean(0), storey, np.stack([rows[seen], cols[seen]], axis=1))


def _storey_below(navmap: NavMap, z: float) -> int | None:
    """The storey an object standing at height ``z`` is on: the highest floor at most 0.5 m above its bottom."""
    below = [s for s in navmap.storeys if s.floor_height <= z + 0.5]
    return max(below, key=lambda s: s.floor_height).index if below else None


def _sees(caster: RayCaster, scene: Scene, eyes: np.ndarray, targets: np.ndarray, instance: int) -> np.ndarray:
    """Whether each eye's ray to some target first hits the object (or nothing before it)."""
    d = targets[None, :, :] - eyes[:, None, :]  # (E, T, 3)
    rays = np.concatenate([np.broadcast_to(eyes[:, None, :], d.shape), d], axis=-1).astype(np.float32)
    hits = caster.cast(rays.reshape(-1, 6))
    face = hits.face.reshape(d.shape[:2])
    reached = (hits.t.reshape(d.shape[:2]) >= 1.0 - 1e-3) | (face >= 0) & (
        scene.face_instance[np.maximum(face, 0)] == instance
    )
    return reached.any(axis=1)
