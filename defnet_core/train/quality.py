"""Held-out quality of a trained model folder (issue 3, item 11), on the folder's validation split.

- FlowNet: mean end-point error in pixels on the cloth pixels (the masked EPE of the loss, per
  action pair, averaged over the validation action pairs), no augmentation; and the place FlowNet
  gives at the recorded pick, read as the policy reads it (PolicyConfig.place_radius_px,
  models/picknet.py flow_at_pick, times PolicyConfig.place_gain; the flow averaged over mirror
  flips with PolicyConfig.flip_average), against the recorded place, mean pixels, and the reach.
  All also with the goal replaced by its VAE reconstruction (``_decoded_goal``) and by the decoded
  roadmap node nearest to its latent (``_node_goal``): the policy's intermediate sub-goals are
  decoded nodes (policy.py, train/flownet.py).
- PickNet: on the ground-truth flow, the pick as the policy takes it (the heatmap's peak snapped to
  the nearest cloth pixel, models/picknet.py pick_and_place_from_flow) against the recorded pick:
  mean and median distance in pixels and the share within 10 px.
- Plans: for every validation episode with states s_0 .. s_n (s_0 the flat start, s_k the state
  after k folds), the roadmap's plan from the latent of s_0 to that of s_k; its length (hops) is
  right when it is k. Reported overall and by k (the goal tiers are 1-4 folds).
- Sub-goals: for every plan of the right length, the decoded node i (i = 1 .. k) against the true
  mask of s_i: IoU of the decoded height map thresholded at the observation's mask threshold
  (perception: cloth = height above it) with the recorded mask. A plan of the right length may
  fold in another order than the episode did (all corners in: 4! orders, each a shortest path); its
  sub-goals are then states the episode never passed through, with no true mask to compare with.
  So the shortest path compared is the episode's own order where the roadmap has it: the one whose
  node i is the node of s_i at the most positions, the seeded draw on a tie
  (``episode_order_path``). Also reported: the intermediate nodes alone (i < k; the policy's last
  sub-goal is the goal image itself, not its node), the intermediate nodes as the policy hands them
  to the FAM (sharpened with the start s_0 and the goal s_k, PolicyConfig.sharpen_subgoals_m,
  policy.sharpen_subgoal), and the seeded draw's nodes, order mismatches and all.

The split is the one recorded in model.yaml: episodes no part was trained on.
"""

from __future__ import annotations

import functools
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from defnet_core.data.datasets import FlowDataset, PickDataset, TransitionIndex, split_by_episode
from defnet_core.data.shards import ShardReader
from defnet_core.lsr import NoPathError, Roadmap
from defnet_core.metrics import mask_iou
from defnet_core.models.checkpoint import load_model
from defnet_core.models.flownet import flip_averaged_flow, masked_epe_loss
from defnet_core.models.picknet import flow_at_pick, pick_and_place_from_flow
from defnet_core.policy import PolicyConfig, sharpen_subgoal
from defnet_core.train.encode import decoded_nearest_nodes, load_vae
from defnet_core.train.flownet import check_image_size
from defnet_core.train.loop import resolve_device
from defnet_core.train.model_dir import ROADMAP_FILE, TrainingError, load_index, part_path, read_column, recorded_split

PICK_WITHIN_PX = 10.0  # issue 3's target: picks within 10 px
FOLD_QUADRANTS = ("up_left", "up_right", "down_left", "down_right")  # of a fold's image direction, up = -v


@dataclass
class EpisodeStates:
    """The states an episode passed through: ``heights`` (n+1, H, W) metres, ``masks`` (n+1, H, W) bool;
    state 0 is the start, state k the state after k folds."""

    episode: int
    heights: np.ndarray
    masks: np.ndarray

    @property
    def n_folds(self) -> int:
        return len(self.heights) - 1


def episode_states(index: TransitionIndex) -> list[EpisodeStates]:
    """The state sequences of the episodes of ``index``, from their action pairs in step order
    (an action pair's before-state is its predecessor's after-state). Episodes without action pairs
    or whose steps have a gap (a fold the generator dropped) are left out."""
    actions = index.actions_only()
    steps = read_column(actions, "step")
    episodes = []
    for episode in np.unique(actions.episode):
        rows = np.flatnonzero(actions.episode == episode)
        rows = rows[np.argsort(steps[rows])]
        if not np.array_equal(steps[rows], np.arange(len(rows))):
            continue
        heights, masks = [], []
        for position, item in enumerate(rows):
            with ShardReader(actions.shard_paths[actions.shard[item]]) as reader:
                row = int(actions.row[item])
                if position == 0:
                    heights.append(reader.read("obs_before", row))
                    masks.append(reader.read("mask_before", row))
                heights.append(reader.read("obs_after", row))
                masks.append(reader.read("mask_after", row))
        episodes.append(EpisodeStates(int(episode), np.asarray(heights, dtype=np.float32), np.asarray(masks, dtype=bool)))
    return episodes


@torch.no_grad()
def flow_errors_px(predict: Callable[[dict], torch.Tensor], dataset: Dataset, actions_px=None, cloth_masks=None,
                   place_radius_px: float = 0.0, batch_size: int = 32, place_gain: float = 1.0) -> dict:
    """One pass of ``predict(batch) -> flow`` over the ``input`` / ``flow`` / ``mask`` samples of a
    FlowDataset: ``epe``, the mean over the samples of the masked end-point error (px); and with
    ``actions_px`` (N, 4) pick u, v, place u, v of the samples in order, the place the policy reads
    at the recorded pick (the flow masked with ``cloth_masks`` (N, H, W) where given, as the policy
    masks it, then picknet.flow_at_pick with ``place_radius_px``, times ``place_gain``): ``place``,
    the mean distance (px) between pick + that flow and the recorded place, and ``reach``, the mean
    share of the recorded fold's length that flow covers along the fold (1: as far, below 1: the
    place falls short; folds shorter than 1 px left out), and ``reach_by_direction``, the same mean
    per quadrant of the fold's image direction (``up_left`` .. ``down_right``; up = v decreasing)
    (else None). A FlowNet that learnt a direction of its own shows there; the validation goals
    mirror the evaluation's, so such a bias moves the two apart (BENCHMARKS.md, "Place gain and
    the FlowNet's direction")."""
    actions_px = None if actions_px is None else np.asarray(actions_px, dtype=np.float64)
    total, count, place_errors, reaches = 0.0, 0, [], []
    reaches_by_quadrant: dict[str, list[float]] = defaultdict(list)
    for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False):
        flow = predict(batch)
        total += float(masked_epe_loss(flow, batch["flow"], batch["mask"])) * len(batch["flow"])
        count += len(batch["flow"])
        if actions_px is not None:
            for sample in flow.double().numpy():
                i = len(place_errors)
                pick, place = actions_px[i, :2], actions_px[i, 2:]
                if cloth_masks is not None:
                    sample = sample * np.asarray(cloth_masks[i], dtype=bool)
                at_pick = place_gain * flow_at_pick(sample, np.rint(pick).astype(int), place_radius_px)
                fold = place - pick
                place_errors.append(float(np.linalg.norm(pick + at_pick - place)))
                if np.linalg.norm(fold) >= 1.0:
                    reaches.append(float(at_pick @ fold / (fold @ fold)))
                    quadrant = ("up" if fold[1] < 0 else "down") + ("_left" if fold[0] < 0 else "_right")
                    reaches_by_quadrant[quadrant].append(reaches[-1])
    if actions_px is not None and len(place_errors) != len(actions_px):
        raise ValueError(f"{len(actions_px)} actions for {len(place_errors)} samples")
    return {"epe": total / count, "place": float(np.mean(place_errors)) if actions_px is not None else None,
            "reach": float(np.mean(reaches)) if reaches else None,
            "reach_by_direction": {quadrant: float(np.mean(reaches_by_quadrant[quadrant]))
                                   for quadrant in FOLD_QUADRANTS if quadrant in reaches_by_quadrant} if reaches else None}


def pick_error_summary(pred_uv, true_uv, within_px: float = PICK_WITHIN_PX) -> dict:
    """Mean and median pixel distance between predicted and true picks, and the share within ``within_px``."""
    pred_uv, true_uv = np.asarray(pred_uv, dtype=np.float64), np.asarray(true_uv, dtype=np.float64)
    if pred_uv.shape != true_uv.shape or pred_uv.ndim != 2 or pred_uv.shape[1] != 2 or len(pred_uv) == 0:
        raise ValueError(f"picks must be two (N, 2) arrays with N > 0, got {pred_uv.shape} and {true_uv.shape}")
    errors = np.linalg.norm(pred_uv - true_uv, axis=1)
    return {"pick_error_px_mean": float(errors.mean()), "pick_error_px_median": float(np.median(errors)),
            f"pick_within_{within_px:g}px": float(np.mean(errors <= within_px))}


@torch.no_grad()
def predicted_picks(picknet, dataset: PickDataset, cloth_masks: np.ndarray, batch_size: int = 32) -> np.ndarray:
    """(N, 2) picks the policy would take from PickNet's logits on the samples' flow."""
    picks = []
    for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False):
        logits = picknet(batch["flow"])
        for flow, logit in zip(batch["flow"], logits):
            mask = cloth_masks[len(picks)].astype(bool)
            picks.append(pick_and_place_from_flow(flow, logit, mask, min_action_px=0.0, config=picknet.config).pick_uv)
    return np.asarray(picks, dtype=np.float64)


def episode_order_path(paths: list[list[int]], state_nodes: list[int], drawn: list[int]) -> list[int]:
    """Of the shortest ``paths`` (node ids, start .. goal), the one whose intermediate node i is
    ``state_nodes[i]`` (the node of the episode's state s_i) at the most positions; ``drawn`` when it
    is among the best, else the first of them."""
    def matches(path):
        return sum(path[i] == state_nodes[i] for i in range(1, len(path) - 1))

    best = max(matches(path) for path in paths)
    return drawn if matches(drawn) == best else next(path for path in paths if matches(path) == best)


def plan_quality(encode: Callable[[np.ndarray], np.ndarray], decode: Callable[[np.ndarray], np.ndarray],
                 roadmap: Roadmap, episodes: list[EpisodeStates], mask_threshold_m: float, seed: int = 0,
                 sharpen_m: float = 0.0) -> dict:
    """Plan length right and sub-goal IoU (see the module's docstring) for ``encode(heights (B, H, W))
    -> latents (B, D)`` and ``decode(latents) -> heights (B, H, W)``; ``sharpen_m`` is the policy's
    sub-goal sharpening tolerance (0: the sharpened figure is the decoded one)."""
    rng = np.random.default_rng(seed)
    right_by_folds: dict[int, list[bool]] = defaultdict(list)
    ious, intermediate_ious, sharpened_ious, drawn_ious, in_order, multi_fold, no_path = [], [], [], [], 0, 0, 0

    def node_ious(images, states):  # image i - 1 (node i of the path) against the mask of state s_i
        return [mask_iou(image > mask_threshold_m, states.masks[i]) for i, image in enumerate(images, start=1)]

    def decoded_path(path):
        return decode(roadmap.node_latents[path[1:]])

    for states in episodes:
        latents = encode(states.heights)
        state_nodes = [roadmap.nearest_node(z) for z in latents]  # the node of every state s_0 .. s_n
        for k in range(1, states.n_folds + 1):
            try:
                plan = roadmap.plan(latents[0], latents[k], rng)
            except NoPathError:
                no_path += 1
                right_by_folds[k].append(False)
                continue
            right = len(plan.chosen) - 1 == k
            right_by_folds[k].append(right)
            if not right:
                continue
            path = episode_order_path(plan.paths, state_nodes, plan.chosen)
            decoded = decoded_path(path)
            path_ious = node_ious(decoded, states)
            ious += path_ious
            intermediate_ious += path_ious[:-1]
            # the intermediate nodes as the policy hands them to the FAM (its last sub-goal is the goal image)
            sharpened_ious += node_ious([sharpen_subgoal(image, states.heights[0], states.heights[k], sharpen_m)
                                         for image in decoded[:-1]], states)
            drawn_ious += path_ious if path == plan.chosen else node_ious(decoded_path(plan.chosen), states)
            if k >= 2:
                multi_fold += 1
                in_order += path[1:-1] == state_nodes[1:k]
    plans = sum(len(v) for v in right_by_folds.values())
    return {
        "plans": plans,
        "plan_length_right": float(np.mean([r for v in right_by_folds.values() for r in v])) if plans else None,
        "plan_length_right_by_folds": {k: float(np.mean(v)) for k, v in sorted(right_by_folds.items())},
        "no_path": no_path,
        "subgoals": len(ious),
        "subgoal_iou": float(np.mean(ious)) if ious else None,
        "subgoal_iou_intermediate": float(np.mean(intermediate_ious)) if intermediate_ious else None,
        "subgoal_iou_intermediate_sharpened": float(np.mean(sharpened_ious)) if sharpened_ious else None,
        "subgoal_iou_drawn_path": float(np.mean(drawn_ious)) if drawn_ious else None,
        # right-length plans of two or more folds with a shortest path through every intermediate state's node
        "episode_order_among_shortest_paths": in_order / multi_fold if multi_fold else None,
    }


def held_out_quality(model_dir, data_dir, mask_threshold_m: float | None = None, batch_size: int = 32,
                     device: str = "cpu", seed: int = 0, place_radius_px: float | None = None,
                     place_gain: float | None = None, flip_average: bool | None = None,
                     sharpen_subgoals_m: float | None = None) -> dict:
    """The figures of item 11 for the model folder ``model_dir`` on the validation split of ``data_dir``.
    ``mask_threshold_m`` defaults to the observation's (config/camera.yaml, perception.KinectConfig),
    ``place_radius_px``, ``place_gain`` and ``flip_average`` (the FAM's flow and place rule) and
    ``sharpen_subgoals_m`` (the FPM's sub-goal sharpening) to the shipped policy's (PolicyConfig)."""
    # the flow, place and sub-goals as the policy reads them; PolicyConfig checks the values before any work
    given = {"place_radius_px": place_radius_px, "place_gain": place_gain, "flip_average": flip_average,
             "sharpen_subgoals_m": sharpen_subgoals_m}
    policy = PolicyConfig(**{name: value for name, value in given.items() if value is not None})
    if mask_threshold_m is None:
        from defnet_core.perception import KinectConfig

        mask_threshold_m = KinectConfig.load().mask_threshold_m
    torch_device = resolve_device(device)
    split = recorded_split(model_dir)
    index = load_index(data_dir)
    _, val = split_by_episode(index, split.val_fraction, split.seed)
    val_actions = val.actions_only()
    if len(val_actions) == 0:
        raise TrainingError(f"the validation split {split} of {str(data_dir)!r} holds no action pair to measure on")
    data_size = index.workspace.image_size_px

    flownet, _ = load_model(part_path(model_dir, "flownet"), "flownet")
    picknet, _ = load_model(part_path(model_dir, "picknet"), "picknet")
    check_image_size("flownet", flownet.config.image_size, data_size)
    check_image_size("picknet", picknet.config.image_size, data_size)
    vae = load_vae(model_dir, torch_device)
    roadmap = Roadmap.load(Path(model_dir) / ROADMAP_FILE)
    flownet = flownet.to(torch_device)  # PickNet stays on the CPU: the pick is taken from numpy arrays

    figures = {"data": {"folder": str(data_dir), "split": {"val_fraction": split.val_fraction, "seed": split.seed},
                        "val_episodes": int(len(np.unique(val.episode))), "val_transitions": len(val),
                        "val_action_pairs": len(val_actions)},
               "mask_threshold_m": mask_threshold_m}

    flows = FlowDataset(val, augment_config=None)
    actions_px, cloth_masks = read_column(val_actions, "action_px"), read_column(val_actions, "mask_before")
    figures.update({name: getattr(policy, name) for name in given})
    flow_of = (lambda pairs: flip_averaged_flow(flownet, pairs)) if policy.flip_average else flownet

    node_goal = functools.partial(decoded_nearest_nodes, vae, roadmap)
    for suffix, goal in (("", None), ("_decoded_goal", vae.round_trip), ("_node_goal", node_goal)):
        @torch.no_grad()
        def predict(batch, goal=goal):
            inputs = batch["input"].to(torch_device)
            if goal is not None:
                inputs = torch.stack([inputs[:, 0], goal(inputs[:, 1]).to(inputs.dtype)], dim=1)
            return flow_of(inputs).cpu()

        errors = flow_errors_px(predict, flows, actions_px, cloth_masks, policy.place_radius_px, batch_size,
                                policy.place_gain)
        figures[f"flownet_epe_px{suffix}"], figures[f"place_error_px_mean{suffix}"] = errors["epe"], errors["place"]
        figures[f"place_reach{suffix}"] = errors["reach"]
        figures[f"place_reach_by_direction{suffix}"] = errors["reach_by_direction"]
    picks = predicted_picks(picknet, PickDataset(val, augment_config=None), cloth_masks, batch_size)
    figures.update(pick_error_summary(picks, actions_px[:, :2]))

    @torch.no_grad()
    def encode(heights: np.ndarray) -> np.ndarray:
        return vae.encode(torch.from_numpy(heights).to(torch_device))[0].double().cpu().numpy()

    @torch.no_grad()
    def decode(latents: np.ndarray) -> np.ndarray:
        z = torch.as_tensor(latents, dtype=torch.float32, device=torch_device)
        return vae.decode_to_height_maps(z, data_size).cpu().numpy()

    figures.update(plan_quality(encode, decode, roadmap, episode_states(val), mask_threshold_m, seed,
                                policy.sharpen_subgoals_m))
    return figures
