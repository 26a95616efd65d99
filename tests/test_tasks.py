"""The goal tasks (PointGoal, ObjectGoal) on real meshes: spaces, goals, metrics, rewards and bad input."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from test_env import small

import eme_nav  # noqa: F401  (registers the ids)
from eme_nav.env.explore import ExploreEnv
from eme_nav.env.tasks import TaskConfig
from eme_nav.env.vector import ExploreVectorEnv
from eme_nav.errors import ConfigError, NavigationError
from eme_nav.scene.catalog import shipped_scenes_dir
from eme_nav.sim.object_goals import OBJECTNAV_CATEGORIES

HOUSE = shipped_scenes_dir() / "train" / "train_000" / "train_000.glb"
LEFT, RIGHT = (-2.0, -1.0, 0.0), (2.0, -1.0, 0.0)  # the two rooms of two_rooms, the doorway at x = 0, |y| < 0.5


def pointgoal(**kw):
    return small(task=TaskConfig("pointgoal"), reward=kw.pop("reward", "dense"), **kw)


def test_pointgoal_env_passes_the_checker_and_has_stop(two_rooms):
    env = ExploreEnv(two_rooms, pointgoal(episode_steps=20))
    check_env(env, skip_render_check=True)
    assert env.action_space.n == 4 and env.config.sim.actions.allow_stop
    obs, info = env.reset(seed=0)
    assert obs["pointgoal_with_gps_compass"].shape == (2,) and math.isfinite(info["distance_to_goal"])
    made = gym.make("eme_nav/PointNav-v0", scenes=str(two_rooms), resolution=32)
    assert made.unwrapped.config.task.name == "pointgoal" and made.unwrapped.config.reward == "dense"


def test_the_goal_is_observed_in_the_agents_frame_and_measured_geodesically(two_rooms):
    env = ExploreEnv(two_rooms, pointgoal())
    obs, info = env.reset(seed=0, options={"position": LEFT, "yaw": 90.0, "goal": RIGHT})
    rho, phi = obs["pointgoal_with_gps_compass"]
    assert rho == pytest.approx(4.0, abs=0.01) and phi == pytest.approx(-math.pi / 2, abs=1e-3)  # to the right
    # around the doorway's post at (0, -0.5): longer than the straight line
    assert info["distance_to_goal"] > 4.0 and info["distance_to_goal"] == pytest.approx(
        2 * math.hypot(2.0, 0.5 - 0.1) + 0.2, abs=0.15
    )
    obs, reward, terminated, truncated, info2 = env.step(2)  # turn right: now facing the goal (-X is behind)
    assert not terminated and reward == pytest.approx(-0.01)  # no closer, the slack
    obs, reward, *_, info3 = env.step(0)  # forward, towards the goal
    assert info3["distance_to_goal"] < info2["distance_to_goal"] and reward == pytest.approx(
        info2["distance_to_goal"] - info3["distance_to_goal"] - 0.01, abs=1e-6
    )
    assert info3["path_length"] == pytest.approx(0.25, abs=1e-6)
    *_, terminated, truncated, end = env.step(3)  # STOP far from the goal: the episode ends, unsuccessful
    assert terminated and not end["success"] and end["spl"] == 0.0 and 0 < end["soft_spl"] < 0.1


def test_stop_at_the_goal_succeeds_with_spl_one(two_rooms):
    env = ExploreEnv(two_rooms, pointgoal())
    near = (LEFT[0] + 0.1, LEFT[1], 0.0)
    env.reset(seed=0, options={"position": LEFT, "yaw": 0.0, "goal": near})
    *_, reward, terminated, _, info = env.step(3)
    assert terminated and info["success"] and info["spl"] == 1.0 and reward == pytest.approx(2.5 - 0.01)


def test_the_sparse_and_the_eme_script_rewards(two_rooms):
    env = ExploreEnv(two_rooms, pointgoal(reward="sparse"))
    env.reset(seed=0, options={"position": LEFT, "yaw": 0.0, "goal": RIGHT})
    assert [env.step(a)[1] for a in (0, 1, 2)] == [0.0, 0.0, 0.0]
    env = ExploreEnv(two_rooms, pointgoal(reward="eme-script", episode_steps=3))
    assert env.action_space.n == 3  # the script steps habitat-sim, which has no STOP: it cannot end early
    env.reset(seed=0, options={"position": LEFT, "yaw": 0.0, "goal": (LEFT[0] + 0.6, LEFT[1], 0.0)})
    _, reward, terminated, _, info = env.step(0)  # 0.35 m from the goal: within the script's 0.5 m
    assert terminated and info["success"] and reward == pytest.approx(100 - info["distance_to_goal"])
    env.reset(seed=0, options={"position": LEFT, "yaw": 180.0, "goal": RIGHT})
    rewards = [env.step(1)[1:4] for _ in range(3)]
    assert rewards[-1][2] and rewards[-1][0] == pytest.approx(-50 - env.core.goals[0].distance)


def test_drawn_episodes_keep_the_difficulty_and_the_vector_env_reports_the_metrics(two_rooms):
    from eme_nav.sim.navigation import EpisodeRules

    rules = EpisodeRules(min_geodesic=3.0, max_geodesic=6.0)
    config = small(task=TaskConfig("pointgoal", episodes=rules), reward="dense", episode_steps=4)
    envs = ExploreVectorEnv(3, two_rooms, config)
    obs, info = envs.reset(seed=1)
    assert obs["pointgoal_with_gps_compass"].shape == (3, 2)
    assert np.all((info["distance_to_goal"] >= 3.0) & (info["distance_to_goal"] <= 6.0))
    for _ in range(4):
        obs, _, _, truncated, info = envs.step(np.zeros(3, np.int64))
    assert truncated.all() and set(info["final_info"]) >= {"success", "spl", "soft_spl", "path_length"}


def test_objectgoal_on_a_shipped_house():
    env = gym.make("eme_nav/ObjectNav-v0", scenes=str(HOUSE), resolution=32)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0, options={"object_category": "toilet"})
    index = OBJECTNAV_CATEGORIES.index("toilet")
    assert obs["objectgoal"].tolist() == [index] and obs["objectgoal_onehot"].argmax() == index
    assert 1.0 <= info["distance_to_goal"] <= 30.0
    world = env.unwrapped.core.world(0)
    assert "toilet" in world.goal_categories() and "bed" not in world.goal_categories()


def test_bad_goals_are_clear_errors(two_rooms):
    env = ExploreEnv(two_rooms, pointgoal())
    with pytest.raises(NavigationError, match=r"goal \[9.0, 0.0, 0.0\] is off the navigable map"):
        env.reset(seed=0, options={"position": LEFT, "goal": (9.0, 0.0, 0.0)})
    with pytest.raises(ConfigError, match="object_category"):
        env.reset(seed=0, options={"goal": RIGHT, "object_category": "chair"})
    with pytest.raises(ConfigError, match="'coverage' is not a reward of the pointgoal task"):
        pointgoal(reward="coverage")
    with pytest.raises(ConfigError, match="goal and object_category are for"):
        ExploreEnv(two_rooms, small()).reset(seed=0, options={"goal": RIGHT})
    objects = ExploreEnv(HOUSE, small(task=TaskConfig("objectgoal"), reward="sparse"))
    with pytest.raises(NavigationError, match="no goal object of category 'bed'.*toilet"):
        objects.reset(seed=0, options={"object_category": "bed"})


def test_the_shortest_path_oracle_succeeds_with_an_spl_near_one(two_rooms):
    from eme_nav.agents import ShortestPathAgent, run_episodes
    from eme_nav.sim.navigation import EpisodeRules

    rules = EpisodeRules(min_geodesic=2.0, max_geodesic=8.0)
    envs = ExploreVectorEnv(2, two_rooms, small(task=TaskConfig("pointgoal", episodes=rules), reward="dense",
                                                episode_steps=200))  # fmt: skip
    results = run_episodes(ShortestPathAgent(), envs, 3, seed=0)
    assert len(results) == 6 and all(r.success == 1.0 for r in results)
    spl = np.array([r.spl for r in results])
    assert spl.min() > 0.9 and np.all(spl <= 1.0)  # the grid and 0.25 m steps with 10° turns cost a little
    assert all(r.distance_to_goal <= 0.2 and r.steps < 200 for r in results)
    with pytest.raises(RuntimeError, match="needs a goal task"):
        ShortestPathAgent().reset(ExploreVectorEnv(1, two_rooms, small()))
    from eme_nav.agents import agents_for

    assert "shortest-path" in agents_for("pointgoal") and "shortest-path" not in agents_for("explore")


def test_objectgoal_reference_agents_on_a_shipped_house():
    """Frontier exploration until the category shows, then the path, finds the goal; random seldom does."""
    from eme_nav.agents import FrontierAgent, RandomAgent, run_episodes

    config = small(task=TaskConfig("objectgoal"), reward="sparse", semantic=True, episode_steps=300)
    found = run_episodes(FrontierAgent(), ExploreVectorEnv(2, HOUSE, config), 2, seed=0)
    assert np.mean([r.success for r in found]) >= 0.75 and np.mean([r.spl for r in found]) > 0.5
    wandered = run_episodes(RandomAgent(), ExploreVectorEnv(2, HOUSE, config), 2, seed=0)
    assert np.mean([r.success for r in wandered]) < np.mean([r.success for r in found])
    assert all(r.steps == 300 or r.success == 1.0 for r in wandered)  # it stops only on arriving
    blind = ExploreVectorEnv(1, HOUSE, small(task=TaskConfig("objectgoal"), reward="sparse"))
    blind.reset(seed=0)
    with pytest.raises(RuntimeError, match="semantic=True"):
        FrontierAgent().reset(blind)


def test_without_auto_reset_an_ended_episode_stands_still(two_rooms):
    envs = ExploreVectorEnv(2, two_rooms, pointgoal(episode_steps=5), autoreset=False)
    envs.reset(seed=0, options={"starts": [{"position": LEFT, "yaw": 0.0, "goal": RIGHT}] * 2})
    _, _, terminated, _, _ = envs.step(np.array([3, 0]))  # env 0 stops at once
    assert terminated.tolist() == [True, False]
    for _ in range(5):
        _, reward, terminated, truncated, info = envs.step(np.array([0, 0]))
        assert reward[0] == 0.0 and not terminated[0] and not truncated[0]
    assert info["steps"].tolist() == [1, 5] and info["path_length"][0] == 0.0 and info["path_length"][1] > 0


# ----------------------------------------------------------------------------- evaluation and episode sets


def test_eval_on_a_goal_task_reports_navigation_and_draws_the_goal(tmp_path):
    from eme_nav.agents import ShortestPathAgent
    from eme_nav.training.config import EvalSettings, TrainConfig
    from eme_nav.training.evaluate import evaluate
    from eme_nav.training.results import EvalResult

    settings = EvalSettings(scenes=str(HOUSE), task="pointgoal", episodes=2, episode_steps=150)
    result = evaluate(ShortestPathAgent(), settings, TrainConfig().env_config(), out=tmp_path, progress=False)
    nav = result.overall.navigation
    assert result.task == "pointgoal" and nav is not None and nav.success.mean == 1.0 and nav.spl.mean > 0.9
    assert nav.spl.low <= nav.spl.mean <= nav.spl.high <= 1.0
    assert all(e.steps < 150 and e.shortest_path >= 1.0 for e in result.episodes)  # it stopped, early
    assert EvalResult.read(tmp_path / "eval.json") == result
    assert (tmp_path / "maps" / "train_000_ep0.png").is_file() and (tmp_path / "sheets" / "train_000_ep1.png").is_file()


def test_an_episode_set_is_written_read_and_its_bad_goals_listed(tmp_path, capsys):
    import gzip
    import json

    from eme_nav.cli import main

    out = tmp_path / "val.json.gz"
    args = ["episodes", "--task", "pointgoal", "--scenes", str(HOUSE), "--per-scene", "3", "--max-geodesic", "8",
            "--out", str(out)]  # fmt: skip
    assert main(args) == 0 and "3 pointgoal episodes" in capsys.readouterr().out
    assert main(args) == 2 and "exists" in capsys.readouterr().err  # never overwritten silently
    with gzip.open(out, "rt") as f:
        doc = json.load(f)
    assert doc["episodes"][0]["scene_id"] == "train/train_000/train_000.glb"
    doc["episodes"][1]["goals"][0]["position"] = [100.0, 0.0, -100.0]  # far outside the house
    with gzip.open(out, "wt") as f:
        json.dump(doc, f)
    code = main(["eval", "--agent", "shortest-path", "--task", "pointgoal", "--scenes", str(HOUSE),
                 "--episodes-file", str(out), "--episode-steps", "150", "--json", "--quiet"])  # fmt: skip
    result = json.loads(capsys.readouterr().out)
    assert code == 0 and result["overall"]["episodes"] == 2 and result["overall"]["navigation"]["success"]["mean"] == 1
    (bad,) = result["unusable_episodes"]
    assert bad["episode_id"] == doc["episodes"][1]["episode_id"] and "off the navigable map" in bad["reason"]
    code = main(["eval", "--agent", "shortest-path", "--task", "objectgoal", "--scenes", str(HOUSE),
                 "--episodes-file", str(out), "--quiet"])  # fmt: skip
    assert code == 2 and "no object_category: give an ObjectNav episode file" in capsys.readouterr().err
    code = main(["eval", "--agent", "shortest-path", "--scenes", str(HOUSE), "--quiet"])
    assert code == 2 and "does not run on the explore task" in capsys.readouterr().err


# ----------------------------------------------------------------------------- training on a goal task


def test_training_on_pointgoal_sees_the_goal_stops_and_evaluates(tmp_path):
    """The GRU policy with EME on PointGoal (dense reward): the goal features reach the policy and its storage,
    STOP is an action, and the checkpoint evaluates on the task with its metrics."""
    from test_train import ONE_THREAD, tiny

    from eme_nav.training.config import EvalSettings
    from eme_nav.training.evaluate import PolicyAgent, evaluate
    from eme_nav.training.run_folder import read_metrics
    from eme_nav.training.train import train

    config = tiny("eme", 2, recurrent=True, env={"task": "pointgoal", "reward": "dense"},
                  bonus={"options": {"updates": 2, "replay": 64}})  # fmt: skip
    ckpt = train(config, tmp_path / "run", progress=False, hardware=ONE_THREAD)
    rows = read_metrics(tmp_path / "run")
    assert len(rows) == 2 and float(rows[0]["extrinsic_reward_mean"]) != 0.0  # habitat's slack at least
    agent = PolicyAgent(ckpt, ONE_THREAD)
    assert agent.num_actions == 4 and agent.policy.goal_size == 3
    settings = EvalSettings(scenes=str(HOUSE), task="pointgoal", episodes=2, episode_steps=30)
    result = evaluate(agent, settings, agent.config.env_config(), progress=False)
    assert result.overall.navigation is not None and 0.0 <= result.overall.navigation.spl.mean <= 1.0
    with pytest.raises(ConfigError, match="'coverage' is not a reward of the pointgoal task"):
        tiny("none", 1, env={"task": "pointgoal", "reward": "coverage"})


def test_the_shipped_episode_sets_are_named_by_set_and_split_and_regenerate_byte_for_byte(tmp_path):
    """scenes/episodes/{pointnav,objectnav}/{val,test}.json.gz come from `eme-nav episodes --per-scene 25
    --seed 0` on the split; val is regenerated here (test the same way, on twice the houses)."""
    from eme_nav.cli import main
    from eme_nav.scene.episodes import episodes_path, read_episodes

    for name, task in (("pointnav", "pointgoal"), ("objectnav", "objectgoal")):
        shipped = episodes_path(f"{name}:val")
        assert shipped == shipped_scenes_dir() / "episodes" / name / "val.json.gz"
        assert {e.task for e in read_episodes(f"{name}:test")} == {task}
        again = tmp_path / f"{name}.json.gz"
        assert main(["episodes", "--task", task, "--scenes", "val", "--per-scene", "25", "--out", str(again)]) == 0
        assert again.read_bytes() == shipped.read_bytes(), f"regenerate {shipped} with eme-nav episodes"


def test_the_difficulty_flags_reach_the_episodes_drawn_in_training_and_an_eval_takes_a_files_first(tmp_path):
    from eme_nav.cli import main
    from eme_nav.scene.episodes import read_episodes
    from eme_nav.sim.navigation import EpisodeRules
    from eme_nav.training.config import EnvSettings, EvalSettings, TrainConfig
    from eme_nav.training.evaluate import first_per_scene

    config = TrainConfig(env=EnvSettings(task="pointgoal", reward="sparse", min_geodesic=2, max_geodesic=6))
    assert config.env_config().task.episodes == EpisodeRules(min_geodesic=2, max_geodesic=6)
    with pytest.raises(ConfigError, match=r"geodesic range \[6, 2\] m is empty"):
        TrainConfig(env=EnvSettings(task="pointgoal", reward="sparse", min_geodesic=6, max_geodesic=2))
    with pytest.raises(ConfigError, match="takes an --episodes-file"):
        EvalSettings(first_episodes=2)
    episodes = read_episodes("pointnav:test")
    first = first_per_scene(episodes, 2)
    assert len(first) == 2 * len({e.scene for e in episodes}) and first[:2] == episodes[:2]
    assert main(["eval", "--agent", "random", "--first-episodes", "2", "--out", str(tmp_path)]) == 2
