"""The FAM's FlowNet: flow from (current, sub-goal) height maps (paper, Sec. "Folding action module").

FabricFlowNet's cut-down FlowNetS (REFERENCE.md, "FabricFlowNet"; thomasweng15/FabricFlowNet):
input 2 channels (current, sub-goal) at 200x200; encoder conv1 7x7 s2, conv2-3 5x5 s2, conv4-6 3x3 s2,
each of conv3-6 followed by a 3x3 s1 conv, BatchNorm + LeakyReLU(0.1); widths (8, 16, 32, 64, 128)
with conv5 keeping width[3] and conv6 going to width[4]; a FlowNetS refinement decoder predicting
flow at every scale; only the 50x50 flow is output, bilinearly upsampled x4 to the input size.

Flow convention (shared with the ground-truth flow of the data module): ``flow[:, 0]`` is the
displacement along u (columns), ``flow[:, 1]`` along v (rows), in pixels, stored at the pre-action
pixel ``[v, u]``; a particle at (u, v) before the action is at (u, v) + flow[:, v, u] after it.

The decoder's transposed convolutions fit the encoder's sizes exactly when the image side is
64 m - 56 (72, 136, 200, 264, ...): 200 is the design's observation; 72 keeps tests fast.
Inputs are height maps in metres, divided by ``max_height_m`` inside the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from defnet_core.config import require


@dataclass(frozen=True)
class FlowNetConfig:
    image_size: int = 200
    widths: tuple[int, int, int, int, int] = (8, 16, 32, 64, 128)
    batch_norm: bool = True
    max_height_m: float = 0.05

    def __post_init__(self):
        require(isinstance(self.image_size, int) and self.image_size >= 72 and (self.image_size + 56) % 64 == 0,
                f"image_size must be 64 m - 56 px (72, 136, 200, 264, ...) for the FlowNetS decoder, "
                f"got {self.image_size!r}")
        require(len(self.widths) == 5 and all(isinstance(w, int) and w >= 1 for w in self.widths),
                f"widths must be 5 positive ints, got {self.widths!r}")
        require(isinstance(self.batch_norm, bool), f"batch_norm must be a bool, got {self.batch_norm!r}")
        require(math.isfinite(self.max_height_m) and self.max_height_m > 0,
                f"max_height_m must be a positive finite number of metres, got {self.max_height_m!r}")


def _conv(batch_norm: bool, in_channels: int, out_channels: int, kernel_size: int = 3, stride: int = 1) -> nn.Module:
    pad = (kernel_size - 1) // 2
    if batch_norm:
        return nn.Sequential(nn.Conv2d(in_channels, out_channels, kernel_size, stride, pad, bias=False),
                             nn.BatchNorm2d(out_channels), nn.LeakyReLU(0.1, inplace=True))
    return nn.Sequential(nn.Conv2d(in_channels, out_channels, kernel_size, stride, pad), nn.LeakyReLU(0.1, inplace=True))


def _deconv(in_channels: int, out_channels: int, kernel_size: int = 3) -> nn.Module:
    return nn.Sequential(nn.ConvTranspose2d(in_channels, out_channels, kernel_size, 2, 1), nn.LeakyReLU(0.1, inplace=True))


def _predict_flow(in_channels: int) -> nn.Module:
    return nn.Conv2d(in_channels, 2, 3, 1, 1)


class FlowNet(nn.Module):
    def __init__(self, config: FlowNetConfig | None = None):
        super().__init__()
        self.config = config or FlowNetConfig()
        bn = self.config.batch_norm
        w0, w1, w2, w3, w4 = self.config.widths
        self.conv1 = _conv(bn, 2, w0, 7, 2)
        self.conv2 = _conv(bn, w0, w1, 5, 2)
        self.conv3 = nn.Sequential(_conv(bn, w1, w2, 5, 2), _conv(bn, w2, w2))
        self.conv4 = nn.Sequential(_conv(bn, w2, w3, 3, 2), _conv(bn, w3, w3))
        self.conv5 = nn.Sequential(_conv(bn, w3, w3, 3, 2), _conv(bn, w3, w3))
        self.conv6 = nn.Sequential(_conv(bn, w3, w4, 3, 2), _conv(bn, w4, w4))

        self.deconv5 = _deconv(w4, w3)
        self.deconv4 = _deconv(w3 + w3 + 2, w2)
        self.deconv3 = _deconv(w3 + w2 + 2, w1)
        self.deconv2 = _deconv(w2 + w1 + 2, w0, kernel_size=4)

        self.predict_flow6 = _predict_flow(w4)
        self.predict_flow5 = _predict_flow(w3 + w3 + 2)
        self.predict_flow4 = _predict_flow(w3 + w2 + 2)
        self.predict_flow3 = _predict_flow(w2 + w1 + 2)
        self.predict_flow2 = _predict_flow(w1 + w0 + 2)

        self.upsample_flow6 = nn.ConvTranspose2d(2, 2, 3, 2, 1, bias=False)
        self.upsample_flow5 = nn.ConvTranspose2d(2, 2, 3, 2, 1, bias=False)
        self.upsample_flow4 = nn.ConvTranspose2d(2, 2, 3, 2, 1, bias=False)
        self.upsample_flow3 = nn.ConvTranspose2d(2, 2, 4, 2, 1, bias=False)

        # FabricFlowNet's initialisation: Xavier-uniform weights, uniform [0, 1) biases
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.uniform_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 2, H, W) [current, sub-goal] height maps in metres -> (B, 2, H, W) flow in pixels."""
        s = self.config.image_size
        if x.dim() != 4 or tuple(x.shape[1:]) != (2, s, s):
            raise ValueError(f"FlowNet input must be (B, 2, {s}, {s}), got shape {tuple(x.shape)}")
        x = x / self.config.max_height_m
        out2 = self.conv2(self.conv1(x))
        out3 = self.conv3(out2)
        out4 = self.conv4(out3)
        out5 = self.conv5(out4)
        out6 = self.conv6(out5)

        flow6 = self.predict_flow6(out6)
        concat5 = torch.cat((out5, self.deconv5(out6), self.upsample_flow6(flow6)), 1)
        flow5 = self.predict_flow5(concat5)
        concat4 = torch.cat((out4, self.deconv4(concat5), self.upsample_flow5(flow5)), 1)
        flow4 = self.predict_flow4(concat4)
        concat3 = torch.cat((out3, self.deconv3(concat4), self.upsample_flow4(flow4)), 1)
        flow3 = self.predict_flow3(concat3)
        concat2 = torch.cat((out2, self.deconv2(concat3), self.upsample_flow3(flow3)), 1)
        flow2 = self.predict_flow2(concat2)
        return F.interpolate(flow2, scale_factor=4, mode="bilinear", align_corners=False)


def flip_averaged_flow(flownet: nn.Module, pairs: torch.Tensor) -> torch.Tensor:
    """``flownet(pairs)`` averaged over the image's mirror flips (the group D2: none, u, v, both).

    A towel seen from above folds alike in a mirrored frame, so the flow of a mirrored pair is the
    mirrored flow, its mirrored component negated. The trained FlowNet is not quite so: its place at
    the pick falls shorter for folds going up the image than down (``defnet quality``,
    ``place_reach_by_direction``). Each flipped pair goes through the network, its flow is flipped
    back with the component along the flip negated, and the four are averaged: the result is
    exactly equivariant under the flips, whatever the network learnt. (B, 2, H, W) -> (B, 2, H, W).
    """
    flips = ((), (3,), (2,), (2, 3))  # dims of (B, C, H, W): 3 flips u (columns), 2 flips v (rows)
    batch = len(pairs)
    flows = flownet(torch.cat([torch.flip(pairs, dims) if dims else pairs for dims in flips]))
    total = torch.zeros_like(flows[:batch])
    for i, dims in enumerate(flips):
        flow = flows[i * batch:(i + 1) * batch]
        flow = torch.flip(flow, dims) if dims else flow
        sign = torch.tensor([-1.0 if 3 in dims else 1.0, -1.0 if 2 in dims else 1.0], dtype=flow.dtype,
                            device=flow.device)
        total = total + flow * sign.view(1, 2, 1, 1)
    return total / len(flips)


def flow_folding_down(flownet: nn.Module, pairs: torch.Tensor, going_up: bool) -> torch.Tensor:
    """``flownet(pairs)`` in one pass, through the upside-down pair when the fold goes up the image.

    The trained FlowNet's flow reaches 0.92 of a fold going down the image (v increasing) and
    0.85-0.87 of one going up (BENCHMARKS.md, ``place_reach_by_direction``); a pair turned upside down
    is a fold going down, and its flow, flipped back with the v component negated, is the flow of
    the pair. One pass where flip_averaged_flow takes four, for a fold whose direction is known.
    (B, 2, H, W) -> (B, 2, H, W)."""
    if not going_up:
        return flownet(pairs)
    flow = torch.flip(flownet(torch.flip(pairs, (2,))), (2,))
    return flow * torch.tensor([1.0, -1.0], dtype=flow.dtype, device=flow.device).view(1, 2, 1, 1)


def masked_epe_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
                    motion_weight_px: float = 0.0) -> torch.Tensor:
    """FabricFlowNet's masked end-point error: per image, the L2 norm of (gt - pred * mask) summed
    over pixels and divided by the number of mask pixels; averaged over the batch.

    pred, target: (B, 2, H, W) pixels; mask: (B, H, W) or (B, 1, H, W), 1 at visible particles
    (the ground truth is 0 off the mask, so those pixels add nothing). An image with an empty mask
    has no defined error and is refused. With ``motion_weight_px`` s > 0, each mask pixel's error
    is weighted by 1 + |gt| / s and the sum divided by the weights' (a weighted mean): the grasped
    corner, which moves furthest and sets the place (pick + flow at the pick), is a few of the
    cloth's ~14 000 pixels, and weighed alike the regressed flow there falls short (BENCHMARKS.md).
    """
    if mask.dim() == 3:
        mask = mask.unsqueeze(1)
    if pred.shape != target.shape or pred.dim() != 4 or pred.shape[1] != 2 or mask.shape != (pred.shape[0], 1, *pred.shape[2:]):
        raise ValueError(f"pred {tuple(pred.shape)} and target {tuple(target.shape)} must be (B, 2, H, W) "
                         f"and mask {tuple(mask.shape)} (B, 1, H, W)")
    if not math.isfinite(motion_weight_px) or motion_weight_px < 0:
        raise ValueError(f"motion_weight_px must be finite and >= 0, got {motion_weight_px!r}")
    mask = mask.to(pred.dtype)
    counts = mask.flatten(1).sum(dim=1)
    if (counts == 0).any():
        raise ValueError(f"empty flow mask in batch item(s) {torch.nonzero(counts == 0).flatten().tolist()}")
    per_pixel = torch.linalg.vector_norm(target - pred * mask, dim=1)  # (B, H, W)
    if motion_weight_px == 0:
        return (per_pixel.flatten(1).sum(dim=1) / counts).mean()
    weight = mask[:, 0] * (1 + torch.linalg.vector_norm(target, dim=1) / motion_weight_px)
    return ((weight * per_pixel).flatten(1).sum(dim=1) / weight.flatten(1).sum(dim=1)).mean()
