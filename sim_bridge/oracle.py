"""The oracle folder: executes a goal's fold sequence in the simulator with particle knowledge.

It makes the goal states (on the nominal towel, see :func:`sim_bridge.cell.nominal_config`) and is
the "oracle" method of the evaluation: each fold grasps the particle of the goal's material point
wherever it lies now and puts it where the goal's place point was in the flat start pose.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from defnet_core.metrics import mask_iou, mean_particle_distance_mm
from defnet_core.perception import HeightMapObservation
from sim_bridge.cell import SimCell, nominal_config, trial_config
from sim_bridge.cloth import ClothSim, SimConfig
from sim_bridge.fold_geometry import ideal_mirrored_fold
from sim_bridge.goals import Fold, Goal, GoalLibrary


def fold_action(sim: ClothSim, fold: Fold) -> tuple[np.ndarray, np.ndarray]:
    """Table-frame (pick_xy, place_xy) of ``fold`` for the towel as it lies now."""
    nearest = int(np.argmin(np.linalg.norm(sim.material_coords() - np.asarray(fold.pick), axis=1)))
    return sim.particles_table()[nearest, :2], sim.start_pose_xy(fold.place)


@dataclass
class FoldedState:
    """The towel after a fold sequence: particles (N, 3, table frame) and what the Kinect sees."""

    particles: np.ndarray
    observation: HeightMapObservation


@dataclass
class OracleRun:
    start: FoldedState
    steps: list[FoldedState] = field(default_factory=list)
    actions: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)

    @property
    def final(self) -> FoldedState:
        return self.steps[-1] if self.steps else self.start


def execute_goal(cell: SimCell, goal: Goal) -> OracleRun:
    """Fold ``goal`` on the cell's towel as it is now; the state after every fold is recorded."""
    run = OracleRun(start=FoldedState(cell.particles(), cell.observe()))
    for fold in goal.folds:
        pick, place = fold_action(cell.sim, fold)
        cell.execute(pick, place)
        run.actions.append((pick, place))
        run.steps.append(FoldedState(cell.particles(), cell.observe()))
    return run


def sim_config_for(grid: int | None = None, path="sim.yaml", training: bool = False,
                   towel: tuple[float, float] | None = None) -> SimConfig:
    """The configured simulator, optionally with ``grid`` x ``grid`` vertices: as evaluation-like
    runs use it (its ``trials`` section applied: :func:`sim_bridge.cell.trial_config`; ``towel``
    (side_x, side_y) in metres replaces the trials' sides), or with ``training`` every range as
    configured (``defnet generate``)."""
    config = SimConfig.load(path)
    if grid is not None:
        config = dataclasses.replace(config, cloth=dataclasses.replace(config.cloth, vertices_x=grid, vertices_y=grid))
    if training:
        return config
    if towel is not None:
        config = dataclasses.replace(config, trials=dataclasses.replace(config.trials, side_x_m=float(towel[0]),
                                                                        side_y_m=float(towel[1])))
    return trial_config(config)


def make_goal_state(goal: Goal, sim_config: SimConfig) -> FoldedState:
    """The goal's state: its folds executed on the nominal towel."""
    cell = SimCell(nominal_config(sim_config), seed=0)
    try:
        return execute_goal(cell, goal).final
    finally:
        cell.close()


def ideal_fold_error_mm(run: OracleRun, goal: Goal, sim: ClothSim) -> float | None:
    """A one-fold goal's error against the ideal mirrored fold of the run's own start (else None)."""
    if goal.tier != 1:
        return None
    fold = goal.folds[0]
    ideal = ideal_mirrored_fold(run.start.particles, sim.start_pose_xy(fold.pick), sim.start_pose_xy(fold.place),
                                sim.config.cloth.layer_height_m)
    return mean_particle_distance_mm(run.final.particles, ideal)


@dataclass
class OracleReport:
    goal: Goal
    seed: int
    error_mm: float            # trial's final particles vs the goal state's
    iou: float                 # trial's final mask vs the goal's
    ideal_error_mm: float | None
    picture: Path

    def summary(self) -> str:
        lines = [f"goal {self.goal.name} (tier {self.goal.tier}), trial seed {self.seed}:",
                 f"  mean particle distance error to the goal: {self.error_mm:.2f} mm",
                 f"  mask IoU with the goal: {self.iou:.3f}"]
        if self.ideal_error_mm is not None:
            lines.append(f"  error against the ideal mirrored fold: {self.ideal_error_mm:.2f} mm")
        lines.append(f"  picture: {self.picture}")
        return "\n".join(lines)


def run_oracle_fold(goal_name: str, goals_path="goals.yaml", out_dir: Path = Path("out/sim-fold"), seed: int = 1,
                    grid: int | None = None) -> OracleReport:
    """Fold goal ``goal_name`` on a randomised trial towel (``seed``) and compare with the goal state."""
    goal = GoalLibrary.load(goals_path).get(goal_name)
    sim_config = sim_config_for(grid)
    goal_state = make_goal_state(goal, sim_config)
    cell = SimCell(sim_config, seed=seed)
    try:
        run = execute_goal(cell, goal)
        ideal = ideal_fold_error_mm(run, goal, cell.sim)
    finally:
        cell.close()
    picture = draw_run(run, goal_state, goal, Path(out_dir) / f"{goal.name}_seed{seed}.png", cell.workspace)
    return OracleReport(goal=goal, seed=seed, error_mm=mean_particle_distance_mm(run.final.particles, goal_state.particles),
                        iou=mask_iou(run.final.observation.mask, goal_state.observation.mask),
                        ideal_error_mm=ideal, picture=picture)


def draw_run(run: OracleRun, goal_state: FoldedState, goal: Goal, path: Path, workspace) -> Path:
    """Start, the state after each fold (with its pick -> place arrow), final vs goal, the goal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("start", run.start.observation.height, None)]
    for i, (state, action) in enumerate(zip(run.steps, run.actions), start=1):
        panels.append((f"after fold {i}", state.observation.height, action))
    panels.append(("final vs goal", None, None))
    panels.append(("goal", goal_state.observation.height, None))
    vmax = max(0.02, float(goal_state.observation.height.max()))
    fig, axes = plt.subplots(1, len(panels), figsize=(2.6 * len(panels), 2.9))
    for ax, (title, height, action) in zip(axes, panels):
        if height is None:  # overlay: final mask in one channel, goal mask in another
            final, target = run.final.observation.mask > 0, goal_state.observation.mask > 0
            ax.imshow(np.stack([final & ~target, final & target, target & ~final], axis=-1).astype(float))
            title = "final (red) / goal (blue)"
        else:
            ax.imshow(height, cmap="viridis", vmin=0.0, vmax=vmax)
        if action is not None:
            (pu, pv), (qu, qv) = workspace.table_to_pixel(action[0]), workspace.table_to_pixel(action[1])
            ax.annotate("", xy=(qu, qv), xytext=(pu, pv), arrowprops=dict(color="red", arrowstyle="->", lw=1.5))
        ax.set_title(title, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"{goal.name} (tier {goal.tier}): height maps, 0-{vmax * 1000:.0f} mm", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
