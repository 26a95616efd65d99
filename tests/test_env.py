"""The Gymnasium environments on real meshes with the real ray caster."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import eme_nav  # noqa: F401  (registers the ids)
from eme_nav.env.core import EnvConfig
from eme_nav.env.explore import ExploreEnv
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.errors import ActionError, ConfigError, NavigationError
from eme_nav.render.camera import CameraConfig
from eme_nav.sim.simulator import SimConfig

SHARED = Path(__file__).resolve().parents[2] / "shared" / "scenes"


def small(**kw) -> EnvConfig:
    sim = SimConfig(camera=CameraConfig(width=32, height=32), **kw.pop("sim", {}))
    return EnvConfig(sim=sim, **kw)


def test_env_checker_passes(two_rooms):
    env = ExploreEnv(two_rooms, small(episode_steps=20))
    check_env(env, skip_render_check=False)


def test_env_checker_passes_with_semantics_and_stop(two_rooms):
    from eme_nav.sim.agent import ActionConfig

    env = ExploreEnv(two_rooms, small(semantic=True, sim={"actions": ActionConfig(allow_stop=True)}))
    check_env(env)
    obs, _ = env.reset(seed=1)
    assert set(obs) == {"rgb", "depth", "pose", "semantic", "category"}
    assert obs["semantic"].dtype == np.int32 and (obs["semantic"] >= 0).any()
    _, _, terminated, truncated, _ = env.step(3)
    assert terminated and not truncated


def test_registered_id_makes_the_env(two_rooms):
    env = gym.make("eme_nav/Explore-v0", scenes=two_rooms, config=small())
    obs, info = env.reset(seed=0)
    assert obs["rgb"].shape == (32, 32, 3)
    assert 0.0 < info["coverage"] <= 1.0


def test_episode_truncates_at_episode_steps_and_reward_free(two_rooms):
    env = ExploreEnv(two_rooms, small(episode_steps=7))
    env.reset(seed=0)
    for t in range(7):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert reward == 0.0 and not terminated
        assert truncated == (t == 6)
    for key in ("coverage", "explored_m2", "position", "heading", "collision"):
        assert key in info


def test_coverage_reward_is_new_area(two_rooms):
    env = ExploreEnv(two_rooms, small(reward="coverage"))
    _, info0 = env.reset(seed=3)
    total = 0.0
    for _ in range(30):
        _, reward, _, _, info = env.step(0)
        assert reward >= 0.0
        total += reward
    assert total == pytest.approx(info["explored_m2"] - info0["explored_m2"])
    assert total > 0


def test_same_seed_same_trajectory(two_rooms):
    def run(seed):
        env = ExploreEnv(two_rooms, small())
        env.reset(seed=seed)
        env.action_space.seed(seed)
        poses = []
        for _ in range(60):
            obs, *_ = env.step(env.action_space.sample())
            poses.append(obs["pose"])
        return np.array(poses)

    assert np.array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_reset_options_place_the_agent(two_rooms):
    env = ExploreEnv(two_rooms, small())
    obs, info = env.reset(seed=0, options={"position": [-2.0, 0.0, 0.0], "yaw": 90.0})
    assert np.allclose(obs["pose"], [-2.0, 0.0, 0.0, 90.0], atol=1e-5)
    with pytest.raises(NavigationError, match="off the navigable map"):
        env.reset(options={"position": [100.0, 100.0, 0.0]})


def test_unknown_action_is_a_typed_error(two_rooms):
    env = ExploreEnv(two_rooms, small())
    env.reset(seed=0)
    for bad in (7, -1, 1.5):
        with pytest.raises(ActionError, match="unknown action"):
            env.step(bad)


def test_bad_env_config():
    with pytest.raises(ConfigError, match="episode_steps"):
        EnvConfig(episode_steps=0)
    with pytest.raises(ConfigError, match="reward"):
        EnvConfig(reward="extrinsic")


def test_vector_env_batches_and_matches_single_envs(two_rooms):
    n = 3
    vec = ExploreVectorEnv(n, two_rooms, small())
    obs, info = vec.reset(seed=11)
    assert obs["rgb"].shape == (n, 32, 32, 3) and obs["depth"].shape == (n, 32, 32, 1)
    assert vec.observation_space.contains(obs)
    seeds = np.random.SeedSequence(11).spawn(n)
    singles = []
    for i in range(n):
        env = ExploreEnv(two_rooms, small())
        env.np_random = np.random.default_rng(seeds[i])
        env.core.reset_agent(0, env.np_random, None)
        singles.append(env)
    actions = np.random.default_rng(0).integers(0, 3, (40, n))
    for a in actions:
        obs, *_ = vec.step(a)
        for i, env in enumerate(singles):
            o, *_ = env.step(int(a[i]))
            assert np.array_equal(o["pose"], obs["pose"][i])
            assert np.array_equal(o["rgb"], obs["rgb"][i])


def test_vector_autoreset_keeps_the_terminal_observation(two_rooms):
    vec = ExploreVectorEnv(2, two_rooms, small(episode_steps=5))
    vec.reset(seed=0)
    for t in range(5):
        obs, _, terminated, truncated, info = vec.step(np.array([0, 1]))
        if t < 4:
            assert "final_obs" not in info
            last = obs
    assert truncated.all() and not terminated.any()
    assert info["_final_obs"].all()
    for i in range(2):
        final = info["final_obs"][i]
        assert final["rgb"].shape == (32, 32, 3)
        # the terminal observation is the step after `last`, not the new episode's first view
        assert not np.array_equal(final["pose"], obs["pose"][i]) or not np.array_equal(final["rgb"], obs["rgb"][i])
    assert not np.array_equal(info["final_obs"][1]["pose"], last["pose"][1])  # agent 1 turned once more after `last`
    assert info["final_info"]["coverage"].shape == (2,)
    assert (info["steps"] == 0).all() and (info["final_info"]["steps"] == 5).all()
    obs, *_ = vec.step(np.array([0, 0]))  # the new episodes go on
    assert vec.core.steps.tolist() == [1, 1]


def test_noisy_tv_changes_every_step(two_rooms):
    env = ExploreEnv(two_rooms, small(semantic=True, sim={"noisy_tv": True}))
    env.reset(seed=0)
    world = env.core.sim.worlds[0]
    tv = next(k for k, name in world.scene.instance_names.items() if name == "noisy_tv")
    screen = world.scene.vertices[world.scene.faces[world.scene.face_instance == tv]].reshape(-1, 3)
    centre = screen.mean(0)
    normal = np.cross(screen[1] - screen[0], screen[2] - screen[0])
    normal /= np.linalg.norm(normal)
    if world.caster.cast(np.r_[centre + normal * 0.5, -normal][None].astype(np.float32)).t[0] > 0.6:
        normal = -normal  # point into the room
    stand = world.navmap.snap(np.r_[centre[:2] + normal[:2] * 1.5, 0.0])
    yaw = np.degrees(np.arctan2(*(centre[:2] - stand[:2])[::-1]))
    obs, _ = env.reset(options={"position": stand, "yaw": yaw})
    mask = obs["semantic"][..., 0] == tv
    assert mask.sum() > 50, "the screen fills part of the view from 1.5 m in front of it"
    assert (obs["category"][..., 0][mask] == world.scene.instance_category[tv]).all()
    frames = [obs["rgb"][mask]]
    for action in (1, 2):  # turn away and back: same pose, new noise each step
        obs, *_ = env.step(action)
    assert np.array_equal(obs["semantic"][..., 0] == tv, mask)
    frames.append(obs["rgb"][mask])
    assert not np.array_equal(frames[0], frames[1])
    assert frames[1].std() > 40  # noise, not a flat colour

    # the coarse grid of rays that measures "screen in view" agrees with the rendered screen
    sim = env.core.sim
    obs, _ = env.reset(options={"position": stand, "yaw": yaw})
    assert sim.screen_in_view()[0] == pytest.approx(mask.mean(), abs=0.03) and sim.screen_in_view()[0] > 0
    obs, _ = env.reset(options={"position": stand, "yaw": yaw + 180})
    assert not (obs["semantic"][..., 0] == tv).any() and sim.screen_in_view()[0] == 0


@pytest.mark.skipif(not SHARED.exists(), reason="../shared/scenes is not beside the repo")
def test_real_house_vector_env_runs():
    vec = ExploreVectorEnv(4, SHARED / "aws_small_house" / "aws_small_house_collision.glb", small())
    obs, info = vec.reset(seed=0)
    cov = info["coverage"].copy()
    for a in np.random.default_rng(0).integers(0, 3, (50, 4)):
        obs, _, _, _, info = vec.step(a)
        assert (info["coverage"] >= cov - 1e-12).all()
        cov = info["coverage"].copy()
    assert (cov > 0).all() and (cov <= 1).all()


def test_agents_in_different_scenes_share_one_cast_and_see_their_own_scene():
    scenes = ["scenes/test/test_001", "scenes/test/test_004"]
    vec = ExploreVectorEnv(2, scenes, small(semantic=True, sim={"noisy_tv": True}))
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    for i in range(2):
        vec.core.reset_agent(i, rng, {"scene": i})
    sim = vec.core.sim
    casts = []
    for w in sim.worlds:  # count the ray casts of one step
        original = w.caster.cast_raw
        w.caster.cast_raw = lambda rays, original=original: casts.append("world") or original(rays)
    obs, *_ = vec.step(np.array([1, 2]))
    assert casts == [] and sim._combined is not None  # one cast, through the combined scene
    for i in range(2):
        a = sim.agents[i]
        own = sim.worlds[a.world].renderer.render(a.state.position[None], np.array([a.state.yaw_deg]))
        assert np.abs(own.depth[0] - obs["depth"][i, ..., 0]).max() < 1e-3
        assert (own.instance[0] == obs["semantic"][i, ..., 0]).mean() > 0.99
        assert (own.rgb[0] == obs["rgb"][i]).all(-1).mean() > 0.99  # the screens show the same noise too
