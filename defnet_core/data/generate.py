"""`defnet generate`: training episodes from the simulated cell, written as HDF5 shards.

An episode (paper, "Training dataset"; as FabricFlowNet's and LSR-v2's data): a flat towel of a
seeded size, start pose, physics and sensor noise (every range of config/sim.yaml), then 1-4 folds
of one fold family (corners in, a triangle folded further, a half fold folded further, ...: THEMES)
or of mixed primitives, in cloth-normalised coordinates (the goal library's language,
sim_bridge/goals.py) with noise on the pick and the place. Every fold is recorded as an action pair <I0, I1, (1, u)> and every state is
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

# The fold families an episode follows: explicit fold sequences (pick, place in cloth-normalised
# coordinates of the flat start pose, the goal library's language), each written once for one
# orientation and drawn under one of the square's 8 symmetries (rotations and mirrors about its
# centre), then cut to the episode's fold count, noise on every pick and place. The Latent Space
# Roadmap needs the states of multi-fold sequences to recur across episodes to cluster them (LSR-v2),
# so most episodes keep to these families; ``mixed`` episodes widen the covered states.
#
# A fold picks the folded shape's current corner, and a corner of a stack is picked only where its
# layers are joined: after a diagonal triangle (corner 0 onto corner 2) the triangle's corners are the
# crease's ends (corners 1 and 3, one layer each) and corner 2 with corner 0 on top (picking there
# grasps the top layer and undoes the fold); after a half fold (the -s edge's middle onto the +s
# edge's) the towel is a 2:1 strip whose corners are the crease's ends (0.5, 0) and (0.5, 1) and the
# stacked free corners. A later fold therefore picks a crease end, or a corner whose layers move
# together. No fold covers an earlier one at random: a fold that hides a fold makes the state's fold
# count a lie the roadmap cannot plan (the envelope's cover is one fixed sequence, always the same).
_C0, _C1, _C2, _C3 = (tuple(c) for c in CORNERS.tolist())
_MIDDLE = tuple(CENTRE.tolist())
TEMPLATES: dict[str, tuple[tuple[str, tuple, tuple], ...]] = {
    # a corner onto the middle of an edge it does not touch
    "corner_to_edge": (("corner_to_edge_midpoint", _C0, (1.0, 0.5)),),
    # a triangle, folded in half again: one end of its crease onto the other
    "triangle_in_half": (("corner_to_opposite_corner", _C0, _C2), ("crease_end_to_crease_end", _C1, _C3)),
    # a triangle, then its crease's ends onto the centre
    "triangle_corners_in": (("corner_to_opposite_corner", _C0, _C2), ("crease_end_to_centre", _C1, _MIDDLE),
                            ("crease_end_to_centre", _C3, _MIDDLE)),
    # a half fold (the -s edge's middle onto the +s edge's: the strip s in [0.5, 1]), then the strip
    # folded in half: one end of the crease onto the other (a quarter of the towel), then the
    # quarter's outer corner onto the towel's centre (the goal library's quarter folds)
    "half_in_half": (("edge_to_opposite_edge", (0.0, 0.5), (1.0, 0.5)),
                     ("crease_end_to_crease_end", (0.5, 0.0), (0.5, 1.0)),
                     ("corner_to_centre", (1.0, 1.0), _MIDDLE)),
    # a half fold, then the strip's corners at the crease folded in, 0.35 along each side, side by side
    "half_corners_in": (("edge_to_opposite_edge", (0.0, 0.5), (1.0, 0.5)),
                        ("crease_corner_in", (0.5, 0.0), (0.85, 0.35)), ("crease_corner_in", (0.5, 1.0), (0.85, 0.65))),
    # the envelope: two corners of one side onto the centre, the far half folded over them, then the
    # strip in half (the corners in stay inside, always in the same place, so the state recurs)
    "envelope": (("corner_to_centre", _C0, _MIDDLE), ("corner_to_centre", _C1, _MIDDLE),
                 ("edge_to_opposite_edge", (0.5, 1.0), (0.5, 0.0)),
                 ("crease_end_to_crease_end", (0.0, 0.5), (1.0, 0.5))),
}
# An episode's theme: "corners_in" (1-4 corners onto the centre in a random order), a template, or
# "mixed" (every fold a primitive of MIXED_PRIMITIVES, see _draw_mixed_fold).
THEMES = ("corners_in", *TEMPLATES, "mixed")
MIXED_PRIMITIVES = ("corner_to_centre", "corner_to_opposite_corner", "corner_to_edge_midpoint",
                    "corner_to_adjacent_corner", "edge_to_opposite_edge", "random_on_cloth")
CORNER_PRIMITIVES = MIXED_PRIMITIVES[:4]
# a corner to an edge's middle as often as to the centre: it has 8 variants to the centre's 4
MIXED_WEIGHTS = (3, 2, 3, 1, 1, 1)


@dataclass(frozen=True)
class GenerationConfig:
    episodes_per_shard: int = 8
    min_folds: int = 1
    max_folds: int = 4
    # in THEMES' order: corners_in, corner_to_edge, triangle_in_half, triangle_corners_in,
    # half_in_half, half_corners_in, envelope, mixed
    theme_weights: tuple[float, ...] = (0.25, 0.1, 0.1, 0.1, 0.1, 0.1, 0.05, 0.2)
    pick_noise: float = 0.02      # std of the pick, cloth-normalised (0.02 = 6.5 mm on the nominal 0.325 m towel)
    place_noise: float = 0.04     # std of the place, cloth-normalised
    no_action_pairs: bool = True
    grid: int | None = None       # vertices per side; None: config/sim.yaml's
    max_redraws: int = 10         # a fold whose pick misses the towel is drawn again (its noise) this often

    def __post_init__(self):
        require(isinstance(self.episodes_per_shard, int) and self.episodes_per_shard >= 1,
                f"episodes_per_shard must be an int >= 1, got {self.episodes_per_shard!r}")
        require(isinstance(self.min_folds, int) and isinstance(self.max_folds, int)
                and 1 <= self.min_folds <= self.max_folds <= 8,
                f"need 1 <= min_folds <= max_folds <= 8, got {self.min_folds!r}, {self.max_folds!r}")
        require(len(self.theme_weights) == len(THEMES) and all(w >= 0 for w in self.theme_weights)
                and sum(self.theme_weights) > 0,
                f"theme_weights must be {len(THEMES)} weights >= 0 for {THEMES}, got {self.theme_weights!r}")
        require(0.0 <= self.pick_noise <= 0.2, f"pick_noise must be in [0, 0.2], got {self.pick_noise!r}")
        require(0.0 <= self.place_noise <= 0.2, f"place_noise must be in [0, 0.2], got {self.place_noise!r}")
        require(self.grid is None or (isinstance(self.grid, int) and 3 <= self.grid <= 64),
                f"grid must be None or an int in [3, 64], got {self.grid!r}")
        require(isinstance(self.max_redraws, int) and self.max_redraws >= 1,
                f"max_redraws must be an int >= 1, got {self.max_redraws!r}")


@dataclass(frozen=True)
class PlannedFold:
    """One fold of an episode's plan, before noise: its kind, pick and place (cloth-normalised)."""

    name: str
    pick: tuple[float, float]
    place: tuple[float, float]


def symmetry(point, quarter_turns: int, mirror: bool) -> tuple[float, float]:
    """``point`` (s, t) under one of the unit square's 8 symmetries: mirrored across the diagonal
    s = t if ``mirror``, then turned ``quarter_turns`` x 90 degrees counter-clockwise about the centre."""
    s, t = point[0] - 0.5, point[1] - 0.5
    if mirror:
        s, t = t, s
    for _ in range(quarter_turns % 4):
        s, t = -t, s
    return (s + 0.5, t + 0.5)


def template_variants(name: str) -> list[tuple[PlannedFold, ...]]:
    """Every distinct fold sequence of template ``name`` under the square's symmetries."""
    variants = []
    for quarter_turns in range(4):
        for mirror in (False, True):
            folds = tuple(PlannedFold(step, symmetry(pick, quarter_turns, mirror), symmetry(place, quarter_turns, mirror))
                          for step, pick, place in TEMPLATES[name])
            if folds not in variants:
                variants.append(folds)
    return variants


def draw_episode(rng: np.random.Generator, config: GenerationConfig) -> tuple[str, list[PlannedFold]]:
    """An episode's theme and its folds before noise (no simulation: the rules alone). The fold
    count is drawn in [min_folds, max_folds] and cut to the theme's sequence."""
    weights = np.asarray(config.theme_weights, dtype=np.float64)
    theme = THEMES[rng.choice(len(THEMES), p=weights / weights.sum())]
    n_folds = int(rng.integers(config.min_folds, config.max_folds + 1))
    if theme == "corners_in":
        order = rng.permutation(4)[:n_folds]
        return theme, [PlannedFold("corner_to_centre", tuple(CORNERS[c].tolist()), _MIDDLE) for c in order]
    if theme == "mixed":
        folds, used = [], set()
        for _ in range(n_folds):
            drawn = _draw_mixed_fold(rng, used)
            if drawn is None:
                break
            name, pick, place, taken = drawn
            folds.append(PlannedFold(name, tuple(np.asarray(pick).tolist()), tuple(np.asarray(place).tolist())))
            used |= taken
        return theme, folds
    variants = template_variants(theme)
    return theme, list(variants[int(rng.integers(len(variants)))][:n_folds])


def _draw_mixed_fold(rng: np.random.Generator, used_corners: set[int]
                     ) -> tuple[str, np.ndarray, np.ndarray, set[int]] | None:
    """A mixed episode's next fold on the flat towel's corners: (primitive, pick, place, the corners
    it takes), or None when none is left. A corner fold picks a free corner (a taken one would grasp
    the layer laid on it and undo that fold) and lands only on the centre, an edge's middle or a free
    corner, which it then takes too (landing on a folded-in corner would cover it); an edge fold
    halves a towel with every corner free and takes all four (a corner folded in before would end up
    between the layers or under the new one). Random drags, which need no corner, remain."""
    free = [c for c in range(4) if c not in used_corners]

    def adjacent_landings(corner):
        return [c for c in ((corner + 1) % 4, (corner + 3) % 4) if c in free]

    starts = {  # the corners each corner primitive can start from
        "corner_to_centre": free,
        "corner_to_opposite_corner": [c for c in free if (c + 2) % 4 in free],
        "corner_to_edge_midpoint": free,
        "corner_to_adjacent_corner": [c for c in free if adjacent_landings(c)],
    }
    weights = np.asarray(MIXED_WEIGHTS, dtype=np.float64).copy()
    for i, primitive in enumerate(CORNER_PRIMITIVES):
        if not starts[primitive]:
            weights[i] = 0.0
    if used_corners:
        weights[MIXED_PRIMITIVES.index("edge_to_opposite_edge")] = 0.0
    if weights.sum() == 0:
        return None
    name = MIXED_PRIMITIVES[rng.choice(len(MIXED_PRIMITIVES), p=weights / weights.sum())]
    if name == "edge_to_opposite_edge":
        edge = int(rng.integers(4))
        return name, EDGE_MIDPOINTS[edge], EDGE_MIDPOINTS[(edge + 2) % 4], set(range(4))
    if name == "random_on_cloth":
        pick = rng.uniform(0.0, 1.0, size=2)
        return name, pick, np.clip(pick + rng.normal(0.0, 0.3, size=2), 0.0, 1.0), set()
    corner = int(rng.choice(starts[name]))
    if name == "corner_to_centre":
        return name, CORNERS[corner], CENTRE, {corner}
    if name == "corner_to_opposite_corner":
        return name, CORNERS[corner], CORNERS[(corner + 2) % 4], {corner, (corner + 2) % 4}
    if name == "corner_to_edge_midpoint":  # one of the two edges the corner does not touch
        return name, CORNERS[corner], EDGE_MIDPOINTS[(corner + int(rng.integers(1, 3))) % 4], {corner}
    landing = int(rng.choice(adjacent_landings(corner)))  # corner_to_adjacent_corner
    return name, CORNERS[corner], CORNERS[landing], {corner, landing}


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
    height, mask = _observation(cell)
    particles = cell.particles()

    def record(step, before, after, pick, place):
        action_m = np.array([*pick, *place], dtype=np.float64)
        action_px = workspace.table_to_pixel(action_m.reshape(2, 2)).ravel()
        transitions.append(Transition(obs_before=before[0], obs_after=after[0], mask_before=before[1],
                                      mask_after=after[1], particles_before=before[2], particles_after=after[2],
                                      action_px=action_px, action_m=action_m, episode=episode, step=step))

    theme, plan = draw_episode(rng, config)
    log.debug("episode %d: %s, %s", episode, theme, [fold.name for fold in plan])
    for step, planned in enumerate(plan):
        before = (height, mask, particles)
        again = _observation(cell) if config.no_action_pairs else None  # only the sensor noise differs
        executed = _execute_fold(cell, rng, config, planned)
        if executed is None:
            break  # the fold could not be placed on this towel: the episode ends
        pick, place = executed
        if config.no_action_pairs:
            record(step, before, (*again, particles), particles[0, :2], particles[0, :2])
        height, mask = _observation(cell)
        particles = cell.particles()
        record(step, before, (height, mask, particles), pick, place)
    return transitions


def _execute_fold(cell, rng, config: GenerationConfig, planned: PlannedFold):
    """Execute ``planned`` with noise on its pick and place: (pick, place in table metres), or None
    when no draw of the noise could be placed (the pick missed the towel or left the workspace)."""
    from sim_bridge.cloth import SimInputError
    from sim_bridge.goals import Fold
    from sim_bridge.oracle import fold_action

    half_roi = cell.workspace.roi_side_m / 2 - 0.01
    pick_st, place_st = np.asarray(planned.pick), np.asarray(planned.place)
    for _ in range(config.max_redraws):
        fold = Fold(pick=tuple(np.clip(pick_st + rng.normal(0.0, config.pick_noise, 2), 0.0, 1.0)),
                    place=tuple(place_st + rng.normal(0.0, config.place_noise, 2)))
        pick, place = fold_action(cell.sim, fold)
        place = np.clip(place, -half_roi, half_roi)
        try:
            cell.execute(pick, place)
            return pick, place
        except SimInputError:  # the pick missed the towel or left the workspace: draw again
            continue
    return None


_CELLS: dict = {}


def _cell_for(grid):
    """One simulated cell per worker process (building the scene and renderers costs ~1 s; a reset
    whose towel differs in size from the last one's builds them again)."""
    if grid not in _CELLS:
        from sim_bridge.cell import SimCell
        from sim_bridge.oracle import sim_config_for

        _CELLS[grid] = SimCell(sim_config_for(grid, training=True))  # every range of sim.yaml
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


def _run_shard(make_shard, index: int, path: Path) -> None:
    """A Ray task: one shard (``ray.remote`` takes functions, not the partial itself)."""
    make_shard(index, path)


def _ray_runtime_env() -> dict:
    """The workers run the driver's code with the driver's config files: its package's folder first
    on their path and its config folder (both must be storage every node sees, as the output is)."""
    import os

    import defnet_core
    from defnet_core.config import config_dir

    env = {"PYTHONPATH": str(Path(defnet_core.__file__).resolve().parent.parent),
           "DEFNET_CONFIG_DIR": str(config_dir().resolve())}
    if "MUJOCO_GL" in os.environ:  # the offscreen renderer the driver uses
        env["MUJOCO_GL"] = os.environ["MUJOCO_GL"]
    return {"env_vars": env}


def _generate_with_ray(folder, n_shards: int, make_shard, address: str, progress: bool) -> list[Path]:
    """The same shards as tasks on a Ray cluster; ``folder`` must be storage every node sees."""
    try:
        import ray
    except ImportError as exc:
        raise ShardError("--ray needs ray (requirements.txt), installed on every node of the cluster") from exc
    from tqdm import tqdm

    from defnet_core.data.shards import check_shard, missing_shard_indices

    Path(folder).mkdir(parents=True, exist_ok=True)
    folder = Path(folder).resolve()
    ray.init(address=address, runtime_env=_ray_runtime_env())
    try:
        task = ray.remote(_run_shard)
        pending = {task.remote(make_shard, index, shard_path(folder, index)): index
                   for index in missing_shard_indices(folder, n_shards)}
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
    finally:
        ray.shutdown()  # disconnects this driver; the cluster stays up
    if failures:
        raise ShardError(f"{len(failures)} shard(s) failed: " + "; ".join(f"{i}: {r}" for i, r in sorted(failures.items())))
    return [shard_path(folder, index) for index in range(n_shards)]
