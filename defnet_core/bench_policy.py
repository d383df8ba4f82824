"""`defnet bench policy`: latency of one FPM + FAM step on one CPU thread, with and without the IIM loop.

The models are built at their default sizes (make_model's defaults) with random weights: latency
does not depend on what the weights are. The roadmap is synthetic but of a trained roadmap's size
(``nodes``, default 1000): the start and goal latents are two of its nodes, the others are spread
around them, linked as a connected small-world graph (networkx ``connected_watts_strogatz_graph``,
mean degree ``degree``), with start and goal across its ring, so planning pays for nearest-node
search, all shortest paths of several hops and decoding intermediate nodes. Observations are a synthetic flat towel and a corner fold.

- ``step``: DeFNetPolicy.step (plan + the action towards its first sub-goal not reached);
- ``iim_step``: one iteration of defnet_core.iim.run_iim (plan, act, execute, observe and the episode's
  bookkeeping) over an environment whose execute and observe cost nothing;
- ``plan`` and ``act`` alone;
- ``flownet``: one FlowNet forward pass on one (current, sub-goal) pair, the unit a step's cost is
  made of: ``step_flownet_ratio`` (step's median over its) holds on a slower or faster host;
- ``goal_place``: the one FlowNet pass a step adds where its fold is placed by the goal's flow
  (act_on_plan's ``goal_place``);
- ``step_goal_place``: a whole step that takes that rule: the plan, then act_on_plan over the first
  sub-goal and a goal image that shows the fold left alone (the sub-goal itself), so the step pays
  the sub-goal's action, the check and the goal's pass, as an intermediate fold of the IIM does;
  ``step_goal_place_ratio``: its median over ``step``'s.

All but ``iim_step`` are timed side by side, one call of each in turn (_timed_side_by_side).
"""

from __future__ import annotations

import time

import networkx as nx
import numpy as np
import torch

from defnet_core.iim import run_iim
from defnet_core.lsr import LSRConfig, Roadmap
from defnet_core.models import make_model
from defnet_core.perception import HeightMapObservation
from defnet_core.policy import DeFNetPolicy, PolicyConfig
from defnet_core.workspace import WorkspaceConfig

TOWEL_PX = 120  # a 0.30 m towel at 2.5 mm/px
LAYER_M = 0.008  # one layer of towel: two particle radii


def random_models(configs: dict | None = None, seed: int = 0) -> dict[str, torch.nn.Module]:
    """The four learned modules with random weights ({name: config mapping}, defaults for the rest)."""
    configs = configs or {}
    torch.manual_seed(seed)
    return {name: make_model(name, configs.get(name)) for name in ("vae", "flownet", "picknet", "apm")}


def synthetic_roadmap(z_start: np.ndarray, z_goal: np.ndarray, nodes: int, degree: int = 4, seed: int = 0) -> Roadmap:
    """A connected roadmap of ``nodes`` nodes with node 0 at ``z_start`` and node ``nodes // 2`` (across
    the small-world ring, several hops away) at ``z_goal``."""
    rng = np.random.default_rng(seed)
    spread = max(float(np.abs(z_goal - z_start).mean()), 1e-3)
    latents = (z_start + z_goal) / 2 + rng.normal(0.0, 4 * spread, size=(nodes, len(z_start)))
    latents[0], latents[nodes // 2] = z_start, z_goal
    graph = nx.connected_watts_strogatz_graph(nodes, degree, 0.1, seed=seed)
    edges = np.array(sorted(graph.edges()), dtype=np.int64)
    return Roadmap(latents, np.ones(nodes, dtype=np.int64), edges, np.ones(len(edges), dtype=np.int64), {}, 0.0,
                   LSRConfig())


def synthetic_observations(size: int) -> tuple[HeightMapObservation, HeightMapObservation]:
    """A flat towel centred in the ROI and the same towel with one corner folded onto the centre."""
    flat = np.zeros((size, size), dtype=np.float32)
    lo, hi = (size - TOWEL_PX) // 2, (size + TOWEL_PX) // 2
    flat[lo:hi, lo:hi] = LAYER_M
    folded = flat.copy()
    v, u = np.mgrid[0:size, 0:size]
    corner = (u - lo) + (hi - v) < TOWEL_PX // 2  # the bottom-left triangle ...
    folded[corner & (folded > 0)] = 0.0
    folded[((u - lo) + (hi - v) >= TOWEL_PX // 2) & ((u - lo) + (hi - v) < TOWEL_PX)
           & (folded > 0)] = 2 * LAYER_M  # ... lies on the band next to it

    def observation(height):
        return HeightMapObservation(height=height, mask=np.where(height > 0, 255, 0).astype(np.uint8),
                                    observed=np.ones_like(height, dtype=bool))

    return observation(flat), observation(folded)


class _FreeEnv:
    """An environment whose execute does nothing and whose observe returns one fixed observation;
    it notes the time of every observe, so consecutive notes bracket one IIM iteration."""

    def __init__(self, observation):
        self.observation = observation
        self.times: list[float] = []

    def observe(self):
        self.times.append(time.perf_counter())
        return self.observation

    def execute(self, pick_xy, place_xy):
        pass


def _timed_side_by_side(fns: dict, repeats: int) -> dict[str, np.ndarray]:
    """{name: (repeats,) ms}: the calls taken in turn, one of each per round, so a shared machine's
    speed, which drifts over seconds, weighs on every figure alike and their ratios hold."""
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: np.array(ms) * 1000.0 for name, ms in times.items()}


def _figures(prefix: str, ms: np.ndarray) -> dict:
    return {f"{prefix}_ms_median": round(float(np.median(ms)), 3), f"{prefix}_ms_p90": round(float(np.percentile(ms, 90)), 3)}


def bench_policy(nodes: int = 1000, repeats: int = 50, seed: int = 0) -> dict:
    torch.set_num_threads(1)
    workspace = WorkspaceConfig.load()
    models = random_models(seed=seed)
    start, goal = synthetic_observations(workspace.image_size_px)
    with torch.inference_mode():
        z_start, z_goal = models["vae"].eval().encode(torch.from_numpy(np.stack([start.height, goal.height])))[0].numpy()
    policy = DeFNetPolicy(models["vae"], models["flownet"], models["picknet"],
                          synthetic_roadmap(z_start.astype(np.float64), z_goal.astype(np.float64), nodes, seed=seed),
                          PolicyConfig(min_action_px=0.0, seed=seed), workspace, apm=models["apm"])

    for _ in range(3):  # warm-up: first calls allocate
        policy.step(start, goal)
    plan = policy.plan(start, goal)
    figures = {"threads": torch.get_num_threads(), "roadmap_nodes": nodes,
               "roadmap_edges": policy.roadmap.graph.number_of_edges(), "path_nodes": len(plan.path),
               "n_shortest_paths": plan.n_shortest_paths, "repeats": repeats}
    pick_uv = policy.act(start, plan.subgoal(0)).pick_uv
    pair = torch.from_numpy(np.stack([start.height, goal.height])[None])

    def flownet_forward():
        with torch.inference_mode():
            policy.flownet(pair)

    timed = _timed_side_by_side({
        "flownet": flownet_forward,
        "step": lambda: policy.step(start, goal),
        "step_goal_place": lambda: _step_taking_goal_place(policy, start, goal),
        "plan": lambda: policy.plan(start, goal),
        "act": lambda: policy.act(start, plan.subgoal(0)),
        "goal_place": lambda: policy.act_from_pick(start, goal, pick_uv, True),
    }, repeats)
    for name, ms in timed.items():
        figures.update(_figures(name, ms))
    figures["step_flownet_ratio"] = round(float(np.median(timed["step"]) / np.median(timed["flownet"])), 2)
    figures["step_goal_place_ratio"] = round(float(np.median(timed["step_goal_place"]) / np.median(timed["step"])), 3)
    env = _FreeEnv(start)
    run_iim(policy, env, goal, max_steps=repeats + 1)
    figures.update(_figures("iim_step", np.diff(env.times)[1:] * 1000.0))  # the first iteration is a warm-up
    return figures


def _step_taking_goal_place(policy: DeFNetPolicy, start, goal) -> None:
    plan = policy.plan(start, goal)
    subgoal = plan.subgoal(0)
    # a goal image equal to the sub-goal is nowhere lower than it: fold_left_alone holds at any place
    policy.act_on_plan(start, np.stack([subgoal, subgoal]))
