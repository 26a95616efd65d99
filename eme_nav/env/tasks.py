"""The tasks on the simulator: exploration, and habitat's two goal-reaching tasks with their rewards.

*PointGoal* (habitat-lab's ``pointnav``): reach a position; the agent observes
``pointgoal_with_gps_compass``, the goal's distance and bearing in its own frame (habitat's POLAR
``[rho, -phi]``: metres, and radians counter-clockwise from the heading). *ObjectGoal*
(``objectnav``): reach a view point of any instance of a category, observed as ``objectgoal`` (the
category's index in habitat's MP3D list) and ``objectgoal_onehot``. Both end when the agent calls
STOP, and succeed when it does so within ``success_distance`` (geodesic) of the goal: habitat's
0.2 m for PointGoal, 0.1 m of a view point for ObjectGoal.

Rewards (``EnvConfig.reward``): ``dense`` is habitat-lab's ``distance_to_goal_reward`` (the step's
decrease of the geodesic distance to the goal, a slack of -0.01 a step, +2.5 on success);
``sparse`` keeps its success term only (+2.5 on success, nothing else: the hard-exploration
setting in which a bonus has to find the goal); ``eme-script`` is the reward of the EME authors'
published Habitat script (``src/habitat-lab/eme_train.py`` in github.com/YimingWangMingle/EME):
minus the distance to the goal each step, +100 and the episode's end on coming within 0.5 m (no
STOP needed: that is its success), -50 on timeout.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from eme_nav.errors import ConfigError, NavigationError
from eme_nav.sim.geodesic import GoalField
from eme_nav.sim.navigation import EpisodeRules, GoalPool, sample_pointgoal_episode, soft_spl, spl
from eme_nav.sim.object_goals import OBJECTNAV_CATEGORIES
from eme_nav.sim.simulator import World

TASKS = ("explore", "pointgoal", "objectgoal")
EXPLORE_REWARDS = ("none", "coverage")
GOAL_REWARDS = ("dense", "sparse", "eme-script", "none")
_SUCCESS_DISTANCE = {"pointgoal": 0.2, "objectgoal": 0.1}  # habitat-lab's task configs


@dataclass(frozen=True)
class TaskConfig:
    """What the agent is asked to do.

    Attributes:
        name: ``explore``, ``pointgoal`` or ``objectgoal``.
        success_distance: metres (geodesic) from the goal within which STOP succeeds; None: habitat's
            (0.2 PointGoal, 0.1 ObjectGoal, from a view point).
        episodes: how episodes are drawn where none is given: the difficulty (geodesic range) and
            habitat's rules (:class:`eme_nav.sim.navigation.EpisodeRules`).
        success_reward / slack_reward: the dense and sparse rewards' terms (habitat's 2.5 and -0.01).
        script_goal_radius / script_goal_reward / script_timeout_reward: the ``eme-script`` reward's
            (0.5 m, +100, -50).
        goal_reuse / goal_pool: in an environment, a drawn PointGoal episode's goal comes from a pool of
            ``goal_pool`` goals per scene (emptied by a seeded reset, so a seed repeats its episodes), each used
            for ``goal_reuse`` draws before a fresh one replaces it
            (:class:`eme_nav.sim.navigation.GoalPool`: the goals' and the starts' distribution is habitat's, one
            geodesic search per 16 episodes rather than per episode); ``goal_reuse=1``: habitat's own draw, a
            fresh goal each episode (how episode sets are generated).
    """

    name: str = "explore"
    success_distance: float | None = None
    episodes: EpisodeRules = field(default_factory=EpisodeRules)
    success_reward: float = 2.5
    slack_reward: float = -0.01
    script_goal_radius: float = 0.5
    script_goal_reward: float = 100.0
    script_timeout_reward: float = -50.0
    goal_reuse: int = 16
    goal_pool: int = 8

    def __post_init__(self) -> None:
        if self.name not in TASKS:
            raise ConfigError(f"must be one of {', '.join(TASKS)}, got {self.name!r}", "task")
        if self.success_distance is not None and not self.success_distance > 0:
            raise ConfigError(f"must be > 0 metres, got {self.success_distance!r}", "success_distance")
        for name in ("goal_reuse", "goal_pool"):
            if getattr(self, name) < 1:
                raise ConfigError(f"must be >= 1, got {getattr(self, name)!r}", name)

    @property
    def goal(self) -> bool:
        """A goal-reaching task (STOP ends its episodes)."""
        return self.name != "explore"

    @property
    def stop_within(self) -> float:
        return self.success_distance if self.success_distance is not None else _SUCCESS_DISTANCE.get(self.name, 0.0)


def check_reward(task: TaskConfig, reward: str) -> None:
    """A reward the task has: coverage for exploration, the goal rewards for the goal tasks."""
    allowed = GOAL_REWARDS if task.goal else EXPLORE_REWARDS
    if reward not in allowed:
        raise ConfigError(
            f"{reward!r} is not a reward of the {task.name} task: use one of {', '.join(allowed)}", "reward"
        )


@dataclass
class GoalState:
    """One agent's episode on a goal task: its goal, how far it is and how far it went."""

    field: GoalField
    goal: np.ndarray | None  # PointGoal: the position (mesh frame)
    category: str | None  # ObjectGoal: the category
    start_distance: float
    distance: float
    previous: float
    path_length: float = 0.0
    stopped: bool = False
    success: bool = False
    # while ``field`` reaches only so far from the goal (a drawn PointGoal's, exact out to the episode rules'
    # range): what makes the whole field, on the first step beyond it or the first need of its next cells
    complete: Callable[[], GoalField] | None = None

    def full_field(self) -> GoalField:
        """The goal's field over the whole storey (every distance and next cell)."""
        if self.complete is not None:
            self.field, self.complete = self.complete(), None
        return self.field

    def distance_at(self, world: World, position: np.ndarray) -> float:
        d = self.field.distance_at(world.navmap, position)
        if not math.isfinite(d) and self.complete is not None:  # beyond the near field
            d = self.full_field().distance_at(world.navmap, position)
        return d

    def metrics(self) -> dict[str, float | bool]:
        """Habitat's measurements of the episode so far (success and SPL count once it has ended)."""
        return {
            "distance_to_goal": self.distance,
            "success": self.success,
            "spl": spl(self.success, self.start_distance, self.path_length),
            "soft_spl": soft_spl(self.distance, self.start_distance, self.path_length),
            "path_length": self.path_length,
        }


@dataclass(frozen=True)
class EpisodeDraw:
    """Where an episode starts (None: the simulator samples it) and its goal state."""

    position: np.ndarray | None
    yaw: float | None
    goal: GoalState


def draw_episode(
    world: World, task: TaskConfig, rng: np.random.Generator, options: dict, pools: dict | None = None
) -> EpisodeDraw:
    """An episode of ``task`` in ``world``: from ``options`` (``position``, ``yaw``, ``goal`` or
    ``object_category``) where they say, the rest drawn by the task's episode rules. ``pools`` holds the
    caller's goal pools (:class:`GoalPool`, keyed by world), made in it on first use; without it, or with
    ``task.goal_reuse`` 1, a PointGoal draw is habitat's own."""
    position = _optional_point(options.get("position"), "position")
    if task.name == "pointgoal":
        if "object_category" in options:
            raise ConfigError("reset option object_category is for the objectgoal task; pointgoal takes goal")
        goal = _optional_point(options.get("goal"), "goal")
        near = None
        if goal is None:
            start, yaw, goal, near = _point_episode(world, task, rng, position, pools)
        else:
            start, yaw = position if position is not None else _start_for(world, goal, task.episodes, rng), None
        if near is None:
            return EpisodeDraw(start, options.get("yaw", yaw), _state(world, _field_of_point(world, goal), start, goal))
        state = _state(world, near, start, goal=goal)  # the drawn goal's field out to the range: no second search
        state.complete = partial(_field_of_point, world, goal)
        return EpisodeDraw(start, options.get("yaw", yaw), state)
    if "goal" in options:
        raise ConfigError("reset option goal is for the pointgoal task; objectgoal takes object_category")
    category = options.get("object_category")
    categories = world.goal_categories()
    if category is None:
        if not categories:
            raise NavigationError(f"{world.scene.path} has no object of ObjectNav's categories to make a goal of")
        category = categories[int(rng.integers(len(categories)))]
    elif category not in categories:
        raise NavigationError(
            f"{world.scene.path} has no goal object of category {category!r}; its categories: "
            f"{', '.join(categories) or 'none'}"
        )
    if options.get("view_points") is not None:  # an episode file's own goals (habitat's view points)
        if position is None:
            raise ConfigError("reset option view_points needs the position it was made for")
        field = _field_of_views(world, np.asarray(options["view_points"], np.float64), position, category)
        return EpisodeDraw(position, options.get("yaw"), _state(world, field, position, category=category))
    start, field = _object_episode(world, category, task.episodes, rng, position)
    return EpisodeDraw(start, options.get("yaw"), _state(world, field, start, category=category))


def _field_of_views(world: World, views: np.ndarray, start: np.ndarray, category: str) -> GoalField:
    """The field to the navigable cells under given view points on the start's storey."""
    storey, _ = world.navmap.locate(start)
    s = world.navmap.storeys[storey]
    cells = world.navmap.world_to_cell(views.reshape(-1, 3))
    inside = world.navmap.in_grid(cells)
    cells = cells[inside]
    on_floor = s.navigable[cells[:, 0], cells[:, 1]] & (
        np.abs(views.reshape(-1, 3)[inside, 2] - s.height[cells[:, 0], cells[:, 1]]) <= world.navmap.config.max_climb
    )
    if not on_floor.any():
        raise NavigationError(
            f"none of the {len(views)} view points of the {category!r} goals lies on the navigable floor of the "
            f"start's storey in {world.scene.path}"
        )
    return world.geodesics.to_cells(storey, cells[on_floor])


def _state(world: World, field: GoalField, start: np.ndarray, goal=None, category=None) -> GoalState:
    d = field.distance_at(world.navmap, start)
    if not math.isfinite(d):
        what = f"goal {np.round(goal, 3).tolist()}" if goal is not None else f"no {category!r} object"
        raise NavigationError(
            f"{what} is reachable from the start {np.round(start, 3).tolist()} in {world.scene.path} (another "
            "storey or an island of its own): give a start and a goal on one connected floor"
        )
    return GoalState(field, None if goal is None else np.asarray(goal, np.float64), category, d, d, d)


def _optional_point(value, name: str) -> np.ndarray | None:
    if value is None:
        return None
    p = np.asarray(value, np.float64)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise NavigationError(f"reset option {name} must be three finite numbers (x, y, z), got {p.tolist()}")
    return p


def _field_of_point(world: World, goal: np.ndarray) -> GoalField:
    try:
        return world.geodesics.to_point(goal)
    except NavigationError as exc:
        raise NavigationError(
            f"goal {np.round(goal, 3).tolist()} is off the navigable map of {world.scene.path} ({exc})"
        ) from exc


def _point_episode(
    world: World, task: TaskConfig, rng: np.random.Generator, start: np.ndarray | None, pools: dict | None
) -> tuple[np.ndarray, float | None, np.ndarray, GoalField | None]:
    """Habitat's draw (with the goal's field out to the range), from the world's pool in ``pools`` unless there
    is none or ``task.goal_reuse`` is 1, or with a given start a goal at a distance in the rules' range from it."""
    rules = task.episodes
    if start is None:
        if pools is not None and task.goal_reuse > 1:
            if id(world) not in pools:
                pools[id(world)] = GoalPool(world.navmap, world.geodesics, rules, task.goal_pool, task.goal_reuse)
            e = pools[id(world)].draw(rng)
        else:
            e = sample_pointgoal_episode(world.navmap, world.geodesics, rng, rules)
        return e.start, e.yaw_deg, e.goal, e.near
    from_start = _field_of_point(world, start)  # distances are symmetric: the start's field ranks the goals
    for _ in range(rules.max_draws):
        goal = world.navmap.sample_navigable_point(rng, storey=from_start.storey)
        if rules.min_geodesic <= from_start.distance_at(world.navmap, goal) <= rules.max_geodesic:
            return start, None, goal, None
    raise NavigationError(
        f"no goal at a geodesic distance in [{rules.min_geodesic}, {rules.max_geodesic}] m from the start "
        f"{np.round(start, 3).tolist()} in {world.scene.path}: lower the distance range"
    )


def _start_for(world: World, goal: np.ndarray, rules: EpisodeRules, rng: np.random.Generator) -> np.ndarray:
    """A start at a distance in the rules' range from a given goal."""
    field = _field_of_point(world, goal)
    for _ in range(rules.max_draws):
        start = world.navmap.sample_navigable_point(rng, storey=field.storey)
        if rules.min_geodesic <= field.distance_at(world.navmap, start) <= rules.max_geodesic:
            return start
    raise NavigationError(
        f"no start at a geodesic distance in [{rules.min_geodesic}, {rules.max_geodesic}] m from the goal "
        f"{np.round(goal, 3).tolist()} in {world.scene.path}: lower the distance range"
    )


def _object_episode(
    world: World, category: str, rules: EpisodeRules, rng: np.random.Generator, start: np.ndarray | None
) -> tuple[np.ndarray, GoalField]:
    """A start (given, or drawn on a storey with a ``category`` object) and the field to its objects' view points,
    the start's distance in the rules' range."""
    if start is not None:
        storey, _ = world.navmap.locate(start)
        return start, world.category_field(category, storey)
    storeys = sorted({g.storey for g in world.object_goals(category)})
    for _ in range(rules.max_draws):
        storey = storeys[int(rng.integers(len(storeys)))]
        field = world.category_field(category, storey)
        start = world.navmap.sample_navigable_point(rng, storey=storey)
        if rules.min_geodesic <= field.distance_at(world.navmap, start) <= rules.max_geodesic:
            return start, field
    raise NavigationError(
        f"no start at a geodesic distance in [{rules.min_geodesic}, {rules.max_geodesic}] m from a {category!r} "
        f"in {world.scene.path}: lower the distance range"
    )


def advance(state: GoalState, world: World, previous: np.ndarray, position: np.ndarray, stopped: bool,
            task: TaskConfig, reward: str) -> bool:  # fmt: skip
    """The state after a step from ``previous`` to ``position`` (STOP called when ``stopped``); whether the
    episode has ended (STOP, or under ``eme-script`` coming within its radius, which is then its success)."""
    state.previous = state.distance
    d = state.distance_at(world, position)
    state.distance = d if math.isfinite(d) else state.distance  # never off its floor; kept if it were
    state.path_length += float(np.linalg.norm(position - previous))
    state.stopped = stopped
    reached = reward == "eme-script" and script_reached(state, task)
    state.success = reached or stopped and state.distance <= task.stop_within
    return stopped or reached


def script_reached(state: GoalState, task: TaskConfig) -> bool:
    """The ``eme-script`` reward's end: within its radius of the goal."""
    return state.distance <= task.script_goal_radius


def goal_reward(state: GoalState, task: TaskConfig, reward: str, timed_out: bool) -> float:
    """The step's reward on a goal task (module docstring)."""
    if reward == "dense":
        return state.previous - state.distance + task.slack_reward + task.success_reward * state.success
    if reward == "sparse":
        return task.success_reward * state.success
    if reward == "eme-script":
        end = task.script_goal_reward if script_reached(state, task) else task.script_timeout_reward * timed_out
        return -state.distance + end
    return 0.0


def goal_observation(state: GoalState, position: np.ndarray, yaw_deg: float) -> dict[str, np.ndarray]:
    """``pointgoal_with_gps_compass`` (PointGoal) or ``objectgoal`` and ``objectgoal_onehot`` (ObjectGoal)."""
    if state.goal is not None:
        dx, dy = state.goal[:2] - position[:2]
        bearing = math.atan2(dy, dx) - math.radians(yaw_deg)
        bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
        return {"pointgoal_with_gps_compass": np.array([math.hypot(dx, dy), bearing], np.float32)}
    index = OBJECTNAV_CATEGORIES.index(state.category)
    onehot = np.zeros(len(OBJECTNAV_CATEGORIES), np.float32)
    onehot[index] = 1.0
    return {"objectgoal": np.array([index], np.int64), "objectgoal_onehot": onehot}
