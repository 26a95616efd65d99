"""Observation encoders: Habitat's SimpleCNN over RGB-D (and optionally semantic categories)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from eme_nav.errors import ConfigError


@dataclass(frozen=True)
class EncoderConfig:
    """Which sensors go in and how big the embedding is.

    Attributes:
        rgb / depth: feed the RGB (scaled to [0, 1]) and depth (divided by ``max_depth``) images.
        semantic: feed the category image as ``semantic_channels`` hashed one-hot planes.
        semantic_channels: planes for the semantic categories (category id modulo this).
        hidden: size of the embedding (the paper's Habitat hidden size, 512).
        max_depth: the depth sensor's range, for scaling.
    """

    rgb: bool = True
    depth: bool = True
    semantic: bool = False
    semantic_channels: int = 8
    hidden: int = 512
    max_depth: float = 10.0

    def __post_init__(self) -> None:
        if not (self.rgb or self.depth or self.semantic):
            raise ConfigError("the encoder needs at least one of rgb, depth, semantic")
        if self.hidden < 1 or self.semantic_channels < 1:
            raise ConfigError(f"hidden and semantic_channels must be positive, got {self.hidden}, {self.semantic_channels}")

    @property
    def channels(self) -> int:
        return 3 * self.rgb + self.depth + self.semantic_channels * self.semantic


def obs_to_tensor(obs: dict[str, np.ndarray | torch.Tensor], config: EncoderConfig) -> torch.Tensor:
    """Batched observation dict (N, H, W, C) -> float tensor (N, C, H, W) in [0, 1]."""
    planes = []
    if config.rgb:
        planes.append(torch.as_tensor(obs["rgb"]).float().div_(255.0))
    if config.depth:
        planes.append(torch.as_tensor(obs["depth"]).float().div_(config.max_depth).clamp_(0.0, 1.0))
    if config.semantic:
        cat = torch.as_tensor(obs["category"]).long()[..., 0]
        onehot = torch.nn.functional.one_hot(cat.remainder(config.semantic_channels), config.semantic_channels).float()
        planes.append(onehot * (cat >= 0).unsqueeze(-1))
    return torch.cat(planes, dim=-1).permute(0, 3, 1, 2).contiguous()


class SimpleCNN(nn.Module):
    """Habitat-baselines' SimpleCNN: 8x8/4 (32), 4x4/2 (64), 3x3/1 (32), then a linear layer + ReLU.

    Works at any resolution the three convolutions accept (64x64 and up).
    """

    def __init__(self, in_channels: int, height: int, width: int, hidden: int = 512):
        super().__init__()
        self.convs = nn.Sequential(
            nn.Conv2d(in_channels, 32, 8, stride=4), nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
            nn.Conv2d(64, 32, 3, stride=1), nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            flat = self.convs(torch.zeros(1, in_channels, height, width)).shape[1]
        self.fc = nn.Sequential(nn.Linear(flat, hidden), nn.ReLU())
        self.out_features = hidden
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                nn.init.orthogonal_(m.weight, nn.init.calculate_gain("relu"))
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.convs(x))
