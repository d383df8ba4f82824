"""The FPM's ResNet VAE and its loss (paper, Sec. "Folding planning module", eq. combine_loss).

The VAE maps a height map to a latent the Latent Space Roadmap is built on (lsr.py), and decodes
roadmap nodes back to sub-goal height maps for the FAM. The architecture is a small residual
encoder/decoder in the spirit of LSR-v2's TinyResNet (REFERENCE.md, "Latent Space Roadmap"):

    input height map (any size, metres) -> resized to ``image_size`` (64 px default, 128 allowed),
    divided by ``max_height_m`` and clipped to [0, 1]
    encoder: 3x3 stride-2 stem to ``widths[0]``, then one stride-2 residual block per further width
             -> flatten -> Linear(fc_dim) -> ReLU -> Linear(latent_dim) twice (mean, log variance)
    decoder: Linear -> reshape to the bottleneck -> one x2 residual up-block per width, reversed
             -> 3x3 conv to one channel -> sigmoid (the normalised height map)

With the default widths (16, 32, 64, 128) the bottleneck is 4x4 at 64 px and 8x8 at 128 px; the
widths stay small at high resolution, where convolutions cost most (encode + decode ~5 ms on one
CPU thread at 64 px).

Loss (eq. combine_loss): L = 1/2 (L_vae(I1) + L_vae(I2)) + alpha * L_action(I1, I2), with
L_vae = reconstruction + beta * KL and the action term of LSR-v2 (REFERENCE.md):
L_action = mean((1 - a) d + a max(0, d_m - d)), d = L1 distance of the two latent means,
a = 1 for action pairs. The margin d_m is LSR-v2's adaptive margin, :class:`AdaptiveMargin`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from defnet_core.config import require


@dataclass(frozen=True)
class VAEConfig:
    image_size: int = 64
    latent_dim: int = 16
    widths: tuple[int, ...] = (16, 32, 64, 128)
    fc_dim: int = 256
    max_height_m: float = 0.05  # heights are divided by this (cloth is 0-0.03 m; folds stack layers)
    beta: float = 1.0  # KL weight
    alpha: float = 100.0  # action-term weight (DeFNet's gamma = 100, REFERENCE.md)

    def __post_init__(self):
        require(isinstance(self.image_size, int) and self.image_size in (32, 64, 128, 256),
                f"image_size must be one of 32, 64, 128, 256 px, got {self.image_size!r}")
        require(isinstance(self.latent_dim, int) and 1 <= self.latent_dim <= 1024,
                f"latent_dim must be an int in [1, 1024], got {self.latent_dim!r}")
        require(len(self.widths) >= 1 and all(isinstance(w, int) and w >= 1 for w in self.widths),
                f"widths must be one or more positive ints, got {self.widths!r}")
        require(self.image_size // 2 ** len(self.widths) >= 2,
                f"widths {self.widths!r}: {len(self.widths)} stride-2 stages leave less than 2 px of "
                f"a {self.image_size} px image; use fewer stages")
        require(isinstance(self.fc_dim, int) and self.fc_dim >= 1, f"fc_dim must be a positive int, got {self.fc_dim!r}")
        require(math.isfinite(self.max_height_m) and self.max_height_m > 0,
                f"max_height_m must be a positive finite number of metres, got {self.max_height_m!r}")
        require(math.isfinite(self.beta) and self.beta >= 0, f"beta must be finite and >= 0, got {self.beta!r}")
        require(math.isfinite(self.alpha) and self.alpha >= 0, f"alpha must be finite and >= 0, got {self.alpha!r}")

    @property
    def bottleneck_size(self) -> int:
        return self.image_size // 2 ** len(self.widths)


class _DownBlock(nn.Module):
    """Pre-activation residual block halving the resolution (BN-ReLU-conv s2, BN-ReLU-conv)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.BatchNorm2d(in_channels), nn.ReLU(),
            nn.Conv2d(in_channels, out_channels, 3, stride=2, padding=1),
            nn.BatchNorm2d(out_channels), nn.ReLU(),
            nn.Conv2d(out_channels, out_channels, 3, padding=1),
        )
        self.skip = nn.Conv2d(in_channels, out_channels, 1, stride=2)

    def forward(self, x):
        return self.body(x) + self.skip(x)


class _UpBlock(nn.Module):
    """Pre-activation residual block doubling the resolution (nearest x2 then convs: no checkerboard)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.BatchNorm2d(in_channels), nn.ReLU(),
            nn.Upsample(scale_factor=2, mode="nearest"),
            nn.Conv2d(in_channels, out_channels, 3, padding=1),
            nn.BatchNorm2d(out_channels), nn.ReLU(),
            nn.Conv2d(out_channels, out_channels, 3, padding=1),
        )
        self.skip = nn.Sequential(nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv2d(in_channels, out_channels, 1))

    def forward(self, x):
        return self.body(x) + self.skip(x)


@dataclass
class VAEOutput:
    target: torch.Tensor  # (B, 1, s, s) the normalised input the reconstruction is compared with
    recon: torch.Tensor  # (B, 1, s, s) in [0, 1]
    mean: torch.Tensor  # (B, latent_dim)
    logvar: torch.Tensor  # (B, latent_dim)


class ResNetVAE(nn.Module):
    def __init__(self, config: VAEConfig | None = None):
        super().__init__()
        self.config = config or VAEConfig()
        c = self.config
        side = c.bottleneck_size
        down = [nn.Conv2d(1, c.widths[0], 3, stride=2, padding=1)]
        down += [_DownBlock(a, b) for a, b in zip(c.widths[:-1], c.widths[1:])]
        self.encoder = nn.Sequential(
            *down, nn.BatchNorm2d(c.widths[-1]), nn.ReLU(), nn.Flatten(),
            nn.Linear(c.widths[-1] * side * side, c.fc_dim), nn.ReLU(),
        )
        self.to_mean = nn.Linear(c.fc_dim, c.latent_dim)
        self.to_logvar = nn.Linear(c.fc_dim, c.latent_dim)

        reversed_widths = c.widths[::-1]
        self.from_latent = nn.Linear(c.latent_dim, reversed_widths[0] * side * side)
        up = [_UpBlock(a, b) for a, b in zip(reversed_widths[:-1], reversed_widths[1:])]
        up.append(_UpBlock(reversed_widths[-1], reversed_widths[-1]))  # mirrors the stem's stride 2
        self.decoder = nn.Sequential(
            *up, nn.BatchNorm2d(reversed_widths[-1]), nn.ReLU(),
            nn.Conv2d(reversed_widths[-1], 1, 3, padding=1), nn.Sigmoid(),
        )

    def preprocess(self, height_maps: torch.Tensor) -> torch.Tensor:
        """(B, H, W) or (B, 1, H, W) height maps in metres -> (B, 1, s, s) normalised to [0, 1]."""
        if height_maps.dim() == 3:
            height_maps = height_maps.unsqueeze(1)
        if height_maps.dim() != 4 or height_maps.shape[1] != 1:
            raise ValueError(f"height maps must be (B, H, W) or (B, 1, H, W), got shape {tuple(height_maps.shape)}")
        if not torch.isfinite(height_maps).all():
            raise ValueError("height maps contain NaN or infinite values")
        s = self.config.image_size
        x = height_maps.float()
        if x.shape[-2:] != (s, s):
            x = F.interpolate(x, size=(s, s), mode="bilinear", align_corners=False, antialias=True)
        return (x / self.config.max_height_m).clamp(0.0, 1.0)

    def encode(self, height_maps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Height maps in metres -> (mean, log variance) of q(z | I)."""
        features = self.encoder(self.preprocess(height_maps))
        return self.to_mean(features), self.to_logvar(features)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent_dim) -> (B, 1, s, s) normalised height maps in [0, 1]."""
        if z.dim() != 2 or z.shape[1] != self.config.latent_dim:
            raise ValueError(f"latents must be (B, {self.config.latent_dim}), got shape {tuple(z.shape)}")
        side = self.config.bottleneck_size
        x = self.from_latent(z).view(z.shape[0], self.config.widths[-1], side, side)
        return self.decoder(x)

    def decode_to_height_maps(self, z: torch.Tensor, size: int) -> torch.Tensor:
        """Latents -> (B, size, size) height maps in metres (the sub-goal images the FAM takes)."""
        x = self.decode(z)
        if size != self.config.image_size:
            x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False)
        return x[:, 0] * self.config.max_height_m

    def round_trip(self, height_maps: torch.Tensor) -> torch.Tensor:
        """(B, S, S) height maps -> their reconstructions at the same size (encoder mean, decoded):
        what a decoded sub-goal of those states looks like to the FAM."""
        return self.decode_to_height_maps(self.encode(height_maps)[0], height_maps.shape[-1])

    def forward(self, height_maps: torch.Tensor) -> VAEOutput:
        target = self.preprocess(height_maps)
        features = self.encoder(target)
        mean, logvar = self.to_mean(features), self.to_logvar(features)
        z = mean + torch.randn_like(mean) * torch.exp(0.5 * logvar) if self.training else mean
        return VAEOutput(target=target, recon=self.decode(z), mean=mean, logvar=logvar)


# --- loss ----------------------------------------------------------------------------------------

def reconstruction_loss(recon: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Gaussian negative log-likelihood with unit variance, up to a constant, as in LSR-v2:
    0.5 * sum of squared errors over the pixels of an image, averaged over the batch."""
    return 0.5 * ((recon - target) ** 2).flatten(1).sum(dim=1).mean()


def kl_divergence(mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(q(z | I) || N(0, I)) summed over latent dimensions, averaged over the batch."""
    return (-0.5 * (1 + logvar - mean ** 2 - logvar.exp()).sum(dim=1)).mean()


def latent_distances(mean1: torch.Tensor, mean2: torch.Tensor) -> torch.Tensor:
    """d of the action term: L1 distance between the two latent means, one per pair (REFERENCE.md)."""
    return (mean1 - mean2).abs().sum(dim=1)


def action_loss(distances: torch.Tensor, action_flags: torch.Tensor, margin: float) -> torch.Tensor:
    """LSR-v2's action term mean((1 - a) d + a max(0, d_m - d)): no-action pairs are pulled together,
    action pairs pushed at least the margin d_m apart."""
    a = action_flags.to(distances.dtype)
    return ((1 - a) * distances + a * torch.clamp(margin - distances, min=0.0)).mean()


@dataclass
class VAELoss:
    total: torch.Tensor
    recon: torch.Tensor
    kl: torch.Tensor
    action: torch.Tensor
    distances: torch.Tensor  # (B,) d of every pair, detached: what AdaptiveMargin.observe takes


def vae_pair_loss(out1: VAEOutput, out2: VAEOutput, action_flags: torch.Tensor, config: VAEConfig,
                  margin: float) -> VAELoss:
    """Eq. combine_loss: 1/2 (L_vae(I1) + L_vae(I2)) + alpha * L_action(I1, I2)."""
    recon = 0.5 * (reconstruction_loss(out1.recon, out1.target) + reconstruction_loss(out2.recon, out2.target))
    kl = 0.5 * (kl_divergence(out1.mean, out1.logvar) + kl_divergence(out2.mean, out2.logvar))
    distances = latent_distances(out1.mean, out2.mean)
    action = action_loss(distances, action_flags, margin)
    total = recon + config.beta * kl + config.alpha * action
    return VAELoss(total=total, recon=recon, kl=kl, action=action, distances=distances.detach())


# --- LSR-v2's adaptive margin --------------------------------------------------------------------

@dataclass
class AdaptiveMargin:
    """The action term's margin d_m, grown during training until action pairs separate (LSR-v2).

    It starts at ``value`` (0) and, at the end of every ``every_epochs``-th epoch (counted by this
    object, so a resumed run continues the schedule from its saved state), grows by ``step`` while
    the gap is <= 0. The gap is the lowest action distance minus the highest no-action distance,
    each taken robustly on a tail: the median of the action distances at or below their
    ``tail_percentile``-th percentile minus the median of the no-action distances at or above their
    (100 - ``tail_percentile``)-th percentile (lsr-v2-code, update_min_dist_samples).
    An epoch that saw no action pairs or no no-action pairs has no gap and never grows the margin.
    """

    value: float = 0.0
    step: float = 0.1
    every_epochs: int = 5
    tail_percentile: float = 5.0
    epochs_seen: int = 0
    last_gap: float | None = None

    def __post_init__(self):
        require(math.isfinite(self.value) and self.value >= 0, f"margin value must be finite and >= 0, got {self.value!r}")
        require(math.isfinite(self.step) and self.step > 0, f"margin step must be finite and > 0, got {self.step!r}")
        require(isinstance(self.every_epochs, int) and self.every_epochs >= 1,
                f"every_epochs must be a positive int, got {self.every_epochs!r}")
        require(0 <= self.tail_percentile <= 50, f"tail_percentile must be in [0, 50], got {self.tail_percentile!r}")
        self._action: list[np.ndarray] = []
        self._no_action: list[np.ndarray] = []

    def observe(self, distances: torch.Tensor, action_flags: torch.Tensor) -> None:
        """Record one batch's pair distances (VAELoss.distances) and action flags."""
        d = distances.detach().cpu().numpy().astype(np.float64)
        a = action_flags.detach().cpu().numpy().astype(bool)
        if d.shape != a.shape:
            raise ValueError(f"distances {d.shape} and action_flags {a.shape} must have the same shape")
        self._action.append(d[a])
        self._no_action.append(d[~a])

    def gap(self) -> float | None:
        """The gap over the distances observed so far this epoch; None when one kind is missing."""
        action = np.concatenate(self._action) if self._action else np.empty(0)
        no_action = np.concatenate(self._no_action) if self._no_action else np.empty(0)
        if action.size == 0 or no_action.size == 0:
            return None
        low_action = np.median(action[action <= np.percentile(action, self.tail_percentile)])
        high_no_action = np.median(no_action[no_action >= np.percentile(no_action, 100 - self.tail_percentile)])
        return float(low_action - high_no_action)

    def end_epoch(self) -> float:
        """Close the epoch: grow the margin if it is an update epoch and the gap is <= 0; the new value."""
        self.epochs_seen += 1
        self.last_gap = self.gap()
        if self.epochs_seen % self.every_epochs == 0 and self.last_gap is not None and self.last_gap <= 0:
            self.value += self.step
        self._action, self._no_action = [], []
        return self.value

    def state_dict(self) -> dict:
        return {"value": self.value, "step": self.step, "every_epochs": self.every_epochs,
                "tail_percentile": self.tail_percentile, "epochs_seen": self.epochs_seen, "last_gap": self.last_gap}

    @classmethod
    def from_state_dict(cls, state: dict) -> "AdaptiveMargin":
        return cls(**state)
