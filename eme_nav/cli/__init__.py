"""The ``eme-nav`` command: one module per command, each with ``add_parser`` and ``run``.

Every :class:`~eme_nav.errors.EmeNavError` is printed as one line naming the flag at fault, exit
code 2. Building the parser imports no torch, so ``--help`` is quick.
"""

from __future__ import annotations

import sys

from eme_nav.cli import (
    bench_distributed,
    bench_explore,
    bench_learner,
    bench_render,
    bench_train,
    demo,
    eme_factor,
    episodes,
    eval,
    generate,
    jobs,
    probe_bonus,
    record,
    render,
    report,
    scene_info,
    scene_to_hm3d,
    topdown,
    train,
    view,
)
from eme_nav.cli.common import Parser, check_outputs, check_scenes, user_message
from eme_nav.errors import EmeNavError

COMMANDS = (topdown, render, demo, train, eme_factor, probe_bonus, eval, episodes, record, view, report, jobs, generate)
BENCHMARKS = (bench_render, bench_train, bench_distributed, bench_learner, bench_explore)


def build_parser() -> Parser:
    """The whole command line."""
    from eme_nav import __version__

    parser = Parser(prog="eme-nav", description="GPU-free Habitat-style exploration simulator")
    parser.add_argument("--version", action="version", version=f"eme-nav {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    scene = sub.add_parser("scene", help="inspect a scene").add_subparsers(dest="scene_command", required=True)
    scene_info.add_parser(scene)
    scene_to_hm3d.add_parser(scene)
    for module in COMMANDS[:-1]:
        module.add_parser(sub)
    bench = sub.add_parser("bench", help="benchmarks").add_subparsers(dest="bench_command", required=True)
    for module in BENCHMARKS:
        module.add_parser(bench)
    COMMANDS[-1].add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from eme_nav.errors import TrainingInterrupted

    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    try:
        check_outputs(args)
        check_scenes(args)
        return int(args.func(args) or 0)
    except TrainingInterrupted as exc:
        from eme_nav.rl.distributed import launched_by_torchrun, process_rank

        again = " ".join([a for a in argv if a not in ("--resume", "--overwrite")] + ["--resume"])
        if process_rank() == 0:  # one message for the whole run
            launcher = "torchrun <the same torchrun options> -m eme_nav" if launched_by_torchrun() else "eme-nav"
            print(f"eme-nav: {exc}:\n  {launcher} {again}", file=sys.stderr)
        return 130
    except EmeNavError as exc:
        print(f"eme-nav: error: {user_message(exc, args)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("eme-nav: interrupted", file=sys.stderr)
        return 130
