"""`defnet generate`: training episodes from the simulated cell, written as HDF5 shards.

An episode (paper, "Training dataset"; REFERENCE.md, FabricFlowNet / LSR data): a flat towel with a
seeded start pose and physics, then 1-4 folds drawn from a family of single-arm fold primitives in
cloth-normalised coordinates (the goal library's language, sim_bridge/goals.py) with noise on the
pick and the place. Every fold is recorded as an action pair <I0, I1, (1, u)> and every state is
observed a second time with fresh sensor noise as a no-action pair <I, I', (0, u)>, which the VAE's
action term needs (LSR-v2). The shard writer derives the action flag from the particles and the
ground-truth flow. Shards are independent (one seed each), so generation is embarrassingly
parallel: worker processes here, or Ray on a cluster (``--ray ADDRESS``).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from defnet_core.config import require
from defnet_core.data.shards import ShardError, ShardMeta, ShardWriter, Transition, generate_shards, shard_path

log = logging.getLogger(__name__)

CORNERS = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
EDGE_MIDPOINTS = np.array([[0.5, 0.0], [1.0, 0.5], [0.5, 1.0], [0.0, 0.5]])
CENTRE = np.array([0.5, 0.5])
# The fold primitives: name -> how (pick, place) is drawn (see _draw_fold).
PRIMITIVES = ("corner_to_centre", "corner_to_opposite_corner", "corner_to_edge_midpoint",
              "corner_to_adjacent_corner", "edge_to_opposite_edge", "random_on_cloth")
CORNER_PRIMITIVES = PRIMITIVES[:4]
# An episode follows one theme, which weights the primitives of its folds (PRIMITIVES' order; a
# theme lists the first fold's weights, then every later fold's). The Latent Space Roadmap needs
# the states of multi-fold sequences to recur across episodes to cluster them (LSR-v2), so most
# episodes keep to two families of fold tasks (corners folded in; a triangle folded further), and a
# share mixes every primitive to widen the covered states (a corner to an edge's middle as often as
# to the centre: it has 8 variants to the centre's 4).
THEMES = {
    "corners_in": ((1, 0, 0, 0, 0, 0), (1, 0, 0, 0, 0, 0)),
    "triangle": ((0, 1, 0, 0, 0, 0), (1, 1, 0, 0, 0, 0)),
    "mixed": ((3, 2, 3, 1, 1, 1), (3, 2, 3, 1, 1, 1)),
}


@dataclass(frozen=True)
class GenerationConfig:
    episodes_per_shard: int = 8
    min_folds: int = 1
    max_folds: int = 4
    theme_weights: tuple[float, ...] = (0.4, 0.4, 0.2)  # in THEMES' order
    pick_noise: float = 0.02      # std of the pick, cloth-normalised (0.02 = 6 mm on a 0.30 m towel)
    place_noise: float = 0.04     # std of the place, cloth-normalised
    no_action_pairs: bool = True
    grid: int | None = None       # vertices per side; None: config/sim.yaml's
    max_redraws: int = 10         # a fold whose pick misses the towel is drawn again this often
    keep_folds_visible: bool = False  # True: no fold lands on or covers a corner folded in either (_draw_fold)

    def __post_init__(self):
        require(isinstance(self.episodes_per_shard, int) and self.episodes_per_shard >= 1,
                f"episodes_per_shard must be an int >= 1, got {self.episodes_per_shard!r}")
        require(isinstance(self.min_folds, int) and isinstance(self.max_folds, int)
                and 1 <= self.min_folds <= self.max_folds <= 8,
                f"need 1 <= min_folds <= max_folds <= 8, got {self.min_folds!r}, {self.max_folds!r}")
        require(len(self.theme_weights) == len(THEMES) and all(w >= 0 for w in self.theme_weights)
                and sum(self.theme_weights) > 0,
                f"theme_weights must be {len(THEMES)} weights >= 0 for {tuple(THEMES)}, got {self.theme_weights!r}")
        require(0.0 <= self.pick_noise <= 0.2, f"pick_noise must be in [0, 0.2], got {self.pick_noise!r}")
        require(0.0 <= self.place_noise <= 0.2, f"place_noise must be in [0, 0.2], got {self.place_noise!r}")
        require(isinstance(self.keep_folds_visible, bool),
                f"keep_folds_visible must be true or false, got {self.keep_folds_visible!r}")
        require(self.grid is None or (isinstance(self.grid, int) and 3 <= self.grid <= 64),
                f"grid must be None or an int in [3, 64], got {self.grid!r}")


def _draw_theme(rng: np.random.Generator, config: GenerationConfig) -> str:
    weights = np.asarray(config.theme_weights, dtype=np.float64)
    return list(THEMES)[rng.choice(len(THEMES), p=weights / weights.sum())]


def _draw_fold(rng: np.random.Generator, weights, used_corners: set[int], keep_folds_visible: bool = False
               ) -> tuple[np.ndarray, np.ndarray, set[int]] | None:
    """(pick, place, the corners this fold takes) in cloth-normalised coordinates, before noise, or
    None when the theme has no fold left. A corner fold picks a free corner, and the corners it
    touches are taken: picking a taken corner would grasp the layer laid on it and undo that fold, which
    no goal of the library does. With ``keep_folds_visible`` a fold also never covers a folded-in
    corner: a corner fold lands only on a free corner (a triangle with a corner folded in, then folded
    in half over that corner, looks like a triangle folded in half: three folds that show as two), and
    an edge fold, which lays one half of the towel on the other, halves a towel with every corner free
    and takes all four (a corner folded in before would end up between the layers or under the new
    one, and its corners lie in pairs on each other afterwards). Covered folds make a state's fold
    count a lie the roadmap cannot plan (BENCHMARKS.md, sim_v5); the shipped model's data was made
    without the option (the same draws as before it existed). A primitive with no such corner left is
    not drawn; random drags, which need none, remain."""
    free = [c for c in range(4) if c not in used_corners]
    landable = set(free) if keep_folds_visible else set(range(4))  # the corners a corner fold may land on

    def adjacent_landings(corner):
        return [c for c in ((corner + 1) % 4, (corner + 3) % 4) if c in landable]

    starts = {  # the corners each corner primitive can start from
        "corner_to_centre": free,
        "corner_to_opposite_corner": [c for c in free if (c + 2) % 4 in landable],
        "corner_to_edge_midpoint": free,
        "corner_to_adjacent_corner": [c for c in free if adjacent_landings(c)],
    }
    weights = np.asarray(weights, dtype=np.float64).copy()
    for i, primitive in enumerate(CORNER_PRIMITIVES):
        if not starts[primitive]:
            weights[i] = 0.0
    if used_corners and keep_folds_visible:
        weights[PRIMITIVES.index("edge_to_opposite_edge")] = 0.0
    if weights.sum() == 0:
        return None
    name = PRIMITIVES[rng.choice(len(PRIMITIVES), p=weights / weights.sum())]
    if name == "edge_to_opposite_edge":
        edge = int(rng.integers(4))
        return EDGE_MIDPOINTS[edge], EDGE_MIDPOINTS[(edge + 2) % 4], set(range(4)) if keep_folds_visible else set()
    if name == "random_on_cloth":
        pick = rng.uniform(0.0, 1.0, size=2)
        return pick, np.clip(pick + rng.normal(0.0, 0.3, size=2), 0.0, 1.0), set()
    corner = int(rng.choice(starts[name]))
    if name == "corner_to_centre":
        return CORNERS[corner], CENTRE, {corner}
    if name == "corner_to_opposite_corner":
        return CORNERS[corner], CORNERS[(corner + 2) % 4], {corner, (corner + 2) % 4}
    if name == "corner_to_edge_midpoint":  # one of the two edges the corner does not touch
        return CORNERS[corner], EDGE_MIDPOINTS[(corner + int(rng.integers(1, 3))) % 4], {corner}
    landing = int(rng.choice(adjacent_landings(corner)))  # corner_to_adjacent_corner
    return CORNERS[corner], CORNERS[landing], {corner, landing}


def episode_seed(base_seed: int, episode: int) -> int:
    """Each episode's own seed, whatever shard or worker runs it (so a resumed run is identical)."""
    return int(np.random.SeedSequence([base_seed, episode]).generate_state(1)[0])


def _observation(cell):
    obs = cell.observe()
    return obs.height, (obs.mask > 0).astype(np.uint8)


def run_episode(cell, config: GenerationConfig, base_seed: int, episode: int) -> list[Transition]:
    """One episode's transitions (action pairs and, if configured, no-action pairs)."""
    seed = episode_seed(base_seed, episode)
    rng = np.random.default_rng(seed)
    cell.reset(seed)
    workspace = cell.workspace
    transitions: list[Transition] = []
    used_corners: set[int] = set()
    height, mask = _observation(cell)
    particles = cell.particles()

    def record(step, before, after, pick, place):
        action_m = np.array([*pick, *place], dtype=np.float64)
        action_px = workspace.table_to_pixel(action_m.reshape(2, 2)).ravel()
        transitions.append(Transition(obs_before=before[0], obs_after=after[0], mask_before=before[1],
                                      mask_after=after[1], particles_before=before[2], particles_after=after[2],
                                      action_px=action_px, action_m=action_m, episode=episode, step=step))

    n_folds = int(rng.integers(config.min_folds, config.max_folds + 1))
    first_weights, later_weights = THEMES[_draw_theme(rng, config)]
    for step in range(n_folds):
        before = (height, mask, particles)
        again = _observation(cell) if config.no_action_pairs else None  # only the sensor noise differs
        executed = _execute_fold(cell, rng, config, first_weights if step == 0 else later_weights, used_corners)
        if executed is None:
            break  # no fold left in the theme, or none could be placed on this towel: the episode ends
        pick, place, taken = executed
        used_corners |= taken
        if config.no_action_pairs:
            record(step, before, (*again, particles), particles[0, :2], particles[0, :2])
        height, mask = _observation(cell)
        particles = cell.particles()
        record(step, before, (height, mask, particles), pick, place)
    return transitions


def _execute_fold(cell, rng, config: GenerationConfig, weights, used_corners: set[int]):
    """Draw a fold of the theme and execute it: (pick, place in table metres, corners taken), or None
    when the theme has no fold left or no drawn fold could be placed (its pick missed the towel)."""
    from sim_bridge.cloth import SimInputError
    from sim_bridge.goals import Fold
    from sim_bridge.oracle import fold_action

    half_roi = cell.workspace.roi_side_m / 2 - 0.01
    for _ in range(config.max_redraws):
        drawn = _draw_fold(rng, weights, used_corners, config.keep_folds_visible)
        if drawn is None:
            return None
        pick_st, place_st, taken = drawn
        fold = Fold(pick=tuple(np.clip(pick_st + rng.normal(0.0, config.pick_noise, 2), 0.0, 1.0)),
                    place=tuple(place_st + rng.normal(0.0, config.place_noise, 2)))
        pick, place = fold_action(cell.sim, fold)
        place = np.clip(place, -half_roi, half_roi)
        try:
            cell.execute(pick, place)
            return pick, place, taken
        except SimInputError:  # the pick missed the towel or left the workspace: draw again
            continue
    return None


_CELLS: dict = {}


def _cell_for(grid):
    """One simulated cell per worker process (building the scene and renderers costs ~1 s)."""
    if grid not in _CELLS:
        from sim_bridge.cell import SimCell
        from sim_bridge.oracle import sim_config_for

        _CELLS[grid] = SimCell(sim_config_for(grid))
    return _CELLS[grid]


def write_shard(index: int, path: Path, config: GenerationConfig, base_seed: int) -> None:
    """Shard ``index``: episodes index*E .. index*E + E - 1 (a failed episode is logged and skipped)."""
    from sim_bridge.cloth import SimulationUnstable

    cell = _cell_for(config.grid)
    meta = ShardMeta(generation_config=asdict(config), seed=base_seed, workspace=cell.workspace)
    with ShardWriter(path, meta) as writer:
        for episode in range(index * config.episodes_per_shard, (index + 1) * config.episodes_per_shard):
            try:
                transitions = run_episode(cell, config, base_seed, episode)
            except SimulationUnstable as exc:
                log.warning("episode %d dropped: %s", episode, exc)
                continue
            for transition in transitions:
                writer.add(transition)


def generate(folder, n_shards: int, config: GenerationConfig, seed: int = 0, workers: int = 1,
             ray_address: str | None = None, progress: bool = True) -> list[Path]:
    """Write the missing shards ``0 .. n_shards-1`` of ``folder`` (complete ones are skipped)."""
    make_shard = functools.partial(write_shard, config=config, base_seed=seed)
    if ray_address is None:
        return generate_shards(folder, n_shards, make_shard, workers=workers, progress=progress)
    return _generate_with_ray(folder, n_shards, make_shard, ray_address, progress)


def _generate_with_ray(folder, n_shards: int, make_shard, address: str, progress: bool) -> list[Path]:
    """The same shards as tasks on a Ray cluster; ``folder`` must be storage every node sees."""
    try:
        import ray
    except ImportError as exc:
        raise ShardError("--ray needs the optional dependency ray (pip install 'ray[default]'), "
                         "installed on every node of the cluster") from exc
    from tqdm import tqdm

    from defnet_core.data.shards import check_shard, missing_shard_indices

    ray.init(address=address)
    task = ray.remote(make_shard)
    pending = {task.remote(index, shard_path(folder, index)): index for index in missing_shard_indices(folder, n_shards)}
    failures = {}
    with tqdm(total=len(pending), unit="shard", disable=not progress) as bar:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            index = pending.pop(done[0])
            try:
                ray.get(done[0])
                reason = check_shard(shard_path(folder, index))
            except Exception as exc:  # noqa: BLE001 - reported below, the other shards go on
                reason = repr(exc)
            if reason is not None:
                failures[index] = reason
            bar.update(1)
    if failures:
        raise ShardError(f"{len(failures)} shard(s) failed: " + "; ".join(f"{i}: {r}" for i, r in sorted(failures.items())))
    return [shard_path(folder, index) for index in range(n_shards)]
