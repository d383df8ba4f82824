"""The trainers and `defnet train` / `defnet build-lsr` on the tiny simulated dataset (conftest.py)."""

import csv

import numpy as np
import pytest
import torch
import yaml

from defnet_core.cli import main
from defnet_core.data.datasets import split_by_episode
from defnet_core.lsr import Roadmap
from defnet_core.models import NonFiniteLossError
from defnet_core.models.checkpoint import CheckpointError, load_checkpoint, load_model, save_checkpoint
from defnet_core.train import (FlowNetPart, PickNetPart, TrainingError, VAEPart, build_lsr_from_config, load_part_config,
                               train_part)
from defnet_core.train.encode import encode_pairs, load_vae
from defnet_core.train.loop import Processes, gather, start_processes
from defnet_core.train.model_dir import load_index

PARTS = ("vae", "flownet", "picknet", "apm")


def card(folder):
    return yaml.safe_load((folder / "model.yaml").read_text())


def curve_rows(folder, part):
    with open(folder / "curves" / f"{part}_loss.csv") as f:
        return list(csv.DictReader(f))


# --- the end-to-end run -----------------------------------------------------------------------------

def test_train_all_writes_a_complete_model_folder(trained_folder, tiny_data):
    for part in PARTS:
        assert (trained_folder / f"{part}.pt").is_file()
        assert (trained_folder / f"{part}_last.pt").is_file()
        assert (trained_folder / "curves" / f"{part}_loss.png").stat().st_size > 0
    model_card = card(trained_folder)
    assert model_card["split"] == {"val_fraction": 0.3, "seed": 0}
    for part in PARTS:
        record = model_card[part]
        assert record["file"] == f"{part}.pt"
        assert record["command"] == "defnet train all (test)"
        assert record["epochs"] == 2 and record["best_epoch"] in (1, 2)
        assert record["data"]["transitions"] == 34 and record["data"]["episodes"] == 6
        assert record["data"]["train_episodes"] + record["data"]["val_episodes"] == 6
        assert record["wall_time_s"] >= 0 and np.isfinite(record["validation"]["loss"])
        assert record["config"]["epochs"] == 2
        assert record["host"]["threads"] == torch.get_num_threads() and record["host"]["torch"] == torch.__version__
        assert record["host"]["cpu"]
    # action pairs only for the FAM and the APM, all pairs for the VAE: 17 of the 34 are action pairs
    assert model_card["vae"]["data"]["train_samples"] + model_card["vae"]["data"]["val_samples"] == 34
    for part in ("flownet", "picknet", "apm"):
        assert model_card[part]["data"]["train_samples"] + model_card[part]["data"]["val_samples"] == 17
    assert model_card["vae"]["config"]["model"]["widths"] == [4, 8, 8, 8]
    assert model_card["lsr"]["file"] == "lsr.npz" and model_card["lsr"]["edges"] >= 1
    assert model_card["lsr"]["config"]["roadmap"]["tau_search"] == "plans"  # config/train.yaml's
    assert 0.0 <= model_card["lsr"]["val_plan_length_right"] <= 1.0


def test_the_model_folder_loads_back_and_the_roadmap_plans(trained_folder, tiny_data):
    models = {part: load_model(trained_folder / f"{part}.pt", part)[0] for part in PARTS}
    assert models["vae"].config.image_size == 32 and models["flownet"].config.widths == (2, 4, 4, 4, 4)
    checkpoint = load_checkpoint(trained_folder / "vae.pt", "vae")
    assert checkpoint.extra["margin"]["epochs_seen"] == checkpoint.extra["epoch"]  # the margin's state is saved
    assert checkpoint.data_fingerprint == card(trained_folder)["vae"]["data"]["fingerprint"]

    roadmap = Roadmap.load(trained_folder / "lsr.npz")
    assert roadmap.latent_dim == 16
    # plan along one training action pair: from its before-state to its after-state
    train, _ = split_by_episode(load_index(tiny_data), 0.3, 0)
    from defnet_core.data.datasets import ApmDataset
    encoded = encode_pairs(models["vae"], ApmDataset(train, image_size=32), batch_size=8)
    plan = roadmap.plan(encoded["z_before"][0], encoded["z_after"][0], rng=0)
    assert plan.chosen[0] == plan.start_node and plan.chosen[-1] == plan.goal_node
    assert plan.latents.shape == (len(plan.chosen), 16)
    subgoal = models["vae"].decode_to_height_maps(torch.as_tensor(plan.latents, dtype=torch.float32), 200)
    assert subgoal.shape == (len(plan.chosen), 200, 200) and torch.isfinite(subgoal).all()


def test_curves_have_one_row_per_epoch(trained_folder):
    for part in PARTS:
        rows = curve_rows(trained_folder, part)
        assert [int(row["epoch"]) for row in rows] == [1, 2]
        assert {"train_loss", "val_loss", "lr"} <= set(rows[0])
    vae_rows = curve_rows(trained_folder, "vae")
    assert {"train_recon", "val_kl", "train_action", "margin", "margin_gap"} <= set(vae_rows[0])
    # the VAE's learning rate decays from 1e-3 to 1e-5 over its 2 epochs (DeFNet)
    assert [float(row["lr"]) for row in vae_rows] == pytest.approx([1e-3, 1e-5])


def test_the_best_validation_epoch_is_the_kept_checkpoint(trained_folder):
    for part in PARTS:
        rows = curve_rows(trained_folder, part)
        best = min(range(len(rows)), key=lambda i: float(rows[i]["val_loss"]))
        extra = load_checkpoint(trained_folder / f"{part}.pt", part).extra
        assert extra["epoch"] == best + 1
        assert extra["validation"]["loss"] == pytest.approx(float(rows[best]["val_loss"]))


def test_validation_split_never_shares_an_episode_with_training(tiny_data, trained_folder):
    train, val = split_by_episode(load_index(tiny_data), 0.3, 0)
    for part_class, section in ((VAEPart, "vae"), (FlowNetPart, "flownet"), (PickNetPart, "picknet")):
        part = part_class(load_part_config(section))
        train_set, val_set = part.datasets(train, val, trained_folder, torch.device("cpu"))  # FlowNet: its VAE
        train_episodes, val_episodes = set(train_set.index.episode), set(val_set.index.episode)
        assert train_episodes and val_episodes
        assert not train_episodes & val_episodes
        assert train_episodes | val_episodes <= set(range(6))


# --- resume -----------------------------------------------------------------------------------------

def test_resume_continues_from_the_last_epoch(tiny_data, tiny_config, tmp_path):
    resumed, straight = tmp_path / "resumed", tmp_path / "straight"
    train_part("vae", tiny_data, resumed, tiny_config, {"epochs": 1}, progress=False)
    first_row = curve_rows(resumed, "vae")[0]
    record = train_part("vae", tiny_data, resumed, tiny_config, {"epochs": 3}, resume=True, progress=False)
    assert record["epochs"] == 3 and card(resumed)["vae"]["epochs"] == 3
    rows = curve_rows(resumed, "vae")
    assert [int(row["epoch"]) for row in rows] == [1, 2, 3]
    assert rows[0] == first_row  # epoch 1 was not run again
    assert load_checkpoint(resumed / "vae_last.pt", "vae").extra["epoch"] == 3

    # the same as 3 epochs in one go: weights, optimiser, RNG, margin and batch order all carried over
    train_part("vae", tiny_data, straight, tiny_config, {"epochs": 3}, progress=False)
    a = load_checkpoint(resumed / "vae_last.pt", "vae").state_dict
    b = load_checkpoint(straight / "vae_last.pt", "vae").state_dict
    for name in a:
        assert torch.allclose(a[name].float(), b[name].float(), atol=1e-6), name
    assert float(curve_rows(straight, "vae")[2]["val_loss"]) == pytest.approx(float(rows[2]["val_loss"]))


def test_a_seeded_run_repeats_its_weights_to_the_bit_on_one_host(tiny_data, tiny_config, tmp_path):
    # what the record's "host" is there for: another CPU or thread count need not repeat them
    for name in ("first", "second"):
        record = train_part("vae", tiny_data, tmp_path / name, tiny_config, {"epochs": 1}, progress=False)
        assert record["host"]["threads"] == torch.get_num_threads()
    a = load_checkpoint(tmp_path / "first" / "vae.pt", "vae").state_dict
    b = load_checkpoint(tmp_path / "second" / "vae.pt", "vae").state_dict
    assert a.keys() == b.keys() and all(torch.equal(a[name], b[name]) for name in a)


def test_resume_refuses_a_changed_config(scratch_folder, tiny_data, tiny_config):
    with pytest.raises(TrainingError, match=r"vae_last\.pt: cannot resume: lr 0\.001 in checkpoint, 0\.002 requested"):
        train_part("vae", tiny_data, scratch_folder, tiny_config, {"epochs": 3, "lr": 0.002}, resume=True, progress=False)


def test_resume_refuses_a_changed_model_config_naming_the_file(scratch_folder, tiny_data, tiny_config, tmp_path):
    other = tmp_path / "other.yaml"
    config = yaml.safe_load(tiny_config.read_text())
    config["vae"]["model"]["widths"] = [4, 8, 8, 16]
    other.write_text(yaml.safe_dump(config))
    with pytest.raises(CheckpointError, match=r"vae_last\.pt: widths \[4, 8, 8, 8\] in checkpoint, \[4, 8, 8, 16\] requested"):
        train_part("vae", tiny_data, scratch_folder, other, {"epochs": 3}, resume=True, progress=False)


def test_resume_refuses_other_data(scratch_folder, tiny_data, tiny_config, tmp_path):
    fewer = tmp_path / "fewer"
    fewer.mkdir()
    for shard in sorted(tiny_data.glob("shard_*.h5")):
        (fewer / shard.name).write_bytes(shard.read_bytes())
    (fewer / "shard_00001.h5").unlink()
    (fewer / "shard_00002.h5").write_bytes((tiny_data / "shard_00001.h5").read_bytes())  # same data, other name
    with pytest.raises(TrainingError, match=r"cannot resume: trained on data sha256:\w+\+vae-sha256:\w+, .* now give sha256:"):
        train_part("flownet", fewer, scratch_folder, tiny_config, {"epochs": 3}, resume=True, progress=False)


def test_resume_without_a_last_checkpoint_says_so(tiny_data, tiny_config, tmp_path):
    with pytest.raises(TrainingError, match=r"picknet_last\.pt: nothing to resume"):
        train_part("picknet", tiny_data, tmp_path, tiny_config, resume=True, progress=False)


def test_a_different_split_in_the_same_folder_is_refused(scratch_folder, tiny_data, tiny_config):
    with pytest.raises(TrainingError, match=r"model\.yaml: its parts were trained with split .*0\.3.*asks for .*0\.5"):
        train_part("picknet", tiny_data, scratch_folder, tiny_config, val_fraction=0.5, progress=False)


# --- FlowNet on decoded goals -----------------------------------------------------------------------

def flow_batch(tiny_data, size=4):
    from torch.utils.data import DataLoader

    from defnet_core.data.datasets import FlowDataset

    return next(iter(DataLoader(FlowDataset(load_index(tiny_data), augment_config=None), batch_size=size)))


def test_flownet_sees_the_vaes_reconstruction_of_the_chosen_goals(trained_folder, tiny_data):
    inputs = flow_batch(tiny_data)["input"]
    vae = load_vae(trained_folder)
    with torch.no_grad():
        decoded = vae.decode_to_height_maps(vae.encode(inputs[:, 1])[0], 200)
    part = FlowNetPart(load_part_config("flownet", overrides={"decoded_goal_probability": 1.0}))
    part.vae = vae
    trained_on = part.with_decoded_goals(inputs, training=True)  # p = 1: every goal
    torch.testing.assert_close(trained_on[:, 0], inputs[:, 0])  # the current observation is left as it is
    torch.testing.assert_close(trained_on[:, 1], decoded)
    assert not torch.allclose(decoded, inputs[:, 1])
    validated_on = part.with_decoded_goals(inputs, training=False)  # every second goal
    torch.testing.assert_close(validated_on[[0, 2], 1], inputs[[0, 2], 1])
    torch.testing.assert_close(validated_on[[1, 3], 1], decoded[[1, 3]])
    torch.testing.assert_close(inputs, flow_batch(tiny_data)["input"])  # the batch itself is not changed


def test_flownet_can_see_the_decoded_node_nearest_each_chosen_goal(trained_folder, tiny_data):
    inputs = flow_batch(tiny_data)["input"]
    vae, roadmap = load_vae(trained_folder), Roadmap.load(trained_folder / "lsr.npz")
    with torch.no_grad():
        nodes = [roadmap.nearest_node(z) for z in vae.encode(inputs[:, 1])[0].double().numpy()]
        node_images = vae.decode_to_height_maps(torch.as_tensor(roadmap.node_latents[nodes], dtype=torch.float32), 200)
    part = FlowNetPart(load_part_config("flownet", overrides={"decoded_goal_probability": 1.0, "decoded_goal": "node"}))
    part.vae = vae
    part.roadmap = roadmap
    trained_on = part.with_decoded_goals(inputs, training=True)
    torch.testing.assert_close(trained_on[:, 0], inputs[:, 0])
    torch.testing.assert_close(trained_on[:, 1], node_images)
    assert "+lsr-sha256:" in part.fingerprint("sha256:data", trained_folder)


def test_flownet_on_node_goals_needs_the_folders_roadmap(scratch_folder, tiny_data, tiny_config, tmp_path):
    (scratch_folder / "lsr.npz").unlink()
    other = tmp_path / "node.yaml"
    config = yaml.safe_load(tiny_config.read_text())
    config["flownet"]["decoded_goal"] = "node"
    other.write_text(yaml.safe_dump(config))
    with pytest.raises(TrainingError, match=r"flownet: decoded_goal node trains on the folder's roadmap nodes, but "
                                            r".*lsr\.npz: roadmap file not found; run `defnet build-lsr` first"):
        train_part("flownet", tiny_data, scratch_folder, other, progress=False)


def test_flownet_training_loss_weights_pixels_by_their_motion_when_configured(tiny_data):
    batch = flow_batch(tiny_data)
    predicts_zero = lambda inputs: torch.zeros_like(batch["flow"])  # noqa: E731  the error is |gt| itself
    settings = {"decoded_goal_probability": 0.0}
    plain, _ = FlowNetPart(load_part_config("flownet", overrides=settings)).batch_loss(predicts_zero, batch, True)
    weighted, _ = FlowNetPart(load_part_config("flownet", overrides={**settings, "motion_weight_px": 10.0})).batch_loss(
        predicts_zero, batch, True)
    speed = torch.linalg.vector_norm(batch["flow"], dim=1)
    mask = batch["mask"].reshape(speed.shape).to(speed.dtype)
    weight = mask * (1 + speed / 10.0)
    torch.testing.assert_close(plain, ((speed * mask).flatten(1).sum(1) / mask.flatten(1).sum(1)).mean())
    torch.testing.assert_close(weighted, ((weight * speed).flatten(1).sum(1) / weight.flatten(1).sum(1)).mean())
    assert float(weighted) > float(plain)  # zero predicted everywhere: the fast pixels, weighed more, err more


def test_flownet_on_decoded_goals_names_the_vae_it_learnt_from(trained_folder):
    # config/train.yaml decodes a quarter of the goals: the checkpoint's data names the VAE as well as the shards
    assert card(trained_folder)["flownet"]["data"]["fingerprint"].endswith(
        card(trained_folder)["apm"]["data"]["fingerprint"].split("+")[1])
    assert FlowNetPart(load_part_config("flownet", overrides={"decoded_goal_probability": 0.0})).fingerprint(
        "sha256:data", trained_folder) == "sha256:data"


# --- bad input --------------------------------------------------------------------------------------

def test_a_checkpoint_of_another_config_or_image_size_fails_naming_file_and_mismatch(trained_folder):
    with pytest.raises(CheckpointError, match=r"vae\.pt: image_size 32 in checkpoint, 64 requested"):
        load_model(trained_folder / "vae.pt", "vae", image_size=64)
    with pytest.raises(CheckpointError, match=r"flownet\.pt: widths \[2, 4, 4, 4, 4\] in checkpoint, \[8, 16, 32, 64, 128\]"):
        load_model(trained_folder / "flownet.pt", "flownet", config=load_part_config("flownet").model)
    with pytest.raises(CheckpointError, match=r"apm\.pt: holds a 'apm' model, 'vae' requested"):
        load_model(trained_folder / "apm.pt", "vae")


def test_a_model_of_another_image_size_than_the_data_is_refused(tiny_data, tiny_config, tmp_path):
    other = tmp_path / "other.yaml"
    config = yaml.safe_load(tiny_config.read_text())
    config["flownet"]["model"]["image_size"] = 136
    other.write_text(yaml.safe_dump(config))
    with pytest.raises(TrainingError, match=r"flownet: model\.image_size 136 px, but the data's height maps are 200 px"):
        train_part("flownet", tiny_data, tmp_path / "m", other, progress=False)


def test_the_apm_refuses_a_latent_size_other_than_the_vaes(scratch_folder, tiny_data, tiny_config, tmp_path):
    other = tmp_path / "other.yaml"
    config = yaml.safe_load(tiny_config.read_text())
    config["apm"]["model"]["latent_dim"] = 8
    other.write_text(yaml.safe_dump(config))
    with pytest.raises(TrainingError, match=r"apm: model\.latent_dim 8, but the VAE .* has latent_dim 16"):
        train_part("apm", tiny_data, scratch_folder, other, progress=False)


def test_the_apm_needs_a_trained_vae(tiny_data, tiny_config, tmp_path):
    with pytest.raises(CheckpointError, match=r"vae\.pt: checkpoint not found"):
        train_part("apm", tiny_data, tmp_path, tiny_config, progress=False)


def test_flownet_with_decoded_goals_needs_a_trained_vae(tiny_data, tiny_config, tmp_path):
    with pytest.raises(TrainingError, match=r"flownet: decoded_goal_probability 0\.25 trains on the folder's VAE "
                                            r"reconstructions, but .*vae\.pt: checkpoint not found; train the vae first"):
        train_part("flownet", tiny_data, tmp_path, tiny_config, progress=False)


def test_a_nan_loss_stops_training_naming_step_and_batch(tiny_data, tiny_config, scratch_folder, monkeypatch):
    import defnet_core.train.flownet as flownet_training

    calls = []
    real_loss = flownet_training.masked_epe_loss

    def loss_turning_nan(pred, target, mask, motion_weight_px):
        calls.append(1)
        loss = real_loss(pred, target, mask, motion_weight_px)
        return loss * float("nan") if len(calls) == 3 else loss

    monkeypatch.setattr(flownet_training, "masked_epe_loss", loss_turning_nan)
    # 7 training action pairs in batches of 2: 4 batches; the third loss (step 2, batch 2) is NaN
    with pytest.raises(NonFiniteLossError, match=r"flownet training loss \(epoch 1\) is nan at step 2, batch 2"):
        train_part("flownet", tiny_data, scratch_folder, tiny_config, {"batch_size": 2}, progress=False)


def test_missing_or_empty_data_folder_is_named(tiny_config, tmp_path):
    with pytest.raises(TrainingError, match=r"data folder '.*nowhere' does not exist"):
        train_part("vae", tmp_path / "nowhere", tmp_path / "m", tiny_config, progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(TrainingError, match=r"data folder '.*empty' holds no usable data: no shard_\*\.h5 file"):
        train_part("vae", tmp_path / "empty", tmp_path / "m", tiny_config, progress=False)
    (tmp_path / "empty" / "shard_00000.h5").write_bytes(b"not hdf5")
    with pytest.raises(TrainingError, match=r"holds no usable data: 1 shard file\(s\), none complete"):
        train_part("vae", tmp_path / "empty", tmp_path / "m", tiny_config, progress=False)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_cuda_asked_for_and_absent_is_a_clear_error(tiny_data, tiny_config, tmp_path):
    with pytest.raises(TrainingError, match=r"device 'cuda' requested but CUDA is not available"):
        train_part("vae", tiny_data, tmp_path, tiny_config, {"device": "cuda"}, progress=False)


def test_one_process_runs_with_the_distributed_code_path_off(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    processes, device = start_processes("cpu")
    assert processes == Processes(rank=0, world_size=1) and not processes.distributed and processes.is_main
    assert device == torch.device("cpu")
    values = torch.arange(3.0)
    assert gather(values, processes) is values


def test_build_lsr_refuses_a_single_state_with_the_reason(scratch_folder, tiny_data):
    vae = load_vae(scratch_folder)
    with torch.no_grad():  # every observation encodes to the same latent
        vae.to_mean.weight.zero_()
        vae.to_mean.bias.zero_()
    save_checkpoint(scratch_folder / "vae.pt", "vae", vae, "test")
    with pytest.raises(TrainingError, match=r"build-lsr on .*: cannot build a roadmap: all 44 latents are one single state"):
        build_lsr_from_config(tiny_data, scratch_folder)


def test_build_lsr_needs_a_folder_with_a_split(tiny_data, tmp_path):
    with pytest.raises(TrainingError, match=r"model\.yaml: no recorded train/validation split"):
        build_lsr_from_config(tiny_data, tmp_path)


# --- the command line ---------------------------------------------------------------------------------

def test_cli_build_lsr_rebuilds_and_records_the_command(scratch_folder, tiny_data, tiny_config, capsys):
    (scratch_folder / "lsr.npz").unlink()
    assert main(["build-lsr", "--data", str(tiny_data), "--model", str(scratch_folder), "--config", str(tiny_config)]) == 0
    assert "nodes" in capsys.readouterr().out
    assert Roadmap.load(scratch_folder / "lsr.npz").graph.number_of_edges() >= 1
    assert card(scratch_folder)["lsr"]["command"] == (f"defnet build-lsr --data {tiny_data} --model {scratch_folder} "
                                                      f"--config {tiny_config}")


def test_cli_train_reports_bad_input_in_one_line(tmp_path, capsys):
    assert main(["train", "vae", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("defnet train vae: error: data folder") and "nowhere" in err and "Traceback" not in err


def test_cli_train_records_the_exact_command(tiny_data, tiny_config, tmp_path, capsys):
    out = tmp_path / "m"
    argv = ["train", "picknet", "--data", str(tiny_data), "--out", str(out), "--config", str(tiny_config),
            "--epochs", "1", "--lr", "0.0002", "--seed", "3"]
    assert main(argv) == 0
    assert "picknet  ->" in capsys.readouterr().out
    record = card(out)["picknet"]
    assert record["command"] == "defnet " + " ".join(argv)
    assert record["epochs"] == 1 and record["config"]["lr"] == 0.0002 and record["config"]["seed"] == 3
