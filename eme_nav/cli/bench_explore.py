"""``eme-nav bench explore``: every method trained from one training template (``eme-nav train``'s
settings and flags), evaluated on held-out scenes; its own flags say which methods, seeds and evaluations."""

from __future__ import annotations

import argparse
from pathlib import Path

from eme_nav.cli.common import add_config_flags, add_hardware_args, base_config, hardware

# the template's settings each job sets itself, or that a benchmark does not vary
PER_JOB = ("train.bonus.name", "train.run.seed", "train.run.keep_checkpoints", "train.distributed.sync_frac")
# where the benchmark's two sets of scenes need telling apart
RENAMED = {"train.env.scenes": "--train-scenes", "train.env.noisy_tv": "--train-noisy-tv"}


def _methods(text: str) -> tuple[str, ...]:
    return tuple(m.strip() for m in text.split(",") if m.strip())


def config_from_args(args: argparse.Namespace):
    from eme_nav.bonus.registry import BONUSES
    from eme_nav.jobs.explore_config import ExploreBenchConfig, default_methods
    from eme_nav.options import given, replace_paths

    base = base_config(args, ExploreBenchConfig)
    values = given(args, args.config_flags)
    task = values.get("train.env.task", base.train.env.task)
    default = base.methods if getattr(args, "config", None) else default_methods(task)  # the task's reference agents
    methods = default if args.methods is None else _methods(args.methods)
    learned = [m for m in methods if m in BONUSES]
    # the template is checked as one learned method's run, so that its bonus options are that method's
    return replace_paths(base, {**values, "methods": methods, **({"train.bonus.name": learned[0]} if learned else {})})


def run(args: argparse.Namespace) -> int:
    from eme_nav.jobs.bench_explore import run_benchmark

    config = config_from_args(args)
    run_benchmark(config, args.out, progress=not args.quiet, hardware=hardware(args))
    out = Path(args.out)
    print((out / "summary.md").read_text())
    plots = ", ".join(p.name for p in sorted(out.glob("*.png")))
    print(f"wrote {out / 'summary.json'}, {out / 'summary.md'} and plots ({plots}) in {out}; runs in {out / 'runs'}")
    return 0


def _defaults():
    from eme_nav.jobs.explore_config import ExploreBenchConfig

    return ExploreBenchConfig()


def add_parser(commands) -> None:
    bx = commands.add_parser(
        "explore", help="every method trained from one template, evaluated on unseen (and Noisy-TV) scenes"
    )
    bx.add_argument(
        "--methods",
        default=None,
        metavar="M1,M2,...",
        help="comma-separated bonuses and reference agents (default: EME, its ablations, the six baselines, random "
        "and frontier; on PointGoal random and shortest-path, on ObjectGoal all three)",
    )
    from eme_nav.jobs.explore_config import ExploreBenchConfig

    add_config_flags(bx, ExploreBenchConfig, skip=PER_JOB, rename=RENAMED, defaults=_defaults)
    bx.add_argument("--quiet", action="store_true", help="no progress bar")
    bx.add_argument("--out", default="bench_explore", help="the results folder (rerunning with it resumes)")
    add_hardware_args(bx)
    bx.set_defaults(func=run)
