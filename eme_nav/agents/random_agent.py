"""Uniformly random actions: the floor that any exploration or navigation policy must beat."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from eme_nav.agents.steering import STOP
from eme_nav.env.vector import ExploreVectorEnv


class RandomAgent:
    """Draws every env's action uniformly from the env's action space, from one seeded Generator.

    With ``allow_stop`` the action space includes ``stop``, so random exploration episodes may end early,
    exactly as a learner with that action space could. On a goal task it is habitat-lab's ``RandomAgent``
    (habitat_baselines/agents/simple_agents.py): a random move or turn, and STOP once within the success
    distance (it reads the true distance), so its successes are the goals it stumbles on.
    """

    def __init__(self) -> None:
        self._rng = np.random.default_rng()
        self._num_envs = 0
        self._num_actions = 0
        self._env: ExploreVectorEnv | None = None

    def reset(self, env: ExploreVectorEnv, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)
        self._num_envs = env.num_envs
        space = env.single_action_space
        if not isinstance(space, spaces.Discrete):  # gymnasium types it as a Space; ours is always Discrete
            raise TypeError(f"RandomAgent needs a Discrete action space, got {space}")
        self._num_actions = int(space.n)
        self._env = env if env.config.task.goal else None

    def act(self, obs: dict[str, np.ndarray], info: dict) -> np.ndarray:
        if self._num_envs == 0:
            raise RuntimeError("call reset(env) before act()")
        if self._env is None:
            return self._rng.integers(self._num_actions, size=self._num_envs, dtype=np.int64)
        actions = self._rng.integers(STOP, size=self._num_envs, dtype=np.int64)  # forward, left, right
        arrived = [g is not None and g.distance <= self._env.config.task.stop_within for g in self._env.core.goals]
        return np.where(arrived, STOP, actions)
