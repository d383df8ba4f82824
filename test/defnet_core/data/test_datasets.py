import shutil

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from defnet_core.data.augment import AugmentConfig
from defnet_core.data.datasets import (ApmDataset, FlowDataset, PairDataset, PickDataset, TransitionIndex,
                                       split_by_episode)
from defnet_core.data.shards import ShardError, ShardMeta, ShardWriter, shard_path
from defnet_core.workspace import WorkspaceConfig


@pytest.fixture(scope="module")
def shard_folder(cloth, tmp_path_factory):
    """Two shards of 3 episodes each (episode ids 0..5); each episode: one 10 px move along +u, then
    a no-action pair. Shared by the tests of this module: they must not change it."""
    tmp_path = tmp_path_factory.mktemp("shards")
    meta = ShardMeta(generation_config={}, seed=0)
    flat = cloth.grid_particles()
    for shard in range(2):
        with ShardWriter(shard_path(tmp_path, shard), meta) as writer:
            for episode in range(3 * shard, 3 * shard + 3):
                moved = flat + [0.025, 0.0, 0.0]
                writer.add(cloth.transition(flat, moved, episode=episode, step=0))
                writer.add(cloth.transition(moved, moved + [0.0005, 0, 0], episode=episode, step=1))
    return tmp_path


def test_index_lists_every_transition_and_skips_bad_shards(shard_folder, tmp_path, cloth):
    for shard in shard_folder.iterdir():
        shutil.copy(shard, tmp_path)
    (tmp_path / "shard_00002.h5").write_bytes(b"garbage")
    index = TransitionIndex.from_folder(tmp_path)
    assert len(index) == 12 and len(index.shard_paths) == 2
    np.testing.assert_array_equal(index.episode, np.repeat(np.arange(6), 2))
    np.testing.assert_array_equal(index.action_flag, np.tile([1, 0], 6))
    assert len(index.actions_only()) == 6
    assert index.workspace == cloth.workspace
    with ShardWriter(shard_path(tmp_path, 3), ShardMeta(generation_config={}, seed=0,
                                                       workspace=WorkspaceConfig(table_yaw_in_base=0.1))) as writer:
        writer.add(cloth.transition(cloth.grid_particles(), cloth.grid_particles(), episode=9))
    with pytest.raises(ShardError, match="shard_00003.h5: workspace .* differs"):
        TransitionIndex.from_folder(tmp_path)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ShardError, match="no complete shard"):
        TransitionIndex.from_folder(tmp_path / "empty")


def test_split_never_shares_an_episode_and_is_seeded(shard_folder):
    index = TransitionIndex.from_folder(shard_folder)
    train, val = split_by_episode(index, val_fraction=0.3, seed=4)
    assert len(np.unique(val.episode)) == 2  # ceil(0.3 * 6)
    assert set(train.episode).isdisjoint(val.episode)
    assert set(train.episode) | set(val.episode) == set(range(6))
    assert len(train) + len(val) == len(index)
    again_train, again_val = split_by_episode(index, val_fraction=0.3, seed=4)
    np.testing.assert_array_equal(again_val.episode, val.episode)
    assert any(set(split_by_episode(index, 0.3, seed)[1].episode) != set(val.episode) for seed in range(5, 10))
    with pytest.raises(ShardError, match="val_fraction"):
        split_by_episode(index, 1.0, seed=0)
    with pytest.raises(ShardError, match="at least 2 episodes"):
        split_by_episode(index.select(index.episode == 3), 0.5, seed=0)


def test_pair_and_apm_datasets(shard_folder, cloth):
    index = TransitionIndex.from_folder(shard_folder)
    pairs = PairDataset(index, image_size=64)
    assert len(pairs) == 12
    sample = pairs[1]
    assert sample["obs_before"].shape == (1, 64, 64) and sample["obs_before"].dtype == torch.float32
    assert sample["action_flag"].item() == 0.0 and pairs[0]["action_flag"].item() == 1.0
    # area resizing keeps the mean height; the cloth's 8 mm (radius + z) is kept to float16 precision
    full = PairDataset(index)[0]["obs_before"]
    assert full.shape == (1, 200, 200)
    assert sample["obs_before"].mean().item() == pytest.approx(full.mean().item(), rel=1e-3)
    assert full.max().item() == pytest.approx(0.008, rel=1e-3)

    apm = ApmDataset(index, image_size=32)
    assert len(apm) == 6  # action pairs only
    action = apm[0]["action_px"]
    np.testing.assert_allclose(action.numpy(), [40, 40, 50, 40], atol=1e-4)  # first particle, +10 px


def test_flow_dataset_gives_action_pairs_with_their_flow(shard_folder):
    index = TransitionIndex.from_folder(shard_folder)
    plain = FlowDataset(index, augment_config=None)
    assert len(plain) == 6
    sample = plain[0]
    assert sample["input"].shape == (2, 200, 200) and sample["flow"].shape == (2, 200, 200)
    mask = sample["mask"].bool()
    assert mask.sum().item() == 125 * 125
    np.testing.assert_allclose(sample["flow"][0][mask].numpy(), 10.0, atol=0.01)
    np.testing.assert_allclose(sample["flow"][1][mask].numpy(), 0.0, atol=0.01)

    augmented = FlowDataset(index, AugmentConfig(probability=1.0), seed=3)
    first, again = augmented[2], augmented[2]
    torch.testing.assert_close(first["flow"], again["flow"])
    augmented.set_epoch(1)
    assert not torch.equal(augmented[2]["flow"], first["flow"])
    # a rotated translation: every labelled vector is the 10 px vector turned by at most 5 deg
    moved_mask = first["mask"].bool()
    vectors = first["flow"].permute(1, 2, 0)[moved_mask].numpy()
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 10.0, atol=0.02)
    assert np.abs(np.degrees(np.arctan2(vectors[:, 1], vectors[:, 0]))).max() <= 5.01


def test_pick_dataset_moves_the_pick_with_the_flow(shard_folder):
    index = TransitionIndex.from_folder(shard_folder)
    sample = PickDataset(index)[0]
    np.testing.assert_allclose(sample["pick"].numpy(), [40, 40], atol=1e-4)
    assert sample["flow"].shape == (2, 200, 200)
    moved = PickDataset(index, AugmentConfig(probability=1.0), seed=1)[0]
    u, v = np.rint(moved["pick"].numpy()).astype(int)
    assert moved["flow"][:, v, u].norm().item() == pytest.approx(10.0, abs=0.02)  # still on the cloth
    assert not np.allclose(moved["pick"].numpy(), [40, 40])


def test_worker_processes_open_their_own_shards(shard_folder):
    dataset = PairDataset(TransitionIndex.from_folder(shard_folder), image_size=32)
    dataset[0]  # the parent opens a shard before the workers fork
    loader = DataLoader(dataset, batch_size=4, num_workers=2, multiprocessing_context="fork")
    batches = list(loader)
    assert sum(len(batch["action_flag"]) for batch in batches) == 12
    assert torch.cat([batch["action_flag"] for batch in batches]).sum().item() == 6
