"""Actor-critic over the CNN encoder, with an optional GRU (Habitat's PointNav baseline shape).

On a goal task the goal enters beside the image features, as in habitat-baselines' PointNav and
ObjectNav nets: a linear embedding (``GOAL_EMBEDDING`` wide) of the goal's features, concatenated
with the CNN's before the GRU (or the heads)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical

from eme_nav.rl.encoder import EncoderConfig, SimpleCNN

GOAL_EMBEDDING = 32  # habitat-baselines' goal embedding width


def layer_init(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class ActorCritic(nn.Module):
    """``encoder -> [GRU] -> (policy logits, value)``.

    The recurrent state is explicit (``hidden`` in, ``hidden`` out) and reset where
    ``episode_start`` is true, so a rollout can be replayed in the update from its first step.
    """

    def __init__(
        self,
        encoder: EncoderConfig,
        height: int,
        width: int,
        num_actions: int,
        recurrent: bool = False,
        goal_size: int = 0,
    ):
        super().__init__()
        self.encoder_config = encoder
        self.encoder = SimpleCNN(encoder.channels, height, width, encoder.hidden)
        self.recurrent = recurrent
        self.goal_size = goal_size
        self.goal_embedding = nn.Linear(goal_size, GOAL_EMBEDDING) if goal_size else None
        inputs = encoder.hidden + (GOAL_EMBEDDING if goal_size else 0)
        self.gru = nn.GRU(inputs, encoder.hidden) if recurrent else None
        heads = encoder.hidden if recurrent else inputs
        self.actor = layer_init(nn.Linear(heads, num_actions), 0.01)
        self.critic = layer_init(nn.Linear(heads, 1), 1.0)

    @property
    def hidden_size(self) -> int:
        return self.encoder_config.hidden if self.recurrent else 0

    @property
    def device(self) -> torch.device:
        return self.actor.weight.device

    def initial_hidden(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, self.hidden_size, device=self.device)

    def features(
        self, x: torch.Tensor, hidden: torch.Tensor, episode_start: torch.Tensor, goal: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Features of ``x`` shaped ``(T*N, C, H, W)`` as ``T`` steps of ``N`` envs; ``hidden`` (N, h); on a goal
        task ``goal`` (T*N, goal_size)."""
        z = self.encoder(x)
        if self.goal_embedding is not None:
            if goal is None:
                raise ValueError(f"this policy acts on a goal task: give its goal ({self.goal_size} features)")
            z = torch.cat([z, self.goal_embedding(goal.to(z.dtype))], -1)
        if self.gru is None:
            return z, hidden
        n = hidden.shape[0]
        z = z.view(-1, n, z.shape[-1])
        starts = episode_start.view(-1, n).cpu()
        bounds = sorted({0, *torch.nonzero(starts.any(1)).flatten().tolist(), z.shape[0]})
        if 4 * (len(bounds) - 2) > z.shape[0]:  # episodes start on most steps (a goal task's early STOPs)
            return self._episodes_packed(z, hidden, starts)
        # one GRU call per stretch of steps with no episode start inside it (a step-by-step loop was 10x the CNN's
        # own time over a 128-step rollout; with few starts, faster than the packed call); the state is zeroed
        # where one starts
        out = []
        h = hidden
        for a, b in zip(bounds[:-1], bounds[1:]):
            h = h * (~starts[a]).to(h.device, h.dtype).unsqueeze(-1)
            y, h1 = self.gru(z[a:b], h.unsqueeze(0))
            h = h1[0]
            out.append(y)
        return torch.cat(out).reshape(-1, self.encoder_config.hidden), h

    def _episodes_packed(
        self, z: torch.Tensor, hidden: torch.Tensor, starts: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The GRU over ``z`` (T, N, F) as one packed call over every env's episode pieces: each piece starts from
        ``hidden`` (its env's first piece, unless an episode starts there) or zeros. Splitting the whole batch at
        every step where some env starts an episode would make a call per step."""
        assert self.gru is not None  # only a recurrent policy packs its episodes
        t, n = starts.shape
        cut = starts.clone()
        cut[0] = True
        env_of, begin = (a.numpy() for a in torch.nonzero(cut.T, as_tuple=True))  # pieces, env by env
        ends = np.append(begin[1:], t)
        ends[np.append(env_of[1:] != env_of[:-1], True)] = t  # an env's last piece runs to the stretch's end
        lengths = ends - begin
        steps = np.arange(lengths.max())
        rows = np.minimum(begin[None, :] + steps[:, None], t - 1)  # (L, P): padded past a piece's end
        flat = torch.from_numpy(rows * n + env_of[None, :]).to(z.device)
        padded = z.reshape(t * n, -1)[flat]  # (L, P, F)
        first = torch.from_numpy(begin == 0).to(hidden.device) & ~starts[0][env_of].to(hidden.device)
        h0 = hidden[torch.from_numpy(env_of).to(hidden.device)] * first.to(hidden.dtype).unsqueeze(-1)
        packed = nn.utils.rnn.pack_padded_sequence(padded, torch.from_numpy(lengths), enforce_sorted=False)
        y, h_last = self.gru(packed, h0.unsqueeze(0))
        y, _ = nn.utils.rnn.pad_packed_sequence(y, total_length=int(lengths.max()))  # (L, P, h)
        valid = torch.from_numpy(steps[:, None] < lengths[None, :]).to(z.device)
        out = y.new_empty(t * n, y.shape[-1])
        out[flat[valid]] = y[valid]
        last = torch.from_numpy(np.flatnonzero(np.append(env_of[1:] != env_of[:-1], True))).to(hidden.device)
        return out, h_last[0][last]

    def forward(self, x, hidden, episode_start, goal=None):
        f, hidden = self.features(x, hidden, episode_start, goal)
        return self.actor(f), self.critic(f).squeeze(-1), hidden

    def act(self, x, hidden, episode_start, generator: torch.Generator | None = None, goal=None):
        """Sample actions: ``(action, log_prob, value, logits, new hidden)``.

        Everything but the hidden state comes back on the CPU, where the actions are drawn
        from the CPU ``generator``: the same seed draws the same actions on every device.
        """
        logits, value, hidden = self(x, hidden, episode_start, goal)
        out = torch.cat([logits.float(), value.float().unsqueeze(-1)], -1).cpu()  # one transfer from a GPU
        logits, value = out[:, :-1], out[:, -1]
        action, logp = sample_actions(logits, generator)
        return action, logp, value, logits, hidden

    def evaluate(self, x, hidden, episode_start, action, goal=None):
        """``(log_prob of action, entropy, value, logits)`` for the PPO update."""
        logits, value, _ = self(x, hidden, episode_start, goal)
        dist = Categorical(logits=logits)
        return dist.log_prob(action), dist.entropy(), value, logits


def sample_actions(logits: torch.Tensor, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(action, log_prob)`` drawn from categorical ``logits``."""
    action = torch.multinomial(torch.softmax(logits, -1), 1, generator=generator).squeeze(-1)
    return action, torch.log_softmax(logits, -1).gather(-1, action.unsqueeze(-1)).squeeze(-1)
