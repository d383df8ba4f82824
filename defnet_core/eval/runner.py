"""`defnet eval`: every (method, goal, trial) on the simulated cell, resumable, in worker processes.

Paper, "Simulation experiments": all methods fold identical goals "from the same initial fabric
state", ten times. Here trial t has one seed (from ``seed`` and t) that randomises the towel's start
pose, its physics and the sensor noise (SimCell.reset), the same for every method and goal, so the
methods start alike; the seed also drives the path draws among shortest paths and the random
baseline. Two protocols say where the goal comes from:
- ``same_start`` (the paper's, the default): trial t's goal state is the oracle's fold of the goal
  from that trial's own start (the same reset: pose, towel, physics and noise draw), and the methods
  get that state's observation as their goal image, then start again from the same reset. The
  oracle's own row then measures the simulator's repeatability: one reset folded twice by the same
  actions (0 mm when the simulation is deterministic, as MuJoCo's is on one machine);
- ``fixed_goal``: each goal's state is made once by the oracle on the nominal towel
  (sim_bridge.oracle.make_goal_state), a goal image taken at another placement of the towel than
  every trial's start; the error then includes that offset (the oracle's row shows how much);
- goal states are cached in ``OUT/goals/`` (``<goal>.npz`` fixed, ``<goal>__t<trial>.npz`` same
  start) and made in the worker processes too;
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
PROTOCOLS = ("same_start", "fixed_goal")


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
    protocol: str = "same_start"  # PROTOCOLS: where each trial's goal state comes from (module docstring)
    trials: int = 10
    model_dir: str = "models/default"  # the CLI passes config.default_model_dir()
    workers: int = 1
    grid: int | None = None  # cloth vertices per side; None: config/sim.yaml's
    towel: tuple[float, float] | None = None  # the trials' towel (side_x, side_y) in m; None: config/sim.yaml's trials
    seed: int = 0
    max_steps: int | None = None  # None: twice the goal's tier
    min_action_px: float = 10.0
    extra_actions: int | None = PolicyConfig.extra_actions  # the IIM's action budget: first plan's steps + this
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
        require(self.protocol in PROTOCOLS, f"protocol must be one of {', '.join(PROTOCOLS)}, got {self.protocol!r}")
        require(isinstance(self.trials, int) and self.trials >= 1, f"trials must be an int >= 1, got {self.trials!r}")
        require(isinstance(self.workers, int) and self.workers >= 1, f"workers must be an int >= 1, got {self.workers!r}")
        require(self.grid is None or (isinstance(self.grid, int) and 3 <= self.grid <= 64),
                f"grid must be None or an int in [3, 64], got {self.grid!r}")
        require(isinstance(self.seed, int) and self.seed >= 0, f"seed must be an int >= 0, got {self.seed!r}")
        if self.towel is not None:
            object.__setattr__(self, "towel", tuple(float(v) for v in self.towel))
            require(len(self.towel) == 2 and all(math.isfinite(v) and 0.1 <= v <= 0.45 for v in self.towel),
                    f"towel must be two sides in [0.1, 0.45] m (the 0.5 m workspace), got {self.towel!r}")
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
        from defnet_core.iim import ActionRejected
        from sim_bridge.cloth import SimInputError

        try:
            return self.cell.execute(pick_xy, place_xy)
        except SimInputError as exc:
            raise ActionRejected(str(exc)) from exc


# --- goal states -------------------------------------------------------------------------------------
def _goal_definition(goal) -> str:
    return json.dumps(dataclasses.asdict(goal), sort_keys=True)


def goal_state_trial(config: EvalConfig, trial: int) -> int | None:
    """The trial whose goal state trial ``trial`` uses: its own (same_start), or None (fixed_goal: one
    state per goal, made on the nominal towel)."""
    return trial if config.protocol == "same_start" else None


def goal_state_path(out_dir: Path, name: str, trial: int | None = None) -> Path:
    return Path(out_dir) / "goals" / (f"{name}.npz" if trial is None else f"{name}__t{trial:03d}.npz")


def goal_state_job(job: tuple[str, int | None]) -> tuple[str, int | None, str | None]:
    """Make (or reuse) one goal state in this worker: (goal, trial, failure reason or None). A goal
    without a usable state (its folds failed, or its image fails the policy's goal checks) runs no
    method on that trial, so every method is judged on the same goals."""
    from defnet_core.policy import PolicyInputError, check_goal_image
    from sim_bridge.oracle import execute_goal, make_goal_state, sim_config_for

    goal_name, trial = job
    config: EvalConfig = _WORKER["config"]
    goal = _WORKER["library"].get(goal_name)
    path = goal_state_path(config.out_dir, goal_name, trial)
    seed = None if trial is None else trial_seed(config.seed, trial)
    if path.is_file():
        with np.load(path, allow_pickle=False) as data:
            stored_seed = int(data["seed"]) if "seed" in data.files else None
            if str(data["definition"]) != _goal_definition(goal) or stored_seed != (-1 if seed is None else seed):
                raise EvalError(f"{path}: goal {goal_name!r} was made from another definition or trial seed than "
                                f"this run's; use a new --out folder")
    else:
        try:
            if trial is None:
                state = make_goal_state(goal, sim_config_for(config.grid, towel=config.towel))
            else:
                _WORKER["cell"].reset(seed)
                state = execute_goal(_WORKER["cell"], goal).final
        except Exception as exc:  # a user's goal may fold off the towel: its episodes fail, the rest go on
            return goal_name, trial, f"goal state could not be made: {type(exc).__name__}: {exc}"
        _write_goal_state(path, goal, state, seed)
    try:
        policy_image_size, threshold = _WORKER["goal_check"]
        check_goal_image(load_goal_state(config.out_dir, goal_name, trial)[1], policy_image_size, threshold)
    except PolicyInputError as exc:
        return goal_name, trial, f"goal state unusable: {exc}"
    return goal_name, trial, None


def _write_goal_state(path: Path, goal, state, seed: int | None) -> None:
    obs = state.observation

    def write(temp: str) -> None:
        with open(temp, "wb") as f:
            np.savez_compressed(f, particles=state.particles, height=obs.height, mask=obs.mask, observed=obs.observed,
                                definition=np.array(_goal_definition(goal)), seed=np.array(-1 if seed is None else seed))

    atomic_write(path, write)


def load_goal_state(out_dir: Path, name: str, trial: int | None = None) -> tuple[np.ndarray, HeightMapObservation]:
    with np.load(goal_state_path(out_dir, name, trial), allow_pickle=False) as data:
        return data["particles"], HeightMapObservation(height=data["height"], mask=data["mask"], observed=data["observed"])


# --- one episode (in a worker) ---------------------------------------------------------------------------
_WORKER: dict = {}


def _init_worker(config: EvalConfig) -> None:
    """Per process: one simulated cell, the policy (when a learned method runs), the goal library."""
    import torch

    from defnet_core.perception import KinectConfig
    from defnet_core.policy import DeFNetPolicy
    from defnet_core.workspace import WorkspaceConfig
    from sim_bridge.cell import SimCell
    from sim_bridge.goals import GoalLibrary
    from sim_bridge.oracle import sim_config_for

    torch.set_num_threads(1)  # parallelism is over processes
    _WORKER.clear()
    _WORKER["config"] = config
    _WORKER["cell"] = SimCell(sim_config_for(config.grid, towel=config.towel))
    _WORKER["library"] = GoalLibrary.load(config.goals_path)
    _WORKER["policy"] = (DeFNetPolicy.load(config.model_dir, config.policy_config())
                         if NEEDS_MODEL & set(config.methods) else None)
    _WORKER["goal_states"] = {}
    _WORKER["goal_check"] = (WorkspaceConfig.load().image_size_px, KinectConfig.load().mask_threshold_m)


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
    record = {"method": method, "goal": goal_name, "tier": goal.tier, "family": getattr(goal, "family", None),
              "trial": trial, "seed": seed,
              "status": "failed", "failure": goal_failure, "stop_reason": None, "stop_detail": None,
              "n_actions": None, "error_mm": None, "iou": None, "wall_s": None, "actions": [],
              "n_shortest_paths": [], "plan_steps": [], "plans_kept": [], "start_nodes": [],
              "goal_node_distance": None}
    images = {}
    if goal_failure is None:
        start = time.perf_counter()
        try:
            key = (goal_name, goal_state_trial(config, trial))
            if key not in _WORKER["goal_states"]:
                if config.protocol == "same_start":  # one trial's goal: used by its methods only
                    _WORKER["goal_states"].clear()
                _WORKER["goal_states"][key] = load_goal_state(config.out_dir, *key)
            goal_particles, goal_observation = _WORKER["goal_states"][key]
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

    settings = {"format": RUN_FORMAT, "protocol": config.protocol, "seed": config.seed, "max_steps": config.max_steps,
                **config.policy_settings(),
                "sim": dataclasses.asdict(sim_config_for(config.grid, towel=config.towel)),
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


def jobs_to_run(config: EvalConfig, goals) -> list[tuple[str, str, int]]:
    """The (method, goal, trial) without a record yet."""
    done = {p.stem for p in (Path(config.out_dir) / "episodes").glob("*.json")}
    return [(method, goal.name, trial)
            for trial in range(config.trials) for goal in goals for method in config.methods
            if episode_name(method, goal.name, trial) not in done]


def goal_jobs_for(config: EvalConfig, jobs) -> list[tuple[str, int | None]]:
    """The goal states the episodes ``jobs`` need, in their order."""
    return list(dict.fromkeys((goal, goal_state_trial(config, trial)) for _, goal, trial in jobs))


def write_outputs(out_dir: Path, records: list[dict], goals, figures: bool = True, protocol: str = "same_start"
                  ) -> list[Path]:
    """tables.md, tables.csv, episodes.csv and (``figures``) one figure per goal and the Table 1 chart."""
    from defnet_core.eval import tables

    out_dir = Path(out_dir)
    outputs = []
    for name, text in (("tables.md", tables.render_markdown(records, protocol)), ("tables.csv", tables.render_csv(records)),
                       ("episodes.csv", tables.episodes_csv(records))):
        outputs.append(atomic_write(out_dir / name, lambda temp, text=text: Path(temp).write_text(text)))
    if figures:
        from defnet_core.eval.figures import draw_goal_figure, draw_table1_chart

        for goal in goals:
            mine = [r for r in records if r["goal"] == goal.name]
            if mine:
                def goal_observation(trial, goal=goal):
                    path = goal_state_path(out_dir, goal.name, trial if protocol == "same_start" else None)
                    return load_goal_state(out_dir, goal.name, trial if protocol == "same_start" else None)[1] \
                        if path.is_file() else None

                outputs.append(draw_goal_figure(out_dir, goal, mine, goal_observation))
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
    jobs = jobs_to_run(config, goals)
    goal_jobs = goal_jobs_for(config, jobs)
    total = len(goals) * len(config.methods) * config.trials
    with tqdm(total=len(goal_jobs) + len(jobs), unit="job", desc="defnet eval", disable=not progress) as bar:
        if config.workers == 1 or len(jobs) <= 1:
            if jobs:
                _init_worker(config)
            failures = {}
            for job in goal_jobs:
                goal, trial, failure = goal_state_job(job)
                failures[goal, trial] = failure
                bar.update()
            for job in jobs:
                run_episode((*job, failures[job[1], goal_state_trial(config, job[2])]))
                bar.update()
            if jobs:
                _WORKER.pop("cell").close()
                _WORKER.clear()
        else:
            context = multiprocessing.get_context("spawn")
            with context.Pool(min(config.workers, len(jobs)), initializer=_init_worker, initargs=(config,)) as pool:
                failures = {}
                for goal, trial, failure in pool.imap_unordered(goal_state_job, goal_jobs):
                    failures[goal, trial] = failure
                    bar.update()
                episode_jobs = [(*job, failures[job[1], goal_state_trial(config, job[2])]) for job in jobs]
                for _ in pool.imap_unordered(run_episode, episode_jobs):
                    bar.update()
    records = [r for r in load_records(out) if r["goal"] in {g.name for g in goals} and r["method"] in config.methods
               and r["trial"] < config.trials]
    outputs = write_outputs(out, records, goals, figures=config.figures, protocol=config.protocol)
    return EvalSummary(ran=len(jobs), skipped=total - len(jobs), failed=sum(r["status"] != "ok" for r in records),
                       outputs=outputs)
