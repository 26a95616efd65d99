"""PPO's maths as functions of their inputs: returns/advantages and one update over a batch.

No hidden state lives here, so that a DD-PPO style learner can all-reduce the gradients
(between ``backward`` and ``step``) and the running statistics it is handed. The update runs
on whatever device its policy and batch are on; diagnostics are gathered on the device and
read back once per update (no synchronisation per minibatch).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from eme_nav.errors import ConfigError
from eme_nav.rl.policy import ActorCritic


@dataclass(frozen=True)
class PPOConfig:
    """PPO settings; defaults are the paper's Habitat table (Table 8) and Habitat-baselines'.

    Attributes:
        num_steps: rollout length per environment (128).
        gamma / gae_lambda: discount and GAE's tau (0.99, 0.95).
        clip: PPO's probability-ratio clip (0.2), decayed linearly to 0 when ``linear_clip_decay``.
        epochs / num_minibatches: passes over each rollout and minibatches per pass (2, 16).
        value_coef / entropy_coef: loss weights (0.5, 5e-5).
        lr / eps: Adam's learning rate and epsilon (7e-5, 1e-5).
        max_grad_norm: gradient clipping (0.8).
        clip_value_loss: clip the value update like the policy's (Habitat does).
        normalize_advantages: per-minibatch advantage normalisation.
    """

    num_steps: int = 128
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    linear_clip_decay: bool = True
    epochs: int = 2
    num_minibatches: int = 16
    value_coef: float = 0.5
    entropy_coef: float = 5e-5
    lr: float = 7e-5
    eps: float = 1e-5
    max_grad_norm: float = 0.8
    clip_value_loss: bool = True
    normalize_advantages: bool = True

    def __post_init__(self) -> None:
        checks = {
            "num_steps": self.num_steps >= 1, "gamma": 0 <= self.gamma <= 1, "gae_lambda": 0 <= self.gae_lambda <= 1,
            "clip": self.clip > 0, "epochs": self.epochs >= 1, "num_minibatches": self.num_minibatches >= 1,
            "lr": self.lr > 0, "eps": self.eps > 0, "max_grad_norm": self.max_grad_norm > 0,
            "value_coef": self.value_coef >= 0, "entropy_coef": self.entropy_coef >= 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ConfigError(f"PPOConfig.{name}={getattr(self, name)!r} is out of range")

    def clip_at(self, progress: float) -> float:
        """The clip after ``progress`` (0..1) of training."""
        return self.clip * (1.0 - progress) if self.linear_clip_decay else self.clip


def compute_gae(
    rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, last_value: torch.Tensor, gamma: float, lam: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE advantages and returns over ``(T, N)`` rollouts.

    ``dones[t]`` marks that the episode ended after step ``t``; a truncated episode's bootstrap
    value must already be folded into ``rewards[t]`` (``r + gamma * V(terminal obs)``).
    """
    t_max = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(last_value)
    for t in reversed(range(t_max)):
        next_value = last_value if t == t_max - 1 else values[t + 1]
        live = 1.0 - dones[t].float()
        delta = rewards[t] + gamma * next_value * live - values[t]
        last = delta + gamma * lam * live * last
        adv[t] = last
    return adv, adv + values


@dataclass
class PPOBatch:
    """Everything one update needs, rollout-shaped ``(T, N, ...)``."""

    x: torch.Tensor
    actions: torch.Tensor
    logprobs: torch.Tensor
    values: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    episode_start: torch.Tensor
    hidden0: torch.Tensor


def ppo_update(policy: ActorCritic, optimizer: torch.optim.Optimizer, batch: PPOBatch, config: PPOConfig, clip: float,
               generator: torch.Generator | None = None) -> dict[str, float]:
    """``config.epochs`` passes of clipped PPO over ``batch``; returns CleanRL's diagnostics.

    Recurrent policies are split into minibatches of whole environments (time order kept);
    feed-forward ones into random minibatches of steps.
    """
    t, n = batch.actions.shape
    device = batch.x.device
    stats: dict[str, list[torch.Tensor]] = {k: [] for k in ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac")}
    no_hidden = torch.zeros(0, 0, device=device)
    for _ in range(config.epochs):
        for mb in _minibatches(policy.recurrent, t, n, config.num_minibatches, generator):
            mb = mb.to(device)
            if policy.recurrent:
                envs = mb
                x = batch.x[:, envs].reshape(-1, *batch.x.shape[2:])
                sel = lambda a: a[:, envs].reshape(-1)  # noqa: E731
                logp, entropy, value, _ = policy.evaluate(x, batch.hidden0[envs], sel(batch.episode_start), sel(batch.actions))
            else:
                flat_x = batch.x.reshape(-1, *batch.x.shape[2:])
                sel = lambda a: a.reshape(-1)[mb]  # noqa: E731
                logp, entropy, value, _ = policy.evaluate(flat_x[mb], no_hidden, sel(batch.episode_start), sel(batch.actions))
            old_logp, adv, ret, old_v = sel(batch.logprobs), sel(batch.advantages), sel(batch.returns), sel(batch.values)
            if config.normalize_advantages and adv.numel() > 1:
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            logratio = logp - old_logp
            ratio = logratio.exp()
            policy_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - clip, 1 + clip)).mean()
            if config.clip_value_loss:
                v_clipped = old_v + (value - old_v).clamp(-clip, clip)
                value_loss = 0.5 * torch.max((value - ret) ** 2, (v_clipped - ret) ** 2).mean()
            else:
                value_loss = 0.5 * ((value - ret) ** 2).mean()
            loss = policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy.mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(policy.parameters(), config.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                stats["policy_loss"].append(policy_loss.detach())
                stats["value_loss"].append(value_loss.detach())
                stats["entropy"].append(entropy.mean())
                stats["approx_kl"].append(((ratio - 1) - logratio).mean())
                stats["clipfrac"].append(((ratio - 1.0).abs() > clip).float().mean())
    means = torch.stack([torch.stack(v).mean() for v in stats.values()]).tolist()  # one read-back
    out = dict(zip(stats, means))
    out["explained_variance"] = explained_variance(batch.values, batch.returns)
    out["clip"] = clip
    return out


def explained_variance(pred: torch.Tensor, target: torch.Tensor) -> float:
    var = target.var().item()
    return float("nan") if var == 0 else 1.0 - (target - pred).var().item() / var


def _minibatches(recurrent: bool, t: int, n: int, k: int, generator: torch.Generator | None):
    if recurrent:
        perm = torch.randperm(n, generator=generator)
        return [c for c in torch.chunk(perm, min(k, n)) if c.numel()]
    perm = torch.randperm(t * n, generator=generator)
    return [c for c in torch.chunk(perm, min(k, t * n)) if c.numel()]
