"""`defnet build-lsr`: the Latent Space Roadmap over the VAE's latents of the training split.

Every training transition (action and no-action pairs) is encoded by the trained VAE (mean latents);
lsr.build_roadmap clusters them and links clusters by the action pairs, averaging the recorded
pick-and-place pixels per edge direction. The split is the model folder's (model.yaml), so the
validation episodes stay out of the roadmap, as they stay out of every part's training; with
``tau_search: plans`` they are what the cut is chosen on (their state sequences, encoded), as every
other part selects its checkpoint on them.
"""

from __future__ import annotations

import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from defnet_core.data.datasets import PairDataset, split_by_episode
from defnet_core.data.shards import ShardError
from defnet_core.lsr import RoadmapBuildError, build_roadmap, plan_length_accuracy
from defnet_core.train.config import BuildLSRConfig, config_as_data
from defnet_core.train.encode import encode_pairs, load_vae, vae_fingerprint
from defnet_core.train.loop import resolve_device
from defnet_core.train.quality import episode_states
from defnet_core.train.model_dir import (ROADMAP_FILE, TrainingError, data_fingerprint, load_index, read_column,
                                         recorded_split, update_model_card)


def build_lsr(data_dir, model_dir, config: BuildLSRConfig | None = None, command: str = "") -> dict:
    """Build ``<model_dir>/lsr.npz`` from the training split of ``data_dir``; returns its model.yaml record.
    An empty dataset, one with no action pair, or one whose latents are a single state is refused
    with lsr's reason (TrainingError)."""
    config = config or BuildLSRConfig()
    model_dir = Path(model_dir)
    device = resolve_device(config.device)
    split = recorded_split(model_dir)
    vae = load_vae(model_dir, device)
    started = time.monotonic()
    index = load_index(data_dir)
    try:
        train_index, val_index = split_by_episode(index, split.val_fraction, split.seed)
    except ShardError as exc:
        raise TrainingError(f"data folder {str(data_dir)!r}: {exc}") from exc
    encoded = encode_pairs(vae, PairDataset(train_index, image_size=vae.config.image_size), config.batch_size, device)
    held_out = held_out_sequences(vae, val_index, device)
    try:
        roadmap = build_roadmap(encoded["z_before"], encoded["z_after"], encoded["action_flag"].astype(np.int64),
                                config.roadmap, actions=read_column(train_index, "action_px"), held_out=held_out)
    except RoadmapBuildError as exc:
        raise TrainingError(f"build-lsr on {str(data_dir)!r} with the VAE of {str(model_dir)!r}: {exc}") from exc
    path = roadmap.save(model_dir / ROADMAP_FILE)
    record = {
        "file": path.name,
        "command": command,
        "built_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "data": {"folder": str(data_dir), "fingerprint": f"{data_fingerprint(index)}+{vae_fingerprint(model_dir)}",
                 "transitions": len(train_index), "action_pairs": int(train_index.action_flag.sum())},
        "config": config_as_data(config),
        "tau": roadmap.tau,
        "nodes": roadmap.graph.number_of_nodes(),
        "edges": roadmap.graph.number_of_edges(),
        "components": roadmap.num_components,
        "val_plan_length_right": plan_length_accuracy(roadmap, held_out) if held_out else None,
        "wall_time_s": round(time.monotonic() - started, 2),
    }
    update_model_card(model_dir, "lsr", record, split)
    return record


@torch.no_grad()
def held_out_sequences(vae, val_index, device) -> list[np.ndarray]:
    """The mean latents of the state sequence s_0 .. s_n of every validation episode (quality.episode_states)."""
    vae.eval()
    return [vae.encode(torch.from_numpy(states.heights).to(device))[0].double().cpu().numpy()
            for states in episode_states(val_index) if states.n_folds >= 1]
