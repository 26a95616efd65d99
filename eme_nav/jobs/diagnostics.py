"""What a benchmark's runs did inside: how far each policy moved per update, and what its bonus measured.

From each finished run's ``metrics.csv`` (a ``bench explore --out`` folder's ``runs/<method>/seed<k>/``),
per method, the mean ± std over runs of each run's median over the first, middle and last third of
its updates: the policy's change per update (PPO's approx_kl and clip fraction) beside the critic's
gradient against the actor's, which is what a bonus's scale shifts on the shared encoder; and the
bonus's own logged quantities (its turn / forward ratio; for EME and its ablations the scale factor,
d_E's drift and the target's parts). :func:`diagnose` computes them, :func:`markdown` sets them as
tables, :func:`write_json` keeps them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from eme_nav.errors import ConfigError
from eme_nav.training.run_folder import read_metrics, write_json_atomic

THIRDS = ("first", "middle", "last")


def _value(row: dict, key: str) -> float:
    try:
        return float(row[key])
    except (KeyError, ValueError):  # absent, or an empty cell
        return math.nan


def _ratio(row: dict, numerator: str, denominator: str) -> float:
    a, b = _value(row, numerator), _value(row, denominator)
    return a / b if math.isfinite(a) and math.isfinite(b) and b != 0 else math.nan


def _column(key: str):
    return lambda row: _value(row, key)


# name: (the column a run must have logged, the quantity of one update)
UPDATE = {
    "approx KL": ("approx_kl", _column("approx_kl")),
    "clip fraction": ("clipfrac", _column("clipfrac")),
    "value / policy gradient": ("grad_norm_value", lambda r: _ratio(r, "grad_norm_value", "grad_norm_policy")),
}
BONUS = {
    "turn / forward bonus": ("bonus_turn_vs_forward", _column("bonus_turn_vs_forward")),
    "free forward / turn bonus": ("bonus_forward_free", lambda r: _ratio(r, "bonus_forward_free", "bonus_turn")),
    "blocked forward bonus": ("bonus_forward_blocked", _column("bonus_forward_blocked")),
    "free share of forward": ("forward_free_share", _column("forward_free_share")),
    "factor > 1": ("bonus_scale_above_one", _column("bonus_scale_above_one")),
    "mean factor": ("bonus_scale_mean", _column("bonus_scale_mean")),
    "largest factor": ("bonus_scale_max", _column("bonus_scale_max")),
    "d_E drift": ("bonus_d_E_drift", _column("bonus_d_E_drift")),
    "bootstrap / target": ("bonus_bootstrap", lambda r: _ratio(r, "bonus_bootstrap", "bonus_target")),
    "KL / target": ("bonus_kl", lambda r: _ratio(r, "bonus_kl", "bonus_target")),
}


def _finite(values) -> np.ndarray:
    values = np.asarray(values, float)
    return values[np.isfinite(values)]


def per_third(rows: list[dict], of) -> list[float]:
    """The median of ``of(row)`` over each third of a run's updates (nan for a third without values)."""
    parts = [_finite([of(rows[i]) for i in part]) for part in np.array_split(np.arange(len(rows)), 3)]
    return [float(np.median(p)) if p.size else math.nan for p in parts]


def _mean_std(values) -> dict:
    v = _finite(values)
    return (
        {"mean": round(float(v.mean()), 4), "std": round(float(v.std()), 4)} if v.size else {"mean": None, "std": None}
    )


def diagnose(benchmark: Path, seeds: int | None = None) -> dict:
    """{method: {"runs": n, quantity: {third: {mean, std}}}} over the runs that finished training
    (seeds 0..seeds-1 only, when given, so it matches a summary over that many seeds)."""
    if not (benchmark / "runs").is_dir():
        raise ConfigError(f"{benchmark}: no runs/ folder; give the folder that `bench explore --out` wrote")
    result = {}
    for method_dir in sorted((benchmark / "runs").iterdir()):
        runs = [
            d
            for d in sorted(method_dir.glob("seed*"))
            if (d / "train.json").exists() and (seeds is None or int(d.name[len("seed") :]) < seeds)
        ]
        logs = [read_metrics(d) for d in runs]
        if not logs or "grad_norm_policy" not in logs[0][0]:
            continue  # a reference agent (it does not train), or no run finished training yet
        row: dict = {"runs": len(logs)}
        for name, (column, of) in {**UPDATE, **BONUS}.items():
            if column in logs[0][0]:
                per_run = np.array([per_third(rows, of) for rows in logs])  # (runs, thirds)
                row[name] = {third: _mean_std(per_run[:, k]) for k, third in enumerate(THIRDS)}
        result[method_dir.name] = row
    return result


def _cell(stat: dict) -> str:
    return "—" if stat["mean"] is None else f"{stat['mean']:.3g} ± {stat['std']:.2g}"


def markdown(result: dict) -> str:
    lines = []
    for title, names in (("How far each policy moved per update", UPDATE), ("What the bonus measured", BONUS)):
        shown = [n for n in names if any(n in row for row in result.values())]
        lines += [
            f"{title} (first / middle / last third of the updates; mean ± std over runs of per-run medians):",
            "",
            "| method | runs | " + " | ".join(shown) + " |",
            "|---|---|" + "---|" * len(shown),
        ]
        for method, row in result.items():
            if any(n in row for n in shown):
                cells = [" / ".join(_cell(row[n][t]) for t in THIRDS) if n in row else "—" for n in shown]
                lines.append(f"| {method} | {row['runs']} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def write_json(result: dict, path: Path) -> None:
    """The numbers of :func:`diagnose` as strict JSON (no NaN: a quantity without values is null)."""
    json.dumps(result, allow_nan=False)  # refuses a NaN before anything is written
    write_json_atomic(result, path)
