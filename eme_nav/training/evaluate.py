"""Coverage of an agent — a trained checkpoint or a reference agent — on scenes it has not seen.

Every scene gets ``episodes`` simultaneous episodes (one vector env of that many agents, no
auto-reset, so each agent's path and explored map are still there to be drawn at the end).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from eme_nav.agents import AGENTS
from eme_nav.env.core import EnvConfig
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.errors import ConfigError
from eme_nav.rl.encoder import obs_to_tensor
from eme_nav.scene.catalog import list_scenes
from eme_nav.training.train import TrainConfig, build_policy, write_json_atomic
from eme_nav.viz.topdown import topdown_image, write_png


class PolicyAgent:
    """A trained checkpoint acting through the reference agents' interface (actions sampled)."""

    def __init__(self, checkpoint: str | Path):
        path = Path(checkpoint)
        if not path.is_file():
            raise ConfigError(f"checkpoint not found: {path} (train one with `eme-nav train ... --out RUN`; it is RUN/ckpt.pt)")
        try:
            state = torch.load(path, weights_only=False, map_location="cpu")
            self.config = TrainConfig.from_json(state["config"])
            self.policy = build_policy(self.config, int(state["num_actions"]))
            self.policy.load_state_dict(state["policy"])
        except (KeyError, RuntimeError, EOFError, ValueError) as exc:
            raise ConfigError(f"{path} is not an eme-nav checkpoint ({exc})") from exc
        self.policy.eval()
        self.steps = int(state["global_step"])
        self._encoder = self.config.encoder_config()

    def reset(self, env: ExploreVectorEnv, seed: int | None = None) -> None:
        self._generator = torch.Generator().manual_seed(0 if seed is None else seed)
        self._hidden = self.policy.initial_hidden(env.num_envs)
        self._start = torch.ones(env.num_envs, dtype=torch.bool)

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray], info: dict) -> np.ndarray:
        x = obs_to_tensor(obs, self._encoder)
        action, _, _, _, self._hidden = self.policy.act(x, self._hidden, self._start, self._generator)
        self._start = torch.zeros_like(self._start)
        return action.numpy()


@dataclass(frozen=True)
class Episode:
    scene: str
    index: int
    coverage: float
    explored_m2: float
    explorable_m2: float
    steps: int
    collisions: int
    curve: list[float]  # coverage after each step (index 0: after the first view)


def make_agent(checkpoint: str | Path | None, agent: str | None):
    """The agent to evaluate and the env config it needs (a checkpoint fixes the resolution)."""
    if (checkpoint is None) == (agent is None):
        raise ConfigError("give exactly one of --checkpoint CKPT or --agent random|frontier")
    if checkpoint is not None:
        policy = PolicyAgent(checkpoint)
        return policy, policy.config.env_config()
    if agent not in AGENTS:
        raise ConfigError(f"unknown agent {agent!r}: choose one of {', '.join(AGENTS)}")
    return AGENTS[agent](), TrainConfig().env_config()


def evaluate(agent, scenes, episodes: int, seed: int, env_config: EnvConfig, out: str | Path | None = None,
             progress: bool = True, episode_steps: int | None = None, noisy_tv: bool = False) -> dict:
    """Per-scene and overall coverage ratio and explored m² (mean ± std over episodes)."""
    if episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {episodes}")
    if episode_steps is not None:
        env_config = replace(env_config, max_steps=episode_steps)
    if noisy_tv:
        env_config = replace(env_config, sim=replace(env_config.sim, noisy_tv=True))
    paths = list_scenes(scenes)
    out = Path(out) if out is not None else None
    episodes_out: list[Episode] = []
    bar = tqdm(total=len(paths) * env_config.max_steps, unit="step", desc="eval", disable=not progress)
    for k, scene in enumerate(paths):
        env = ExploreVectorEnv(episodes, scene, env_config, autoreset=False)
        obs, info = env.reset(seed=seed + k)
        agent.reset(env, seed + k)
        curves = [info["coverage"]]
        for _ in range(env_config.max_steps):
            obs, _, _, _, info = env.step(agent.act(obs, info))
            curves.append(info["coverage"])
            bar.update()
        curves = np.stack(curves, 1)
        for i, a in enumerate(env.core.sim.agents):
            episodes_out.append(Episode(str(scene), i, float(info["coverage"][i]), float(info["explored_m2"][i]),
                                        float(info["explorable_m2"][i]), a.steps, a.collisions,
                                        [round(float(c), 4) for c in curves[i]]))
            if out is not None:
                nav = env.core.sim.worlds[a.world].navmap
                image = topdown_image(nav, a.state.storey, a.coverage.explored(0), np.array(a.path), nav.explorable_mask(a.start))
                write_png(out / "maps" / f"{scene.parent.name}_ep{i}.png", image)
    bar.close()
    result = summarize(episodes_out)
    result.update(seed=seed, episodes_per_scene=episodes, episode_steps=env_config.max_steps, noisy_tv=noisy_tv)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(result, out / "eval.json")
    return result


def _mean_std(values: list[float]) -> dict[str, float]:
    return {"mean": round(float(np.mean(values)), 4), "std": round(float(np.std(values)), 4)}


def summarize(episodes: list[Episode]) -> dict:
    scenes = sorted({e.scene for e in episodes})
    per_scene = {
        s: {"coverage": _mean_std([e.coverage for e in episodes if e.scene == s]),
            "explored_m2": _mean_std([e.explored_m2 for e in episodes if e.scene == s]),
            "episodes": sum(e.scene == s for e in episodes)}
        for s in scenes
    }
    return {
        "overall": {"coverage": _mean_std([e.coverage for e in episodes]),
                    "explored_m2": _mean_std([e.explored_m2 for e in episodes]), "episodes": len(episodes)},
        "per_scene": per_scene,
        "episodes": [asdict(e) for e in episodes],
    }
