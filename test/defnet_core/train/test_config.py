"""Training configs: config/train.yaml's sections, --config merging, flag overrides, validation."""

import pytest

from defnet_core.config import ConfigError
from defnet_core.train import FlowNetTrainConfig, TrainConfig, VAETrainConfig, load_part_config
from defnet_core.train.config import config_as_data


def test_the_shipped_file_gives_every_section():
    vae = load_part_config("vae")
    assert isinstance(vae, VAETrainConfig)
    assert (vae.lr, vae.lr_final, vae.batch_size) == (1e-3, 1e-5, 32)
    assert vae.model.latent_dim == 16 and vae.model.widths == (16, 32, 64, 128)
    flownet = load_part_config("flownet")
    assert (flownet.lr, flownet.weight_decay, flownet.model.image_size) == (1e-3, 1e-4, 200)  # FabricFlowNet
    assert flownet.augment.probability == 0.9
    assert flownet.decoded_goal_probability == 0.25 and FlowNetTrainConfig().decoded_goal_probability == 0.0
    assert load_part_config("picknet").lr == 1e-4
    assert load_part_config("apm").model.latent_dim == vae.model.latent_dim
    assert load_part_config("lsr").roadmap.c_max == 80
    assert load_part_config("split").val_fraction == 0.1


def test_a_user_file_merges_over_the_shipped_one_and_flags_win(tmp_path):
    user = tmp_path / "mine.yaml"
    user.write_text("flownet:\n  epochs: 7\n  model: {widths: [2, 4, 4, 4, 4]}\n  augment: {probability: 0.5}\n")
    config = load_part_config("flownet", user, {"lr": 0.01, "batch_size": None})
    assert config.epochs == 7 and config.lr == 0.01 and config.batch_size == 32
    assert config.model.widths == (2, 4, 4, 4, 4) and config.model.image_size == 200  # merged key by key
    assert config.augment.probability == 0.5 and config.augment.max_shift_px == 5.0
    assert load_part_config("vae", user).epochs == load_part_config("vae").epochs  # other sections untouched


def test_flownet_loss_settings_out_of_range_are_named():
    with pytest.raises(ConfigError, match=r"decoded_goal_probability must be a number in \[0, 1\], got 1\.5"):
        FlowNetTrainConfig(decoded_goal_probability=1.5)
    with pytest.raises(ConfigError, match=r"decoded_goal must be one of reconstruction, node, got 'nodes'"):
        FlowNetTrainConfig(decoded_goal="nodes")
    with pytest.raises(ConfigError, match=r"motion_weight_px must be a finite number >= 0 px \(0: every pixel alike\), got -2"):
        FlowNetTrainConfig(motion_weight_px=-2)


def test_unknown_keys_and_sections_are_named(tmp_path):
    user = tmp_path / "bad.yaml"
    user.write_text("vae:\n  epoch: 3\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: vae: unknown field\(s\) \['epoch'\]"):
        load_part_config("vae", user)
    user.write_text("vea: {}\n")
    with pytest.raises(ConfigError, match=r"unknown section\(s\) \['vea'\]"):
        load_part_config("vae", user)


@pytest.mark.parametrize("field, value, message", [
    ("epochs", 0, "epochs must be an int >= 1, got 0"),
    ("batch_size", 2.5, "batch_size must be an int >= 1, got 2.5"),
    ("lr", float("nan"), "lr must be a finite number > 0, got nan"),
    ("lr_final", 0.1, r"lr_final must be null \(constant lr\) or in \(0, lr=0.001\], got 0.1"),
    ("device", "gpu", "device must be 'cpu', 'cuda' or 'cuda:N', got 'gpu'"),
    ("workers", -1, "workers must be an int >= 0, got -1"),
])
def test_bad_values_are_named(field, value, message):
    with pytest.raises(ConfigError, match=message):
        load_part_config("vae", None, {field: value})


def test_a_bad_model_value_names_the_section_and_field(tmp_path):
    user = tmp_path / "bad.yaml"
    user.write_text("flownet:\n  model: {image_size: 100}\n")
    with pytest.raises(ConfigError, match=r"flownet\.model: image_size must be 64 m - 56 px .* got 100"):
        load_part_config("flownet", user)


def test_the_learning_rate_decays_geometrically_to_lr_final():
    config = TrainConfig(epochs=3, lr=1e-3, lr_final=1e-5)
    assert [config.learning_rate(e) for e in range(3)] == pytest.approx([1e-3, 1e-4, 1e-5])
    assert TrainConfig(epochs=3, lr=1e-3).learning_rate(2) == 1e-3  # constant without lr_final


def test_configs_become_plain_data():
    data = config_as_data(FlowNetTrainConfig())
    assert data["model"]["widths"] == [8, 16, 32, 64, 128] and data["augment"]["probability"] == 0.9
