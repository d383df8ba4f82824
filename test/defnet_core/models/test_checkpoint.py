import os

import pytest
import torch

from defnet_core.config import ConfigError
from defnet_core.models import (MODELS, NonFiniteLossError, check_finite_loss, config_to_dict, make_config,
                                make_model)
from defnet_core.models.checkpoint import CheckpointError, load_checkpoint, load_model, save_checkpoint
from defnet_core.models.vae import AdaptiveMargin

TINY_VAE = {"image_size": 32, "latent_dim": 4, "widths": [4, 8], "fc_dim": 16}


def test_factory_builds_every_model_by_name():
    assert set(MODELS) == {"vae", "flownet", "picknet", "apm"}
    vae = make_model("vae", TINY_VAE)
    assert vae.config.widths == (4, 8)  # YAML lists become tuples
    assert make_model("apm").config == make_config("apm")
    with pytest.raises(ConfigError, match="unknown model 'gan'"):
        make_model("gan")
    with pytest.raises(ConfigError, match="latent_dimm"):
        make_config("vae", {"latent_dimm": 3})
    with pytest.raises(ConfigError, match="image_size"):
        make_config("vae", {"image_size": 65})


def test_round_trip_keeps_weights_config_fingerprint_and_extra(tmp_path):
    vae = make_model("vae", TINY_VAE)
    margin = AdaptiveMargin(value=0.3, epochs_seen=15)
    path = save_checkpoint(tmp_path / "vae.pt", "vae", vae, "shards:abc123",
                           extra={"epoch": 7, "margin": margin.state_dict()})
    assert sorted(os.listdir(tmp_path)) == ["vae.pt"]  # no temporary file left behind
    loaded, checkpoint = load_model(path, "vae", config=TINY_VAE, image_size=32)
    assert checkpoint.data_fingerprint == "shards:abc123" and checkpoint.extra["epoch"] == 7
    assert AdaptiveMargin.from_state_dict(checkpoint.extra["margin"]).value == pytest.approx(0.3)
    assert checkpoint.config == config_to_dict(vae.config)
    for name, tensor in vae.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], tensor)
    assert not loaded.training


def test_mismatches_name_the_file_and_the_values(tmp_path):
    path = save_checkpoint(tmp_path / "vae.pt", "vae", make_model("vae", TINY_VAE), "fp")
    with pytest.raises(CheckpointError, match=r"vae\.pt: image_size 32 in checkpoint, 64 requested"):
        load_checkpoint(path, "vae", image_size=64)
    with pytest.raises(CheckpointError, match=r"vae\.pt: latent_dim 4 in checkpoint, 8 requested"):
        load_checkpoint(path, "vae", config={**TINY_VAE, "latent_dim": 8})
    with pytest.raises(CheckpointError, match=r"vae\.pt: holds a 'vae' model, 'flownet' requested"):
        load_model(path, "flownet")
    with pytest.raises(CheckpointError, match=r"missing\.pt: checkpoint not found"):
        load_checkpoint(tmp_path / "missing.pt", "vae")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"junk\.pt: not a readable checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"weights": torch.zeros(1)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match=r"foreign\.pt: not a DeFNet checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")


def test_failed_save_leaves_the_old_checkpoint(tmp_path):
    path = save_checkpoint(tmp_path / "apm.pt", "apm", make_model("apm"), "old")
    with pytest.raises(CheckpointError, match="extra holds data"):
        save_checkpoint(path, "apm", make_model("apm"), "new", extra={"bad": object()})
    assert load_checkpoint(path, "apm").data_fingerprint == "old"
    assert sorted(os.listdir(tmp_path)) == ["apm.pt"]


def test_nan_guard_names_step_and_batch():
    check_finite_loss(torch.tensor(1.5), step=3, batch_index=1)
    with pytest.raises(NonFiniteLossError, match="at step 12, batch 4"):
        check_finite_loss(torch.tensor(float("nan")), step=12, batch_index=4)
    with pytest.raises(NonFiniteLossError, match="inf"):
        check_finite_loss(float("inf"), step=0, batch_index=0)
