"""Rollout storage shaped ``(T, N, ...)``: what PPO and every bonus read.

``next_x[t]`` is the observation that *followed* step ``t`` — at an episode end that is the
finished episode's true terminal observation (from the vector env's ``final_obs``), not the
next episode's first one, which is what ``x[t + 1]`` holds there.

Observations live where the update runs (``device``), decoded once as they arrive and stored
channels-last, so every network reads them without another copy; the per-step scalars are
written on the CPU and moved to the device once per rollout (:meth:`RolloutStorage.transitions`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch


@dataclass
class Transitions:
    """One rollout, every tensor ``(T, N, ...)``.

    Attributes:
        x / next_x: encoder inputs of ``s_t`` and ``s_{t+1}`` (float, (T, N, C, H, W), channels-last).
        actions: ``a_t`` (long). rewards: extrinsic ``r_{t+1}`` (0 in reward-free runs).
        dones: the episode ended after step ``t`` (terminated or truncated).
        episode_start: ``s_t`` is the first state of its episode.
        poses / next_poses: ``(x, y, z, yaw°)`` of ``s_t`` / ``s_{t+1}``, for episodic counts (CPU).
        logits: the acting policy's action logits at ``s_t`` (T, N, A), where they were kept.
        terminated: the episode ended after step ``t`` in a terminal state (not by the time
            limit), where known; a bootstrapped target stops there.
        planned: the transitions the rollout was planned to hold (``T x N`` unless DD-PPO cut it
            short): learned bonuses size their gradient steps by it, so every rank takes as many.
    """

    x: torch.Tensor
    next_x: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    dones: torch.Tensor
    episode_start: torch.Tensor
    poses: torch.Tensor
    next_poses: torch.Tensor
    logits: torch.Tensor | None = None
    terminated: torch.Tensor | None = None
    planned: int | None = None

    @property
    def planned_transitions(self) -> int:
        return self.planned if self.planned is not None else self.actions.numel()

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.actions.shape)  # type: ignore[return-value]

    @property
    def device(self) -> torch.device:
        return self.x.device

    def flat(self, name: str) -> torch.Tensor:
        """``name`` reshaped to ``(T*N, ...)`` (a view for the rollout's own tensors)."""
        t = getattr(self, name)
        return t.reshape(-1, *t.shape[2:])

    def own_successors(self) -> torch.Tensor:
        """``(T, N)`` mask of the steps whose ``s_{t+1}`` is not ``x[t + 1]``: episode ends and the last step."""
        own = self.dones.clone()
        own[-1] = True
        return own


def channels_last_zeros(*lead: int, shape: tuple[int, int, int], device: torch.device | str = "cpu") -> torch.Tensor:
    """Zeros ``(*lead, C, H, W)`` laid out channels-last: rows slice and flatten without copies."""
    c, h, w = shape
    n = len(lead)
    return torch.zeros(*lead, h, w, c, device=device).permute(*range(n), n + 2, n, n + 1)


class RolloutStorage:
    """Fixed-size buffers for ``num_steps`` steps of ``num_envs`` environments.

    ``steps`` is how many of them the last rollout filled (fewer than ``num_steps`` when DD-PPO
    preempted it); :meth:`filled` is the storage of just those."""

    def __init__(
        self,
        num_steps: int,
        num_envs: int,
        obs_shape: tuple[int, int, int],
        num_actions: int,
        hidden_size: int = 0,
        device: torch.device | str = "cpu",
        goal_size: int = 0,
    ):
        t, n = num_steps, num_envs
        self.num_steps, self.num_envs = t, n
        self.device = torch.device(device)
        self.x = channels_last_zeros(t, n, shape=obs_shape, device=self.device)
        self.next_x = channels_last_zeros(t, n, shape=obs_shape, device=self.device)
        self.actions = torch.zeros(t, n, dtype=torch.long)
        self.logprobs = torch.zeros(t, n)
        self.values = torch.zeros(t, n)
        self.logits = torch.zeros(t, n, num_actions)
        self.rewards = torch.zeros(t, n)
        self.terminated = torch.zeros(t, n, dtype=torch.bool)
        self.truncated = torch.zeros(t, n, dtype=torch.bool)
        self.episode_start = torch.zeros(t, n, dtype=torch.bool)
        self.poses = torch.zeros(t, n, 4)
        self.next_poses = torch.zeros(t, n, 4)
        self.bootstrap = torch.zeros(t, n)  # V(terminal observation) where an episode was truncated
        self.hidden = torch.zeros(t, n, hidden_size, device=self.device)  # the recurrent state step t acted from
        self.goal = torch.zeros(t, n, goal_size, device=self.device)  # a goal task's goal features at step t
        self.last_value = torch.zeros(n)
        self.steps = self.planned_steps = t

    def filled(self) -> RolloutStorage:
        """The first ``steps`` steps, as a storage of views (itself when the rollout is complete)."""
        if self.steps == self.num_steps:
            return self
        view = copy.copy(self)
        for name, value in vars(self).items():
            if isinstance(value, torch.Tensor) and value.dim() >= 2:
                setattr(view, name, value[: self.steps])
        view.num_steps = self.steps
        return view

    @property
    def dones(self) -> torch.Tensor:
        return self.terminated | self.truncated

    def on_device(self, name: str) -> torch.Tensor:
        """A per-step CPU tensor on the update's device (the tensor itself on the CPU)."""
        return getattr(self, name).to(self.device, non_blocking=True)

    def transitions(self) -> Transitions:
        return Transitions(
            x=self.x,
            next_x=self.next_x,
            actions=self.on_device("actions"),
            rewards=self.on_device("rewards"),
            dones=self.dones.to(self.device),
            episode_start=self.on_device("episode_start"),
            poses=self.poses,
            next_poses=self.next_poses,
            logits=self.on_device("logits"),
            terminated=self.on_device("terminated"),
            planned=self.planned_steps * self.num_envs,
        )
