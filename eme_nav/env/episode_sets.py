"""Fixed episode sets for the goal tasks: drawn per scene from a seed and a difficulty, in habitat's format.

One file of episodes runs the same here and in habitat-lab (:func:`eme_nav.scene.episodes.write_episodes`).
Each scene's episodes come from their own random stream (the seed and the scene's place in the list), so a
scene's episodes do not change when another scene is added. ObjectNav goals carry their view points on a
0.1 m lattice (every other cell of the 5 cm grid): within habitat's 0.1 m success distance of one of them
is the whole region the dense cells make, in a quarter of the file.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from eme_nav.env.tasks import TaskConfig, draw_episode
from eme_nav.scene.catalog import list_scenes
from eme_nav.scene.datasets import scene_id
from eme_nav.scene.episodes import GoalObject, NavEpisode
from eme_nav.sim.simulator import SimConfig, World


def generate_episodes(
    scenes, task: TaskConfig, per_scene: int, seed: int, sim: SimConfig = SimConfig(), data_root: str | None = None
) -> tuple[list[NavEpisode], dict[str, Path]]:
    """``per_scene`` episodes of ``task`` on each scene of ``scenes``, and each scene id's mesh."""
    if not task.goal:
        raise ValueError("episode sets are for the goal tasks (pointgoal, objectgoal)")
    paths = list_scenes(scenes, data_root)
    task = replace(task, goal_reuse=1)  # habitat's own draw: a fresh goal for every episode of a set
    episodes: list[NavEpisode] = []
    for k, path in enumerate(paths):
        world = World.load(path, sim)
        rng = np.random.default_rng([seed, k])
        for n in range(per_scene):
            drawn = draw_episode(world, task, rng, {})
            start = drawn.position if drawn.position is not None else world.navmap.sample_navigable_point(rng)
            yaw = drawn.yaw if drawn.yaw is not None else float(rng.uniform(0.0, 360.0))
            goal = drawn.goal
            common: dict = dict(geodesic_distance=round(goal.start_distance, 4))
            if goal.goal is not None:
                euclid = round(float(np.linalg.norm(goal.goal - start)), 4)
                extra: dict = dict(goal=_point(goal.goal), success_distance=task.stop_within, euclidean_distance=euclid)
            else:
                assert goal.category is not None  # an ObjectGoal episode
                extra = dict(object_category=goal.category, objects=_objects(world, goal.category, goal.field.storey))
            episodes.append(NavEpisode(f"{scene_id(path)}_{n}", scene_id(path), _point(start), round(yaw, 4),
                                       **common, **extra))  # fmt: skip
    return episodes, {scene_id(p): p for p in paths}


def _point(p) -> tuple[float, float, float]:
    x, y, z = (round(float(c), 4) for c in p)
    return (x, y, z)


def _objects(world: World, category: str, storey: int) -> tuple[GoalObject, ...]:
    """The category's objects on the storey, their view points on the 0.1 m lattice."""
    nav = world.navmap
    out = []
    for g in world.object_goals(category):
        if g.storey != storey:
            continue
        cells = g.view_cells[(g.view_cells[:, 0] % 2 == 0) & (g.view_cells[:, 1] % 2 == 0)]
        cells = cells if len(cells) else g.view_cells[:1]
        heights = nav.storeys[storey].height[cells[:, 0], cells[:, 1]]
        views = tuple(_point((*xy, z)) for xy, z in zip(nav.cell_to_world(cells), heights))
        out.append(GoalObject(str(g.instance), category, _point(g.centre), views))
    return tuple(out)
