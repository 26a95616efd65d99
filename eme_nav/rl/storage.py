"""Rollout storage shaped ``(T, N, ...)``: what PPO and every bonus read.

``next_x[t]`` is the observation that *followed* step ``t`` — at an episode end that is the
finished episode's true terminal observation (from the vector env's ``final_obs``), not the
next episode's first one, which is what ``x[t + 1]`` holds there.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class Transitions:
    """One rollout, every tensor ``(T, N, ...)``.

    Attributes:
        x / next_x: encoder inputs of ``s_t`` and ``s_{t+1}`` (float, (T, N, C, H, W)).
        actions: ``a_t`` (long). rewards: extrinsic ``r_{t+1}`` (0 in reward-free runs).
        dones: the episode ended after step ``t`` (terminated or truncated).
        episode_start: ``s_t`` is the first state of its episode.
        poses / next_poses: ``(x, y, z, yaw°)`` of ``s_t`` / ``s_{t+1}``, for episodic counts.
    """

    x: torch.Tensor
    next_x: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    dones: torch.Tensor
    episode_start: torch.Tensor
    poses: torch.Tensor
    next_poses: torch.Tensor

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.actions.shape)  # type: ignore[return-value]

    def flat(self, name: str) -> torch.Tensor:
        """``name`` reshaped to ``(T*N, ...)``."""
        t = getattr(self, name)
        return t.reshape(-1, *t.shape[2:])


class RolloutStorage:
    """Fixed-size buffers for ``num_steps`` steps of ``num_envs`` environments."""

    def __init__(self, num_steps: int, num_envs: int, obs_shape: tuple[int, ...], num_actions: int, hidden_size: int = 0):
        t, n = num_steps, num_envs
        self.num_steps, self.num_envs = t, n
        self.x = torch.zeros(t, n, *obs_shape)
        self.next_x = torch.zeros(t, n, *obs_shape)
        self.actions = torch.zeros(t, n, dtype=torch.long)
        self.logprobs = torch.zeros(t, n)
        self.values = torch.zeros(t, n)
        self.rewards = torch.zeros(t, n)
        self.terminated = torch.zeros(t, n, dtype=torch.bool)
        self.truncated = torch.zeros(t, n, dtype=torch.bool)
        self.episode_start = torch.zeros(t, n, dtype=torch.bool)
        self.poses = torch.zeros(t, n, 4)
        self.next_poses = torch.zeros(t, n, 4)
        self.bootstrap = torch.zeros(t, n)  # V(terminal observation) where an episode was truncated
        self.hidden0 = torch.zeros(n, hidden_size)
        self.last_value = torch.zeros(n)

    @property
    def dones(self) -> torch.Tensor:
        return self.terminated | self.truncated

    def transitions(self) -> Transitions:
        return Transitions(
            x=self.x, next_x=self.next_x, actions=self.actions, rewards=self.rewards, dones=self.dones,
            episode_start=self.episode_start, poses=self.poses, next_poses=self.next_poses,
        )
