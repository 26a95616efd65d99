"""A benchmark's results gathered from its job folders into one summary: per method the score
matrix (seeds x test houses), IQM and mean with stratified-bootstrap intervals, P(improvement) over
the baselines, held-out curves, update sizes and training curves (:mod:`eme_nav.statistics`)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from eme_nav.bonus.registry import default_coef
from eme_nav.jobs.explore_config import ExploreBenchConfig, curve_path, extra_path, job_dir, scene_name
from eme_nav.jobs.explore_results import (
    EVALUATIONS,
    NAVIGATION_SCORES,
    BenchmarkSummary,
    CurvePoint,
    ExtraScores,
    HeldOutCurve,
    Improvement,
    Interval,
    MethodSummary,
    Scores,
    Statistics,
    TaskScores,
    TrainingCurve,
)
from eme_nav.statistics import (
    CONFIDENCE,
    REPLICATES,
    SEED,
    Statistic,
    improvement_estimate,
    interval_estimate,
    iqm,
    mean,
)
from eme_nav.training.results import EvalResult, MeanStd
from eme_nav.training.run_folder import read_metrics

BASELINES = ("random", "eme")  # every method's probability of improvement is reported over these
GOAL_BASELINES = ("none", "random", "eme")  # on a goal task also over PPO alone, which has the task's reward


def baselines(task: str) -> tuple[str, ...]:
    return BASELINES if task == "explore" else GOAL_BASELINES


def _house(scene: str) -> str:
    """A scene's name from the mesh path ``evaluate`` keys it by (its folder's name)."""
    return Path(scene).parent.name


def _score_matrix(evals: list[EvalResult] | list[CurvePoint], houses: list[str], score: str = "coverage") -> np.ndarray:
    """(seeds, houses): each seed's mean coverage (or goal-task ``score``) over its episodes on each house."""
    by_house = [{_house(k): _score(v, score) for k, v in e.per_scene.items()} for e in evals]
    return np.array([[scores[h] for h in houses] for scores in by_house], float)


def _score(result, score: str) -> float:
    """A scene's (or the overall) mean coverage, or a goal task's mean success or SPL."""
    if score == "coverage":
        return result.coverage.mean
    if result.navigation is None:
        raise ValueError(f"no {score} to score: an evaluation of the exploration task")
    return getattr(result.navigation, score).mean


def _houses(result: EvalResult) -> list[str]:
    return sorted(_house(k) for k in result.per_scene)


def _interval(scores: np.ndarray, statistic: Statistic = iqm) -> Interval:
    value, ci = interval_estimate(scores, statistic)
    return Interval(round(value, 4), [round(c, 4) for c in ci])


def _scores_row(evals: list[EvalResult], houses: list[str]) -> dict:
    """The statistics of one method's evaluations over their (seeds x houses) score matrix."""
    scores = _score_matrix(evals, houses)
    screens = [e.overall.screen_in_view for e in evals]
    mixes = [e.overall.action_fractions for e in evals]
    return dict(
        coverage=MeanStd.of([e.overall.coverage.mean for e in evals]),
        explored_m2=MeanStd.of([e.overall.explored_m2.mean for e in evals]),
        per_seed=[e.overall.coverage.mean for e in evals],
        iqm=_interval(scores),
        mean_ci=_interval(scores, mean).ci,
        scores=scores.tolist(),
        # only Noisy-TV evaluations measure the screen; evaluations written before action counts have none
        screen_in_view=MeanStd.of([sc.mean for sc in screens if sc]) if all(screens) else None,
        action_fractions={a: round(float(np.mean([mx[a] for mx in mixes if mx])), 4) for a in mixes[0] or {}}
        if all(mixes)
        else None,
        navigation={name: _task_scores(evals, houses, name) for name in NAVIGATION_SCORES}
        if evals[0].overall.navigation is not None
        else None,
    )


def _task_scores(evals: list[EvalResult], houses: list[str], score: str) -> TaskScores:
    """A goal-task score's statistics over the (seeds x houses) matrix, as coverage's (probabilities added later)."""
    scores = _score_matrix(evals, houses, score)
    return TaskScores(
        mean=MeanStd.of([_score(e.overall, score) for e in evals]),
        iqm=_interval(scores),
        mean_ci=_interval(scores, mean).ci,
        scores=scores.tolist(),
    )


def summarize(config: ExploreBenchConfig, out: Path) -> BenchmarkSummary:
    """Per method: held-out coverage ratio and m², clean and Noisy-TV — mean ± std over seeds,
    and the IQM, intervals and probabilities of improvement over the (seeds x houses) scores —,
    the held-out learning curve, coverage on the extra test scenes, training speed, and the
    training-coverage curve."""
    sps = _load(out / "sps.json")["sps"] if (out / "sps.json").exists() else {}
    houses = _houses(EvalResult.read(job_dir(out, config.methods[0], 0) / "eval_clean.json"))
    matrices: dict[tuple[str, str], np.ndarray] = {}
    rows = {m: _method_row(config, out, m, houses, sps, matrices) for m in config.methods}
    against = [b for b in baselines(config.task) if b in rows]
    for m, row in rows.items():
        for name in EVALUATIONS:
            for score, s in (row[name]["navigation"] or {}).items():
                matrices[m, f"{name} {score}"] = np.array(s.scores, float)
    methods = {}
    for m, row in rows.items():
        for name in EVALUATIONS:
            navigation = row[name].pop("navigation")  # each score's P(improvement) over the baselines' same score
            row[name] = Scores(
                **row[name],
                prob_improvement=_improvements(matrices, m, name, against),
                navigation={
                    s: replace(v, prob_improvement=_improvements(matrices, m, f"{name} {s}", against))
                    for s, v in navigation.items()
                }
                if navigation
                else None,
            )
        methods[m] = MethodSummary(**row)
    return BenchmarkSummary(
        config=config.to_json(),
        houses=houses,
        statistics=Statistics(REPLICATES, CONFIDENCE, SEED, "stratified over houses, seeds resampled with replacement"),
        ppo_sps=sps.get("none"),
        env_only_sps=sps.get("env_only"),
        methods=methods,
    )


def _method_row(
    config: ExploreBenchConfig,
    out: Path,
    m: str,
    houses: list[str],
    sps: dict,
    matrices: dict[tuple[str, str], np.ndarray],
) -> dict:
    """One method's :class:`MethodSummary` fields (its evaluations' without the probabilities of improvement,
    which need every method's score matrix: those go to ``matrices``)."""
    seeds = range(config.seeds)
    agent = m in config.agents
    row: dict = {"kind": "agent" if agent else "learned", "seeds": config.seeds}
    for name in EVALUATIONS:
        evals = [EvalResult.read(job_dir(out, m, s) / f"eval_{name}.json") for s in seeds]
        row[name] = _scores_row(evals, houses)
        matrices[m, name] = np.array(row[name]["scores"], float)
    if config.extra_test_scenes:
        row["extra_test_scenes"] = {}
        for scene in config.extra_test_scenes:
            evals = [EvalResult.read(extra_path(job_dir(out, m, s), scene)) for s in seeds]
            scene_houses = _houses(evals[0])
            row["extra_test_scenes"][scene_name(scene)] = ExtraScores(
                **_scores_row(evals, scene_houses), path=str(scene), houses=scene_houses
            )
    if config.eval_points:
        score = curve_score(config.task)
        navigation = row["clean"]["navigation"]
        clean = row["clean"]["iqm"] if navigation is None else navigation[score].iqm
        row["heldout_curve"] = (
            HeldOutCurve(flat=True, score=_named(score), iqm=clean.value, ci=clean.ci)
            if agent
            else _heldout_curve(config, out, m, houses)
        )
    if not agent:
        runs = [_load(job_dir(out, m, s) / "train.json") for s in seeds]
        row["coef"] = default_coef(m) if not runs else runs[0]["coef"]
        row["run_sps"] = MeanStd.of([r["sps"] for r in runs])
        if m in sps:
            row["sps"] = sps[m]
            row["cost_vs_ppo"] = round(sps["none"] / sps[m], 3) if "none" in sps else None
        logs = [read_metrics(job_dir(out, m, s)) for s in seeds]
        row["curve"] = _training_curve(logs)
        row["update_size"] = _update_size(logs)
    return row


def curve_score(task: str) -> str:
    """What the held-out curve follows: coverage when exploring, success on a goal task."""
    return "coverage" if task == "explore" else "success"


def _named(score: str) -> str | None:
    """A held-out curve's ``score`` as summaries keep it: left out for coverage, as before there were others."""
    return None if score == "coverage" else score


def _load(path: Path) -> dict:
    return json.loads(path.read_text())


def _improvements(
    matrices: dict[tuple[str, str], np.ndarray], method: str, key: str, baselines: list[str]
) -> dict[str, Improvement]:
    """``method``'s P(improvement) over each other baseline on the score matrices under ``key``."""
    return {b: _improvement(matrices[method, key], matrices[b, key]) for b in baselines if b != method}


def _improvement(x: np.ndarray, y: np.ndarray) -> Improvement:
    p, ci = improvement_estimate(x, y)
    return Improvement(round(p, 4), [round(c, 4) for c in ci])


def _heldout_curve(config: ExploreBenchConfig, out: Path, method: str, houses: list[str]) -> HeldOutCurve:
    """Clean test-split coverage (a goal task's success) of the kept checkpoints: IQM and interval over
    (seeds x houses) per point."""
    updates = config.train_config(method, 0).run.keep_checkpoints
    points = [[CurvePoint.read(curve_path(job_dir(out, method, s), u)) for s in range(config.seeds)] for u in updates]
    score = curve_score(config.task)
    estimates = [_interval(_score_matrix(p, houses, score)) for p in points]
    return HeldOutCurve(
        score=_named(score),
        updates=list(updates),
        steps=[p[0].global_step for p in points],
        iqm=[e.value for e in estimates],
        ci=[e.ci for e in estimates],
        episodes_per_scene=[p[0].episodes_per_scene for p in points],
    )


UPDATE_SIZE = ("grad_norm_policy", "grad_norm_value", "grad_norm", "grad_clipped")


def _update_size(runs: list[list[dict]]) -> dict[str, MeanStd]:
    """How large each method's policy updates were (the fairness check of the head-to-head): per
    run the median over its updates of the actor's and the critic's gradient norms (first
    minibatch), the norm before clipping and the share of minibatches clipped; mean ± std over runs."""
    out = {}
    for key in UPDATE_SIZE:
        medians = [float(np.median([float(r[key]) for r in rows])) for rows in runs if rows and key in rows[0]]
        if medians:
            out[key] = MeanStd.of(medians)
    if "grad_norm_policy" in out and "grad_norm_value" in out:
        ratios = [
            float(np.median([float(r["grad_norm_value"]) / max(float(r["grad_norm_policy"]), 1e-12) for r in rows]))
            for rows in runs
            if rows and "grad_norm_value" in rows[0]
        ]
        out["value_over_policy"] = MeanStd.of(ratios)
    return out


def _training_curve(runs: list[list[dict]], points: int = 25) -> TrainingCurve:
    """Finished training episodes' coverage against steps, on a common grid (mean ± std over seeds)."""
    last = min(int(rows[-1]["global_step"]) for rows in runs)
    grid = np.linspace(0, last, points)
    curves: list[np.ndarray] = []  # one per seed
    for rows in runs:
        xs = np.array([int(r["global_step"]) for r in rows], float)
        cov = np.array(
            [float(r["episode_coverage"]) if r["episode_coverage"] not in ("", "nan") else math.nan for r in rows]
        )
        ok = np.isfinite(cov)
        curves.append(np.interp(grid, xs[ok], cov[ok]) if ok.any() else np.full(points, math.nan))
    ys = np.array(curves)
    any_finished = bool(np.isfinite(ys).any())
    return TrainingCurve(
        steps=grid.round().astype(int).tolist(),
        mean=np.asarray(np.nanmean(ys, 0)).round(4).tolist() if any_finished else [None] * points,
        std=np.asarray(np.nanstd(ys, 0)).round(4).tolist() if any_finished else [None] * points,
        per_seed=np.round(ys, 4).tolist(),
    )
