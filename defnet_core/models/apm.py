"""The Action Proposal Module of the LSR-V2 baseline (REFERENCE.md, "Latent Space Roadmap").

An MLP on concat(z1, z2) -> (pick u, pick v, place u, place v), each pixel coordinate normalised to
[0, 1] by (image_size - 1) so pixel 0 is 0 and the last pixel is 1; a sigmoid keeps predictions in
the image. Trained with MSE against the recorded action of the transition z1 -> z2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from defnet_core.config import require


@dataclass(frozen=True)
class APMConfig:
    latent_dim: int = 16
    hidden: tuple[int, ...] = (256, 256)
    dropout: float = 0.1
    image_size: int = 200

    def __post_init__(self):
        require(isinstance(self.latent_dim, int) and self.latent_dim >= 1,
                f"latent_dim must be a positive int, got {self.latent_dim!r}")
        require(len(self.hidden) >= 1 and all(isinstance(h, int) and h >= 1 for h in self.hidden),
                f"hidden must be one or more positive ints, got {self.hidden!r}")
        require(math.isfinite(self.dropout) and 0 <= self.dropout < 1, f"dropout must be in [0, 1), got {self.dropout!r}")
        require(isinstance(self.image_size, int) and self.image_size >= 2, f"image_size must be an int >= 2, got {self.image_size!r}")


class APM(nn.Module):
    def __init__(self, config: APMConfig | None = None):
        super().__init__()
        self.config = config or APMConfig()
        layers, width = [], 2 * self.config.latent_dim
        for hidden in self.config.hidden:
            layers += [nn.Linear(width, hidden), nn.ReLU(inplace=True), nn.Dropout(self.config.dropout)]
            width = hidden
        layers += [nn.Linear(width, 4), nn.Sigmoid()]
        self.mlp = nn.Sequential(*layers)

    def forward(self, z1: torch.Tensor, z2: torch.Tensor) -> torch.Tensor:
        """(B, D), (B, D) latents -> (B, 4) normalised (pick u, pick v, place u, place v)."""
        d = self.config.latent_dim
        if z1.shape != z2.shape or z1.dim() != 2 or z1.shape[1] != d:
            raise ValueError(f"APM latents must both be (B, {d}), got {tuple(z1.shape)} and {tuple(z2.shape)}")
        return self.mlp(torch.cat([z1, z2], dim=1))

    def predict_pixels(self, z1: torch.Tensor, z2: torch.Tensor) -> torch.Tensor:
        """(B, 2, 2) pixels: [:, 0] the pick (u, v), [:, 1] the place (u, v)."""
        return denormalise_action(self(z1, z2), self.config.image_size)


def normalise_action(pick_place_uv: torch.Tensor, image_size: int) -> torch.Tensor:
    """(B, 2, 2) pixel [pick, place] -> (B, 4) in [0, 1]: the APM's regression target."""
    if pick_place_uv.dim() != 3 or tuple(pick_place_uv.shape[1:]) != (2, 2):
        raise ValueError(f"actions must be (B, 2, 2) [pick, place] pixels, got shape {tuple(pick_place_uv.shape)}")
    return pick_place_uv.reshape(-1, 4).float() / (image_size - 1)


def denormalise_action(normalised: torch.Tensor, image_size: int) -> torch.Tensor:
    return (normalised * (image_size - 1)).reshape(-1, 2, 2)


def apm_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """MSE between normalised predicted and recorded actions."""
    return F.mse_loss(pred, target)
