"""ObjectNav's goal objects: view points on an analytic room (distance and occlusion), and on a shipped house."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from meshes import box, room
from test_navmap import CELL

from eme_nav.scene.accel import RayCaster
from eme_nav.scene.mesh import Scene
from eme_nav.scene.navmap import build_navmap
from eme_nav.sim.object_goals import OBJECTNAV_CATEGORIES, instances_of, object_goal

CHAIR = 7


def _room_with_a_chair() -> Scene:
    """A 6 x 3 m room; a 0.4 m chair (instance 7) at (1.5, 1.5); a 2.5 m screen at x 2.0-2.1 beside it, y 1.1-1.9."""
    parts = room(0, 0, 6, 3) + [box((2.0, 1.1, 0.0), (2.1, 1.9, 2.5))]
    chair = box((1.3, 1.3, 0.0), (1.7, 1.7, 0.45))
    m = trimesh.util.concatenate([*parts, chair])
    f = len(m.faces)
    instance = np.full(f, -1, np.int32)
    instance[f - len(chair.faces) :] = CHAIR
    return Scene(Path("room.glb"), m.vertices.astype(np.float32), m.faces.astype(np.int32),
                 np.zeros((f, 3, 2), np.float32), np.full((f, 3, 3), 200, np.uint8), np.full(f, -1, np.int32), [],
                 instance, instance_category={CHAIR: 3}, category_names={3: "chair"})  # fmt: skip


def test_view_points_are_the_cells_within_a_metre_that_see_the_object():
    scene = _room_with_a_chair()
    caster = RayCaster(scene.vertices, scene.faces)
    nav = build_navmap(scene.vertices, scene.faces, caster)
    assert instances_of(scene, "chair") == [CHAIR] and instances_of(scene, "bed") == []
    goal = object_goal(scene, nav, caster, CHAIR)
    assert goal is not None and goal.category == "chair" and goal.storey == 0
    xy = nav.cell_to_world(goal.view_cells)
    gap = np.maximum(np.abs(xy - 1.5) - 0.2, 0.0)  # per axis: how far outside the chair's footprint
    assert np.hypot(gap[:, 0], gap[:, 1]).max() <= 1.0 + CELL
    assert nav.storeys[0].navigable[goal.view_cells[:, 0], goal.view_cells[:, 1]].all()
    # in front of the screen (its chair side) the cells see the chair; right behind it, within the metre, none does
    assert np.any((xy[:, 0] < 1.9) & (np.abs(xy[:, 1] - 1.5) < 0.2))
    behind = (xy[:, 0] > 2.25) & (np.abs(xy[:, 1] - 1.5) < 0.1)
    assert not behind.any()
    within = np.hypot(*np.maximum(np.abs(np.array([2.3, 1.5]) - 1.5) - 0.2, 0.0))
    assert within < 1.0 and nav.is_navigable((2.3, 1.5, 0.0))  # that cell is in range and on the floor: occluded


def test_a_shipped_house_has_goals_of_habitats_categories():
    from eme_nav.scene.catalog import shipped_scenes_dir
    from eme_nav.sim.simulator import World

    world = World.load(shipped_scenes_dir() / "train" / "train_000" / "train_000.glb")
    found = {c: [object_goal(world.scene, world.navmap, world.caster, i) for i in instances_of(world.scene, c)]
             for c in OBJECTNAV_CATEGORIES}  # fmt: skip
    found = {c: [g for g in goals if g is not None] for c, goals in found.items() if goals}
    assert len(found) >= 5 and all(len(g.view_cells) > 50 for goals in found.values() for g in goals)
