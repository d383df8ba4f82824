"""The Iterative Interactive Module (paper, Sec. "Iterative interactive module"): after every
pick-and-place the new observation is the new start, the FPM replans and the FAM acts again, until
one of the IIM's stops.

One implementation, two drivers:

- :class:`IIMRun` is the loop's rules for one episode, fed step by step and free of models, ROS and
  simulators: each step's plan (how many sub-goals it has left and its start node), then the action
  proposed for it, then whether it was executed. After each it answers ``None`` (go on: act, or
  plan again) or the :class:`Stop` (reason and detail) the episode ended on. It owns the stop rules,
  the action budget and the episode's record (:class:`Episode`).
- :func:`run_iim` drives it with a :class:`~defnet_core.policy.DeFNetPolicy` and an environment
  (the simulated cell of ``defnet eval``); ``defnet_ros.iim_coordinator`` drives the same object
  with what arrives over the node graph (``/defnet/plan_info`` and ``/defnet/action``).

The stops: the plan is empty (start node == goal node), the action is shorter than
``min_action_px`` (FabricFlowNet drops actions under 10 px), ``max_steps`` actions executed, and one
of ours, ``action_budget`` (:func:`over_budget`); and the ends that are not the IIM's own: no
roadmap path between start and goal, an action the environment refused. A replan longer than the
rest of the plan just acted on gives way to that rest (``keep_plan``, :func:`kept_plan`), which
the planner applies (run_iim here, fpm_planner on the graph).

An environment is anything with ``observe() -> HeightMapObservation`` and ``execute(pick_xy,
place_xy)``; an ``execute`` that refuses an action raises :class:`ActionRejected`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

from defnet_core.config import require
from defnet_core.lsr import NoPathError
from defnet_core.perception import HeightMapObservation
from defnet_core.policy import Action, DeFNetPolicy, PlanResult

# Why an episode ended: the IIM's stops (the episode ran to its end), a roadmap without a path between
# start and goal, an action the environment refused, or (methods that precompute their actions) the
# sequence done.
IIM_STOPS = ("plan_empty", "action_too_short", "max_steps", "action_budget")
STOP_REASONS = IIM_STOPS + ("no_path", "action_rejected", "sequence_done")


class ActionRejected(Exception):
    """Raised by an environment's ``execute`` that refuses an action (off the cloth, unreachable, ...)."""


class Environment(Protocol):
    def observe(self) -> HeightMapObservation: ...

    def execute(self, pick_xy, place_xy): ...


@dataclass(frozen=True)
class Stop:
    """How an episode ended: one of STOP_REASONS and what happened."""

    reason: str
    detail: str

    def __post_init__(self):
        if self.reason not in STOP_REASONS:
            raise ValueError(f"stop reason {self.reason!r} is not one of {STOP_REASONS}")


@dataclass
class Episode:
    """What one run of a method did: the executed actions, the observation before each and the final
    one, the plan made before each decision (planning methods), and why it stopped."""

    actions: list[Action] = field(default_factory=list)
    observations: list[HeightMapObservation] = field(default_factory=list)
    plans: list = field(default_factory=list)  # PlanResult (run_iim) or PlanSummary (the node graph)
    stop_reason: str = ""
    stop_detail: str = ""

    @property
    def final_observation(self) -> HeightMapObservation:
        return self.observations[-1]

    def execute(self, env: Environment, action: Action) -> bool:
        """Execute ``action`` and record it and the observation after it; False (and the episode
        stopped with "action_rejected") when the environment refuses it."""
        try:
            env.execute(action.pick_xy, action.place_xy)
        except ActionRejected as exc:
            self.stop("action_rejected", str(exc))
            return False
        self.actions.append(action)
        self.observations.append(env.observe())
        return True

    def stop(self, reason: str, detail: str = "") -> "Episode":
        stop = Stop(reason, detail)
        self.stop_reason, self.stop_detail = stop.reason, stop.detail
        return self


@dataclass(frozen=True)
class PlanSummary:
    """What the IIM's rules need of a plan (a PlanResult has both): how many sub-goals it has left
    (0: the empty plan) and the roadmap node it starts from."""

    steps: int
    start_node: int

    def __len__(self) -> int:
        return self.steps


def empty_plan_detail(start_node: int) -> str:
    """The detail of the ``plan_empty`` stop (and of fpm_planner's plan info for an empty plan)."""
    return f"start node {start_node} is the goal node"


def over_budget(first_steps: int | None, actions: int, extra_actions: int | None, plan_steps: int) -> str | None:
    """The detail of the ``action_budget`` stop, else None: once the episode's first plan of
    ``first_steps`` is spent (``actions`` executed >= it; None: no plan yet), a plan of
    ``plan_steps`` is followed only if it fits in what is left of the first plan's steps plus
    ``extra_actions`` (None: no budget, the paper's IIM)."""
    if extra_actions is None or first_steps is None or actions < first_steps:
        return None
    left = first_steps + extra_actions - actions
    if plan_steps <= left:
        return None
    return (f"the plan's {plan_steps} step(s) do not fit in the {max(left, 0)} action(s) left of the budget "
            f"(the first plan's {first_steps} step(s) + {extra_actions} extra; {actions} executed)")


def kept_plan(previous: PlanResult, acted_on: int, replan: PlanResult) -> PlanResult:
    """The plan the IIM follows after an action towards ``previous``'s sub-goal ``acted_on``: the
    replan, unless it is longer than what ``previous`` has left after that sub-goal, then that rest.

    A replan that grows says the roadmap put the new observation on a node off the path, not that
    the towel needs more folds: after a first corner folded in, a towel whose state sits on a
    sibling of the planned node (states of one fold split between two clusters, BENCHMARKS.md "Why
    the roadmap planned about 88 % right") is 4-5 steps from the all-corners goal where the plan has
    3 left, and the budget ends the fold. The rest of the plan still holds the folds to make. An
    empty replan (the goal's node reached) and one of no more steps than the rest are followed: the
    IIM's replanning, which mends a fold that went elsewhere, is kept wherever it does not lengthen
    the way. Chosen by closed-loop runs on the validation goals (BENCHMARKS.md, "The IIM's stops")."""
    left = len(previous) - acted_on - 1
    if replan.is_empty or left < 1 or len(replan) <= left:
        return replan
    return previous.rest(acted_on, replan)


class IIMRun:
    """The IIM's rules for one episode, fed one step at a time.

    A step is: :meth:`planned` with the step's plan, then (unless that stopped the episode)
    :meth:`proposed` with the action for it, then :meth:`execute` (an environment executes it) or
    :meth:`executed` (the caller had it executed). Each answers None to go on or the :class:`Stop`
    the episode ended on; :meth:`no_path` ends it where no plan could be made. The record of the
    episode is :attr:`episode` (plans and actions as fed; observations only through :meth:`execute`).

    The action budget (``extra_actions``): the episode may spend as many actions as its first plan
    had steps plus ``extra_actions``, and once the first plan's steps are spent a replan is followed
    only if it fits in the actions left (over_budget). The IIM retries a fold that did not reach its
    node, and replans one that went elsewhere; the budget ends an episode whose replans keep the
    towel on one node (corrections of 10-20 px the roadmap does not resolve) or lead back through
    earlier states, and it does not start a path it cannot finish: after the planned folds a replan
    of several steps means the towel lies off the roadmap's path (a short fold), and the first fold
    of such a path, 40-100 px across a nearly folded towel, undoes more than it mends. It was chosen
    by closed-loop runs on the validation goals (config/validation_goals.yaml, BENCHMARKS.md),
    against no budget, a budget on the action count alone and stopping at the first replan longer
    than the first plan.
    """

    def __init__(self, max_steps: int, min_action_px: float, extra_actions: int | None,
                 episode: Episode | None = None):
        require(isinstance(max_steps, int) and not isinstance(max_steps, bool) and max_steps >= 1,
                f"max_steps must be an int >= 1, got {max_steps!r}")
        self.max_steps = max_steps
        self.min_action_px = min_action_px
        self.extra_actions = extra_actions
        self.episode = episode if episode is not None else Episode()
        self.first_plan_steps: int | None = None  # the budget's base: the episode's first plan's steps
        self.stop: Stop | None = None

    @property
    def actions_executed(self) -> int:
        return len(self.episode.actions)

    def planned(self, plan) -> Stop | None:
        """The step's plan (anything with ``len()`` = sub-goals left and ``start_node``: a PlanResult,
        a PlanSummary): the ``plan_empty`` and ``action_budget`` stops, else None (act on it)."""
        self._check_running()
        self.episode.plans.append(plan)
        if len(plan) == 0:
            return self._end("plan_empty", empty_plan_detail(plan.start_node))
        spent = over_budget(self.first_plan_steps, self.actions_executed, self.extra_actions, len(plan))
        if spent:
            return self._end("action_budget", spent)
        if self.first_plan_steps is None:
            self.first_plan_steps = len(plan)
        return None

    def no_path(self, detail: str) -> Stop:
        """No plan: the roadmap has no path between the start's and the goal's nodes."""
        self._check_running()
        return self._end("no_path", detail)

    def proposed(self, action: Action) -> Stop | None:
        """The action for the step's plan: the ``action_too_short`` stop (it is not executed), else
        None (execute it)."""
        self._check_running()
        if action.length_px < self.min_action_px:
            return self._end("action_too_short", f"{action.length_px:.1f} px < {self.min_action_px} px")
        return None

    def execute(self, env: Environment, action: Action) -> Stop | None:
        """Execute the proposed action in ``env`` and record it and the observation after it: the
        ``action_rejected`` stop when ``env`` refuses it, ``max_steps``, else None (plan again)."""
        self._check_running()
        if not self.episode.execute(env, action):
            self.stop = Stop(self.episode.stop_reason, self.episode.stop_detail)
            return self.stop
        return self._after_execution()

    def executed(self, action: Action) -> Stop | None:
        """The proposed action was executed by the caller (the arm on the node graph): the
        ``max_steps`` stop, else None (plan again)."""
        self._check_running()
        self.episode.actions.append(action)
        return self._after_execution()

    def _after_execution(self) -> Stop | None:
        if self.actions_executed >= self.max_steps:
            return self._end("max_steps", f"{self.actions_executed} action(s) executed")
        return None

    def _end(self, reason: str, detail: str) -> Stop:
        self.episode.stop(reason, detail)
        self.stop = Stop(reason, detail)
        return self.stop

    def _check_running(self) -> None:
        if self.stop is not None:
            raise RuntimeError(f"the episode already stopped ({self.stop.reason}: {self.stop.detail})")


# (observation, plan) -> (index of the sub-goal acted towards, action)
Proposer = Callable[[HeightMapObservation, PlanResult], tuple[int, Action]]


def run_iim(policy: DeFNetPolicy, env: Environment, goal, max_steps: int | None = None, seed: int | None = None,
            propose: Proposer | None = None) -> Episode:
    """The IIM loop over an environment: plan from the current observation, act towards the plan's
    first sub-goal not yet reached, execute, observe, repeat, under :class:`IIMRun`'s rules with the
    policy config's ``min_action_px`` and ``extra_actions``. With the config's ``keep_plan`` a
    replan longer than the rest of the plan just acted on gives way to that rest (kept_plan).

    ``propose(observation, plan) -> (sub-goal index, action)`` chooses the action (default: the FAM
    towards the plan's first sub-goal not yet reached, DeFNetPolicy.act_on_plan; the LSR-V2 baseline
    passes the APM's towards the first). The path draw restarts from ``seed`` (else the config's),
    so an episode is reproducible.
    """
    max_steps = policy.config.max_steps if max_steps is None else max_steps
    propose = propose or policy.act_on_plan
    run = IIMRun(max_steps, policy.config.min_action_px, policy.config.extra_actions)
    policy.check_goal(goal)  # a bad goal is an error before anything moves
    policy.reset(seed)
    episode = run.episode
    episode.observations.append(env.observe())
    acted_on = None  # the sub-goal of the last plan the last action went towards
    while True:
        observation = episode.observations[-1]
        try:
            plan = policy.plan(observation, goal)
        except NoPathError as exc:
            run.no_path(str(exc))
            return episode
        if policy.config.keep_plan and acted_on is not None:
            plan = kept_plan(episode.plans[-1], acted_on, plan)
        if run.planned(plan):
            return episode
        acted_on, action = propose(observation, plan)
        if run.proposed(action) or run.execute(env, action):
            return episode
