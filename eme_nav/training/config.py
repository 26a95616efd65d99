"""A training run's settings, declared once: typed groups with their defaults, checks and flags.

``eme-nav train``'s flags, ``--config FILE.yaml``, a run folder's ``config.json`` and
``bench explore``'s training template are all this one structure (:mod:`eme_nav.options`
generates the flags). The defaults are the EME paper's Habitat setting (Table 8: SimpleCNN + GRU,
PPO's hyper-parameters), with the benchmark budget where the paper gives none.

Importable without torch, so ``eme-nav --help`` stays quick; the bonus registry is read only
when a config is checked.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from eme_nav.errors import ConfigError
from eme_nav.options import from_dict, setting, walk
from eme_nav.rl.config import PPOConfig

if TYPE_CHECKING:
    from eme_nav.env.core import EnvConfig

MIN_RESOLUTION = 36  # the smallest image SimpleCNN's three convolutions accept (eme_nav.rl.encoder checks it too)


def _rewards() -> tuple[str, ...]:
    from eme_nav.env.core import REWARDS

    return REWARDS


def _tasks() -> tuple[str, ...]:
    from eme_nav.env.tasks import TASKS

    return TASKS


def _bonus_names() -> tuple[str, ...]:
    from eme_nav.bonus.registry import BONUSES

    return tuple(BONUSES)


@dataclass(frozen=True)
class EnvSettings:
    """Where and what the agents see."""

    scenes: str = setting(
        "train",
        flag="--scenes",
        help="a split name, a folder of scenes, a scene, or a habitat dataset split: hm3d:train|val|minival, "
        "mp3d:train|val|test, gibson, replica (docs/datasets.md)",
    )
    data_root: str | None = setting(
        None,
        flag="--data-root",
        help="the folder of a habitat dataset named in the scenes, as downloaded for habitat-sim "
        "(default: $EME_NAV_DATA)",
    )
    num_envs: int = setting(8, flag="--envs", help="agents stepped together (one batched ray cast per scene per step)")
    resolution: int = setting(64, flag="--resolution", help="square image size of the views the networks see, pixels")
    semantic: bool = setting(False, flag="--semantic", help="feed the category image to the encoder too")
    episode_steps: int = setting(500, flag="--episode-steps", help="steps per episode (Habitat: 500)")
    task: str = setting(
        "explore",
        flag="--task",
        choices=_tasks,
        help="explore, or a goal task: pointgoal (a position) or objectgoal (a category) with STOP (docs/tasks.md)",
    )
    min_geodesic: float = setting(
        1.0,
        flag="--min-geodesic",
        metavar="M",
        help="a goal task's difficulty: the start's geodesic distance to the goal is at least M metres (habitat: 1)",
    )
    max_geodesic: float = setting(30.0, flag="--max-geodesic", metavar="M", help="and at most M metres (habitat: 30)")
    reward: str = setting(
        "none",
        flag="--reward",
        choices=_rewards,
        help="extrinsic reward: none (reward-free) or, exploring, coverage (new m²/step); on a goal task dense "
        "(habitat's), sparse (success only) or eme-script (the EME authors' script's)",
    )
    noisy_tv: bool = setting(
        False, flag="--noisy-tv", help="train with the Noisy-TV screen in every scene (the curiosity trap)"
    )
    preload_scenes: bool = setting(
        True, flag=None, help="load every training scene before the first rollout (off for splits too large to hold)"
    )


@dataclass(frozen=True)
class PolicySettings:
    """The actor-critic's shape."""

    recurrent: bool = setting(
        True,
        flag="--recurrent",
        sets=True,
        negate="--feed-forward",
        help="SimpleCNN + GRU (hidden 512), the EME paper's Table 8 (the default); --feed-forward drops the GRU",
    )


@dataclass(frozen=True)
class BonusSettings:
    """Which exploration bonus, and how it enters the reward."""

    name: str = setting(
        "eme",
        flag="--bonus",
        choices=_bonus_names,
        help="the exploration bonus; none is plain PPO (docs/learning.md, docs/baselines.md)",
    )
    coef: float | None = setting(
        None, flag="--bonus-coef", help="the bonus's weight, normalised unless --raw-bonus (default: 1 for every bonus)"
    )
    normalize: bool = setting(
        True,
        flag="--raw-bonus",
        negate="--normalized-bonus",
        help="add the bonus as the method computes it, times its coefficient, without dividing by the running std of "
        "its discounted return (the EME paper's setting: it gives no normaliser); default: normalised, the same for "
        "every bonus",
    )
    options: dict[str, Any] = setting(
        flag="--bonus-option",
        factory=dict,
        help="a setting of the bonus's own config, e.g. updates=64 for eme or rnd.lr=3e-4 for noveld (repeatable; "
        "docs/baselines.md lists them)",
    )


@dataclass(frozen=True)
class RunSettings:
    """How long, from which seed, how rollouts and updates take turns, and what the run folder keeps."""

    total_steps: int = setting(
        100_000, flag="--total-steps", deprecated=("--steps",), help="environment steps over all envs and ranks"
    )
    seed: int = setting(0, flag="--seed", help="seeds the networks, the action draws and the environments")
    overlap: bool = setting(
        False,
        flag="--overlap",
        help="collect the next rollout, with the policy as it was before the update, while the update runs (a "
        "one-update policy lag, as in Sample Factory and APPO; PPO's ratio and EME's KL use the acting policy's "
        "stored log-probabilities and logits); one process only, off by default (docs/benchmarks.md)",
    )
    checkpoint_every: int = setting(10, flag="--checkpoint-every", help="updates between checkpoints")
    keep_checkpoints: tuple[int, ...] = setting(
        (),
        flag="--keep-checkpoints",
        metavar="UPDATE",
        help="updates after which a copy of the checkpoint is kept as ckpt_uNNNNN.pt (learning curves evaluate them)",
    )


@dataclass(frozen=True)
class DistributedSettings:
    """DD-PPO across processes (docs/distributed.md)."""

    ranks: int = setting(1, flag=None, help="processes training together; set from torchrun's world size")
    sync_frac: float = setting(
        0.0,
        flag="--sync-frac",
        help="under torchrun, DD-PPO's preemption: once this share of the ranks has finished its rollout the others "
        "cut theirs short (after a quarter of it); 0 turns it off, habitat uses 0.6",
    )


@dataclass(frozen=True)
class TrainConfig:
    """A training run: PPO plus an exploration bonus on training scenes.

    With preemption (``distributed.sync_frac`` > 0) the run makes its planned number of updates
    and so collects fewer than ``run.total_steps`` steps (``global_step`` in metrics.csv counts
    the steps collected).
    """

    env: EnvSettings = field(default_factory=EnvSettings)
    policy: PolicySettings = field(default_factory=PolicySettings)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    bonus: BonusSettings = field(default_factory=BonusSettings)
    run: RunSettings = field(default_factory=RunSettings)
    distributed: DistributedSettings = field(default_factory=DistributedSettings)

    def __post_init__(self) -> None:
        from eme_nav.bonus.registry import BONUSES, check_bonus_options

        env, run = self.env, self.run
        if self.bonus.name not in BONUSES:
            raise ConfigError(f"{self.bonus.name!r} is not one of {', '.join(BONUSES)}", "bonus")
        if not isinstance(env.resolution, int) or env.resolution < MIN_RESOLUTION:
            raise ConfigError(
                f"must be an integer >= {MIN_RESOLUTION} pixels (the smallest image SimpleCNN's three convolutions "
                f"accept; 64 is the default), got {env.resolution!r}",
                "resolution",
            )
        if self.distributed.ranks < 1:
            raise ConfigError(f"ranks must be >= 1, got {self.distributed.ranks}")
        if not 0.0 <= self.distributed.sync_frac <= 1.0:
            raise ConfigError(
                f"must be a share of the ranks between 0 (off) and 1, got {self.distributed.sync_frac}", "sync_frac"
            )
        if env.num_envs < 1:
            raise ConfigError(f"must be >= 1, got {env.num_envs}", "num_envs")
        if env.task != "explore" or env.reward != "none":  # a reward the task has (its check reads the scenes' layer)
            from eme_nav.env.tasks import TaskConfig, check_reward

            check_reward(TaskConfig(env.task), env.reward)
        if env.task != "explore":
            from eme_nav.sim.navigation import EpisodeRules

            EpisodeRules(env.min_geodesic, env.max_geodesic)  # an empty range fails here, before any scene loads
        if run.overlap and self.distributed.ranks > 1:
            raise ConfigError(
                "is for one process: under torchrun each rank's rollout must end with the others' for DD-PPO's "
                "preemption and all-reduces; leave --overlap out",
                "overlap",
            )
        if run.checkpoint_every < 1:
            raise ConfigError(f"must be >= 1, got {run.checkpoint_every}", "checkpoint_every")
        rollout = self.distributed.ranks * env.num_envs * self.ppo.num_steps
        if run.total_steps < rollout:
            ranks = f"{self.distributed.ranks} ranks x " if self.distributed.ranks > 1 else ""
            raise ConfigError(
                f"{run.total_steps} is less than one rollout ({ranks}{env.num_envs} envs x {self.ppo.num_steps} "
                f"steps = {rollout}): give at least that",
                "total_steps",
            )
        batch = env.num_envs * self.ppo.num_steps
        if self.ppo.num_minibatches > batch:
            raise ConfigError(
                f"{self.ppo.num_minibatches} is more than the {batch} steps of a rollout ({env.num_envs} envs x "
                f"{self.ppo.num_steps}): use at most {batch}",
                "num_minibatches",
            )
        if self.bonus.options:
            check_bonus_options(self.bonus.name, self.bonus.options)
        self.env_config()  # the environment's own checks before any file is written

    @property
    def coef(self) -> float:
        """The bonus coefficient in effect."""
        from eme_nav.bonus.registry import default_coef

        return default_coef(self.bonus.name) if self.bonus.coef is None else self.bonus.coef

    @property
    def num_updates(self) -> int:
        return self.run.total_steps // (self.distributed.ranks * self.env.num_envs * self.ppo.num_steps)

    def env_config(self) -> EnvConfig:
        from eme_nav.env.core import EnvConfig
        from eme_nav.env.tasks import TaskConfig
        from eme_nav.render.camera import CameraConfig
        from eme_nav.sim.navigation import EpisodeRules
        from eme_nav.sim.simulator import SimConfig

        camera = CameraConfig(width=self.env.resolution, height=self.env.resolution)
        return EnvConfig(
            sim=SimConfig(camera=camera, noisy_tv=self.env.noisy_tv),
            episode_steps=self.env.episode_steps,
            semantic=self.env.semantic,
            reward=self.env.reward,
            task=TaskConfig(self.env.task, episodes=EpisodeRules(self.env.min_geodesic, self.env.max_geodesic)),
        )

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict, where: str = "config.json") -> TrainConfig:
        """A saved config: today's nested layout, or the flat one of run folders written before it."""
        data = dict(data)
        data.pop("hardware", None)  # how the run computed, recorded beside its settings
        if "env" not in data:
            data = migrate_flat(data, where)
        return from_dict(cls, data, where)


# the flat layout's field -> (group, field in the group)
_FLAT = {
    "scenes": ("env", "scenes"),
    "data_root": ("env", "data_root"),
    "num_envs": ("env", "num_envs"),
    "resolution": ("env", "resolution"),
    "semantic": ("env", "semantic"),
    "episode_steps": ("env", "episode_steps"),
    "reward": ("env", "reward"),
    "noisy_tv": ("env", "noisy_tv"),
    "preload_scenes": ("env", "preload_scenes"),
    "recurrent": ("policy", "recurrent"),
    "bonus": ("bonus", "name"),
    "bonus_coef": ("bonus", "coef"),
    "normalize_bonus": ("bonus", "normalize"),
    "bonus_options": ("bonus", "options"),
    "total_steps": ("run", "total_steps"),
    "seed": ("run", "seed"),
    "checkpoint_every": ("run", "checkpoint_every"),
    "keep_checkpoints": ("run", "keep_checkpoints"),
    "ranks": ("distributed", "ranks"),
    "sync_frac": ("distributed", "sync_frac"),
}


def migrate_flat(flat: dict, where: str = "config.json") -> dict:
    """The nested layout of a config saved flat (one list of fields, EME's M as ``max_scale``).

    A flat config never saved ``recurrent`` as absent: the old default, feed-forward, is kept."""
    from eme_nav.bonus.registry import EME_METHODS

    nested: dict[str, dict[str, Any]] = {"env": {}, "policy": {"recurrent": False}, "bonus": {}, "run": {}}
    nested["distributed"] = {}
    for key, value in flat.items():
        if key == "ppo":
            nested["ppo"] = dict(value)
        elif key == "max_scale":  # EME's M, a setting of EME's own config now; the others never read it
            if value != 30.0 and flat.get("bonus") in EME_METHODS:
                nested["bonus"].setdefault("options", {})["max_scale"] = value
        elif key in _FLAT:
            group, name = _FLAT[key]
            if name == "options":
                nested[group]["options"] = {**nested[group].get("options", {}), **value}
            else:
                nested[group][name] = value
        else:
            raise ConfigError(f"{where}: setting {key!r} of a saved config is unknown to this version of eme-nav")
    return nested


def changed_settings(saved: TrainConfig, new: TrainConfig) -> list[str]:
    """The dotted settings (``ppo.lr``, ``run.total_steps``) in which ``new`` differs from ``saved``."""
    changed = []
    for path, _, _ in walk(TrainConfig):
        group, name = path.split(".", 1)
        if getattr(getattr(saved, group), name) != getattr(getattr(new, group), name):
            changed.append(path)
    return changed


@dataclass(frozen=True)
class EvalSettings:
    """An evaluation: which scenes, how many episodes of how many steps, from which starts.

    ``eme-nav eval``'s flags are generated from it (``record`` shares the episode settings), and
    :func:`eme_nav.training.evaluate.evaluate` takes it; the environment itself (resolution,
    sensors) is the checkpoint's, or the defaults' for a reference agent.
    """

    scenes: str = setting(
        "test",
        flag="--scenes",
        help="a split name (test), a folder of scenes, a scene or a habitat dataset split (hm3d:val)",
    )
    data_root: str | None = setting(
        None,
        flag="--data-root",
        help="the folder of a habitat dataset named in the scenes, as downloaded for habitat-sim "
        "(default: $EME_NAV_DATA)",
    )
    episodes_file: str | None = setting(
        None,
        flag="--episodes-file",
        metavar="FILE.json.gz",
        help="evaluate from a habitat-lab PointNav/ObjectNav episode file's starts (every episode on the scenes; "
        "--episodes is then unused)",
    )
    first_episodes: int | None = setting(
        None,
        flag="--first-episodes",
        metavar="N",
        help="with --episodes-file: only each scene's first N episodes, in the file's order (default: every one)",
    )
    task: str = setting(
        "explore",
        flag="--task",
        choices=_tasks,
        help="explore, or a goal task: pointgoal or objectgoal (docs/tasks.md); an --episodes-file with goals "
        "gives them",
    )
    episodes: int = setting(3, flag="--episodes", help="episodes per scene")
    episode_steps: int = setting(
        500, flag="--episode-steps", deprecated=("--steps",), help="steps per episode (Habitat: 500)"
    )
    seed: int = setting(0, flag="--seed", help="seeds the start poses and the policy's action draws")
    noisy_tv: bool = setting(False, flag="--noisy-tv", help="evaluate with the Noisy-TV screen on")

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"must be >= 1, got {self.episodes}", field="episodes")
        if self.first_episodes is not None and (self.first_episodes < 1 or self.episodes_file is None):
            raise ConfigError(
                f"takes an --episodes-file and a count >= 1, got {self.first_episodes}", field="first_episodes"
            )
        if self.episode_steps < 1:  # in the words of the env's own check
            raise ConfigError(
                f"(the episode length) must be an integer >= 1, got {self.episode_steps!r}", field="episode_steps"
            )
