"""``eme-nav episodes``: a fixed episode set of a goal task, in habitat-lab's format."""

from __future__ import annotations

import os
from pathlib import Path


def run(args) -> int:
    import numpy as np

    from eme_nav.env.episode_sets import generate_episodes
    from eme_nav.env.tasks import TaskConfig
    from eme_nav.errors import ConfigError
    from eme_nav.scene.episodes import write_episodes
    from eme_nav.sim.navigation import EpisodeRules

    out = Path(args.out)
    if not out.name.endswith(".json.gz"):
        raise ConfigError(f"--out {out}: name a habitat episode file, {{split}}.json.gz")
    if out.exists() and not args.overwrite:
        raise ConfigError(f"--out {out} exists: give another file, or --overwrite to replace it")
    rules = EpisodeRules(min_geodesic=args.min_geodesic, max_geodesic=args.max_geodesic)
    task = TaskConfig(args.task, episodes=rules)
    episodes, meshes = generate_episodes(args.scenes, task, args.per_scene, args.seed, data_root=args.data_root)
    root = Path(os.path.commonpath([p.resolve().parent for p in meshes.values()]))
    root = root.parent if len(meshes) > 1 else root.parent.parent  # the split's folder's parent: the scenes' root
    files = {name: p.resolve().relative_to(root).as_posix() for name, p in meshes.items()}
    write_episodes(out, episodes, files)
    d = np.array([e.geodesic_distance for e in episodes])
    print(
        f"wrote {out}: {len(episodes)} {args.task} episodes on {len(meshes)} scene(s), geodesic "
        f"{d.min():.1f}-{d.max():.1f} m (median {np.median(d):.1f}); scene paths relative to {root.name}/"
    )
    return 0


def add_parser(commands) -> None:
    from eme_nav.sim.navigation import EpisodeRules

    rules = EpisodeRules()
    ep = commands.add_parser(
        "episodes", help="a fixed PointNav or ObjectNav episode set in habitat-lab's format (docs/tasks.md)"
    )
    ep.add_argument("--task", required=True, choices=["pointgoal", "objectgoal"], help="the goal task")
    ep.add_argument("--scenes", default="test", help="a split name, a folder of scenes or a scene")
    ep.add_argument("--data-root", help="the folder of a habitat dataset named in the scenes")
    ep.add_argument("--per-scene", type=int, default=10, help="episodes per scene")
    ep.add_argument("--seed", type=int, default=0, help="seeds every scene's draws (each scene its own stream)")
    ep.add_argument("--min-geodesic", type=float, default=rules.min_geodesic,
                    help="the start's shortest distance to the goal, at least (metres): the difficulty")  # fmt: skip
    ep.add_argument("--max-geodesic", type=float, default=rules.max_geodesic, help="and at most (metres)")
    ep.add_argument("--out", required=True, help="the episode file to write, {split}.json.gz")
    ep.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    ep.set_defaults(func=run)
