"""Benchmarks, measured side by side in one run so that ratios are meaningful on a noisy machine.

Never timed in unit tests: ``eme-nav bench ...`` prints the figures that go into
``docs/benchmarks.md``.
"""

from __future__ import annotations

import gc
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np

from eme_nav.env.core import EnvConfig
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.render.camera import CameraConfig
from eme_nav.render.renderer import Renderer
from eme_nav.sim.simulator import SimConfig, World

MODES = ("raw_cast", "depth", "rgbd", "rgbd_semantic", "env_step")


def rss_mb() -> float:
    """Resident memory of this process in MB (Linux /proc; 0 elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def _interleaved(runs: dict[str, Callable[[], None]], seconds: float, rounds: int = 5) -> dict[str, float]:
    """Calls per second of each function, alternating between them in ``rounds`` slices."""
    calls = dict.fromkeys(runs, 0)
    spent = dict.fromkeys(runs, 0.0)
    for fn in runs.values():  # warm-up: JIT compilation, caches
        fn()
    for _ in range(rounds):
        for name, fn in runs.items():
            end = time.perf_counter() + seconds / rounds
            while True:
                t = time.perf_counter()
                fn()
                spent[name] += time.perf_counter() - t
                calls[name] += 1
                if time.perf_counter() >= end:
                    break
    return {name: calls[name] / spent[name] for name in runs}


def bench_render(scene: str | Path, envs: int = 8, sizes: tuple[int, ...] = (128, 256), seconds: float = 2.0, seed: int = 0) -> dict:
    """Frames/s of the raw Embree cast, depth, RGB-D, RGB-D+semantic and a full env step."""
    rss0 = rss_mb()
    base = World.load(scene, SimConfig())
    world_mb = rss_mb() - rss0
    rng = np.random.default_rng(seed)
    pose_sets = [
        (np.stack([base.navmap.sample_navigable_point(rng) for _ in range(envs)]), rng.uniform(0, 360, envs))
        for _ in range(8)
    ]
    rows = []
    for size in sizes:
        camera = CameraConfig(width=size, height=size)
        renderer = Renderer(base.scene, base.caster, camera)
        rays = [renderer.rays(p, y).reshape(-1, 6) for p, y in pose_sets]
        k = iter(range(1 << 62))

        def pose():
            return pose_sets[next(k) % len(pose_sets)]

        def raw():
            base.caster.distance(rays[next(k) % len(rays)])

        gc.collect()
        rss1 = rss_mb()
        vec = ExploreVectorEnv(envs, scene, EnvConfig(sim=replace(SimConfig(), camera=camera), semantic=True))
        vec.reset(seed=seed)
        env_mb = rss_mb() - rss1
        actions = np.random.default_rng(seed).integers(0, 3, (4096, envs))
        runs = {
            "raw_cast": raw,
            "depth": lambda: renderer.render(*pose(), rgb=False, semantic=False),
            "rgbd": lambda: renderer.render(*pose(), rgb=True, semantic=False),
            "rgbd_semantic": lambda: renderer.render(*pose(), rgb=True, semantic=True),
            "env_step": lambda: vec.step(actions[next(k) % len(actions)]),
        }
        rate = _interleaved(runs, seconds)
        fps = {name: r * envs for name, r in rate.items()}
        rows.append({
            "size": size,
            "fps": {name: round(v, 1) for name, v in fps.items()},
            "rgbd_semantic_vs_raw": round(fps["rgbd_semantic"] / fps["raw_cast"], 3),
            "env_step_vs_rgbd_semantic": round(fps["env_step"] / fps["rgbd_semantic"], 3),
            "env_mb_including_its_world": round(env_mb, 1),
        })
        del vec
    result = {
        "scene": str(base.scene.path),
        "triangles": base.scene.num_triangles,
        "envs": envs,
        "world_mb": round(world_mb, 1),
        "per_env_mb": _per_env_mb(scene, envs, seed),
        "rows": rows,
    }
    result["table"] = _table(result)
    return result


def _per_env_mb(scene, envs: int, seed: int) -> float:
    """Memory one more agent costs: RSS of an N-agent env minus a 1-agent env, over N - 1."""
    if envs < 2:
        return 0.0
    sizes = []
    for n in (1, envs):
        gc.collect()
        before = rss_mb()
        vec = ExploreVectorEnv(n, scene, EnvConfig(semantic=True))
        vec.reset(seed=seed)
        for _ in range(3):
            vec.step(np.zeros(n, np.int64))
        sizes.append(rss_mb() - before)
        del vec
    return round((sizes[1] - sizes[0]) / (envs - 1), 2)


def _table(r: dict) -> str:
    lines = [
        f"scene {r['scene']} ({r['triangles']:,} triangles), {r['envs']} agents per call",
        f"memory: world {r['world_mb']} MB (scene + BVH + navigable map), {r['per_env_mb']} MB per extra agent",
        "",
        "| size | raw cast | depth | RGB-D | RGB-D+sem | env step | RGB-D+sem / raw | env step / RGB-D+sem |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in r["rows"]:
        f = row["fps"]
        lines.append(
            f"| {row['size']} | {f['raw_cast']:.0f} | {f['depth']:.0f} | {f['rgbd']:.0f} | {f['rgbd_semantic']:.0f} | "
            f"{f['env_step']:.0f} | {row['rgbd_semantic_vs_raw']:.2f} | {row['env_step_vs_rgbd_semantic']:.2f} |"
        )
    lines.append("(frames/s = agent views per second)")
    return "\n".join(lines)
