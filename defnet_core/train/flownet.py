"""Training the FAM's FlowNet (REFERENCE.md, "FabricFlowNet"): action pairs only, input (current,
sub-goal) = (observation before, observation after), target the ground-truth flow, masked end-point
error, rotation / shift augmentation of images and flow together (training split only)."""

from __future__ import annotations

from defnet_core.data.datasets import FlowDataset
from defnet_core.models.flownet import masked_epe_loss
from defnet_core.train.config import FlowNetTrainConfig
from defnet_core.train.loop import Part
from defnet_core.train.model_dir import TrainingError


def check_image_size(part: str, model_size: int, data_size: int) -> None:
    """The FAM's models see the data's height maps at full resolution: their sizes must agree."""
    if model_size != data_size:
        raise TrainingError(f"{part}: model.image_size {model_size} px, but the data's height maps are "
                            f"{data_size} px; set {part}.model.image_size: {data_size}")


class FlowNetPart(Part):
    name = "flownet"
    config: FlowNetTrainConfig

    def datasets(self, train, val, model_dir, device):
        check_image_size(self.name, self.config.model.image_size, train.workspace.image_size_px)
        return (FlowDataset(train, augment_config=self.config.augment, seed=self.config.seed),
                FlowDataset(val, augment_config=None))

    def batch_loss(self, model, batch, training):
        return masked_epe_loss(model(batch["input"]), batch["flow"], batch["mask"]), {}
