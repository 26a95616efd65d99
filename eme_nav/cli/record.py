"""``eme-nav record``."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from eme_nav.cli.common import add_hardware_args, hardware
from eme_nav.options import add_arguments, build_config


class _MethodAction(argparse.Action):
    """``--checkpoint`` and ``--agent`` append to one ordered list, so ``--label`` can follow their order."""

    def __call__(self, parser, namespace, values, option_string=None):
        methods = list(getattr(namespace, "methods", None) or [])
        methods.append((self.dest, values))
        namespace.methods = methods


# record's episodes, as eval's settings declare them; the scene is one, given by --scene
EVAL_SKIP = ("scenes", "data_root", "episodes_file", "first_episodes", "noisy_tv")


def _eval_defaults():
    from eme_nav.training.config import EvalSettings

    return EvalSettings(episodes=1)  # one episode per method: a recording is for looking at


def run(args) -> int:
    from eme_nav.training.record import record
    from eme_nav.viz.recording_config import RecordConfig

    t0 = time.perf_counter()
    settings = replace(build_config(_eval_defaults(), args, args.config_flags, "eval."), scenes=args.scene)
    config = build_config(RecordConfig(), args, args.config_flags, "record.")
    summary = record(
        args.methods or [],
        settings,
        args.out,
        labels=args.label,
        config=config,
        progress=not args.quiet,
        hardware=hardware(args),
    )
    for label, r in summary["methods"].items():
        c = r["coverage"]
        print(f"  {label:<16} coverage {c['mean']:.3f} ± {c['std']:.3f} over {r['episodes']} episodes")
    print(
        f"wrote {summary['path']} ({summary['bytes'] / 1e6:.1f} MB) in {time.perf_counter() - t0:.1f} s "
        f"(view with `eme-nav view {summary['path']}`)"
    )
    return 0


def add_parser(commands) -> None:
    from eme_nav.training.config import EvalSettings
    from eme_nav.viz.recording_config import RecordConfig

    rc = commands.add_parser(
        "record", help="record episodes of one or more methods on one scene into a Rerun .rrd file"
    )
    rc.add_argument("--scene", required=True, help="a scene folder or mesh file, e.g. scenes/test/test_000")
    rc.add_argument("--checkpoint", action=_MethodAction, metavar="CKPT", help="a trained run's ckpt.pt (repeatable)")
    rc.add_argument(
        "--agent",
        action=_MethodAction,
        choices=["random", "frontier", "shortest-path"],
        help="a reference agent (repeatable; shortest-path on a goal task)",
    )
    rc.add_argument(
        "--label", action="append", help="one name per --checkpoint/--agent, in order (default: bonus/agent name)"
    )
    flags = add_arguments(rc, EvalSettings, skip=EVAL_SKIP, prefix="eval.", defaults=_eval_defaults)
    flags.update(add_arguments(rc, RecordConfig, prefix="record."))
    rc.add_argument("--quiet", action="store_true", help="no progress bar")
    rc.add_argument("--out", default="run.rrd", help="the Rerun recording (.rrd) to write")
    add_hardware_args(rc)
    rc.set_defaults(func=run, methods=[], config_flags=flags)
