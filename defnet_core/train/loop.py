"""The training loop every part shares: split, epochs, validation, checkpoints, curves, resume, DDP.

A :class:`Part` says what is particular to one model (its datasets, its loss, per-epoch hooks such as
the VAE's adaptive margin); :func:`fit` does the rest:

- the data's episodes are split into train / validation (data/datasets.py split_by_episode), the
  split being the model folder's one setting (config.SplitConfig); the validation loss selects the
  checkpoint kept as ``<part>.pt`` (the epoch of lowest validation loss);
- every epoch writes ``<part>_last.pt`` (weights, optimiser, epoch, history, RNG and the part's
  state) and the loss curves; ``resume=True`` continues from it, refusing a changed config or data;
- a NaN or infinite loss stops training naming the step and the batch (models.check_finite_loss);
- the record names the host it ran on (:func:`host_record`): the same command, seed and data give
  the same weights to the bit on one CPU with one thread count, other weights with another thread
  count, and perhaps on another CPU (BENCHMARKS.md, "What a retrain of the FlowNet gives");
- multi-GPU: started by ``torchrun``, each process sees WORLD_SIZE / RANK / LOCAL_RANK, joins the
  process group, wraps the model in DistributedDataParallel and reads its share of the data through
  a DistributedSampler; the validation sums are all-reduced, and only rank 0 writes files.
"""

from __future__ import annotations

import csv
import io
import math
import os
import platform
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler, RandomSampler
from tqdm import tqdm

from defnet_core.data.datasets import TransitionIndex, split_by_episode
from defnet_core.data.shards import ShardError
from defnet_core.models import check_finite_loss, make_model
from defnet_core.models.checkpoint import atomic_write, load_checkpoint, save_checkpoint
from defnet_core.train.config import SplitConfig, TrainConfig, config_as_data
from defnet_core.train.model_dir import (TrainingError, check_split, curve_paths, data_fingerprint, last_path, load_index,
                                         part_path, update_model_card)

# Fields that may change between a run and its resumption: how long and where, not what is learnt
# (more epochs stretch a decaying learning rate to the new last epoch).
RESUMABLE_FIELDS = ("epochs", "device", "workers")


def host_record() -> dict:
    """What the weights of a seeded run also depend on: the CPU model (its floating-point kernels),
    torch's intra-op thread count (how sums are split) and the torch version."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:  # not Linux
        pass
    return {"cpu": cpu, "threads": torch.get_num_threads(), "torch": str(torch.__version__)}


# --- devices and processes ------------------------------------------------------------------------

def resolve_device(name: str) -> torch.device:
    """``"cpu"``, ``"cuda"`` or ``"cuda:N"``, refusing CUDA where there is none."""
    device = torch.device(name)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise TrainingError(f"device {name!r} requested but CUDA is not available "
                                f"(torch {torch.__version__}, CUDA build {torch.version.cuda or 'none'}); use --device cpu")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise TrainingError(f"device {name!r} requested but only {torch.cuda.device_count()} CUDA device(s) exist")
    return device


@dataclass(frozen=True)
class Processes:
    """This process's place among the training processes (one, unless started by torchrun)."""

    rank: int = 0
    world_size: int = 1

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def start_processes(device_name: str) -> tuple[Processes, torch.device]:
    """Join torchrun's process group when WORLD_SIZE > 1 (NCCL on GPUs, gloo on CPUs), else one process."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return Processes(), resolve_device(device_name)
    local_rank = int(os.environ["LOCAL_RANK"])
    device = resolve_device(device_name)
    if device.type == "cuda":
        device = resolve_device(f"cuda:{local_rank}")
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return Processes(rank=dist.get_rank(), world_size=world_size), device


def current_processes() -> Processes:
    """The process group joined by :func:`start_processes`, if any."""
    if dist.is_available() and dist.is_initialized():
        return Processes(rank=dist.get_rank(), world_size=dist.get_world_size())
    return Processes()


def barrier(processes: Processes) -> None:
    """Wait for every process (files rank 0 writes are complete after it)."""
    if processes.distributed:
        dist.barrier()


def gather(tensor: torch.Tensor, processes: Processes) -> torch.Tensor:
    """The concatenation of ``tensor`` over all processes (itself when there is one). Every process
    must pass the same shape, which a DistributedSampler's equal shares guarantee batch by batch."""
    if not processes.distributed:
        return tensor
    parts = [torch.empty_like(tensor) for _ in range(processes.world_size)]
    dist.all_gather(parts, tensor.contiguous())
    return torch.cat(parts)


# --- what a part provides -------------------------------------------------------------------------

class Part:
    """One model's training: the loop calls these. ``name`` is the model's name in models.MODELS."""

    name: str

    def __init__(self, config: TrainConfig):
        self.config = config
        self.processes = Processes()

    def datasets(self, train: TransitionIndex, val: TransitionIndex, model_dir: Path,
                 device: torch.device) -> tuple[Dataset, Dataset]:
        raise NotImplementedError

    def make_model(self) -> nn.Module:
        return make_model(self.name, self.config.model)

    def fingerprint(self, data: str, model_dir: Path) -> str:
        """What the checkpoint was trained on: the data, and for a part built on another part, that part."""
        return data

    def batch_loss(self, model: nn.Module, batch: dict, training: bool) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The loss to minimise and named per-batch figures (means over the batch) to record."""
        raise NotImplementedError

    def end_epoch(self) -> dict[str, float]:
        """Called after each epoch's training and validation; returns figures to record."""
        return {}

    def state(self) -> dict:
        """What besides the weights the checkpoints' ``extra`` must carry (plain data, own keys)."""
        return {}

    def load_state(self, extra: dict) -> None:
        """Take back :meth:`state` from a checkpoint's ``extra``."""


# --- curves ---------------------------------------------------------------------------------------

def write_curves(model_dir: Path, part: str, history: list[dict]) -> tuple[Path, Path]:
    """``curves/<part>_loss.csv`` (one row per epoch) and a PNG of the train and validation loss."""
    from matplotlib.figure import Figure  # the Agg canvas, no pyplot state: safe in any process

    csv_path, png_path = curve_paths(model_dir, part)
    columns = list(dict.fromkeys(key for row in history for key in row))
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(history)
    atomic_write(csv_path, lambda temp: Path(temp).write_text(text.getvalue()))

    figure = Figure(figsize=(6, 4), dpi=100)
    axes = figure.subplots()
    epochs = [row["epoch"] for row in history]
    for key, label in (("train_loss", "train"), ("val_loss", "validation")):
        axes.plot(epochs, [row[key] for row in history], marker="o", markersize=3, label=label)
    if all(row[key] > 0 for row in history for key in ("train_loss", "val_loss")):
        axes.set_yscale("log")
    axes.set_xlabel("epoch")
    axes.set_ylabel("loss")
    axes.set_title(f"{part} loss")
    axes.grid(True, alpha=0.3)
    axes.legend()
    figure.tight_layout()
    atomic_write(png_path, lambda temp: figure.savefig(temp, format="png"))
    return csv_path, png_path


# --- the loop -------------------------------------------------------------------------------------

@dataclass
class _RunState:
    epoch: int = 0  # epochs completed
    step: int = 0  # optimisation steps taken
    history: list = field(default_factory=list)  # one row of figures per epoch
    best_val_loss: float = math.inf
    best_epoch: int = 0
    wall_time_s: float = 0.0


def _epoch_seed(seed: int, epoch: int) -> int:
    return int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0])


def _to_device(batch: dict, device: torch.device) -> dict:
    return {key: value.to(device, non_blocking=True) for key, value in batch.items()}


def _rng_state(device: torch.device) -> dict:
    """The generators a resumed run must continue (the VAE's reparameterisation noise draws from them)."""
    state = {"cpu": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict, device: torch.device) -> None:
    torch.set_rng_state(state["cpu"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def _resume_state(part: Part, path: Path, fingerprint: str, split: SplitConfig, model: nn.Module,
                  optimiser: torch.optim.Optimizer, device: torch.device) -> _RunState:
    """Load ``<part>_last.pt`` into ``model``, ``optimiser`` and ``part``, refusing one of another config
    (load_checkpoint names model-config mismatches), other training settings, split or data."""
    if not path.is_file():
        raise TrainingError(f"{path}: nothing to resume (no last checkpoint; train without --resume first)")
    checkpoint = load_checkpoint(path, part.name, config=part.config.model)
    extra = checkpoint.extra
    stored, requested = extra["train_config"], config_as_data(part.config)
    problems = [f"{key} {stored.get(key)!r} in checkpoint, {value!r} requested" for key, value in requested.items()
                if key not in RESUMABLE_FIELDS and key != "model" and stored.get(key) != value]
    if extra["split"] != config_as_data(split):
        problems.append(f"split {extra['split']} in checkpoint, {config_as_data(split)} requested")
    if checkpoint.data_fingerprint != fingerprint:
        problems.append(f"trained on data {checkpoint.data_fingerprint}, the data (and parts it builds on) "
                        f"now give {fingerprint}")
    if problems:
        raise TrainingError(f"{path}: cannot resume: " + "; ".join(problems))
    model.load_state_dict(checkpoint.state_dict)
    optimiser.load_state_dict(extra["optimiser"])
    part.load_state(extra)
    _set_rng_state(extra["rng_state"], device)
    return _RunState(epoch=extra["epoch"], step=extra["step"], history=list(extra["history"]),
                     best_val_loss=extra["best_val_loss"], best_epoch=extra["best_epoch"],
                     wall_time_s=extra["wall_time_s"])


def _loader(dataset: Dataset, config: TrainConfig, processes: Processes, shuffle: bool, device: torch.device):
    if processes.distributed:
        sampler = DistributedSampler(dataset, num_replicas=processes.world_size, rank=processes.rank,
                                     shuffle=shuffle, seed=config.seed)
    else:
        # reseeded every epoch from (seed, epoch): a resumed run draws the same batches
        sampler = RandomSampler(dataset, generator=torch.Generator()) if shuffle else None
    return DataLoader(dataset, batch_size=config.batch_size, sampler=sampler, num_workers=config.workers,
                      pin_memory=device.type == "cuda")


def _run_epoch(part: Part, model: nn.Module, loader: DataLoader, device: torch.device, processes: Processes,
               optimiser: torch.optim.Optimizer | None, state: _RunState, epoch: int, bar) -> dict[str, float]:
    """One pass; trains when ``optimiser`` is given. Means over the samples of the figures (all-reduced)."""
    training = optimiser is not None
    model.train(training)
    sums: dict[str, torch.Tensor] = {}
    count = torch.zeros((), dtype=torch.float64, device=device)
    kind = "training" if training else "validation"
    with torch.set_grad_enabled(training):
        for batch_index, batch in enumerate(loader):
            batch = _to_device(batch, device)
            loss, figures = part.batch_loss(model, batch, training)
            check_finite_loss(loss, state.step, batch_index, f"{part.name} {kind} loss (epoch {epoch + 1})")
            if training:
                optimiser.zero_grad(set_to_none=True)
                loss.backward()
                optimiser.step()
                state.step += 1
                bar.update(1)
                bar.set_postfix(epoch=epoch + 1, loss=f"{float(loss.detach()):.4g}")
            size = next(iter(batch.values())).shape[0]
            for name, value in {"loss": loss, **figures}.items():
                sums[name] = sums.get(name, 0.0) + value.detach().double() * size
            count += size
    if processes.distributed:
        names = sorted(sums)
        totals = torch.stack([sums[name] for name in names] + [count])
        dist.all_reduce(totals)
        sums, count = dict(zip(names, totals[:-1])), totals[-1]
    return {name: float(total / count) for name, total in sums.items()}


def fit(part: Part, data_dir, model_dir, split: SplitConfig, resume: bool = False, command: str = "",
        progress: bool = True) -> dict:
    """Train ``part`` on ``data_dir`` into ``model_dir``; returns the part's model.yaml record."""
    config = part.config
    model_dir = Path(model_dir)
    processes, device = start_processes(config.device)
    part.processes = processes
    index = load_index(data_dir)
    check_split(model_dir, split)
    try:
        train_index, val_index = split_by_episode(index, split.val_fraction, split.seed)
    except ShardError as exc:
        raise TrainingError(f"data folder {str(data_dir)!r}: {exc}") from exc
    try:
        train_set, val_set = part.datasets(train_index, val_index, model_dir, device)
    except ShardError as exc:  # e.g. a split with no action pairs for the FAM
        raise TrainingError(f"{part.name}: data folder {str(data_dir)!r} (split {config_as_data(split)}): {exc}") from exc
    fingerprint = part.fingerprint(data_fingerprint(index), model_dir)

    torch.manual_seed(config.seed)
    model = part.make_model().to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    state = (_resume_state(part, last_path(model_dir, part.name), fingerprint, split, model, optimiser, device)
             if resume else _RunState())
    if processes.distributed:
        model = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    train_loader = _loader(train_set, config, processes, shuffle=True, device=device)
    val_loader = _loader(val_set, config, processes, shuffle=False, device=device)

    bar = tqdm(total=config.epochs * len(train_loader), initial=min(state.epoch, config.epochs) * len(train_loader),
               unit="batch", desc=f"train {part.name}", disable=not (progress and processes.is_main))
    for epoch in range(state.epoch, config.epochs):
        started = time.monotonic()
        lr = config.learning_rate(epoch)
        for group in optimiser.param_groups:
            group["lr"] = lr
        if isinstance(train_loader.sampler, DistributedSampler):
            train_loader.sampler.set_epoch(epoch)
        elif isinstance(train_loader.sampler, RandomSampler):
            train_loader.sampler.generator.manual_seed(_epoch_seed(config.seed, epoch))
        if hasattr(train_set, "set_epoch"):  # the augmented datasets draw from (seed, epoch, item)
            train_set.set_epoch(epoch)
        train_figures = _run_epoch(part, model, train_loader, device, processes, optimiser, state, epoch, bar)
        val_figures = _run_epoch(part, model, val_loader, device, processes, None, state, epoch, bar)
        part_figures = part.end_epoch()
        state.epoch = epoch + 1
        state.wall_time_s += time.monotonic() - started
        state.history.append({"epoch": state.epoch, "train_loss": train_figures.pop("loss"),
                              "val_loss": val_figures["loss"], "lr": lr,
                              **{f"train_{k}": v for k, v in train_figures.items()},
                              **{f"val_{k}": v for k, v in val_figures.items() if k != "loss"},
                              **part_figures})
        improved = val_figures["loss"] < state.best_val_loss
        if improved:
            state.best_val_loss, state.best_epoch = val_figures["loss"], state.epoch
        if processes.is_main:
            common = {"train_config": config_as_data(config), "split": config_as_data(split), **part.state()}
            if improved:
                save_checkpoint(part_path(model_dir, part.name), part.name, model, fingerprint,
                                extra={**common, "epoch": state.epoch, "validation": val_figures})
            save_checkpoint(last_path(model_dir, part.name), part.name, model, fingerprint, extra={
                **common, "epoch": state.epoch, "step": state.step, "history": state.history,
                "best_val_loss": state.best_val_loss, "best_epoch": state.best_epoch,
                "wall_time_s": state.wall_time_s, "optimiser": optimiser.state_dict(), "rng_state": _rng_state(device)})
            write_curves(model_dir, part.name, state.history)
    bar.close()
    if not state.history:
        raise TrainingError(f"{part.name}: no epoch was run (epochs={config.epochs})")

    best = state.history[state.best_epoch - 1]
    record = {
        "file": part_path(model_dir, part.name).name,
        "command": command,
        "trained_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "data": {"folder": str(data_dir), "fingerprint": fingerprint, "transitions": len(index),
                 "episodes": int(len(np.unique(index.episode))), "train_episodes": int(len(np.unique(train_index.episode))),
                 "val_episodes": int(len(np.unique(val_index.episode))), "train_samples": len(train_set),
                 "val_samples": len(val_set)},
        "config": config_as_data(config),
        "epochs": state.epoch,
        "best_epoch": state.best_epoch,
        "wall_time_s": round(state.wall_time_s, 2),
        "wall_time_per_epoch_s": round(state.wall_time_s / state.epoch, 3),
        "device": str(device),
        "processes": processes.world_size,
        "host": host_record(),
        "validation": {key.removeprefix("val_"): value for key, value in best.items() if key.startswith("val_")},
    }
    if processes.is_main:
        update_model_card(model_dir, part.name, record, split)
    barrier(processes)
    return record
