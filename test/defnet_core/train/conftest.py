"""A tiny simulated dataset and a tiny trained model folder, made once per test session.

The dataset: 2 shards x 3 episodes of a 9x9 towel (defnet generate), 30 transitions of which 15 are
action pairs. The models: tiny widths so that two epochs of every part take seconds on one thread.
"""

import os
import shutil

import pytest
import torch
import yaml

os.environ.setdefault("MUJOCO_GL", "egl")

# Small enough to train in seconds; FlowNet's image size stays the data's 200 px (64 m - 56).
TINY_CONFIG = {
    "split": {"val_fraction": 0.3, "seed": 0},
    "vae": {"epochs": 2, "model": {"image_size": 32, "widths": [4, 8, 8, 8], "fc_dim": 16}},
    "flownet": {"epochs": 2, "model": {"widths": [2, 4, 4, 4, 4]}},
    "picknet": {"epochs": 2, "model": {"channels": 4}},
    "apm": {"epochs": 2, "model": {"hidden": [16]}},
    # the tiny VAE's latents lie within ~0.1 (L1) of each other: cut the dendrogram at that scale
    "lsr": {"roadmap": {"tau_bounds": [0.0, 0.01]}},
}


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory):
    from defnet_core.data.generate import GenerationConfig, generate

    folder = tmp_path_factory.mktemp("tiny_data")
    torch.set_num_threads(1)
    generate(folder, n_shards=2, config=GenerationConfig(episodes_per_shard=3, grid=9), seed=0, progress=False)
    return folder


@pytest.fixture(scope="session")
def tiny_config(tmp_path_factory):
    path = tmp_path_factory.mktemp("config") / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY_CONFIG))
    return path


@pytest.fixture(scope="session")
def trained_folder(tiny_data, tiny_config, tmp_path_factory):
    """`train all` on the tiny data; tests must not change it (copy it first, see ``scratch_folder``)."""
    from defnet_core.train import train_all

    folder = tmp_path_factory.mktemp("model")
    torch.set_num_threads(1)
    train_all(tiny_data, folder, config_file=tiny_config, command="defnet train all (test)", progress=False)
    return folder


@pytest.fixture
def scratch_folder(trained_folder, tmp_path):
    """A copy of the trained folder a test may change."""
    return shutil.copytree(trained_folder, tmp_path / "model")
