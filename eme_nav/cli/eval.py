"""``eme-nav eval``."""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

from eme_nav.cli.common import add_hardware_args, hardware
from eme_nav.options import add_arguments, build_config


def run(args) -> int:
    from eme_nav.scene.catalog import list_scenes
    from eme_nav.scene.datasets import scene_id
    from eme_nav.scene.episodes import read_episodes
    from eme_nav.training.config import EvalSettings
    from eme_nav.training.evaluate import PolicyAgent, evaluate, make_agent
    from eme_nav.training.record import Recording
    from eme_nav.training.train import encoder_config

    settings = build_config(EvalSettings(), args, args.config_flags)
    if settings.episodes_file:
        read_episodes(settings.episodes_file)  # a bad file fails before the checkpoint loads
    agent, env_config = make_agent(args.checkpoint, args.agent, hardware(args), settings.task)
    evaluate_all = partial(evaluate, agent, settings, env_config, out=args.out, progress=not args.quiet)
    if args.rerun is None:
        result = evaluate_all()
    else:
        policy = isinstance(agent, PolicyAgent)
        label = args.label or (agent.config.bonus.name if policy else args.agent)
        with Recording(args.rerun, per_scene=len(list_scenes(settings.scenes, settings.data_root)) > 1) as recording:
            observer = recording.observer(
                label, agent.bonus() if policy else None, encoder_config(agent.config) if policy else None
            )
            result = evaluate_all(observer=observer)
        written = recording.paths
    if args.json:
        print(json.dumps(result.without_episodes().to_json(), indent=2))
        return 0
    name = args.checkpoint or args.agent
    print(f"{name}: {result.overall.episodes} episodes of {result.episode_steps} steps")
    for start in result.unnavigable_starts or []:
        print(
            f"  not run: episode {start.episode_id} of {start.scene} starts off our navigable map at "
            f"{start.position} (mesh frame)"
        )
    for episode in result.unusable_episodes or []:
        print(f"  not run: episode {episode.episode_id} of {episode.scene}: {episode.reason}")
    for scene, r in result.per_scene.items():
        print(f"  {scene_id(Path(scene)):<16} {_coverage(r)}{_navigation(r)}")
    overall = result.overall
    print(f"  {'overall':<16} {_coverage(overall)}{_navigation(overall)}")
    mix = overall.action_fractions or {}
    print("  actions          " + "  ".join(f"{name} {share:.0%}" for name, share in mix.items()))
    if overall.screen_in_view is not None:
        s = overall.screen_in_view
        print(f"  Noisy-TV in view {s.mean:.0%} ± {s.std:.0%} of the steps")
    if args.out:
        out = Path(args.out)
        print(
            f"wrote {out / 'eval.json'}, maps in {out / 'maps'}, contact sheets in {out / 'sheets'}, "
            f"plots in {out / 'coverage'}"
        )
    if args.rerun:
        print(f"wrote {', '.join(str(p) for p in written)} (view with `eme-nav view FILE`)")
    return 0


def _navigation(r) -> str:
    """A goal task's success and SPL with their 95 % intervals (nothing on exploration)."""
    n = r.navigation
    if n is None:
        return ""
    return "".join(f"   {name} {e.mean:.2f} [{e.low:.2f}, {e.high:.2f}]" for name, e in (("success", n.success),
                   ("SPL", n.spl), ("soft SPL", n.soft_spl)))  # fmt: skip


def _coverage(r) -> str:
    c, m = r.coverage, r.explored_m2
    return f"coverage {c.mean:.3f} ± {c.std:.3f}   explored {m.mean:.1f} ± {m.std:.1f} m²"


def add_parser(commands) -> None:
    from eme_nav.training.config import EvalSettings

    ev = commands.add_parser(
        "eval",
        help="coverage (and on a goal task success and SPL) of a checkpoint or a reference agent on unseen scenes",
    )
    who = ev.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", metavar="RUN", help="a trained run: its folder RUN or its checkpoint RUN/ckpt.pt")
    who.add_argument(
        "--agent",
        choices=["random", "frontier", "shortest-path"],
        help="a reference agent instead of a checkpoint (shortest-path: the goal tasks' oracle)",
    )
    flags = add_arguments(ev, EvalSettings)  # scenes, episodes, their length, seed, Noisy-TV
    ev.add_argument("--json", action="store_true", help="print the result as JSON instead of a table")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    ev.add_argument(
        "--out", help="write eval.json, a top-down map and a contact sheet per episode, a coverage plot per scene"
    )
    ev.add_argument(
        "--rerun", metavar="PATH.rrd", help="also write a Rerun recording (one file per scene when several)"
    )
    ev.add_argument("--label", help="the method's name in the recording (default: the bonus or agent name)")
    add_hardware_args(ev)
    ev.set_defaults(func=run, config_flags=flags)
