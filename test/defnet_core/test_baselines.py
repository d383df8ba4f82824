"""Every method of defnet eval on the simulated cell (9x9 towel) with a tiny random-weight model.

The roadmap runs flat -> one corner in -> two opposite corners in (the goal), as in test_policy.py;
the sim starts at the roadmap's flat state. Spies on the policy check what each method feeds the
FAM / APM: that is what tells the ablations apart.
"""

import dataclasses

import numpy as np
import pytest
import torch

from defnet_core.baselines import METHODS, Task, UnknownMethodError, check_methods, run_method
from defnet_core.bench_policy import random_models
from defnet_core.config import ConfigError
from defnet_core.eval.runner import SimEnv
from defnet_core.lsr import LSRConfig, build_roadmap
from defnet_core.policy import DeFNetPolicy, PolicyConfig
from defnet_core.workspace import WorkspaceConfig
from sim_bridge.cell import SimCell
from sim_bridge.goals import GoalLibrary
from sim_bridge.oracle import execute_goal, sim_config_for

TINY = {"vae": {"image_size": 32, "latent_dim": 4, "widths": (4, 8, 8, 8), "fc_dim": 16},
        "flownet": {"widths": (2, 4, 4, 4, 4)}, "picknet": {"channels": 4}, "apm": {"latent_dim": 4, "hidden": (16,)}}
START_SEED = 3
GOAL = GoalLibrary.load().get("opposite_corners_in")


@pytest.fixture(scope="module")
def env():
    torch.set_num_threads(1)
    config = sim_config_for(9)
    config = dataclasses.replace(config, gripper=dataclasses.replace(config.gripper, grasp_radius_m=0.03))
    cell = SimCell(config, seed=START_SEED)
    yield SimEnv(cell)
    cell.close()


@pytest.fixture(scope="module")
def states(env):
    env.cell.reset(START_SEED)
    run = execute_goal(env.cell, GOAL)
    return [run.start.observation] + [step.observation for step in run.steps]


class Spy:
    """Wraps a policy method, noting the arguments of every call."""

    def __init__(self, policy, name):
        self.calls, self.method = [], getattr(policy, name)
        setattr(policy, name, self)

    def __call__(self, *args):
        self.calls.append(args)
        return self.method(*args)


@pytest.fixture
def policy(states):
    """A fresh tiny policy per test (the spies patch it) over the flat -> one -> two corners roadmap."""
    models = random_models(TINY, seed=0)
    with torch.inference_mode():
        z = models["vae"].eval().encode(torch.from_numpy(np.stack([s.height for s in states])))[0].double().numpy()
    roadmap = build_roadmap(z[:2], z[1:], np.ones(2, dtype=int), LSRConfig(tau=1e-9))
    return DeFNetPolicy(models["vae"], models["flownet"], models["picknet"], roadmap, PolicyConfig(min_action_px=0.0),
                        WorkspaceConfig.load(), apm=models["apm"])


def run(name, env, states, policy, max_steps=4, seed=START_SEED):
    env.cell.reset(START_SEED)
    return run_method(name, env, Task(GOAL, states[2], max_steps, seed), policy)


def test_defnet_replans_after_every_action(env, states, policy):
    act = Spy(policy, "act")
    episode = run("defnet", env, states, policy, max_steps=2)
    assert len(episode.plans) >= len(episode.actions) >= 1
    for (observation, _), seen in zip(act.calls, episode.observations):
        assert observation is seen  # the FAM always starts from the newest observation


def test_defnet_no_iim_acts_on_the_plans_images_only(env, states, policy):
    act = Spy(policy, "act")
    episode = run("defnet_no_iim", env, states, policy)
    plan = episode.plans[0]
    assert len(episode.plans) == 1 and len(plan) == 2 and len(act.calls) == 2
    # an untrained decoder's sub-goal is cloth everywhere, so its grasp may miss the real towel
    assert (episode.stop_reason, len(episode.actions)) in {("sequence_done", 2), ("action_rejected", 1)}
    # a_0 = FAM(I_start, I_1), a_1 = FAM(I_1, I_goal): the second from the planned image, not a new observation
    assert act.calls[0][0] is episode.observations[0]
    assert np.array_equal(act.calls[0][1], plan.subgoal(0))
    assert np.array_equal(act.calls[1][0], plan.subgoal(0)) and act.calls[1][1] is states[2]


def test_defnet_no_iim_is_cut_at_max_steps(env, states, policy):
    episode = run("defnet_no_iim", env, states, policy, max_steps=1)
    assert episode.stop_reason == "max_steps" and len(episode.actions) == 1


def test_ffn_no_subgoals_acts_straight_on_the_goal(env, states, policy):
    act = Spy(policy, "act")
    episode = run("ffn_no_subgoals", env, states, policy, max_steps=2)
    assert episode.plans == [] and episode.stop_reason == "max_steps" and len(episode.actions) == 2
    assert all(goal is states[2] for _, goal in act.calls)
    assert [o for o, _ in act.calls] == episode.observations[:2]


def test_lsr_apm_uses_the_apm_on_the_next_latent(env, states, policy):
    apm = Spy(policy, "act_apm")
    episode = run("lsr_apm", env, states, policy, max_steps=1)
    assert episode.stop_reason == "max_steps" and len(episode.actions) == 1
    np.testing.assert_array_equal(apm.calls[0][1], episode.plans[0].subgoal_latents[0])
    u, v = episode.actions[0].pick_uv.astype(int)
    assert episode.observations[0].mask[v, u] == 255  # the APM's grasp is snapped onto the cloth


def test_oracle_executes_the_goals_folds(env, states):
    episode = run("oracle", env, states, None)
    assert episode.stop_reason == "sequence_done" and len(episode.actions) == GOAL.tier == 2
    assert len(episode.observations) == 3
    # the same start gives the same folds as the run that made the states
    np.testing.assert_allclose(episode.final_observation.height, states[2].height, atol=1e-6)


def test_random_takes_tier_many_seeded_actions(env, states):
    first, again = run("random", env, states, None, seed=11), run("random", env, states, None, seed=11)
    other = run("random", env, states, None, seed=12)
    assert len(first.actions) == GOAL.tier or first.stop_reason == "action_rejected"
    assert [a.pick_uv.tolist() for a in first.actions] == [a.pick_uv.tolist() for a in again.actions]
    assert first.actions[0].pick_uv.tolist() != other.actions[0].pick_uv.tolist()
    u, v = first.actions[0].pick_uv.astype(int)
    assert first.observations[0].mask[v, u] == 255


def test_unknown_method_names_list_the_known_ones(env, states):
    with pytest.raises(UnknownMethodError, match=r"unknown method\(s\) \['defnet_v2'\]; known: defnet, defnet_no_iim"):
        check_methods("defnet,defnet_v2")
    with pytest.raises(UnknownMethodError, match="known: " + ", ".join(METHODS)):
        run_method("nope", env, Task(GOAL, states[2], 1, 0), None)
    assert check_methods(" oracle , random ") == ["oracle", "random"]


def test_a_learned_method_without_a_model_is_an_error(env, states):
    with pytest.raises(ConfigError, match="method 'defnet' needs a model"):
        run_method("defnet", env, Task(GOAL, states[2], 1, 0), None)
