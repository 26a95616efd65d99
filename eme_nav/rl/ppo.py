"""PPO's maths as functions of their inputs: returns/advantages and one update over a batch.

No hidden state lives here, so that a DD-PPO style learner can all-reduce the gradients
(between ``backward`` and ``step``) and the running statistics it is handed: ``group``
(:mod:`eme_nav.rl.distributed`) is the only link to other ranks, through which the whole-batch
advantage moments and every gradient are reduced. The update runs
on whatever device its policy and batch are on; diagnostics are gathered on the device and
read back once per update (no synchronisation per minibatch).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from eme_nav.rl.config import PPOConfig  # noqa: F401  (re-exported: PPO's settings live beside its maths)
from eme_nav.rl.distributed import Group
from eme_nav.rl.policy import ActorCritic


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
    hidden: torch.Tensor  # (T, N, h): the recurrent state each step acted from ((T, N, 0) without a GRU)
    goal: torch.Tensor | None = None  # (T, N, G): a goal task's goal features (None on exploration)


def ppo_update(
    policy: ActorCritic,
    optimizer: torch.optim.Optimizer,
    batch: PPOBatch,
    config: PPOConfig,
    clip: float,
    generator: torch.Generator | None = None,
    group: Group | None = None,
) -> dict[str, float]:
    """``config.epochs`` passes of clipped PPO over ``batch``; returns CleanRL's diagnostics, the
    gradient norm before clipping (mean over minibatches) and the share clipped, and on the
    first minibatch the norms of the actor's and the critic's gradients apart (they share the
    encoder and one clip, so their ratio decides how much of each step the policy gets).

    Recurrent policies are split into minibatches of ``sequence_length``-step sequences of one
    env (time order kept inside each), replayed from their stored hidden states; feed-forward
    ones into random minibatches of steps.
    """
    t, n = batch.actions.shape
    device = batch.x.device
    group = group or Group()
    stats: dict[str, list[torch.Tensor]] = {
        k: [] for k in ("policy_loss", "value_loss", "entropy", "approx_kl", "clipfrac", "grad_norm", "grad_clipped")
    }
    no_hidden = torch.zeros(0, 0, device=device)
    advantages = batch.advantages
    if config.normalize_advantages and advantages.numel() > 1:  # over the whole batch of every rank
        var, mean = torch.var_mean(advantages.double(), correction=0)
        mean, var, count = group.moments(mean, var, advantages.numel())
        std = (var * count / max(count - 1, 1)).sqrt()
        advantages = (advantages - mean.float()) / (std.float() + 1e-8)
    params = [p for p in policy.parameters() if p.requires_grad]
    parts: dict[str, float] = {}
    flat_x = batch.x.reshape(-1, *batch.x.shape[2:])
    flat_goal = batch.goal.reshape(t * n, -1) if batch.goal is not None and batch.goal.numel() else None
    length = config.sequence_length if t % config.sequence_length == 0 else t
    for epoch in range(config.epochs):
        for k, mb in enumerate(_minibatches(policy.recurrent, t, n, length, config.num_minibatches, generator)):
            mb = mb.to(device)  # flat step indices t * n + env, time-major for sequences
            sel = lambda a: a.reshape(-1)[mb.reshape(-1)]  # noqa: E731
            goal = None if flat_goal is None else flat_goal[mb.reshape(-1)]
            if policy.recurrent:
                hidden = batch.hidden.reshape(t * n, -1)[mb[0]]  # each sequence's first step
                logp, entropy, value, _ = policy.evaluate(
                    flat_x[mb.reshape(-1)], hidden, sel(batch.episode_start), sel(batch.actions), goal
                )
            else:
                logp, entropy, value, _ = policy.evaluate(
                    flat_x[mb], no_hidden, sel(batch.episode_start), sel(batch.actions), goal
                )
            old_logp, adv, ret, old_v = sel(batch.logprobs), sel(advantages), sel(batch.returns), sel(batch.values)
            logratio = logp - old_logp
            ratio = logratio.exp()
            policy_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - clip, 1 + clip)).mean()
            if config.clip_value_loss:
                v_clipped = old_v + (value - old_v).clamp(-clip, clip)
                value_loss = 0.5 * torch.max((value - ret) ** 2, (v_clipped - ret) ** 2).mean()
            else:
                value_loss = 0.5 * ((value - ret) ** 2).mean()
            actor_loss = policy_loss - config.entropy_coef * entropy.mean()
            loss = actor_loss + config.value_coef * value_loss
            if epoch == 0 and k == 0:  # what each loss asks of the shared parameters, before the clip
                parts = {
                    "grad_norm_policy": _grad_norm(actor_loss, params),
                    "grad_norm_value": _grad_norm(config.value_coef * value_loss, params),
                }
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            group.average_gradients(params)  # DD-PPO: every rank steps with the mean gradient
            norm = nn.utils.clip_grad_norm_(params, config.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                stats["policy_loss"].append(policy_loss.detach())
                stats["value_loss"].append(value_loss.detach())
                stats["entropy"].append(entropy.mean())
                stats["approx_kl"].append(((ratio - 1) - logratio).mean())
                stats["clipfrac"].append(((ratio - 1.0).abs() > clip).float().mean())
                stats["grad_norm"].append(norm.detach())
                stats["grad_clipped"].append((norm > config.max_grad_norm).float())
    means = torch.stack([torch.stack(v).mean() for v in stats.values()]).tolist()  # one read-back
    out = {**dict(zip(stats, means)), **parts}
    out["explained_variance"] = explained_variance(batch.values, batch.returns)
    out["clip"] = clip
    return out


def _grad_norm(loss: torch.Tensor, params: list[nn.Parameter]) -> float:
    """The L2 norm of ``d loss / d params`` (keeping the graph for the real backward pass)."""
    grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
    return torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads if g is not None])).item()


def explained_variance(pred: torch.Tensor, target: torch.Tensor) -> float:
    var = target.var().item()
    return float("nan") if var == 0 else 1.0 - (target - pred).var().item() / var


def minibatch_floor(config: PPOConfig, num_envs: int, recurrent: bool) -> int:
    """The fewest steps per env a rollout may be cut to (DD-PPO's preemption) and still split
    into as many minibatches as a full one: ranks must take the same number of gradient steps.

    A recurrent policy's rollout is cut only on whole sequences (never, where the sequence
    length does not divide the rollout: it then trains on the whole rollout as one sequence)."""
    t, k = config.num_steps, config.num_minibatches
    if not recurrent:
        return -(-min(k, t * num_envs) // num_envs)
    length = config.sequence_length
    if t % length:
        return t
    return length * -(-min(k, (t // length) * num_envs) // num_envs)


def _minibatches(recurrent: bool, t: int, n: int, length: int, k: int, generator: torch.Generator | None):
    """Flat step indices (``step * n + env``) of each minibatch: for a recurrent policy a
    ``(length, sequences)`` block, one column per sequence of consecutive steps of one env."""
    if not recurrent:
        perm = torch.randperm(t * n, generator=generator)
        return list(torch.tensor_split(perm, min(k, t * n)))
    starts = torch.arange(0, t, length)[:, None] * n + torch.arange(n)  # (chunks, envs): first step of each sequence
    perm = starts.reshape(-1)[torch.randperm(starts.numel(), generator=generator)]
    offsets = torch.arange(length)[:, None] * n
    return [offsets + c for c in torch.tensor_split(perm, min(k, perm.numel()))]
