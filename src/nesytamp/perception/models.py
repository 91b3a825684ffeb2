"""The network architectures (PyTorch, small enough for one CPU core: well under 2 ms each).

No batch normalisation and no dropout: models are fine-tuned on batches of a few dozen
self-collected samples (batch statistics would be noisy and drift), and inference must be a pure
function of the weights so that versions can be compared and swapped.
"""

from __future__ import annotations

import torch
from torch import nn


class RGBDNet(nn.Module):
    """A 4-stage strided CNN over an RGB-D crop ``(B, C, S, S)`` -> ``(B, out_dim)``.

    Spatial features are flattened, not pooled: where the head lies in the crop *is* the pose.
    """

    def __init__(self, in_channels: int, size: int, out_dim: int, width: int = 16) -> None:
        super().__init__()
        if size % 16:
            raise ValueError(f"RGBDNet: crop size must be a multiple of 16, got {size}")
        w = width
        self.features = nn.Sequential(
            nn.Conv2d(in_channels, w, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(w, 2 * w, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(2 * w, 2 * w, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(2 * w, 4 * w, 3, stride=2, padding=1),
            nn.ReLU(),
        )
        flat = 4 * w * (size // 16) ** 2
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(flat, 64), nn.ReLU(), nn.Linear(64, out_dim)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))


class VectorMLP(nn.Module):
    """A two-hidden-layer MLP over a fixed feature vector ``(B, D)`` -> ``(B, out_dim)``."""

    def __init__(self, in_dim: int, out_dim: int, hidden: int = 64) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, out_dim),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)
