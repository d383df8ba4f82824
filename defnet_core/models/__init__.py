"""The learned modules (FPM's VAE, FAM's FlowNet and PickNet, the LSR-V2 baseline's APM) by name.

``make_model("vae", {"latent_dim": 8})`` builds a model from a config dataclass, a mapping (validated
like a YAML section, unknown keys refused) or None (the defaults). Checkpoints (checkpoint.py) record
the name and the config so a model is rebuilt exactly as it was trained.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import nn

from defnet_core.config import ConfigError, from_dict
from defnet_core.models.apm import APM, APMConfig
from defnet_core.models.flownet import FlowNet, FlowNetConfig
from defnet_core.models.picknet import PickNet, PickNetConfig
from defnet_core.models.vae import ResNetVAE, VAEConfig

MODELS: dict[str, tuple[type[nn.Module], type]] = {
    "vae": (ResNetVAE, VAEConfig),
    "flownet": (FlowNet, FlowNetConfig),
    "picknet": (PickNet, PickNetConfig),
    "apm": (APM, APMConfig),
}


def config_class(name: str) -> type:
    if name not in MODELS:
        raise ConfigError(f"unknown model {name!r}; known: {sorted(MODELS)}")
    return MODELS[name][1]


def make_config(name: str, config=None):
    """A validated config of model ``name`` from a dataclass, a mapping or None (defaults)."""
    cls = config_class(name)
    if config is None:
        return cls()
    if isinstance(config, cls):
        return config
    if isinstance(config, dict):
        return from_dict(cls, config, f"{name} config")
    raise ConfigError(f"{name} config must be a {cls.__name__} or a mapping, got {type(config).__name__}")


def config_to_dict(config) -> dict:
    """Plain data (tuples as lists) for checkpoints and YAML."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}


def make_model(name: str, config=None) -> nn.Module:
    config = make_config(name, config)  # refuses an unknown name
    return MODELS[name][0](config)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


class NonFiniteLossError(ValueError):
    """A training loss became NaN or infinite; the message names the step and the batch."""


def check_finite_loss(loss: torch.Tensor | float, step: int, batch_index: int, name: str = "loss") -> None:
    """Stop training on a NaN / infinite loss rather than let it destroy the weights (issue 3, item 13)."""
    value = float(loss.detach()) if isinstance(loss, torch.Tensor) else float(loss)
    if not math.isfinite(value):
        raise NonFiniteLossError(f"{name} is {value} at step {step}, batch {batch_index}: training stopped")


__all__ = [
    "APM", "APMConfig", "FlowNet", "FlowNetConfig", "MODELS", "NonFiniteLossError", "PickNet", "PickNetConfig",
    "ResNetVAE", "VAEConfig", "check_finite_loss", "config_class", "config_to_dict", "make_config", "make_model",
    "parameter_count",
]
