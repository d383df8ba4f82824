"""The IIM's rules (defnet_core.iim.IIMRun) fed scripted plans and actions, without models or a
simulator: every stop, its detail and the action budget's arithmetic, by hand."""

import numpy as np
import pytest

from defnet_core.iim import (IIM_STOPS, STOP_REASONS, ActionRejected, Episode, IIMRun, PlanSummary, Stop,
                             over_budget)
from defnet_core.policy import Action
from defnet_core.workspace import WorkspaceConfig

WORKSPACE = WorkspaceConfig()  # 0.5 m over 200 px: 2.5 mm a pixel


def action(length_px: float) -> Action:
    """A rightward pick-and-place of ``length_px`` from pixel (50, 60)."""
    return Action.from_pixels([50.0, 60.0], [50.0 + length_px, 60.0], WORKSPACE, 10.0)


def drive(run: IIMRun, plan_steps: list[int], lengths: list[float], start_node: int = 7) -> Stop:
    """Feed ``run`` step i's plan of ``plan_steps[i]`` and action of ``lengths[i]`` px (the last of
    each repeats), every action executed, as a caller that executes them itself does."""
    i = 0
    while True:
        stop = run.planned(PlanSummary(plan_steps[min(i, len(plan_steps) - 1)], start_node))
        if stop:
            return stop
        proposed = action(lengths[min(i, len(lengths) - 1)])
        stop = run.proposed(proposed) or run.executed(proposed)
        if stop:
            return stop
        i += 1


def test_a_budget_opens_only_once_the_first_plans_steps_are_spent():
    assert over_budget(None, 0, 1, 3) is None  # no plan yet
    assert over_budget(2, 1, 1, 4) is None  # within the first plan's steps a replan of any length is followed
    assert over_budget(2, 2, 1, 1) is None  # the extra action on a one-step plan (a retry, or one fold more)
    assert over_budget(2, 2, 1, 2) == ("the plan's 2 step(s) do not fit in the 1 action(s) left of the budget "
                                       "(the first plan's 2 step(s) + 1 extra; 2 executed)")
    assert over_budget(2, 3, 1, 1).startswith("the plan's 1 step(s) do not fit in the 0 action(s) left")
    assert over_budget(1, 1, 0, 1).startswith("the plan's 1 step(s) do not fit in the 0 action(s) left")
    assert over_budget(1, 1, 3, 3) is None and over_budget(1, 2, 3, 3).startswith("the plan's 3 step(s)")


def test_the_run_acts_until_the_plan_is_empty():
    # plans of 2, 2, 1, 0 steps: the second plan is within the first plan's 2 steps; the third, after
    # 2 actions, fits in 2 + 1 - 2 = 1 action left; the fourth is empty
    run = IIMRun(max_steps=8, min_action_px=10.0, extra_actions=1)
    stop = drive(run, [2, 2, 1, 0], [30.0])
    assert stop == Stop("plan_empty", "start node 7 is the goal node")
    assert run.actions_executed == 3 and [a.length_px for a in run.episode.actions] == [30.0, 30.0, 30.0]
    assert [len(p) for p in run.episode.plans] == [2, 2, 1, 0] and run.first_plan_steps == 2
    assert (run.episode.stop_reason, run.episode.stop_detail) == (stop.reason, stop.detail)


def test_a_replan_that_does_not_fit_in_the_budget_ends_the_run():
    # the first plan's 1 step + 1 extra: after 1 action 1 is left, and the replan has 2 steps
    run = IIMRun(max_steps=8, min_action_px=10.0, extra_actions=1)
    assert drive(run, [1, 2], [30.0]) == Stop(
        "action_budget", "the plan's 2 step(s) do not fit in the 1 action(s) left of the budget "
                         "(the first plan's 1 step(s) + 1 extra; 1 executed)")
    assert run.actions_executed == 1
    # one-step plans throughout: the step and its one retry, then 1 + 1 - 2 = 0 actions are left
    run = IIMRun(max_steps=8, min_action_px=10.0, extra_actions=1)
    assert drive(run, [1], [30.0]).detail.startswith("the plan's 1 step(s) do not fit in the 0 action(s) left")
    assert run.actions_executed == 2
    # no extra action: the first plan's 2 steps, then nothing more
    run = IIMRun(max_steps=8, min_action_px=10.0, extra_actions=0)
    assert drive(run, [2, 1, 1], [30.0]).reason == "action_budget" and run.actions_executed == 2


def test_without_a_budget_the_run_follows_every_replan_until_max_steps():
    # the paper's IIM (extra_actions None): one-step replans forever, stopped by max_steps alone
    assert over_budget(1, 5, None, 3) is None
    run = IIMRun(max_steps=4, min_action_px=10.0, extra_actions=None)
    assert drive(run, [1, 3], [30.0]) == Stop("max_steps", "4 action(s) executed")
    assert run.actions_executed == 4


def test_an_action_shorter_than_the_threshold_ends_the_run_unexecuted():
    run = IIMRun(max_steps=8, min_action_px=10.0, extra_actions=1)
    assert drive(run, [2], [30.0, 8.0]) == Stop("action_too_short", "8.0 px < 10.0 px")
    assert run.actions_executed == 1 and len(run.episode.plans) == 2
    run = IIMRun(max_steps=8, min_action_px=10.0, extra_actions=1)
    assert drive(run, [1, 0], [10.0]).reason == "plan_empty"  # 10 px is not shorter than 10 px: executed
    assert run.actions_executed == 1


def test_the_run_stops_after_max_steps_actions():
    run = IIMRun(max_steps=3, min_action_px=10.0, extra_actions=5)  # a budget of 1 + 5: max_steps comes first
    assert drive(run, [1], [30.0]) == Stop("max_steps", "3 action(s) executed")
    assert run.actions_executed == 3


def test_ends_that_are_not_the_iims_own_stops():
    run = IIMRun(max_steps=8, min_action_px=10.0, extra_actions=1)
    assert run.no_path("nodes 0 and 3 lie in different components") == Stop(
        "no_path", "nodes 0 and 3 lie in different components")
    assert run.actions_executed == 0 and run.episode.plans == []
    assert "no_path" in STOP_REASONS and "no_path" not in IIM_STOPS
    with pytest.raises(RuntimeError, match=r"already stopped \(no_path: nodes 0 and 3"):
        run.planned(PlanSummary(1, 0))
    with pytest.raises(ValueError, match="stop reason 'timeout' is not one of"):
        Stop("timeout", "a node did not answer")


class Env:
    """Observes the number of actions executed so far as a height; refuses actions longer than 50 px."""

    def __init__(self):
        self.executed = []

    def observe(self):
        return np.full((2, 2), float(len(self.executed)))

    def execute(self, pick_xy, place_xy):
        if np.linalg.norm(np.subtract(place_xy, pick_xy)) > 50 * WORKSPACE.metres_per_pixel:
            raise ActionRejected("place outside the workspace")
        self.executed.append((pick_xy, place_xy))


def test_execute_in_an_environment_records_the_observation_after_each_action_or_the_refusal():
    env = Env()
    run = IIMRun(max_steps=8, min_action_px=10.0, extra_actions=1, episode=Episode(observations=[env.observe()]))
    assert run.planned(PlanSummary(2, 0)) is None and run.proposed(action(30.0)) is None
    assert run.execute(env, action(30.0)) is None
    assert run.planned(PlanSummary(1, 1)) is None and run.proposed(action(60.0)) is None
    assert run.execute(env, action(60.0)) == Stop("action_rejected", "place outside the workspace")
    assert run.actions_executed == 1 and len(env.executed) == 1
    assert [float(o[0, 0]) for o in run.episode.observations] == [0.0, 1.0]  # the start, then after action 1
    assert run.episode.stop_reason == "action_rejected"
