"""The one small interface every exploration bonus implements.

The learner calls, once per rollout and in this order::

    b = bonus.compute(transitions)        # (T, N) bonus of each transition s_t -> s_{t+1}
    ... normalise b, add it to the reward, GAE, PPO update ...
    metrics = bonus.update(transitions, policy)

``compute`` runs without gradients and must not change the bonus's parameters; ``update``
trains whatever the bonus learns. Normalisation and the bonus coefficient belong to the
learner, so they are the same for every bonus. A bonus is an ``nn.Module``, so
``state_dict``/``load_state_dict`` checkpoint it; extra non-tensor state goes through
``get_extra_state``/``set_extra_state``.
"""

from __future__ import annotations

import torch
from torch import nn

from eme_nav.rl.policy import ActorCritic
from eme_nav.rl.storage import Transitions


class Bonus(nn.Module):
    """Base class: subclasses set ``name`` and implement ``compute`` and ``update``."""

    name = "bonus"

    def compute(self, batch: Transitions) -> torch.Tensor:
        raise NotImplementedError

    def update(self, batch: Transitions, policy: ActorCritic) -> dict[str, float]:
        raise NotImplementedError

    def terms(self, batch: Transitions) -> dict[str, torch.Tensor]:
        """The bonus of every transition and the factors it is the product of, each ``(T, N)``
        under its own name (``"bonus"`` always present), for recordings and plots. It advances
        episodic state exactly as ``compute`` does."""
        return {"bonus": self.compute(batch)}

    def stats(self) -> dict[str, float]:
        """Statistics of the last ``compute`` (logged as ``bonus/...``)."""
        return {}


class NoBonus(Bonus):
    """Plain PPO: no bonus (with ``--reward coverage`` this is the extrinsic-reward baseline)."""

    name = "none"

    def compute(self, batch: Transitions) -> torch.Tensor:
        return torch.zeros(batch.shape)

    def update(self, batch: Transitions, policy: ActorCritic) -> dict[str, float]:
        return {}
