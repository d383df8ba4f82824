import logging
import shutil

import h5py
import numpy as np
import pytest

import defnet_core
from defnet_core.config import ConfigError
from defnet_core.data.flow import ground_truth_flow
from defnet_core.data.shards import (CorruptShardError, ShardError, ShardMeta, ShardReader, ShardWriter,
                                     Transition, TransitionError, check_shard, generate_shards, is_complete_shard,
                                     missing_shard_indices, scan_shards, shard_path)
from defnet_core.workspace import WorkspaceConfig

META = ShardMeta(generation_config={"cloth": {"grid": 25}, "folds": [1, 4]}, seed=11)


def episode(cloth, number, steps=2, colour=False):
    """``steps`` transitions: each moves the cloth 10 px further along +u, then a no-action pair
    (the same state, 1 mm of jitter: under the 10 mm action threshold)."""
    state = cloth.grid_particles()
    transitions = []
    for step in range(steps):
        moved = state + [0.025, 0.0, 0.0]
        transitions.append(cloth.transition(state, moved, episode=number, step=step, colour=colour))
        state = moved
    jitter = state + np.random.default_rng(number).uniform(-0.001, 0.001, state.shape)
    transitions.append(cloth.transition(state, jitter, episode=number, step=steps, colour=colour))
    return transitions


def write_shard(path, transitions, meta=META):
    with ShardWriter(path, meta) as writer:
        for transition in transitions:
            writer.add(transition)


def test_round_trip_keeps_every_field_and_the_metadata(cloth, tmp_path):
    transitions = episode(cloth, 5, colour=True)
    path = shard_path(tmp_path, 3)
    assert path.name == "shard_00003.h5"
    write_shard(path, transitions)
    assert is_complete_shard(path) and not path.with_name(path.name + ".partial").exists()

    with ShardReader(path) as reader:
        info = reader.info
        assert (len(reader), info.n_particles, info.has_colour, info.seed) == (3, 625, True, 11)
        assert info.generation_config == {"cloth": {"grid": 25}, "folds": [1, 4]}
        assert info.package_version == defnet_core.__version__
        assert info.workspace == cloth.workspace
        np.testing.assert_array_equal(reader.read("action_flag"), [1, 1, 0])
        np.testing.assert_array_equal(reader.read("step"), [0, 1, 2])
        for row, written in enumerate(transitions):
            stored = reader.transition(row)
            assert (stored.episode, stored.step) == (5, row)
            np.testing.assert_allclose(stored.obs_before, written.obs_before, rtol=1e-3)  # float16
            np.testing.assert_array_equal(stored.mask_after, written.mask_after)
            np.testing.assert_array_equal(stored.particles_after, written.particles_after)
            np.testing.assert_allclose(stored.action_px, written.action_px, rtol=1e-6)
            np.testing.assert_array_equal(stored.colour_before, written.colour_before)
            flow, mask = ground_truth_flow(written.particles_before, written.particles_after,
                                           written.obs_before.astype(np.float16), cloth.workspace,
                                           cloth_mask=written.mask_before)
            np.testing.assert_array_equal(stored.flow_mask, mask)
            np.testing.assert_allclose(stored.flow, flow, atol=0.01)
        assert np.allclose(reader.transition(0).flow[reader.transition(0).flow_mask], [10.0, 0.0], atol=0.01)

    plain = shard_path(tmp_path, 4)
    write_shard(plain, episode(cloth, 6), ShardMeta(generation_config={}, seed=0, compression="lzf"))
    with ShardReader(plain) as reader:
        assert not reader.info.has_colour and reader.transition(0).colour_before is None


def test_an_exception_or_an_empty_shard_leaves_nothing_behind(cloth, tmp_path):
    path = shard_path(tmp_path, 0)
    with pytest.raises(RuntimeError, match="simulator died"):
        with ShardWriter(path, META) as writer:
            writer.add(episode(cloth, 0)[0])
            assert writer.temp_path.exists()
            raise RuntimeError("simulator died")
    with pytest.raises(ShardError, match="no transitions"):
        write_shard(path, [])
    assert list(tmp_path.iterdir()) == []


def test_resume_counts_only_complete_shards(cloth, tmp_path):
    for index in (0, 2):
        write_shard(shard_path(tmp_path, index), episode(cloth, index))
    # a writer that crashed hard (no cleanup) leaves its partial file; it is not shard 1
    shutil.copy(shard_path(tmp_path, 0), tmp_path / "shard_00001.h5.partial")
    # a shard with the final name but no completion marker is not complete either
    shutil.copy(shard_path(tmp_path, 0), shard_path(tmp_path, 4))
    with h5py.File(shard_path(tmp_path, 4), "a") as f:
        f.attrs["complete"] = False
    assert missing_shard_indices(tmp_path, 6) == [1, 3, 4, 5]
    assert missing_shard_indices(tmp_path, 2) == [1]

    calls = []

    def make(index, path):
        calls.append(index)
        write_shard(path, episode(cloth, index))

    paths = generate_shards(tmp_path, 6, make, progress=False)
    assert calls == [1, 3, 4, 5]
    assert all(is_complete_shard(p) for p in paths)
    calls.clear()
    generate_shards(tmp_path, 6, make, progress=False)
    assert calls == []


def test_generation_reports_failed_shards_and_goes_on(cloth, tmp_path):
    def make(index, path):
        if index == 1:
            raise RuntimeError("cloth exploded")
        if index == 2:
            return  # wrote nothing
        write_shard(path, episode(cloth, index))

    with pytest.raises(ShardError, match=r"2 shard\(s\) failed.*1: RuntimeError\('cloth exploded'\).*2: does not exist"):
        generate_shards(tmp_path, 4, make, progress=False)
    assert missing_shard_indices(tmp_path, 4) == [1, 2]


def _write_tiny_shard(index, path):
    """Module level, so that worker processes can unpickle it: 16 particles moved 5 cm along x."""
    particles = np.random.default_rng(index).uniform(-0.1, 0.1, (16, 3)) * [1, 1, 0]
    action_m = np.array([0.0, 0.0, 0.05, 0.0])
    empty = np.zeros((200, 200))
    with ShardWriter(path, META) as writer:
        writer.add(Transition(obs_before=empty, obs_after=empty, mask_before=empty > 0, mask_after=empty > 0,
                              particles_before=particles, particles_after=particles + [0.05, 0, 0],
                              action_px=WorkspaceConfig().table_to_pixel(action_m.reshape(2, 2)).ravel(),
                              action_m=action_m, episode=index, step=0))


def test_generation_in_worker_processes(tmp_path):
    # fork: a spawned worker could not import this test module ("test" is also the stdlib's package)
    paths = generate_shards(tmp_path, 3, _write_tiny_shard, workers=2, start_method="fork", progress=False)
    assert [p.name for p in paths] == ["shard_00000.h5", "shard_00001.h5", "shard_00002.h5"]
    assert missing_shard_indices(tmp_path, 3) == []


def test_corrupt_shards_are_reported_and_skipped(cloth, tmp_path, caplog):
    good = shard_path(tmp_path, 0)
    write_shard(good, episode(cloth, 0))
    size = good.stat().st_size

    truncated = shard_path(tmp_path, 1)
    truncated.write_bytes(good.read_bytes()[: size // 2])
    shard_path(tmp_path, 2).write_bytes(np.random.default_rng(0).bytes(4096))
    no_flow = shard_path(tmp_path, 3)
    shutil.copy(good, no_flow)
    with h5py.File(no_flow, "a") as f:
        del f["flow"]
    short = shard_path(tmp_path, 4)
    shutil.copy(good, short)
    with h5py.File(short, "a") as f:
        f["step"].resize(2, axis=0)
    (tmp_path / "shard_00005.h5.partial").write_bytes(b"")
    (tmp_path / "notes.txt").write_text("not a shard, not looked at")

    with caplog.at_level(logging.WARNING):
        found, bad = scan_shards(tmp_path)
    assert found == [good]
    reasons = {path.name: reason for path, reason in bad}
    assert set(reasons) == {"shard_00001.h5", "shard_00002.h5", "shard_00003.h5", "shard_00004.h5",
                            "shard_00005.h5.partial"}
    assert "cannot be opened as HDF5" in reasons["shard_00001.h5"]
    assert "cannot be opened as HDF5" in reasons["shard_00002.h5"]
    assert "missing dataset 'flow'" in reasons["shard_00003.h5"]
    assert "dataset 'step' is (2,)" in reasons["shard_00004.h5"]
    assert "temporary file" in reasons["shard_00005.h5.partial"]
    for name in reasons:
        assert any(name in record.getMessage() and record.levelno == logging.WARNING for record in caplog.records)
    with pytest.raises(CorruptShardError, match="shard_00003.h5: missing dataset 'flow'"):
        ShardReader(no_flow)


def test_damaged_data_fails_its_checksum(cloth, tmp_path):
    path = shard_path(tmp_path, 0)
    write_shard(path, episode(cloth, 0))
    with h5py.File(path, "r") as f:
        chunk = f["obs_after"].id.get_chunk_info(1)
    data = bytearray(path.read_bytes())
    middle = chunk.byte_offset + chunk.size // 2
    data[middle:middle + 8] = bytes(255 - b for b in data[middle:middle + 8])
    path.write_bytes(bytes(data))

    assert check_shard(path) is None  # the structure is intact ...
    assert "obs_after" in check_shard(path, verify_data=True)  # ... the data is not
    with ShardReader(path) as reader:
        reader.read("obs_after", 0)
        with pytest.raises(CorruptShardError, match="'obs_after', transition 1: damaged data"):
            reader.read("obs_after", 1)


def test_invalid_transitions_name_the_field_and_the_transition(cloth, tmp_path):
    good = episode(cloth, 7)
    path = shard_path(tmp_path, 0)
    with ShardWriter(path, META) as writer:
        writer.add(good[0])

        def rejected(match, **changes):
            fields = dict(vars(good[1]))
            fields.update(changes)
            with pytest.raises(TransitionError, match=match):
                writer.add(type(good[1])(**fields))

        nan_obs = good[1].obs_before.copy()
        nan_obs[3, 4] = np.nan
        rejected(r"shard_00000.h5: transition 1 \(episode 7, step 1\): obs_before holds NaN/inf .* at index \[3, 4\]",
                 obs_before=nan_obs)
        nan_particles = good[1].particles_after.copy()
        nan_particles[9, 1] = np.nan
        rejected(r"particles_after holds NaN/inf .* \[9, 1\]", particles_after=nan_particles)
        rejected(r"obs_after must have shape \(200, 200\), got \(100, 200\)", obs_after=good[1].obs_after[:100])
        rejected(r"obs_after has dtype int64", obs_after=np.zeros((200, 200), np.int64))
        rejected(r"mask_before has dtype float32", mask_before=good[1].mask_before.astype(np.float32))
        rejected(r"mask_after must hold 0/1, got a maximum of 255", mask_after=good[1].mask_after.astype(np.uint8) * 255)
        rejected(r"particles_before has 624 particles, the shard's earlier transitions 625",
                 particles_before=good[1].particles_before[1:], particles_after=good[1].particles_after[1:])
        rejected(r"particles_after must have shape \(625, 3\)", particles_after=good[1].particles_after[:, :2])
        rejected(r"action_px .* disagrees with action_m", action_px=good[1].action_px + [0, 0, 5, 0])
        rejected(r"step must be an int >= 0, got -1", step=-1)
        rejected(r"colour_after is missing", colour_before=np.zeros((200, 200, 3), np.uint8))
        rejected(r"obs_before holds NaN/inf \(or a value beyond float16's range\)",
                 obs_before=np.full((200, 200), 1e6, np.float32))
        # a rejected transition is not written: the shard goes on with the next good one
        writer.add(good[1])
    with ShardReader(path) as reader:
        np.testing.assert_array_equal(reader.read("step"), [0, 1])


def test_bad_meta_names_the_field():
    with pytest.raises(ConfigError, match="seed"):
        ShardMeta(generation_config={}, seed=-1)
    with pytest.raises(ConfigError, match="compression"):
        ShardMeta(generation_config={}, seed=0, compression="zstd")
    with pytest.raises(ShardError, match="JSON"):
        ShardMeta(generation_config={"f": object()}, seed=0)
    with pytest.raises(ShardError, match="shard_00012.h5"):
        ShardWriter("/tmp/data.h5", META)
