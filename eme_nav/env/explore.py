"""``eme_nav/Explore-v0``: one agent exploring a scene (or a scene drawn from a split) per episode."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from eme_nav.env.core import EnvConfig, ExploreCore, action_space, observation_space


class ExploreEnv(gym.Env):
    """Reward-free exploration of indoor scenes.

    Observations: ``rgb`` (H,W,3) uint8, ``depth`` (H,W,1) float32 metres, ``pose``
    (x, y, z, yaw°) in the scene's Z-up frame, and with ``semantic=True`` ``semantic``
    (instance ids) and ``category`` (H,W,1) int32. Actions: 0 move_forward, 1 turn_left,
    2 turn_right (3 stop when enabled). Reward 0 unless ``reward="coverage"``. ``info``
    carries coverage ratio, explored m², position, heading and collision.

    ``reset(options=...)`` accepts ``scene`` (index or path), ``position`` and ``yaw``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenes="train", config: EnvConfig | None = None, render_mode: str | None = None):
        self.config = config or EnvConfig()
        self.core = ExploreCore(scenes, 1, self.config)
        self.observation_space = observation_space(self.config)
        self.action_space = action_space(self.config)
        self.render_mode = render_mode
        self._last_rgb: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None and self.core.noise_seed is None:
            self.core.noise_seed = seed
        self.core.reset_agent(0, self.np_random, options)
        views = self.core.observe()
        self._last_rgb = views.rgb[0]
        return self.core.observation(views, 0), self.core.info(0)

    def step(self, action):
        actions = self.core.check_actions(np.asarray([action]))
        result = self.core.sim.move(actions)[0]
        self.core.steps[0] += 1
        views = self.core.observe()
        self._last_rgb = views.rgb[0]
        terminated = bool(result.stopped)
        truncated = bool(self.core.steps[0] >= self.config.max_steps) and not terminated
        return self.core.observation(views, 0), self.core.reward(0), terminated, truncated, self.core.info(0, result.collided)

    def render(self):
        if self.render_mode == "rgb_array":
            return None if self._last_rgb is None else self._last_rgb.copy()
        return None
