"""Keep issue 11's finished benchmark jobs in the repository, so a run folder lost between sessions resumes.

    .venv/bin/python tools/issue11_jobs.py save RUNS_DIR STORE_DIR
    .venv/bin/python tools/issue11_jobs.py restore STORE_DIR RUNS_DIR

Each benchmark under RUNS_DIR (a ``bench explore --out`` folder with a ``benchmark.json``) is
copied to STORE_DIR/<its name>/: its ``benchmark.json`` and, for every finished job (all its
evaluations written), the small files ``bench explore`` reads back — ``train.json``,
``metrics.csv`` and the evaluation, curve and extra-scene JSONs — without checkpoints, maps or
the evaluation episodes' per-step coverage traces (95 % of an evaluation's bytes; no summary reads them).
``restore`` copies them back where ``bench explore`` looks, never over a file that is there, so
the benchmark skips those jobs and runs the rest. Unfinished jobs are not kept: they retrain.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from eme_nav.jobs.bench_explore import job_done, saved_config
from eme_nav.training.train import write_json_atomic

KEPT = ("train.json", "metrics.csv", "eval_clean.json", "eval_noisy.json", "curve/*.json", "extra/*.json")


def _copy_without_traces(path: Path, dest: Path) -> None:
    if path.suffix != ".json":
        shutil.copy2(path, dest)
        return
    result = json.loads(path.read_text())
    for episode in result.get("episodes", []) if isinstance(result, dict) else []:
        episode.pop("curve", None)
    write_json_atomic(result, dest)


def save(runs: Path, store: Path) -> int:
    """Copy every finished job's small files; returns how many jobs are stored."""
    stored = 0
    for bench in sorted(p.parent for p in runs.glob("*/benchmark.json")):
        config = saved_config(bench)
        target = store / bench.name
        target.mkdir(parents=True, exist_ok=True)
        shutil.copy2(bench / "benchmark.json", target / "benchmark.json")
        for method in config.methods:
            for seed in range(config.seeds):
                job = bench / "runs" / method / f"seed{seed}"
                if not job_done(config, bench, method, seed):
                    continue
                for pattern in KEPT:
                    for path in job.glob(pattern):
                        dest = target / path.relative_to(bench)
                        dest.parent.mkdir(parents=True, exist_ok=True)
                        _copy_without_traces(path, dest)
                stored += 1
    return stored


def restore(store: Path, runs: Path) -> int:
    """Copy the stored files back, keeping any file already in RUNS_DIR; returns how many were copied."""
    copied = 0  # a store not made yet has nothing to restore
    for path in sorted(p for p in store.rglob("*") if p.is_file()):
        dest = runs / path.relative_to(store)
        if not dest.exists():
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, dest)
            copied += 1
    return copied


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("save", "restore"))
    parser.add_argument("source", type=Path)
    parser.add_argument("target", type=Path)
    args = parser.parse_args(argv)
    if args.action == "save" and not args.source.is_dir():
        print(f"issue11_jobs: {args.source} is not a folder", file=sys.stderr)
        return 2
    if args.action == "save":
        print(f"{save(args.source, args.target)} finished jobs stored in {args.target}")
    else:
        print(f"{restore(args.source, args.target)} files restored to {args.target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
