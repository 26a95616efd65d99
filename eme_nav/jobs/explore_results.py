"""What a ``bench explore`` summary holds, as typed records: ``summary.json`` and each method's row.

:func:`eme_nav.jobs.explore_summary.summarize` builds a :class:`BenchmarkSummary`; the Markdown
and plots (:mod:`eme_nav.jobs.explore_report`), the README's results block
(:mod:`eme_nav.jobs.report`) and the ablation tables (:mod:`eme_nav.jobs.ablation`) read it.
Fields added over time are optional, so every stored summary still reads and writes back the
same data (a test round-trips the ones under ``results/``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from eme_nav.jobs.explore_config import ExploreBenchConfig
from eme_nav.records import JsonRecord, RecordError
from eme_nav.training.results import MeanStd, OverallResult, SceneResult

EVALUATIONS = ("clean", "noisy")  # the test split without and with the Noisy-TV screen


@dataclass(frozen=True)
class Interval:
    """A point estimate and its percentile interval from the stratified bootstrap."""

    value: float
    ci: list[float]


@dataclass(frozen=True)
class Improvement:
    """P(X > Y) over the score matrices and its interval."""

    p: float
    ci: list[float]


NAVIGATION_SCORES = ("success", "spl")  # a goal task's scores, beside coverage


@dataclass(frozen=True, kw_only=True)
class TaskScores:
    """One goal-task score (success or SPL) of one method on one evaluation, as coverage's are reported."""

    mean: MeanStd  # of the seeds' overall values
    iqm: Interval
    mean_ci: list[float]
    scores: list[list[float]]  # (seeds, houses): each seed's mean over its episodes on each house
    prob_improvement: dict[str, Improvement] | None = None

    def improvement(self, baseline: str) -> Improvement | None:
        return (self.prob_improvement or {}).get(baseline)


@dataclass(frozen=True, kw_only=True)
class Scores:
    """One method on one evaluation: over seeds, and over the (seeds x houses) score matrix."""

    coverage: MeanStd  # of the seeds' overall coverage
    explored_m2: MeanStd
    per_seed: list[float]
    iqm: Interval | None = None  # summaries written before the score-matrix statistics lack these four
    mean_ci: list[float] | None = None
    scores: list[list[float]] | None = None  # (seeds, houses), houses in the summary's order
    screen_in_view: MeanStd | None = None  # Noisy-TV evaluations only
    action_fractions: dict[str, float] | None = None
    prob_improvement: dict[str, Improvement] | None = None  # over each baseline present
    navigation: dict[str, TaskScores] | None = None  # a goal task's success and SPL

    def improvement(self, baseline: str) -> Improvement | None:
        return (self.prob_improvement or {}).get(baseline)


@dataclass(frozen=True, kw_only=True)
class ExtraScores(Scores):
    """An extra unseen scene set, outside the test-split statistics."""

    path: str
    houses: list[str]


@dataclass(frozen=True, kw_only=True)
class HeldOutCurve:
    """Clean test-split IQM at each kept checkpoint (a learned method), or one flat value (a reference agent), of
    coverage or, on a goal task, of success."""

    flat: bool | None = None
    score: str | None = None  # what it plots: coverage (None in older summaries) or, on a goal task, success
    updates: list[int] | None = None
    steps: list[int] | None = None
    iqm: float | list[float]
    ci: list[float] | list[list[float]]
    episodes_per_scene: list[int | None] | None = None

    @property
    def learned(self) -> bool:
        return self.steps is not None


@dataclass(frozen=True)
class TrainingCurve:
    """Finished training episodes' coverage on a common step grid, over seeds."""

    steps: list[int]
    mean: list[float | None]
    std: list[float | None]
    per_seed: list[list[float | None]]


@dataclass(frozen=True, kw_only=True)
class MethodSummary:
    """One method's row of the summary."""

    kind: str  # "learned" (a bonus trained with PPO) or "agent" (a reference agent)
    seeds: int
    clean: Scores
    noisy: Scores
    extra_test_scenes: dict[str, ExtraScores] | None = None
    heldout_curve: HeldOutCurve | None = None
    coef: float | None = None
    run_sps: MeanStd | None = None  # the jobs' own training speed
    sps: float | None = None  # measured side by side with plain PPO before the jobs
    cost_vs_ppo: float | None = None
    curve: TrainingCurve | None = None
    update_size: dict[str, MeanStd] | None = None  # gradient norms: the head-to-head's fairness check

    def scores_of(self, evaluation: str) -> Scores:
        if evaluation not in EVALUATIONS:
            raise RecordError(f"no evaluation {evaluation!r}: choose one of {', '.join(EVALUATIONS)}")
        return self.clean if evaluation == "clean" else self.noisy


@dataclass(frozen=True)
class Statistics:
    replicates: int
    confidence: float
    seed: int
    bootstrap: str


@dataclass(frozen=True)
class Interim:
    """A summary over the seeds every method has finished, of a benchmark still running."""

    finished_seeds: int
    of_seeds: int
    benchmark: str


@dataclass(frozen=True, kw_only=True)
class BenchmarkSummary(JsonRecord):
    what = "benchmark summary (summary.json)"

    config: dict[str, Any]  # the benchmark's settings as saved (older ones in the flat layout: see settings())
    houses: list[str] | None = None
    statistics: Statistics | None = None
    ppo_sps: float | None  # None when the benchmark did not measure speed
    env_only_sps: float | None
    methods: dict[str, MethodSummary]
    interim: Interim | None = None

    def settings(self) -> ExploreBenchConfig:
        """The benchmark's settings (the flat layout of older summaries migrated)."""
        return ExploreBenchConfig.from_json(self.config, "the summary's config")

    def with_interim(self, interim: Interim) -> BenchmarkSummary:
        return replace(self, interim=interim)


@dataclass(frozen=True, kw_only=True)
class CurvePoint(JsonRecord):
    """A kept checkpoint's clean test-split evaluation (a benchmark job's ``curve/uNNNNN.json``)."""

    update: int
    global_step: int
    episodes_per_scene: int | None
    overall: OverallResult
    per_scene: dict[str, SceneResult]

    what = "held-out curve point"
