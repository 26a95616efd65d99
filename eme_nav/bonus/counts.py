"""Episodic visit counts in 3D, shared by every bonus that needs one (RIDE, NovelD, EME-EP).

No two rendered frames are ever equal, so counting frames (as the official RIDE/NovelD code
does on MiniGrid) would give 1 everywhere. The count key is the discretised agent pose
instead: the floor cell (``cell`` metres) and the heading bin (``heading_bins`` per turn).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from eme_nav.errors import ConfigError
from eme_nav.rl.storage import Transitions


@dataclass(frozen=True)
class CountConfig:
    """Pose discretisation of the episodic count: 0.5 m cells (two forward steps), 30° heading bins."""

    cell: float = 0.5
    heading_bins: int = 12

    def __post_init__(self) -> None:
        if self.cell <= 0 or self.heading_bins < 1:
            raise ConfigError(f"CountConfig needs cell > 0 and heading_bins >= 1, got {self.cell}, {self.heading_bins}")


def pose_keys(poses: torch.Tensor | np.ndarray, config: CountConfig) -> np.ndarray:
    """int64 key per pose ``(..., 4)`` = (x, y, z, yaw°): cell i, cell j, storey-ish z bin, heading bin."""
    p = np.asarray(poses, np.float64)
    i = np.floor(p[..., 0] / config.cell).astype(np.int64)
    j = np.floor(p[..., 1] / config.cell).astype(np.int64)
    k = np.floor(p[..., 2] / 1.0).astype(np.int64)  # storeys are metres apart
    h = np.floor((p[..., 3] % 360.0) / (360.0 / config.heading_bins)).astype(np.int64) % config.heading_bins
    return ((i & 0xFFFFF) << 40) | ((j & 0xFFFFF) << 20) | ((k & 0xFF) << 12) | h


class EpisodicCounter:
    """Per-environment visit counts of pose keys, cleared at every episode start (kept on the CPU)."""

    def __init__(self, num_envs: int, config: CountConfig = CountConfig()):
        self.config = config
        self._counts: list[dict[int, int]] = [dict() for _ in range(num_envs)]

    def visit(self, poses: torch.Tensor, next_poses: torch.Tensor, episode_start: torch.Tensor) -> np.ndarray:
        """Count each ``s_{t+1}`` of a ``(T, N)`` rollout; returns ``N_ep(s_{t+1})`` after the visit.

        ``episode_start[t]`` clears env's memory before step ``t`` and counts the new episode's
        first state ``s_t`` (``poses[t]``) once, as the official code counts the reset
        observation, so returning to the start pose is not a first visit. Counts carry over
        across rollouts within an episode.
        """
        keys = pose_keys(torch.as_tensor(next_poses).cpu(), self.config)
        first = pose_keys(torch.as_tensor(poses).cpu(), self.config)
        starts = torch.as_tensor(episode_start).cpu().numpy().astype(bool)
        t_max, n = keys.shape
        out = np.empty((t_max, n), np.int64)
        for e in range(n):
            counts = self._counts[e]
            for t in range(t_max):
                if starts[t, e]:
                    counts.clear()
                    counts[int(first[t, e])] = 1
                key = int(keys[t, e])
                counts[key] = counts.get(key, 0) + 1
                out[t, e] = counts[key]
        return out

    def visit_rollout(self, batch: Transitions) -> torch.Tensor:
        """:meth:`visit` over a rollout's transitions: ``N_ep(s_{t+1})`` as float ``(T, N)`` on the rollout's device."""
        counts = self.visit(batch.poses, batch.next_poses, batch.episode_start)
        return torch.as_tensor(counts, dtype=torch.float32).to(batch.device)

    def state(self) -> list[dict[int, int]]:
        return [dict(c) for c in self._counts]

    def load_state(self, state: list[dict[int, int]]) -> None:
        self._counts = [dict(c) for c in state]
