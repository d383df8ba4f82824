"""DeFNetPolicy and the IIM loop (defnet_core.iim.run_iim) on a tiny random-weight model, in the
simulator (9x9 towel).

The roadmap is built by lsr.build_roadmap over the latents of three real observations, flat ->
one corner in -> two corners in, so plans between them are known: two steps from flat to the
two-fold state, and the sim starts exactly at the roadmap's flat state (same seed, same frame).
"""

import dataclasses

import numpy as np
import pytest
import torch

from defnet_core.bench_policy import random_models
from defnet_core.config import ConfigError
from defnet_core.lsr import LSRConfig, Roadmap, build_roadmap
from defnet_core.models.flownet import flip_averaged_flow
from defnet_core.models.picknet import flow_at_pick
from defnet_core.perception import HeightMapObservation
from defnet_core.iim import STOP_REASONS, ActionRejected, kept_plan, run_iim
from defnet_core.policy import (Action, DeFNetPolicy, PolicyConfig, PolicyInputError, PolicyModelError,
                                fold_left_alone, sharpen_subgoal)
from defnet_core.workspace import WorkspaceConfig
from sim_bridge.cell import SimCell
from sim_bridge.goals import GoalLibrary
from sim_bridge.oracle import execute_goal, sim_config_for

TINY = {"vae": {"image_size": 32, "latent_dim": 4, "widths": (4, 8, 8, 8), "fc_dim": 16},
        "flownet": {"widths": (2, 4, 4, 4, 4)}, "picknet": {"channels": 4}, "apm": {"latent_dim": 4, "hidden": (16,)}}
START_SEED = 3


@pytest.fixture(scope="module")
def cell():
    torch.set_num_threads(1)
    config = sim_config_for(9)
    # 9x9 vertices lie 37.5 mm apart: a 30 mm grasp radius reaches a vertex from every cloth pixel
    config = dataclasses.replace(config, gripper=dataclasses.replace(config.gripper, grasp_radius_m=0.03))
    cell = SimCell(config, seed=START_SEED)
    yield cell
    cell.close()


@pytest.fixture(scope="module")
def states(cell):
    """Observations flat -> one corner in -> two opposite corners in, from the start of START_SEED."""
    cell.reset(START_SEED)
    run = execute_goal(cell, GoalLibrary.load().get("opposite_corners_in"))
    return [run.start.observation] + [step.observation for step in run.steps]


@pytest.fixture(scope="module")
def models():
    return random_models(TINY, seed=0)


def make_policy(models, roadmap, **config) -> DeFNetPolicy:
    return DeFNetPolicy(models["vae"], models["flownet"], models["picknet"], roadmap, PolicyConfig(**config),
                        WorkspaceConfig.load(), apm=models["apm"])


@pytest.fixture(scope="module")
def latents(models, states):
    return make_policy(models, _two_node_roadmap(4)).encode(np.stack([s.height for s in states]))


def _two_node_roadmap(dim):
    return Roadmap(np.stack([np.zeros(dim), np.ones(dim)]), np.ones(2), np.array([[0, 1]]), np.ones(1), {}, 0.0,
                   LSRConfig())


@pytest.fixture(scope="module")
def chain(latents):
    """flat - one corner - two corners; tau ~ 0 keeps every distinct latent its own node."""
    return build_roadmap(latents[:2], latents[1:], np.ones(2, dtype=int), LSRConfig(tau=1e-9))


def test_plan_is_the_roadmap_path_with_the_goal_image_last(models, chain, states, latents):
    policy = make_policy(models, chain, sharpen_subgoals_m=0.0)  # the sub-goals as decoded
    plan = policy.plan(states[0], states[2])
    assert plan.path == [chain.nearest_node(latents[0]), chain.nearest_node(latents[1]), chain.nearest_node(latents[2])]
    assert len(set(plan.path)) == 3 and plan.n_shortest_paths == 1 and len(plan) == 2
    # sub-goal 1: the decoded intermediate node; the last: the goal image itself
    np.testing.assert_allclose(plan.subgoal(0), policy.decode(chain.node_latents[plan.path[1]][None])[0])
    assert plan.subgoal(0).shape == (200, 200) and plan.subgoal(0).dtype == np.float32
    assert np.array_equal(plan.subgoal(1), states[2].height)
    assert plan.subgoals.shape == (2, 200, 200)
    fresh = policy.plan(states[0], states[2]).subgoals  # the intermediate nodes decoded in one batch
    np.testing.assert_allclose(fresh[0], plan.subgoal(0), atol=1e-6)
    assert np.array_equal(fresh[1], states[2].height)
    np.testing.assert_allclose(plan.subgoal_latents[-1], latents[2], rtol=1e-6)
    assert plan.goal_distance == pytest.approx(0.0, abs=1e-5)  # the goal is a roadmap state


def test_sharpen_subgoal_takes_the_start_else_the_goal_where_the_decode_agrees_with_them():
    decoded = np.array([[0.0081, 0.0150, 0.0120, 0.0000]], dtype=np.float32)
    start = np.array([[0.0080, 0.0080, 0.0080, 0.0080]], dtype=np.float32)
    goal = np.array([[0.0079, 0.0160, 0.0000, 0.0001]], dtype=np.float32)
    sharpened = sharpen_subgoal(decoded, start, goal, 0.003)
    # 1: within 3 mm of both: the start's; 2: of the goal only: the goal's; 3: of neither (a layer
    # more than the start, 12 mm off the goal): as decoded; 4: the goal's empty table
    np.testing.assert_array_equal(sharpened, np.array([[0.0080, 0.0160, 0.0120, 0.0001]], dtype=np.float32))
    assert sharpened.dtype == np.float32 and decoded[0, 0] == np.float32(0.0081)  # the decode itself untouched


def test_plan_sharpens_its_decoded_sub_goals_with_the_start_and_goal(models, chain, states):
    plan = make_policy(models, chain, sharpen_subgoals_m=0.003).plan(states[0], states[2])
    assert plan.sharpen_m == 0.003 and np.array_equal(plan.start_height, states[0].height)
    # a decode 1 mm off the true one-corner state: the towel the fold leaves alone is the start's,
    # the empty table where the corner was is the goal's (the start's cloth lies 8 mm away there)
    middle = states[1].height
    blurred = dataclasses.replace(plan, decode=lambda z: (middle + 0.001)[None], _decoded={})
    sharpened = blurred.subgoal(0)
    np.testing.assert_array_equal(sharpened, sharpen_subgoal(middle + 0.001, states[0].height, states[2].height, 0.003))
    untouched = np.abs(middle - states[0].height) < 1e-4
    assert np.array_equal(sharpened[untouched], states[0].height[untouched])
    uncovered = (states[0].height > 0.005) & (middle == 0) & (states[2].height == 0)
    assert uncovered.any() and (sharpened[uncovered] == 0).all()
    assert np.array_equal(blurred.subgoals[0], sharpened) and np.array_equal(blurred.subgoal(1), states[2].height)
    as_decoded = dataclasses.replace(blurred, sharpen_m=0.0, _decoded={})
    np.testing.assert_allclose(as_decoded.subgoal(0), middle + 0.001)


def test_a_goal_off_the_roadmap_reports_its_distance(models, chain, states, latents):
    plan = make_policy(models, chain).plan(states[0], states[1].height + 0.004 * (states[1].height > 0))
    z_goal = plan.subgoal_latents[-1]
    assert plan.goal_distance == pytest.approx(np.abs(chain.node_latents[plan.goal_node] - z_goal).sum())
    assert plan.goal_distance > 0


def test_act_gives_a_pick_on_the_cloth_in_pixels_and_table_metres(models, chain, states):
    policy = make_policy(models, chain)
    action = policy.act(states[0], states[1].height)
    u, v = action.pick_uv.astype(int)
    assert states[0].mask[v, u] == 255
    workspace = WorkspaceConfig.load()
    np.testing.assert_allclose(action.pick_xy, workspace.pixel_to_table(action.pick_uv))
    np.testing.assert_allclose(action.place_xy, workspace.pixel_to_table(action.place_uv))
    assert action.length_px == pytest.approx(np.linalg.norm(action.place_uv - action.pick_uv))
    assert np.all((action.place_uv >= 0) & (action.place_uv <= 199))


def test_act_scales_the_flow_read_at_the_pick_by_the_place_gain(models, chain, states):
    plain = make_policy(models, chain, min_action_px=0.0).act(states[0], states[1].height)
    action = make_policy(models, chain, min_action_px=0.0, place_gain=1.5).act(states[0], states[1].height)
    np.testing.assert_array_equal(action.pick_uv, plain.pick_uv)
    np.testing.assert_allclose(action.place_uv - action.pick_uv, 1.5 * (plain.place_uv - plain.pick_uv))
    with pytest.raises(ConfigError, match="place_gain must be a finite number > 0, got 0"):
        PolicyConfig(place_gain=0)


def test_act_with_flip_averaging_reads_the_mirror_averaged_flow(models, chain, states):
    policy = make_policy(models, chain, min_action_px=0.0, flip_average=True)
    action = policy.act(states[0], states[1].height)
    pair = torch.from_numpy(np.stack([states[0].height, states[1].height])[None])
    with torch.no_grad():
        flow = (flip_averaged_flow(models["flownet"], pair)[0] * torch.from_numpy(states[0].mask > 0)).numpy()
    u, v = action.pick_uv.astype(int)
    # the place is read from that flow (the largest within 4 px of the pick, models/picknet.py)
    np.testing.assert_allclose(action.place_uv - action.pick_uv, flow_at_pick(flow, (u, v), 4.0), atol=1e-4)
    with pytest.raises(ConfigError, match="flip_average must be a bool, got 'yes'"):
        PolicyConfig(flip_average="yes")


class RecordingEnv:
    """The simulated cell, noting what it was asked to execute."""

    def __init__(self, cell):
        self.cell, self.executed, self.results = cell, [], []

    def observe(self):
        return self.cell.observe()

    def execute(self, pick_xy, place_xy):
        self.executed.append((tuple(pick_xy), tuple(place_xy)))
        self.results.append(self.cell.execute(pick_xy, place_xy))


def test_iim_end_to_end_in_the_sim(models, chain, states, cell):
    policy = make_policy(models, chain, min_action_px=0.0)
    cell.reset(START_SEED)
    env = RecordingEnv(cell)
    episode = run_iim(policy, env, states[2], max_steps=2)
    assert episode.stop_reason in STOP_REASONS
    # the start is the roadmap's flat node, two nodes from the goal: the first action is always taken
    assert episode.plans[0].start_node == chain.nearest_node(policy.encode(states[0].height[None])[0])
    assert 1 <= len(episode.actions) <= 2 and len(episode.observations) == len(episode.actions) + 1
    assert [(tuple(a.pick_xy), tuple(a.place_xy)) for a in episode.actions] == env.executed
    assert all(r.grasped_vertex >= 0 for r in env.results)  # the sim grasped the towel every time
    for action, observation in zip(episode.actions, episode.observations):
        u, v = action.pick_uv.astype(int)
        assert observation.mask[v, u] == 255
    if episode.stop_reason == "max_steps":
        assert len(episode.actions) == 2


def test_stop_plan_empty_when_the_goal_is_the_start(models, chain, states, cell):
    cell.reset(START_SEED)
    episode = run_iim(make_policy(models, chain), cell, states[0])
    assert episode.stop_reason == "plan_empty" and episode.actions == [] and len(episode.plans) == 1


def test_stop_action_too_short(models, chain, states, cell):
    cell.reset(START_SEED)
    episode = run_iim(make_policy(models, chain, min_action_px=1e6), cell, states[2])
    assert episode.stop_reason == "action_too_short" and episode.actions == []
    assert "< 1000000.0 px" in episode.stop_detail


def fam_of_lengths(policy, lengths):
    """Stands in for policy.act: a rightward action of ``lengths[name]`` px, ``name`` the sub-goal's
    key in ``lengths`` (a height map it is equal to, or "decoded" for any other)."""
    def act(observation, subgoal):
        name = next((key for key, height in lengths["heights"].items() if np.array_equal(height, subgoal)), "decoded")
        return Action.from_pixels(np.array([50.0, 60.0]), np.array([50.0 + lengths[name], 60.0]), policy.workspace,
                                  policy.config.min_action_px)
    return act


def test_act_on_plan_acts_towards_the_first_sub_goal_not_reached(models, chain, states):
    policy = make_policy(models, chain, min_action_px=10.0)
    lengths = {"heights": {i: s.height for i, s in enumerate(states)}, 0: 3.0, 1: 25.0, 2: 40.0}
    policy.act = fam_of_lengths(policy, lengths)
    subgoals = np.stack([s.height for s in states])
    index, action = policy.act_on_plan(states[0], subgoals)
    assert index == 1 and action.length_px == 25.0 and not action.too_short  # 3 px < 10: sub-goal 0 is reached
    lengths[1] = 9.99
    assert policy.act_on_plan(states[0], subgoals)[0] == 2
    lengths[2] = 0.5  # none gives an action: the last one's, too short, for the IIM's stop
    index, action = policy.act_on_plan(states[0], subgoals)
    assert index == 2 and action.length_px == 0.5 and action.too_short
    lengths.update({0: 3.0, 1: 25.0})
    first_only = make_policy(models, chain, min_action_px=10.0, skip_reached_subgoals=False)
    first_only.act = fam_of_lengths(first_only, lengths)
    index, action = first_only.act_on_plan(states[0], subgoals)
    assert index == 0 and action.length_px == 3.0 and action.too_short
    with pytest.raises(PolicyInputError, match="the plan holds no sub-goal to act towards"):
        policy.act_on_plan(states[0], subgoals[:0])


def test_a_fold_is_left_alone_unless_the_goal_lies_two_layers_lower_near_its_place():
    flap = np.zeros((40, 40), np.float32)
    flap[15:25, 15:25] = 0.016  # two layers where the fold lays its flap, around (u, v) = (20, 20)
    stacked = flap + np.where(flap > 0, 0.008, 0).astype(np.float32)  # a layer more on top: only higher
    assert fold_left_alone(flap, stacked, np.array([20.0, 20.0]))
    refolded = flap.copy()
    refolded[22, 22] = 0.0  # both layers gone at 2.8 px from the place: that flap is folded again
    assert not fold_left_alone(flap, refolded, np.array([20.0, 20.0]))
    assert fold_left_alone(flap, refolded, np.array([35.0, 35.0]))  # 18 px away: another part of the towel
    laid_short = flap.copy()
    laid_short[20:25, 20:25] = 0.008  # the flap's own layer missing there: laid a little short, not folded again
    assert fold_left_alone(flap, laid_short, np.array([20.0, 20.0]))
    assert not fold_left_alone(flap, flap - 0.013, np.array([20.0, 20.0]))  # over 12 mm lower: folded again


def test_a_fold_left_alone_takes_its_place_from_the_goal_flow_at_its_pick(models, chain, states):
    policy = make_policy(models, chain, min_action_px=0.0)
    one, two = states[1].height, states[2].height
    # the goal keeps every height of the sub-goal or more: the fold is left alone, its place is the goal's
    goal = np.maximum(one, two)
    index, action = policy.act_on_plan(states[0], np.stack([one, goal]))
    towards_subgoal = policy.act(states[0], one)
    going_up = bool(towards_subgoal.place_uv[1] < towards_subgoal.pick_uv[1])
    towards_goal = policy.act_from_pick(states[0], goal, action.pick_uv, going_up)
    assert index == 0 and np.array_equal(action.pick_uv, towards_subgoal.pick_uv)
    np.testing.assert_array_equal(action.place_uv, towards_goal.place_uv)
    # a goal two layers lower than the sub-goal everywhere (the place included, wherever the FAM puts
    # it) folds every flap again: the sub-goal's own action
    raised = (one + 0.016).astype(np.float32)
    _, action = policy.act_on_plan(states[0], np.stack([raised, one]))
    np.testing.assert_array_equal(action.place_uv, policy.act(states[0], raised).place_uv)
    # the goal itself (the plan's last sub-goal) and the rule off: the FAM's action towards it
    _, action = make_policy(models, chain, min_action_px=0.0, goal_place=False).act_on_plan(states[0], np.stack([one, goal]))
    np.testing.assert_array_equal(action.place_uv, towards_subgoal.place_uv)


def test_a_fold_across_the_towel_keeps_the_sub_goals_place(models, chain, states):
    policy = make_policy(models, chain, min_action_px=0.0)
    one, two = states[1].height, states[2].height
    goal = np.maximum(one, two)  # left alone at any place
    lengths = {"heights": {"one": one}, "one": 130.0}  # 130 px from (50, 60) to the right: over the towel side
    policy.act = fam_of_lengths(policy, lengths)
    _, action = policy.act_on_plan(states[0], np.stack([one, goal]))
    np.testing.assert_array_equal(action.place_uv, [180.0, 60.0])
    lengths["one"] = 100.0  # a corner fold onto the towel: the goal's flow places it
    _, action = policy.act_on_plan(states[0], np.stack([one, goal]))
    towards_goal = policy.act_from_pick(states[0], goal, np.array([50.0, 60.0]), going_up=False)
    np.testing.assert_array_equal(action.place_uv, towards_goal.place_uv)
    assert not np.array_equal(towards_goal.place_uv, [150.0, 60.0])


def test_iim_goes_on_past_a_reached_sub_goal_and_stops_when_the_fam_sees_none(models, chain, states):
    # flat -> two corners in plans [one corner (decoded), goal]: the FAM moves 4 px towards the
    # decoded node and 30 px towards the goal; the towel then shows the goal (plan empty)
    lengths = {"heights": {"goal": states[2].height}, "decoded": 4.0, "goal": 30.0}
    policy = make_policy(models, chain, min_action_px=10.0)
    policy.act = fam_of_lengths(policy, lengths)
    env = ScriptedEnv([states[0], states[2]])
    episode = run_iim(policy, env, states[2], max_steps=4)
    assert [len(plan) for plan in episode.plans] == [2, 0] and episode.stop_reason == "plan_empty"
    assert [action.length_px for action in episode.actions] == [30.0] and len(env.executed) == 1
    first_only = make_policy(models, chain, min_action_px=10.0, skip_reached_subgoals=False)
    first_only.act = fam_of_lengths(first_only, lengths)
    episode = run_iim(first_only, ScriptedEnv([states[0], states[2]]), states[2], max_steps=4)
    assert episode.stop_reason == "action_too_short" and episode.stop_detail == "4.0 px < 10.0 px"


def test_stop_max_steps(models, chain, states, cell):
    cell.reset(START_SEED)
    episode = run_iim(make_policy(models, chain, min_action_px=0.0), cell, states[2], max_steps=1)
    assert episode.stop_reason == "max_steps" and len(episode.actions) == 1 and len(episode.observations) == 2


class StaticEnv:
    """Observes one fixed state; execute does nothing (or refuses)."""

    def __init__(self, observation, refuse=False):
        self.observation, self.refuse, self.executed = observation, refuse, []

    def observe(self):
        return self.observation

    def execute(self, pick_xy, place_xy):
        if self.refuse:
            raise ActionRejected("pick_xy off the cloth")
        self.executed.append((pick_xy, place_xy))


class ScriptedEnv:
    """Observes ``observations[i]`` after i executed actions (the last one repeats)."""

    def __init__(self, observations):
        self.observations, self.executed = observations, []

    def observe(self):
        return self.observations[min(len(self.executed), len(self.observations) - 1)]

    def execute(self, pick_xy, place_xy):
        self.executed.append((pick_xy, place_xy))


def test_stop_action_budget_when_the_replan_does_not_fit_in_the_extra_actions(models, chain, states):
    # one corner in -> (action) -> flat: the plan to two corners in has 1 step, then 2, which does not
    # fit in the 1 extra action
    env = ScriptedEnv([states[1], states[0]])
    episode = run_iim(make_policy(models, chain, min_action_px=0.0), env, states[2], max_steps=5)
    assert episode.stop_reason == "action_budget" and len(env.executed) == 1
    assert [len(plan) for plan in episode.plans] == [1, 2]
    assert episode.stop_detail == ("the plan's 2 step(s) do not fit in the 1 action(s) left of the budget "
                                   "(the first plan's 1 step(s) + 1 extra; 1 executed)")
    # one corner in -> one corner in: the one-step plan is retried once, with the extra action
    env = ScriptedEnv([states[1]])
    episode = run_iim(make_policy(models, chain, min_action_px=0.0), env, states[2], max_steps=5)
    assert episode.stop_reason == "action_budget" and len(env.executed) == 2
    assert [len(plan) for plan in episode.plans] == [1, 1, 1]
    env = ScriptedEnv([states[1]])
    episode = run_iim(make_policy(models, chain, min_action_px=0.0, extra_actions=0), env, states[2], max_steps=5)
    assert episode.stop_reason == "action_budget" and len(env.executed) == 1
    # flat -> flat keeps 2 steps: with 3 extra actions they fit twice (2 + 2 executed), then max_steps
    env = ScriptedEnv([states[0]])
    episode = run_iim(make_policy(models, chain, min_action_px=0.0, extra_actions=3), env, states[2], max_steps=4)
    assert episode.stop_reason == "max_steps" and len(env.executed) == 4
    env = ScriptedEnv([states[0]])
    episode = run_iim(make_policy(models, chain, min_action_px=0.0), env, states[2], max_steps=5)
    assert episode.stop_reason == "action_budget" and len(env.executed) == 2


def test_kept_plan_is_the_rest_of_the_last_plan_when_the_replan_is_longer(models, chain, states):
    policy = make_policy(models, chain, sharpen_subgoals_m=0.0)
    previous = policy.plan(states[0], states[2])  # flat -> one corner -> two corners: 2 steps
    longer = policy.plan(states[0], states[2])  # the towel still flat after the action: 2 steps again
    rest = kept_plan(previous, 0, longer)  # 1 step left after sub-goal 0: the rest, the goal image
    assert rest.kept and len(rest) == 1 and rest.path == [longer.start_node, previous.path[-1]]
    assert np.array_equal(rest.subgoals[0], states[2].height) and rest.start_node == longer.start_node
    shorter = policy.plan(states[1], states[2])  # the fold landed: 1 step, no longer than the rest
    assert kept_plan(previous, 0, shorter) is shorter
    assert kept_plan(previous, 1, longer) is longer  # the goal was acted on: nothing of the plan is left
    empty = policy.plan(states[2], states[2])
    assert kept_plan(previous, 0, empty) is empty  # the goal's node reached: the IIM stops


def test_iim_keeps_the_rest_of_its_plan_over_a_longer_replan(models, chain, states):
    # flat -> (action) -> flat: the replan has 2 steps, the first plan 1 left, so the next action goes
    # towards the goal image; after it nothing is left and the 2-step replan does not fit the budget
    env = ScriptedEnv([states[0]])
    episode = run_iim(make_policy(models, chain, min_action_px=0.0, keep_plan=True), env, states[2], max_steps=5)
    assert [len(plan) for plan in episode.plans] == [2, 1, 2]
    assert [plan.kept for plan in episode.plans] == [False, True, False]
    assert episode.stop_reason == "action_budget" and len(env.executed) == 2
    # without it every replan is followed: 2, 2, then the budget
    env = ScriptedEnv([states[0]])
    episode = run_iim(make_policy(models, chain, min_action_px=0.0, keep_plan=False), env, states[2], max_steps=5)
    assert [len(plan) for plan in episode.plans] == [2, 2, 2] and len(env.executed) == 2
    assert not any(plan.kept for plan in episode.plans)


def test_stop_no_path_between_roadmap_components(models, states, latents):
    split = Roadmap(np.stack([latents[0], latents[0] + 9, latents[2], latents[2] + 9]), np.ones(4),
                    np.array([[0, 1], [2, 3]]), np.ones(2), {}, 0.0, LSRConfig())
    episode = run_iim(make_policy(models, split), StaticEnv(states[0]), states[2])
    assert episode.stop_reason == "no_path" and "different components" in episode.stop_detail


def test_stop_action_rejected(models, chain, states):
    episode = run_iim(make_policy(models, chain, min_action_px=0.0), StaticEnv(states[0], refuse=True), states[2])
    assert episode.stop_reason == "action_rejected" and episode.actions == []
    assert episode.stop_detail == "pick_xy off the cloth"


@pytest.fixture(scope="module")
def diamond(latents):
    """Two shortest paths start -> 1 -> goal and start -> 2 -> goal."""
    nodes = np.stack([latents[0], latents[0] + 50, latents[0] - 50, latents[2]])
    return Roadmap(nodes, np.ones(4), np.array([[0, 1], [0, 2], [1, 3], [2, 3]]), np.ones(4), {}, 0.0, LSRConfig())


def test_seeded_path_choice_is_reproducible(models, diamond, states):
    policy = make_policy(models, diamond)
    chosen = {}
    for seed in range(16):
        policy.reset(seed)
        first = policy.plan(states[0], states[2]).path
        policy.reset(seed)
        assert policy.plan(states[0], states[2]).path == first
        chosen[seed] = first
    assert {tuple(p) for p in chosen.values()} == {(0, 1, 3), (0, 2, 3)}  # the draw is not fixed
    assert policy.plan(states[0], states[2]).n_shortest_paths == 2


def test_run_iim_restarts_the_draw_every_episode(models, diamond, states):
    policy = make_policy(models, diamond, min_action_px=0.0, seed=5, extra_actions=2)  # 4 plans on a static towel
    paths = [[p.path for p in run_iim(policy, StaticEnv(states[0]), states[2], max_steps=4).plans] for _ in range(2)]
    assert paths[0] == paths[1] and len(paths[0]) == 4
    other = [p.path for p in run_iim(policy, StaticEnv(states[0]), states[2], max_steps=4, seed=6).plans]
    policy.reset(6)
    assert other[0] == policy.plan(states[0], states[2]).path


def _observation(height):
    return HeightMapObservation(height=height, mask=np.where(height > 0.0055, 255, 0).astype(np.uint8),
                                observed=np.ones(height.shape, bool))


@pytest.mark.parametrize("goal, message", [
    (np.zeros((100, 100), np.float32), r"200x200 height map, got shape \(100, 100\)"),
    (np.zeros((200, 200), np.uint16), "float32 metres .*got dtype uint16"),
    (np.full((200, 200), np.nan, np.float32), "40000 NaN or infinite"),
    (np.zeros((200, 200), np.float32), "goal is empty: no cloth"),
    (np.full((200, 200), -0.01, np.float32), "negative heights"),
    ([[0.0] * 200] * 200, "HeightMapObservation or an \\(200, 200\\) float array, got list"),
])
def test_bad_goals_are_refused_naming_the_value(models, chain, states, goal, message):
    policy = make_policy(models, chain)
    with pytest.raises(PolicyInputError, match=message):
        policy.plan(states[0], goal)
    with pytest.raises(PolicyInputError, match=message):
        run_iim(policy, StaticEnv(states[0]), goal)


def test_a_goal_reaching_outside_the_workspace_is_refused(models, chain, states):
    height = states[2].height.copy()
    height[90:110, 0:30] = 0.008  # cloth running off the ROI's left edge
    env = StaticEnv(states[0])
    with pytest.raises(PolicyInputError, match=r"goal reaches outside the workspace: 20 cloth pixel\(s\) on the border"):
        run_iim(make_policy(models, chain), env, _observation(height))
    assert env.executed == []


def test_policy_config_is_validated():
    with pytest.raises(ConfigError, match="min_action_px must be a finite number >= 0 px, got -1"):
        PolicyConfig(min_action_px=-1)
    with pytest.raises(ConfigError, match="max_steps must be an int >= 1, got 0"):
        PolicyConfig(max_steps=0)
    with pytest.raises(ConfigError, match="place_radius_px must be a finite number >= 0 px, got -2"):
        PolicyConfig(place_radius_px=-2)
    with pytest.raises(ConfigError, match="extra_actions must be None \\(no action budget\\) or an int >= 0, got -1"):
        PolicyConfig(extra_actions=-1)
    with pytest.raises(ConfigError, match="device must be 'cpu' or 'cuda"):
        PolicyConfig(device="tpu")
    with pytest.raises(ConfigError, match="skip_reached_subgoals must be a bool, got 'yes'"):
        PolicyConfig(skip_reached_subgoals="yes")
    with pytest.raises(ConfigError, match=r"sharpen_subgoals_m must be a number in \[0, 0.05\) m, got -0.001"):
        PolicyConfig(sharpen_subgoals_m=-0.001)
    with pytest.raises(ConfigError, match="keep_plan must be a bool, got 1"):
        PolicyConfig(keep_plan=1)
    with pytest.raises(ConfigError, match="goal_place must be a bool, got 'no'"):
        PolicyConfig(goal_place="no")


def test_save_and_load_give_the_same_policy(models, chain, states, tmp_path):
    policy = make_policy(models, chain, min_action_px=0.0)
    policy.save(tmp_path / "model")
    loaded = DeFNetPolicy.load(tmp_path / "model", PolicyConfig(min_action_px=0.0))
    for p in (policy, loaded):
        p.reset(0)
    a, b = policy.step(states[0], states[2]), loaded.step(states[0], states[2])
    assert a[0].path == b[0].path
    np.testing.assert_array_equal(a[1].pick_uv, b[1].pick_uv)
    np.testing.assert_allclose(a[1].place_uv, b[1].place_uv)


def test_model_folder_errors_name_the_problem(models, chain, latents, tmp_path):
    with pytest.raises(PolicyModelError, match="model folder '.*nowhere' not found"):
        DeFNetPolicy.load(tmp_path / "nowhere")
    make_policy(models, chain).save(tmp_path / "model")
    (tmp_path / "model" / "flownet.pt").unlink()
    with pytest.raises(PolicyModelError, match="lacks flownet.pt"):
        DeFNetPolicy.load(tmp_path / "model")
    wrong_dim = Roadmap(np.zeros((2, 7)), np.ones(2), np.array([[0, 1]]), np.ones(1), {}, 0.0, LSRConfig())
    with pytest.raises(PolicyModelError, match="the VAE's latents have 4 dimensions but the roadmap's 7"):
        make_policy(models, wrong_dim)


def test_the_papers_preset_has_none_of_the_heuristics():
    paper = PolicyConfig.paper()
    assert (paper.place_radius_px, paper.place_gain, paper.sharpen_subgoals_m, paper.extra_actions) == (0.0, 1.0, 0.0, None)
    assert not (paper.flip_average or paper.skip_reached_subgoals or paper.keep_plan or paper.goal_place)
    assert paper.min_action_px == PolicyConfig().min_action_px == 10.0
    assert PolicyConfig.paper(keep_plan=True).keep_plan is True  # one heuristic on top of the paper's
