"""``eme-nav bench distributed``."""

from __future__ import annotations

import json

from eme_nav.cli.common import add_config_flags, base_config
from eme_nav.options import build_config, walk
from eme_nav.training.config import TrainConfig

# the training settings a variant's speed depends on; the rest (budget, checkpoints, bonus, preemption) the
# benchmark sets per variant
MEASURED = tuple(
    f"train.{path}"
    for path in (
        "env.scenes",
        "env.data_root",
        "env.num_envs",
        "env.resolution",
        "env.semantic",
        "policy.recurrent",
        "ppo.num_steps",
        "ppo.epochs",
        "ppo.num_minibatches",
        "run.seed",
    )  # fmt: skip
)


def run(args) -> int:
    from eme_nav.jobs.bench_distributed import bench_distributed
    from eme_nav.jobs.distributed_config import DistributedBenchConfig

    config = build_config(base_config(args, DistributedBenchConfig), args, args.config_flags)
    result = bench_distributed(config, progress=not args.quiet)
    print(json.dumps(result, indent=2) if args.json else result["table"])
    return 0


def _defaults():
    from eme_nav.jobs.distributed_config import DistributedBenchConfig

    return DistributedBenchConfig()


def add_parser(commands) -> None:
    from eme_nav.jobs.distributed_config import DistributedBenchConfig

    bd = commands.add_parser(
        "distributed", help="steps/s of one process against DD-PPO ranks (torchrun), same total envs"
    )
    skip = [f"train.{path}" for path, _, _ in walk(TrainConfig) if f"train.{path}" not in MEASURED]
    add_config_flags(bd, DistributedBenchConfig, skip=skip, defaults=_defaults)
    bd.add_argument("--json", action="store_true", help="print the result as JSON instead of a table")
    bd.add_argument("--quiet", action="store_true", help="no progress bar")
    bd.set_defaults(func=run)
