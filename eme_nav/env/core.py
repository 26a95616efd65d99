"""What the single and the vector environment share: worlds, episodes, observations, infos."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from eme_nav.env.tasks import (
    EXPLORE_REWARDS,
    GOAL_REWARDS,
    GoalState,
    TaskConfig,
    advance,
    check_reward,
    draw_episode,
    goal_observation,
    goal_reward,
)
from eme_nav.errors import ActionError, ConfigError
from eme_nav.render.renderer import Views
from eme_nav.scene.catalog import list_scenes
from eme_nav.sim.agent import StepResult
from eme_nav.sim.object_goals import OBJECTNAV_CATEGORIES
from eme_nav.sim.simulator import Agent, SimConfig, Simulator, World

REWARDS = tuple(dict.fromkeys(EXPLORE_REWARDS + GOAL_REWARDS))


@dataclass(frozen=True)
class EnvConfig:
    """A task on the simulator: exploration, or reaching a goal (:mod:`eme_nav.env.tasks`).

    Attributes:
        sim: agent, sensors, navigation and coverage settings.
        episode_steps: episode length; the episode is truncated after this many steps (Habitat's 500).
        semantic: add ``semantic`` (instance ids) and ``category`` images to the observation.
        reward: exploration's ``"none"`` (reward-free: always 0) or ``"coverage"`` (newly explored m² per
            step, times ``coverage_reward_scale``); a goal task's ``"dense"``, ``"sparse"``, ``"eme-script"``
            or ``"none"``.
        coverage_reward_scale: multiplier of the coverage reward.
        task: the task; a goal task has the STOP action whatever ``sim.actions.allow_stop`` says (STOP
            is how its episodes succeed), except under the ``eme-script`` reward, which has none: the EME
            authors' script steps habitat-sim itself, whose agent moves and turns (STOP is habitat-lab's), and
            its episodes end on coming within its radius of the goal or at the step limit.
    """

    sim: SimConfig = field(default_factory=SimConfig)
    episode_steps: int = 500
    semantic: bool = False
    reward: str = "none"
    coverage_reward_scale: float = 1.0
    task: TaskConfig = field(default_factory=TaskConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.episode_steps, (int, np.integer)) or self.episode_steps < 1:
            raise ConfigError(
                f"(the episode length) must be an integer >= 1, got {self.episode_steps!r}", "episode_steps"
            )
        check_reward(self.task, self.reward)
        stop = self.task.goal and self.reward != "eme-script" or (not self.task.goal and self.sim.actions.allow_stop)
        if stop != self.sim.actions.allow_stop:
            actions = replace(self.sim.actions, allow_stop=stop)
            object.__setattr__(self, "sim", replace(self.sim, actions=actions))


def observation_space(config: EnvConfig) -> spaces.Dict:
    cam = config.sim.camera
    h, w = cam.height, cam.width
    parts: dict[str, spaces.Space] = {
        "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
        "depth": spaces.Box(0.0, cam.max_depth, (h, w, 1), np.float32),
        "pose": spaces.Box(np.array([-1e4, -1e4, -1e4, 0.0], np.float32), np.array([1e4, 1e4, 1e4, 360.0], np.float32)),
    }
    if config.semantic:
        big = np.iinfo(np.int32).max
        parts["semantic"] = spaces.Box(-1, big, (h, w, 1), np.int32)
        parts["category"] = spaces.Box(-1, big, (h, w, 1), np.int32)
    if config.task.name == "pointgoal":
        lo, hi = np.array([0.0, -np.pi], np.float32), np.array([1e4, np.pi], np.float32)
        parts["pointgoal_with_gps_compass"] = spaces.Box(lo, hi, (2,), np.float32)
    if config.task.name == "objectgoal":
        parts["objectgoal"] = spaces.Box(0, len(OBJECTNAV_CATEGORIES) - 1, (1,), np.int64)
        parts["objectgoal_onehot"] = spaces.Box(0.0, 1.0, (len(OBJECTNAV_CATEGORIES),), np.float32)
    return spaces.Dict(parts)


def action_space(config: EnvConfig) -> spaces.Discrete:
    return spaces.Discrete(4 if config.sim.actions.allow_stop else 3)


class ExploreCore:
    """N agents on lazily loaded worlds; both environments delegate here."""

    def __init__(self, scenes, num_agents: int, config: EnvConfig, data_root: str | None = None):
        self.config = config
        self.scene_paths: list[Path] = list_scenes(scenes, data_root)
        self._worlds: dict[int, int] = {}  # scene index -> index in the simulator's world list
        self._world_list: list[World] = []
        self._sim: Simulator | None = None  # made by the first reset
        self.num_agents = num_agents
        self._actions = action_space(config)
        self.steps = np.zeros(num_agents, np.int64)
        self.noise_seed: int | None = None  # set from the first reset(seed=...)
        self.goals: list[GoalState | None] = [None] * num_agents  # a goal task's episode per agent
        self.goal_pools: dict = {}  # PointGoal training draws' goals, per world (emptied by a seeded reset)

    @property
    def started(self) -> bool:
        """Whether an agent has been reset yet (the simulator exists from then on)."""
        return self._sim is not None

    @property
    def sim(self) -> Simulator:
        if self._sim is None:
            raise ResetNeeded("reset the environment before stepping or observing it")
        return self._sim

    def agent(self, i: int) -> Agent:
        agent = self.sim.agents[i]
        if agent is None:
            raise ResetNeeded(f"agent {i} has not been reset yet")
        return agent

    def world_index(self, scene: int) -> int:
        """Load scene ``scene`` on first use; worlds are shared by all agents."""
        if scene not in self._worlds:
            self._worlds[scene] = len(self._world_list)
            self._world_list.append(World.load(self.scene_paths[scene], self.config.sim))
        return self._worlds[scene]

    def world(self, scene: int) -> World:
        """Scene ``scene``'s world (its navigable map, its mesh), loaded on first use."""
        return self._world_list[self.world_index(scene)]

    def share_worlds(self, other: ExploreCore) -> None:
        """Use the worlds ``other`` (a core on the same scenes) has loaded, instead of loading them again."""
        if other.scene_paths != self.scene_paths:
            raise ConfigError("share_worlds needs a core on the same scenes")
        self._worlds, self._world_list = dict(other._worlds), list(other._world_list)

    def preload(self) -> None:
        """Load every scene now, so that no episode reset stalls on loading one later."""
        for scene in range(len(self.scene_paths)):
            self.world_index(scene)

    def reset_agent(self, i: int, rng: np.random.Generator, options: dict | None) -> None:
        options = options or {}
        scene = options.get("scene")
        if scene is None:
            scene = int(rng.integers(len(self.scene_paths)))
        elif not isinstance(scene, (int, np.integer)):
            matches = [
                k for k, p in enumerate(self.scene_paths) if Path(scene).resolve() in (p.resolve(), p.parent.resolve())
            ]
            if not matches:
                raise ConfigError(f"reset option scene={scene!r} is not one of this env's scenes")
            scene = matches[0]
        world = self.world_index(int(scene))
        if self._sim is None:  # shares the (growing) world list; its Noisy-TV noise follows the first seed given
            self._sim = Simulator(self._world_list, self.num_agents, self.config.sim, seed=self.noise_seed)
        position, yaw = options.get("position"), options.get("yaw")
        if self.config.task.goal:
            drawn = draw_episode(self._world_list[world], self.config.task, rng, options, self.goal_pools)
            position, yaw, self.goals[i] = drawn.position, drawn.yaw, drawn.goal
        elif "goal" in options or "object_category" in options:
            raise ConfigError("reset options goal and object_category are for the pointgoal and objectgoal tasks")
        self.sim.reset_agent(i, world, rng, position, yaw)
        self.steps[i] = 0

    def move(self, actions: np.ndarray, still: np.ndarray | None = None) -> tuple[list[StepResult], np.ndarray]:
        """Every agent's step but those ``still`` marks (their episodes ended, nothing reset them), and which
        episodes it ended (STOP; on a goal task also its own end)."""
        moving = np.ones(self.num_agents, bool) if still is None else ~np.asarray(still, bool)
        before = [self.agent(i).state.position.copy() for i in range(self.num_agents)]
        results = self.sim.move(actions, np.flatnonzero(moving))
        self.steps += moving
        ended = np.array([r.stopped for r in results])
        for i, goal in enumerate(self.goals):
            if goal is not None and moving[i]:
                world = self._world_list[self.agent(i).world]
                ended[i] = advance(goal, world, before[i], self.agent(i).state.position, results[i].stopped,
                                   self.config.task, self.config.reward)  # fmt: skip
        return results, ended

    def observe(self, agents: np.ndarray | None = None) -> Views:
        return self.sim.observe(rgb=True, semantic=self.config.semantic, agents=agents)

    def views_kept(self, agents: np.ndarray) -> np.ndarray:
        """Per agent of ``agents``, whether its next view needs no cast (its pose is that of its last view)."""
        return np.array([self.sim.view_kept(i, rgb=True, semantic=self.config.semantic) for i in agents], bool)

    def check_actions(self, actions: np.ndarray) -> np.ndarray:
        actions = np.asarray(actions).reshape(-1)
        if actions.shape != (self.num_agents,):
            raise ActionError(f"expected {self.num_agents} actions, got array of shape {actions.shape}")
        for a in actions:
            if not self._actions.contains(np.int64(a)) or float(a) != int(a):
                raise ActionError(
                    f"unknown action {a.item()!r}: valid actions are 0 move_forward, 1 turn_left, 2 turn_right"
                    + (", 3 stop" if self.config.sim.actions.allow_stop else "")
                )
        return actions.astype(np.int64)

    def observation(self, views: Views, i: int) -> dict[str, np.ndarray]:
        a = self.agent(i)
        assert views.rgb is not None  # observe() always renders RGB
        obs = {
            "rgb": views.rgb[i],
            "depth": views.depth[i][..., None],
            "pose": np.array([*a.state.position, a.state.yaw_deg], np.float32),
        }
        if self.config.semantic:
            assert views.instance is not None and views.category is not None
            obs["semantic"] = views.instance[i][..., None]
            obs["category"] = views.category[i][..., None]
        return {**obs, **self.goal_observation(i)}

    def goal_observation(self, i: int) -> dict[str, np.ndarray]:
        """Agent ``i``'s goal as it observes it (nothing on exploration)."""
        goal = self.goals[i]
        if goal is None:
            return {}
        a = self.agent(i)
        return goal_observation(goal, a.state.position, a.state.yaw_deg)

    def info(self, i: int, collided: bool = False) -> dict:
        a = self.agent(i)
        cov = a.coverage
        return {
            "coverage": float(cov.ratio[0]),
            "explored_m2": float(cov.explored_m2[0]),
            "explorable_m2": float(cov.explorable_cells[0] * cov.frame.cell_size**2),
            "new_m2": float(cov.last_new_m2[0]),
            "position": a.state.position.astype(np.float64).copy(),
            "heading": float(a.state.yaw_deg),
            "collision": bool(collided),
            "scene": str(self.scene_paths[self._scene_of(a.world)]),
            "steps": int(self.steps[i]),
            **(goal.metrics() if (goal := self.goals[i]) is not None else {}),
        }

    def reward(self, i: int, timed_out: bool = False) -> float:
        """Agent ``i``'s reward for its last step (``timed_out``: the step ended its episode by truncation)."""
        goal = self.goals[i]
        if goal is not None:
            return goal_reward(goal, self.config.task, self.config.reward, timed_out)
        if self.config.reward == "coverage":
            return float(self.agent(i).coverage.last_new_m2[0] * self.config.coverage_reward_scale)
        return 0.0

    def _scene_of(self, world: int) -> int:
        return next(s for s, w in self._worlds.items() if w == world)
