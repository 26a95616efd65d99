"""Reference agents that learned policies are read against: ``random`` (floor) and ``frontier`` (ceiling) for
coverage, and on the goal tasks the ``shortest-path`` oracle (SPL's check).

They act on an :class:`~eme_nav.env.vector.ExploreVectorEnv` through one small interface, and
:func:`run_episodes` runs whole episodes of any of them (or of a learner wrapped the same way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from eme_nav.agents.frontier import FrontierAgent, FrontierConfig
from eme_nav.agents.random_agent import RandomAgent
from eme_nav.agents.shortest_path import ShortestPathAgent
from eme_nav.env.vector import ExploreVectorEnv

__all__ = [
    "AGENTS",
    "EpisodeResult",
    "FrontierAgent",
    "FrontierConfig",
    "GOAL_AGENTS",
    "RandomAgent",
    "ReferenceAgent",
    "ShortestPathAgent",
    "agents_for",
    "run_episodes",
]


class ReferenceAgent(Protocol):
    """A policy over all envs of a vector env at once."""

    def reset(self, env: ExploreVectorEnv, seed: int | None = None) -> None:
        """Bind to ``env`` after ``env.reset()``; ``seed`` makes a stochastic agent reproducible."""

    def act(self, obs: dict[str, np.ndarray], info: dict) -> np.ndarray:
        """(num_envs,) int64 actions for the current observations and infos (batched, as ``env.step`` returns)."""


#: The agents of every task (exploration and the goal tasks).
AGENTS: dict[str, type[ReferenceAgent]] = {"random": RandomAgent, "frontier": FrontierAgent}
#: The agents of the goal tasks only.
GOAL_AGENTS: dict[str, type[ReferenceAgent]] = {"shortest-path": ShortestPathAgent}


def agents_for(task: str) -> dict[str, type[ReferenceAgent]]:
    """The reference agents that run on ``task``."""
    return AGENTS if task == "explore" else {**AGENTS, **GOAL_AGENTS}


_NAVIGATION = ("success", "spl", "soft_spl", "distance_to_goal", "path_length")


@dataclass(frozen=True)
class EpisodeResult:
    """One finished episode's coverage and, on a goal task, its navigation metrics (NaN on exploration), as the
    ``final_info`` of its last step reports them."""

    env: int  # index of the env in the vector env
    episode: int  # 0-based episode number within that env
    scene: str
    coverage: float  # explored / explorable area
    explored_m2: float
    explorable_m2: float
    steps: int
    success: float = math.nan
    spl: float = math.nan
    soft_spl: float = math.nan
    distance_to_goal: float = math.nan
    path_length: float = math.nan


def run_episodes(
    agent: ReferenceAgent,
    env: ExploreVectorEnv,
    episodes_per_env: int,
    seed: int | None = None,
    progress: bool = False,
) -> list[EpisodeResult]:
    """Run ``episodes_per_env`` whole episodes in every env; results sorted by (env, episode).

    Envs that finish their quota early keep stepping (the vector env steps all of them) but
    their further episodes are not recorded, so every env contributes exactly the same count.
    """
    if episodes_per_env < 1:
        raise ValueError(f"episodes_per_env must be >= 1, got {episodes_per_env}")
    obs, info = env.reset(seed=seed)
    agent.reset(env, seed)
    done = np.zeros(env.num_envs, np.int64)
    results: list[EpisodeResult] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes_per_env * env.num_envs, unit="ep", desc=type(agent).__name__)
    while (done < episodes_per_env).any():
        obs, _, _, _, info = env.step(agent.act(obs, info))
        if "_final_info" not in info:
            continue
        final = info["final_info"]
        for i in np.flatnonzero(info["_final_info"]):
            if done[i] < episodes_per_env:
                results.append(
                    EpisodeResult(
                        env=int(i),
                        episode=int(done[i]),
                        scene=str(final["scene"][i]),
                        coverage=float(final["coverage"][i]),
                        explored_m2=float(final["explored_m2"][i]),
                        explorable_m2=float(final["explorable_m2"][i]),
                        steps=int(final["steps"][i]),
                        **{k: float(final[k][i]) for k in _NAVIGATION if k in final},
                    )
                )
                if bar is not None:
                    bar.update(1)
            done[i] += 1
    if bar is not None:
        bar.close()
    return sorted(results, key=lambda r: (r.env, r.episode))
