"""HDF5 shards of training transitions <I0, I1, (a, u)> (paper, "Training dataset").

One shard, ``shard_NNNNN.h5``, holds whole episodes. Every per-transition dataset has the
transition index as its first axis, is chunked one transition per chunk (random access by the data
loaders reads one chunk per field), compressed (gzip with byte shuffle, or lzf) and checksummed
(Fletcher-32, so a corrupted chunk fails to read instead of returning wrong numbers):

=================  ===============  ===========================================================
dataset            dtype            per-transition shape and meaning
=================  ===============  ===========================================================
obs_before/after   float16          (H, W) height map, metres above the table
mask_before/after  uint8            (H, W) cloth pixels, 0/1
particles_b./a.    float32          (N, 3) particle positions, table frame, metres
action_px          float32          (4,) pick_u, pick_v, place_u, place_v (pixels)
action_m           float32          (4,) pick_x, pick_y, place_x, place_y (table frame, metres)
action_flag        uint8            () a: 1 when the largest particle displacement > threshold
episode            int64            () episode id (unique across the shards of one generation run)
step               int32            () step within the episode
flow               float16          (H, W, 2) ground-truth flow (du, dv) pixels, see data/flow.py
flow_mask          uint8            (H, W) pixels whose flow is known
colour_before/a.   uint8            (H, W, 3) RGB, only in shards written with colour
=================  ===============  ===========================================================

float16 keeps heights to 8 um at 2 cm and 0.25 mm at 0.5 m, and flow to 1/16 px below 64 px (1/8 px
below 256 px), far below the sensor noise and the FlowNet's error.

File attributes: ``format_version``, ``package_version`` (defnet_core.__version__),
``generation_config`` (JSON text), ``seed``, ``workspace`` (JSON of the WorkspaceConfig),
``image_size_px``, ``n_particles``, ``has_colour``, ``action_threshold_m``, ``flow_occlusion_tol_m``,
``flow_dense``, ``created_utc``, and, written last, ``n_transitions`` and ``complete`` = True.

A shard is written under ``shard_NNNNN.h5.partial`` and renamed when complete, so a shard with the
final name is whole; :func:`scan_shards` still checks every shard's structure before it is used, and
reports and skips any that is not a complete shard of this format.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing
import os
import re
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import h5py
import numpy as np

import defnet_core
from defnet_core.config import from_dict, require
from defnet_core.data.flow import ground_truth_flow
from defnet_core.workspace import WorkspaceConfig

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
SHARD_NAME = "shard_{:05d}.h5"
SHARD_NAME_PATTERN = re.compile(r"^shard_\d{5}\.h5$")
TEMP_SUFFIX = ".partial"


class ShardError(ValueError):
    """Base of the errors of this module."""


class TransitionError(ShardError):
    """A transition handed to :class:`ShardWriter` is invalid; the message names field and transition."""


class CorruptShardError(ShardError):
    """A file is not a complete, readable shard of this format; the message names the file and why."""


def shard_path(folder: str | os.PathLike, index: int) -> Path:
    return Path(folder) / SHARD_NAME.format(index)


@dataclass(frozen=True)
class ShardMeta:
    """What a shard records about how it was made, and how its derived labels are computed."""

    generation_config: dict
    seed: int
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    action_threshold_m: float = 0.01     # a = 1 when the largest particle displacement exceeds it
    flow_occlusion_tol_m: float = 0.005  # REFERENCE.md (FabricFlowNet): 5 mm, tested against obs_before
    flow_dense: bool = True              # interpolate the flow onto the cloth pixels (data/flow.py)
    compression: str = "gzip"
    compression_level: int = 4           # gzip only

    def __post_init__(self):
        require(isinstance(self.generation_config, dict),
                f"generation_config must be a mapping, got {type(self.generation_config).__name__}")
        try:
            json.dumps(self.generation_config)
        except (TypeError, ValueError) as exc:
            raise ShardError(f"generation_config must be JSON-serialisable: {exc}") from exc
        require(isinstance(self.seed, (int, np.integer)) and self.seed >= 0,
                f"seed must be an int >= 0, got {self.seed!r}")
        require(isinstance(self.workspace, WorkspaceConfig),
                f"workspace must be a WorkspaceConfig, got {type(self.workspace).__name__}")
        require(0.0 < self.action_threshold_m < 1.0,
                f"action_threshold_m must be in (0, 1) m, got {self.action_threshold_m!r}")
        require(0.0 < self.flow_occlusion_tol_m < 0.1,
                f"flow_occlusion_tol_m must be in (0, 0.1) m, got {self.flow_occlusion_tol_m!r}")
        require(self.compression in ("gzip", "lzf"), f"compression must be 'gzip' or 'lzf', got {self.compression!r}")
        require(isinstance(self.compression_level, int) and 0 <= self.compression_level <= 9,
                f"compression_level must be an int in [0, 9], got {self.compression_level!r}")


@dataclass
class Transition:
    """One step as the generator records it (the writer derives action_flag and the flow)."""

    obs_before: np.ndarray        # (H, W) float height map, metres above the table
    obs_after: np.ndarray
    mask_before: np.ndarray       # (H, W) bool or uint8 0/1, cloth pixels
    mask_after: np.ndarray
    particles_before: np.ndarray  # (N, 3) float, table frame
    particles_after: np.ndarray
    action_px: np.ndarray         # (4,) pick_u, pick_v, place_u, place_v
    action_m: np.ndarray          # (4,) pick_x, pick_y, place_x, place_y, table frame
    episode: int
    step: int
    colour_before: np.ndarray | None = None  # (H, W, 3) uint8 RGB
    colour_after: np.ndarray | None = None


@dataclass(kw_only=True)
class StoredTransition(Transition):
    """A transition read back from a shard, with the labels the writer derived."""

    action_flag: int
    flow: np.ndarray       # (H, W, 2) float32 pixels
    flow_mask: np.ndarray  # (H, W) bool


def _field_specs(image_size: int, n_particles: int, has_colour: bool) -> dict[str, tuple[tuple, np.dtype]]:
    """Every per-transition dataset: name -> (per-transition shape, stored dtype)."""
    image = (image_size, image_size)
    specs = {
        "obs_before": (image, np.float16), "obs_after": (image, np.float16),
        "mask_before": (image, np.uint8), "mask_after": (image, np.uint8),
        "particles_before": ((n_particles, 3), np.float32), "particles_after": ((n_particles, 3), np.float32),
        "action_px": ((4,), np.float32), "action_m": ((4,), np.float32),
        "action_flag": ((), np.uint8), "episode": ((), np.int64), "step": ((), np.int32),
        "flow": (image + (2,), np.float16), "flow_mask": (image, np.uint8),
    }
    if has_colour:
        specs["colour_before"] = (image + (3,), np.uint8)
        specs["colour_after"] = (image + (3,), np.uint8)
    return specs


class ShardWriter:
    """Writes one shard; use as a context manager.

    ``with ShardWriter(path, meta) as writer: writer.add(transition)``. The data goes to
    ``path + '.partial'`` and is renamed to ``path`` (os.replace, atomic within the folder) only when
    the block ends without an exception; otherwise the partial file is deleted, so a crash or an
    invalid transition never leaves a complete-looking shard behind.
    """

    def __init__(self, path: str | os.PathLike, meta: ShardMeta):
        self.path = Path(path)
        if not SHARD_NAME_PATTERN.match(self.path.name):
            raise ShardError(f"shard file name must look like {SHARD_NAME.format(12)!r}, got {self.path.name!r}")
        self.temp_path = self.path.with_name(self.path.name + TEMP_SUFFIX)
        self.meta = meta
        self.n_transitions = 0
        self._file: h5py.File | None = None
        self._specs: dict | None = None
        self._has_colour = False

    def __enter__(self) -> "ShardWriter":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = h5py.File(self.temp_path, "w")
        meta = self.meta
        attrs = self._file.attrs
        attrs["format_version"] = FORMAT_VERSION
        attrs["package_version"] = defnet_core.__version__
        attrs["generation_config"] = json.dumps(meta.generation_config, sort_keys=True)
        attrs["seed"] = int(meta.seed)
        attrs["workspace"] = json.dumps(dataclasses.asdict(meta.workspace))
        attrs["image_size_px"] = meta.workspace.image_size_px
        attrs["action_threshold_m"] = meta.action_threshold_m
        attrs["flow_occlusion_tol_m"] = meta.flow_occlusion_tol_m
        attrs["flow_dense"] = meta.flow_dense
        attrs["created_utc"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
        attrs["complete"] = False
        return self

    def __exit__(self, exc_type, exc, traceback) -> bool:
        if exc_type is not None:
            self._abandon()
            return False
        if self.n_transitions == 0:
            self._abandon()
            raise ShardError(f"{self.path}: no transitions were written; no shard left behind")
        self._file.attrs["n_transitions"] = self.n_transitions
        self._file.attrs["complete"] = True
        self._file.close()
        self._file = None
        with open(self.temp_path, "rb+") as handle:  # on disk before the rename makes it visible
            os.fsync(handle.fileno())
        os.replace(self.temp_path, self.path)
        return False

    def _abandon(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        self.temp_path.unlink(missing_ok=True)

    def add(self, transition: Transition) -> None:
        """Validate ``transition``, derive its action flag and flow, and append it to the shard."""
        if self._file is None:
            raise ShardError(f"{self.path}: ShardWriter.add outside its 'with' block")
        where = f"transition {self.n_transitions} (episode {transition.episode}, step {transition.step})"
        rows = self._validated(transition, where)
        if self._specs is None:
            self._create_datasets(len(rows["particles_before"]), rows.get("colour_before") is not None)
        for name in self._specs:
            dataset = self._file[name]
            dataset.resize(self.n_transitions + 1, axis=0)
            dataset[self.n_transitions] = rows[name]
        self.n_transitions += 1

    def _create_datasets(self, n_particles: int, has_colour: bool) -> None:
        self._specs = _field_specs(self.meta.workspace.image_size_px, n_particles, has_colour)
        self._has_colour = has_colour
        self._file.attrs["n_particles"] = n_particles
        self._file.attrs["has_colour"] = has_colour
        compression = dict(compression="gzip", compression_opts=self.meta.compression_level, shuffle=True) \
            if self.meta.compression == "gzip" else dict(compression="lzf", shuffle=True)
        for name, (shape, dtype) in self._specs.items():
            # one transition per chunk, except the scalar and action columns, read whole by the index
            chunk = (1,) + shape if len(shape) >= 2 else (1024,) + shape
            self._file.create_dataset(name, shape=(0,) + shape, maxshape=(None,) + shape, dtype=dtype,
                                      chunks=chunk, fletcher32=True, **compression)

    def _validated(self, t: Transition, where: str) -> dict[str, np.ndarray]:
        """The transition's stored rows, or TransitionError naming the field and ``where``."""
        size = self.meta.workspace.image_size_px
        image = (size, size)
        n_particles = None if self._specs is None else self._specs["particles_before"][0][0]

        def fail(name, problem):
            raise TransitionError(f"{self.path}: {where}: {name} {problem}")

        def array(name, value, shape, kinds):
            value = np.asarray(value)
            if value.shape != shape:
                fail(name, f"must have shape {shape}, got {value.shape}")
            if value.dtype.kind not in kinds:
                fail(name, f"has dtype {value.dtype}, expected one of kinds {kinds!r}")
            return value

        def real(name, value, shape, stored, kinds="f"):
            value = array(name, value, shape, kinds)
            with np.errstate(over="ignore", invalid="ignore"):  # caught just below, with the field named
                converted = value.astype(stored)
            bad = ~np.isfinite(converted)
            if bad.any():
                fail(name, f"holds NaN/inf (or a value beyond {np.dtype(stored).name}'s range) "
                           f"at index {np.argwhere(bad)[0].tolist()}")
            return converted

        def mask(name, value):
            value = array(name, value, image, "bu")
            if value.dtype.kind == "u" and value.max(initial=0) > 1:
                fail(name, f"must hold 0/1, got a maximum of {value.max()}")
            return value.astype(np.uint8)

        def index(name, value):
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 0:
                fail(name, f"must be an int >= 0, got {value!r}")
            return int(value)

        particles = np.asarray(t.particles_before)
        if particles.ndim != 2 or particles.shape[1] != 3 or len(particles) == 0:
            fail("particles_before", f"must have shape (N, 3) with N > 0, got {particles.shape}")
        if n_particles is not None and len(particles) != n_particles:
            fail("particles_before", f"has {len(particles)} particles, the shard's earlier transitions {n_particles}")
        n_particles = len(particles)

        rows = {
            "obs_before": real("obs_before", t.obs_before, image, np.float16),
            "obs_after": real("obs_after", t.obs_after, image, np.float16),
            "mask_before": mask("mask_before", t.mask_before),
            "mask_after": mask("mask_after", t.mask_after),
            "particles_before": real("particles_before", t.particles_before, (n_particles, 3), np.float32),
            "particles_after": real("particles_after", t.particles_after, (n_particles, 3), np.float32),
            "action_px": real("action_px", t.action_px, (4,), np.float32, kinds="fiu"),
            "action_m": real("action_m", t.action_m, (4,), np.float32, kinds="fiu"),
            "episode": index("episode", t.episode),
            "step": index("step", t.step),
        }
        # the two forms of the action must be the same action (1 px: a pixel may have been rounded)
        from_metres = self.meta.workspace.table_to_pixel(rows["action_m"].reshape(2, 2)).ravel()
        error = np.abs(from_metres - rows["action_px"]).max()
        if error > 1.0:
            fail("action_px", f"{rows['action_px'].tolist()} disagrees with action_m {rows['action_m'].tolist()} "
                              f"(pixels {np.round(from_metres, 2).tolist()}) by {error:.2f} px")

        has_colour = t.colour_before is not None
        if (t.colour_after is not None) != has_colour:
            fail("colour_after" if has_colour else "colour_before", "is missing: give both colours or neither")
        if self._specs is not None and has_colour != self._has_colour:
            fail("colour_before", f"{'given' if has_colour else 'missing'}, unlike the shard's earlier transitions")
        if has_colour:
            rows["colour_before"] = array("colour_before", t.colour_before, image + (3,), "u").astype(np.uint8)
            rows["colour_after"] = array("colour_after", t.colour_after, image + (3,), "u").astype(np.uint8)

        displacement = np.linalg.norm(rows["particles_after"] - rows["particles_before"], axis=1).max()
        rows["action_flag"] = np.uint8(displacement > self.meta.action_threshold_m)
        flow, flow_mask = ground_truth_flow(
            rows["particles_before"], rows["particles_after"], rows["obs_before"].astype(np.float32),
            self.meta.workspace, self.meta.flow_occlusion_tol_m,
            cloth_mask=rows["mask_before"] if self.meta.flow_dense else None)
        rows["flow"] = flow.astype(np.float16)
        rows["flow_mask"] = flow_mask.astype(np.uint8)
        return rows


@dataclass(frozen=True)
class ShardInfo:
    """A shard's attributes, decoded."""

    path: Path
    format_version: int
    package_version: str
    generation_config: dict
    seed: int
    workspace: WorkspaceConfig
    n_transitions: int
    n_particles: int
    has_colour: bool
    action_threshold_m: float
    flow_occlusion_tol_m: float
    flow_dense: bool
    created_utc: str


_REQUIRED_ATTRS = ("format_version", "package_version", "generation_config", "seed", "workspace", "image_size_px",
                   "n_particles", "has_colour", "action_threshold_m", "flow_occlusion_tol_m", "flow_dense",
                   "created_utc", "n_transitions", "complete")


class ShardReader:
    """Read access to one complete shard; opening it checks its structure (CorruptShardError if bad).

    Reads of a damaged chunk (checksum or decompression failure) raise CorruptShardError naming the
    file, the field and the transition.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if self.path.name.endswith(TEMP_SUFFIX):
            raise CorruptShardError(f"{self.path}: a temporary file of an unfinished write, not a shard")
        try:
            self._file = h5py.File(self.path, "r")
        except (OSError, ValueError) as exc:
            raise CorruptShardError(f"{self.path}: cannot be opened as HDF5 (not HDF5, or truncated): {exc}") from exc
        try:
            self.info = self._checked_info()
        except Exception:
            self._file.close()
            raise

    def _checked_info(self) -> ShardInfo:
        def bad(reason):
            return CorruptShardError(f"{self.path}: {reason}")

        attrs = self._file.attrs
        missing = [name for name in _REQUIRED_ATTRS if name not in attrs]
        if "complete" in attrs and not bool(attrs["complete"]):
            raise bad("no completion marker (complete = False): its write did not finish")
        if missing:
            raise bad(f"missing attribute(s) {missing}")
        if int(attrs["format_version"]) != FORMAT_VERSION:
            raise bad(f"format_version {int(attrs['format_version'])}, this code reads {FORMAT_VERSION}")
        try:
            workspace = from_dict(WorkspaceConfig, json.loads(attrs["workspace"]), f"{self.path}: workspace")
            info = ShardInfo(
                path=self.path, format_version=int(attrs["format_version"]),
                package_version=str(attrs["package_version"]),
                generation_config=json.loads(attrs["generation_config"]), seed=int(attrs["seed"]),
                workspace=workspace, n_transitions=int(attrs["n_transitions"]), n_particles=int(attrs["n_particles"]),
                has_colour=bool(attrs["has_colour"]), action_threshold_m=float(attrs["action_threshold_m"]),
                flow_occlusion_tol_m=float(attrs["flow_occlusion_tol_m"]), flow_dense=bool(attrs["flow_dense"]),
                created_utc=str(attrs["created_utc"]))
        except (ValueError, TypeError) as exc:
            raise bad(f"unreadable attributes: {exc}") from exc
        if int(attrs["image_size_px"]) != workspace.image_size_px:
            raise bad(f"image_size_px {int(attrs['image_size_px'])} != workspace's {workspace.image_size_px}")
        specs = _field_specs(workspace.image_size_px, info.n_particles, info.has_colour)
        for name, (shape, dtype) in specs.items():
            if name not in self._file:
                raise bad(f"missing dataset {name!r}")
            dataset = self._file[name]
            if dataset.shape != (info.n_transitions,) + shape or dataset.dtype != dtype:
                raise bad(f"dataset {name!r} is {dataset.shape} {dataset.dtype}, expected "
                          f"{(info.n_transitions,) + shape} {np.dtype(dtype).name}")
        return info

    def __len__(self) -> int:
        return self.info.n_transitions

    def __enter__(self) -> "ShardReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    def read(self, name: str, row: int | slice = slice(None)) -> np.ndarray:
        """Dataset ``name`` at transition ``row`` (an int), or whole (default)."""
        if name not in self._file:
            raise KeyError(f"{self.path}: no dataset {name!r}")
        if isinstance(row, (int, np.integer)) and not 0 <= row < len(self):
            raise IndexError(f"{self.path}: transition {row} out of range [0, {len(self)})")
        try:
            return self._file[name][row]
        except OSError as exc:
            raise CorruptShardError(f"{self.path}: dataset {name!r}, transition {row}: damaged data: {exc}") from exc

    def transition(self, row: int) -> StoredTransition:
        colour = {name: self.read(name, row) for name in ("colour_before", "colour_after")} if self.info.has_colour else {}
        return StoredTransition(
            obs_before=self.read("obs_before", row).astype(np.float32),
            obs_after=self.read("obs_after", row).astype(np.float32),
            mask_before=self.read("mask_before", row).astype(bool), mask_after=self.read("mask_after", row).astype(bool),
            particles_before=self.read("particles_before", row), particles_after=self.read("particles_after", row),
            action_px=self.read("action_px", row), action_m=self.read("action_m", row),
            episode=int(self.read("episode", row)), step=int(self.read("step", row)),
            action_flag=int(self.read("action_flag", row)),
            flow=self.read("flow", row).astype(np.float32), flow_mask=self.read("flow_mask", row).astype(bool),
            **colour)


def check_shard(path: str | os.PathLike, verify_data: bool = False) -> str | None:
    """None when ``path`` is a complete shard, else the reason it is not.

    ``verify_data`` also reads every byte of data (checksums, decompression, finite heights): slower,
    for a one-off audit.
    """
    path = Path(path)
    if path.name.endswith(TEMP_SUFFIX):
        return "a temporary file of an unfinished write"
    if not SHARD_NAME_PATTERN.match(path.name):
        return f"name does not match {SHARD_NAME.format(0)!r}"
    if not path.is_file():
        return "does not exist" if not path.exists() else "is not a file"
    try:
        with ShardReader(path) as reader:
            if verify_data:
                for name in _field_specs(reader.info.workspace.image_size_px, reader.info.n_particles,
                                         reader.info.has_colour):
                    values = reader.read(name)
                    if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
                        return f"dataset {name!r} holds NaN/inf"
    except CorruptShardError as exc:
        return str(exc).removeprefix(f"{path}: ")
    return None


def is_complete_shard(path: str | os.PathLike) -> bool:
    return check_shard(path) is None


def scan_shards(folder: str | os.PathLike, verify_data: bool = False) -> tuple[list[Path], list[tuple[Path, str]]]:
    """(complete shards, sorted; [(bad file, reason)]) among the ``shard_*`` files of ``folder``.

    Each bad file is logged as a warning; it is never returned as data.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ShardError(f"shard folder {str(folder)!r} does not exist")
    good, bad = [], []
    for path in sorted(folder.glob("shard_*")):
        reason = check_shard(path, verify_data)
        if reason is None:
            good.append(path)
        else:
            log.warning("skipping %s: %s", path, reason)
            bad.append((path, reason))
    return good, bad


def missing_shard_indices(folder: str | os.PathLike, n_shards: int) -> list[int]:
    """Indices in [0, n_shards) with no complete shard in ``folder``: what a resumed run must write.

    A present but incomplete or corrupt shard counts as missing (it is logged, and rewriting it
    replaces it).
    """
    if not isinstance(n_shards, int) or n_shards < 0:
        raise ShardError(f"n_shards must be an int >= 0, got {n_shards!r}")
    missing = []
    for index in range(n_shards):
        path = shard_path(folder, index)
        reason = check_shard(path)
        if reason is not None:
            if path.exists():
                log.warning("will rewrite %s: %s", path, reason)
            missing.append(index)
    return missing


def generate_shards(folder: str | os.PathLike, n_shards: int, make_shard: Callable[[int, Path], None],
                    workers: int = 1, start_method: str = "spawn", progress: bool = True) -> list[Path]:
    """Write the missing shards of ``folder`` (resume: complete ones are skipped); return all paths.

    ``make_shard(index, path)`` writes shard ``index`` to ``path`` (with a ShardWriter); with
    ``workers`` > 1 it runs in that many worker processes, started by ``start_method`` ("spawn" by
    default: simulators, torch and h5py are not all fork-safe), so it must be picklable: a
    module-level function or a functools.partial of one. A shard that fails is logged and the others go on;
    the failures are raised together at the end, and a rerun resumes from there.
    """
    from tqdm import tqdm

    if not isinstance(workers, int) or workers < 1:
        raise ShardError(f"workers must be an int >= 1, got {workers!r}")
    Path(folder).mkdir(parents=True, exist_ok=True)
    todo = missing_shard_indices(folder, n_shards)
    failures: dict[int, str] = {}
    bar = tqdm(total=n_shards, initial=n_shards - len(todo), unit="shard", disable=not progress)

    def finished(index, error):
        reason = repr(error) if error is not None else check_shard(shard_path(folder, index))
        if reason is not None:
            log.error("shard %d failed: %s", index, reason)
            failures[index] = reason
        bar.update(1)

    if workers == 1:
        for index in todo:
            try:
                make_shard(index, shard_path(folder, index))
                finished(index, None)
            except Exception as exc:  # noqa: BLE001 - reported below, the other shards go on
                finished(index, exc)
    else:
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(start_method)) as pool:
            futures = {pool.submit(make_shard, index, shard_path(folder, index)): index for index in todo}
            for future in as_completed(futures):
                finished(futures[future], future.exception())
    bar.close()
    if failures:
        raise ShardError(f"{len(failures)} shard(s) failed in {folder}: "
                         + "; ".join(f"{index}: {reason}" for index, reason in sorted(failures.items())))
    return [shard_path(folder, index) for index in range(n_shards)]
