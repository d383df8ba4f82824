"""DeFNet, its ablations and the baselines as named methods with one interface (paper, Secs.
"Simulation experiments" and "Ablations").

``run_method(name, env, task, policy) -> Episode``: every method starts from the environment's
current state and folds towards ``task``'s goal; ``env`` has ``observe()`` / ``execute(pick_xy,
place_xy)`` and ``workspace`` (the oracle also needs ``env.cell``, the simulated cell, for its
particle knowledge).

- ``defnet``: the IIM loop (FPM + FAM, replanning after every action).
- ``defnet_no_iim``: "the folding actions are all calculated and executed entirely based on the first
  inferred intermediate folding state" (Ablations). Our reading: plan once from the start
  observation, G = <I_0 = I_start, I_1 ... I_n = I_goal>, then execute a_i = FAM(I_i, I_{i+1}) for
  i = 0 .. n-1, every action computed from the plan's images (the decoded sub-goals, their cloth
  being what lies above the cloth threshold), never from a new observation. An action shorter than
  ``min_action_px`` is dropped, as FabricFlowNet drops it, and the next one executed.
- ``ffn_no_subgoals``: FabricFlowNet straight on the final goal, FAM(I_current, I_goal), repeated
  until the action is too short or ``max_steps``.
- ``lsr_apm``: LSR-V2: the same roadmap planning with the APM's action APM(z_current, z_next) in the
  IIM loop (z_next: the next node's latent, the goal's own latent for the last step).
- ``oracle``: the goal's own fold sequence executed with particle knowledge (sim_bridge.oracle).
- ``random``: as many actions as the goal's tier, each a random cloth pixel of the current
  observation carried to a random pixel of the workspace.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from defnet_core.config import ConfigError
from defnet_core.iim import Environment, Episode, IIMRun, run_iim
from defnet_core.lsr import NoPathError
from defnet_core.perception import HeightMapObservation
from defnet_core.policy import Action, DeFNetPolicy


class UnknownMethodError(ConfigError):
    """A method name that is not one of :data:`METHODS`."""


@dataclass(frozen=True)
class Task:
    """What a method is asked to do: the goal (its name, tier and fold sequence, for the oracle and
    the random baseline), the goal's observation (what the learned methods see), a step cap and the
    episode's seed (the path draws and the random baseline's actions)."""

    goal: object  # sim_bridge.goals.Goal: name, tier, folds
    goal_observation: HeightMapObservation
    max_steps: int
    seed: int


def run_defnet(env: Environment, task: Task, policy: DeFNetPolicy) -> Episode:
    return run_iim(policy, env, task.goal_observation, max_steps=task.max_steps, seed=task.seed)


def run_defnet_no_iim(env: Environment, task: Task, policy: DeFNetPolicy) -> Episode:
    policy.check_goal(task.goal_observation)
    policy.reset(task.seed)
    # the IIM's rules for the one plan (plan_empty, no_path); the actions after it are this method's
    run = IIMRun(task.max_steps, policy.config.min_action_px, policy.config.extra_actions)
    episode = run.episode
    episode.observations.append(env.observe())
    try:
        plan = policy.plan(episode.observations[0], task.goal_observation)
    except NoPathError as exc:
        run.no_path(str(exc))
        return episode
    if run.planned(plan):
        return episode
    images = [episode.observations[0], *plan.subgoals[:-1], task.goal_observation]
    steps = min(len(plan.subgoals), task.max_steps)
    dropped = 0
    for i in range(steps):
        action = policy.act(images[i], images[i + 1])
        if action.too_short:
            dropped += 1
            continue
        if not episode.execute(env, action):
            return episode
    detail = f"{steps} planned action(s), {dropped} dropped as shorter than {policy.config.min_action_px} px"
    if steps < len(plan.subgoals):
        return episode.stop("max_steps", f"plan of {len(plan.subgoals)} step(s) cut at max_steps: {detail}")
    return episode.stop("sequence_done", detail)


def run_ffn_no_subgoals(env: Environment, task: Task, policy: DeFNetPolicy) -> Episode:
    """The IIM's rules without plans (so without a budget): act towards the goal until the action is
    too short or after ``max_steps``."""
    policy.check_goal(task.goal_observation)
    run = IIMRun(task.max_steps, policy.config.min_action_px, policy.config.extra_actions)
    episode = run.episode
    episode.observations.append(env.observe())
    while True:
        action = policy.act(episode.observations[-1], task.goal_observation)
        if run.proposed(action) or run.execute(env, action):
            return episode


def run_lsr_apm(env: Environment, task: Task, policy: DeFNetPolicy) -> Episode:
    return run_iim(policy, env, task.goal_observation, max_steps=task.max_steps, seed=task.seed,
                   propose=lambda observation, plan: (0, policy.act_apm(observation, plan.subgoal_latents[0])))


def run_oracle(env: Environment, task: Task, policy: DeFNetPolicy | None = None) -> Episode:
    from sim_bridge.oracle import execute_goal

    cell = getattr(env, "cell", None)
    if cell is None:
        raise ConfigError(f"the oracle needs the simulated cell's particles: env {type(env).__name__} has no .cell")
    run = execute_goal(cell, task.goal)
    actions = [Action.from_pixels(cell.workspace.table_to_pixel(pick), cell.workspace.table_to_pixel(place),
                                  cell.workspace, 0.0) for pick, place in run.actions]
    episode = Episode(actions=actions, observations=[run.start.observation] + [s.observation for s in run.steps])
    return episode.stop("sequence_done", f"the goal's {len(run.actions)} fold(s)")


RANDOM_STREAM = 1  # the random baseline's draws: their own stream of the episode's seed


def run_random(env: Environment, task: Task, policy: DeFNetPolicy | None = None) -> Episode:
    observation = env.observe()
    size = observation.height.shape[0]
    workspace = env.workspace
    rng = np.random.default_rng([task.seed, RANDOM_STREAM])
    episode = Episode(observations=[observation])
    for _ in range(task.goal.tier):
        cloth = np.argwhere(episode.observations[-1].mask > 0)  # rows of (v, u)
        if cloth.size == 0:
            return episode.stop("action_rejected", "no cloth in view to pick")
        v, u = cloth[rng.integers(len(cloth))]
        place = rng.uniform(0, size - 1, size=2)
        if not episode.execute(env, Action.from_pixels((u, v), place, workspace, 0.0)):
            return episode
    return episode.stop("sequence_done", f"{task.goal.tier} random action(s), the goal's tier")


Method = Callable[[Environment, Task, DeFNetPolicy | None], Episode]
METHODS: dict[str, Method] = {
    "defnet": run_defnet,
    "defnet_no_iim": run_defnet_no_iim,
    "ffn_no_subgoals": run_ffn_no_subgoals,
    "lsr_apm": run_lsr_apm,
    "oracle": run_oracle,
    "random": run_random,
}
NEEDS_MODEL = frozenset({"defnet", "defnet_no_iim", "ffn_no_subgoals", "lsr_apm"})
LABELS = {
    "defnet": "DeFNet",
    "defnet_no_iim": "DeFNet without IIM",
    "ffn_no_subgoals": "FFN without sub-goals",
    "lsr_apm": "LSR-V2 (LSR + APM)",
    "oracle": "Oracle (scripted folds)",
    "random": "Random",
}


def check_methods(names) -> list[str]:
    """``names`` (a list or a comma-separated string) checked against :data:`METHODS`."""
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    names = list(names)
    unknown = [n for n in names if n not in METHODS]
    if unknown or not names:
        raise UnknownMethodError(f"unknown method(s) {unknown if names else names!r}; known: {', '.join(METHODS)}")
    return names


def run_method(name: str, env: Environment, task: Task, policy: DeFNetPolicy | None) -> Episode:
    check_methods([name])
    if name in NEEDS_MODEL and policy is None:
        raise ConfigError(f"method {name!r} needs a model (a DeFNetPolicy), none given")
    return METHODS[name](env, task, policy)
