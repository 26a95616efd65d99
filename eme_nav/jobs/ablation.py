"""Ablation rows: each ablated method beside the same method of a reference benchmark, on the same seeds.

The reference and each ablation are folders given to ``eme-nav bench explore --out`` (an ablation needs
only its ``summary.json``); the reference may also be a benchmark's ``summary.json`` alone, whose
per-(seed x house) scores are enough once its run folder is gone. A row names the methods to compare,
``ablated:as_benchmarked`` separated by commas, or one name for the same method in both (``eme``;
``ride-noep:ride,noveld-noep:noveld``). The reference is summarised over the ablation's seeds
(0..n-1), so both sides meet the same starts, and P(as benchmarked > ablated) gets the benchmark's own
stratified-bootstrap interval over (seed x test house) scores. An ablation that has not written its
``summary.json`` yet gets a "not finished" row. :func:`compare` computes the rows, :func:`markdown`
sets them as a table, :func:`plot` draws both sides' IQM with its interval.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from eme_nav.errors import ConfigError
from eme_nav.jobs.explore_config import finished_seeds, saved_config
from eme_nav.jobs.explore_results import EVALUATIONS, BenchmarkSummary
from eme_nav.jobs.explore_summary import summarize
from eme_nav.records import to_json
from eme_nav.statistics import improvement_estimate, interval_estimate
from eme_nav.viz.plots import plot_intervals

HEADER = [
    "| row | method | as benchmarked | ablated | P(as benchmarked > ablated) | reading |",
    "|---|---|---|---|---|---|",
]


def parse_pairs(text: str) -> list[tuple[str, str]]:
    """``"ride-noep:ride,eme"`` -> [("ride-noep", "ride"), ("eme", "eme")]."""
    pairs = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        ablated, _, standard = item.partition(":")
        pairs.append((ablated, standard or ablated))
    if not pairs:
        raise ConfigError(f"--row PAIRS {text!r} names no method: give e.g. eme or ride-noep:ride")
    return pairs


def _interval(value: float, ci: list[float], digits: int = 3) -> str:
    return f"{value:.{digits}f} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def reading(ci: list[float]) -> str:
    """The plain rule: a side is better when P's interval excludes 0.5."""
    return "as benchmarked is better" if ci[0] > 0.5 else "ablated is better" if ci[1] < 0.5 else "not resolved"


def _iqm(scores) -> dict:
    value, ci = interval_estimate(scores)
    return {"value": round(value, 4), "ci": [round(c, 4) for c in ci]}


def _sides(summary: BenchmarkSummary, where: Path, seeds: int | None = None) -> dict[str, dict[str, dict]]:
    """Per method and evaluation its (seeds x houses) scores and their IQM with interval; with ``seeds``
    restricted to seeds 0..seeds-1 and the IQM computed again as ``summarize`` computes it (the same
    bootstrap on the same rows)."""
    sides: dict[str, dict[str, dict]] = {}
    for method, row in summary.methods.items():
        sides[method] = {}
        for evaluation in EVALUATIONS:
            side = row.scores_of(evaluation)
            if side.scores is None or side.iqm is None:
                raise ConfigError(
                    f"{where} was written before the per-(seed x house) scores existed: summarise its run folder "
                    "again (eme-nav jobs summarize) to compare it"
                )
            scores = side.scores if seeds is None else side.scores[:seeds]
            sides[method][evaluation] = {"scores": scores, "iqm": to_json(side.iqm) if seeds is None else _iqm(scores)}
    return sides


def _from_summary(path: Path, seeds: int) -> tuple[dict, list[str]]:
    """A saved summary's methods restricted to seeds 0..seeds-1, and its test houses."""
    saved = BenchmarkSummary.read(path)
    if saved.settings().seeds < seeds:
        raise ConfigError(
            f"{path} has {saved.settings().seeds} seeds and the ablation is compared on seeds "
            f"0-{seeds - 1}: compare with a reference that ran as many"
        )
    return _sides(saved, path, seeds), saved.houses or []


def _reference_methods(reference: Path, seeds: int) -> tuple[dict, list[str]]:
    """The reference benchmark's methods summarised over seeds 0..seeds-1, from its run folder or its summary,
    and its test houses."""
    if reference.is_file():
        return _from_summary(reference, seeds)
    if not (reference / "benchmark.json").exists():
        if (reference / "summary.json").exists():  # a stored stage (results/): its summary holds every score
            return _from_summary(reference / "summary.json", seeds)
        raise ConfigError(
            f"{reference} holds neither a benchmark's benchmark.json nor its summary.json: name a `bench explore` "
            "results folder, or a summary.json"
        )
    config = saved_config(reference)
    if finished_seeds(config, reference) < seeds:
        raise ConfigError(
            f"{reference} has not finished seeds 0-{seeds - 1} for every method, which the ablation "
            "is compared on: let the reference benchmark finish first"
        )
    summary = summarize(replace(config, seeds=seeds), reference)
    return _sides(summary, reference), summary.houses or []


def _without(side: dict, houses: list[str], without: tuple[str, ...]) -> dict:
    """One method's evaluation with the houses in ``without`` left out of its scores and its IQM recomputed."""
    if not without:
        return side
    keep = [k for k, h in enumerate(houses) if h not in without]
    scores = np.asarray(side["scores"], float)[:, keep]
    return {"scores": scores.tolist(), "iqm": _iqm(scores)}


def compare(
    reference: Path, rows: list[tuple[str, Path, str]], evaluation: str = "clean", without_houses: tuple[str, ...] = ()
) -> list[dict]:
    """One entry per (row, pair): both IQMs with intervals, P and its interval, or ``finished: False``.
    ``without_houses``: test houses left out on both sides (the IQMs are then recomputed from the scores)."""
    without = tuple(without_houses)
    references: dict[int, tuple[dict, list[str]]] = {}
    out = []
    for label, ablation, pairs_text in rows:
        pairs = parse_pairs(pairs_text)
        if not (ablation / "summary.json").exists():
            out += [
                {"row": label, "ablation": str(ablation), "ablated": a, "as_benchmarked": s, "finished": False}
                for a, s in pairs
            ]
            continue
        ablation_summary = BenchmarkSummary.read(ablation / "summary.json")
        seeds = ablation_summary.settings().seeds
        if seeds not in references:
            references[seeds] = _reference_methods(reference, seeds)
        standard_methods, houses = references[seeds]
        ablated_methods = _sides(ablation_summary, ablation / "summary.json")
        if (ablation_summary.houses or houses) != houses:
            raise ConfigError(
                f"{ablation} and {reference} are scored on different test houses: compare benchmarks "
                "run on the same --test-scenes"
            )
        unknown = sorted(set(without) - set(houses))
        if unknown:
            raise ConfigError(f"no test house {', '.join(unknown)} to leave out (the houses are {', '.join(houses)})")
        for ablated, standard in pairs:
            if ablated not in ablated_methods:
                raise ConfigError(f"{ablation} has no method {ablated!r} (it ran {', '.join(ablated_methods)})")
            if standard not in standard_methods:
                raise ConfigError(f"{reference} has no method {standard!r} (it ran {', '.join(standard_methods)})")
            a = _without(ablated_methods[ablated][evaluation], houses, without)
            b = _without(standard_methods[standard][evaluation], houses, without)
            if np.shape(a["scores"])[1] != np.shape(b["scores"])[1]:
                raise ConfigError(
                    f"{ablation} and {reference} are scored on different test houses: compare benchmarks "
                    "run on the same --test-scenes"
                )
            p, p_ci = improvement_estimate(np.array(b["scores"]), np.array(a["scores"]))
            entry = {
                "row": label,
                "ablation": str(ablation),
                "ablated": ablated,
                "as_benchmarked": standard,
                "finished": True,
                "seeds": seeds,
                "evaluation": evaluation,
                "as_benchmarked_iqm": b["iqm"],
                "ablated_iqm": a["iqm"],
                "p_as_benchmarked_better": {"p": p, "ci": p_ci},
                "reading": reading(p_ci),
            }
            out.append({**entry, "without_houses": list(without)} if without else entry)
    return out


def markdown(result: list[dict]) -> str:
    lines = list(HEADER)
    for r in result:
        name = label(r)
        if not r["finished"]:
            lines.append(f"| {r['row']} | {name} | — | not finished | — | — |")
            continue
        p = r["p_as_benchmarked_better"]
        lines.append(
            f"| {r['row']} | {name} | {_interval(r['as_benchmarked_iqm']['value'], r['as_benchmarked_iqm']['ci'])} | "
            f"{_interval(r['ablated_iqm']['value'], r['ablated_iqm']['ci'])} | {_interval(p['p'], p['ci'], 2)} | "
            f"{r['reading']} |"
        )
    return "\n".join(lines)


def label(row: dict) -> str:
    """How a row's method is named in the table and the plot: ``eme``, or ``ride-noep (against ride)``."""
    same = row["ablated"] == row["as_benchmarked"]
    return row["ablated"] if same else f"{row['ablated']} (against {row['as_benchmarked']})"


def plot(result: list[dict], out: Path, title: str | None = None) -> Path:
    """Each finished row's IQM with its 95 % interval, as benchmarked beside ablated, one column per row
    (titled by the seeds compared unless ``title`` is given)."""
    finished = [r for r in result if r["finished"]]
    if not finished:
        raise ConfigError("no ablation row has finished: nothing to plot")
    series: dict[str, dict[str, tuple[float, float, float]]] = {"as benchmarked": {}, "ablated": {}}
    for r in finished:
        column = f"{r['row']}: {r['ablated']}"
        for side, key in (("as benchmarked", "as_benchmarked_iqm"), ("ablated", "ablated_iqm")):
            series[side][column] = (r[key]["value"], *r[key]["ci"])
    seeds = sorted({r["seeds"] for r in finished})
    if title is None:
        on = f"seeds 0-{seeds[0] - 1}" if len(seeds) == 1 else "each row's seeds"
        title = f"ablated against as benchmarked ({on}, {finished[0]['evaluation']} evaluation)"
    return plot_intervals(series, out, "coverage ratio (IQM, 95% CI)", title)
