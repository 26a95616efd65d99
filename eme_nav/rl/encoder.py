"""Observations into networks: the packed uint8 form they travel in, and Habitat's SimpleCNN.

An observation crosses from the simulator to the learner's device as one uint8 image per
agent, ``(H, W, P)`` (:func:`pack_observations`): RGB as it is rendered, depth as a 16-bit
fraction of the sensor range in two bytes (0.15 mm steps at 10 m: as fine as the float it came
from, for the network's purpose), and the category as ``id mod semantic_channels`` (255: none).
On the device :func:`decode_observations` turns a packed batch into the float input of every
network, ``(B, C, H, W)`` in [0, 1], channels-last in memory (the layout oneDNN and cuDNN
convolve fastest, and the one the packed image already has).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from eme_nav.errors import ConfigError

DEPTH_LEVELS = 65535  # the 16 bits of packed depth
NO_CATEGORY = 255


@dataclass(frozen=True)
class EncoderConfig:
    """Which sensors go in and how big the embedding is.

    Attributes:
        rgb / depth: feed the RGB (scaled to [0, 1]) and depth (divided by ``max_depth``) images.
        semantic: feed the category image as ``semantic_channels`` hashed one-hot planes.
        semantic_channels: planes for the semantic categories (category id modulo this, <= 254).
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
        if self.hidden < 1 or not 1 <= self.semantic_channels < NO_CATEGORY:
            raise ConfigError(
                f"hidden must be >= 1 and semantic_channels in 1..{NO_CATEGORY - 1}, "
                f"got {self.hidden}, {self.semantic_channels}"
            )

    @property
    def channels(self) -> int:
        """Planes of the decoded network input."""
        return 3 * self.rgb + self.depth + self.semantic_channels * self.semantic

    @property
    def packed_channels(self) -> int:
        """Bytes per pixel of the packed observation."""
        return 3 * self.rgb + 2 * self.depth + self.semantic


def pack_observations(
    obs: dict[str, np.ndarray], config: EncoderConfig, out: torch.Tensor | None = None
) -> torch.Tensor:
    """Batched observation dict (N, H, W, ...) -> packed uint8 ``(N, H, W, P)`` on the CPU.

    ``out`` (e.g. a pinned buffer for a fast copy to a GPU) is filled and returned when given.
    """
    parts = []
    if config.rgb:
        parts.append(torch.from_numpy(np.asarray(obs["rgb"], np.uint8)))
    if config.depth:
        depth = np.asarray(obs["depth"], np.float32)[..., 0]
        q = (np.clip(depth * (DEPTH_LEVELS / config.max_depth), 0.0, DEPTH_LEVELS) + 0.5).astype("<u2")
        parts.append(torch.from_numpy(q[..., None].view(np.uint8)))  # (N, H, W, 2): low byte, high byte
    if config.semantic:
        cat = np.asarray(obs["category"])[..., :1]
        parts.append(torch.from_numpy(np.where(cat >= 0, cat % config.semantic_channels, NO_CATEGORY).astype(np.uint8)))
    # torch's cat interleaves the few channels several times faster than numpy's concatenate
    return torch.cat(parts, dim=-1) if out is None else torch.cat(parts, dim=-1, out=out)


@functools.lru_cache(maxsize=16)
def _decoding(config: EncoderConfig, device: torch.device) -> torch.Tensor:
    """The linear part of decoding as a matrix: packed RGB and depth bytes -> RGB/255, depth fraction."""
    rows = 3 * config.rgb + 2 * config.depth
    m = torch.zeros(rows, 3 * config.rgb + config.depth, device=device)
    if config.rgb:
        m[[0, 1, 2], [0, 1, 2]] = 1.0 / 255.0
    if config.depth:
        k = 3 * config.rgb
        m[k, k], m[k + 1, k] = 1.0 / DEPTH_LEVELS, 256.0 / DEPTH_LEVELS
    return m


def decode_observations(packed: torch.Tensor, config: EncoderConfig) -> torch.Tensor:
    """Packed ``(..., H, W, P)`` uint8 -> float ``(B, C, H, W)`` in [0, 1], channels-last, on ``packed``'s device.

    RGB and depth are one matrix product over the bytes of each pixel (one pass, written in
    channels-last order); the category becomes one-hot planes after them."""
    p = packed.reshape(-1, *packed.shape[-3:])
    k = 3 * config.rgb + 2 * config.depth
    planes = []
    if k:
        planes.append(p[..., :k].float() @ _decoding(config, p.device))
    if config.semantic:
        cat = p[..., k].long()
        onehot = F.one_hot(cat.clamp_max(config.semantic_channels - 1), config.semantic_channels).float()
        planes.append(onehot.mul_((cat != NO_CATEGORY).unsqueeze(-1)))
    x = planes[0] if len(planes) == 1 else torch.cat(planes, dim=-1)
    return x.permute(0, 3, 1, 2)


def goal_input(obs: dict[str, np.ndarray]) -> torch.Tensor | None:
    """A goal task's goal as the policy's features, ``(N, G)`` float on the CPU: a PointGoal's distance and the
    cosine and sine of its bearing (habitat-baselines' polar features), an ObjectGoal's one-hot category; None
    on exploration."""
    if "pointgoal_with_gps_compass" in obs:
        rho, phi = np.asarray(obs["pointgoal_with_gps_compass"], np.float32).T
        return torch.from_numpy(np.stack([rho, np.cos(phi), np.sin(phi)], -1))
    if "objectgoal_onehot" in obs:
        return torch.from_numpy(np.asarray(obs["objectgoal_onehot"], np.float32))
    return None


def goal_size(task: str) -> int:
    """The width of :func:`goal_input` on ``task``."""
    from eme_nav.sim.object_goals import OBJECTNAV_CATEGORIES

    return {"pointgoal": 3, "objectgoal": len(OBJECTNAV_CATEGORIES)}.get(task, 0)


def obs_to_tensor(obs: dict[str, np.ndarray], config: EncoderConfig) -> torch.Tensor:
    """Batched observation dict -> the float network input on the CPU (pack, then decode)."""
    return decode_observations(pack_observations(obs, config), config)


class Convolutions(nn.Sequential):
    """A stack of convolutions that runs under autocast when ``autocast_dtype`` is set
    (:func:`eme_nav.rl.hardware.place` sets it), and always hands float32 to what follows:
    heads and losses stay in full precision."""

    autocast_dtype: torch.dtype | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.autocast_dtype is None:
            return super().forward(x)
        with torch.autocast(x.device.type, dtype=self.autocast_dtype):
            y = super().forward(x)
        return y.float()


def conv_output_size(convs: nn.Module, in_channels: int, height: int, width: int) -> int:
    """Features per sample after ``convs`` (which ends in a flatten)."""
    with torch.no_grad():
        return int(convs(torch.zeros(1, in_channels, height, width)).shape[1])


# the smallest square image SimpleCNN's convolutions (and the bonuses', the same stack) accept:
# 36 -> 8 (8x8/4) -> 3 (4x4/2) -> 1 (3x3/1)
MIN_RESOLUTION = 36


class SimpleCNN(nn.Module):
    """Habitat-baselines' SimpleCNN: 8x8/4 (32), 4x4/2 (64), 3x3/1 (32), then a linear layer + ReLU.

    Works at any resolution the three convolutions accept (64x64 and up).
    """

    def __init__(self, in_channels: int, height: int, width: int, hidden: int = 512):
        super().__init__()
        self.convs = Convolutions(
            nn.Conv2d(in_channels, 32, 8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 32, 3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        self.fc = nn.Sequential(nn.Linear(conv_output_size(self.convs, in_channels, height, width), hidden), nn.ReLU())
        self.out_features = hidden
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                nn.init.orthogonal_(m.weight, nn.init.calculate_gain("relu"))
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.convs(x))
