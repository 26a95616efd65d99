"""``eme-nav bench train``: steps/s of the environment alone, PPO and PPO + each bonus, side by side,
for the training that ``eme-nav train`` would run with the same flags."""

from __future__ import annotations

import json

from eme_nav.cli.common import add_config_flags, add_hardware_args, base_config, hardware, thread_policy
from eme_nav.options import build_config, walk
from eme_nav.training.config import TrainConfig

# the training settings that decide a variant's speed; the rest (budget, checkpoints, bonus) are the benchmark's
MEASURED = ("env.scenes", "env.data_root", "env.num_envs", "env.resolution", "env.semantic", "policy.recurrent",
            "ppo.num_steps", "ppo.epochs", "ppo.num_minibatches", "run.seed")  # fmt: skip


def run(args) -> int:
    from eme_nav.jobs.bench_train import bench_train

    config = build_config(base_config(args, TrainConfig), args, args.config_flags)
    policies = tuple(thread_policy(t) for t in args.thread_policies) if args.thread_policies else None
    result = bench_train(
        config,
        updates=args.updates,
        rounds=args.rounds,
        bonuses=tuple(args.bonuses),
        hardware=hardware(args),
        precisions=tuple(args.precisions) if args.precisions else None,
        thread_policies=policies,
        background_load=args.background_load,
        with_overlap=args.with_overlap,
        tasks=tuple(args.tasks),
    )
    print(json.dumps(result, indent=2) if args.json else result["table"])
    return 0


def add_parser(commands) -> None:
    bt = commands.add_parser("train", help="steps/s of the env alone, PPO and PPO + bonus, side by side")
    add_config_flags(bt, TrainConfig, skip=[path for path, _, _ in walk(TrainConfig) if path not in MEASURED])
    bt.add_argument("--updates", type=int, default=3, help="timed updates per run and round")
    bt.add_argument(
        "--rounds", type=int, default=2, help="rounds of every variant taking turns (the median round is reported)"
    )
    bt.add_argument("--bonuses", nargs="+", default=["none", "eme"], help="bonuses to measure beside plain PPO (none)")
    bt.add_argument("--precisions", nargs="+", choices=["fp32", "bf16"], help="measure each bonus at each precision")
    bt.add_argument(
        "--thread-policies",
        nargs="+",
        metavar="R/L",
        help="measure each bonus under each ROLLOUT/LEARNER torch thread count, e.g. 1/auto 1/2 2/2 1/1",
    )
    bt.add_argument(
        "--background-load",
        type=int,
        default=0,
        metavar="K",
        help="K busy processes beside the measurement (the machine under load)",
    )
    bt.add_argument(
        "--with-overlap",
        action="store_true",
        help="measure every variant also with --overlap (the next rollout collected beside the update)",
    )
    bt.add_argument(
        "--tasks",
        nargs="+",
        default=[],
        choices=["pointgoal", "objectgoal"],
        help="also measure plain PPO on each goal task (dense reward) beside plain PPO exploring: a task step's cost",
    )
    bt.add_argument("--json", action="store_true", help="print the result as JSON instead of a table")
    add_hardware_args(bt)
    bt.set_defaults(func=run)
