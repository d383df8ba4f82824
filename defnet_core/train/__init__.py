"""Training the learned modules into a model folder (issue 3, items 9-11; layout in model_dir.py).

``train_part("vae", data_dir, model_dir)`` trains one part with the settings of config/train.yaml
(merged with ``config_file`` and the ``overrides``); ``build_lsr`` builds the roadmap from the trained
VAE; ``train_all`` runs vae, flownet, picknet, build-lsr and apm in that order; quality.py measures
the held-out figures.
"""

from __future__ import annotations

from defnet_core.train.apm import APMPart
from defnet_core.train.config import (PARTS, APMTrainConfig, BuildLSRConfig, FlowNetTrainConfig, PickNetTrainConfig,
                                      SplitConfig, TrainConfig, VAETrainConfig, load_part_config)
from defnet_core.train.flownet import FlowNetPart
from defnet_core.train.loop import Part, barrier, current_processes, fit
from defnet_core.train.lsr import build_lsr
from defnet_core.train.model_dir import TrainingError
from defnet_core.train.picknet import PickNetPart
from defnet_core.train.vae import VAEPart

PART_CLASSES: dict[str, type[Part]] = {"vae": VAEPart, "flownet": FlowNetPart, "picknet": PickNetPart, "apm": APMPart}
# the order of `defnet train all`: FlowNet (decoded goals) and the APM need the VAE; the roadmap is
# built before the APM, as the baseline uses both
ALL_STEPS = ("vae", "flownet", "picknet", "lsr", "apm")


def train_part(part: str, data_dir, model_dir, config_file=None, overrides: dict | None = None,
               val_fraction: float | None = None, resume: bool = False, command: str = "", progress: bool = True) -> dict:
    """Train ``part`` ("vae", "flownet", "picknet" or "apm"); returns its model.yaml record.
    ``overrides``: top-level fields of the part's config (epochs, batch_size, lr, device, workers,
    seed); None values are ignored."""
    if part not in PART_CLASSES:
        raise TrainingError(f"unknown part {part!r}; known: {list(PART_CLASSES)}")
    config = load_part_config(part, config_file, overrides)
    split = load_part_config("split", config_file, {"val_fraction": val_fraction})
    return fit(PART_CLASSES[part](config), data_dir, model_dir, split, resume=resume, command=command, progress=progress)


def build_lsr_from_config(data_dir, model_dir, config_file=None, overrides: dict | None = None, command: str = "") -> dict:
    """``build_lsr`` with the ``lsr`` section of train.yaml (+ ``config_file``, + batch_size / device overrides)."""
    return build_lsr(data_dir, model_dir, load_part_config("lsr", config_file, overrides), command=command)


def train_all(data_dir, model_dir, config_file=None, overrides: dict | None = None, val_fraction: float | None = None,
              resume: bool = False, command: str = "", progress: bool = True) -> dict[str, dict]:
    """vae, flownet, picknet, build-lsr, apm into ``model_dir``; the records by step."""
    overrides = overrides or {}
    records = {}
    for step in ALL_STEPS:
        if step == "lsr":  # one process builds the roadmap; under torchrun the others wait for it
            processes = current_processes()
            if processes.is_main:
                lsr_overrides = {key: overrides.get(key) for key in ("batch_size", "device")}
                records[step] = build_lsr_from_config(data_dir, model_dir, config_file, lsr_overrides, command=command)
            barrier(processes)
        else:
            records[step] = train_part(step, data_dir, model_dir, config_file, overrides, val_fraction, resume, command,
                                       progress)
    return records


__all__ = [
    "ALL_STEPS", "APMPart", "APMTrainConfig", "BuildLSRConfig", "FlowNetPart", "FlowNetTrainConfig", "PARTS",
    "PART_CLASSES", "Part", "PickNetPart", "PickNetTrainConfig", "SplitConfig", "TrainConfig", "TrainingError",
    "VAEPart", "VAETrainConfig", "build_lsr", "build_lsr_from_config", "fit", "load_part_config", "train_all",
    "train_part",
]
