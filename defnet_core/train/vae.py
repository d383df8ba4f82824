"""Training the FPM's VAE (paper, eq. combine_loss; REFERENCE.md, "Latent Space Roadmap").

Every transition is a pair (I0, I1) with its action flag: action pairs are pushed at least the
adaptive margin d_m apart in latent space, no-action pairs (the same state seen twice) pulled
together (models/vae.py vae_pair_loss). The margin observes every training batch's pair distances and
grows at the end of an epoch while the action and no-action distances overlap (LSR-v2); its state
is saved in the checkpoints (``extra["margin"]``), so a resumed run continues its schedule.

The validation loss that selects the kept checkpoint is the same eq. combine_loss at the margin of
that epoch. The margin only grows while action pairs fail to separate, so a later epoch is charged
more only when its latents still mix action and no-action pairs.
"""

from __future__ import annotations

import torch

from defnet_core.data.datasets import PairDataset
from defnet_core.models.vae import AdaptiveMargin, VAEOutput, vae_pair_loss
from defnet_core.train.config import VAETrainConfig
from defnet_core.train.loop import Part, gather


class VAEPart(Part):
    name = "vae"

    def __init__(self, config: VAETrainConfig):
        super().__init__(config)
        self.margin = AdaptiveMargin(step=config.margin_step, every_epochs=config.margin_every_epochs,
                                     tail_percentile=config.margin_tail_percentile)

    def datasets(self, train, val, model_dir, device):
        size = self.config.model.image_size
        return PairDataset(train, image_size=size), PairDataset(val, image_size=size)

    def batch_loss(self, model, batch, training):
        before, after, flags = batch["obs_before"], batch["obs_after"], batch["action_flag"]
        # one forward pass over both images: their BatchNorm statistics are those of the pairs' states
        both = model(torch.cat([before, after]))
        n = before.shape[0]
        first, second = (VAEOutput(target=both.target[s], recon=both.recon[s], mean=both.mean[s], logvar=both.logvar[s])
                         for s in (slice(None, n), slice(n, None)))
        loss = vae_pair_loss(first, second, flags, self.config.model, self.margin.value)
        if training:
            self.margin.observe(gather(loss.distances, self.processes), gather(flags, self.processes))
        return loss.total, {"recon": loss.recon, "kl": loss.kl, "action": loss.action}

    def end_epoch(self):
        value = self.margin.end_epoch()
        gap = self.margin.last_gap
        return {"margin": value, "margin_gap": float("nan") if gap is None else gap}

    def state(self):
        return {"margin": self.margin.state_dict()}

    def load_state(self, extra):
        self.margin = AdaptiveMargin.from_state_dict(extra["margin"])
