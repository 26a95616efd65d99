"""Stable-Baselines3 as a client of ``eme_nav/Explore-v0`` on the shipped houses: keywords, spec, images, PPO."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first
from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN

import eme_nav  # noqa: F401  (registers the ids)
from eme_nav.cli import build_parser
from eme_nav.cli.train import config_from_args
from eme_nav.env.core import EnvConfig
from eme_nav.env.explore import DEFAULT_RESOLUTION, ExploreEnv
from eme_nav.env.wrappers import ImageObservation
from eme_nav.errors import ConfigError
from eme_nav.rl.hardware import torch_threads
from eme_nav.training.config import TrainConfig

HOUSE = Path(__file__).resolve().parents[1] / "scenes" / "train" / "train_000"
ID = "eme_nav/Explore-v0"


def _sb3_warnings(caught: list[warnings.WarningMessage]) -> list[str]:
    return [str(w.message) for w in caught if "stable_baselines3" in w.filename]


def test_default_resolution_is_the_cli_training_default():
    trained = config_from_args(build_parser().parse_args(["train", "--out", "x"]))  # `eme-nav train`'s settings
    assert DEFAULT_RESOLUTION == trained.env.resolution == TrainConfig().env.resolution
    env = gym.make(ID, scenes=HOUSE)
    assert set(env.observation_space.spaces) == {"rgb", "depth", "pose"}  # the default observation is unchanged
    assert env.observation_space["rgb"].shape == (DEFAULT_RESOLUTION, DEFAULT_RESOLUTION, 3)


def test_gym_make_keywords_build_the_nested_config():
    env = gym.make(
        ID,
        scenes=HOUSE,
        resolution=40,
        hfov=70,
        sensor_height=1.0,
        max_depth=5,
        forward_step=0.5,
        turn_angle=30,
        allow_stop=True,
        noisy_tv=True,
        semantic=True,
        episode_steps=30,
        reward="coverage",
    )
    config = env.unwrapped.config
    cam = config.sim.camera
    assert (cam.width, cam.height, cam.hfov, cam.sensor_height, cam.max_depth) == (40, 40, 70.0, 1.0, 5.0)
    assert config.sim.coverage.hfov == 70.0 and config.sim.coverage.sensor_height == 1.0  # coverage follows the camera
    assert (config.sim.actions.forward_step, config.sim.actions.turn_angle, config.sim.actions.allow_stop) == (
        0.5,
        30.0,
        True,
    )
    assert config.sim.noisy_tv and config.semantic and config.episode_steps == 30 and config.reward == "coverage"
    assert env.observation_space["category"].shape == (40, 40, 1) and env.action_space.n == 4


def test_a_keyword_that_contradicts_config_is_an_error_naming_it():
    with pytest.raises(ConfigError, match=r"resolution=64.*sim\.camera\.width=128"):
        gym.make(ID, scenes=HOUSE, config=EnvConfig(), resolution=64)
    with pytest.raises(ConfigError, match=r"reward='coverage'.*reward='none'"):
        ExploreEnv(HOUSE, EnvConfig(), reward="coverage")
    env = ExploreEnv(HOUSE, EnvConfig(episode_steps=20), episode_steps=20, resolution=128)  # agreeing keywords are fine
    assert env.config == EnvConfig(episode_steps=20)


@pytest.mark.parametrize(
    ("keyword", "value", "says"),
    [
        ("resolution", 0, r"resolution=0\).*\[1, 4096\]"),
        ("resolution", 64.5, r"resolution=64.5\).*an integer"),
        ("hfov", float("nan"), r"hfov=nan\).*\[1, 170\]"),
        ("max_depth", float("inf"), r"max_depth=inf\).*finite"),
        ("hfov", 180.0, r"hfov=180.0\).*\[1, 170\]"),
        ("sensor_height", -1.0, r"sensor_height=-1.0\).*\(0, 5\]"),
        ("episode_steps", 0, r"episode_steps=0\).*episode_steps.*(>= ?1|positive)"),
        ("reward", "extrinsic", r"reward='extrinsic'\).*none, coverage"),
        ("semantic", "yes", r"semantic='yes'\).*True or False"),
    ],
)
def test_bad_keyword_values_name_the_keyword_and_the_valid_range(keyword, value, says):
    with pytest.raises(ConfigError, match=says):
        gym.make(ID, scenes=HOUSE, **{keyword: value})


def test_spec_reports_the_episode_length():
    assert gym.make(ID, scenes=HOUSE).spec.max_episode_steps == 500
    assert gym.make(ID, scenes=HOUSE, episode_steps=30).spec.max_episode_steps == 30
    assert gym.make(ID, scenes=HOUSE, config=EnvConfig(episode_steps=20)).spec.max_episode_steps == 20
    wrapped = ImageObservation(gym.make(ID, scenes=HOUSE, episode_steps=30))
    assert wrapped.spec.max_episode_steps == 30
    remade = gym.make(wrapped.spec)  # the wrapper is part of the spec, so the spec recreates it
    assert isinstance(remade, ImageObservation) and remade.observation_space == wrapped.observation_space


def test_episode_truncates_once_at_episode_steps_with_or_without_a_time_limit():
    env = gym.make(ID, scenes=HOUSE, resolution=36, episode_steps=5)
    remade = gym.make(env.spec)  # the spec's max_episode_steps adds a TimeLimit at the same length
    assert isinstance(remade, gym.wrappers.TimeLimit)
    for e in (env, remade):
        e.reset(seed=0)
        ends = [e.step(1)[2:4] for _ in range(5)]
        assert ends == [(False, False)] * 4 + [(False, True)]
        _, info = e.reset()
        assert info["steps"] == 0


def test_image_observation_is_what_sb3_calls_an_image():
    env = ImageObservation(gym.make(ID, scenes=HOUSE, semantic=True))
    for key in ("image", "category"):
        space = env.observation_space[key]
        assert is_image_space(space, check_channels=True) and is_image_space_channels_first(space)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    assert _sb3_warnings(caught) == []

    base = env.unwrapped
    raw, _ = base.reset(seed=3, options={"yaw": 30.0})
    obs = env.observation(raw)
    assert (obs["image"][:3] == raw["rgb"].transpose(2, 0, 1)).all()
    depth = np.rint(raw["depth"][..., 0] / base.config.sim.camera.max_depth * 255)
    assert np.abs(obs["image"][3].astype(int) - depth).max() == 0
    lo, hi = base.scene_bounds
    assert np.allclose(obs["pose"][:3], 2 * (raw["pose"][:3] - lo) / (hi - lo) - 1, atol=1e-6)
    assert np.allclose(obs["pose"][3:], [math.sin(math.radians(30)), math.cos(math.radians(30))], atol=1e-6)
    labelled = raw["category"][..., 0] >= 0
    assert (obs["category"][0][~labelled] == 0).all() and (
        obs["category"][0][labelled] == raw["category"][..., 0][labelled] + 1
    ).all()


@torch_threads(1)  # a policy this small gains nothing from a second thread, and loses much on shared cores
def test_sb3_ppo_trains_a_cnn_saves_loads_and_evaluates_coverage(tmp_path):
    env = ImageObservation(gym.make(ID, scenes=HOUSE, episode_steps=100))
    model = PPO("MultiInputPolicy", env, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
    extractor = model.policy.features_extractor
    assert isinstance(extractor, CombinedExtractor) and isinstance(extractor.extractors["image"], NatureCNN)
    assert isinstance(extractor.extractors["pose"], torch.nn.Flatten)
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(192)
    assert model.num_timesteps == 192
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))

    model.save(tmp_path / "ppo")
    loaded = PPO.load(tmp_path / "ppo", env=env, device="cpu")
    obs, info = env.reset(seed=1)
    start = info["coverage"]
    for _ in range(10):
        action, _ = loaded.predict(obs, deterministic=True)
        assert action == model.predict(obs, deterministic=True)[0]
        obs, _, terminated, truncated, info = env.step(action)
    assert start <= info["coverage"] <= 1 and not (terminated or truncated)


def test_image_observation_wraps_only_explore_env():
    with pytest.raises(ConfigError, match="ExploreEnv"):
        ImageObservation(gym.make("CartPole-v1"))


def test_the_old_max_steps_keyword_still_sets_the_episode_length_with_a_warning():
    with pytest.warns(DeprecationWarning, match="episode_steps"):
        env = gym.make(ID, scenes=HOUSE, resolution=36, max_steps=7)
    assert env.unwrapped.config.episode_steps == 7 and env.spec.max_episode_steps == 7
    with pytest.raises(ConfigError, match="give one"):
        ExploreEnv(HOUSE, max_steps=7, episode_steps=8)


@pytest.mark.parametrize("task_id, goal_key", [("eme_nav/PointNav-v0", "pointgoal_with_gps_compass"),
                                               ("eme_nav/ObjectNav-v0", "objectgoal_onehot")])  # fmt: skip
def test_sb3_trains_on_the_goal_tasks_through_the_image_wrapper(task_id, goal_key):
    env = ImageObservation(gym.make(task_id, scenes=HOUSE, episode_steps=50))
    check_env(env)
    model = PPO("MultiInputPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    assert isinstance(model.policy.features_extractor.extractors[goal_key], torch.nn.Flatten)
    assert model.action_space.n == 4  # STOP
    model.learn(32)
    assert model.num_timesteps == 32
