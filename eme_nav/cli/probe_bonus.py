"""``eme-nav probe-bonus``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from eme_nav.cli.common import add_hardware_args, hardware


def run(args) -> int:
    from eme_nav.errors import ConfigError
    from eme_nav.jobs.probe_bonus import ProbeConfig, init_source, probe_bonus, run_source, table, write_probe

    if not args.runs and not args.init:
        raise ConfigError("give a trained run (RUN), or bonuses at initialisation with --init NAME ...", "init")
    config = ProbeConfig(scenes=tuple(args.scenes), poses=args.poses, walk_envs=args.walk_envs, every=args.every,
                         near_wall=args.near_wall, turn_angles=tuple(args.turn_angles), seed=args.seed)  # fmt: skip
    out = None if args.out is None else Path(args.out)
    if out is not None and (out / "probe_bonus.json").exists() and not args.overwrite:
        raise ConfigError(
            f"{out} holds a probe already: pass --overwrite to replace it, or choose another --out", "out"
        )
    sources = [run_source(r, hardware(args)) for r in args.runs]
    sources += [init_source(name, res, args.seed) for name in args.init for res in args.resolutions]
    result = probe_bonus(sources, config)
    print(json.dumps(result, indent=2) if args.json else table(result))
    if out is not None:
        for path in write_probe(result, out):
            print(f"wrote {path}", file=sys.stderr)
    return 0


def add_parser(commands) -> None:
    p = commands.add_parser(
        "probe-bonus",
        help="what a bonus pays for a turn and for a free, partial or blocked forward step, in the open and near walls",
    )
    p.add_argument("runs", nargs="*", help="trained runs' folders (RUN/ckpt.pt) whose bonus to probe")
    p.add_argument(
        "--init", nargs="+", default=[], metavar="NAME",
        help="bonuses to probe at their initialisation, as a run with --seed builds them (e.g. eme noveld)",
    )  # fmt: skip
    p.add_argument("--resolutions", nargs="+", type=int, default=[64], help="the --init bonuses' image sizes, pixels")
    p.add_argument(
        "--turn-angles", nargs="+", type=float, default=[10.0], help="the turns probed, degrees (the walks turn 10)"
    )
    p.add_argument("--scenes", nargs="+", default=["train", "test"], help="sets of houses, each probed on its own")
    p.add_argument("--poses", type=int, default=256, help="poses per set of houses, along random walks")
    p.add_argument("--walk-envs", type=int, default=8, help="random walkers per set of houses")
    p.add_argument("--every", type=int, default=4, help="a pose kept every N steps of a walk")
    p.add_argument(
        "--near-wall", type=float, default=0.25, help="metres from the navigable floor's edge that count as near a wall"
    )
    p.add_argument("--seed", type=int, default=0, help="seeds the walks and the --init bonuses")
    p.add_argument("--out", help="a folder to write probe_bonus.json, .md (the table) and .png (the bars) into")
    p.add_argument("--overwrite", action="store_true", help="replace a probe already in --out")
    p.add_argument("--json", action="store_true", help="print the result as JSON instead of a table")
    add_hardware_args(p)
    p.set_defaults(func=run)
