"""A benchmark's settings: one training template (``eme-nav train``'s :class:`TrainConfig`) and what the
benchmark itself decides (methods, seeds, evaluations). Importable without torch, so ``--help`` stays quick."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from eme_nav.errors import ConfigError
from eme_nav.options import setting, to_dict
from eme_nav.training.config import EvalSettings, RunSettings, TrainConfig


def default_methods(task: str = "explore") -> tuple[str, ...]:
    """Every benchmarked bonus of the registry (:func:`eme_nav.bonus.registry.benchmarked_bonuses`),
    then the task's reference agents: adding a bonus adds it to the default head-to-head."""
    from eme_nav.bonus.registry import benchmarked_bonuses

    return (*benchmarked_bonuses(), *REFERENCE_AGENTS[task])


# the reference agents a task's benchmark compares against: chance and a ceiling (frontier never stops on PointGoal)
REFERENCE_AGENTS = {
    "explore": ("random", "frontier"),
    "pointgoal": ("random", "shortest-path"),
    "objectgoal": ("random", "frontier", "shortest-path"),
}


def benchmark_template() -> TrainConfig:
    """The training every learned method gets: today's defaults (the EME paper's Table 8) at the
    benchmark budget, 51,200 steps; the method and the seed are set per job."""
    return TrainConfig(run=RunSettings(total_steps=51_200))


@dataclass(frozen=True)
class ExploreBenchConfig:
    """One benchmark: every method trained from one training template, evaluated on held-out scenes.

    ``train`` is a :class:`TrainConfig` (the same structure and flags as ``eme-nav train``); each
    learned method's run is it with ``bonus.name`` the method, ``run.seed`` the seed and the
    checkpoints of the held-out curve kept, so ``train`` and ``bench explore`` run the same thing
    from the same flags. ``--bonus-option`` reaches every learned method, so each must accept it.
    The reference agents (``random``, ``frontier``; on a goal task also ``shortest-path``) are evaluated in the
    template's environment. On a goal task (``--task``) every method trains on it, with its reward, and is
    evaluated on one episode file's first ``episodes`` per test scene (``test_episodes_file``).
    """

    train: TrainConfig = field(default_factory=benchmark_template)
    methods: tuple[str, ...] = setting(
        flag=None,
        factory=default_methods,
        help="learned bonuses and reference agents, in table order (the command line's default is the task's)",
    )
    seeds: int = setting(5, flag="--seeds", help="seeds 0..N-1 of every method")
    test_scenes: str = setting("test", flag="--test-scenes", help="the held-out split (or folder) of the evaluation")
    test_episodes: str | None = setting(
        None,
        flag="--test-episodes",
        metavar="FILE.json.gz",
        help="on a goal task, the habitat episode file every method is evaluated on, its first --episodes per scene "
        "(default: the task's shipped set of the test split, e.g. pointnav:test)",
    )
    episodes: int = setting(3, flag="--episodes", help="evaluation episodes per test scene")
    eval_points: int = setting(
        4,
        flag="--eval-points",
        metavar="K",
        help="checkpoints per learned run evaluated on the test split for the held-out learning curve, evenly "
        "spaced, the last at the end (0: none)",
    )
    curve_episodes: int = setting(
        1, flag="--curve-episodes", help="episodes per test scene at each intermediate point of the held-out curve"
    )
    extra_test_scenes: tuple[str, ...] = setting(
        (),
        flag="--extra-test-scenes",
        metavar="PATH",
        help="further unseen scene folders (e.g. real scans) on which every final policy is evaluated clean, "
        "reported apart from the test split; may be added to a finished benchmark",
    )
    sps_rounds: int = setting(1, flag="--sps-rounds", help="rounds of the side-by-side speed measurement (0: skip)")
    sps_updates: int = setting(2, flag=None, help="timed updates per method and round of the speed measurement")
    workers: int = setting(1, flag="--workers", help="parallel processes")
    extra: dict = field(default_factory=dict)  # recorded as given, for provenance (e.g. the command)

    def __post_init__(self) -> None:
        from eme_nav.bonus.registry import BONUSES

        agents = self.agents
        unknown = [m for m in self.methods if m not in BONUSES and m not in agents]
        if unknown:
            raise ConfigError(
                f"unknown method(s) {', '.join(unknown)}: choose from {', '.join((*BONUSES, *agents))} (the bonuses, "
                f"then the {self.task} task's reference agents)"
            )
        if self.test_episodes is not None and self.task == "explore":
            raise ConfigError("--test-episodes takes a goal task's episodes: add --task pointgoal or objectgoal")
        if len(set(self.methods)) != len(self.methods) or not self.methods:
            raise ConfigError(f"--methods must name each method once, got {','.join(self.methods)}")
        if self.seeds < 1 or self.workers < 1 or self.episodes < 1 or self.sps_rounds < 0:
            raise ConfigError("--seeds, --workers and --episodes must be >= 1 (and --sps-rounds >= 0)")
        if self.eval_points < 0 or self.curve_episodes < 1:
            raise ConfigError(
                f"--eval-points must be >= 0 and --curve-episodes >= 1, "
                f"got {self.eval_points} and {self.curve_episodes}"
            )
        names = [scene_name(s) for s in self.extra_test_scenes]
        if len(set(names)) != len(names):
            raise ConfigError(
                f"--extra-test-scenes must name scenes with different folder names, got {' '.join(names)}"
            )
        for method in (*self.learned, "none"):  # every job's own checks before any file is written
            self.train_config(method, 0)

    @property
    def task(self) -> str:
        return self.train.env.task

    @property
    def agents(self) -> dict:
        """The reference agents that run on the benchmark's task, by name."""
        from eme_nav.agents import agents_for

        return agents_for(self.task)

    @property
    def test_episodes_file(self) -> str | None:
        """The goal task's evaluation episodes: ``--test-episodes``, or the shipped set of the test split."""
        if self.task == "explore":
            return None
        return self.test_episodes or f"{'pointnav' if self.task == 'pointgoal' else 'objectnav'}:{self.test_scenes}"

    def check_test_episodes(self) -> None:
        """A goal task's evaluation episodes exist (before any job starts; a saved benchmark reads without them)."""
        from eme_nav.scene.episodes import episodes_path

        file = self.test_episodes_file
        if file is None or episodes_path(file).is_file():
            return
        if self.test_episodes is None:
            raise ConfigError(
                f"no shipped {self.task} episode set for --test-scenes {self.test_scenes!r} ({file}): give "
                "--test-episodes FILE.json.gz (eme-nav episodes makes one)"
            )
        raise ConfigError(f"--test-episodes {file}: no such episode file (eme-nav episodes makes one)")

    @property
    def learned(self) -> tuple[str, ...]:
        from eme_nav.bonus.registry import BONUSES

        return tuple(m for m in self.methods if m in BONUSES)

    def train_config(self, method: str, seed: int) -> TrainConfig:
        """The template with this method and seed, keeping the held-out curve's checkpoints."""
        t = self.train
        plain = method == "none"  # PPO alone, the reference agents' environment: no bonus settings
        options = {} if plain else t.bonus.options
        bonus = replace(t.bonus, name=method, coef=None if plain else t.bonus.coef, options=options)
        config = replace(t, bonus=bonus, run=replace(t.run, seed=seed))
        keep = curve_updates(config.num_updates, self.eval_points)
        return replace(config, run=replace(config.run, keep_checkpoints=keep))

    def eval_settings(self, seed: int, noisy_tv: bool = False, episodes: int | None = None) -> EvalSettings:
        """How every final policy and reference agent is evaluated on the test split (eval seed ``seed``):
        ``episodes`` per scene (default ``--episodes``), sampled, or on a goal task the episode file's first."""
        n = self.episodes if episodes is None else episodes
        file = self.test_episodes_file
        return EvalSettings(
            scenes=self.test_scenes,
            data_root=self.train.env.data_root,
            episodes=n,
            episodes_file=file,
            first_episodes=n if file else None,
            task=self.task,
            episode_steps=self.train.env.episode_steps,
            seed=seed,
            noisy_tv=noisy_tv,
        )

    def to_json(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_json(cls, data: dict, where: str = "benchmark.json") -> ExploreBenchConfig:
        """Saved settings: today's layout, or the flat one of benchmarks written before the template."""
        data = dict(data)
        if "train" not in data:
            data = migrate_flat_benchmark(data)
        train = TrainConfig.from_json(data.pop("train"), f"{where}: train")
        known = {f.name for f in fields(cls)} - {"train"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(
                f"{where} has settings this version of eme-nav does not know ({', '.join(unknown)}): "
                "read it with the version that wrote it"
            )
        tuples = {k: tuple(data[k]) for k in ("methods", "extra_test_scenes") if k in data}
        return cls(train=train, **{**data, **tuples})


# a flat benchmark's training setting -> (group, field) of the template
_FLAT_TRAIN = {
    "steps": ("run", "total_steps"),
    "envs": ("env", "num_envs"),
    "resolution": ("env", "resolution"),
    "train_scenes": ("env", "scenes"),
    "data_root": ("env", "data_root"),
    "episode_steps": ("env", "episode_steps"),
    "train_noisy_tv": ("env", "noisy_tv"),
    "reward": ("env", "reward"),
    "recurrent": ("policy", "recurrent"),
    "lr": ("ppo", "lr"),
    "entropy_coef": ("ppo", "entropy_coef"),
    "rollout_steps": ("ppo", "num_steps"),
    "bonus_coef": ("bonus", "coef"),
    "normalize_bonus": ("bonus", "normalize"),
    "bonus_options": ("bonus", "options"),
}


def migrate_flat_benchmark(flat: dict) -> dict:
    """The template layout of a benchmark saved flat. What it ran with is kept exactly: a setting it
    predates has the value it then ran with (feed-forward, no curve points), ``None`` for PPO's
    learning rate or entropy was the paper's value, and its minibatches were ``min(16, batch // 2)``."""
    flat = {"recurrent": False, "eval_points": 0, **flat}
    defaults = benchmark_template()
    train: dict[str, dict] = {"env": {}, "policy": {}, "ppo": {}, "bonus": {}, "run": {}}
    rest = {}
    for key, value in flat.items():
        if key in _FLAT_TRAIN:
            group, name = _FLAT_TRAIN[key]
            if value is not None or group != "ppo":
                train[group][name] = value
        else:
            rest[key] = value
    envs = train["env"].get("num_envs", defaults.env.num_envs)
    steps = train["ppo"].get("num_steps", defaults.ppo.num_steps)
    train["ppo"]["num_minibatches"] = max(1, min(defaults.ppo.num_minibatches, envs * steps // 2))
    train["run"].setdefault("total_steps", 51_200)
    return {"train": train, **rest}


def curve_updates(num_updates: int, points: int) -> tuple[int, ...]:
    """``points`` updates evenly spaced over a run, the last at its end: ``round(n k / K)`` for
    k = 1..K, halves rounded up (50 updates, 4 points: 13, 25, 38, 50), deduplicated, all >= 1."""
    return tuple(sorted({max(1, (2 * num_updates * k + points) // (2 * points)) for k in range(1, points + 1)}))


def scene_name(scene: str | Path) -> str:
    """How an extra test scene is named in the results: its folder's (or file's) name."""
    return Path(scene).name


def saved_config(out: str | Path) -> ExploreBenchConfig:
    """The settings a benchmark folder was run with, from its ``benchmark.json``."""
    path = Path(out) / "benchmark.json"
    return ExploreBenchConfig.from_json(json.loads(path.read_text()), str(path))


# ----------------------------------------------------------------------------- where a benchmark's files are


def finished_seeds(config: ExploreBenchConfig, out: Path) -> int:
    """The largest n such that seeds 0..n-1 of every method have all their files (jobs run seed-major)."""
    n = 0
    while n < config.seeds and all(job_done(config, out, m, n) for m in config.methods):
        n += 1
    return n


def job_dir(out: Path, method: str, seed: int) -> Path:
    return out / "runs" / method / f"seed{seed}"


def curve_path(run: Path, update: int) -> Path:
    return run / "curve" / f"u{update:05d}.json"


def extra_path(run: Path, scene: str) -> Path:
    return run / "extra" / f"{scene_name(scene)}.json"


def job_outputs(config: ExploreBenchConfig, out: Path, method: str, seed: int) -> list[Path]:
    """Every file a finished job has written (its evaluations, curve points and extra scenes)."""
    d = job_dir(out, method, seed)
    paths = [d / "eval_clean.json", d / "eval_noisy.json", *(extra_path(d, s) for s in config.extra_test_scenes)]
    if method in config.learned:
        paths += [curve_path(d, u) for u in config.train_config(method, seed).run.keep_checkpoints]
    return paths


def job_done(config: ExploreBenchConfig, out: Path, method: str, seed: int) -> bool:
    """Whether one method's seed has written every file of its job."""
    return all(p.exists() for p in job_outputs(config, out, method, seed))
