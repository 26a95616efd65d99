"""What the commands share: the help format, scene and hardware flags, config flags, value parsers, early checks."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from eme_nav.errors import ConfigError
from eme_nav.options import LazyDefault, LazyHelp, Setting, add_arguments, read_file


def add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="a mesh file (.glb/.gltf/.obj/.ply) or an MP3D-style scene folder")
    p.add_argument("--up", default="auto", choices=["auto", "z", "y"], help="the file's up axis (default: detect)")
    p.add_argument("--scale", default="auto", help="file units to metres, e.g. 0.001 for mm (default: detect)")


def add_hardware_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--device", default="auto", help="auto (CUDA when there is a GPU, else the CPU), cpu, cuda or cuda:N"
    )
    p.add_argument(
        "--precision",
        default="fp32",
        choices=["fp32", "bf16"],
        help="bf16: convolutions under bfloat16 autocast (fast on GPUs and CPUs with AMX/AVX512-BF16)",
    )
    p.add_argument(
        "--torch-threads",
        default="auto",
        help="torch's threads in the learner's phases: a number, or auto (default): the cores other "
        "processes leave free, measured every rollout (docs/benchmarks.md)",
    )
    p.add_argument(
        "--rollout-threads",
        type=int,
        default=1,
        help="torch's threads while the environments step (default 1: the ray caster keeps the cores)",
    )


def hardware(args):
    from eme_nav.rl.hardware import Hardware

    return Hardware(
        device=args.device,
        precision=args.precision,
        torch_threads=threads(args.torch_threads),
        rollout_threads=args.rollout_threads,
    )


def load_world(args, **sim_overrides):
    from eme_nav.sim.simulator import SimConfig, World

    return World.load(args.scene, SimConfig(load=load_config(args), **sim_overrides))


def load_config(args):
    from eme_nav.scene.load import LoadConfig

    return LoadConfig(up_axis=args.up, unit_scale=args.scale if args.scale == "auto" else number(args.scale, "--scale"))


def xyz(text: str) -> np.ndarray:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(f"--position must be X,Y,Z in metres, got {text!r}") from None
    if len(values) != 3 or not np.all(np.isfinite(values)):
        raise ConfigError(f"--position must be three finite numbers X,Y,Z in metres, got {text!r}")
    return np.array(values)


def number(text: str, flag: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"{flag} must be a number, got {text!r}") from None


def threads(text: str) -> int | None:
    """``--torch-threads``: ``auto`` or a count."""
    if text == "auto":
        return None
    try:
        return int(text)
    except ValueError:
        raise ConfigError(f"--torch-threads must be auto or a number of threads, got {text!r}") from None


def thread_policy(text: str) -> tuple[int, int | None]:
    try:
        rollout, learner = text.split("/")
        counts = int(rollout), None if learner == "auto" else int(learner)
    except ValueError:
        raise ConfigError(
            f"--thread-policies takes ROLLOUT/LEARNER thread counts such as 1/2 or 1/auto, got {text!r}"
        ) from None
    if counts[0] < 1 or (counts[1] is not None and counts[1] < 1):
        raise ConfigError(f"--thread-policies {text}: thread counts must be >= 1")
    return counts


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Adds ``(default: X)`` unless the help already says what the default is, or there is none to show
    (a switch, an empty list); a list default reads as it is typed (``none eme``), a help line whose
    choices come from a registry reads them only now, and lines never break inside a hyphenated word."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if isinstance(text, LazyHelp):
            text = text.render()
        default = getattr(action, "shown_default", action.default)
        if isinstance(default, LazyDefault):
            default = default.value()
        if isinstance(default, (list, tuple)):
            default = " ".join(map(str, default)) or None
        switch = action.nargs == 0 and default in (False, None)
        if "default" in text or switch or default is None or default is argparse.SUPPRESS:
            return text
        return f"{text} (default: {default})"

    def _split_lines(self, text: str, width: int) -> list[str]:
        import textwrap

        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)


class Parser(argparse.ArgumentParser):
    """Every (sub)command's help shows each option's default."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)


def add_config_flags(
    parser: argparse.ArgumentParser, cls: type, skip=(), rename=None, prefix: str = "", defaults=None
) -> dict:
    """The flags of a config class (:func:`eme_nav.options.add_arguments`) with their defaults shown in
    ``--help``, and ``--config FILE`` to start from a YAML file or a run folder's config.json."""
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="start from these settings: a YAML file of the same structure, or a run folder (its config.json); "
        "the flags given beside it override it",
    )
    flags = add_arguments(parser, cls, skip=skip, rename=rename, prefix=prefix, defaults=defaults)
    parser.set_defaults(config_flags={**(parser.get_default("config_flags") or {}), **flags})
    return flags


def base_config(args: argparse.Namespace, cls: Any, default: Any = None) -> Any:
    """The ``--config`` file's settings, else ``default`` (else the class's defaults)."""
    if getattr(args, "config", None) is None:
        return cls() if default is None else default
    return cls.from_json(read_file(args.config), str(args.config))


OUT_IS_A_FILE = {
    "topdown",
    "record",
    "episodes",
}  # the commands whose --out names a file; every other --out is a folder


def check_scenes(args) -> None:
    """Resolve habitat dataset splits (``hm3d:val``) before any work starts: a wrong root or a
    half-downloaded split fails in one line, not after the first training run."""
    from eme_nav.scene.catalog import list_scenes
    from eme_nav.scene.datasets import is_dataset_spec

    root = getattr(args, "env.data_root", None) or getattr(args, "train.env.data_root", None)
    root = root or getattr(args, "data_root", None)
    for key in ("scenes", "test_scenes", "env.scenes", "train.env.scenes"):
        spec = getattr(args, key, None)
        if isinstance(spec, str) and is_dataset_spec(spec, root):
            list_scenes(spec, root)


def check_outputs(args) -> None:
    """Refuse an output path of the wrong kind before any work starts (not after an hour of it)."""
    out = getattr(args, "out", None)
    if out is not None:
        path = Path(out)
        if args.command in OUT_IS_A_FILE and path.is_dir():
            raise ConfigError(f"--out {path} is a folder: name the file to write, e.g. {path / 'out.png'}")
        if args.command not in OUT_IS_A_FILE and path.exists() and not path.is_dir():
            raise ConfigError(f"--out {path} is a file: give a folder (it is created when missing)")
    rerun = getattr(args, "rerun", None)
    if rerun is not None and Path(rerun).is_dir():
        raise ConfigError(f"--rerun {rerun} is a folder: name the recording to write, e.g. {Path(rerun) / 'eval.rrd'}")


# a config field -> the flag that sets it, where the command's own flags (``config_flags``, ``field_flags``)
# do not say: the environment's and the camera's fields, and the names every command gives its flags
FLAG_OF_FIELD = {
    "episode_steps": "--episode-steps",
    "unit_scale": "--scale",
    "up_axis": "--up",
    "width": "--resolution",
    "height": "--resolution",
    "hfov": "--hfov",
    "sensor_height": "--sensor-height",
    "resolution": "--resolution",
    "num_envs": "--envs",
    "total_steps": "--total-steps",
    "bonus": "--bonus",
    "sync_frac": "--sync-frac",
    "reward": "--reward",
}


def user_message(exc: Exception, args: argparse.Namespace) -> str:
    """The error in the command line's words: a config field becomes the flag that sets it."""
    field = getattr(exc, "field", None)
    if not (isinstance(exc, ConfigError) and field):
        return str(exc)
    flags = getattr(args, "config_flags", None) or {}
    by_leaf = {dest.rsplit(".", 1)[-1]: flag for dest, flag in flags.items()}
    own = getattr(args, "field_flags", None) or {}
    flag = own.get(field) or by_leaf.get(field) or FLAG_OF_FIELD.get(field, field)
    return f"{flag} {exc.detail}"


def add_renamed(parser: argparse.ArgumentParser, flag: str, old: str, **kwargs: Any) -> None:
    """A flag whose old spelling still works, with a warning naming the new one (CHANGELOG.md); ``--help``
    shows the new spelling only."""
    action = parser.add_argument(flag, action=Setting, kind="store", replacement=flag, **kwargs)
    hidden = {k: v for k, v in kwargs.items() if k in ("type", "choices", "metavar")}
    parser.add_argument(old, action=Setting, kind="store", deprecated=(old,), replacement=flag, dest=action.dest,
                        default=argparse.SUPPRESS, help=argparse.SUPPRESS, **hidden)  # fmt: skip
