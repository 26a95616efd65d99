"""Bonuses by name, so configs, checkpoints and the CLI can name them."""

from __future__ import annotations

from eme_nav.bonus.base import Bonus, NoBonus
from eme_nav.bonus.eme import EME, EMEConfig
from eme_nav.errors import ConfigError

BONUSES = ("none", "eme", "eme-static", "eme-ep")


def make_bonus(name: str, in_channels: int, height: int, width: int, num_actions: int, num_envs: int,
               seed: int = 0, max_scale: float = 30.0) -> Bonus:
    """A fresh bonus ``name`` for observations ``(in_channels, height, width)``."""
    if name == "none":
        return NoBonus()
    scales = {"eme": "zeta", "eme-static": "static", "eme-ep": "episodic"}
    if name in scales:
        bonus = EME(in_channels, height, width, num_actions, num_envs, EMEConfig(scale=scales[name], max_scale=max_scale), seed=seed)
        bonus.name = name
        return bonus
    raise ConfigError(f"unknown bonus {name!r}: choose one of {', '.join(BONUSES)}")
