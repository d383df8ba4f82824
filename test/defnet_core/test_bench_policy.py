"""bench policy's timing helpers (what they call and in which order; never how fast)."""

import numpy as np
import torch

from defnet_core.bench_policy import (_step_taking_goal_place, _timed_side_by_side, random_models, synthetic_observations,
                                      synthetic_roadmap)
from defnet_core.policy import DeFNetPolicy, PolicyConfig
from defnet_core.workspace import WorkspaceConfig

TINY = {"vae": {"image_size": 32, "latent_dim": 4, "widths": (4, 8, 8, 8), "fc_dim": 16},
        "flownet": {"widths": (2, 4, 4, 4, 4)}, "picknet": {"channels": 4}, "apm": {"latent_dim": 4, "hidden": (16,)}}


def test_side_by_side_timing_takes_one_call_of_each_in_turn():
    calls = []
    times = _timed_side_by_side({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, repeats=3)
    assert calls == ["a", "b", "a", "b", "a", "b"]
    assert sorted(times) == ["a", "b"] and all(ms.shape == (3,) and (ms >= 0).all() for ms in times.values())


def test_the_goal_place_step_places_by_the_goal_flow():
    models = random_models(TINY, seed=0)
    workspace = WorkspaceConfig.load()
    start, goal = synthetic_observations(workspace.image_size_px)
    with torch.inference_mode():
        z_start, z_goal = models["vae"].eval().encode(torch.from_numpy(np.stack([start.height, goal.height])))[0].numpy()
    roadmap = synthetic_roadmap(z_start.astype(np.float64), z_goal.astype(np.float64), nodes=8)  # hops apart
    policy = DeFNetPolicy(models["vae"], models["flownet"], models["picknet"], roadmap,
                          PolicyConfig(min_action_px=0.0), workspace)
    calls = []
    act_from_pick = policy.act_from_pick
    policy.act_from_pick = lambda *args: calls.append(args) or act_from_pick(*args)
    _step_taking_goal_place(policy, start, goal)
    assert len(calls) == 1  # the one FlowNet pass towards the goal image, as an intermediate fold left alone
