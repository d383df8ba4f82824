"""Training the FAM's PickNet (REFERENCE.md, "FabricFlowNet"): the ground-truth flow of an action
pair in, a pick heatmap out, BCE with logits against a Gaussian at the recorded pick. The recorded
figure ``pick_error_px`` is the distance from the argmax cell's centre to the true pick."""

from __future__ import annotations

import torch

from defnet_core.data.datasets import PickDataset
from defnet_core.models.picknet import pick_from_logits, pick_loss
from defnet_core.train.config import PickNetTrainConfig
from defnet_core.train.flownet import check_image_size
from defnet_core.train.loop import Part


class PickNetPart(Part):
    name = "picknet"
    config: PickNetTrainConfig

    def datasets(self, train, val, model_dir, device):
        check_image_size(self.name, self.config.model.image_size, train.workspace.image_size_px)
        return (PickDataset(train, augment_config=self.config.augment, seed=self.config.seed),
                PickDataset(val, augment_config=None))

    def batch_loss(self, model, batch, training):
        logits = model(batch["flow"])
        error = torch.linalg.vector_norm(pick_from_logits(logits.detach(), self.config.model) - batch["pick"], dim=1)
        return pick_loss(logits, batch["pick"], self.config.model), {"pick_error_px": error.mean()}
