"""Goal-reaching episodes on the navigable map and their metrics (success, SPL, soft SPL).

Episodes are drawn as habitat-lab's PointNav generator draws them
(``habitat/datasets/pointnav/pointnav_generator.py`` in https://github.com/facebookresearch/habitat-lab):
a goal on an island at least 1.5 m in radius, then up to 10 starts for it; a start is kept when it
is on the goal's storey and island, its geodesic distance lies in the difficulty's range, and, so
that few episodes are a straight line, when the geodesic / Euclidean ratio is at least 1.1 or,
below that, with probability ``20 (ratio - 0.98)²`` (0.8-14 %). SPL is Anderson et al. 2018
("On Evaluation of Embodied Navigation Agents", arXiv:1807.06757): success times the shortest
path's length over the longer of it and the path taken; soft SPL (habitat-lab's ``SoftSPL``)
replaces success by the share of the start's distance to the goal the agent closed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from eme_nav.errors import ConfigError, NavigationError
from eme_nav.scene.navmap import NavMap
from eme_nav.sim.geodesic import Geodesics, GoalField


@dataclass(frozen=True)
class EpisodeRules:
    """How PointNav episodes are drawn; the defaults are habitat-lab's generator's.

    Attributes:
        min_geodesic / max_geodesic: the range of the start's geodesic distance to the goal (metres):
            the episode's difficulty.
        min_ratio: geodesic / Euclidean distance at or above which an episode is always kept; below it,
            kept with probability ``20 (ratio - 0.98)²``.
        retries_per_goal: starts drawn for one goal before another goal is drawn.
        min_island_radius: the radius (metres, from the island's centre to its farthest cell) an island
            needs for a start or a goal on it: no episodes on furniture tops or in closets.
        max_draws: goals drawn before giving up (a clear error names the rules that could not be met).
    """

    min_geodesic: float = 1.0
    max_geodesic: float = 30.0
    min_ratio: float = 1.1
    retries_per_goal: int = 10
    min_island_radius: float = 1.5
    max_draws: int = 2000

    def __post_init__(self) -> None:
        if not 0 <= self.min_geodesic < self.max_geodesic:
            raise ConfigError(
                f"the episodes' geodesic range [{self.min_geodesic}, {self.max_geodesic}] m is empty: "
                "need 0 <= min < max"
            )
        if self.min_ratio < 1 or self.retries_per_goal < 1 or self.max_draws < 1 or self.min_island_radius < 0:
            raise ConfigError("episode rules need min_ratio >= 1, retries_per_goal >= 1, max_draws >= 1, "
                              "min_island_radius >= 0")  # fmt: skip


@dataclass(frozen=True)
class PointGoalEpisode:
    """A drawn episode: start and heading, goal, and their geodesic and Euclidean distances (metres)."""

    start: np.ndarray
    yaw_deg: float
    goal: np.ndarray
    geodesic_distance: float
    euclidean_distance: float
    near: GoalField | None = field(default=None, repr=False, compare=False)  # the goal's field out to the range


def straight_line_keep_probability(ratio: float) -> float:
    """habitat's chance of keeping an episode whose geodesic / Euclidean ratio is under the threshold."""
    return 20.0 * (ratio - 0.98) ** 2


def island_radius(navmap: NavMap, position: np.ndarray) -> float:
    """The radius of the island (connected navigable cells) under ``position``: its centre's distance
    to its farthest cell, as habitat-sim's ``PathFinder.island_radius``."""
    storey, rc = navmap.locate(position)
    s = navmap.storeys[storey]
    return float(s.island_radii[s.component[rc[0], rc[1]]])


def sample_pointgoal_episode(
    navmap: NavMap, geodesics: Geodesics, rng: np.random.Generator, rules: EpisodeRules = EpisodeRules()
) -> PointGoalEpisode:
    """One PointNav episode drawn by habitat's rules (module docstring); a NavigationError when
    ``rules.max_draws`` goals gave none (the map is too small for the geodesic range, say)."""
    for _ in range(rules.max_draws):
        goal = navmap.sample_navigable_point(rng)
        if island_radius(navmap, goal) < rules.min_island_radius:
            continue
        near: GoalField | None = None  # searched out to the range's end, once a start could be in it

        def field() -> GoalField:
            nonlocal near
            near = near or geodesics.near_point(goal, rules.max_geodesic)
            return near

        episode = _episode_to(navmap, goal, field, rng, rules)
        if episode is not None:
            return episode
    raise _no_episode(navmap, rules)


class GoalPool:
    """PointNav episodes for training, drawn as habitat draws them but from a few goals at a time.

    Habitat's generator searches a fresh goal's geodesic field for every episode; an untrained policy that calls
    STOP every few steps makes that search most of a training step's cost. Here ``size`` goals (each drawn by
    habitat's rule) keep their fields, an episode picks one of them uniformly and makes habitat's attempt with it
    (up to ``rules.retries_per_goal`` starts), and a goal gives way to a fresh one after ``reuse`` attempts. As
    every goal gets the same number of attempts, an episode's goal is distributed as under habitat's draw (in
    proportion to how often its attempt finds a start) and its start given the goal exactly so; what changes is
    that ``size`` goals' episodes interleave. ``reuse=1`` is habitat's own draw, one search per episode.
    """

    def __init__(self, navmap: NavMap, geodesics: Geodesics, rules: EpisodeRules, size: int = 8, reuse: int = 16):
        if size < 1 or reuse < 1:
            raise ConfigError(f"a goal pool needs size >= 1 and reuse >= 1, got {size} and {reuse}")
        self.navmap, self.geodesics, self.rules = navmap, geodesics, rules
        self.reuse = reuse
        self._goals: list[tuple[np.ndarray, GoalField] | None] = [None] * size
        self._attempts = np.zeros(size, np.int64)

    def draw(self, rng: np.random.Generator) -> PointGoalEpisode:
        """An episode (a NavigationError as :func:`sample_pointgoal_episode` gives one)."""
        for _ in range(self.rules.max_draws):
            k = int(rng.integers(len(self._goals)))
            entry = self._goals[k]
            if entry is None or self._attempts[k] >= self.reuse:
                entry = self._goals[k] = self._fresh_goal(rng)
                self._attempts[k] = 0
            self._attempts[k] += 1
            goal, near = entry
            episode = _episode_to(self.navmap, goal, lambda: near, rng, self.rules)
            if episode is not None:
                return episode
        raise _no_episode(self.navmap, self.rules)

    def _fresh_goal(self, rng: np.random.Generator) -> tuple[np.ndarray, GoalField]:
        for _ in range(self.rules.max_draws):
            goal = self.navmap.sample_navigable_point(rng)
            if island_radius(self.navmap, goal) >= self.rules.min_island_radius:
                return goal, self.geodesics.near_point(goal, self.rules.max_geodesic)
        raise _no_episode(self.navmap, self.rules)


def _episode_to(
    navmap: NavMap, goal: np.ndarray, field: Callable[[], GoalField], rng: np.random.Generator, rules: EpisodeRules
) -> PointGoalEpisode | None:
    """habitat's attempt at an episode to ``goal``: up to ``rules.retries_per_goal`` starts, the first one kept
    (``field``: the goal's field out to the range, asked for once a start could be within it)."""
    for _ in range(rules.retries_per_goal):
        start = navmap.sample_navigable_point(rng)
        if float(np.linalg.norm((start - goal)[:2])) > rules.max_geodesic + 1e-6:
            continue  # no path on the floor is shorter than the straight line: out of range, no search
        near = field()
        kept = _compatible(navmap, near, start, goal, rng, rules)
        if kept is not None and island_radius(navmap, start) >= rules.min_island_radius:
            yaw = float(rng.uniform(0.0, 360.0))
            return PointGoalEpisode(start, yaw, goal, kept, float(np.linalg.norm(start - goal)), near)
    return None


def _no_episode(navmap: NavMap, rules: EpisodeRules) -> NavigationError:
    return NavigationError(
        f"no PointNav episode found in {rules.max_draws} goals x {rules.retries_per_goal} starts with a geodesic "
        f"distance in [{rules.min_geodesic}, {rules.max_geodesic}] m on an island of radius >= "
        f"{rules.min_island_radius} m ({navmap.navigable_area_m2:.1f} m² navigable): lower the distance range"
    )


def _compatible(
    navmap: NavMap, field: GoalField, start: np.ndarray, goal: np.ndarray, rng: np.random.Generator,
    rules: EpisodeRules,
) -> float | None:  # fmt: skip
    """habitat's ``is_compatible_episode``: the start's geodesic distance when it makes an episode, else None."""
    d = field.distance_at(navmap, start)
    if not (math.isfinite(d) and rules.min_geodesic <= d <= rules.max_geodesic):
        return None
    ratio = d / max(float(np.linalg.norm(start - goal)), 1e-9)
    if ratio < rules.min_ratio and rng.random() > straight_line_keep_probability(ratio):
        return None
    return d


def spl(success: bool, shortest: float, path_length: float) -> float:
    """Success weighted by (normalised inverse) path length for one episode."""
    longest = max(shortest, path_length)
    return float(success) * (shortest / longest if longest > 0 else 1.0)


def soft_spl(distance_at_end: float, shortest: float, path_length: float) -> float:
    """habitat-lab's soft SPL: ``max(0, 1 - d_end / d_start)`` in place of success (1 when the start was
    the goal)."""
    progress = 1.0 if shortest <= 0 else max(0.0, 1.0 - distance_at_end / shortest)
    longest = max(shortest, path_length)
    return progress * (shortest / longest if longest > 0 else 1.0)
