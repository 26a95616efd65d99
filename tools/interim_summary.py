"""Summarise the finished seeds of a `bench explore` that is still running, without touching it.

    PYTHONPATH=/work/h2h-code .venv/bin/python tools/interim_summary.py runs/h2h/clean --out runs/h2h/interim/clean

A benchmark runs seed-major, so after a while the first seeds of every method are done while later
ones are still training. This writes the benchmark's own summary.json, summary.md and plots for
the largest n such that seeds 0..n-1 of every method have all their files, into ``--out`` (never
into the benchmark's folder, which the running benchmark owns). Run it with the code the benchmark
runs (PYTHONPATH), so the statistics are the ones the finished benchmark will write.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields, replace
from pathlib import Path

from eme_nav.jobs import bench_explore as bench
from eme_nav.training.train import write_json_atomic


def load_config(folder: Path) -> bench.ExploreBenchConfig:
    """The benchmark's settings as it saved them; a setting added since had the value it then ran with."""
    saved = {**bench.BEFORE_SETTING, **json.loads((folder / "benchmark.json").read_text())}
    names = {f.name for f in fields(bench.ExploreBenchConfig)}
    data = {k: v for k, v in saved.items() if k in names}
    data["methods"], data["extra_test_scenes"] = tuple(data["methods"]), tuple(data.get("extra_test_scenes", ()))
    return bench.ExploreBenchConfig(**data)


def finished_seeds(config: bench.ExploreBenchConfig, folder: Path) -> int:
    """The largest n such that seeds 0..n-1 of every method have written all their files."""
    n = 0
    while n < config.seeds and all(bench._job_done(config, folder, m, n) for m in config.methods):
        n += 1
    return n


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("benchmark", type=Path, help="the folder given to `bench explore --out`")
    parser.add_argument("--out", type=Path, required=True, help="where the interim summary goes (not the benchmark's folder)")
    args = parser.parse_args(argv)
    if args.out.resolve() == args.benchmark.resolve():
        print("--out must differ from the benchmark's folder, which the running benchmark writes", file=sys.stderr)
        return 2
    config = load_config(args.benchmark)
    n = finished_seeds(config, args.benchmark)
    if n == 0:
        print(f"{args.benchmark}: no seed is finished for every method yet", file=sys.stderr)
        return 1
    config = replace(config, seeds=n)
    summary = bench.summarize(config, args.benchmark)
    summary["interim"] = {"finished_seeds": n, "benchmark": str(args.benchmark)}
    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(summary, args.out / "summary.json")
    (args.out / "summary.md").write_text(bench.summary_markdown(config, summary))
    bench._plots(config, summary, args.out)
    print(f"{args.benchmark}: {n} of {json.loads((args.benchmark / 'benchmark.json').read_text())['seeds']} seeds "
          f"finished for every method; wrote {args.out}/summary.json, summary.md and plots")
    return 0


if __name__ == "__main__":
    sys.exit(main())
