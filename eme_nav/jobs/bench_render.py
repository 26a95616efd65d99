"""``eme-nav bench render``: the ray-cast sensors' frames/s and memory, side by side in one run.

Measured side by side so that ratios are meaningful on a noisy machine; never timed in unit
tests: the figures go into ``docs/benchmarks.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np

from eme_nav.env.core import EnvConfig
from eme_nav.env.tasks import TaskConfig
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.jobs.timing import interleaved
from eme_nav.render.camera import CameraConfig
from eme_nav.render.renderer import Renderer
from eme_nav.sim.simulator import SimConfig, World

MODES = ("raw_cast", "depth", "rgbd", "rgbd_semantic", "env_step", "pointgoal_step")


def bench_render(
    scene: str | Path, envs: int = 8, sizes: tuple[int, ...] = (128, 256), seconds: float = 2.0, seed: int = 0
) -> dict:
    """Frames/s of the raw Embree cast, depth, RGB-D, RGB-D+semantic, a full env step and a PointGoal step.

    ``raw_cast`` is Embree alone on prebuilt rays; the render modes add ray generation and
    shading; ``env_step`` adds moving, coverage and the Gymnasium plumbing; ``pointgoal_step`` is
    the same step on the PointGoal task (the goal's distance and observation each step, a goal
    field per episode, drawn by habitat's rules at every reset). All renders use poses recorded
    from the env's own random walk, so every mode sees the same kind of view.
    """
    base = World.load(scene, SimConfig())
    rows = []
    for size in sizes:
        camera = CameraConfig(width=size, height=size)
        renderer = Renderer(base.scene, base.caster, camera)
        vec = ExploreVectorEnv(envs, scene, EnvConfig(sim=replace(SimConfig(), camera=camera), semantic=True))
        vec.reset(seed=seed)
        goal_config = EnvConfig(sim=replace(SimConfig(), camera=camera), semantic=True, task=TaskConfig("pointgoal"))
        goals = ExploreVectorEnv(envs, scene, goal_config)
        goals.core.share_worlds(vec.core)
        goals.reset(seed=seed)
        actions = np.random.default_rng(seed).integers(0, 3, (4096, envs))
        # the renders are timed at poses the env's agents really visit
        pose_sets: list[tuple[np.ndarray, np.ndarray]] = []
        for a in actions[:64]:
            obs, *_ = vec.step(a)
            pose_sets.append((obs["pose"][:, :3].astype(np.float64), obs["pose"][:, 3].astype(np.float64)))
        rays = [renderer.rays(p, y).reshape(-1, 6) for p, y in pose_sets]
        k = iter(range(1 << 62))

        def pose() -> tuple[np.ndarray, np.ndarray]:
            return pose_sets[next(k) % len(pose_sets)]

        def raw() -> None:
            base.caster.distance(rays[next(k) % len(rays)])

        def render(rgb: bool, semantic: bool) -> Callable[[], None]:
            def run() -> None:
                renderer.render(*pose(), rgb=rgb, semantic=semantic)

            return run

        def env_step(env: ExploreVectorEnv = vec) -> None:
            env.step(actions[next(k) % len(actions)])

        runs: dict[str, Callable[[], None]] = {
            "raw_cast": raw,
            "depth": render(rgb=False, semantic=False),
            "rgbd": render(rgb=True, semantic=False),
            "rgbd_semantic": render(rgb=True, semantic=True),
            "env_step": env_step,
            "pointgoal_step": partial(env_step, goals),
        }
        rate = interleaved(runs, seconds)
        fps = {name: r * envs for name, r in rate.items()}
        rows.append(
            {
                "size": size,
                "fps": {name: round(v, 1) for name, v in fps.items()},
                "rgbd_semantic_vs_raw": round(fps["rgbd_semantic"] / fps["raw_cast"], 3),
                "env_step_vs_rgbd_semantic": round(fps["env_step"] / fps["rgbd_semantic"], 3),
                "pointgoal_step_cost": round(fps["env_step"] / fps["pointgoal_step"], 3),
            }
        )
        vec.close()
        goals.close()
        del runs, vec, goals  # this size's envs and renders go before the next size's are built
    memory = _memory(scene, envs, seed)
    result = {
        "scene": str(base.scene.path),
        "triangles": base.scene.num_triangles,
        "envs": envs,
        "world_mb": memory["world"],
        "per_env_mb": round((memory["envs"] - memory["env"]) / max(envs - 1, 1), 2),
        "rows": rows,
    }
    result["table"] = _table(result)
    return result


_MEMORY_PROBE = """
import gc, json, sys, numpy as np
from eme_nav.jobs.timing import rss_mb
from eme_nav.env.core import EnvConfig
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.sim.simulator import World
scene, n, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
base = rss_mb()
if n == 0:
    keep = World.load(scene)
else:
    keep = ExploreVectorEnv(n, scene, EnvConfig(semantic=True))
    keep.reset(seed=seed)
    for _ in range(5):
        keep.step(np.zeros(n, np.int64))
gc.collect()
print(json.dumps(rss_mb() - base))
"""


def _memory(scene, envs: int, seed: int) -> dict[str, float]:
    """Resident MB each of: one world; a 1-agent env; an N-agent env — each in a fresh process,
    so that nothing measured earlier in this one is counted."""
    import json
    import subprocess
    import sys

    out = {}
    for key, n in (("world", 0), ("env", 1), ("envs", envs)):
        run = subprocess.run(
            [sys.executable, "-c", _MEMORY_PROBE, str(scene), str(n), str(seed)],
            capture_output=True,
            text=True,
            check=True,
        )
        out[key] = round(json.loads(run.stdout.strip().splitlines()[-1]), 1)
    return out


def _table(r: dict) -> str:
    lines = [
        f"scene {r['scene']} ({r['triangles']:,} triangles), {r['envs']} agents per call",
        f"memory: one world {r['world_mb']} MB resident (scene, textures, BVH, navigable map, renderer), "
        f"{r['per_env_mb']} MB per extra agent",
        "",
        "| size | raw cast | depth | RGB-D | RGB-D+sem | env step | PointGoal step | RGB-D+sem / raw "
        "| env step / RGB-D+sem | PointGoal step's cost x env step |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in r["rows"]:
        f = row["fps"]
        lines.append(
            f"| {row['size']} | {f['raw_cast']:.0f} | {f['depth']:.0f} | {f['rgbd']:.0f} | {f['rgbd_semantic']:.0f} | "
            f"{f['env_step']:.0f} | {f['pointgoal_step']:.0f} | {row['rgbd_semantic_vs_raw']:.2f} | "
            f"{row['env_step_vs_rgbd_semantic']:.2f} | {row['pointgoal_step_cost']:.2f} |"
        )
    lines.append("(frames/s = agent views per second)")
    return "\n".join(lines)
