"""The FAM's PickNet: flow -> pick heatmap; place = pick + flow at pick (paper, Sec. "Folding action module").

FabricFlowNet's single-arm pick network (REFERENCE.md, "FabricFlowNet"): a conv trunk (5x5 convs,
strides 2, 2, 2, 1, ReLU, no padding), a head (3x3 conv, ReLU, x2 bilinear upsample, 3x3 conv) and a
bilinear resize to a ``grid_size`` x ``grid_size`` logit map (20x20 by default: one cell = 10 px of a
200 px image). We keep the coarse grid rather than a full-resolution map: the target is smooth at
that scale and the net stays small (~100 k parameters) and fast. Trained with BCE-with-logits
against a Gaussian (sigma 2 cells) centred on the cell of the true pick. The pick is read back with
sub-cell precision, as heatmap keypoint detectors do (a local soft-argmax): the centroid of the
probabilities within ``peak_window_cells`` of the argmax cell, then snapped to the nearest cloth
pixel. ``peak_window_cells: 0`` reads the argmax cell's centre alone; on the default model's
held-out picks the centroid over +-2 cells (one target sigma) brought the share within 10 px from
79.1 % to 84.5 % with the same weights (BENCHMARKS.md).

The flow input is in pixels (flownet.py's convention) and divided by ``flow_scale_px`` so the
trunk sees values of order one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from defnet_core.config import require


def _trunk_output_size(image_size: int) -> int:
    """Side of the head's output before the resize to the grid (valid 5x5 / 3x3 convs)."""
    side = image_size
    for stride in (2, 2, 2, 1):
        side = (side - 5) // stride + 1
    return 2 * (side - 2) - 2  # head: 3x3 conv, x2 upsample, 3x3 conv


@dataclass(frozen=True)
class PickNetConfig:
    image_size: int = 200
    grid_size: int = 20
    channels: int = 32
    target_sigma_cells: float = 2.0
    flow_scale_px: float = 20.0
    peak_window_cells: int = 2  # the pick is the probability centroid within this many cells of the peak

    def __post_init__(self):
        require(isinstance(self.image_size, int) and self.image_size >= 16,
                f"image_size must be an int >= 16, got {self.image_size!r}")
        require(_trunk_output_size(self.image_size) >= 1,
                f"image_size {self.image_size} px is too small for PickNet's valid convolutions (needs >= 85)")
        require(isinstance(self.grid_size, int) and self.grid_size >= 2 and self.image_size % self.grid_size == 0,
                f"grid_size must be an int >= 2 dividing image_size {self.image_size}, got {self.grid_size!r}")
        require(isinstance(self.channels, int) and self.channels >= 1, f"channels must be a positive int, got {self.channels!r}")
        require(math.isfinite(self.target_sigma_cells) and self.target_sigma_cells > 0,
                f"target_sigma_cells must be finite and > 0, got {self.target_sigma_cells!r}")
        require(math.isfinite(self.flow_scale_px) and self.flow_scale_px > 0,
                f"flow_scale_px must be finite and > 0, got {self.flow_scale_px!r}")
        require(isinstance(self.peak_window_cells, int) and 0 <= self.peak_window_cells < self.grid_size,
                f"peak_window_cells must be an int in [0, grid_size {self.grid_size}), got {self.peak_window_cells!r}")

    @property
    def cell_px(self) -> int:
        return self.image_size // self.grid_size


class PickNet(nn.Module):
    def __init__(self, config: PickNetConfig | None = None):
        super().__init__()
        self.config = config or PickNetConfig()
        c = self.config.channels
        self.trunk = nn.Sequential(
            nn.Conv2d(2, c, 5, 2), nn.ReLU(inplace=True),
            nn.Conv2d(c, c, 5, 2), nn.ReLU(inplace=True),
            nn.Conv2d(c, c, 5, 2), nn.ReLU(inplace=True),
            nn.Conv2d(c, c, 5, 1), nn.ReLU(inplace=True),
        )
        self.head = nn.Sequential(
            nn.Conv2d(c, c, 3, 1), nn.ReLU(inplace=True),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
            nn.Conv2d(c, 1, 3, 1),
        )

    def forward(self, flow: torch.Tensor) -> torch.Tensor:
        """(B, 2, H, W) flow in pixels -> (B, 1, G, G) pick logits (row = v cell, column = u cell)."""
        s = self.config.image_size
        if flow.dim() != 4 or tuple(flow.shape[1:]) != (2, s, s):
            raise ValueError(f"PickNet input must be (B, 2, {s}, {s}) flow, got shape {tuple(flow.shape)}")
        out = self.head(self.trunk(flow / self.config.flow_scale_px))
        g = self.config.grid_size
        return F.interpolate(out, size=(g, g), mode="bilinear", align_corners=False)


def pick_heatmap_target(pick_uv: torch.Tensor, config: PickNetConfig) -> torch.Tensor:
    """(B, 2) pick pixels (u, v) -> (B, 1, G, G) Gaussian targets, peak 1 at the pick's cell
    (cell = pixel // cell_px, as FabricFlowNet's ``pick_uv // 10``), sigma ``target_sigma_cells``."""
    if pick_uv.dim() != 2 or pick_uv.shape[1] != 2:
        raise ValueError(f"pick_uv must be (B, 2), got shape {tuple(pick_uv.shape)}")
    g = config.grid_size
    cells = torch.clamp(torch.div(pick_uv.float(), config.cell_px, rounding_mode="floor"), 0, g - 1)
    grid = torch.arange(g, dtype=torch.float32, device=pick_uv.device)
    du = (grid[None, :] - cells[:, 0:1]) ** 2  # (B, G) along columns
    dv = (grid[None, :] - cells[:, 1:2]) ** 2  # (B, G) along rows
    sq = dv[:, :, None] + du[:, None, :]
    return torch.exp(-sq / (2 * config.target_sigma_cells ** 2)).unsqueeze(1)


def pick_loss(logits: torch.Tensor, pick_uv: torch.Tensor, config: PickNetConfig) -> torch.Tensor:
    """BCE with logits against the Gaussian target (paper: L_pick = BCE(H, H_hat))."""
    return F.binary_cross_entropy_with_logits(logits, pick_heatmap_target(pick_uv, config))


def pick_from_logits(logits: torch.Tensor, config: PickNetConfig) -> torch.Tensor:
    """(B, 1, G, G) or (B, G, G) logits -> (B, 2) pick pixels (u, v): the centroid of the cell
    probabilities within ``config.peak_window_cells`` cells of the argmax cell (its centre when 0)."""
    g, w = config.grid_size, config.peak_window_cells
    logits = logits.reshape(logits.shape[0], g, g).float()
    index = logits.reshape(len(logits), -1).argmax(dim=1)
    row, col = index // g, index % g
    # weights sigmoid(l) / sigmoid(peak), from log-sigmoids: the peak weighs 1, nothing underflows to 0/0;
    # cells beyond the border are zero padding and weigh nothing
    log_p = F.pad(F.logsigmoid(logits), (w, w, w, w), value=-math.inf)
    offsets = torch.arange(2 * w + 1, device=logits.device)
    rows, cols = row[:, None, None] + offsets[None, :, None], col[:, None, None] + offsets[None, None, :]
    window = log_p[torch.arange(len(logits), device=logits.device)[:, None, None], rows, cols]
    weights = torch.exp(window - window.amax(dim=(1, 2), keepdim=True))
    total = weights.sum(dim=(1, 2))
    cell_v = (weights * (rows - w)).sum(dim=(1, 2)) / total
    cell_u = (weights * (cols - w)).sum(dim=(1, 2)) / total
    # pixel centres are at integers, so cell c spans [c * cell_px - 0.5, (c + 1) * cell_px - 0.5]
    return (torch.stack([cell_u, cell_v], dim=1) + 0.5) * config.cell_px - 0.5


@dataclass(frozen=True)
class PickPlace:
    pick_uv: np.ndarray  # (2,) int pixel (u, v) on the cloth
    place_uv: np.ndarray  # (2,) float pixel (u, v), inside the image
    length_px: float
    too_short: bool  # shorter than min_action_px: FabricFlowNet drops such actions; IIM stops on it


def pick_and_place_from_flow(flow, logits, cloth_mask, min_action_px: float, config: PickNetConfig | None = None,
                             place_radius_px: float = 0.0, place_gain: float = 1.0) -> PickPlace:
    """One action from a flow field and PickNet's logits (FabricFlowNet's get_action, single arm).

    flow: (2, H, W) pixels; logits: (G, G) or (1, G, G); cloth_mask: (H, W) bool. Pick = the heatmap's
    peak (pick_from_logits), snapped to the nearest cloth pixel; place = pick + place_gain *
    flow_at_pick(flow, pick, place_radius_px), clipped to the image. numpy arrays or tensors.
    PickNet learns on ground-truth flow, which is zero off the cloth: mask FlowNet's dense prediction
    with the current cloth mask before both PickNet and this function, as FabricFlowNet does.
    """
    config = config or PickNetConfig(image_size=int(np.shape(flow)[-1]), grid_size=int(np.shape(logits)[-1]))
    flow = _as_numpy(flow, np.float64)
    mask = _as_numpy(cloth_mask, bool)
    logits_t = torch.as_tensor(_as_numpy(logits, np.float32))
    h, w = config.image_size, config.image_size
    g = config.grid_size
    if flow.shape != (2, h, w) or mask.shape != (h, w) or tuple(logits_t.shape[-2:]) != (g, g) or logits_t.numel() != g * g:
        raise ValueError(f"flow {flow.shape} must be (2, H, W), cloth_mask {mask.shape} (H, W) with H = W = "
                         f"{config.image_size}, and logits {tuple(logits_t.shape)} ({g}, {g})")
    if not np.isfinite(flow).all():
        raise ValueError("flow contains NaN or infinite values")
    if not math.isfinite(min_action_px) or min_action_px < 0:
        raise ValueError(f"min_action_px must be finite and >= 0, got {min_action_px!r}")
    if not math.isfinite(place_radius_px) or place_radius_px < 0:
        raise ValueError(f"place_radius_px must be finite and >= 0, got {place_radius_px!r}")
    if not math.isfinite(place_gain) or place_gain <= 0:
        raise ValueError(f"place_gain must be finite and > 0, got {place_gain!r}")
    cloth = np.argwhere(mask)  # (N, 2) rows of (v, u)
    if cloth.size == 0:
        raise ValueError("cloth_mask is empty: no cloth pixel to pick")

    pick_guess = pick_from_logits(logits_t.reshape(1, 1, g, g), config)[0].numpy()
    v, u = cloth[np.argmin(((cloth - pick_guess[::-1]) ** 2).sum(axis=1))]
    pick = np.array([u, v])

    if not np.any(flow):
        return PickPlace(pick_uv=pick, place_uv=pick.astype(np.float64), length_px=0.0, too_short=True)
    place = place_from_flow(flow, pick, place_radius_px, place_gain)
    length = float(np.linalg.norm(place - pick))
    return PickPlace(pick_uv=pick, place_uv=place, length_px=length, too_short=length < min_action_px)


def place_from_flow(flow: np.ndarray, pick_uv, radius_px: float = 0.0, gain: float = 1.0) -> np.ndarray:
    """The FAM's place (u, v) for a pick: pick + gain x flow_at_pick, clipped to the image. flow: (2, H, W)."""
    return np.clip(np.asarray(pick_uv, dtype=np.float64) + gain * flow_at_pick(flow, pick_uv, radius_px), 0,
                   flow.shape[-1] - 1)


def flow_at_pick(flow: np.ndarray, pick_uv, radius_px: float = 0.0) -> np.ndarray:
    """The flow vector (2,) the FAM's place is read from, place = pick + it: the flow at the pixel
    nearest to ``pick_uv`` (u, v) whose vector is non-zero (FabricFlowNet's), or with ``radius_px``
    > 0 the largest flow within that distance of the pick, if one there is non-zero. The regressed
    flow is smoothed around the grasped corner, which moves furthest: read at the pick alone it falls
    short of long folds (BENCHMARKS.md, ``place_reach``). Zeros where no pixel moves. flow: (2, H, W)."""
    moving = np.argwhere(np.any(flow != 0, axis=0))  # (N, 2) rows of (v, u)
    if moving.size == 0:
        return np.zeros(2)
    distance2 = ((moving - [pick_uv[1], pick_uv[0]]) ** 2).sum(axis=1)
    near = moving[distance2 <= radius_px ** 2]
    fv, fu = (near[np.argmax((flow[:, near[:, 0], near[:, 1]] ** 2).sum(axis=0))] if len(near)
              else moving[np.argmin(distance2)])
    return flow[:, fv, fu]


def _as_numpy(x, dtype) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)
