"""Training the LSR-V2 baseline's APM (REFERENCE.md, "Latent Space Roadmap"): an MLP from the latents
of an action pair's two states to its pick and place.

The APM is trained on latents of the trained VAE, not on images: the VAE is frozen, so each action
pair is encoded once (mean latents, eval mode) before the first epoch and the MLP's epochs cost
almost nothing. This is what the baseline does at run time too: it sees the roadmap's latents.
The checkpoint's fingerprint names the VAE as well as the data, so a retrained VAE refuses --resume.
"""

from __future__ import annotations

import torch
from torch.utils.data import Dataset

from defnet_core.data.datasets import ApmDataset
from defnet_core.models.apm import apm_loss, normalise_action
from defnet_core.train.config import APMTrainConfig
from defnet_core.train.encode import encode_pairs, load_vae, vae_fingerprint
from defnet_core.train.loop import Part
from defnet_core.train.model_dir import TrainingError


class LatentActions(Dataset):
    """(z1, z2, normalised action) triples held in memory."""

    def __init__(self, z_before: torch.Tensor, z_after: torch.Tensor, target: torch.Tensor):
        self.z_before, self.z_after, self.target = z_before, z_after, target

    def __len__(self) -> int:
        return len(self.target)

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        return {"z_before": self.z_before[item], "z_after": self.z_after[item], "target": self.target[item]}


class APMPart(Part):
    name = "apm"
    config: APMTrainConfig

    def datasets(self, train, val, model_dir, device):
        vae = load_vae(model_dir, device)
        model_config, data_size = self.config.model, train.workspace.image_size_px
        if model_config.latent_dim != vae.config.latent_dim:
            raise TrainingError(f"apm: model.latent_dim {model_config.latent_dim}, but the VAE of {model_dir} has "
                                f"latent_dim {vae.config.latent_dim}; set apm.model.latent_dim: {vae.config.latent_dim}")
        if model_config.image_size != data_size:
            raise TrainingError(f"apm: model.image_size {model_config.image_size} px, but the data's actions are in "
                                f"{data_size} px images; set apm.model.image_size: {data_size}")
        return tuple(self._latents(vae, index, device) for index in (train, val))

    def _latents(self, vae, index, device) -> LatentActions:
        encoded = encode_pairs(vae, ApmDataset(index, image_size=vae.config.image_size), self.config.batch_size, device)
        target = normalise_action(torch.from_numpy(encoded["action_px"]).reshape(-1, 2, 2), self.config.model.image_size)
        return LatentActions(torch.from_numpy(encoded["z_before"]).float(), torch.from_numpy(encoded["z_after"]).float(),
                             target)

    def fingerprint(self, data, model_dir):
        return f"{data}+{vae_fingerprint(model_dir)}"

    def batch_loss(self, model, batch, training):
        pred = model(batch["z_before"], batch["z_after"])
        # the mean pick and place error in pixels, for the curves
        scale = self.config.model.image_size - 1
        error = torch.linalg.vector_norm((pred - batch["target"]).detach().reshape(-1, 2, 2) * scale, dim=2)
        return apm_loss(pred, batch["target"]), {"pick_error_px": error[:, 0].mean(), "place_error_px": error[:, 1].mean()}
