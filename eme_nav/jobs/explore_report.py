"""A benchmark's summary as people read it: ``summary.json``, the Markdown tables of ``summary.md``
and the plots (IQM with intervals, P(improvement), held-out and training curves)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from eme_nav.jobs.explore_config import ExploreBenchConfig, scene_name
from eme_nav.jobs.explore_results import BenchmarkSummary, HeldOutCurve, Interval, MethodSummary, Scores, TaskScores
from eme_nav.jobs.explore_summary import baselines, curve_score
from eme_nav.training.results import MeanStd
from eme_nav.training.run_folder import write_json_atomic
from eme_nav.viz.plots import plot_bars, plot_curves, plot_interval_curves, plot_intervals


def write_summary(config: ExploreBenchConfig, summary: BenchmarkSummary, out: Path) -> None:
    """``summary.json``, ``summary.md`` and the plots, into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(summary.to_json(), out / "summary.json")
    _write_atomic(out / "summary.md", summary_markdown(config, summary))
    _plots(config, summary, out)


def _pm(d: MeanStd, digits: int = 3) -> str:
    return f"{d.mean:.{digits}f} ± {d.std:.{digits}f}"


def _ci(value: float, ci: list[float], digits: int = 3) -> str:
    return f"{value:.{digits}f} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def _iqm(r: Scores) -> str:
    return _ci(_known(r.iqm).value, _known(r.iqm).ci)


def _known(iqm: Interval | None) -> Interval:
    if iqm is None:
        raise ValueError("a summary written before the score-matrix statistics has no IQM to report")
    return iqm


def _p(r: Scores | TaskScores, baseline: str) -> str:
    p = r.improvement(baseline)
    return _ci(p.p, p.ci, 2) if p else "—"


def _navigation_markdown(config: ExploreBenchConfig, summary: BenchmarkSummary) -> list[str]:
    """A goal task's table per evaluation: success and SPL, IQM [95% CI] over seeds x houses, and P(improvement)."""
    if config.task == "explore":
        return []
    lines = [
        f"On the {config.task} task ({config.train.env.reward} reward), evaluated on the first {config.episodes} "
        f"episodes per house of `{config.test_episodes_file}` (habitat's success and SPL; P(X > Y) as for coverage "
        "below, over the same score matrices; PPO alone is `none`):",
    ]
    for name, title in (("clean", ""), ("noisy", "With the Noisy-TV screen in every test scene:")):
        lines += (
            [""]
            + ([title, ""] if title else [])
            + [
                "| method | success IQM [95% CI] | SPL IQM [95% CI] | success mean ± std | P(success > PPO) "
                "| P(SPL > PPO) | P(SPL > random) | P(SPL > EME) |",
                "|---|---|---|---|---|---|---|---|",
            ]
        )
        for m, r in summary.methods.items():
            nav = r.scores_of(name).navigation or {}
            if not nav:
                continue
            success, spl = nav["success"], nav["spl"]
            lines.append(
                f"| {m} | {_ci(success.iqm.value, success.iqm.ci)} | {_ci(spl.iqm.value, spl.iqm.ci)} | "
                f"{_pm(success.mean)} | {_p(success, 'none')} | {_p(spl, 'none')} | {_p(spl, 'random')} | "
                f"{_p(spl, 'eme')} |"
            )
    return lines + ["", "Coverage on the same episodes:", ""]


def summary_markdown(config: ExploreBenchConfig, summary: BenchmarkSummary) -> str:
    """The tables people read: test split clean and Noisy-TV, the held-out curve, the extra scenes."""
    c, t, env = config, config.train, config.train.env
    stats = summary.statistics
    houses = summary.houses or []
    if stats is None:
        raise ValueError("a summary written before the score-matrix statistics cannot be drawn as today's report")
    interim = summary.interim  # eme_nav.jobs.job_store.summarize_finished: a benchmark still running
    lines = (
        [
            f"**Interim:** the {interim.finished_seeds} of its {interim.of_seeds} seeds that every method "
            "has finished; the benchmark is still running.",
            "",
        ]
        if interim
        else []
    ) + [
        f"Held-out {'coverage' if c.task == 'explore' else c.task + ' results'} after {t.run.total_steps:,} "
        f"{'reward-free ' if env.reward == 'none' else ''}training "
        f"steps ({env.num_envs} envs, {env.resolution}x{env.resolution} RGB-D, "
        f"{'CNN + GRU' if t.policy.recurrent else 'feed-forward CNN'} policy) "
        f"on `{env.scenes}`{' with the Noisy-TV screen on' if env.noisy_tv else ''}"
        f"{' with the coverage reward' if env.reward == 'coverage' else ''}"
        f"{'' if t.bonus.normalize else ', the bonus added raw (no normaliser)'}; "
        f"evaluated on `{c.test_scenes}`, {c.episodes} episodes of {env.episode_steps} steps per scene, "
        f"{c.seeds} seeds (seed s trains with seed s and evaluates with eval seed s). "
        "Noisy-TV in view: the share of evaluation steps with the screen in sight.",
        "",
        f"Statistics over a score matrix of {c.seeds} seeds x {len(houses)} test houses (one score per "
        "seed and house: the mean coverage of its episodes there): IQM (the mean of the middle 50 % of the scores), "
        "mean ± std of the seeds' overall coverage, and P(X > Y), the chance that a seed of X covers more of a house "
        "than a seed of Y "
        f"(ties count a half), averaged over houses; intervals are {stats.confidence:.0%} percentile intervals from "
        f"{stats.replicates:,} stratified-bootstrap replicates (seeds resampled with replacement within each house; "
        f"numpy seed {stats.seed}), as in rliable (Agarwal et al. 2021).",
        "",
        *_navigation_markdown(c, summary),
        "| method | IQM [95% CI] | mean ± std | P(> random) | P(> EME) | explored m² | forward moves | train steps/s "
        "| cost vs PPO |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m, r in summary.methods.items():
        speed = f"{r.sps:.0f}" if r.sps is not None else "—"
        cost = f"{r.cost_vs_ppo:.2f}x" if r.cost_vs_ppo else "—"
        clean = r.clean
        forward = f"{clean.action_fractions['move_forward']:.0%}" if clean.action_fractions else "—"
        lines.append(
            f"| {m} | {_iqm(clean)} | {_pm(clean.coverage)} | "
            f"{_p(clean, 'random')} | {_p(clean, 'eme')} | {_pm(clean.explored_m2, 1)} | {forward} | "
            f"{speed} | {cost} |"
        )
    lines += [
        "",
        "With the Noisy-TV screen in every test scene:",
        "",
        "| method | IQM [95% CI] | mean ± std | P(> random) | P(> EME) | explored m² | Noisy-TV in view |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, r in summary.methods.items():
        noisy = r.noisy
        screen = noisy.screen_in_view
        in_view = f"{screen.mean:.0%} ± {screen.std:.0%}" if screen else "—"
        lines.append(
            f"| {m} | {_iqm(noisy)} | {_pm(noisy.coverage)} | "
            f"{_p(noisy, 'random')} | {_p(noisy, 'eme')} | {_pm(noisy.explored_m2, 1)} | {in_view} |"
        )
    lines += _curve_markdown(c, summary) + _extra_markdown(c, summary) + _update_size_markdown(summary)
    if summary.ppo_sps:
        lines += [
            "",
            f"Training speed measured side by side in one process before the jobs: plain PPO "
            f"{summary.ppo_sps:.0f} steps/s, the environment alone {summary.env_only_sps or float('nan'):.0f} steps/s.",
        ]
    return "\n".join(lines) + "\n"


def _curve_markdown(config: ExploreBenchConfig, summary: BenchmarkSummary) -> list[str]:
    """The held-out learning curve as a table: IQM [95% CI] at each kept checkpoint."""
    learned = [h for r in summary.methods.values() if (h := r.heldout_curve) is not None and h.learned]
    if not learned:
        return []
    steps = learned[0].steps or []
    lines = [
        "",
        f"Held-out {learned[0].score or 'coverage'} during training (clean `{config.test_scenes}`, IQM [95% CI] over "
        "seeds x houses; "
        f"{config.curve_episodes} episode(s) per scene at each point, the final policy's evaluation at the last; "
        "reference agents do not learn):",
        "",
        "| method | " + " | ".join(f"{s:,} steps" for s in steps) + " |",
        "|---|" + "---|" * len(steps),
    ]
    for m, r in summary.methods.items():
        if r.heldout_curve is not None:
            lines.append(f"| {m} | " + " | ".join(_curve_cells(r.heldout_curve, len(steps))) + " |")
    return lines


def _curve_cells(h: HeldOutCurve, points: int) -> list[str]:
    """A held-out curve's IQM [95% CI] per point (a reference agent's one value at every point)."""
    if isinstance(h.iqm, list):
        return [_ci(v, ci) for v, ci in zip(h.iqm, h.ci)]  # type: ignore[arg-type]
    return [_ci(h.iqm, h.ci)] * points  # type: ignore[arg-type]


def _update_size_markdown(summary: BenchmarkSummary) -> list[str]:
    """The gradient norms that show whether every method's policy got comparable update sizes."""
    sized = {m: u for m, r in summary.methods.items() if (u := r.update_size) and "value_over_policy" in u}
    if not sized:
        return []
    lines = [
        "",
        "Update sizes (per run, the median over its updates; mean ± std over seeds): the actor's and the critic's "
        "gradient norms on the first minibatch, their ratio, the norm before clipping to 0.8, the share of "
        "minibatches clipped:",
        "",
        "| method | policy gradient | value gradient | value / policy | before clipping | clipped |",
        "|---|---|---|---|---|---|",
    ]
    for m, u in sized.items():
        lines.append(
            f"| {m} | {_pm(u['grad_norm_policy'])} | {_pm(u['grad_norm_value'])} | {_pm(u['value_over_policy'], 2)} "
            f"| {_pm(u['grad_norm'])} | {u['grad_clipped'].mean:.0%} |"
        )
    return lines


def _extra_markdown(config: ExploreBenchConfig, summary: BenchmarkSummary) -> list[str]:
    """Coverage on each extra unseen scene (not part of the test split): IQM and mean with intervals over seeds."""
    if not config.extra_test_scenes:
        return []
    names = [scene_name(s) for s in config.extra_test_scenes]
    lines = [
        "",
        f"Extra unseen scenes, clean, {config.episodes} episodes each (not in the test-split statistics; "
        "IQM and mean [95% CI] over seeds):",
        "",
        "| method | " + " | ".join(f"{n} IQM | {n} mean" for n in names) + " |",
        "|---|" + "---|---|" * len(names),
    ]
    for m, r in summary.methods.items():
        cells = [
            f"{_iqm(e)} | {_ci(e.coverage.mean, e.mean_ci or [float('nan')] * 2)}"
            for e in ((r.extra_test_scenes or {})[n] for n in names)
        ]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return lines


def _plots(config: ExploreBenchConfig, summary: BenchmarkSummary, out: Path) -> None:
    methods = summary.methods
    trained = {m: r.curve for m, r in methods.items() if r.curve is not None}
    if trained:
        plot_curves(
            {m: np.array(c.per_seed, float) for m, c in trained.items()},
            out / "training_coverage.png",
            "training steps",
            "episode coverage (train scenes)",
            "coverage during training (mean ± std over seeds)",
            x={m: np.array(c.steps) for m, c in trained.items()},
            runs="seeds",
        )
    for name, title in (("clean", "held-out coverage"), ("noisy", "held-out coverage, Noisy-TV")):
        plot_bars(
            {m: (r.scores_of(name).coverage.mean, r.scores_of(name).coverage.std) for m, r in methods.items()},
            out / f"heldout_{name}.png",
            "coverage ratio",
            f"{title} ({config.test_scenes})",
        )
    if config.task != "explore":
        plot_intervals(
            {
                label: {m: _triple(s.iqm.value, s.iqm.ci) for m, r in methods.items() if (s := _task_score(r, score))}
                for score, label in (("success", "success"), ("spl", "SPL"))
            },
            out / "task_iqm.png",
            "IQM, 95% CI",
            f"held-out success and SPL ({config.task}, {config.seeds} seeds x {len(summary.houses or [])} houses)",
        )
    plot_intervals(
        {
            label: {m: _interval_row(r, name) for m, r in methods.items()}
            for name, label in (("clean", "clean"), ("noisy", "Noisy-TV"))
        },
        out / "heldout_iqm.png",
        "coverage ratio (IQM, 95% CI)",
        f"held-out coverage ({config.test_scenes}, {config.seeds} seeds x {len(summary.houses or [])} houses)",
    )
    for name, suffix in (("clean", ""), ("noisy", ", Noisy-TV")):
        series = {
            f"over {_baseline_label(b)}": {
                m: _triple(p.p, p.ci) for m, r in methods.items() if (p := _headline(r, name, config.task, b))
            }
            for b in baselines(config.task)
            if b in methods
        }
        if any(series.values()):
            plot_intervals(
                {k: v for k, v in series.items() if v},
                out / f"prob_improvement_{name}.png",
                f"P(method > baseline), 95% CI{'' if config.task == 'explore' else ', SPL'}",
                f"probability of improvement{suffix}",
                reference=0.5,
            )
    if config.eval_points:
        curves = {m: h for m, r in methods.items() if (h := r.heldout_curve) is not None}
        learned = {m: _interval_curve(h) for m, h in curves.items() if h.learned}
        flat = {m: _triple(h.iqm, h.ci) for m, h in curves.items() if not h.learned}  # type: ignore[arg-type]
        if learned:
            plot_interval_curves(
                learned,
                out / "heldout_curve.png",
                "training steps",
                f"{curve_score(config.task)} (IQM, 95% CI)",
                f"held-out {curve_score(config.task)} during training ({config.test_scenes})",
                flat=flat,
            )


def _baseline_label(baseline: str) -> str:
    return {"eme": "EME", "none": "PPO alone"}.get(baseline, baseline)


def _task_score(r: MethodSummary, score: str, evaluation: str = "clean") -> TaskScores | None:
    return (r.scores_of(evaluation).navigation or {}).get(score)


def _headline(r: MethodSummary, evaluation: str, task: str, baseline: str):
    """P(improvement) of what the task is judged on: coverage when exploring, SPL on a goal task."""
    if task == "explore":
        return r.scores_of(evaluation).improvement(baseline)
    score = _task_score(r, "spl", evaluation)
    return score.improvement(baseline) if score else None


def _interval_row(r: MethodSummary, evaluation: str) -> tuple[float, float, float]:
    iqm = _known(r.scores_of(evaluation).iqm)
    return _triple(iqm.value, iqm.ci)


def _triple(value: float, ci) -> tuple[float, float, float]:
    """``(estimate, low, high)``, as the interval plots take them."""
    return float(value), float(ci[0]), float(ci[1])


def _interval_curve(h: HeldOutCurve) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A saved held-out curve as ``(steps, IQM, low, high)`` arrays (``ci`` holds one ``[low, high]`` per point)."""
    low, high = zip(*h.ci)
    return np.array(h.steps, float), np.array(h.iqm, float), np.array(low, float), np.array(high, float)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
