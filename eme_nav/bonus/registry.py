"""Bonuses by name, so configs, checkpoints and the CLI can name them.

Every entry is one factory and the method's default bonus coefficient (the weight of its
normalised bonus in the reward; the paper's Table 9 and the official code, documented per
method in ``docs/learning.md``). Adding a bonus is one file plus one entry here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from eme_nav.bonus.base import Bonus, NoBonus
from eme_nav.bonus.e3b import E3B
from eme_nav.bonus.eme import EME, EMEConfig
from eme_nav.bonus.icm import ICM
from eme_nav.bonus.liberty import Liberty
from eme_nav.bonus.noveld import NovelD, NovelDConfig
from eme_nav.bonus.ride import RIDE, RIDEConfig
from eme_nav.bonus.rnd import RND
from eme_nav.errors import ConfigError


@dataclass(frozen=True)
class BonusSpec:
    """What every bonus is built from: the encoder input ``(in_channels, height, width)``,
    the action count, the number of parallel envs (for per-env episodic state), a seed, and
    EME's M."""

    in_channels: int
    height: int
    width: int
    num_actions: int
    num_envs: int
    seed: int = 0
    max_scale: float = 30.0


def _eme(scale: str) -> Callable[[BonusSpec], Bonus]:
    def build(s: BonusSpec) -> Bonus:
        return EME(s.in_channels, s.height, s.width, s.num_actions, s.num_envs,
                   EMEConfig(scale=scale, max_scale=s.max_scale), seed=s.seed)
    return build


# name -> (factory, default bonus coefficient)
_REGISTRY: dict[str, tuple[Callable[[BonusSpec], Bonus], float]] = {
    "none": (lambda s: NoBonus(), 0.0),
    "eme": (_eme("zeta"), 1.0),
    "eme-static": (_eme("static"), 1.0),
    "eme-ep": (_eme("episodic"), 1.0),
    "rnd": (lambda s: RND(s.in_channels, s.height, s.width, seed=s.seed), 0.1),
    "noveld": (lambda s: NovelD(s.in_channels, s.height, s.width, s.num_envs, seed=s.seed), 1.0),
    "noveld-noep": (lambda s: NovelD(s.in_channels, s.height, s.width, s.num_envs, NovelDConfig(episodic=False),
                                     seed=s.seed), 1.0),
    "icm": (lambda s: ICM(s.in_channels, s.height, s.width, s.num_actions, s.num_envs, seed=s.seed), 0.005),
    "ride": (lambda s: RIDE(s.in_channels, s.height, s.width, s.num_actions, s.num_envs, seed=s.seed), 0.1),
    "ride-noep": (lambda s: RIDE(s.in_channels, s.height, s.width, s.num_actions, s.num_envs, RIDEConfig(episodic=False),
                                 seed=s.seed), 0.1),
    "e3b": (lambda s: E3B(s.in_channels, s.height, s.width, s.num_actions, s.num_envs, seed=s.seed), 0.1),
    "liberty": (lambda s: Liberty(s.in_channels, s.height, s.width, s.num_actions, s.num_envs, seed=s.seed), 0.05),
}
BONUSES = tuple(_REGISTRY)


def _entry(name: str) -> tuple[Callable[[BonusSpec], Bonus], float]:
    if name not in _REGISTRY:
        raise ConfigError(f"unknown bonus {name!r}: choose one of {', '.join(BONUSES)}")
    return _REGISTRY[name]


def default_coef(name: str) -> float:
    """The method's default bonus coefficient."""
    return _entry(name)[1]


def make_bonus(name: str, spec: BonusSpec) -> Bonus:
    """A fresh bonus ``name`` built from ``spec``."""
    bonus = _entry(name)[0](spec)
    bonus.name = name
    return bonus
