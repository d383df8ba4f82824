"""Observations through the frozen VAE encoder: the mean latents the roadmap and the APM are built on."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from defnet_core.lsr import Roadmap
from defnet_core.models.checkpoint import load_model
from defnet_core.models.vae import ResNetVAE
from defnet_core.train.model_dir import part_path


def load_vae(model_dir, device: torch.device | str = "cpu") -> ResNetVAE:
    """``<model_dir>/vae.pt`` in eval mode (CheckpointError naming the file when missing or bad)."""
    vae, _ = load_model(part_path(model_dir, "vae"), "vae")
    return vae.to(device)


@torch.no_grad()
def decoded_nearest_nodes(vae: ResNetVAE, roadmap: Roadmap, height_maps: torch.Tensor) -> torch.Tensor:
    """(B, S, S) height maps -> the decoded mean of the roadmap node nearest each one's latent
    (Roadmap.nearest_node), at the same size: what the policy hands the FAM as an intermediate sub-goal."""
    nodes = [roadmap.nearest_node(z) for z in vae.encode(height_maps)[0].double().cpu().numpy()]
    z = torch.as_tensor(roadmap.node_latents[nodes], dtype=torch.float32, device=height_maps.device)
    return vae.decode_to_height_maps(z, height_maps.shape[-1])


def vae_fingerprint(model_dir) -> str:
    """Identity of the VAE a part was built on: a hash of vae.pt's bytes."""
    return "vae-sha256:" + hashlib.sha256(Path(part_path(model_dir, "vae")).read_bytes()).hexdigest()[:16]


@torch.no_grad()
def encode_pairs(vae: ResNetVAE, dataset: Dataset, batch_size: int, device: torch.device | str = "cpu") -> dict:
    """Mean latents of every sample's ``obs_before`` and ``obs_after`` (as ``z_before``, ``z_after``,
    (N, D) float64) and the samples' other fields, concatenated as numpy arrays."""
    vae.eval()
    columns: dict[str, list[np.ndarray]] = {}
    for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False):
        for name in ("before", "after"):
            mean, _ = vae.encode(batch.pop(f"obs_{name}").to(device))
            columns.setdefault(f"z_{name}", []).append(mean.double().cpu().numpy())
        for name, value in batch.items():
            columns.setdefault(name, []).append(value.numpy())
    return {name: np.concatenate(parts) for name, parts in columns.items()}
