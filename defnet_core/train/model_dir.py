"""The model folder: what the training commands write and the policy, evaluation and demo read.

    <model_dir>/vae.pt, flownet.pt, picknet.pt, apm.pt   best-validation checkpoints (models/checkpoint.py)
    <model_dir>/<part>_last.pt                            the last epoch's full state, for --resume
    <model_dir>/lsr.npz                                   the roadmap (lsr.Roadmap.save)
    <model_dir>/model.yaml                                the model card: the split, and per part its file,
                                                          config, data, epochs, wall time, validation
                                                          figures and the exact command line
    <model_dir>/curves/<part>_loss.csv, .png              loss curves, rewritten after every epoch

Also the training data's identity (its fingerprint) and the loading of a data folder, which every
command shares.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import yaml

from defnet_core.data.datasets import TransitionIndex
from defnet_core.data.shards import ShardError, ShardReader, scan_shards
from defnet_core.models.checkpoint import atomic_write
from defnet_core.policy import DeFNetPolicy
from defnet_core.train.config import SplitConfig, config_as_data

MODEL_CARD = "model.yaml"
ROADMAP_FILE = DeFNetPolicy.ROADMAP_FILE  # the file the policy loads the roadmap from
CURVES_DIR = "curves"


class TrainingError(ValueError):
    """Training or a roadmap build cannot go on; the message names the folder, file or value at fault."""


def part_path(model_dir: str | os.PathLike, part: str) -> Path:
    return Path(model_dir) / f"{part}.pt"


def last_path(model_dir: str | os.PathLike, part: str) -> Path:
    return Path(model_dir) / f"{part}_last.pt"


def curve_paths(model_dir: str | os.PathLike, part: str) -> tuple[Path, Path]:
    folder = Path(model_dir) / CURVES_DIR
    return folder / f"{part}_loss.csv", folder / f"{part}_loss.png"


def load_index(data_dir: str | os.PathLike) -> TransitionIndex:
    """All complete shards of ``data_dir`` (corrupt ones are reported by scan_shards and skipped)."""
    folder = Path(data_dir)
    if not folder.is_dir():
        raise TrainingError(f"data folder {str(folder)!r} does not exist (make one with `defnet generate --out DIR`)")
    good, bad = scan_shards(folder)
    if not good:
        reason = f"{len(bad)} shard file(s), none complete" if bad else "no shard_*.h5 file"
        raise TrainingError(f"data folder {str(folder)!r} holds no usable data: {reason}")
    try:
        return TransitionIndex.from_shards(good)
    except ShardError as exc:
        raise TrainingError(f"data folder {str(folder)!r}: {exc}") from exc


def read_column(index: TransitionIndex, name: str) -> np.ndarray:
    """Field ``name`` of every transition of ``index``, in the index's order (one read per shard)."""
    parts, positions = [], []
    for number, path in enumerate(index.shard_paths):
        where = np.flatnonzero(index.shard == number)
        if where.size:
            with ShardReader(path) as reader:
                parts.append(reader.read(name)[index.row[where]])
            positions.append(where)
    values = np.concatenate(parts)
    return values[np.argsort(np.concatenate(positions))]


def data_fingerprint(index: TransitionIndex) -> str:
    """Identity of the training data: a hash of the shards' names, sizes and transition counts."""
    counts = np.bincount(index.shard, minlength=len(index.shard_paths))
    listing = [(path.name, path.stat().st_size, int(n)) for path, n in zip(index.shard_paths, counts)]
    return "sha256:" + hashlib.sha256(json.dumps(listing).encode()).hexdigest()[:16]


def read_model_card(model_dir: str | os.PathLike) -> dict:
    path = Path(model_dir) / MODEL_CARD
    if not path.is_file():
        return {}
    card = yaml.safe_load(path.read_text()) or {}
    if not isinstance(card, dict):
        raise TrainingError(f"{path}: not a model card (top level is {type(card).__name__}, not a mapping)")
    return card


def recorded_split(model_dir: str | os.PathLike) -> SplitConfig:
    """The split the folder's parts were trained with (model.yaml), to hold out the same episodes."""
    card = read_model_card(model_dir)
    if "split" not in card:
        raise TrainingError(f"{Path(model_dir) / MODEL_CARD}: no recorded train/validation split "
                            f"(train the VAE into {str(model_dir)!r} first)")
    return SplitConfig(**card["split"])


def check_split(model_dir: str | os.PathLike, split: SplitConfig) -> None:
    """Refuse a split other than the one the folder's parts already hold out: the held-out figures
    need episodes that no part was trained on."""
    card = read_model_card(model_dir)
    if "split" in card and card["split"] != config_as_data(split):
        raise TrainingError(f"{Path(model_dir) / MODEL_CARD}: its parts were trained with split {card['split']}, "
                            f"this run asks for {config_as_data(split)}; use the same split (or a new folder)")


def update_model_card(model_dir: str | os.PathLike, key: str, record: dict, split: SplitConfig) -> Path:
    """Set ``key``'s record (and the split) in model.yaml, keeping the other parts' records."""
    check_split(model_dir, split)
    card = read_model_card(model_dir)
    card["split"] = config_as_data(split)
    card[key] = record
    text = yaml.safe_dump(card, sort_keys=False, default_flow_style=None, width=110)
    return atomic_write(Path(model_dir) / MODEL_CARD, lambda temp: Path(temp).write_text(text))
