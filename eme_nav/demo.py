"""The README's main job: one agent walks an episode in a shipped house; views, coverage and map are written."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from eme_nav.env.core import EnvConfig
from eme_nav.env.explore import ExploreEnv
from eme_nav.scene.catalog import list_scenes
from eme_nav.viz.topdown import colorize_depth, colorize_ids, topdown_image, write_png


def bump_and_turn(rng: np.random.Generator, collided: bool, turns_left: int) -> tuple[int, int]:
    """Walk straight; after a collision turn a random 30-180° one way. Returns (action, turns left)."""
    if turns_left > 0:
        return 1, turns_left - 1
    if collided:
        return 1, int(rng.integers(3, 18))
    return 0, 0


def run_demo(scene: str | None, out: Path, steps: int = 500, seed: int = 0) -> dict:
    scene_path = list_scenes(scene if scene is not None else "test")[0]
    env = ExploreEnv(scene_path, EnvConfig(max_steps=steps, semantic=True))
    obs, info = env.reset(seed=seed)
    out.mkdir(parents=True, exist_ok=True)
    write_png(out / "first_rgb.png", obs["rgb"])
    write_png(out / "first_depth.png", colorize_depth(obs["depth"][..., 0], env.config.sim.camera.max_depth))
    write_png(out / "first_semantic.png", colorize_ids(obs["semantic"][..., 0]))
    print(f"scene {scene_path}\nstart {np.round(info['position'], 2).tolist()}, heading {info['heading']:.0f}°, "
          f"explorable {info['explorable_m2']:.1f} m²")
    rng = np.random.default_rng(seed)
    collided, turns, curve = False, 0, [info["coverage"]]
    with tqdm(total=steps, desc="walking", unit="step") as bar:
        for _ in range(steps):
            action, turns = bump_and_turn(rng, collided, turns)
            obs, _, terminated, truncated, info = env.step(action)
            collided = info["collision"]
            curve.append(info["coverage"])
            bar.set_postfix(coverage=f"{info['coverage']:.3f}")
            bar.update()
            if terminated or truncated:
                break
    agent = env.core.sim.agents[0]
    world = env.core.sim.worlds[agent.world]
    explorable = world.navmap.explorable_mask(agent.start)
    image = topdown_image(world.navmap, agent.state.storey, agent.coverage.explored(0), np.array(agent.path), explorable)
    write_png(out / "topdown.png", image)
    write_png(out / "last_rgb.png", obs["rgb"])
    summary = {
        "scene": str(scene_path),
        "steps": len(curve) - 1,
        "coverage": info["coverage"],
        "explored_m2": info["explored_m2"],
        "explorable_m2": info["explorable_m2"],
        "collisions": agent.collisions,
        "coverage_curve": curve,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"coverage {info['coverage']:.3f} ({info['explored_m2']:.1f} of {info['explorable_m2']:.1f} m²) after "
          f"{summary['steps']} steps, {agent.collisions} collisions\nwrote {out}/topdown.png, first_*.png, last_rgb.png, summary.json")
    return summary
