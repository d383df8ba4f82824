"""The DeFNet policy pi = pi_p . pi_a and its Iterative Interactive Module (paper, Sec. "Approach").

- FPM (``plan``): the VAE encodes the current observation and the goal; the Latent Space Roadmap gives
  all shortest paths between their nearest nodes and one is drawn at random (seeded); the paper's
  plan G = <I_0 = I_start, I_1 ... I_{n-1}, I_n = I_goal> is the decoded intermediate nodes followed
  by the goal image itself (Sec. "Method overview": the start and goal states are combined with the
  planned intermediate states). Start node == goal node gives the empty plan. A decoded sub-goal
  takes the observed start's, else the goal's, heights wherever it agrees with them
  (``sharpen_subgoals_m``, :func:`sharpen_subgoal`).
- FAM (``act``): FlowNet's flow from (current, sub-goal), averaged over the image's mirror flips
  (``flip_average``, models/flownet.py flip_averaged_flow: the towel folds alike in a mirrored
  frame, the trained network not quite), masked with the current cloth mask, PickNet's pick,
  place = pick + flow at the pick (defnet_core.models.picknet); the action in pixels and in
  table-frame metres (defnet_core.workspace).
- IIM: the loop, its stops and its action budget are :mod:`defnet_core.iim` (run_iim, IIMRun). The
  action it takes is the FAM's towards the plan's first sub-goal not yet reached (``act_on_plan``):
  a sub-goal towards which the FAM moves the towel less than ``min_action_px`` is one the towel
  already shows; an intermediate fold the goal image shows left alone takes its place from the flow
  towards the goal (``goal_place``, :func:`fold_left_alone`). A replan longer than the rest of the
  plan just acted on is set aside for that rest (``keep_plan``, defnet_core.iim.kept_plan).

No ROS and no simulator here.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from defnet_core.config import require
from defnet_core.lsr import Roadmap
from defnet_core.models.checkpoint import load_model, save_checkpoint
from defnet_core.models.flownet import flip_averaged_flow, flow_folding_down
from defnet_core.models.picknet import pick_and_place_from_flow, place_from_flow
from defnet_core.perception import HeightMapObservation, KinectConfig
from defnet_core.workspace import WorkspaceConfig

class PolicyInputError(ValueError):
    """An observation, goal or sub-goal handed to the policy is unusable; the message names it and why."""


class PolicyModelError(ValueError):
    """A model folder is missing a file or its parts do not fit together; the message names them."""


@dataclass(frozen=True)
class PolicyConfig:
    min_action_px: float = 10.0  # FabricFlowNet drops actions shorter than 10 px (REFERENCE.md)
    place_radius_px: float = 4.0  # FAM place: the largest flow within this of the pick (pick_and_place_from_flow)
    place_gain: float = 1.0  # FAM place: pick + this times the flow read there (pick_and_place_from_flow)
    flip_average: bool = True  # FAM flow: FlowNet averaged over the image's mirror flips (flip_averaged_flow)
    skip_reached_subgoals: bool = True  # FAM: act towards the plan's first sub-goal not yet reached (act_on_plan)
    sharpen_subgoals_m: float = 0.003  # FPM: decoded sub-goals take the start's / goal's heights within this (sharpen_subgoal)
    max_steps: int = 8  # IIM cap: twice the largest tier of the shipped goals
    extra_actions: int | None = 1  # IIM action budget: the first plan's steps + this many (defnet_core.iim); None: none
    keep_plan: bool = True  # IIM: a replan longer than the rest of the plan acted on gives way to it (iim.kept_plan)
    goal_place: bool = True  # FAM: a fold the goal shows left alone is placed by the goal's flow (act_on_plan)
    seed: int = 0  # of the draw among shortest paths; defnet_core.iim.run_iim restarts it every episode
    device: str = "cpu"
    mask_threshold_m: float | None = None  # cloth = height above this; None: config/camera.yaml's threshold

    def __post_init__(self):
        require(isinstance(self.min_action_px, (int, float)) and not isinstance(self.min_action_px, bool)
                and math.isfinite(self.min_action_px) and self.min_action_px >= 0,
                f"min_action_px must be a finite number >= 0 px, got {self.min_action_px!r}")
        require(isinstance(self.place_radius_px, (int, float)) and not isinstance(self.place_radius_px, bool)
                and math.isfinite(self.place_radius_px) and self.place_radius_px >= 0,
                f"place_radius_px must be a finite number >= 0 px, got {self.place_radius_px!r}")
        require(isinstance(self.place_gain, (int, float)) and not isinstance(self.place_gain, bool)
                and math.isfinite(self.place_gain) and self.place_gain > 0,
                f"place_gain must be a finite number > 0, got {self.place_gain!r}")
        require(isinstance(self.flip_average, bool), f"flip_average must be a bool, got {self.flip_average!r}")
        require(isinstance(self.skip_reached_subgoals, bool),
                f"skip_reached_subgoals must be a bool, got {self.skip_reached_subgoals!r}")
        require(isinstance(self.keep_plan, bool), f"keep_plan must be a bool, got {self.keep_plan!r}")
        require(isinstance(self.goal_place, bool), f"goal_place must be a bool, got {self.goal_place!r}")
        require(isinstance(self.sharpen_subgoals_m, (int, float)) and not isinstance(self.sharpen_subgoals_m, bool)
                and math.isfinite(self.sharpen_subgoals_m) and 0 <= self.sharpen_subgoals_m < 0.05,
                f"sharpen_subgoals_m must be a number in [0, 0.05) m, got {self.sharpen_subgoals_m!r}")
        require(isinstance(self.max_steps, int) and not isinstance(self.max_steps, bool) and self.max_steps >= 1,
                f"max_steps must be an int >= 1, got {self.max_steps!r}")
        require(self.extra_actions is None or (isinstance(self.extra_actions, int)
                                                and not isinstance(self.extra_actions, bool) and self.extra_actions >= 0),
                f"extra_actions must be None (no action budget) or an int >= 0, got {self.extra_actions!r}")
        require(isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0,
                f"seed must be an int >= 0, got {self.seed!r}")
        require(isinstance(self.device, str) and (self.device == "cpu" or self.device.startswith("cuda")),
                f"device must be 'cpu' or 'cuda[:N]', got {self.device!r}")
        require(self.mask_threshold_m is None or (isinstance(self.mask_threshold_m, (int, float))
                                                  and math.isfinite(self.mask_threshold_m)
                                                  and 0 < self.mask_threshold_m < 0.1),
                f"mask_threshold_m must be None or in (0, 0.1) m, got {self.mask_threshold_m!r}")


    @classmethod
    def paper(cls, **overrides) -> "PolicyConfig":
        """The paper's DeFNet: the FAM acts towards the plan's first sub-goal as decoded, with the place
        at the pick plus the flow read there (FabricFlowNet's), and the IIM replans after every action
        and follows the replan until the plan is empty, the action too short or ``max_steps``
        (Sec. "Iterative interactive module"); none of this project's heuristics."""
        settings = dict(place_radius_px=0.0, place_gain=1.0, flip_average=False, skip_reached_subgoals=False,
                        sharpen_subgoals_m=0.0, extra_actions=None, keep_plan=False, goal_place=False)
        settings.update(overrides)
        return cls(**settings)


@dataclass
class PlanResult:
    """One FPM plan: the sub-goals of the drawn shortest path, what comes after the start.

    Sub-goal i < n - 1 is decoded from its node's latent when first asked for (the IIM only ever
    needs the first) and sharpened with the start and goal images (sharpen_subgoal, ``sharpen_m``;
    0: as decoded), the last one is the goal image itself."""

    subgoal_latents: np.ndarray  # (n, D): the intermediate nodes' latents, then the goal's own latent
    path: list[int]  # roadmap node ids, start node .. goal node
    n_shortest_paths: int
    start_node: int
    goal_node: int
    goal_distance: float  # L1 latent distance of the goal to its node: large for a goal the roadmap never saw
    goal_height: np.ndarray = field(repr=False)
    decode: Callable[[np.ndarray], np.ndarray] = field(repr=False)  # (B, D) latents -> (B, S, S) metres
    start_height: np.ndarray = field(repr=False)  # the observation planned from
    sharpen_m: float = 0.0  # sharpen_subgoal's tolerance; 0: sub-goals as decoded
    kept: bool = False  # the rest of an earlier plan, kept over a longer replan (iim.kept_plan)
    _decoded: dict = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(self.subgoal_latents)

    def __getitem__(self, i: int) -> np.ndarray:
        return self.subgoal(i)

    @property
    def is_empty(self) -> bool:
        """Start node == goal node: the IIM's stop condition."""
        return len(self) == 0

    def subgoal(self, i: int) -> np.ndarray:
        """Sub-goal ``i`` (S, S) float32 metres."""
        if not 0 <= i < len(self):
            raise IndexError(f"sub-goal {i} of a plan of {len(self)}")
        if i == len(self) - 1:
            return self.goal_height
        if i not in self._decoded:
            self._decoded[i] = self._sharpened(self.decode(self.subgoal_latents[i:i + 1])[0])
        return self._decoded[i]

    def _sharpened(self, decoded: np.ndarray) -> np.ndarray:
        if self.sharpen_m > 0:
            return sharpen_subgoal(decoded, self.start_height, self.goal_height, self.sharpen_m)
        return decoded

    def rest(self, after: int, replan: "PlanResult") -> "PlanResult":
        """This plan's sub-goals after sub-goal ``after``, planned from ``replan``'s observation and
        node (its decoded sub-goals sharpened with that observation)."""
        return dataclasses.replace(self, subgoal_latents=self.subgoal_latents[after + 1:],
                                   path=[replan.start_node, *self.path[after + 2:]], n_shortest_paths=1,
                                   start_node=replan.start_node, start_height=replan.start_height, kept=True,
                                   _decoded={})

    @property
    def subgoals(self) -> np.ndarray:
        """(n, S, S) float32: every sub-goal, the decoded intermediate nodes (in one batch) then the goal."""
        missing = [i for i in range(len(self) - 1) if i not in self._decoded]
        if missing:
            self._decoded.update(zip(missing, map(self._sharpened, self.decode(self.subgoal_latents[missing]))))
        return np.stack([self.subgoal(i) for i in range(len(self))]) if len(self) else np.zeros((0, *self.goal_height.shape), np.float32)


@dataclass(frozen=True)
class Action:
    pick_uv: np.ndarray  # (2,) pixel (u, v) on the cloth
    place_uv: np.ndarray  # (2,) pixel (u, v) inside the image
    pick_xy: np.ndarray  # (2,) table-frame metres
    place_xy: np.ndarray
    length_px: float
    too_short: bool  # shorter than min_action_px: not executed, the IIM stops

    @classmethod
    def from_pixels(cls, pick_uv, place_uv, workspace: WorkspaceConfig, min_action_px: float) -> "Action":
        pick_uv = np.asarray(pick_uv, dtype=np.float64)
        place_uv = np.asarray(place_uv, dtype=np.float64)
        length = float(np.linalg.norm(place_uv - pick_uv))
        return cls(pick_uv=pick_uv, place_uv=place_uv, pick_xy=workspace.pixel_to_table(pick_uv),
                   place_xy=workspace.pixel_to_table(place_uv), length_px=length, too_short=length < min_action_px)


class DeFNetPolicy:
    def __init__(self, vae, flownet, picknet, roadmap: Roadmap, config: PolicyConfig | None = None,
                 workspace: WorkspaceConfig | None = None, apm=None):
        self.config = config or PolicyConfig()
        self.workspace = workspace or WorkspaceConfig.load()
        self.device = torch.device(self.config.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise PolicyModelError(f"device {self.config.device!r} requested but CUDA is not available")
        self.vae = vae.to(self.device).eval()
        self.flownet = flownet.to(self.device).eval()
        self.picknet = picknet.to(self.device).eval()
        self.apm = apm.to(self.device).eval() if apm is not None else None
        self.roadmap = roadmap
        self.image_size = self.workspace.image_size_px
        self.mask_threshold_m = (KinectConfig.load().mask_threshold_m if self.config.mask_threshold_m is None
                                 else self.config.mask_threshold_m)
        self._check_parts()
        self.reset()

    MODEL_FILES = {"vae": "vae.pt", "flownet": "flownet.pt", "picknet": "picknet.pt", "apm": "apm.pt"}
    ROADMAP_FILE = "lsr.npz"

    @classmethod
    def load(cls, model_dir, config: PolicyConfig | None = None, workspace: WorkspaceConfig | None = None
             ) -> "DeFNetPolicy":
        """The policy of a model folder: vae.pt, flownet.pt, picknet.pt, lsr.npz, and apm.pt (optional:
        only the LSR-V2 baseline uses it)."""
        model_dir = Path(model_dir)
        if not model_dir.is_dir():
            raise PolicyModelError(f"model folder {str(model_dir)!r} not found")
        missing = [name for name in (*[f for n, f in cls.MODEL_FILES.items() if n != "apm"], cls.ROADMAP_FILE)
                   if not (model_dir / name).is_file()]
        if missing:
            raise PolicyModelError(f"model folder {str(model_dir)!r} lacks {', '.join(missing)}")
        models = {name: load_model(model_dir / file, name)[0] for name, file in cls.MODEL_FILES.items()
                  if (model_dir / file).is_file()}
        return cls(models["vae"], models["flownet"], models["picknet"], Roadmap.load(model_dir / cls.ROADMAP_FILE),
                   config=config, workspace=workspace, apm=models.get("apm"))

    def save(self, model_dir, data_fingerprint: str = "") -> Path:
        """Write the model folder :meth:`load` reads (checkpoints and roadmap, each atomically)."""
        model_dir = Path(model_dir)
        parts = {"vae": self.vae, "flownet": self.flownet, "picknet": self.picknet, "apm": self.apm}
        for name, model in parts.items():
            if model is not None:
                save_checkpoint(model_dir / self.MODEL_FILES[name], name, model, data_fingerprint)
        self.roadmap.save(model_dir / self.ROADMAP_FILE)
        return model_dir

    def _check_parts(self) -> None:
        s, d = self.image_size, self.vae.config.latent_dim
        sizes = {"flownet": self.flownet.config.image_size, "picknet": self.picknet.config.image_size}
        if self.apm is not None:
            sizes["apm"] = self.apm.config.image_size
        wrong = {name: size for name, size in sizes.items() if size != s}
        if wrong:
            raise PolicyModelError(f"the observations are {s} px (workspace image_size_px) but the model's "
                                   + ", ".join(f"{n} takes {v} px" for n, v in wrong.items()))
        latents = {"roadmap": self.roadmap.latent_dim}
        if self.apm is not None:
            latents["apm"] = self.apm.config.latent_dim
        wrong = {name: dim for name, dim in latents.items() if dim != d}
        if wrong:
            raise PolicyModelError(f"the VAE's latents have {d} dimensions but "
                                   + ", ".join(f"the {n}'s {v}" for n, v in wrong.items()))

    def reset(self, seed: int | None = None) -> None:
        """Restart the draw among shortest paths (from ``seed``, else the config's)."""
        self._rng = np.random.default_rng(self.config.seed if seed is None else seed)

    # --- input checks -----------------------------------------------------------------------------
    def height_map(self, value, name: str) -> np.ndarray:
        return checked_height_map(value, name, self.image_size)

    def cloth_mask(self, height: np.ndarray, name: str) -> np.ndarray:
        return checked_cloth_mask(height, name, self.mask_threshold_m)

    def check_goal(self, goal) -> np.ndarray:
        return check_goal_image(goal, self.image_size, self.mask_threshold_m)

    # --- FPM ----------------------------------------------------------------------------------------
    @torch.inference_mode()
    def encode(self, height_maps: np.ndarray) -> np.ndarray:
        """(B, S, S) metres -> (B, D) latent means."""
        mean, _ = self.vae.encode(torch.from_numpy(np.ascontiguousarray(height_maps)).to(self.device))
        return mean.cpu().numpy().astype(np.float64)

    @torch.inference_mode()
    def decode(self, latents: np.ndarray) -> np.ndarray:
        """(B, D) latents -> (B, S, S) float32 height maps in metres."""
        z = torch.from_numpy(np.asarray(latents, dtype=np.float32)).to(self.device)
        return self.vae.decode_to_height_maps(z, self.image_size).cpu().numpy().astype(np.float32)

    def plan(self, observation, goal) -> PlanResult:
        """The sub-goals of one shortest path from the observation to the goal (raises NoPathError when
        they lie in different roadmap components)."""
        current = self.height_map(observation, "observation")
        goal_height = self.check_goal(goal)
        z_start, z_goal = self.encode(np.stack([current, goal_height]))
        plan = self.roadmap.plan(z_start, z_goal, self._rng)
        latents = np.concatenate([plan.latents[1:-1], z_goal[None]]) if not plan.is_empty else plan.latents[:0]
        return PlanResult(subgoal_latents=latents, path=list(plan.chosen), n_shortest_paths=len(plan.paths),
                          start_node=plan.start_node, goal_node=plan.goal_node,
                          goal_distance=float(np.abs(self.roadmap.node_latents[plan.goal_node] - z_goal).sum()),
                          goal_height=goal_height, decode=self.decode, start_height=current,
                          sharpen_m=self.config.sharpen_subgoals_m)

    # --- FAM ----------------------------------------------------------------------------------------
    @torch.inference_mode()
    def act(self, observation, subgoal) -> Action:
        """FAM: the pick-and-place from ``observation`` towards ``subgoal`` (paper eq. a_i = pi_a(I_i, I_i+1)).
        ``observation`` may be a planned image (a bare height map): its cloth is then what lies above
        the cloth threshold."""
        cloth, flow = self._masked_flow(observation, subgoal, self._fam_flow)
        logits = self.picknet(flow[None])[0, 0]
        pick_place = pick_and_place_from_flow(flow, logits, cloth, self.config.min_action_px, self.picknet.config,
                                              self.config.place_radius_px, self.config.place_gain)
        return Action.from_pixels(pick_place.pick_uv, pick_place.place_uv, self.workspace, self.config.min_action_px)

    def act_on_plan(self, observation, subgoals) -> tuple[int, Action]:
        """The FAM's action towards the first of ``subgoals`` (a PlanResult or (n, S, S) height maps, in
        the plan's order) the towel has not reached, and that sub-goal's index. A sub-goal towards which
        the FAM's action is shorter than ``min_action_px`` counts as reached: the roadmap put the
        observation on another node than the sub-goal's, but the FAM sees nothing to move. Trying the
        later ones then goes on towards the goal where stopping would leave its remaining folds undone
        (a replan after three of four folds whose first node the towel already shows: run_iim's
        action_too_short with a corner unfolded, BENCHMARKS.md). When no sub-goal gives an action, the
        last one's (too short) is returned and the IIM stops. With ``skip_reached_subgoals`` off, the
        first sub-goal's action, the paper's rule. With ``goal_place``, an intermediate corner fold
        (shorter than LEFT_ALONE_MAX_FOLD_PX) that the goal image shows left alone (fold_left_alone)
        keeps its pick and takes its place from the flow towards the goal image, the plan's last
        sub-goal, there (act_from_pick)."""
        if len(subgoals) == 0:
            raise PolicyInputError("the plan holds no sub-goal to act towards")
        last = len(subgoals) - 1 if self.config.skip_reached_subgoals else 0
        for i in range(last + 1):
            action = self.act(observation, subgoals[i])
            if not action.too_short:
                break
        goal = len(subgoals) - 1
        if (self.config.goal_place and not action.too_short and i < goal
                and action.length_px < LEFT_ALONE_MAX_FOLD_PX
                and fold_left_alone(subgoals[i], subgoals[goal], action.place_uv)):
            going_up = bool(action.place_uv[1] < action.pick_uv[1])
            towards_goal = self.act_from_pick(observation, subgoals[goal], action.pick_uv, going_up)
            if not towards_goal.too_short:  # the goal's flow does not move that pick: keep the sub-goal's
                action = towards_goal
        return i, action

    @torch.inference_mode()
    def act_from_pick(self, observation, target, pick_uv, going_up: bool) -> Action:
        """The FAM's action at the given pick: place = pick + the flow towards ``target`` read there,
        for a fold going up the image (v decreasing) or not. One FlowNet pass in the direction the
        network reaches further (flow_folding_down), not the flip average: it comes on top of the
        sub-goal's action in the same step, and four passes more would take the step past bench
        policy's 30 ms (BENCHMARKS.md)."""
        _, flow = self._masked_flow(observation, target, lambda pair: flow_folding_down(self.flownet, pair, going_up))
        place = place_from_flow(flow.cpu().numpy().astype(np.float64), pick_uv, self.config.place_radius_px,
                                self.config.place_gain)
        return Action.from_pixels(pick_uv, place, self.workspace, self.config.min_action_px)

    def _fam_flow(self, pair: torch.Tensor) -> torch.Tensor:
        return flip_averaged_flow(self.flownet, pair) if self.config.flip_average else self.flownet(pair)

    def _masked_flow(self, observation, target, flow_of) -> tuple[np.ndarray, torch.Tensor]:
        """The current cloth mask (S, S) and ``flow_of``'s (2, S, S) flow of the (observation, target)
        pair, zero off that cloth: PickNet learnt on ground-truth flow, zero off the cloth (picknet.py)."""
        current = self.height_map(observation, "observation")
        cloth = self.cloth_mask(current, "observation")
        pair = torch.from_numpy(np.stack([current, self.height_map(target, "subgoal")])[None]).to(self.device)
        return cloth, flow_of(pair)[0] * torch.from_numpy(cloth).to(self.device)

    @torch.inference_mode()
    def act_apm(self, observation, next_latent) -> Action:
        """The LSR-V2 baseline's action: APM(z_current, z_next) (REFERENCE.md, "Latent Space Roadmap").
        The grasp is snapped to the nearest cloth pixel, as the FAM's is, so both action modules are
        judged under the same grasp rule; the place is kept inside the image by the APM's sigmoid."""
        if self.apm is None:
            raise PolicyModelError("this model has no APM (apm.pt): the lsr_apm method needs one")
        current = self.height_map(observation, "observation")
        cloth = self.cloth_mask(current, "observation")
        z_current = torch.from_numpy(self.encode(current[None])).float().to(self.device)
        z_next = torch.as_tensor(np.asarray(next_latent, dtype=np.float32).reshape(1, -1), device=self.device)
        pick, place = self.apm.predict_pixels(z_current, z_next)[0].cpu().numpy().astype(np.float64)
        return Action.from_pixels(nearest_cloth_pixel(pick, cloth), place, self.workspace, self.config.min_action_px)

    def step(self, observation, goal) -> tuple[PlanResult, Action | None]:
        """One FPM + FAM step: the plan and the IIM's action for it (act_on_plan; None: plan empty)."""
        plan = self.plan(observation, goal)
        return plan, (None if plan.is_empty else self.act_on_plan(observation, plan)[1])


# fold_left_alone: the place's neighbourhood (a grasped corner's flap, ~2-3 cm) and "folded again"
# as more than one layer and a half (8 mm a layer, config/sim.yaml) below the sub-goal there: a
# flap folded again takes the layer it lies on along (no fold grasps a folded-in corner alone, the
# generator's rule and the goal library's), two layers; a flap the goal lays a little short of the
# node's place (the node is the training folds' average) leaves its own layer missing, one
LEFT_ALONE_RADIUS_PX = 10.0
LEFT_ALONE_TOLERANCE_M = 0.012
# goal_place asks about corner folds onto the towel (corner to centre: 85 px on the 0.30 m towel at
# 2.5 mm/px), not folds across it (corner to corner: 170 px), whose half-towel flap the later folds
# take up at its edges and for which the flow towards a goal two folds away falls short (BENCHMARKS.md)
LEFT_ALONE_MAX_FOLD_PX = 120.0  # the towel's side


def fold_left_alone(acted, goal, place_uv) -> bool:
    """Whether the ``goal`` image lies nowhere more than LEFT_ALONE_TOLERANCE_M (a layer and a half)
    lower than the sub-goal ``acted`` towards within LEFT_ALONE_RADIUS_PX of the fold's place: the
    flap this fold lays down is not folded again, so where the goal image has it is where it ends.
    Layers stacked on it (corners meeting at the centre) only raise it; a flap laid short of the
    node's place lowers it by its own layer; a flap folded again takes the layer under it along and
    leaves the goal two layers lower there. The plan's sub-goals between are not asked: each is one
    decode more (nearly a FlowNet pass, BENCHMARKS.md), and a decoded node is the blurred one.

    A fold towards a decoded one-corner node runs some 20 px further along the fold than FFN's
    towards the goal image (BENCHMARKS.md, "The IIM's stops", fifth look), and the goal image is
    sharp; but a flap folded again later (the double triangle's first fold) must go where the
    sub-goal has it, which no flow tells (the goal's flow at that pick points past it)."""
    acted = np.asarray(acted)
    h, w = acted.shape
    vv, uu = np.mgrid[:h, :w]
    near = (uu - place_uv[0]) ** 2 + (vv - place_uv[1]) ** 2 <= LEFT_ALONE_RADIUS_PX ** 2
    return float((acted[near] - np.asarray(goal)[near]).max()) <= LEFT_ALONE_TOLERANCE_M


def sharpen_subgoal(decoded: np.ndarray, start: np.ndarray, goal: np.ndarray, tolerance_m: float) -> np.ndarray:
    """A decoded sub-goal (S, S) with the observed start's heights wherever it lies within
    ``tolerance_m`` of them, else the goal's wherever it lies within that of the goal's.

    A roadmap node's decode is the mean of many episodes' states, blurred by their pick and place
    noise and start poses (model card: IoU 0.823 for intermediate nodes), and FlowNet errs more
    towards it than towards an observed goal (4.3 against 2.6 px). Where the sub-goal shows what an
    observed image shows, what the next fold leaves alone (the start) or what is already as the goal
    wants it (the folded-in corner's empty table, the flap where the goal has it), the observed image
    is the sharper picture of the same state (the goal's also in the pose the error is measured
    against). The start
    wins where both agree: the fold leaves those parts where they are. The tolerance, 3 mm, is under
    half a layer (8 mm, config/sim.yaml), so a pixel whose layer count differs keeps its decode."""
    sharpened = np.where(np.abs(decoded - goal) < tolerance_m, goal, decoded)
    return np.where(np.abs(decoded - start) < tolerance_m, start, sharpened).astype(np.float32, copy=False)


def checked_height_map(value, name: str, image_size: int) -> np.ndarray:
    """``value`` (a HeightMapObservation or an (S, S) float array of metres) as float32, checked."""
    height = value.height if isinstance(value, HeightMapObservation) else value
    if not isinstance(height, np.ndarray):
        raise PolicyInputError(f"{name} must be a HeightMapObservation or an ({image_size}, {image_size}) float "
                               f"array, got {type(value).__name__}")
    if height.shape != (image_size, image_size):
        raise PolicyInputError(f"{name} must be a {image_size}x{image_size} height map, got shape {height.shape}")
    if height.dtype not in (np.float32, np.float64):
        raise PolicyInputError(f"{name} must be float32 metres (32FC1), got dtype {height.dtype}")
    if not np.isfinite(height).all():
        raise PolicyInputError(f"{name} holds {int(np.count_nonzero(~np.isfinite(height)))} NaN or infinite height(s)")
    if height.min() < 0:
        raise PolicyInputError(f"{name} holds negative heights (lowest {float(height.min()):.4g} m): heights are "
                               f"metres above the table")
    return height.astype(np.float32, copy=False)


def checked_cloth_mask(height: np.ndarray, name: str, mask_threshold_m: float) -> np.ndarray:
    """The cloth of a height map: height above the cloth threshold; refused when empty.

    One rule for every image the policy sees (an observation, a goal, a decoded sub-goal), and never
    the observation's own mask: ``fam_proposer`` gets the observation as a bare 32FC1 height map,
    so the graph and ``defnet eval`` see the same cloth only if it follows from the heights alone.
    The height mapper's output is 0 off its own mask, so this differs from that mask only where a
    cloth pixel lies lower than the threshold (the towel's edge at half height)."""
    mask = height > mask_threshold_m
    if not mask.any():
        raise PolicyInputError(f"{name} is empty: no cloth (no height above {mask_threshold_m * 1000:.1f} mm) in the "
                               f"workspace")
    return mask


def check_goal_image(goal, image_size: int, mask_threshold_m: float) -> np.ndarray:
    """The goal's height map, after the checks of a goal image: size, dtype, values, some cloth, and all
    of it inside the workspace (cloth on the ROI's border runs out of view: a goal the robot could not
    be shown, let alone reach)."""
    height = checked_height_map(goal, "goal", image_size)
    mask = checked_cloth_mask(height, "goal", mask_threshold_m)
    edge = np.concatenate([mask[0], mask[-1], mask[:, 0], mask[:, -1]])
    if edge.any():
        raise PolicyInputError(f"goal reaches outside the workspace: {int(np.count_nonzero(edge))} cloth pixel(s) on "
                               f"the border of the {image_size} px ROI")
    return height


def nearest_cloth_pixel(uv, cloth_mask: np.ndarray) -> np.ndarray:
    """The cloth pixel (u, v) nearest to ``uv``."""
    cloth = np.argwhere(cloth_mask)  # rows of (v, u)
    v, u = cloth[np.argmin(((cloth - np.asarray(uv, dtype=np.float64)[::-1]) ** 2).sum(axis=1))]
    return np.array([u, v], dtype=np.float64)
