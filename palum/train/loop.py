"""Training: L = L_rec + 20 L_cyc + 7 L_root, AdamW, random target skeletons.

One loop serves every device: CPU, one CUDA GPU (bf16 autocast) and many GPUs
(or CPU processes) under torchrun with DistributedDataParallel (nccl on GPUs,
gloo on CPU). :func:`train` reads top to bottom, one phase a function:

    setup      -> processes, device, the training data, the run's meta (_open_data, _run_meta)
    resume     -> the checkpoint to continue, or the weights to fine-tune from (_resume_payload,
                  _resume_step, _fine_tuning_weights)
    model      -> model, optimiser and their resumed states, RNG included (_model_and_optimizer)
    batches    -> the batch stream and the validator (_batch_stream, _validator)
    loop       -> lr, batch, train_step, log, validate (_TrainingLoop; losses.csv: palum.train.log)
    checkpoint -> every ``checkpoint_every`` steps and at the end
    report     -> run.json, loss curve PNG (_finish)

A checkpoint carries the config, the name encoder id and dimension, the
dataset id, the split manifest's hash, the step, the optimiser and RNG states, so
``--resume`` continues exactly and a checkpoint can always say how it was made. It is
plain data (palum.model.checkpoint: tensors and JSON, read with ``weights_only=True``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from pipeline.splits import SplitManifest, read_manifest

from palum.model.checkpoint import CheckpointError, checkpoint_id, load_checkpoint, save_checkpoint
from palum.model.config import PalumConfig
from palum.train.data import CharacterBank, WindowStream, open_training_data, training_batches
from palum.model.network import PalumModel
from palum.train.paired import (
    PairedWindowStream,
    ProportionAugment,
    load_training_clips,
    paired_batches,
)
from palum.model.skeleton_batch import TrainingBatch
from palum.train.log import CSV_HEADER, best_validation, log_row, plot_losses, truncate_losses


class TrainingError(RuntimeError):
    """A training run that cannot start or resume (a checkpoint it cannot read included).

    Checkpoint I/O lives in :mod:`palum.model.checkpoint` and raises its CheckpointError;
    :func:`train` reports those as TrainingError."""


class TrainingObjective(nn.Module):
    """Wraps PalumModel so DistributedDataParallel sees the training step as ``forward``."""

    def __init__(self, model: PalumModel):
        super().__init__()
        self.model = model

    def forward(self, batch: TrainingBatch, cyc_scale: float = 1.0) -> dict[str, torch.Tensor]:
        return self.model.training_step(batch, cyc_scale=cyc_scale)


@dataclass
class TrainOptions:
    dataset: str
    splits: str
    out: str
    steps: int = 3000
    encoder: str = "builtin"
    allow_download: bool = False
    device: str = "auto"             # auto | cpu | cuda | cuda:N
    seed: int = 0
    checkpoint_every: int = 500
    log_every: int = 10
    resume: bool = False
    init_from: str | None = None  # start from these weights (fine-tuning): new optimiser, step 0
    threads: int | None = None       # torch CPU threads (None: torch's default)
    progress: bool = True
    # Score the manifest's validation pairs every N steps (0: never); logged to losses.csv,
    # and the best-scoring weights are kept in OUT/best.pt (model selection).
    validate_every: int = 250
    validation_pairs: int | None = 48  # a fixed, evenly spread subset (None: all)


@dataclass
class DistributedContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    owns_group: bool = False  # train() started the process group, so it destroys it at the end

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _sha256_file(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def lr_at(step: int, base_lr: float, warmup: int = 200, schedule: str = "constant", total_steps: int = 0,
          min_ratio: float = 0.05) -> float:
    """Linear warm-up over ``warmup`` steps, then constant (the paper states a constant lr)
    or cosine decay to ``base_lr * min_ratio`` at step ``total_steps``."""
    if step < warmup:
        return base_lr * (step + 1) / max(1, warmup)
    if schedule != "cosine" or total_steps <= warmup:
        return base_lr
    progress = min(1.0, (step - warmup) / max(1, total_steps - warmup))
    return float(base_lr * (min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))))


def setup_distributed(device: str) -> DistributedContext:
    """Start torch.distributed when launched by torchrun (WORLD_SIZE > 1). A process group the
    caller already started is used as it is, and left for the caller to destroy."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1 and not dist.is_initialized():
        return DistributedContext()
    owns_group = not dist.is_initialized()
    if owns_group:
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    return DistributedContext(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")),
                              owns_group)


def resolve_device(name: str, context: DistributedContext) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        name = f"cuda:{context.local_rank}"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise TrainingError(f"--device {name}: CUDA is not available on this machine (use --device cpu)")
    device = torch.device(name)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return device


def training_characters(manifest: SplitManifest) -> tuple[list[tuple[str, str]], list[str]]:
    clips = manifest.training_clips
    characters = sorted({c for c, _ in clips})
    if not clips:
        raise TrainingError("the split manifest lists no training clips")
    return clips, characters


def _rng_state(device: torch.device) -> dict:
    """This process's RNG states that training draws from: torch CPU and, on a GPU, its CUDA
    generator (decoder noise and dropout are drawn there on CUDA). Not numpy's global one:
    nothing in training draws from it (the data streams have their own seeded generators), and
    saving it made two runs of one command write different checkpoint bytes."""
    state = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict, device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    if state.get("numpy") is not None:  # checkpoints written before 2026-12-15 hold it
        np.random.set_state(state["numpy"])
    if device.type == "cuda" and state.get("cuda") is not None:
        torch.cuda.set_rng_state(state["cuda"], device)


def _checkpoint_rng(device: torch.device, context: DistributedContext) -> dict:
    """Rank 0's RNG states plus, under DDP, every rank's (``ranks``): each rank draws its own
    noise, so each must get its own generator back on resume. Collective: call on every rank."""
    state = _rng_state(device)
    if context.world_size > 1:
        ranks: list = [None] * context.world_size
        dist.all_gather_object(ranks, state)
        state = {**ranks[0], "ranks": ranks}
    return state


def _restore_rng(saved: dict, device: torch.device, context: DistributedContext, seed: int, step: int) -> None:
    ranks = saved.get("ranks")
    if ranks is not None and len(ranks) == context.world_size:
        _set_rng_state(ranks[context.rank], device)
    elif ranks is None and context.world_size == 1:
        _set_rng_state(saved, device)
    else:  # another world size: the data streams differ anyway; give each rank its own fresh generator
        saved_world = len(ranks) if ranks is not None else 1
        if context.is_main:
            print(f"warning: resuming a {saved_world}-process run with {context.world_size} processes: "
                  "the data streams and noise differ from an uninterrupted run", file=sys.stderr)
        torch.manual_seed(seed + context.rank + 1_000_003 * step)


def _rig_augment(config: PalumConfig, options: TrainOptions, dataset, characters: Sequence[str], encoder_id: str,
                 context: DistributedContext):
    """The run's :class:`palum.train.rig_augment.RigAugment`, or None when the config turns it off. Renamed
    joints are embedded with the run's name encoder (--encoder)."""
    if config.augment_rest_degrees <= 0 and config.augment_rename_prob <= 0:
        return None
    from pipeline.names import load_encoder

    from palum.train.rig_augment import RigAugment, renamed_embeddings

    skeletons = {c: dataset.character(c).skeleton for c in characters}
    renamed = {}
    if config.augment_rename_prob > 0:
        encoder = load_encoder(options.encoder, options.allow_download)
        if encoder.encoder_id != encoder_id:
            raise TrainingError(f"--encoder {options.encoder} is {encoder.encoder_id!r}, the dataset's names were "
                                f"embedded with {encoder_id!r}")
        renamed = renamed_embeddings(skeletons, encoder)
    return RigAugment(skeletons, config.augment_rest_degrees, config.augment_rename_prob, config.augment_rig_prob,
                      renamed, seed=options.seed + 1000 * context.rank)


def _initial_weights(path: str | Path, meta: Mapping) -> tuple[dict, int]:
    """(state dict, step) of the checkpoint a fine-tuning run starts from; its name encoder must be
    this run's (the name embeddings are its input)."""
    try:
        payload = load_checkpoint(path)
    except CheckpointError as error:
        raise TrainingError(str(error)) from None
    encoder = (payload.get("meta") or {}).get("name_encoder_id")
    if encoder != meta["name_encoder_id"]:
        raise TrainingError(f"{path}: cannot start from it: trained with name encoder {encoder!r}, this run uses "
                            f"{meta['name_encoder_id']!r}")
    return payload["model"], int(payload.get("step") or 0)


def train_step(objective: nn.Module, model: PalumModel, optimizer: torch.optim.Optimizer, batch: TrainingBatch,
               cyc_scale: float = 1.0, autocast=None) -> dict[str, float]:
    """One optimiser step of the training loop: the objective's losses (``objective`` is a
    :class:`TrainingObjective`, or its DistributedDataParallel wrapper), backward, gradient norm
    clipped at 1, ``optimizer.step()``. Returns the loss terms as floats. The lr is the
    optimiser's (the loop sets it per step); ``autocast`` is a context manager or None."""
    if autocast is None:
        losses = objective(batch, cyc_scale=cyc_scale)
    else:
        with autocast:
            losses = objective(batch, cyc_scale=cyc_scale)
    optimizer.zero_grad(set_to_none=True)
    losses["total"].backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    optimizer.step()
    return {k: float(v.detach()) for k, v in losses.items()}


def train(options: TrainOptions, config: PalumConfig) -> dict:
    """Train (or resume) and return a summary dict. Writes OUT/checkpoint.pt,
    OUT/losses.csv, OUT/losses.png, OUT/run.json."""
    # ---- setup: processes, device, the training data and what the run records (meta)
    context = setup_distributed(options.device if options.device != "auto" else
                                ("cuda" if torch.cuda.is_available() else "cpu"))
    device = resolve_device(options.device, context)
    if options.threads:
        torch.set_num_threads(options.threads)
    out = Path(options.out)
    data = _open_data(options, context)
    config = dataclasses.replace(config, name_emb_dim=data.name_dim)
    meta = _run_meta(options, data, context, device)

    # ---- resume: the checkpoint to continue (its config and step), or the weights to start from
    payload = _resume_payload(out / "checkpoint.pt", options, meta)
    start_step = 0
    if payload is not None:
        config = PalumConfig.from_dict(payload["config"])
        start_step = _resume_step(out / "checkpoint.pt", payload, options)
    initial_weights = _fine_tuning_weights(options, meta) if payload is None else None

    # ---- model, optimiser (and their resumed states, RNG included)
    model, optimizer, objective = _model_and_optimizer(config, options, context, device, initial_weights,
                                                       payload, start_step)
    del payload  # the optimiser state now lives in the optimiser

    # ---- batches and the validator
    bank = CharacterBank.from_dataset(data.dataset, data.encoder_id, data.characters)
    batches = _batch_stream(config, options, data, bank, context)
    validator = _validator(options, data.manifest, bank, context)
    # Exact resume: the stream is deterministic, so fast-forward past the batches already used.
    for _ in range(start_step):
        next(batches)

    # ---- loop (checkpoints every ``checkpoint_every`` steps and at the end)
    loop = _TrainingLoop(options, config, context, device, model, optimizer, objective, batches, validator,
                         meta, out)
    loop.open_log(start_step)
    if validator is not None and initial_weights is not None and start_step == 0:
        loop.score_starting_weights()
    last = loop.run(start_step)

    # ---- report
    return _finish(loop, start_step, last)


@dataclass
class _TrainingData:
    """The split manifest's training clips and characters, and the dataset they are read from."""

    manifest: SplitManifest
    clips: list[tuple[str, str]]
    characters: list[str]
    dataset: object  # palum.train.data's dataset (open_training_data)
    encoder_id: str
    name_dim: int


def _open_data(options: TrainOptions, context: DistributedContext) -> _TrainingData:
    """Read the split manifest and open the dataset with its name embeddings; rank 0 warns when
    the manifest was built from another dataset id."""
    manifest = read_manifest(options.splits)
    clips, characters = training_characters(manifest)
    dataset, encoder_id, name_dim = open_training_data(options.dataset, options.encoder, options.allow_download)
    splits_dataset_id = manifest.dataset_id
    if context.is_main and splits_dataset_id and dataset.dataset_id and splits_dataset_id != dataset.dataset_id:
        print(f"warning: {options.splits} was built from dataset id {splits_dataset_id}, {options.dataset} has id "
              f"{dataset.dataset_id} (re-ingested?); its training clips are taken by name", file=sys.stderr)
    return _TrainingData(manifest, clips, characters, dataset, encoder_id, name_dim)


def _run_meta(options: TrainOptions, data: _TrainingData, context: DistributedContext,
              device: torch.device) -> dict:
    """The checkpoint's ``meta``: how the run was made (encoder, dataset and split ids, world, seed)."""
    return {
        "name_encoder_id": data.encoder_id, "name_encoder_dim": data.name_dim,
        "dataset": str(Path(options.dataset).resolve()), "dataset_id": data.dataset.dataset_id,
        "splits": str(options.splits), "splits_sha256": _sha256_file(options.splits),
        "splits_dataset_id": data.manifest.dataset_id,
        "training_characters": data.characters, "training_clips": len(data.clips),
        "world_size": context.world_size, "device": str(device),
        "seed": options.seed, "command": " ".join(sys.argv),
    }


def _resume_payload(checkpoint_path: Path, options: TrainOptions, meta: Mapping) -> dict | None:
    """The checkpoint ``--resume`` continues (None when there is none to continue). Refuses an
    inference checkpoint, one of another encoder, dataset, manifest or seed, and an existing
    checkpoint without ``--resume``."""
    if options.resume and checkpoint_path.exists():
        try:
            payload = load_checkpoint(checkpoint_path)
        except CheckpointError as error:
            raise TrainingError(str(error)) from None
        if not payload.get("optimizer") or not payload.get("rng"):
            raise TrainingError(f"{checkpoint_path}: cannot resume: an inference checkpoint (no optimiser or RNG "
                                "state, e.g. from export_checkpoint)")
        old = payload.get("meta") or {}
        for key in ("name_encoder_id", "dataset_id", "splits_sha256", "seed"):
            if old.get(key) != meta[key]:
                raise TrainingError(f"{checkpoint_path}: cannot resume: {key} was {old.get(key)!r}, "
                                    f"this run has {meta[key]!r}")
        return payload
    if checkpoint_path.exists() and not options.resume:
        raise TrainingError(f"{checkpoint_path} exists: pass --resume to continue it, or choose another --out")
    return None


def _resume_step(checkpoint_path: Path, payload: Mapping, options: TrainOptions) -> int:
    """The step a resumed run continues from; it must not be past ``--steps``."""
    start_step = int(payload["step"])
    if start_step > options.steps:
        raise TrainingError(f"{checkpoint_path}: cannot resume: the checkpoint is at step {start_step}, "
                            f"past --steps {options.steps}")
    return start_step


def _fine_tuning_weights(options: TrainOptions, meta: dict) -> tuple[dict, int] | None:
    """(state dict, step) of ``--init-from`` (None without it); records where they came from in
    ``meta["init_from"]``."""
    if not options.init_from:
        return None
    initial_weights = _initial_weights(options.init_from, meta)
    meta["init_from"] = {"path": str(options.init_from), "checkpoint_id": checkpoint_id(options.init_from),
                         "step": initial_weights[1]}
    return initial_weights


def _model_and_optimizer(config: PalumConfig, options: TrainOptions, context: DistributedContext,
                         device: torch.device, initial_weights: tuple[dict, int] | None, payload: Mapping | None,
                         start_step: int) -> tuple[PalumModel, torch.optim.Optimizer, nn.Module]:
    """(model, AdamW, objective): the model seeded by ``seed + rank``, then the fine-tuning
    weights or the resumed checkpoint's model, optimiser and RNG states; the objective is the
    model's training step, wrapped in DistributedDataParallel under DDP."""
    torch.manual_seed(options.seed + context.rank)
    model = PalumModel(config).to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, betas=config.betas,
                                  weight_decay=config.weight_decay)
    if initial_weights is not None:
        try:
            model.load_state_dict(initial_weights[0])
        except RuntimeError as error:
            raise TrainingError(f"{options.init_from}: its weights do not fit this run's config (the model's "
                                f"shape fields must match): {str(error).splitlines()[0]}") from None
    if payload is not None:
        model.load_state_dict(payload["model"])
        optimizer.load_state_dict(payload["optimizer"])
        _restore_rng(payload["rng"], device, context, options.seed, start_step)
    objective: nn.Module = TrainingObjective(model)
    if context.world_size > 1:
        objective = nn.parallel.DistributedDataParallel(
            objective, device_ids=[device.index] if device.type == "cuda" else None)
    return model, optimizer, objective


def _batch_stream(config: PalumConfig, options: TrainOptions, data: _TrainingData, bank: CharacterBank,
                  context: DistributedContext) -> Iterator[TrainingBatch]:
    """This rank's endless stream of training batches: paired windows (with the proportion and
    rig augmentations the config asks for) or the paper's unpaired windows."""
    if config.paired:
        # Paired supervision reads the training clips only (both characters and the clip).
        paired_stream = PairedWindowStream(load_training_clips(options.dataset, data.clips), window=config.window,
                                           seed=options.seed, self_prob=config.paired_self_prob,
                                           rank=context.rank, world_size=context.world_size)
        augment = (ProportionAugment(config.augment_proportions, config.augment_prob,
                                     config.root_scale_height_weight, seed=options.seed + 1000 * context.rank)
                   if config.augment_proportions > 0 else None)
        return paired_batches(paired_stream, bank, config.batch_size, augment,
                              _rig_augment(config, options, data.dataset, data.characters, data.encoder_id, context))
    stream = WindowStream(options.dataset, data.clips, window=config.window, seed=options.seed,
                          rank=context.rank, world_size=context.world_size)
    return training_batches(stream, bank, config.batch_size, data.characters, seed=options.seed)


def _validator(options: TrainOptions, manifest: SplitManifest, bank: CharacterBank, context: DistributedContext):
    """Rank 0's :class:`palum.train.validation.Validator` of the manifest's validation pairs; None with
    ``validate_every`` 0, on other ranks, and (with a warning) when the manifest has none."""
    if not (options.validate_every and context.is_main):
        return None
    from palum.train.validation import Validator

    if manifest.validation_pairs:
        return Validator(options.dataset, manifest, bank, max_pairs=options.validation_pairs)
    print(f"warning: {options.splits} has no validation pairs: training runs without the validation "
          "metric (add [validation_motions] to the split spec)", file=sys.stderr)
    return None


@dataclass
class _TrainingLoop:
    """The loop and what it writes: rank 0 logs losses.csv rows, keeps the best-scoring weights in
    best.pt and shows the progress bar; every rank takes part in the checkpoints' RNG gather."""

    options: TrainOptions
    config: PalumConfig
    context: DistributedContext
    device: torch.device
    model: PalumModel
    optimizer: torch.optim.Optimizer
    objective: nn.Module
    batches: Iterator[TrainingBatch]
    validator: object | None
    meta: dict
    out: Path
    best_val: float = float("inf")  # the lowest val_mean so far
    bar: object = None              # rank 0's tqdm bar, with --progress
    tick: float = 0.0               # perf_counter at the last losses.csv row (samples/s)
    logged: int = 0                 # the step of that row

    @property
    def csv_path(self) -> Path:
        return self.out / "losses.csv"

    def lr_of(self, step: int) -> float:
        config = self.config
        return lr_at(step, config.lr, config.warmup_steps, config.lr_schedule, self.options.steps,
                     config.min_lr_ratio)

    def open_log(self, start_step: int) -> None:
        """Create OUT; losses.csv gets its header (a resumed run keeps its rows up to ``start_step``)
        and a resumed run its best validation score so far."""
        self.out.mkdir(parents=True, exist_ok=True)
        if self.context.is_main:
            if start_step > 0 and self.csv_path.exists():
                truncate_losses(self.csv_path, start_step)
            else:
                self.csv_path.write_text(CSV_HEADER)
        self.best_val = best_validation(self.csv_path) if start_step > 0 else float("inf")

    def score_starting_weights(self) -> None:
        """A fine-tuning run scores its starting weights first: best.pt is never worse than them."""
        scores = self.validator.score(self.model, self.device)
        self.best_val = scores["val_mean"]
        save_checkpoint(self.out / "best.pt", self.model, None, 0, {**self.meta, "selected_by": "val_mean", **scores},
                        None)
        log_row(self.csv_path, 0, {}, self.lr_of(0), None, scores)

    def run(self, start_step: int) -> dict[str, float]:
        """Steps ``start_step`` .. ``--steps``: lr, batch, :func:`train_step`, log, checkpoint.
        Returns the last step's losses."""
        options, context = self.options, self.context
        if context.is_main and options.progress:
            from pipeline.store.progress import progress_bar  # tqdm on a terminal, a few lines in a log
            self.bar = progress_bar(options.steps, "step", "train", initial=start_step)
        autocast = (torch.autocast("cuda", dtype=torch.bfloat16) if self.device.type == "cuda"
                    else torch.autocast("cpu", enabled=False))
        self.model.train()
        self.tick, last, self.logged = time.perf_counter(), {}, start_step
        for step in range(start_step, options.steps):
            last = self._step(step, autocast)
            done = step + 1
            self._record(step, last)
            # ---- checkpoint
            if done % options.checkpoint_every == 0 or done == options.steps:
                rng_state = _checkpoint_rng(self.device, context)  # every rank takes part in the gather
                if context.is_main:
                    save_checkpoint(self.out / "checkpoint.pt", self.model, self.optimizer, done, self.meta,
                                    rng_state)
        if self.bar is not None:
            self.bar.close()
        return last

    def _step(self, step: int, autocast) -> dict[str, float]:
        """One optimiser step at the schedule's lr (the cycle loss ramped in over
        ``cyc_warmup_steps``); a loss that is not finite stops the run."""
        config = self.config
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr_of(step)
        batch = next(self.batches).to(self.device)
        cyc_scale = min(1.0, step / config.cyc_warmup_steps) if config.cyc_warmup_steps else 1.0
        losses = train_step(self.objective, self.model, self.optimizer, batch, cyc_scale, autocast)
        if not np.isfinite(losses["total"]):
            raise TrainingError(f"step {step}: the loss is not finite ({losses}); lower the lr or check the data")
        return losses

    def _record(self, step: int, losses: dict[str, float]) -> None:
        """Rank 0, every ``log_every`` steps, at the end and when it validates: a losses.csv row
        with the samples/s since the last row and, every ``validate_every`` steps, the validation
        scores (new best weights to best.pt); then the progress bar."""
        options, done = self.options, step + 1
        validate_now = self.validator is not None and (done % options.validate_every == 0 or done == options.steps)
        if self.context.is_main and (done % options.log_every == 0 or done == options.steps or validate_now):
            elapsed = time.perf_counter() - self.tick
            rate = (done - self.logged) * self.config.batch_size * self.context.world_size / max(elapsed, 1e-9)
            scores = {}
            if validate_now:
                scores = self.validator.score(self.model, self.device)
                if scores["val_mean"] < self.best_val:
                    self.best_val = scores["val_mean"]
                    save_checkpoint(self.out / "best.pt", self.model, None, done,
                                    {**self.meta, "selected_by": "val_mean", **scores}, None)
            self.tick, self.logged = time.perf_counter(), done
            log_row(self.csv_path, done, losses, self.lr_of(step), rate, scores)
            if validate_now and self.bar is not None:
                self.bar.write(f"step {done}: validation intra {scores['val_intra']:.5f} cross "
                               f"{scores['val_cross']:.5f} mean {scores['val_mean']:.5f} (best {self.best_val:.5f})")
        if self.bar is not None:  # the postfix first: the line update prints shows this step's loss
            self.bar.set_postfix(loss=f"{losses['total']:.4g}")
            self.bar.update(1)


def _finish(loop: _TrainingLoop, start_step: int, last: dict[str, float]) -> dict:
    """The run's summary; rank 0 writes losses.png and run.json. Ends the process group train()
    started (after a barrier under DDP)."""
    options, context, out = loop.options, loop.context, loop.out
    best_val = loop.best_val
    summary = {"steps": options.steps, "start_step": start_step, "final_losses": last,
               "config": loop.config.to_dict(), "meta": loop.meta,
               "parameters": sum(p.numel() for p in loop.model.parameters()),
               "best_val_mean": best_val if np.isfinite(best_val) else None}
    if context.is_main:
        plot_losses(loop.csv_path, out / "losses.png")
        (out / "run.json").write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")
    if context.world_size > 1:
        dist.barrier()
    if context.owns_group:
        dist.destroy_process_group()
    return summary
