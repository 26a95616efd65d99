"""``bench distributed``'s settings: one training template (``eme-nav train``'s :class:`TrainConfig`) and the
variants measured. Importable without torch, so ``--help`` stays quick."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from eme_nav.errors import ConfigError
from eme_nav.options import from_dict, setting, to_dict
from eme_nav.training.config import EnvSettings, PolicySettings, TrainConfig


def distributed_template() -> TrainConfig:
    """The training each variant runs: today's defaults with the feed-forward policy (what the measurements in
    docs/distributed.md were taken with) on 8 environments in all."""
    return TrainConfig(env=EnvSettings(num_envs=8), policy=PolicySettings(recurrent=False))


@dataclass(frozen=True)
class DistributedBenchConfig:
    """What ``bench distributed`` measures: one training template (``eme-nav train``'s :class:`TrainConfig`),
    run as one process and as R DD-PPO ranks.

    ``train.env.num_envs`` is the total, divided evenly across the ranks, as are ``threads``. Each
    variant is ``train`` with ``bonus.name`` the bonus measured, a budget of ``updates`` + 1 rollouts
    and, above one rank, ``distributed.sync_frac`` the preemption threshold measured. With scenes of
    unequal cost per rank (a folder whose scenes differ), the ranks on the slow scenes are the
    stragglers preemption is for.
    """

    train: TrainConfig = field(default_factory=distributed_template)
    ranks: tuple[int, ...] = setting((1, 2), flag="--ranks", help="rank counts compared (1: a plain process)")
    threads: int = setting(2, flag="--threads", help="total learner torch threads, divided across the ranks")
    bonuses: tuple[str, ...] = setting(("none", "eme"), flag="--bonuses", help="bonuses measured (none: plain PPO)")
    updates: int = setting(3, flag="--updates", help="timed updates per run (one warm-up update more)")
    rounds: int = setting(2, flag="--rounds", help="interleaved repetitions of every variant")
    sync_fracs: tuple[float, ...] = setting(
        (0.0,),
        flag="--sync-fracs",
        metavar="F",
        help="DD-PPO preemption thresholds measured on every rank count above 1 (0: off)",
    )

    def __post_init__(self) -> None:
        envs = self.train.env.num_envs
        for r in self.ranks:
            if r < 1 or envs % r or self.threads % r:
                raise ConfigError(
                    f"--ranks {r}: --envs {envs} and --threads {self.threads} must divide evenly by every rank count"
                )
        if any(not 0.0 <= f <= 1.0 for f in self.sync_fracs):
            raise ConfigError(f"--sync-fracs {list(self.sync_fracs)}: each must be a share between 0 and 1")
        if self.updates < 1 or self.rounds < 1:
            raise ConfigError(f"--updates and --rounds must be >= 1, got {self.updates} and {self.rounds}")
        for bonus in self.bonuses:  # every variant's own checks before the first run starts
            self.variant(bonus, max(self.ranks), max(self.sync_fracs))

    def variant(self, bonus: str, ranks: int, sync_frac: float) -> TrainConfig:
        """The template as each of ``ranks`` ranks runs it (the step budget counts every rank's steps)."""
        t = self.train
        envs = t.env.num_envs // ranks
        plain = bonus == "none"
        return replace(
            t,
            env=replace(t.env, num_envs=envs),
            bonus=replace(
                t.bonus, name=bonus, coef=None if plain else t.bonus.coef, options={} if plain else t.bonus.options
            ),
            run=replace(
                t.run,
                total_steps=(self.updates + 1) * t.env.num_envs * t.ppo.num_steps,
                checkpoint_every=1000,
                keep_checkpoints=(),
            ),
            distributed=replace(t.distributed, sync_frac=sync_frac if ranks > 1 else 0.0),
        )

    def to_json(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_json(cls, data: dict, where: str = "bench distributed settings") -> DistributedBenchConfig:
        data = dict(data)
        train = TrainConfig.from_json(data.pop("train", {}), f"{where}: train")
        return replace(from_dict(cls, data, where), train=train)
