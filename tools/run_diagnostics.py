"""What a benchmark's runs did inside, from their metrics.csv: effective policy steps and the bonus's own quantities.

    .venv/bin/python tools/run_diagnostics.py runs/h2h/clean [--json out.json]

Two markdown tables, per method over the seeds that finished training (mean ± std over seeds of
per-run medians, over the first, middle and last third of the updates):

- **effective policy step**: the actor's gradient norm after the shared clip,
  ``grad_norm_policy * min(1, max_grad_norm / grad_norm)`` (first minibatch's actor gradient,
  the mean norm before clipping), the number that says whether the methods' policies moved by
  comparable amounts for the same advantages, with the value/policy gradient ratio beside it;
- **what the bonus measures**: the raw bonus's turn/forward ratio, and for EME and its ablations
  the share of transitions with a scale factor above 1, the mean factor, d_E's drift from its
  initialisation, and how much of the metric's target is the bootstrapped term and the KL.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

MAX_GRAD_NORM = 0.8  # PPOConfig.max_grad_norm, the paper's Table 8
THIRDS = ("first", "middle", "last")


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _value(row: dict, key: str) -> float:
    text = row.get(key, "")
    return float(text) if text not in ("", "nan") else math.nan


def _finite(values) -> np.ndarray:
    values = np.asarray(values, float)
    return values[np.isfinite(values)]


def _per_third(rows: list[dict], of) -> list[float]:
    """The median of ``of(row)`` over each third of a run's updates (nan for a third without updates)."""
    parts = [_finite([of(rows[i]) for i in part]) for part in np.array_split(np.arange(len(rows)), 3)]
    return [float(np.median(p)) if p.size else math.nan for p in parts]


def _mean_std(values) -> dict:
    v = _finite(values)
    return {"mean": round(float(v.mean()), 4) if v.size else math.nan,
            "std": round(float(v.std()), 4) if v.size else math.nan, "seeds": int(v.size)}


def _effective_step(row: dict) -> float:
    return _value(row, "grad_norm_policy") * min(1.0, MAX_GRAD_NORM / _value(row, "grad_norm"))


def _share(row: dict, key: str, whole: str) -> float:
    return _value(row, key) / _value(row, whole)


# name: (the column a run must have logged, the quantity of one update)
QUANTITIES = {
    "effective policy step": ("grad_norm_policy", _effective_step),
    "value / policy gradient": ("grad_norm_value", lambda r: _value(r, "grad_norm_value") / _value(r, "grad_norm_policy")),
    "turn / forward bonus": ("bonus_turn_vs_forward", lambda r: _value(r, "bonus_turn_vs_forward")),
    "factor > 1": ("bonus_scale_above_one", lambda r: _value(r, "bonus_scale_above_one")),
    "mean factor": ("bonus_scale_mean", lambda r: _value(r, "bonus_scale_mean")),
    "d_E drift": ("bonus_d_E_drift", lambda r: _value(r, "bonus_d_E_drift")),
    "bootstrap / target": ("bonus_bootstrap", lambda r: _share(r, "bonus_bootstrap", "bonus_target")),
    "KL / target": ("bonus_kl", lambda r: _share(r, "bonus_kl", "bonus_target")),
}
STEP_TABLE = ("effective policy step", "value / policy gradient")
BONUS_TABLE = ("turn / forward bonus", "factor > 1", "mean factor", "d_E drift", "bootstrap / target", "KL / target")


def diagnose(benchmark: Path) -> dict:
    """{method: {quantity: {third: {mean, std, seeds}}}} over the runs that finished training."""
    result = {}
    for method_dir in sorted((benchmark / "runs").iterdir()):
        logs = [_rows(seed / "metrics.csv") for seed in sorted(method_dir.glob("seed*")) if (seed / "train.json").exists()]
        if not logs or "grad_norm_policy" not in logs[0][0]:
            continue  # a reference agent (no training) or a run still training
        row = {}
        for name, (column, of) in QUANTITIES.items():
            if column not in logs[0][0]:
                continue
            per_run = np.array([_per_third(rows, of) for rows in logs])  # (runs, thirds)
            row[name] = {third: _mean_std(per_run[:, k]) for k, third in enumerate(THIRDS)}
        result[method_dir.name] = row
    return result


def _cell(stat: dict) -> str:
    return "—" if math.isnan(stat["mean"]) else f"{stat['mean']:.3g} ± {stat['std']:.2g}"


def markdown(result: dict) -> str:
    lines = []
    for title, names in (("Update sizes", STEP_TABLE), ("What the bonus measures", BONUS_TABLE)):
        shown = [n for n in names if any(n in row for row in result.values())]
        lines += [f"{title} (first / middle / last third of the updates; mean ± std over seeds of per-run medians):", "",
                  "| method | seeds | " + " | ".join(shown) + " |", "|---|---|" + "---|" * len(shown)]
        for method, row in result.items():
            if not any(n in row for n in shown):
                continue
            seeds = next(iter(row.values()))["first"]["seeds"]
            cells = [" / ".join(_cell(row[n][t]) for t in THIRDS) if n in row else "—" for n in shown]
            lines.append(f"| {method} | {seeds} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("benchmark", type=Path, help="the folder given to `bench explore --out`")
    parser.add_argument("--json", type=Path, help="also write the numbers as JSON")
    args = parser.parse_args(argv)
    if not (args.benchmark / "runs").is_dir():
        print(f"{args.benchmark}: no runs/ folder; give the folder that `bench explore --out` wrote", file=sys.stderr)
        return 2
    result = diagnose(args.benchmark)
    print(markdown(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
