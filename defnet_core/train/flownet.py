"""Training the FAM's FlowNet (REFERENCE.md, "FabricFlowNet"): action pairs only, input (current,
sub-goal) = (observation before, observation after), target the ground-truth flow, masked end-point
error, rotation / shift augmentation of images and flow together (training split only).

Decoded goals: in the policy every sub-goal but the last is a roadmap node decoded by the VAE
(policy.py), a smoothed 64 px image, never an observation. FlowNet trained on observed goals alone
misreads them: on the first default model's held-out pairs its end-point error went from 2.85 px
with the observed goal to 4.44 px with the goal's VAE reconstruction, and the place at the recorded
pick from 13.7 to 24.6 px off (38 px for folds longer than 100 px), so DeFNet's intermediate folds
fell short (RESULTS.md). With ``decoded_goal_probability`` p, each training goal is replaced by
its VAE reconstruction (encoder mean, decoded at the observation's size) with probability p, after
the geometric augmentation, so FlowNet learns both kinds of goal; the validation split replaces every
second goal, so the selected checkpoint is the one best at both. The VAE is the model folder's, so
FlowNet is trained after it, and its checkpoint names that VAE (fingerprint).

``decoded_goal: node`` replaces the goal with the decoded mean of its nearest roadmap node instead
(nearest in L1, as Roadmap.nearest_node): exactly the image the policy hands the FAM for an
intermediate sub-goal, a node mean over the states of one cluster rather than a reconstruction of
the goal itself (held-out EPE 4.31 px on node goals against 3.13 on reconstructions for the shipped
FlowNet, trained on reconstructions; quality.json). The roadmap is then the folder's too (lsr.npz, built
before FlowNet by `defnet train all`) and the fingerprint names it as well.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

from defnet_core.data.datasets import FlowDataset
from defnet_core.models.checkpoint import CheckpointError
from defnet_core.models.flownet import masked_epe_loss
from defnet_core.train.config import FlowNetTrainConfig
from defnet_core.train.encode import decoded_nearest_nodes, load_vae, vae_fingerprint
from defnet_core.train.loop import Part
from defnet_core.lsr import Roadmap, RoadmapFileError
from defnet_core.train.model_dir import ROADMAP_FILE, TrainingError


def check_image_size(part: str, model_size: int, data_size: int) -> None:
    """The FAM's models see the data's height maps at full resolution: their sizes must agree."""
    if model_size != data_size:
        raise TrainingError(f"{part}: model.image_size {model_size} px, but the data's height maps are "
                            f"{data_size} px; set {part}.model.image_size: {data_size}")


class FlowNetPart(Part):
    name = "flownet"
    config: FlowNetTrainConfig
    vae = None  # the model folder's VAE when goals are decoded
    roadmap = None  # the model folder's roadmap when goals are nodes

    def datasets(self, train, val, model_dir, device):
        check_image_size(self.name, self.config.model.image_size, train.workspace.image_size_px)
        if self.config.decoded_goal_probability > 0:
            try:
                self.vae = load_vae(model_dir, device).eval().requires_grad_(False)
            except CheckpointError as exc:
                raise TrainingError(f"flownet: decoded_goal_probability {self.config.decoded_goal_probability} trains on "
                                    f"the folder's VAE reconstructions, but {exc}; train the vae first, or set "
                                    f"flownet.decoded_goal_probability: 0") from exc
            if self.config.decoded_goal == "node":
                self.roadmap = load_roadmap(model_dir)
        return (FlowDataset(train, augment_config=self.config.augment, seed=self.config.seed),
                FlowDataset(val, augment_config=None))

    def fingerprint(self, data, model_dir):
        if self.config.decoded_goal_probability == 0:
            return data
        if self.config.decoded_goal == "node":
            roadmap = hashlib.sha256((Path(model_dir) / ROADMAP_FILE).read_bytes()).hexdigest()[:16]
            return f"{data}+{vae_fingerprint(model_dir)}+lsr-sha256:{roadmap}"
        return f"{data}+{vae_fingerprint(model_dir)}"

    def batch_loss(self, model, batch, training):
        inputs = batch["input"]
        if self.vae is not None:
            inputs = self.with_decoded_goals(inputs, training)
        return masked_epe_loss(model(inputs), batch["flow"], batch["mask"], self.config.motion_weight_px), {}

    @torch.no_grad()
    def with_decoded_goals(self, inputs: torch.Tensor, training: bool) -> torch.Tensor:
        """``inputs`` (B, 2, S, S) with the goal channel of the chosen rows decoded (a reconstruction or
        its nearest node, ``decoded_goal``): a draw of probability p per row in training (torch's
        generator, which the loop seeds), every second row in validation."""
        rows = torch.arange(len(inputs), device=inputs.device)
        chosen = (torch.rand(len(inputs), device=inputs.device) < self.config.decoded_goal_probability if training
                  else rows % 2 == 1)
        if not chosen.any():
            return inputs
        inputs = inputs.clone()
        inputs[chosen, 1] = self.decoded(inputs[chosen, 1]).to(inputs.dtype)
        return inputs

    def decoded(self, goals: torch.Tensor) -> torch.Tensor:
        if self.roadmap is None:
            return self.vae.round_trip(goals)
        return decoded_nearest_nodes(self.vae, self.roadmap, goals)


def load_roadmap(model_dir) -> Roadmap:
    try:
        return Roadmap.load(Path(model_dir) / ROADMAP_FILE)
    except RoadmapFileError as exc:  # missing or unreadable
        raise TrainingError(f"flownet: decoded_goal node trains on the folder's roadmap nodes, but {exc}; "
                            f"run `defnet build-lsr` first, or set flownet.decoded_goal: reconstruction") from exc
