"""Model checkpoints that carry what is needed to trust them: model name, config, image size, data.

A checkpoint is one ``torch.save`` file holding plain data only (loaded with ``weights_only=True``):
the format version, the model name, its config as a dict, the image size, a fingerprint of the
training data (any string the data module computes), the weights, and ``extra`` (epoch, optimiser
state, the VAE's adaptive margin, ...). It is written to a temporary file in the same folder and
renamed over the target, so a crash never leaves a half-written checkpoint under the real name.
Loading checks the model name, image size and config against what the caller asks for and names
the file and every mismatch.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch
from torch import nn

from defnet_core.config import ConfigError
from defnet_core.models import config_to_dict, make_config, make_model

CHECKPOINT_FORMAT = 1


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or does not match what was requested; names the file."""


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """Call ``write(temp_path)`` on a temporary file beside ``path`` and rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(temp)
        os.replace(temp, path)
    except BaseException:
        if os.path.exists(temp):
            os.remove(temp)
        raise
    return path


@dataclass
class Checkpoint:
    path: Path
    model_name: str
    config: dict
    image_size: int
    data_fingerprint: str
    state_dict: dict
    extra: dict = field(default_factory=dict)


def save_checkpoint(path: str | os.PathLike, model_name: str, model: nn.Module, data_fingerprint: str,
                    extra: dict | None = None) -> Path:
    """Write ``model`` (built by :func:`make_model`, so it has ``.config``) atomically to ``path``.
    A DistributedDataParallel wrapper is unwrapped, so its weights load into a plain model."""
    model = getattr(model, "module", model)
    config = make_config(model_name, model.config)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "model_name": model_name,
        "config": config_to_dict(config),
        "image_size": config.image_size,
        "data_fingerprint": str(data_fingerprint),
        "state_dict": model.state_dict(),
        "extra": extra or {},
    }

    def write(temp: str) -> None:
        torch.save(payload, temp)
        try:  # what cannot be read back with weights_only=True must not replace a good checkpoint
            torch.load(temp, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise CheckpointError(f"{path}: extra holds data a weights-only load refuses ({exc})") from exc

    return atomic_write(path, write)


def load_checkpoint(path: str | os.PathLike, model_name: str | None = None, config=None,
                    image_size: int | None = None) -> Checkpoint:
    """Read a checkpoint, refusing one that is missing, corrupt, or of another model / config / size.

    ``config`` (a dataclass or mapping of ``model_name``'s config) must equal the stored config
    field by field; ``image_size`` alone checks just the size.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds on a truncated or foreign file
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(f"{path}: not a DeFNet checkpoint of format {CHECKPOINT_FORMAT} (found {found!r})")
    stored_name = payload["model_name"]
    if model_name is not None and stored_name != model_name:
        raise CheckpointError(f"{path}: holds a {stored_name!r} model, {model_name!r} requested")
    try:
        stored_config = config_to_dict(make_config(stored_name, payload["config"]))
    except ConfigError as exc:
        raise CheckpointError(f"{path}: stored config is not valid for {stored_name!r}: {exc}") from exc

    mismatches = {}
    if image_size is not None and payload["image_size"] != image_size:
        mismatches["image_size"] = f"image_size {payload['image_size']} in checkpoint, {image_size} requested"
    if config is not None:
        requested = config_to_dict(make_config(stored_name, config))
        for key, value in requested.items():
            if value != stored_config[key] and key not in mismatches:
                mismatches[key] = f"{key} {stored_config[key]!r} in checkpoint, {value!r} requested"
    if mismatches:
        raise CheckpointError(f"{path}: " + "; ".join(mismatches.values()))
    return Checkpoint(path=path, model_name=stored_name, config=stored_config, image_size=payload["image_size"],
                      data_fingerprint=payload["data_fingerprint"], state_dict=payload["state_dict"],
                      extra=payload["extra"])


def load_model(path: str | os.PathLike, model_name: str, config=None, image_size: int | None = None
               ) -> tuple[nn.Module, Checkpoint]:
    """Rebuild the model of a checkpoint (after :func:`load_checkpoint`'s checks), in eval mode."""
    checkpoint = load_checkpoint(path, model_name, config, image_size)
    model = make_model(model_name, checkpoint.config)
    try:
        model.load_state_dict(checkpoint.state_dict)
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: weights do not fit the stored {model_name!r} config: {exc}") from exc
    return model.eval(), checkpoint
