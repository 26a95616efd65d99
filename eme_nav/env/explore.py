"""``eme_nav/Explore-v0``: one agent exploring a scene (or a scene drawn from a split) per episode.

The common settings are keywords of the env (``gym.make("eme_nav/Explore-v0", resolution=64,
episode_steps=200)``), so that nobody has to assemble the nested :class:`EnvConfig` by hand; a full
``config=`` is still accepted, and a keyword that disagrees with it is an error rather than a
silent override. The episode length lives in the env (the vector env shares it), so the
registration adds no ``TimeLimit``: ``env.spec.max_episode_steps`` reports the env's own
``episode_steps`` instead.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from numbers import Real
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec

from eme_nav.env.core import EnvConfig, ExploreCore, action_space, observation_space
from eme_nav.errors import ConfigError
from eme_nav.render.camera import CameraConfig
from eme_nav.sim.simulator import SimConfig

#: Side of the square views when neither ``config`` nor ``resolution`` is given: the resolution
#: ``eme-nav train`` trains at, so that a ``gym.make`` env sees what the CLI's agents see.
DEFAULT_RESOLUTION = 64

#: Keyword -> (the kind of value it takes, the :class:`EnvConfig` fields it sets).
KEYWORDS: dict[str, tuple[type, tuple[str, ...]]] = {
    "resolution": (int, ("sim.camera.width", "sim.camera.height")),
    "hfov": (float, ("sim.camera.hfov",)),
    "sensor_height": (float, ("sim.camera.sensor_height",)),
    "max_depth": (float, ("sim.camera.max_depth",)),
    "forward_step": (float, ("sim.actions.forward_step",)),
    "turn_angle": (float, ("sim.actions.turn_angle",)),
    "allow_stop": (bool, ("sim.actions.allow_stop",)),
    "noisy_tv": (bool, ("sim.noisy_tv",)),
    "semantic": (bool, ("semantic",)),
    "episode_steps": (int, ("episode_steps",)),
    "task": (str, ("task.name",)),  # before reward: a goal task's rewards are checked against it
    "success_distance": (float, ("task.success_distance",)),
    "reward": (str, ("reward",)),
}
_KINDS = {int: "an integer", float: "a number", bool: "True or False", str: "a string"}


def _get(config: Any, path: str) -> Any:
    for name in path.split("."):
        config = getattr(config, name)
    return config


def _set(config: Any, path: str, value: Any) -> Any:
    """A copy of the frozen ``config`` with the dotted field ``path`` set (re-validated on the way up)."""
    head, _, rest = path.partition(".")
    return replace(config, **{head: _set(getattr(config, head), rest, value) if rest else value})


def _coerce(keyword: str, value: Any) -> Any:
    """The value as its keyword's type; the ranges are the configs' own checks."""
    kind = KEYWORDS[keyword][0]
    ok = {
        int: isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)),
        float: isinstance(value, Real) and not isinstance(value, (bool, np.bool_)),
        bool: isinstance(value, (bool, np.bool_)),
        str: isinstance(value, str),
    }[kind]
    if not ok:
        raise ConfigError(f"ExploreEnv({keyword}={value!r}): {keyword} must be {_KINDS[kind]}")
    return kind(value)


def _build_config(config: EnvConfig | None, **keywords: Any) -> EnvConfig:
    """``config`` (or the defaults at :data:`DEFAULT_RESOLUTION` px) with the given keywords applied.

    A keyword left at ``None`` is not given. With ``config`` given, a keyword must agree with it:
    two sources for one setting would make it ambiguous which one the episode used.
    """
    camera = CameraConfig(width=DEFAULT_RESOLUTION, height=DEFAULT_RESOLUTION)
    built = config or EnvConfig(sim=SimConfig(camera=camera))
    if config is None and keywords.get("task") not in (None, "explore") and keywords.get("reward") is None:
        keywords = {**keywords, "reward": "dense"}  # a goal task's default: habitat's reward
    for keyword, value in keywords.items():
        if value is None:
            continue
        value = _coerce(keyword, value)
        for path in KEYWORDS[keyword][1]:
            try:
                built = _set(built, path, value)
            except ConfigError as e:
                raise ConfigError(f"ExploreEnv({keyword}={value!r}): {e}") from None
            if isinstance(value, float) and not math.isfinite(value):  # e.g. max_depth=inf, which its config allows
                raise ConfigError(f"ExploreEnv({keyword}={value!r}): {keyword} must be a finite number")
            if config is not None and _get(config, path) != value:
                raise ConfigError(
                    f"ExploreEnv(config=..., {keyword}={value!r}) conflicts with the config's "
                    f"{path}={_get(config, path)!r}: pass the keyword without config=, or change the config "
                    "(dataclasses.replace)"
                )
    return built


class ExploreEnv(gym.Env):
    """Reward-free exploration of indoor scenes.

    Observations: ``rgb`` (H,W,3) uint8, ``depth`` (H,W,1) float32 metres, ``pose``
    (x, y, z, yaw°) in the scene's Z-up frame, and with ``semantic=True`` ``semantic``
    (instance ids) and ``category`` (H,W,1) int32. Actions: 0 move_forward, 1 turn_left,
    2 turn_right (3 stop when enabled). Reward 0 unless ``reward="coverage"``. ``info``
    carries coverage ratio, explored m², position, heading and collision. Episodes truncate
    (``truncated=True``) after ``episode_steps`` steps; ``env.spec.max_episode_steps`` says so.

    Settings come either as keywords (:data:`KEYWORDS`: ``resolution`` px, square, default
    :data:`DEFAULT_RESOLUTION` like ``eme-nav train``; ``hfov``, ``sensor_height``,
    ``max_depth``, ``forward_step``, ``turn_angle``, ``allow_stop``, ``noisy_tv``,
    ``semantic``, ``episode_steps``, ``reward``) or as a full ``config``, used as it is (its
    camera defaults to 128 px); a keyword that contradicts ``config`` raises ConfigError.
    For CNN learners such as Stable-Baselines3, wrap the env in
    :class:`eme_nav.env.wrappers.ImageObservation` (docs/sb3.md).

    ``scenes`` may name a habitat dataset split (``"hm3d:val"``, ``"mp3d:train"``) read under
    ``data_root`` (default ``$EME_NAV_DATA``; docs/datasets.md).

    ``reset(options=...)`` accepts ``scene`` (index or path), ``position`` and ``yaw``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    _spec: EnvSpec | None = None

    def __init__(
        self,
        scenes="train",
        config: EnvConfig | None = None,
        render_mode: str | None = None,
        *,
        resolution: int | None = None,
        hfov: float | None = None,
        sensor_height: float | None = None,
        max_depth: float | None = None,
        forward_step: float | None = None,
        turn_angle: float | None = None,
        allow_stop: bool | None = None,
        noisy_tv: bool | None = None,
        semantic: bool | None = None,
        episode_steps: int | None = None,
        task: str | None = None,
        success_distance: float | None = None,
        reward: str | None = None,
        data_root: str | None = None,
        max_steps: int | None = None,
    ):
        if max_steps is not None:  # the keyword's old name (CHANGELOG.md)
            warnings.warn("ExploreEnv(max_steps=...) is deprecated: use episode_steps=...", DeprecationWarning, 2)
            if episode_steps is not None and episode_steps != max_steps:
                raise ConfigError(f"ExploreEnv(max_steps={max_steps}, episode_steps={episode_steps}): give one")
            episode_steps = max_steps
        self.config = _build_config(
            config,
            resolution=resolution,
            hfov=hfov,
            sensor_height=sensor_height,
            max_depth=max_depth,
            forward_step=forward_step,
            turn_angle=turn_angle,
            allow_stop=allow_stop,
            noisy_tv=noisy_tv,
            semantic=semantic,
            episode_steps=episode_steps,
            task=task,
            success_distance=success_distance,
            reward=reward,
        )
        self.core = ExploreCore(scenes, 1, self.config, data_root)
        self.observation_space = observation_space(self.config)
        self.action_space = action_space(self.config)
        self.render_mode = render_mode
        self._last_rgb: np.ndarray | None = None

    @property
    def spec(self) -> EnvSpec | None:
        """The spec ``gym.make`` gave, its ``max_episode_steps`` set to this env's ``episode_steps``."""
        return self._spec

    @spec.setter
    def spec(self, spec: EnvSpec | None) -> None:
        # gym.make assigns a spec with max_episode_steps=None after construction; the env truncates
        # its episodes itself, so the spec reports that length rather than an outer TimeLimit's.
        self._spec = None if spec is None else replace(spec, max_episode_steps=self.config.episode_steps)

    @property
    def scene_bounds(self) -> np.ndarray:
        """``(2, 3)`` min and max corner (metres) of the current episode's scene, e.g. to normalise ``pose``."""
        if not self.core.started:
            raise RuntimeError("call reset() before asking for the scene's bounds")
        return self.core.sim.worlds[self.core.agent(0).world].scene.bounds

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.core.goal_pools.clear()  # a seed repeats its episodes
            if self.core.noise_seed is None:
                self.core.noise_seed = seed
        self.core.reset_agent(0, self.np_random, options)
        views = self.core.observe()
        assert views.rgb is not None  # the core always renders RGB
        self._last_rgb = views.rgb[0]
        return self.core.observation(views, 0), self.core.info(0)

    def step(self, action):
        actions = self.core.check_actions(np.asarray([action]))
        results, ended = self.core.move(actions)
        result = results[0]
        views = self.core.observe()
        self._last_rgb = views.rgb[0]
        terminated = bool(ended[0])
        truncated = bool(self.core.steps[0] >= self.config.episode_steps) and not terminated
        return (
            self.core.observation(views, 0),
            self.core.reward(0, truncated),
            terminated,
            truncated,
            self.core.info(0, result.collided),
        )

    def render(self):
        if self.render_mode == "rgb_array":
            return None if self._last_rgb is None else self._last_rgb.copy()
        return None
