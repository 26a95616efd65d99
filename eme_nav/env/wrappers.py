"""Observations in the form off-the-shelf CNN learners expect (Stable-Baselines3 and the like).

Stable-Baselines3 sends a ``Box`` through its CNN only when it is a 3-D uint8 image with bounds
exactly 0..255 (``stable_baselines3.common.preprocessing.is_image_space``), and divides it by
255 itself; anything else is flattened into an MLP. :class:`ImageObservation` turns
``ExploreEnv``'s metric observation into such images plus a pose already in [-1, 1], so
``MultiInputPolicy`` puts a NatureCNN on the views and an MLP on the pose without any custom
feature extractor.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from eme_nav.env.explore import ExploreEnv
from eme_nav.errors import ConfigError

#: The unlabelled category's value in the ``category`` image; labelled ids map into 1..255.
NO_CATEGORY = 0
_GOAL_KEYS = ("pointgoal_with_gps_compass", "objectgoal_onehot")  # the goal tasks' goals, passed through


class ImageObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """``ExploreEnv``'s observation as channel-first uint8 images and a normalised pose.

    Keys:
        image: (4, H, W) uint8: R, G, B, and depth scaled linearly over [0, max_depth] m to
            0..255 (0 also where nothing is hit, as in ``depth``).
        pose: (5,) float32 in [-1, 1]: x, y, z mapped from the current scene's bounding box
            (``ExploreEnv.scene_bounds``; -1 and 1 are its walls, so the scale differs between
            houses), then sin and cos of the yaw (counter-clockwise from +x).
        category: only with ``semantic=True``: (1, H, W) uint8, 0 unlabelled, else
            ``1 + category id mod 255`` (lossless for mpcat40's ids). The instance ids are
            dropped: they are numbered per scene and unbounded, so they mean nothing across houses.
        pointgoal_with_gps_compass / objectgoal_onehot: on PointGoal / ObjectGoal, the goal as the env gives it
            (distance in metres and bearing in radians / the category one-hot), for the MLP.

    Rewards, ``info`` (coverage, explored m², ...) and episode ends pass through unchanged.
    """

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        base = env.unwrapped
        if not isinstance(base, ExploreEnv):
            raise ConfigError(
                f"ImageObservation wraps eme_nav's ExploreEnv (eme_nav/Explore-v0), got {type(base).__name__}"
            )
        camera = base.config.sim.camera
        if not math.isfinite(camera.max_depth):
            raise ConfigError(
                f"ImageObservation scales depth over [0, max_depth]: max_depth must be finite, got {camera.max_depth!r}"
            )
        self._depth_scale = 255.0 / camera.max_depth
        self._base = base
        h, w = camera.height, camera.width
        parts: dict[str, spaces.Space] = {
            "image": spaces.Box(0, 255, (4, h, w), np.uint8),
            "pose": spaces.Box(-1.0, 1.0, (5,), np.float32),
        }
        if base.config.semantic:
            parts["category"] = spaces.Box(0, 255, (1, h, w), np.uint8)
        given = base.observation_space
        assert isinstance(given, spaces.Dict)  # ExploreEnv's, for the type checker
        parts.update({key: given[key] for key in _GOAL_KEYS if key in given.spaces})
        self.observation_space = self._spaces = spaces.Dict(parts)

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        depth = np.rint(np.clip(observation["depth"] * self._depth_scale, 0.0, 255.0)).astype(np.uint8)
        image = np.ascontiguousarray(np.concatenate([observation["rgb"], depth], axis=-1).transpose(2, 0, 1))
        lo, hi = self._base.scene_bounds.astype(np.float64)
        half = (hi - lo) / 2.0
        offset = observation["pose"][:3].astype(np.float64) - (lo + hi) / 2.0
        position = np.divide(offset, half, out=np.zeros(3), where=half > 0)  # a flat scene's z stays 0
        yaw = math.radians(float(observation["pose"][3]))
        pose = np.clip(np.array([*position, math.sin(yaw), math.cos(yaw)], np.float32), -1.0, 1.0)
        out = {"image": image, "pose": pose}
        if "category" in self._spaces.spaces:
            category = observation["category"][..., 0]
            labelled = np.where(category >= 0, 1 + category % 255, NO_CATEGORY).astype(np.uint8)
            out["category"] = labelled[None]
        return {**out, **{key: observation[key] for key in _GOAL_KEYS if key in self._spaces.spaces}}
