"""torch Datasets over complete shards, and the train/validation split by episode.

A :class:`TransitionIndex` lists (shard, row) of every transition with its episode and action flag;
it is built once (shards opened and closed again) and handed to the datasets. Each dataset opens its
shards lazily, in the process that reads them: h5py handles must not cross a fork, so a DataLoader
worker opens its own (and a dataset pickled to a spawned worker carries no handles).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from defnet_core.data.augment import AugmentConfig, FlowSample, augment
from defnet_core.data.shards import ShardError, ShardReader, scan_shards
from defnet_core.workspace import WorkspaceConfig


@dataclass(frozen=True)
class TransitionIndex:
    workspace: WorkspaceConfig   # shared by all its shards: what the pixels mean
    shard_paths: tuple[Path, ...]
    shard: np.ndarray        # (T,) index into shard_paths
    row: np.ndarray          # (T,) transition within its shard
    episode: np.ndarray      # (T,) episode id
    action_flag: np.ndarray  # (T,) 0/1

    @classmethod
    def from_shards(cls, paths) -> "TransitionIndex":
        paths = tuple(Path(p) for p in paths)
        if not paths:
            raise ShardError("no shards given: the dataset would be empty")
        columns = {"shard": [], "row": [], "episode": [], "action_flag": []}
        workspace = None
        for number, path in enumerate(paths):
            with ShardReader(path) as reader:
                if workspace is None:
                    workspace = reader.info.workspace
                elif reader.info.workspace != workspace:
                    raise ShardError(f"{path}: workspace {reader.info.workspace} differs from {paths[0]}'s "
                                     f"{workspace}: its pixels would mean something else")
                columns["shard"].append(np.full(len(reader), number))
                columns["row"].append(np.arange(len(reader)))
                columns["episode"].append(reader.read("episode"))
                columns["action_flag"].append(reader.read("action_flag"))
        return cls(workspace, paths, **{name: np.concatenate(parts) for name, parts in columns.items()})

    @classmethod
    def from_folder(cls, folder) -> "TransitionIndex":
        """All complete shards of ``folder``; bad ones are reported (logged) and left out."""
        good, _ = scan_shards(folder)
        if not good:
            raise ShardError(f"no complete shard in {str(folder)!r}")
        return cls.from_shards(good)

    def __len__(self) -> int:
        return len(self.row)

    def select(self, keep: np.ndarray) -> "TransitionIndex":
        return TransitionIndex(self.workspace, self.shard_paths, self.shard[keep], self.row[keep], self.episode[keep],
                               self.action_flag[keep])

    def actions_only(self) -> "TransitionIndex":
        return self.select(self.action_flag == 1)


def split_by_episode(index: TransitionIndex, val_fraction: float, seed: int) -> tuple[TransitionIndex, TransitionIndex]:
    """(train, validation): a seeded random ``val_fraction`` of the episodes (at least one) is held out.

    Whole episodes go to one side, so no state is seen in training and validated on. Episodes are
    told apart by their id alone: ids that collide across shards merge into one group, which can only
    make the split coarser, never split an episode.
    """
    if not 0.0 < val_fraction < 1.0:
        raise ShardError(f"val_fraction must be in (0, 1), got {val_fraction!r}")
    episodes = np.unique(index.episode)
    if len(episodes) < 2:
        raise ShardError(f"a train/validation split needs at least 2 episodes, the data has {len(episodes)}")
    n_val = min(max(1, math.ceil(val_fraction * len(episodes))), len(episodes) - 1)
    held_out = np.random.default_rng(seed).permutation(episodes)[:n_val]
    in_val = np.isin(index.episode, held_out)
    return index.select(~in_val), index.select(in_val)


class _ShardDataset(Dataset):
    """Row access to the transitions of an index, with shards opened lazily per process."""

    def __init__(self, index: TransitionIndex):
        if len(index) == 0:
            raise ShardError("the transition index is empty")
        self.index = index
        self._readers: dict[int, ShardReader] = {}
        self._pid = os.getpid()

    def __len__(self) -> int:
        return len(self.index)

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_readers"] = {}
        return state

    def _read(self, item: int, *names: str) -> list[np.ndarray]:
        if os.getpid() != self._pid:  # a forked worker: the parent's handles are not ours to use
            self._readers, self._pid = {}, os.getpid()
        shard = int(self.index.shard[item])
        if shard not in self._readers:
            self._readers[shard] = ShardReader(self.index.shard_paths[shard])
        reader = self._readers[shard]
        row = int(self.index.row[item])
        return [reader.read(name, row) for name in names]


def _resized(image: np.ndarray, size: int | None) -> torch.Tensor:
    """(1, size, size) float32, area-averaged (each output pixel the mean height it covers)."""
    image = np.asarray(image, dtype=np.float32)
    if size is not None and image.shape != (size, size):
        image = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(image)[None]


def _check_size(image_size: int | None) -> None:
    if image_size is not None and not (isinstance(image_size, int) and 8 <= image_size <= 2048):
        raise ShardError(f"image_size must be None or an int in [8, 2048], got {image_size!r}")


class PairDataset(_ShardDataset):
    """VAE pairs: obs_before, obs_after (1, S, S) float32 height maps (resized to ``image_size`` by
    area averaging when given) and action_flag (float32 0/1), action and no-action pairs alike."""

    def __init__(self, index: TransitionIndex, image_size: int | None = None):
        super().__init__(index)
        _check_size(image_size)
        self.image_size = image_size

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        before, after, flag = self._read(item, "obs_before", "obs_after", "action_flag")
        return {"obs_before": _resized(before, self.image_size), "obs_after": _resized(after, self.image_size),
                "action_flag": torch.tensor(float(flag))}


class _AugmentedDataset(_ShardDataset):
    """Action pairs only, with seeded augmentation: sample ``item`` of epoch ``e`` draws its transform
    from Generator((seed, e, item)), so a run is reproducible whatever the number of workers."""

    def __init__(self, index: TransitionIndex, augment_config: AugmentConfig | None, seed: int):
        super().__init__(index.actions_only())
        self.augment_config = augment_config
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _augmented(self, item: int, sample: FlowSample) -> FlowSample:
        if self.augment_config is None:
            return sample
        return augment(sample, np.random.default_rng((self.seed, self.epoch, item)), self.augment_config)


class FlowDataset(_AugmentedDataset):
    """FlowNet samples: input (2, H, W) = (current, sub-goal) height maps, the sub-goal being the
    observation after the action; flow (2, H, W) (du, dv) pixels and mask (H, W) float32 0/1."""

    def __init__(self, index: TransitionIndex, augment_config: AugmentConfig | None = AugmentConfig(), seed: int = 0):
        super().__init__(index, augment_config, seed)

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        before, after, flow, mask = self._read(item, "obs_before", "obs_after", "flow", "flow_mask")
        sample = self._augmented(item, FlowSample(images=[before.astype(np.float32), after.astype(np.float32)],
                                                  flow=flow.astype(np.float32), mask=mask))
        return {"input": torch.from_numpy(np.stack(sample.images)),
                "flow": torch.from_numpy(np.ascontiguousarray(sample.flow.transpose(2, 0, 1))),
                "mask": torch.from_numpy(sample.mask.astype(np.float32))}


class PickDataset(_AugmentedDataset):
    """PickNet samples: flow (2, H, W) ground-truth flow (the PickNet's input) and pick (2,) float32
    pixel (u, v); augmented together when ``augment_config`` is given (off by default)."""

    def __init__(self, index: TransitionIndex, augment_config: AugmentConfig | None = None, seed: int = 0):
        super().__init__(index, augment_config, seed)

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        flow, mask, action_px = self._read(item, "flow", "flow_mask", "action_px")
        sample = self._augmented(item, FlowSample(images=[], flow=flow.astype(np.float32), mask=mask,
                                                  points=action_px[None, :2]))
        return {"flow": torch.from_numpy(np.ascontiguousarray(sample.flow.transpose(2, 0, 1))),
                "pick": torch.from_numpy(sample.points[0].astype(np.float32))}


class ApmDataset(_ShardDataset):
    """APM samples (action pairs only): obs_before, obs_after (1, S, S) float32 as in PairDataset, and
    action_px (4,) float32 pick_u, pick_v, place_u, place_v in the shard's (full-resolution) pixels."""

    def __init__(self, index: TransitionIndex, image_size: int | None = None):
        super().__init__(index.actions_only())
        _check_size(image_size)
        self.image_size = image_size

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        before, after, action_px = self._read(item, "obs_before", "obs_after", "action_px")
        return {"obs_before": _resized(before, self.image_size), "obs_after": _resized(after, self.image_size),
                "action_px": torch.from_numpy(action_px.astype(np.float32))}
