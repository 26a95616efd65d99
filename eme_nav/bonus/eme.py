"""EME: the Effective Metric-based Exploration bonus (the paper's Eq. 8-10 and Algorithm 1).

``b_{t+1} = d_E(s_t, s_{t+1}) * clamp(zeta(s_t) / zeta_ref, 1, M)`` with

* ``d_E(s_i, s_j) = || phi(s_i) - phi(s_j) ||_1`` on the embeddings of the metric network
  ``phi`` (its own CNN). L1 is the bisimulation-metric choice of DBC: any norm of an embedding
  difference is a pseudo-metric (symmetric, zero on identical states, triangle inequality)
  by construction, and unlike L2 its gradient is defined when two embeddings coincide — which
  the permuted pairs of Eq. 9 produce whenever a state is paired with itself.
* ``phi`` regressed by Eq. 9 on pairs (s_i, s_j) from permuting a minibatch drawn from the
  replay buffer D_tau (:mod:`eme_nav.bonus.replay`, the last rollouts):
  ``target = sqrt(max(|r_i - r_j|^2 - zeta_i - zeta_j, 0)) + gamma * live * d_target(s'_i, s'_j)
  + gamma * KL(pi(.|s_i) || pi(.|s_j))``, the bootstrapped term from a Polyak-averaged target
  copy of ``phi`` (``live``: 0 when either episode terminated at that step), the KL from the
  logits of the policy that acted (stored with the transition, so a recurrent policy's KL is
  taken with the hidden state it acted with), both without gradient.
* ``zeta(s) = E_{a ~ pi(.|s)} Var_k g(s, a; eta_k)`` (Eq. 8): the variance of an ensemble of K
  reward models, averaged over the acting policy's action distribution (not the action taken:
  with one output per action, that would give every action its own multiplier). Each model has
  its own initialisation and its own bootstrap resample of D_tau (a Poisson(1) count per model
  drawn when a transition is stored), trained by MSE to the environment reward — 0 in
  reward-free runs, where their disagreement on unseen states is the novelty signal.
* ``zeta_ref``, the scale on which zeta is clamped: the mean zeta of the rollout being scored,
  under the same (current) ensemble. Raw variance of rewards in [0, 1] sits far below 1, so
  ``clamp(zeta, 1, M)`` would be 1 always (a defect of the paper's public release); a
  running mean over earlier rollouts lags the ensemble, whose zeta falls by orders of magnitude
  as it trains, and pins the factor at 1. With the rollout's own mean a typical state gets 1 and
  states the ensemble disagrees on k times more get min(k, M), M = 30 (:attr:`EMEConfig.max_scale`).

Per rollout (Algorithm 1, with its per-step updates gathered per rollout): score the rollout,
store it in D_tau, then ``updates`` metric steps and ``reward_updates`` ensemble steps per 1,024
new transitions on minibatches drawn from D_tau. The update logs what the metric learns: the loss, the target's
parts, and the drift of d_E from its initialisation on the rollout's own transitions.

Ablations: ``scale="static"`` (EME-Static, factor 1) and ``scale="episodic"`` (EME-EP,
``1 / sqrt(N_ep(s_{t+1}))`` with the pose-keyed episodic count of :mod:`eme_nav.bonus.counts`),
registered as ``eme-static`` and ``eme-ep``; ``eme`` is ``scale="zeta"``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import nn

from eme_nav.bonus.base import LearnedBonus
from eme_nav.bonus.counts import CountConfig, EpisodicCounter
from eme_nav.bonus.registry import register_bonus, register_variant
from eme_nav.bonus.replay import RolloutReplay
from eme_nav.errors import ConfigError
from eme_nav.rl.encoder import Convolutions, SimpleCNN, conv_output_size
from eme_nav.rl.hardware import adam
from eme_nav.rl.storage import Transitions

SCALES = ("zeta", "static", "episodic")
PER_TRANSITIONS = 1024  # EMEConfig.updates and reward_updates count steps per this many new transitions


@dataclass(frozen=True)
class EMEConfig:
    """EME's settings.

    Attributes:
        max_scale: M, the largest scaling factor (30, the paper's).
        ensemble: K reward models (6, the paper's default).
        scale: ``"zeta"`` (EME), ``"static"`` (EME-Static) or ``"episodic"`` (EME-EP).
        embedding / hidden: metric embedding size and the metric CNN's hidden size.
        gamma: the metric's discount (the RL discount, 0.99).
        lr: Adam learning rate of the metric network and the reward models.
        target_tau: Polyak rate of the metric's target copy, per gradient step.
        replay: capacity of D_tau in transitions (16 rollouts of 8 x 128; Algorithm 1's buffer
            grows over the whole run, which does not fit in memory at 64x64 for long runs).
        minibatch: pairs per metric step and transitions per ensemble step.
        updates: metric gradient steps per 1,024 new transitions, i.e. per rollout of 8 x 128
            (Algorithm 1 line 12; chosen by measurement, docs/learning.md). A rollout of another
            size gets proportionally many (at least one), so the sample reuse stays the same.
        reward_updates: ensemble gradient steps per 1,024 new transitions (Algorithm 1 line 13).
        counts: pose discretisation for ``scale="episodic"``.
    """

    # M = 30: the EME paper's (Wang et al., NeurIPS 2024, "Rethinking Exploration in Reinforcement
    # Learning with Effective Metric-Based Exploration Bonus") Table 8 setting, the clamp of Algorithm 1
    max_scale: float = 30.0
    ensemble: int = 6
    scale: str = "zeta"
    embedding: int = 64
    hidden: int = 256
    gamma: float = 0.99
    lr: float = 1e-4
    target_tau: float = 0.01
    replay: int = 16_384
    minibatch: int = 128
    updates: int = 32
    reward_updates: int = 8
    counts: CountConfig = CountConfig()

    def __post_init__(self) -> None:
        if self.scale not in SCALES:
            raise ConfigError(f"EMEConfig.scale={self.scale!r}: use one of {SCALES}")
        if self.max_scale < 1:
            raise ConfigError(f"EMEConfig.max_scale={self.max_scale!r}: M must be >= 1")
        if self.reward_updates < 1 or self.updates < 1 or self.minibatch < 2 or self.replay < 1:
            raise ConfigError("EMEConfig needs reward_updates >= 1, updates >= 1, minibatch >= 2 and replay >= 1")
        if self.ensemble < 2:
            raise ConfigError(f"EMEConfig.ensemble={self.ensemble!r}: a variance needs at least 2 models")
        if not 0 < self.target_tau <= 1:
            raise ConfigError("EMEConfig.target_tau must be in (0, 1]")


class RewardEnsemble(nn.Module):
    """K small CNNs ``g(s, .; eta_k) -> R^A`` evaluated together in one pass.

    All models see the same input, so their first convolutions are one dense convolution with
    K times the channels (exactly K independent first layers), the second is grouped, and the
    linear layers are batched per model; every model is initialised independently. Bootstrap
    resampling is done by per-model sample weights (counts), so no input is duplicated.
    """

    def __init__(self, in_channels: int, height: int, width: int, num_actions: int, k: int, hidden: int = 64):
        super().__init__()
        self.k = k
        self.convs = Convolutions(
            nn.Conv2d(in_channels, k * 8, 8, stride=4),
            nn.ReLU(),
            nn.Conv2d(k * 8, k * 16, 4, stride=2, groups=k),
            nn.ReLU(),
            nn.Flatten(),
        )
        flat = conv_output_size(self.convs, in_channels, height, width) // k
        self.w1 = nn.Parameter(torch.empty(k, flat, hidden))
        self.b1 = nn.Parameter(torch.zeros(k, hidden))
        self.w2 = nn.Parameter(torch.empty(k, hidden, num_actions))
        self.b2 = nn.Parameter(torch.zeros(k, num_actions))
        for w in (self.w1, self.w2):
            for i in range(k):
                nn.init.kaiming_uniform_(w.data[i].T, a=5**0.5)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Predicted reward of every action by every model: (B, K, A)."""
        h = self.convs(x).reshape(x.shape[0], self.k, -1)  # model k: its 16 planes, flattened in (c, h, w) order
        h = torch.relu(torch.einsum("bkf,kfh->bkh", h, self.w1) + self.b1)
        return torch.einsum("bkh,kha->bka", h, self.w2) + self.b2

    def predict(self, x: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Each model's prediction for the actions taken, (B, K)."""
        return self(x).gather(2, actions.view(-1, 1, 1).expand(-1, self.k, 1)).squeeze(-1)

    def zeta(self, x: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
        """Eq. 8: ``E_{a ~ softmax(logits)} Var_k g_k(s, a)``, (B,)."""
        variance = self(x).var(dim=1, unbiased=False)  # (B, A)
        return (torch.softmax(logits.float(), -1) * variance).sum(-1)


def l1_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a - b).abs().sum(-1)


def policy_kl(logits_i: torch.Tensor, logits_j: torch.Tensor) -> torch.Tensor:
    """KL(pi(.|s_i) || pi(.|s_j)) for categorical logits, (B,)."""
    logp_i = torch.log_softmax(logits_i, -1)
    logp_j = torch.log_softmax(logits_j, -1)
    return (logp_i.exp() * (logp_i - logp_j)).sum(-1)


def reward_gap(r_i: torch.Tensor, r_j: torch.Tensor, zeta_i: torch.Tensor, zeta_j: torch.Tensor) -> torch.Tensor:
    """Proposition 3: ``sqrt(max(|r_i - r_j|^2 - zeta_i - zeta_j, 0))``, the variance-corrected
    estimate of ``|E r_i - E r_j|`` (the argument can go negative: clamped at 0)."""
    return torch.clamp((r_i - r_j) ** 2 - zeta_i - zeta_j, min=0.0).sqrt()


def steps_for(per_1024: int, transitions: int) -> int:
    """Gradient steps for ``transitions`` new transitions at ``per_1024`` steps per 1,024 (at least 1)."""
    return max(1, round(per_1024 * transitions / PER_TRANSITIONS))


def zeta_scale(zeta: torch.Tensor, reference: torch.Tensor | float, max_scale: float) -> torch.Tensor:
    """Eq. 10's factor ``clamp(zeta / reference, 1, M)``: a state with k times the reference's zeta gets
    min(max(k, 1), M)."""
    return torch.clamp(zeta / torch.as_tensor(reference).clamp_min(1e-12), 1.0, max_scale)


@register_bonus(
    "eme", config=EMEConfig, summary="EME: metric distance d_E x the reward ensemble's clamp(zeta / zeta_ref, 1, M)"
)
class EME(LearnedBonus):
    """The EME bonus; see the module docstring for the exact definitions."""

    def __init__(
        self,
        in_channels: int,
        height: int,
        width: int,
        num_actions: int,
        num_envs: int,
        config: EMEConfig = EMEConfig(),
        seed: int = 0,
    ):
        super().__init__(seed)
        self.config = config
        with self.seeded():
            self.metric = nn.Sequential(
                SimpleCNN(in_channels, height, width, config.hidden), nn.Linear(config.hidden, config.embedding)
            )
            self.target = copy.deepcopy(self.metric).requires_grad_(False)
            self.initial = copy.deepcopy(self.metric).requires_grad_(False)  # d_E at initialisation, to log its drift
            self.rewards = RewardEnsemble(in_channels, height, width, num_actions, config.ensemble)
        self.optimizer = adam([*self.metric.parameters(), *self.rewards.parameters()], lr=config.lr)
        self.counter = EpisodicCounter(num_envs, config.counts)
        self.replay = RolloutReplay(config.replay)

    # ----------------------------------------------------------------------------- the bonus

    def distance(self, x_i: torch.Tensor, x_j: torch.Tensor) -> torch.Tensor:
        """d_E under the current metric network."""
        return l1_distance(self.metric(x_i), self.metric(x_j))

    def zeta(self, x: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
        """Eq. 8's zeta of every row under the current ensemble, without gradients, in chunks."""
        return self.chunked(self.rewards.zeta, x, logits)

    @torch.no_grad()
    def terms(self, batch: Transitions) -> dict[str, torch.Tensor]:
        """``bonus = d_E * scale`` per transition, with both factors."""
        t, n = batch.shape
        z, z_next = self.successive(batch, self.metric)
        d = l1_distance(z, z_next).reshape(-1)
        extra: dict[str, float] = {}
        if self.config.scale == "zeta":
            if batch.logits is None:
                raise ValueError("EME needs the rollout's policy logits (Transitions.logits) for Eq. 8's zeta")
            zeta = self.zeta(batch.flat("x"), batch.flat("logits"))
            total, count = self.group.sum(torch.stack([zeta.sum(), zeta.new_tensor(float(zeta.numel()))]))
            reference = (total / count).to(zeta)  # every rank's rollout (of whatever length): one reference
            factor = zeta_scale(zeta, reference, self.config.max_scale)
            extra = {
                "zeta_raw": reference.item(),
                "scale_above_one": (factor > 1).float().mean().item(),
                "scale_mean": factor.mean().item(),
            }
        elif self.config.scale == "static":
            factor = torch.ones_like(d)
        else:
            factor = self.counter.visit_rollout(batch).reshape(-1).rsqrt()
        bonus = d * factor
        terms = {"bonus": bonus.view(t, n), "d_E": d.view(t, n), "scale": factor.view(t, n)}
        self._record(terms, scale_max=factor.max().item(), **extra)
        return terms

    # ----------------------------------------------------------------------------- learning

    def metric_target(
        self,
        x: torch.Tensor,
        nx: torch.Tensor,
        r: torch.Tensor,
        logits: torch.Tensor,
        terminated: torch.Tensor,
        perm: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        """Eq. 9's regression target for the pairs (i, perm[i]) and its three parts, without gradient."""
        cfg = self.config
        with torch.no_grad():
            z_target = self.target(nx)
            live = ~(terminated | terminated[perm])
            parts = {
                "reward_gap": self.pair_reward_gap(x, r, logits, perm),
                "bootstrap": cfg.gamma * live * l1_distance(z_target, z_target[perm]),
                "kl": cfg.gamma * policy_kl(logits, logits[perm]),
            }
        return {"target": parts["reward_gap"] + parts["bootstrap"] + parts["kl"], **parts}

    def pair_reward_gap(
        self, x: torch.Tensor, r: torch.Tensor, logits: torch.Tensor, perm: torch.Tensor
    ) -> torch.Tensor:
        """Eq. 9's reward gap of the pairs (i, perm[i]), with zeta evaluated only on the states of pairs whose
        rewards differ: where r_i = r_j the gap is 0 whatever zeta is (zeta >= 0), so a reward-free run, or a
        sparse reward's many equal pairs, skips the ensemble's pass (the costliest part of the target)."""
        differ = r != r[perm]
        gap = torch.zeros_like(r)
        if not differ.any():
            return gap
        rows = torch.unique(torch.cat([differ.nonzero().squeeze(1), perm[differ]]))
        zeta = torch.zeros_like(r)
        zeta[rows] = self.rewards.zeta(x[rows], logits[rows]).to(r.dtype)
        gap[differ] = reward_gap(r[differ], r[perm][differ], zeta[differ], zeta[perm][differ])
        return gap

    def metric_loss(self, x: torch.Tensor, target: torch.Tensor, perm: torch.Tensor) -> torch.Tensor:
        """Eq. 9: the squared error of ``d_E(s_i, s_perm[i])`` against its target."""
        z = self.metric(x)
        return ((l1_distance(z, z[perm]) - target) ** 2).mean()

    def reward_loss(self, x: torch.Tensor, a: torch.Tensor, r: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
        """MSE of each reward model on its own bootstrap resample, given as sample counts (B, K)."""
        err = (self.rewards.predict(x, a) - r.unsqueeze(1)) ** 2  # (b, k)
        return (err * counts).sum() / (len(x) * self.config.ensemble)

    def update(self, batch: Transitions) -> dict[str, float]:
        cfg = self.config
        if batch.logits is None:
            raise ValueError("EME.update needs the rollout's policy logits (Transitions.logits) for Eq. 9's KL term")
        boot = torch.poisson(torch.ones(batch.shape[0] * batch.shape[1], cfg.ensemble), generator=self.generator)
        self.replay.add(batch, boot=boot.to(self.device))
        sums: dict[str, list[torch.Tensor]] = {
            k: [] for k in ("metric_loss", "target", "reward_gap", "bootstrap", "kl")
        }
        new = batch.planned_transitions  # the planned rollout's size: every DD-PPO rank takes as many steps
        for _ in range(steps_for(cfg.updates, new)):  # Eq. 9 on minibatches from D_tau
            mb = self.replay.sample(cfg.minibatch, self.generator)
            perm = self.permutation(len(mb["x"]))
            target = self.metric_target(mb["x"], mb["next_x"], mb["rewards"], mb["logits"], mb["terminated"], perm)
            loss = self.metric_loss(mb["x"], target["target"], perm)
            self.step(loss)
            with torch.no_grad():
                for p, tp in zip(self.metric.parameters(), self.target.parameters()):
                    tp.lerp_(p, cfg.target_tau)
            sums["metric_loss"].append(loss.detach())
            for k in ("target", "reward_gap", "bootstrap", "kl"):
                sums[k].append(target[k].mean())
        r_losses = []
        for _ in range(steps_for(cfg.reward_updates, new)):  # the ensemble on D_tau, each model on its own resample
            mb = self.replay.sample(cfg.minibatch, self.generator)
            r_loss = self.reward_loss(mb["x"], mb["actions"], mb["rewards"], mb["boot"])
            self.step(r_loss)
            r_losses.append(r_loss.detach())
        stats = torch.stack(
            [torch.stack(v).mean() for v in sums.values()] + [torch.stack(r_losses).mean(), *self.drift(batch)]
        ).tolist()
        return {
            **dict(zip([*sums, "reward_loss", "d_E_now", "d_E_initial", "d_E_drift"], stats)),
            "replay": len(self.replay),
        }

    @torch.no_grad()
    def drift(self, batch: Transitions, rows: int = 256) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """On the first ``rows`` transitions of the rollout: the mean d_E now, at initialisation,
        and ``mean |d_now - d_init| / mean d_init`` (0: the metric has not moved)."""
        x, nx = batch.flat("x")[:rows], batch.flat("next_x")[:rows]
        now = self.distance(x, nx)
        init = l1_distance(self.initial(x), self.initial(nx))
        return now.mean(), init.mean(), (now - init).abs().mean() / init.mean().clamp_min(1e-12)

    # ----------------------------------------------------------------------------- checkpoints

    def bulky_state(self) -> dict:
        return {"replay": self.replay.state_dict()}

    def load_bulky_state(self, state: dict) -> None:
        self.replay.load_state_dict(state["replay"], self.device)


register_variant("eme-static", "eme", scale="static", summary="EME-Static: d_E alone (scaling factor 1)")
register_variant("eme-ep", "eme", scale="episodic", summary="EME-EP: d_E / sqrt(N_ep(s')), the episodic pose count")
