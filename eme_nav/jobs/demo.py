"""The README's main job, on shipped scenes: look around, train EME briefly, evaluate on an unseen house.

Writes what people look at: the first views, the training curve, coverage over an episode for
the trained agent against the random one, and top-down maps of their episodes.
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from eme_nav.agents import RandomAgent
from eme_nav.env.explore import ExploreEnv
from eme_nav.errors import ConfigError
from eme_nav.records import to_json
from eme_nav.rl.hardware import Hardware
from eme_nav.scene.catalog import list_scenes
from eme_nav.training.config import BonusSettings, EvalSettings, RunSettings, TrainConfig
from eme_nav.training.evaluate import PolicyAgent, evaluate
from eme_nav.training.run_folder import read_metrics, write_json_atomic
from eme_nav.training.train import train
from eme_nav.viz.plots import plot_curves, plot_interval_curves, save_figure
from eme_nav.viz.topdown import write_png
from eme_nav.viz.views import depth_figure, semantic_figure

VIEW_PIXELS = 256  # the first views' camera: pictures to look at, not the policy's 64 px input


def run_demo(
    out: Path,
    train_steps: int = 16_384,
    episodes: int = 2,
    seed: int = 0,
    scene: str | None = None,
    resume: bool = False,
    hardware: Hardware = Hardware(),
    overwrite: bool = False,
) -> dict:
    """The main job (README): first views, a short EME training run, its coverage against random's.
    ``resume`` / ``overwrite`` mean what they mean for ``train`` (an existing demo is refused otherwise)."""
    if episodes < 1 or train_steps < 1:
        raise ConfigError(f"--episodes and --total-steps must be >= 1, got {episodes} and {train_steps}")
    test_scene = list_scenes(scene if scene is not None else "test")[0]
    out.mkdir(parents=True, exist_ok=True)

    info = write_first_views(test_scene, out, seed)
    print(f"1/3 views of {test_scene.parent.name} from {np.round(info['position'], 2).tolist()} -> {out}/first_*.png")

    print(f"2/3 training EME reward-free on the shipped train split for {train_steps} steps")
    config = TrainConfig(bonus=BonusSettings(name="eme"), run=RunSettings(total_steps=train_steps, seed=seed))
    ckpt = train(config, out / "run", resume=resume, hardware=hardware, overwrite=overwrite)

    print(f"3/3 evaluating on {test_scene.parent.name} (never seen in training), {episodes} episodes each")
    settings = EvalSettings(scenes=str(test_scene), episodes=episodes, seed=seed + 1)
    trained = evaluate(PolicyAgent(ckpt, hardware), settings, config.env_config(), out=out / "eval_eme")
    rand = evaluate(RandomAgent(), settings, config.env_config(), out=out / "eval_random")
    curves = {
        f"EME ({train_steps} steps)": np.array([e.curve for e in trained.episodes or []]),
        "random": np.array([e.curve for e in rand.episodes or []]),
    }
    plot_curves(
        curves,
        out / "coverage.png",
        "step",
        "coverage ratio",
        f"coverage on unseen {test_scene.parent.name}",
        runs="episodes",
    )
    rows = read_metrics(out / "run")
    ended = [r for r in rows if r["episode_coverage"] not in ("", "nan")]  # updates in which episodes finished
    if ended:
        steps = np.array([int(r["global_step"]) for r in ended])
        mean = np.array([float(r["episode_coverage"]) for r in ended])
        std = np.array([float(r["episode_coverage_std"]) for r in ended])
        plot_interval_curves(
            {"finished training episodes (mean, band ± 1 std over the envs)": (steps, mean, mean - std, mean + std)},
            out / "training.png",
            "environment steps",
            "coverage ratio at the episode's end",
            f"EME training on the train split ({train_steps:,} steps)",
        )
    else:  # a run shorter than one episode: what the episodes in progress have covered so far
        plot_curves(
            {"episodes in progress (none has finished yet)": np.array([[float(r["coverage_now"]) for r in rows]])},
            out / "training.png",
            "environment steps",
            "coverage ratio so far",
            f"EME training on the train split ({train_steps:,} steps)",
            x={"episodes in progress (none has finished yet)": np.array([int(r["global_step"]) for r in rows])},
        )
    first_map = sorted((out / "eval_eme" / "maps").glob("*.png"))[0]
    shutil.copyfile(first_map, out / "topdown.png")
    summary = {
        "test_scene": str(test_scene),
        "train_steps": train_steps,
        "eme": to_json(trained.overall),
        "random": to_json(rand.overall),
    }
    write_json_atomic(summary, out / "summary.json")
    e, r = trained.overall, rand.overall
    print(
        f"coverage on {test_scene.parent.name}: EME {e.coverage.mean:.3f} ± {e.coverage.std:.3f} "
        f"({e.explored_m2.mean:.1f} m²), random {r.coverage.mean:.3f} ± {r.coverage.std:.3f} "
        f"({r.explored_m2.mean:.1f} m²)"
    )
    print(f"wrote {out}/coverage.png, training.png, topdown.png, first_*.png, summary.json, run/, eval_*/")
    return summary


def write_first_views(scene: Path, out: Path, seed: int) -> dict:
    """The agent's first view after ``reset(seed)``, from a ``VIEW_PIXELS`` camera: ``first_rgb.png``
    as rendered, ``first_depth.png`` and ``first_semantic.png`` as figures with a colour bar and a
    category legend. Returns the reset's info."""
    env_config = TrainConfig().env_config()
    camera = replace(env_config.sim.camera, width=VIEW_PIXELS, height=VIEW_PIXELS)
    env = ExploreEnv(scene, replace(env_config, semantic=True, sim=replace(env_config.sim, camera=camera)))
    obs, info = env.reset(seed=seed)
    x, y, z, yaw = obs["pose"]
    where = f"{scene.parent.name}, first view\nfrom ({x:.2f}, {y:.2f}, {z:.2f}) m, yaw {yaw:.0f}°"
    write_png(out / "first_rgb.png", obs["rgb"])
    save_figure(depth_figure(obs["depth"][..., 0], camera.max_depth, f"depth\n{where}"), out / "first_depth.png")
    names = env.core.sim.worlds[0].scene.category_names
    save_figure(
        semantic_figure(obs["category"][..., 0], names, f"semantic categories\n{where}"), out / "first_semantic.png"
    )
    return info
