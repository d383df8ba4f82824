"""Held-out quality figures: hand-built cases with known answers, and the tiny trained folder."""

import numpy as np
import pytest
import torch

from defnet_core.data.datasets import FlowDataset, split_by_episode
from defnet_core.data.shards import ShardReader
from defnet_core.lsr import LSRConfig, build_roadmap
from defnet_core.train.model_dir import load_index
from defnet_core.train.quality import (EpisodeStates, episode_states, flow_errors_px, held_out_quality,
                                       pick_error_summary, plan_quality)

THRESHOLD = 0.0055


@pytest.fixture(scope="module")
def validation(tiny_data):
    return split_by_episode(load_index(tiny_data), 0.3, 0)[1]


def test_a_perfect_flow_has_zero_end_point_error_and_a_3_4_offset_five(validation):
    dataset = FlowDataset(validation, augment_config=None)
    assert flow_errors_px(lambda batch: batch["flow"], dataset, batch_size=3)["epe"] == 0.0
    offset = torch.tensor([3.0, 4.0])[None, :, None, None]
    assert flow_errors_px(lambda batch: batch["flow"] + offset * batch["mask"][:, None], dataset)["epe"] == pytest.approx(5.0)


def test_place_error_is_pick_plus_the_flow_the_policy_reads_against_the_recorded_place():
    dataset = [{"input": torch.zeros(2, 20, 20), "flow": torch.zeros(2, 20, 20), "mask": torch.ones(20, 20)}
               for _ in range(2)]
    flow = torch.zeros(2, 20, 20)
    flow[:, 5, 4] = torch.tensor([3.0, 4.0])  # at pixel (u 4, v 5)
    flow[:, 5, 6] = torch.tensor([6.0, 8.0])  # and 2 px to its right
    actions = [[4.2, 4.8, 7.2, 8.8],  # pick rounds to (4, 5): place (7.2, 8.8), right
               [4.0, 5.0, 7.0, 14.0]]  # recorded place 5 px further in v than the flow at the pick says
    predict = lambda batch: flow.expand(len(batch["input"]), -1, -1, -1)  # noqa: E731
    errors = flow_errors_px(predict, dataset, actions, batch_size=1)
    assert errors["place"] == pytest.approx(5 / 2)
    # reach along the fold: (3, 4) of (3, 4) is 1; of (3, 9) it is (9 + 36) / 90 = 0.5
    assert errors["reach"] == pytest.approx(0.75)
    # both folds go right and down the image (+u, +v)
    assert errors["reach_by_direction"] == pytest.approx({"down_right": 0.75})
    # a fold up and left, (-3, -4) from the same pick, against the flow (3, 4): reach -1
    up_left = flow_errors_px(predict, dataset, [[4.0, 5.0, 7.0, 9.0], [4.0, 5.0, 1.0, 1.0]])
    assert up_left["reach_by_direction"] == pytest.approx({"down_right": 1.0, "up_left": -1.0})
    # within 2 px of the pick the largest flow is (6, 8): places (10.2, 12.8) and (10, 13), 5 and
    # sqrt(10) px off; reach 50 / 25 = 2 and 90 / 90 = 1
    errors = flow_errors_px(predict, dataset, actions, place_radius_px=2.0)
    assert errors["place"] == pytest.approx((5 + 10 ** 0.5) / 2) and errors["reach"] == pytest.approx(1.5)
    # the cloth mask, as the policy applies it, hides the pixel on the right: the flow at the pick again
    cloth = np.ones((2, 20, 20), bool)
    cloth[:, 5, 6] = False
    errors = flow_errors_px(predict, dataset, actions, cloth_masks=cloth, place_radius_px=2.0)
    assert errors["place"] == pytest.approx(5 / 2) and errors["reach"] == pytest.approx(0.75)
    # the place gain scales the flow read: 2 x (3, 4) = (6, 8), places (10.2, 12.8) and (10, 13) again
    errors = flow_errors_px(predict, dataset, actions, place_gain=2.0)
    assert errors["place"] == pytest.approx((5 + 10 ** 0.5) / 2) and errors["reach"] == pytest.approx(1.5)


def test_pick_error_summary_by_hand():
    summary = pick_error_summary([[0, 0], [3, 4], [20, 0]], [[0, 0], [0, 0], [0, 0]])
    assert summary == pytest.approx({"pick_error_px_mean": 25 / 3, "pick_error_px_median": 5.0,
                                     "pick_within_10px": 2 / 3})
    with pytest.raises(ValueError, match=r"picks must be two \(N, 2\) arrays"):
        pick_error_summary(np.zeros((2, 2)), np.zeros((3, 2)))


def _constant_maps(values, size=8):
    return np.asarray(values, dtype=np.float32)[:, None, None] * np.ones((1, size, size), dtype=np.float32)


def test_plan_quality_on_a_hand_built_chain():
    """States 0, 10, 20 (latent = mean height in mm) chained by action pairs, and 100 -> 110 apart."""
    z0 = np.array([[0.0], [10.0], [100.0], [0.0], [10.0], [20.0]])
    z1 = np.array([[10.0], [20.0], [110.0], [0.1], [10.1], [20.1]])
    roadmap = build_roadmap(z0, z1, [1, 1, 1, 0, 0, 0], LSRConfig(tau=1.0))
    assert roadmap.graph.number_of_nodes() == 5 and roadmap.num_components == 2

    def encode(heights):
        return heights.mean(axis=(1, 2))[:, None] * 1000.0

    def decode(latents):
        return _constant_maps(latents[:, 0] / 1000.0)

    full, half = np.ones((8, 8), bool), np.zeros((8, 8), bool)
    half[:4] = True
    chain = EpisodeStates(0, _constant_maps([0.0, 0.01, 0.02]), np.stack([~full, half, full]))
    skip = EpisodeStates(1, _constant_maps([0.0, 0.02]), np.stack([~full, full]))  # one fold, two hops: wrong
    apart = EpisodeStates(2, _constant_maps([0.0, 0.11]), np.stack([~full, full]))  # no path
    figures = plan_quality(encode, decode, roadmap, [chain, skip, apart], THRESHOLD)
    assert figures["plans"] == 4 and figures["no_path"] == 1
    assert figures["plan_length_right"] == 0.5
    assert figures["plan_length_right_by_folds"] == pytest.approx({1: 1 / 3, 2: 1.0})
    # the chain's sub-goals: k=1 -> [state 1: IoU 0.5]; k=2 -> [state 1: 0.5, state 2: 1.0]
    assert figures["subgoals"] == 3 and figures["subgoal_iou"] == pytest.approx(2 / 3)
    assert figures["subgoal_iou_intermediate"] == 0.5 and figures["subgoal_iou_drawn_path"] == pytest.approx(2 / 3)
    assert figures["subgoal_iou_intermediate_sharpened"] == 0.5  # sharpen_m 0: as decoded
    assert figures["episode_order_among_shortest_paths"] == 1.0


def test_the_sharpened_figure_takes_the_intermediate_sub_goals_as_the_policy_hands_them_over():
    """The chain 0 -> 10 -> 20 of the test above; the episode's state 1 has its top half 20 mm high
    (mean 10 mm: node 10), its goal the top half 35 mm and the bottom half 5 mm (mean 20 mm: node 20)."""
    z0 = np.array([[0.0], [10.0], [0.0], [10.0], [20.0]])
    z1 = np.array([[10.0], [20.0], [0.1], [10.1], [20.1]])
    roadmap = build_roadmap(z0, z1, [1, 1, 0, 0, 0], LSRConfig(tau=1.0))

    def encode(heights):
        return heights.mean(axis=(1, 2))[:, None] * 1000.0

    def decode(latents):
        return _constant_maps(latents[:, 0] / 1000.0)

    heights = np.zeros((3, 8, 8), np.float32)
    heights[1, :4], heights[2, :4], heights[2, 4:] = 0.02, 0.035, 0.005
    episode = EpisodeStates(0, heights, heights > THRESHOLD)  # masks: empty, top half, top half
    figures = plan_quality(encode, decode, roadmap, [episode], THRESHOLD, sharpen_m=0.006)
    assert figures["plan_length_right_by_folds"] == {1: 1.0, 2: 1.0}
    # node 10 decodes to 10 mm everywhere: its mask is the whole image against the true top half, IoU 0.5;
    # sharpened, its bottom half lies 5 mm from the goal's 5 mm and takes it, under the 5.5 mm
    # threshold: its mask is the top half, IoU 1 (the start's 0 mm is 10 mm away everywhere)
    assert figures["subgoal_iou_intermediate"] == 0.5
    assert figures["subgoal_iou_intermediate_sharpened"] == 1.0
    # the last nodes stay as decoded: k=1 node 10 (0.5), k=2 node 10 (0.5) and node 20 (20 mm, 0.5)
    assert figures["subgoals"] == 3 and figures["subgoal_iou"] == 0.5


def test_sub_goals_are_compared_along_the_episodes_own_fold_order():
    """Two corners, A (top half) and B (bottom half), folded in either order: start -> A -> both and
    start -> B -> both are the two shortest paths. The episode folded B first."""
    def encode(heights):  # latent = (height of the top half, of the bottom half), mm
        return np.stack([heights[:, :4].mean(axis=(1, 2)), heights[:, 4:].mean(axis=(1, 2))], axis=1) * 1000.0

    def decode(latents):
        heights = np.zeros((len(latents), 8, 8), dtype=np.float32)
        heights[:, :4], heights[:, 4:] = latents[:, :1, None] / 1000.0, latents[:, 1:, None] / 1000.0
        return heights

    start, a, b, both = [0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]
    z0 = np.array([start, start, a, b, start, a, b, both])
    z1 = np.array([a, b, both, both, start, a, b, both]) + np.array([[0.0]] * 4 + [[0.1]] * 4)
    roadmap = build_roadmap(z0, z1, [1, 1, 1, 1, 0, 0, 0, 0], LSRConfig(tau=1.0))
    heights = decode(np.array([start, b, both]))
    episode = EpisodeStates(0, heights, heights > THRESHOLD)
    drawn = set()
    for seed in range(8):
        figures = plan_quality(encode, decode, roadmap, [episode], THRESHOLD, seed=seed)
        assert figures["plan_length_right_by_folds"] == {1: 1.0, 2: 1.0}
        # k=1: [B: 1.0]; k=2 along B first: [B: 1.0, both: 1.0], whichever order the seed drew
        assert figures["subgoals"] == 3 and figures["subgoal_iou"] == 1.0 and figures["subgoal_iou_intermediate"] == 1.0
        assert figures["episode_order_among_shortest_paths"] == 1.0
        drawn.add(figures["subgoal_iou_drawn_path"])
    # a draw of A first scores the A node against the B mask: IoU 0, so (1 + 0 + 1) / 3
    assert sorted(drawn) == pytest.approx([2 / 3, 1.0])


def test_episode_states_follow_the_action_pairs(validation):
    episodes = episode_states(validation)
    actions = validation.actions_only()
    assert sorted(e.episode for e in episodes) == sorted(np.unique(validation.episode).tolist())
    assert sum(e.n_folds for e in episodes) == len(actions)
    # state k (k >= 1, the after-state of fold k) is the before-state of fold k + 1
    for item in range(len(actions)):
        with ShardReader(actions.shard_paths[actions.shard[item]]) as reader:
            row = int(actions.row[item])
            step, before = int(reader.read("step", row)), reader.read("obs_before", row)
        states = next(e for e in episodes if e.episode == actions.episode[item])
        assert np.array_equal(states.heights[step], before.astype(np.float32))
    for states in episodes:
        assert states.heights.shape == (states.n_folds + 1, 200, 200) and states.masks.dtype == bool


def test_a_bad_place_radius_is_named_before_any_work(trained_folder, tiny_data, capsys):
    from defnet_core.cli import main

    assert main(["quality", "--model", str(trained_folder), "--data", str(tiny_data), "--place-radius-px", "-1"]) == 2
    assert "place_radius_px must be a finite number >= 0 px, got -1.0" in capsys.readouterr().err
    assert main(["quality", "--model", str(trained_folder), "--data", str(tiny_data), "--place-gain", "0"]) == 2
    assert "place_gain must be a finite number > 0, got 0.0" in capsys.readouterr().err
    assert main(["quality", "--model", str(trained_folder), "--data", str(tiny_data), "--sharpen-subgoals-m", "0.5"]) == 2
    assert "sharpen_subgoals_m must be a number in [0, 0.05) m, got 0.5" in capsys.readouterr().err


def test_held_out_quality_of_the_tiny_model(trained_folder, tiny_data, validation):
    figures = held_out_quality(trained_folder, tiny_data)
    assert figures["data"]["val_episodes"] == len(np.unique(validation.episode))
    assert figures["data"]["val_action_pairs"] == len(validation.actions_only()) == 6
    assert figures["mask_threshold_m"] == THRESHOLD  # config/camera.yaml: 5 sigma + half a quantisation step
    assert figures["flownet_epe_px"] > 0 and figures["flownet_epe_px_decoded_goal"] > 0
    assert figures["place_error_px_mean"] >= 0 and figures["place_error_px_mean_decoded_goal"] >= 0
    assert all(isinstance(figures[f"place_reach{suffix}"], float) for suffix in ("", "_decoded_goal", "_node_goal"))
    assert figures["flownet_epe_px_node_goal"] > 0 and figures["place_error_px_mean_node_goal"] >= 0
    assert 0 <= figures["pick_error_px_median"] <= 200 * np.sqrt(2) and 0 <= figures["pick_within_10px"] <= 1
    assert figures["place_radius_px"] == 4.0  # the place as the shipped policy reads it
    assert figures["place_gain"] == 1.0
    assert figures["sharpen_subgoals_m"] == 0.003  # the sub-goals as the shipped policy sharpens them
    assert figures["plans"] == len(validation.actions_only())  # one per (episode, k)
    assert 0 <= figures["plan_length_right"] <= 1
    assert set(figures["plan_length_right_by_folds"]) <= {1, 2, 3, 4}
    assert figures["subgoal_iou"] is None or 0 <= figures["subgoal_iou"] <= 1


def test_quality_verb_prints_the_same_figures(trained_folder, tiny_data, capsys):
    import json

    from defnet_core.cli import main as defnet

    assert defnet(["quality", "--model", str(trained_folder), "--data", str(tiny_data), "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["data"]["val_action_pairs"] == 6 and "plan_length_right" in figures
