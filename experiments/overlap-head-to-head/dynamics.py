"""How the policy moved in each stage: the mean over seeds of each run's entropy (first and last 10
updates), approx_kl, clipfrac and explained variance, read from the runs' metrics.csv.

    python experiments/overlap-head-to-head/dynamics.py runs/overlap-head-to-head results/overlap-head-to-head/dynamics.json

(the runs come back from the archive with
`eme-nav jobs restore results/overlap-head-to-head/jobs.tar.xz runs/overlap-head-to-head`)."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np


def _mean(rows: list[dict], key: str) -> float:
    return float(np.mean([float(r[key]) for r in rows if r[key] not in ("", "nan")]))


def dynamics(runs: Path) -> dict:
    out: dict = {}
    for stage in ("in_turn", "overlap"):
        for method in ("eme", "noveld"):
            seeds = [list(csv.DictReader(p.open())) for p in sorted((runs / stage / "runs" / method).glob("seed*/metrics.csv"))]
            per_seed = {
                "entropy_first_10": [_mean(s[:10], "entropy") for s in seeds],
                "entropy_last_10": [_mean(s[-10:], "entropy") for s in seeds],
                "approx_kl": [_mean(s, "approx_kl") for s in seeds],
                "clipfrac": [_mean(s, "clipfrac") for s in seeds],
                "explained_variance": [_mean(s, "explained_variance") for s in seeds],
            }
            out.setdefault(stage, {})[method] = {
                "seeds": len(seeds),
                **{k: {"mean": round(float(np.mean(v)), 4), "std": round(float(np.std(v)), 4)} for k, v in per_seed.items()},
            }
    return out


if __name__ == "__main__":
    result = dynamics(Path(sys.argv[1]))
    Path(sys.argv[2]).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
