"""What an evaluation measured, as typed records: per episode, per scene and overall (``eval.json``).

:func:`eme_nav.training.evaluate.evaluate` returns an :class:`EvalResult`; ``eme-nav eval``
prints and writes it, and ``bench explore`` reads its jobs' files back with
:meth:`EvalResult.read`. The JSON layout is unchanged from the files written before these
records existed (:mod:`eme_nav.records`), so those still read.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from eme_nav.records import JsonRecord
from eme_nav.sim.agent import ACTIONS
from eme_nav.statistics import grouped_mean_estimate


@dataclass(frozen=True)
class MeanStd:
    mean: float
    std: float

    @classmethod
    def of(cls, values) -> MeanStd:
        """Mean and (population) standard deviation, rounded to 4 decimals as every results file keeps them."""
        return cls(round(float(np.mean(values)), 4), round(float(np.std(values)), 4))


@dataclass(frozen=True)
class Estimate:
    """A mean with its 95 % bootstrap interval (a scene's episodes resampled within the scene)."""

    mean: float
    low: float
    high: float

    @classmethod
    def of(cls, groups: list[list[float]]) -> Estimate:
        mean, (low, high) = grouped_mean_estimate(groups)
        return cls(round(mean, 4), round(low, 4), round(high, 4))


@dataclass(frozen=True, kw_only=True)
class Navigation:
    """A goal task's measurements over episodes: habitat's success, SPL, soft SPL and distance to the goal at
    the end (metres), each with its interval, and the path length (metres)."""

    success: Estimate
    spl: Estimate
    soft_spl: Estimate
    distance_to_goal: Estimate
    path_length: MeanStd

    @classmethod
    def of(cls, scenes: list[list[Episode]]) -> Navigation | None:
        """Over the scenes' episodes (each scene a stratum); None on exploration."""
        if not scenes or any(e.success is None for episodes in scenes for e in episodes):
            return None

        def groups(name: str) -> list[list[float]]:
            return [[getattr(e, name) for e in episodes] for episodes in scenes]

        return cls(success=Estimate.of(groups("success")), spl=Estimate.of(groups("spl")),
                   soft_spl=Estimate.of(groups("soft_spl")), distance_to_goal=Estimate.of(groups("distance_to_goal")),
                   path_length=MeanStd.of(sum(groups("path_length"), [])))  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class Episode:
    scene: str
    index: int
    coverage: float
    explored_m2: float
    explorable_m2: float
    steps: int
    collisions: int
    actions: dict[str, int]  # how often each action was taken: a policy that spins shows here
    screen_in_view: float | None  # with the Noisy-TV: share of steps with the screen in sight
    # coverage after each step (index 0: after the first view); the results store drops it to stay small
    curve: list[float] | None = None
    episode_id: str | None = None  # the habitat episode it started from (--episodes-file); older files lack it
    # on a goal task (None on exploration): habitat's measurements at the episode's end, and the start's geodesic
    success: float | None = None
    spl: float | None = None
    soft_spl: float | None = None
    distance_to_goal: float | None = None
    path_length: float | None = None
    shortest_path: float | None = None
    goal: str | None = None  # the goal position (x, y, z) as text, or the goal category


@dataclass(frozen=True, kw_only=True)
class SceneResult:
    """Coverage ratio and explored m² over a scene's episodes (mean ± std); on a goal task its navigation."""

    coverage: MeanStd
    explored_m2: MeanStd
    episodes: int
    navigation: Navigation | None = None


@dataclass(frozen=True, kw_only=True)
class OverallResult(SceneResult):
    """Over every episode of every scene, with the share of each action (older files lack it)."""

    action_fractions: dict[str, float] | None = None
    screen_in_view: MeanStd | None = None  # only with the Noisy-TV screen on


@dataclass(frozen=True, kw_only=True)
class UnnavigableStart:
    """A habitat episode start off our navigable map: listed, not moved, not run."""

    episode_id: str
    scene: str
    position: list[float]


@dataclass(frozen=True, kw_only=True)
class UnusableEpisode:
    """A habitat episode whose goal cannot be run here (off the map, unreachable from the start, a category
    the scene has no object of): listed with the reason, not run."""

    episode_id: str
    scene: str
    reason: str


@dataclass(frozen=True, kw_only=True)
class EvalResult(JsonRecord):
    what = "evaluation result (eval.json)"

    overall: OverallResult
    per_scene: dict[str, SceneResult]  # keyed by the scene's mesh path
    episodes: list[Episode] | None = None  # left out of stored benchmark files to keep them small
    seed: int
    episodes_per_scene: int | None  # None when habitat's episode starts chose the episodes
    episode_steps: int
    noisy_tv: bool
    task: str | None = None  # a goal task's name; None on exploration (and in every file older than the tasks)
    # with habitat's episode starts (eval --episodes-file):
    episode_starts: int | None = None
    unnavigable_starts: list[UnnavigableStart] | None = None
    scenes_without_episodes: list[str] | None = None
    starts_on_other_scenes: dict[str, int] | None = None
    unusable_episodes: list[UnusableEpisode] | None = None

    @classmethod
    def of(cls, episodes: list[Episode], **run) -> EvalResult:
        """The per-scene and overall summary of ``episodes``; ``run`` holds the run's own fields (seed...)."""
        scenes = sorted({e.scene for e in episodes})
        per_scene = {s: _scene_result([e for e in episodes if e.scene == s]) for s in scenes}
        taken = {name: sum(e.actions[name] for e in episodes) for name in ACTIONS}
        total = max(1, sum(taken.values()))
        in_view = [e.screen_in_view for e in episodes if e.screen_in_view is not None]
        by_scene = [[e for e in episodes if e.scene == s] for s in scenes]
        overall = OverallResult(
            **{**vars(_scene_result(episodes)), "navigation": Navigation.of(by_scene)},
            action_fractions={name: round(n / total, 4) for name, n in taken.items()},
            screen_in_view=MeanStd.of(in_view) if episodes and len(in_view) == len(episodes) else None,
        )
        return cls(overall=overall, per_scene=per_scene, episodes=episodes, **run)

    def coverage_by_scene(self) -> dict[str, float]:
        """Each scene's mean coverage ratio, keyed by its mesh path."""
        return {scene: r.coverage.mean for scene, r in self.per_scene.items()}

    def without_episodes(self) -> EvalResult:
        return replace(self, episodes=None)


def _scene_result(episodes: list[Episode]) -> SceneResult:
    return SceneResult(
        coverage=MeanStd.of([e.coverage for e in episodes]),
        explored_m2=MeanStd.of([e.explored_m2 for e in episodes]),
        episodes=len(episodes),
        navigation=Navigation.of([episodes]),
    )


def navigation_table(results: dict[str, EvalResult]) -> str:
    """A Markdown table of goal-task evaluations, one row per ``{label: result}``: success, SPL and soft SPL
    with their intervals, and the distance to the goal at the end."""

    def cell(e: Estimate) -> str:
        return f"{e.mean:.2f} [{e.low:.2f}, {e.high:.2f}]"

    rows = ["| task | agent | episodes | success | SPL | soft SPL | distance to goal at the end (m) |",
            "|---|---|---|---|---|---|---|"]  # fmt: skip
    for label, r in results.items():
        n = r.overall.navigation
        if n is None:
            raise ValueError(f"{label}: not a goal task's evaluation (it has no navigation measurements)")
        rows.append(f"| {r.task} | {label} | {r.overall.episodes} | {cell(n.success)} | {cell(n.spl)} | "
                    f"{cell(n.soft_spl)} | {n.distance_to_goal.mean:.2f} |")  # fmt: skip
    return "\n".join(rows)
