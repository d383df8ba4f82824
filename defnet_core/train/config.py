"""Training configs: one validated dataclass per part, read from the sections of config/train.yaml.

config/train.yaml holds the project's settings (what the shipped default model is trained with); a
user's ``--config FILE`` of the same layout is merged over it section by section, and the command
line's flags (``--epochs``, ``--lr``, ...) win over both. Unknown keys are errors naming the file,
the section and the key (defnet_core.config.from_dict).

The dataclass defaults are the reference hyperparameters (REFERENCE.md): FlowNet Adam lr 1e-3, weight
decay 1e-4, batch 32 (FabricFlowNet); PickNet Adam lr 1e-4 (FabricFlowNet); VAE lr 1e-3 decaying to
1e-5 (DeFNet). The train/validation split is one setting for the whole model folder (section
``split``): every part holds out the same episodes, so the held-out figures (quality.py) are
measured on episodes no part was trained on. The validation split selects each part's checkpoint;
the evaluation goals are never used for that (REFERENCE.md, FabricFlowNet).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, field

from defnet_core.config import ConfigError, from_dict, load_yaml, require, resolve_config_path
from defnet_core.data.augment import AugmentConfig
from defnet_core.lsr import LSRConfig
from defnet_core.models import APMConfig, FlowNetConfig, PickNetConfig, VAEConfig

DEFAULT_CONFIG_FILE = "train.yaml"
PARTS = ("vae", "flownet", "picknet", "apm")
_DEVICE = re.compile(r"^(cpu|cuda(:\d+)?)$")


@dataclass(frozen=True)
class SplitConfig:
    """Which episodes are held out for validation (data/datasets.py split_by_episode)."""

    val_fraction: float = 0.1
    seed: int = 0

    def __post_init__(self):
        require(isinstance(self.val_fraction, (int, float)) and 0.0 < self.val_fraction < 1.0,
                f"val_fraction must be in (0, 1), got {self.val_fraction!r}")
        require(isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0,
                f"seed must be an int >= 0, got {self.seed!r}")


@dataclass(frozen=True)
class TrainConfig:
    """The settings every part's training loop shares (loop.py).

    The learning rate decays exponentially from ``lr`` at the first epoch to ``lr_final`` at the last
    (constant when ``lr_final`` is None), as DeFNet's 1e-3 -> 1e-5.
    """

    epochs: int = 100
    batch_size: int = 32
    lr: float = 1e-3
    lr_final: float | None = None
    weight_decay: float = 0.0
    seed: int = 0
    workers: int = 0  # DataLoader worker processes (0: load in the training process)
    device: str = "cpu"  # "cpu", "cuda" or "cuda:N"; under torchrun each process takes cuda:LOCAL_RANK

    def __post_init__(self):
        require(isinstance(self.epochs, int) and not isinstance(self.epochs, bool) and self.epochs >= 1,
                f"epochs must be an int >= 1, got {self.epochs!r}")
        require(isinstance(self.batch_size, int) and not isinstance(self.batch_size, bool) and self.batch_size >= 1,
                f"batch_size must be an int >= 1, got {self.batch_size!r}")
        require(isinstance(self.lr, (int, float)) and math.isfinite(self.lr) and self.lr > 0,
                f"lr must be a finite number > 0, got {self.lr!r}")
        require(self.lr_final is None or (isinstance(self.lr_final, (int, float)) and math.isfinite(self.lr_final)
                                          and 0 < self.lr_final <= self.lr),
                f"lr_final must be null (constant lr) or in (0, lr={self.lr!r}], got {self.lr_final!r}")
        require(isinstance(self.weight_decay, (int, float)) and math.isfinite(self.weight_decay)
                and self.weight_decay >= 0, f"weight_decay must be a finite number >= 0, got {self.weight_decay!r}")
        require(isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0,
                f"seed must be an int >= 0, got {self.seed!r}")
        require(isinstance(self.workers, int) and not isinstance(self.workers, bool) and self.workers >= 0,
                f"workers must be an int >= 0, got {self.workers!r}")
        require(isinstance(self.device, str) and _DEVICE.match(self.device) is not None,
                f"device must be 'cpu', 'cuda' or 'cuda:N', got {self.device!r}")

    def learning_rate(self, epoch: int) -> float:
        """The rate of 0-based ``epoch``: lr * (lr_final / lr) ** (epoch / (epochs - 1))."""
        if self.lr_final is None or self.epochs == 1:
            return self.lr
        return self.lr * (self.lr_final / self.lr) ** (min(epoch, self.epochs - 1) / (self.epochs - 1))


@dataclass(frozen=True)
class VAETrainConfig(TrainConfig):
    """The FPM's VAE on action and no-action pairs, eq. combine_loss with LSR-v2's adaptive margin
    (it grows by ``margin_step`` every ``margin_every_epochs`` epochs while action pairs do not
    separate; models/vae.py AdaptiveMargin)."""

    lr_final: float | None = 1e-5
    model: VAEConfig = field(default_factory=VAEConfig)
    margin_step: float = 0.1
    margin_every_epochs: int = 5
    margin_tail_percentile: float = 5.0

    def __post_init__(self):
        super().__post_init__()
        require(isinstance(self.model, VAEConfig), f"model must be a mapping of VAE fields, got {self.model!r}")
        require(isinstance(self.margin_step, (int, float)) and math.isfinite(self.margin_step) and self.margin_step > 0,
                f"margin_step must be a finite number > 0, got {self.margin_step!r}")
        require(isinstance(self.margin_every_epochs, int) and self.margin_every_epochs >= 1,
                f"margin_every_epochs must be an int >= 1, got {self.margin_every_epochs!r}")
        require(isinstance(self.margin_tail_percentile, (int, float)) and 0 <= self.margin_tail_percentile <= 50,
                f"margin_tail_percentile must be in [0, 50], got {self.margin_tail_percentile!r}")


DECODED_GOALS = ("reconstruction", "node")


@dataclass(frozen=True)
class FlowNetTrainConfig(TrainConfig):
    """The FAM's FlowNet on action pairs, masked end-point error, rotation/shift augmentation
    (FabricFlowNet: 300 epochs, Adam 1e-3, weight decay 1e-4, p = 0.9, +-5 deg, +-5 px).
    ``decoded_goal_probability``: the share of training goals replaced by a decoded image of them
    (train/flownet.py); 0, FabricFlowNet's, needs no VAE. ``decoded_goal``: which image,
    "reconstruction" (the model folder's VAE round trip of the goal) or "node" (the decoded mean of
    the goal's nearest roadmap node, as the policy's intermediate sub-goals are; needs lsr.npz).
    ``motion_weight_px``: each cloth pixel's end-point error weighted by 1 + |true flow| / this
    (models/flownet.py, masked_epe_loss), in training and in the validation loss that selects the
    checkpoint; 0, FabricFlowNet's, weighs every pixel alike."""

    epochs: int = 300
    weight_decay: float = 1e-4
    model: FlowNetConfig = field(default_factory=FlowNetConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    decoded_goal_probability: float = 0.0
    decoded_goal: str = "reconstruction"
    motion_weight_px: float = 0.0

    def __post_init__(self):
        super().__post_init__()
        require(isinstance(self.model, FlowNetConfig), f"model must be a mapping of FlowNet fields, got {self.model!r}")
        require(isinstance(self.augment, AugmentConfig), f"augment must be a mapping, got {self.augment!r}")
        require(isinstance(self.decoded_goal_probability, (int, float)) and 0 <= self.decoded_goal_probability <= 1,
                f"decoded_goal_probability must be a number in [0, 1], got {self.decoded_goal_probability!r}")
        require(self.decoded_goal in DECODED_GOALS,
                f"decoded_goal must be one of {', '.join(DECODED_GOALS)}, got {self.decoded_goal!r}")
        require(isinstance(self.motion_weight_px, (int, float)) and not isinstance(self.motion_weight_px, bool)
                and math.isfinite(self.motion_weight_px) and self.motion_weight_px >= 0,
                f"motion_weight_px must be a finite number >= 0 px (0: every pixel alike), "
                f"got {self.motion_weight_px!r}")


@dataclass(frozen=True)
class PickNetTrainConfig(TrainConfig):
    """The FAM's PickNet on the ground-truth flow of action pairs, BCE against a Gaussian at the
    pick (FabricFlowNet: Adam 1e-4). Augmentation is off (probability 0) unless configured."""

    lr: float = 1e-4
    model: PickNetConfig = field(default_factory=PickNetConfig)
    augment: AugmentConfig = field(default_factory=lambda: AugmentConfig(probability=0.0))

    def __post_init__(self):
        super().__post_init__()
        require(isinstance(self.model, PickNetConfig), f"model must be a mapping of PickNet fields, got {self.model!r}")
        require(isinstance(self.augment, AugmentConfig), f"augment must be a mapping, got {self.augment!r}")


@dataclass(frozen=True)
class APMTrainConfig(TrainConfig):
    """The LSR-V2 baseline's APM on the frozen VAE's mean latents of action pairs, MSE against the
    recorded pick and place. ``model.latent_dim`` must be the VAE's, ``model.image_size`` the data's."""

    model: APMConfig = field(default_factory=APMConfig)

    def __post_init__(self):
        super().__post_init__()
        require(isinstance(self.model, APMConfig), f"model must be a mapping of APM fields, got {self.model!r}")


@dataclass(frozen=True)
class BuildLSRConfig:
    """``defnet build-lsr``: the roadmap's settings and how the training latents are encoded."""

    roadmap: LSRConfig = field(default_factory=LSRConfig)
    batch_size: int = 64
    device: str = "cpu"

    def __post_init__(self):
        require(isinstance(self.roadmap, LSRConfig), f"roadmap must be a mapping of LSR fields, got {self.roadmap!r}")
        require(isinstance(self.batch_size, int) and not isinstance(self.batch_size, bool) and self.batch_size >= 1,
                f"batch_size must be an int >= 1, got {self.batch_size!r}")
        require(isinstance(self.device, str) and _DEVICE.match(self.device) is not None,
                f"device must be 'cpu', 'cuda' or 'cuda:N', got {self.device!r}")


PART_CONFIGS: dict[str, type] = {"vae": VAETrainConfig, "flownet": FlowNetTrainConfig, "picknet": PickNetTrainConfig,
                                 "apm": APMTrainConfig, "lsr": BuildLSRConfig, "split": SplitConfig}


def read_sections(config_file=None) -> tuple[dict, str]:
    """The sections of config/train.yaml with ``config_file``'s merged over them (each of its sections'
    keys replace the shipped ones; nested mappings such as ``model`` merge key by key), and a label
    naming the files for error messages."""
    sections = load_yaml(DEFAULT_CONFIG_FILE)
    label = str(resolve_config_path(DEFAULT_CONFIG_FILE))
    if config_file is not None:
        sections = _merged(sections, load_yaml(config_file))
        label = f"{label} + {resolve_config_path(config_file)}"
    unknown = sorted(set(sections) - set(PART_CONFIGS))
    if unknown:
        raise ConfigError(f"{label}: unknown section(s) {unknown}; known: {sorted(PART_CONFIGS)}")
    return sections, label


def _merged(base: dict, override: dict) -> dict:
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merged(merged[key], value)
        else:
            merged[key] = value
    return merged


def load_part_config(part: str, config_file=None, overrides: dict | None = None):
    """The validated config of ``part`` ("vae", "flownet", "picknet", "apm", "lsr" or "split") from
    the shipped train.yaml, ``config_file`` and the non-None ``overrides`` (top-level fields)."""
    if part not in PART_CONFIGS:
        raise ConfigError(f"unknown training section {part!r}; known: {sorted(PART_CONFIGS)}")
    sections, label = read_sections(config_file)
    section = sections.get(part) or {}
    if not isinstance(section, dict):
        raise ConfigError(f"{label}: section {part!r} must be a mapping, got {section!r}")
    section = {**section, **{key: value for key, value in (overrides or {}).items() if value is not None}}
    return from_dict(PART_CONFIGS[part], section, f"{label}: {part}")


def config_as_data(config) -> dict:
    """A config dataclass as plain JSON data (tuples as lists): for checkpoints and model.yaml."""
    return json.loads(json.dumps(dataclasses.asdict(config)))
