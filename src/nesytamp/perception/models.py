"""The network architectures (PyTorch, small enough for one CPU core: well under 2 ms each).

No batch normalisation and no dropout: models are fine-tuned on batches of a few dozen
self-collected samples (batch statistics would be noisy and drift), and inference must be a pure
function of the weights so that versions can be compared and swapped.
"""

from __future__ import annotations

import torch
from torch import nn


def _trunk(in_channels: int, width: int) -> nn.Sequential:
    """Four stride-2 3x3 convolutions (width w, 2w, 2w, 4w) with ReLUs: an ``S x S`` crop becomes
    ``4w`` maps of ``S/16 x S/16``. Its state-dict keys are ``N.weight`` / ``N.bias`` for
    N = 0, 2, 4, 6 (``features.N.*`` in the models), which checkpoints depend on."""
    w = width
    return nn.Sequential(
        nn.Conv2d(in_channels, w, 3, stride=2, padding=1),
        nn.ReLU(),
        nn.Conv2d(w, 2 * w, 3, stride=2, padding=1),
        nn.ReLU(),
        nn.Conv2d(2 * w, 2 * w, 3, stride=2, padding=1),
        nn.ReLU(),
        nn.Conv2d(2 * w, 4 * w, 3, stride=2, padding=1),
        nn.ReLU(),
    )


class RGBDNet(nn.Module):
    """A 4-stage strided CNN over an RGB-D crop ``(B, C, S, S)`` -> ``(B, out_dim)``.

    Spatial features are flattened, not pooled: where the head lies in the crop *is* the pose.
    """

    def __init__(self, in_channels: int, size: int, out_dim: int, width: int = 16) -> None:
        super().__init__()
        if size % 16:
            raise ValueError(f"RGBDNet: crop size must be a multiple of 16, got {size}")
        self.features = _trunk(in_channels, width)
        flat = 4 * width * (size // 16) ** 2
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(flat, 64), nn.ReLU(), nn.Linear(64, out_dim)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))


class GeometryClassifierNet(nn.Module):
    """RGB-D crop ``(B, C, S, S)`` -> the geometry a vision predicate is defined on -> its two
    logits ``(B, 2)``.

    The trunk is ``RGBDNet``'s over the crop plus two coordinate channels (CoordConv: each
    pixel's column and row in the crop, -1..1), so that filters can read *where* an edge lies,
    not only that it is there. The head regresses ``[u, v, h]``: the socket tip relative to the
    screw axis in the tool frame (u, v mm) and its height above the head top (h mm). The class
    logit z is a fixed function of that geometry with learnt sharpness ``k`` (1/mm) and
    thresholds ``tau`` (mm), initialised at the predicate's definition:

    - ``"radius"`` (target_aim): z = k0 (tau0 - r), r = sqrt(u² + v²): the tip within tau0 of
      the axis;
    - ``"box"`` (above_screw): z = softmin(k0 (tau0 - r), k1 (h - tau1), k2 (tau2 - h)): within
      tau0 of the axis and between tau1 and tau2 above the head top.

    ``forward`` returns ``[-z/2, z/2]`` (softmax gives p1 = sigmoid(z)); ``geometry`` returns the
    logits and the regressed ``[u, v, h]``. Pretraining fits the geometry to the twin's oracle
    truth as well as the class (``perception.training``), which is what lets 1-mm boundaries
    be learnt from a few thousand frames; fine-tuning on relabelled predicates trains through
    the same geometry by cross-entropy alone.
    """

    RULES = ("radius", "box")

    def __init__(
        self,
        in_channels: int,
        size: int,
        rule: str,
        tau: tuple[float, ...],
        width: int = 16,
        hidden: int = 64,
    ) -> None:
        super().__init__()
        if size % 16:
            raise ValueError(f"GeometryClassifierNet: size must be a multiple of 16, got {size}")
        if rule not in self.RULES:
            raise ValueError(f"GeometryClassifierNet: rule must be one of {self.RULES}: {rule!r}")
        n_tau = 1 if rule == "radius" else 3
        if len(tau) != n_tau:
            raise ValueError(f"GeometryClassifierNet: rule {rule!r} takes {n_tau} thresholds")
        self.rule = rule
        self.features = _trunk(in_channels + 2, width)  # + the two coordinate channels
        flat = 4 * width * (size // 16) ** 2
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(flat, hidden), nn.ReLU(), nn.Linear(hidden, 3)
        )
        # Sharpness: a logistic 1/k mm wide across each boundary (sub-mm laterally, as the
        # regressed offset's precision; ~1 mm in height).
        k0 = (4.0,) if rule == "radius" else (4.0, 1.0, 1.0)
        self.k = nn.Parameter(torch.tensor(k0, dtype=torch.float32))
        self.tau = nn.Parameter(torch.tensor(tau, dtype=torch.float32))
        self.size = size

    def geometry(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(logits (B, 2), [u, v, h] (B, 3) mm)``."""
        # Built per call (microseconds), not a buffer: the state dict stays the weights alone,
        # and a module built on the meta device (checkpoint loading) needs nothing filled in.
        g = torch.linspace(-1.0, 1.0, self.size, dtype=x.dtype, device=x.device)
        coords = torch.stack(torch.meshgrid(g, g, indexing="ij"))[None]
        x = torch.cat([x, coords.expand(len(x), -1, -1, -1)], dim=1)
        g = self.head(self.features(x))
        # The 1e-4 mm² keeps the gradient of r finite at the axis.
        r = torch.sqrt(g[:, 0] ** 2 + g[:, 1] ** 2 + 1e-4)
        if self.rule == "radius":
            z = self.k[0] * (self.tau[0] - r)
        else:
            h = g[:, 2]
            terms = torch.stack(
                [
                    self.k[0] * (self.tau[0] - r),
                    self.k[1] * (h - self.tau[1]),
                    self.k[2] * (self.tau[2] - h),
                ],
                dim=1,
            )
            z = -torch.logsumexp(-terms, dim=1)
        return torch.stack([-0.5 * z, 0.5 * z], dim=1), g

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.geometry(x)[0]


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
