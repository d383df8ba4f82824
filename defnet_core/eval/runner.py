"""`defnet eval`: every (method, goal, trial) on the simulated cell, resumable, in worker processes.

Paper, "Simulation experiments": all methods fold identical goals from the same initial state,
ten times. Here:
- goals are fixed: each goal's state is made once by the oracle folder on the nominal towel
  (sim_bridge.oracle.make_goal_state) and cached in ``OUT/goals/<goal>.npz``;
- trial t has one seed (from ``seed`` and t) that randomises the towel's start pose, its physics and
  the sensor noise (SimCell.reset), the same for every method and goal, so methods start alike;
  the seed also drives the path draws among shortest paths and the random baseline;
- each finished episode is written as ``OUT/episodes/<method>__<goal>__t<trial>.json`` (+ ``.npz``
  with the images the figures show); a rerun skips those, so an interrupted run resumes. A run's
  settings (``OUT/run.json``) must match on resume: results of two settings never mix;
- an episode that raises is recorded as failed with its reason and the others go on;
- the tables, the per-episode CSV and the figures are then written from all records in OUT.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import multiprocessing
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from defnet_core.baselines import METHODS, NEEDS_MODEL, Task, check_methods, run_method
from defnet_core.config import ConfigError, require
from defnet_core.models.checkpoint import atomic_write
from defnet_core.perception import HeightMapObservation
from defnet_core.policy import PolicyConfig

log = logging.getLogger(__name__)
RUN_FORMAT = 1


class EvalError(ConfigError):
    """An evaluation cannot run as asked (settings differ from the folder's run, bad goal cache, ...)."""


# EvalConfig's fields that set the policy (EvalConfig.policy_config), in run.json's order
POLICY_FIELDS = ("min_action_px", "extra_actions", "place_radius_px", "place_gain", "flip_average",
                 "skip_reached_subgoals", "sharpen_subgoals_m", "keep_plan", "goal_place")


@dataclass(frozen=True)
class EvalConfig:
    out_dir: str
    goals_path: str = "goals.yaml"
    methods: tuple[str, ...] = tuple(METHODS)
    trials: int = 10
    model_dir: str = "models/default"  # the CLI passes config.default_model_dir()
    workers: int = 1
    grid: int | None = None  # cloth vertices per side; None: config/sim.yaml's
    seed: int = 0
    max_steps: int | None = None  # None: twice the goal's tier
    min_action_px: float = 10.0
    extra_actions: int = PolicyConfig.extra_actions  # the IIM's action budget: first plan's steps + this
    place_radius_px: float = PolicyConfig.place_radius_px  # the FAM's place: the largest flow within this of the pick
    place_gain: float = PolicyConfig.place_gain  # the FAM's place: pick + this times the flow read there
    flip_average: bool = PolicyConfig.flip_average  # the FAM's flow averaged over the image's mirror flips
    skip_reached_subgoals: bool = PolicyConfig.skip_reached_subgoals  # the IIM's action: first sub-goal not reached
    sharpen_subgoals_m: float = PolicyConfig.sharpen_subgoals_m  # the FPM's sub-goals: observed heights within this
    keep_plan: bool = PolicyConfig.keep_plan  # the IIM: a replan longer than the rest of the last plan gives way to it
    goal_place: bool = PolicyConfig.goal_place  # the FAM: a fold the goal shows left alone placed by the goal's flow
    figures: bool = True

    def __post_init__(self):
        object.__setattr__(self, "methods", tuple(check_methods(self.methods)))
        require(isinstance(self.trials, int) and self.trials >= 1, f"trials must be an int >= 1, got {self.trials!r}")
        require(isinstance(self.workers, int) and self.workers >= 1, f"workers must be an int >= 1, got {self.workers!r}")
        require(self.grid is None or (isinstance(self.grid, int) and 3 <= self.grid <= 64),
                f"grid must be None or an int in [3, 64], got {self.grid!r}")
        require(isinstance(self.seed, int) and self.seed >= 0, f"seed must be an int >= 0, got {self.seed!r}")
        require(self.max_steps is None or (isinstance(self.max_steps, int) and self.max_steps >= 1),
                f"max_steps must be None or an int >= 1, got {self.max_steps!r}")
        require(isinstance(self.min_action_px, (int, float)) and math.isfinite(self.min_action_px)
                and self.min_action_px >= 0, f"min_action_px must be a finite number >= 0, got {self.min_action_px!r}")
        self.policy_config()  # extra_actions, place_radius_px: the policy's own checks, before any episode

    def policy_config(self) -> PolicyConfig:
        return PolicyConfig(**self.policy_settings())

    def policy_settings(self) -> dict:
        """The fields of this config that set the policy (POLICY_FIELDS), by name."""
        return {name: getattr(self, name) for name in POLICY_FIELDS}

    def steps_for(self, tier: int) -> int:
        return 2 * tier if self.max_steps is None else self.max_steps


def trial_seed(base_seed: int, trial: int) -> int:
    """Trial ``trial``'s seed, the same for every method and goal."""
    return int(np.random.SeedSequence([base_seed, trial]).generate_state(1)[0])


def episode_name(method: str, goal: str, trial: int) -> str:
    return f"{method}__{goal}__t{trial:03d}"


# --- the environment the methods see ---------------------------------------------------------------
class SimEnv:
    """SimCell as a policy environment: a pick-and-place the simulator refuses (off the cloth, outside
    the workspace) becomes :class:`~defnet_core.policy.ActionRejected`."""

    def __init__(self, cell):
        self.cell = cell
        self.workspace = cell.workspace

    def observe(self) -> HeightMapObservation:
        return self.cell.observe()

    def execute(self, pick_xy, place_xy):
        from defnet_core.policy import ActionRejected
        from sim_bridge.cloth import SimInputError

        try:
            return self.cell.execute(pick_xy, place_xy)
        except SimInputError as exc:
            raise ActionRejected(str(exc)) from exc


# --- goal states -------------------------------------------------------------------------------------
def _goal_definition(goal) -> str:
    return json.dumps(dataclasses.asdict(goal), sort_keys=True)


def goal_state_path(out_dir: Path, name: str) -> Path:
    return Path(out_dir) / "goals" / f"{name}.npz"


def make_goal_states(config: EvalConfig, goals) -> dict[str, str]:
    """Make (or reuse) every goal's state; {goal name: failure reason} for the goals without a usable
    one (the folds failed, or the goal image fails the policy's goal checks: then no method runs on
    it, so every method is judged on the same goals)."""
    from defnet_core.perception import KinectConfig
    from defnet_core.policy import PolicyInputError, check_goal_image
    from defnet_core.workspace import WorkspaceConfig
    from sim_bridge.oracle import make_goal_state, sim_config_for

    sim_config = sim_config_for(config.grid)
    image_size, threshold = WorkspaceConfig.load().image_size_px, KinectConfig.load().mask_threshold_m
    failures = {}
    for goal in goals:
        path = goal_state_path(config.out_dir, goal.name)
        if path.is_file():
            with np.load(path, allow_pickle=False) as data:
                if str(data["definition"]) != _goal_definition(goal):
                    raise EvalError(f"{path}: goal {goal.name!r} was made from another definition than the goal "
                                    f"file's now; use a new --out folder")
        else:
            try:
                state = make_goal_state(goal, sim_config)
            except Exception as exc:  # a user's goal may fold off the towel: its episodes fail, the rest go on
                failures[goal.name] = f"goal state could not be made: {type(exc).__name__}: {exc}"
                continue
            _write_goal_state(path, goal, state)
        try:
            check_goal_image(load_goal_state(config.out_dir, goal.name)[1], image_size, threshold)
        except PolicyInputError as exc:
            failures[goal.name] = f"goal state unusable: {exc}"
    return failures


def _write_goal_state(path: Path, goal, state) -> None:
    obs = state.observation

    def write(temp: str) -> None:
        with open(temp, "wb") as f:
            np.savez_compressed(f, particles=state.particles, height=obs.height, mask=obs.mask, observed=obs.observed,
                                definition=np.array(_goal_definition(goal)))

    atomic_write(path, write)


def load_goal_state(out_dir: Path, name: str) -> tuple[np.ndarray, HeightMapObservation]:
    with np.load(goal_state_path(out_dir, name), allow_pickle=False) as data:
        return data["particles"], HeightMapObservation(height=data["height"], mask=data["mask"], observed=data["observed"])


# --- one episode (in a worker) ---------------------------------------------------------------------------
_WORKER: dict = {}


def _init_worker(config: EvalConfig) -> None:
    """Per process: one simulated cell, the policy (when a learned method runs), the goal library."""
    import torch

    from defnet_core.policy import DeFNetPolicy
    from sim_bridge.cell import SimCell
    from sim_bridge.goals import GoalLibrary
    from sim_bridge.oracle import sim_config_for

    torch.set_num_threads(1)  # parallelism is over processes
    _WORKER.clear()
    _WORKER["config"] = config
    _WORKER["cell"] = SimCell(sim_config_for(config.grid))
    _WORKER["library"] = GoalLibrary.load(config.goals_path)
    _WORKER["policy"] = (DeFNetPolicy.load(config.model_dir, config.policy_config())
                         if NEEDS_MODEL & set(config.methods) else None)
    _WORKER["goal_states"] = {}


def _action_record(action) -> dict:
    return {"pick_uv": action.pick_uv.tolist(), "place_uv": action.place_uv.tolist(),
            "pick_xy": action.pick_xy.tolist(), "place_xy": action.place_xy.tolist(),
            "length_px": action.length_px}


def run_episode(job: tuple[str, str, int, str | None]) -> dict:
    """Run one (method, goal, trial) in this worker and write its record; the record."""
    from defnet_core.metrics import mask_iou, mean_particle_distance_mm

    method, goal_name, trial, goal_failure = job
    config: EvalConfig = _WORKER["config"]
    goal = _WORKER["library"].get(goal_name)
    seed = trial_seed(config.seed, trial)
    record = {"method": method, "goal": goal_name, "tier": goal.tier, "trial": trial, "seed": seed,
              "status": "failed", "failure": goal_failure, "stop_reason": None, "stop_detail": None,
              "n_actions": None, "error_mm": None, "iou": None, "wall_s": None, "actions": [],
              "n_shortest_paths": [], "plan_steps": [], "plans_kept": [], "start_nodes": [],
              "goal_node_distance": None}
    images = {}
    if goal_failure is None:
        start = time.perf_counter()
        try:
            if goal_name not in _WORKER["goal_states"]:
                _WORKER["goal_states"][goal_name] = load_goal_state(config.out_dir, goal_name)
            goal_particles, goal_observation = _WORKER["goal_states"][goal_name]
            cell = _WORKER["cell"]
            cell.reset(seed)
            episode = run_method(method, SimEnv(cell), Task(goal, goal_observation, config.steps_for(goal.tier), seed),
                                 _WORKER["policy"])
            final = episode.final_observation
            record.update(status="ok", failure=None, stop_reason=episode.stop_reason, stop_detail=episode.stop_detail,
                          n_actions=len(episode.actions),
                          error_mm=mean_particle_distance_mm(cell.particles(), goal_particles),
                          iou=mask_iou(final.mask, goal_observation.mask),
                          actions=[_action_record(a) for a in episode.actions],
                          n_shortest_paths=[p.n_shortest_paths for p in episode.plans],
                          plan_steps=[len(p) for p in episode.plans], plans_kept=[p.kept for p in episode.plans],
                          start_nodes=[p.start_node for p in episode.plans],
                          goal_node_distance=episode.plans[0].goal_distance if episode.plans else None)
            first_plan = episode.plans[0].subgoals if episode.plans else np.zeros((0, *final.height.shape))
            images = {"start": episode.observations[0].height, "final": final.height, "subgoals": first_plan}
        except Exception as exc:  # recorded, never fatal: the other episodes go on
            log.warning("%s failed: %s", episode_name(method, goal_name, trial), exc)
            record["failure"] = f"{type(exc).__name__}: {exc}"
        record["wall_s"] = time.perf_counter() - start
    write_record(config.out_dir, record, images)
    return record


def write_record(out_dir, record: dict, images: dict) -> None:
    """The images first, then the JSON: a JSON file is the mark of a finished episode."""
    base = Path(out_dir) / "episodes" / episode_name(record["method"], record["goal"], record["trial"])
    if images:
        def write_images(temp: str) -> None:
            with open(temp, "wb") as f:
                np.savez_compressed(f, **{k: np.asarray(v, dtype=np.float16) for k, v in images.items()})

        atomic_write(base.with_suffix(".npz"), write_images)
    atomic_write(base.with_suffix(".json"), lambda temp: Path(temp).write_text(json.dumps(record, indent=1)))


def load_records(out_dir) -> list[dict]:
    records = []
    for path in sorted((Path(out_dir) / "episodes").glob("*.json")):
        try:
            records.append(json.loads(path.read_text()))
        except json.JSONDecodeError as exc:  # atomic writes make this unlikely; never use a broken one
            raise EvalError(f"{path}: unreadable episode record ({exc}); delete it to rerun that episode") from exc
    return records


# --- the run -----------------------------------------------------------------------------------------------
def _model_fingerprint(model_dir) -> str:
    """sha256 over the files the policy loads (names and bytes): a resumed run uses the same model."""
    from defnet_core.policy import DeFNetPolicy

    digest = hashlib.sha256()
    for name in (*DeFNetPolicy.MODEL_FILES.values(), DeFNetPolicy.ROADMAP_FILE):
        path = Path(model_dir) / name
        if path.is_file():
            digest.update(name.encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _check_run_settings(config: EvalConfig) -> None:
    from sim_bridge.oracle import sim_config_for

    settings = {"format": RUN_FORMAT, "seed": config.seed, "max_steps": config.max_steps, **config.policy_settings(),
                "sim": dataclasses.asdict(sim_config_for(config.grid)),
                "model": _model_fingerprint(config.model_dir) if NEEDS_MODEL & set(config.methods) else None}
    path = Path(config.out_dir) / "run.json"
    if path.is_file():
        stored = json.loads(path.read_text())
        if stored.get("model") is None or settings["model"] is None:  # a run without a model adopts the first one
            stored["model"] = settings["model"] = stored.get("model") or settings["model"]
        differ = sorted(k for k in settings if json.dumps(settings[k]) != json.dumps(stored.get(k)))
        if differ:
            raise EvalError(f"{config.out_dir} holds a run with other settings ({', '.join(differ)}); "
                            f"use a new --out folder or the same settings")
    atomic_write(path, lambda temp: Path(temp).write_text(json.dumps(settings, indent=1)))


def jobs_to_run(config: EvalConfig, goals, goal_failures: dict[str, str]) -> list[tuple]:
    """The (method, goal, trial, goal failure) without a record yet."""
    done = {p.stem for p in (Path(config.out_dir) / "episodes").glob("*.json")}
    return [(method, goal.name, trial, goal_failures.get(goal.name))
            for trial in range(config.trials) for goal in goals for method in config.methods
            if episode_name(method, goal.name, trial) not in done]


def write_outputs(out_dir: Path, records: list[dict], goals, figures: bool = True) -> list[Path]:
    """tables.md, tables.csv, episodes.csv and (``figures``) one figure per goal and the Table 1 chart."""
    from defnet_core.eval import tables

    out_dir = Path(out_dir)
    outputs = []
    for name, text in (("tables.md", tables.render_markdown(records)), ("tables.csv", tables.render_csv(records)),
                       ("episodes.csv", tables.episodes_csv(records))):
        outputs.append(atomic_write(out_dir / name, lambda temp, text=text: Path(temp).write_text(text)))
    if figures:
        from defnet_core.eval.figures import draw_goal_figure, draw_table1_chart

        for goal in goals:
            mine = [r for r in records if r["goal"] == goal.name]
            if mine and goal_state_path(out_dir, goal.name).is_file():
                outputs.append(draw_goal_figure(out_dir, goal, mine, load_goal_state(out_dir, goal.name)[1]))
        if any(r["status"] == "ok" for r in records):
            outputs.append(draw_table1_chart(out_dir / "figures" / "table1.png", records))
    return outputs


@dataclass
class EvalSummary:
    ran: int  # episodes run now
    skipped: int  # episodes found finished
    failed: int  # failed episodes among all records
    outputs: list[Path]


def run_eval(config: EvalConfig, progress: bool = True) -> EvalSummary:
    from tqdm import tqdm

    from defnet_core.policy import DeFNetPolicy
    from sim_bridge.goals import GoalLibrary

    goals = list(GoalLibrary.load(config.goals_path).goals.values())
    if NEEDS_MODEL & set(config.methods):  # a missing or broken model is one clear error, before any work
        DeFNetPolicy.load(config.model_dir, config.policy_config())
    out = Path(config.out_dir)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    _check_run_settings(config)
    goal_failures = make_goal_states(config, goals)
    jobs = jobs_to_run(config, goals, goal_failures)
    total = len(goals) * len(config.methods) * config.trials
    with tqdm(total=len(jobs), unit="episode", desc="defnet eval", disable=not progress) as bar:
        if config.workers == 1 or len(jobs) <= 1:
            if jobs:
                _init_worker(config)
            for job in jobs:
                run_episode(job)
                bar.update()
            if jobs:
                _WORKER.pop("cell").close()
                _WORKER.clear()
        else:
            context = multiprocessing.get_context("spawn")
            with context.Pool(min(config.workers, len(jobs)), initializer=_init_worker, initargs=(config,)) as pool:
                for _ in pool.imap_unordered(run_episode, jobs):
                    bar.update()
    records = [r for r in load_records(out) if r["goal"] in {g.name for g in goals} and r["method"] in config.methods
               and r["trial"] < config.trials]
    outputs = write_outputs(out, records, goals, figures=config.figures)
    return EvalSummary(ran=len(jobs), skipped=total - len(jobs), failed=sum(r["status"] != "ok" for r in records),
                       outputs=outputs)
