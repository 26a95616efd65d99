"""A benchmark's headline, generated from its ``summary.json``: the README's results block.

:func:`results_block` sets one ``bench explore`` summary as a short Markdown block: a table of every
method's held-out IQM with its 95 % interval (best first), one figure, two sentences read from the
numbers (the leading learned method and whether its interval clears the others'; where EME stands
against the random walk by the probability of improvement) and a link to the dated report.
:func:`update_readme` puts a block between the README's ``<!-- results:start -->`` and
``<!-- results:end -->`` markers; :func:`readme_results` does both from the files.
"""

from __future__ import annotations

import os
from pathlib import Path

from eme_nav.errors import ConfigError
from eme_nav.jobs.explore_results import BenchmarkSummary, Interval, Scores

START, END = "<!-- results:start -->", "<!-- results:end -->"
# how the tables and sentences name each method (the papers' spelling); a method not listed keeps its name
NAMES = {
    "none": "PPO (no bonus)",
    "eme": "EME",
    "eme-static": "EME-Static",
    "eme-ep": "EME-EP",
    "icm": "ICM",
    "rnd": "RND",
    "ride": "RIDE",
    "ride-noep": "RIDE w/o EP",
    "noveld": "NovelD",
    "noveld-noep": "NovelD w/o EP",
    "e3b": "E3B",
    "liberty": "LIBERTY",
    "random": "random",
    "frontier": "frontier (true map)",
}
MAX_BLOCK = 1500  # characters: the block is a headline, the report has the rest


def method_name(method: str) -> str:
    """The name a reader knows a method by: ``noveld`` -> ``NovelD``."""
    return NAMES.get(method, method)


def _interval(iqm: Interval) -> str:
    return f"{iqm.value:.3f} [{iqm.ci[0]:.3f}, {iqm.ci[1]:.3f}]"


def _overlap(a: Interval, b: Interval) -> bool:
    return a.ci[0] <= b.ci[1] and b.ci[0] <= a.ci[1]


def _iqm(summary: BenchmarkSummary, method: str, evaluation: str) -> Interval:
    iqm = summary.methods[method].scores_of(evaluation).iqm
    if iqm is None:
        raise ConfigError(f"the summary's {method} has no IQM (written before the score-matrix statistics)")
    return iqm


def _names(methods: list[str]) -> str:
    names = [method_name(m) for m in methods]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def iqm_table(summary: BenchmarkSummary, evaluation: str = "clean") -> str:
    """| method | IQM [95 % CI] |, every method of the summary, best first."""
    rows = sorted(summary.methods, key=lambda m: -_iqm(summary, m, evaluation).value)
    lines = ["| method | held-out IQM [95 % CI] |", "|---|---|"]
    lines += [f"| {method_name(m)} | {_interval(_iqm(summary, m, evaluation))} |" for m in rows]
    return "\n".join(lines)


def leader_sentence(summary: BenchmarkSummary, evaluation: str = "clean") -> str:
    """Which learned method covers the most, and whether its interval clears every other learned method's."""
    learned = [m for m, r in summary.methods.items() if r.kind == "learned"]
    if not learned:
        raise ConfigError("the summary has no learned method: there is no leader to name")
    best = max(learned, key=lambda m: _iqm(summary, m, evaluation).value)
    top = _iqm(summary, best, evaluation)
    close = [m for m in learned if m != best and _overlap(top, _iqm(summary, m, evaluation))]
    where = "clear of every other learned method's" if not close else f"overlapping {_names(close)}'s"
    return (
        f"Among the learned methods {method_name(best)} covers the most (IQM {_interval(top)}), its interval {where}."
    )


def comparison_sentence(
    summary: BenchmarkSummary, method: str = "eme", baseline: str = "random", evaluation: str = "clean"
) -> str:
    """Where ``method`` stands against ``baseline``: P(method > baseline)'s interval decides (the benchmark's
    rule: it excludes 0.5), the IQMs with their intervals say by how much."""
    methods = summary.methods
    for m in (method, baseline):
        if m not in methods:
            raise ConfigError(f"the summary has no method {m!r} (it ran {', '.join(methods)})")
    ours: Scores = methods[method].scores_of(evaluation)
    p = ours.improvement(baseline)
    if p is None:
        raise ConfigError(f"the summary has no probability of improvement of {method} over {baseline}")
    low, high = p.ci
    verdict = (
        f"covers more than {method_name(baseline)}"
        if low > 0.5
        else f"covers less than {method_name(baseline)}"
        if high < 0.5
        else f"is not told apart from {method_name(baseline)}"
    )
    return (
        f"{method_name(method)} {verdict} (IQM {_interval(_iqm(summary, method, evaluation))} against "
        f"{_interval(_iqm(summary, baseline, evaluation))}; "
        f"P({method_name(method)} > {method_name(baseline)}) = {p.p:.2f} [{low:.2f}, {high:.2f}])."
    )


def results_block(
    summary: BenchmarkSummary,
    figure: str,
    report: str,
    method: str = "eme",
    baseline: str = "random",
    evaluation: str = "clean",
) -> str:
    """The README's results block: the IQM table, the figure, two sentences from the numbers, the report's link.
    ``figure`` and ``report`` are link targets as the README reaches them (relative to its folder)."""
    config = summary.settings()
    reward_free = "reward-free " if config.train.env.reward == "none" else ""
    block = "\n".join(
        [
            f"Held-out coverage of the {len(summary.houses or [])} unseen test houses after "
            f"{config.train.run.total_steps:,} {reward_free}training steps, {config.seeds} seeds per method:",
            "",
            iqm_table(summary, evaluation),
            "",
            f"![held-out coverage, IQM with 95 % intervals]({figure})",
            "",
            f"{leader_sentence(summary, evaluation)} {comparison_sentence(summary, method, baseline, evaluation)}",
            "",
            f"Settings, reading and evidence: [the report]({report}).",
        ]
    )
    if len(block) > MAX_BLOCK:
        raise ConfigError(
            f"the results block is {len(block)} characters, over the {MAX_BLOCK} a headline may take: "
            "shorten the figure's and the report's paths"
        )
    return block


def replace_block(text: str, block: str, source: str = "the README") -> str:
    """``text`` with everything between the results markers replaced by ``block``."""
    if text.count(START) != 1 or text.count(END) != 1 or text.index(START) > text.index(END):
        raise ConfigError(f"{source} needs one {START} line followed by one {END} line, where the results block goes")
    if START in block or END in block:
        raise ConfigError("the results block must not contain the results markers")
    head, rest = text.split(START)
    _, tail = rest.split(END)
    return f"{head}{START}\n{block.strip()}\n{END}{tail}"


def update_readme(readme: Path, block: str) -> bool:
    """Write ``block`` between the README's results markers (atomically); returns whether the README changed."""
    text = readme.read_text()
    new = replace_block(text, block, str(readme))
    if new == text:
        return False
    tmp = readme.with_name(readme.name + ".tmp")
    tmp.write_text(new)
    os.replace(tmp, readme)
    return True


def readme_results(summary_path: Path, readme: Path, figure: str, report: str) -> bool:
    """:func:`results_block` of a ``summary.json`` into the README, after checking that the figure and the
    report it links exist beside the README; returns whether the README changed."""
    for target in (figure, report):
        if not (readme.parent / target.split("#")[0]).is_file():
            raise ConfigError(f"{target} is not a file relative to {readme.parent}: the README's link would be broken")
    return update_readme(readme, results_block(BenchmarkSummary.read(summary_path), figure, report))
