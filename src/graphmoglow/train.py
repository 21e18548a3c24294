"""The training loop of MG / SMG / STMG and the `graphmoglow train` command.

Where it sits: `config.resolve_config` gives the two configs, `data.load_prepared` the
windows (sliced lazily from the split's full clips, so memory does not grow with the data
set beyond the clips themselves), `models.build_model` the flow, `optim` the optimiser and
its step, and `checkpoint` writes RUN/last.pt and RUN/best.pt; RUN/log.csv (and TensorBoard
events when the optional `tensorboard` package is installed; `runlog`) record the run.
`train` is four parts: setup (data, device, model, optimiser), resume-or-start, ActNorm's
data-dependent init, the steps (`_train_one`, then the time budget and `_record`).

Exact resumption.  Nothing in the data order depends on process history: the windows of
step s come from a `DistributedSampler` permutation of epoch s // steps_per_epoch (seeded by
the run's seed), and the mirror / time-reversal decisions of a window come from a generator
seeded by (seed, step, window index).  The model, Adam, the learning-rate schedule and the
torch / numpy / python RNG states (history dropout uses torch's) are in every checkpoint,
so `--resume` (also after ``kill -9``: a checkpoint is written every `ckpt_every` steps)
reproduces the uninterrupted run's losses.

Data parallelism (``torchrun``): detected from RANK / WORLD_SIZE.  Each rank takes its
share of the same global batch of `batch_size` windows (DistributedSampler); ActNorm is
initialised once, by rank 0 on the first *global* batch, and broadcast; gradients are
averaged by DDP, so one step equals the single-process step on the global batch (with
history dropout off; with it, the dropout draws differ per rank).  Only rank 0 writes.

Learning rate: MoGlow's "Noam" schedule (lr = base * (s+1) / warmup during warm-up, then
base * sqrt(warmup / (s+1)), never below `lr_floor`), or a cosine sized to the run
(`TrainConfig.schedule`).  Gradients are clipped by value (5) then by norm (100), as MoGlow
does.  The loss is the NLL in nats per pose dimension (cm space), the unit every log line
reports; bits per frame go with validation.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .checkpoint import read_checkpoint, saved_step, save_checkpoint, set_rng_state
from .config import TRAINING_PRESETS, TrainConfig, resolve_config
from .batches import validation_windows
from .data import PreparedData, WindowBatches, WindowDataset, augment, load_prepared
from .errors import GraphMoGlowError, InputFileError
from .models import MODELS, ModelConfig, MotionFlow, build_model
from .optim import broadcast_module, lr_factor, make_optimizer, train_step  # noqa: F401 (lr_factor: re-exported)
from .precision import add_precision_arguments, describe_device, resolve_precision
from .runlog import RunLog, trim_log

#: steps timed before a time budget fixes the run's length (after BUDGET_WARMUP_STEPS untimed
#: ones: the first steps build kernels and allocator pools and run slower); the length is
#: fixed again once, at a quarter of it, from the speed so far (validation and checkpoints
#: included), so a step-sized schedule ends with the budget.
BUDGET_WARMUP_STEPS = 10
BUDGET_PROBE_STEPS = 30


# -- data -------------------------------------------------------------------------------
def training_windows(data: PreparedData, window: int = 0, exclude: str = "") -> tuple[WindowDataset, WindowDataset]:
    """Lazy training windows (of `window` frames, 0 = the folder's) and the folder's
    validation windows (both without the clips named with `exclude`), with the errors a user
    needs when the folder cannot train."""
    train_ds = data.window_dataset("train", window or None, exclude)
    if len(train_ds) == 0:
        raise InputFileError(data.root / "train.npz",
                             "has no training windows (an evaluation-only folder, or every clip is shorter "
                             f"than the {window or data.window}-frame window): it can seed generation and feed "
                             "reconstruction, not train")
    val = data.window_dataset("val", None, exclude)
    if len(val) == 0:
        raise InputFileError(data.root / "val.npz", "has no windows (validation needs some)")
    return train_ds, val


def data_summary(data: PreparedData, n_train: int, n_val: int, window: int = 0) -> dict:
    """What a checkpoint records of the data it was trained on (`window`: of training)."""
    return {"path": str(data.root), "fps": data.meta.get("fps"), "window": window or data.window,
            "val_window": data.window,
            "dim": int(len(data.meta["mean"])), "n_train": int(n_train), "n_val": int(n_val),
            "version": data.meta.get("version"), "units": data.meta.get("units", "cm")}


# -- validation -------------------------------------------------------------------------
@torch.no_grad()
def evaluate_nll(model: MotionFlow, windows: np.ndarray, batch_size: int, device: torch.device) -> dict:
    """Validation NLL without dropout (eval mode, no gradients) over `windows`."""
    from .metrics.errors import dataset_nll

    r = dataset_nll(model, windows, batch_size, device=device)
    return {"nll_nats_per_dim": r["nats_per_dim"], "nll_nats_per_frame": r["nats_per_frame"],
            "nll_bits_per_frame": r["bits_per_frame"]}


# -- messages ---------------------------------------------------------------------------
def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)



# -- the loop ---------------------------------------------------------------------------
def pick_device(name: str, local_rank: int = 0) -> torch.device:
    """auto | cpu | cuda | cuda:N -> a torch device (a user error if CUDA is absent)."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise GraphMoGlowError(f"--device {name} requested but no CUDA device is available")
        return torch.device(name) if ":" in name else torch.device("cuda", local_rank)
    if name != "cpu":
        raise GraphMoGlowError(f"unknown device {name!r}; use auto, cpu, cuda or cuda:N")
    return torch.device("cpu")


def _global_mean(value: float, world: int, dev: torch.device) -> float:
    import torch.distributed as dist

    t = torch.tensor([value], dtype=torch.float64, device=dev)
    dist.all_reduce(t)
    return float(t) / world


def _diff_keys(a: dict, b: dict) -> list[str]:
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


@dataclass
class _Run:
    """Everything the steps need, built by `_setup`."""

    model: MotionFlow
    module: nn.Module
    opt: torch.optim.Optimizer
    sched: Any
    cfg: TrainConfig
    data: PreparedData
    train_ds: WindowDataset
    final_ds: WindowDataset | None
    val: np.ndarray
    dev: torch.device
    is_main: bool
    distributed: bool
    run: Path
    start: int = 0
    best_val: float = math.inf
    wall_prev: float = 0.0


def _setup(model_cfg: ModelConfig, train_cfg: TrainConfig, data_dir: str | Path, out: str | Path,
           device: str) -> _Run:
    """Data, device, process group, seeded model and optimiser; the precision resolved on the
    device (`train_cfg.precision` then names what runs, and every checkpoint stores that)."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    dev = pick_device(device, int(os.environ.get("LOCAL_RANK", "0")))
    train_cfg = replace(train_cfg, precision=resolve_precision(train_cfg.precision, dev))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    data = load_prepared(data_dir)
    train_ds, val_ds = training_windows(data, train_cfg.window, train_cfg.exclude)
    for w, split in ((train_cfg.window or data.window, "train"), (data.window, "val")):
        if w <= model_cfg.history:
            raise InputFileError(data.root / f"{split}.npz",
                                 f"windows of {w} frames are too short for history {model_cfg.history}")
    random.seed(train_cfg.seed)
    np.random.seed(train_cfg.seed)
    torch.manual_seed(train_cfg.seed)
    final_ds = (data.window_dataset("train", train_cfg.final_window, train_cfg.exclude)
                if train_cfg.final_window else None)
    if final_ds is not None and len(final_ds) < final_batch_size(train_cfg, data.window):
        raise InputFileError(data.root / "train.npz", f"has {len(final_ds)} windows of final_window="
                             f"{train_cfg.final_window} frames, fewer than one batch")
    model = build_model(model_cfg, data.skeleton, data.meta["mean"], data.meta["std"],
                        bf16=train_cfg.precision == "bf16").to(dev)
    opt, sched = make_optimizer(model, train_cfg)
    return _Run(model, model, opt, sched, train_cfg, data, train_ds, final_ds,
                validation_windows(val_ds, train_cfg.val_windows, train_cfg.direction), dev, rank == 0, world > 1, Path(out))


def final_batch_size(cfg: TrainConfig, data_window: int = 0) -> int:
    """Windows per step in the final phase: the main phase's frames per step, in `final_window` frames."""
    window = cfg.window or data_window or cfg.final_window
    return max(1, round(cfg.batch_size * window / cfg.final_window))


def final_phase_start(cfg: TrainConfig) -> int:
    """First (0-based) step trained on `final_window` frames (`cfg.steps` when off)."""
    if not cfg.final_window:
        return cfg.steps
    return cfg.steps - int(round(cfg.final_frac * cfg.steps))


def _resume_or_start(r: _Run, resume: bool) -> None:
    """Load RUN/last.pt into `r` (same model config, batch and seed), or refuse to overwrite a run."""
    last = r.run / "last.pt"
    if resume:
        ckpt = read_checkpoint(last, map_location=r.dev)
        diff = _diff_keys(ckpt["model_config"], r.model.config.to_dict())
        if diff:
            raise GraphMoGlowError(f"{last}: --resume with a different model config ({', '.join(diff)} differ)")
        for k, default in (("batch_size", None), ("seed", None), ("window", 0), ("final_window", 0),
                           ("final_frac", 0.25), ("exclude", ""), ("direction", "both"), ("init", "")):
            if ckpt["train_config"].get(k, default) != getattr(r.cfg, k):
                raise GraphMoGlowError(f"{last}: --resume with a different {k} would not continue the same run")
        if r.cfg.time_budget_min > 0 and ckpt["train_config"].get("time_budget_min") == r.cfg.time_budget_min:
            _set_steps(r, int(ckpt["train_config"]["steps"]))  # the length the budget fixed
        r.model.load_state_dict(ckpt["model"])
        r.opt.load_state_dict(ckpt["optimizer"])
        r.sched.load_state_dict(ckpt["scheduler"])
        set_rng_state(ckpt["rng"])
        r.start, r.best_val, r.wall_prev = int(ckpt["step"]), float(ckpt["best_val_nll"]), float(ckpt.get("wall_s", 0.0))
        if r.is_main:
            trim_log(r.run / "log.csv", r.start)
    elif r.is_main and last.exists():
        raise GraphMoGlowError(f"{r.run} already holds a run (last.pt); use --resume or another --out")
    elif r.cfg.init:
        _warm_start(r)


#: Model-config keys that shape no weight (dropouts): a run from a checkpoint's weights may set them anew.
TRAINING_ONLY_KEYS = ("history_dropout", "marker_dropout")


def _warm_start(r: _Run) -> None:
    """A fresh run from the weights of `r.cfg.init` (same config but `TRAINING_ONLY_KEYS`, ActNorm included)."""
    ckpt = read_checkpoint(r.cfg.init, map_location=r.dev)
    diff = [k for k in _diff_keys(ckpt["model_config"], r.model.config.to_dict()) if k not in TRAINING_ONLY_KEYS]
    if diff:
        raise GraphMoGlowError(f"{r.cfg.init}: init from a different model config ({', '.join(diff)} differ)")
    r.model.load_state_dict(ckpt["model"])


def _set_steps(r: _Run, steps: int) -> None:
    r.cfg = replace(r.cfg, steps=steps)
    r.sched.lr_lambdas[0].follows[0] = r.cfg


def _init_actnorm(r: _Run, world: int, rank: int) -> None:
    """ActNorm's data-dependent init on the first *global* batch, by rank 0 only, then broadcast."""
    if not bool(next(m for m in r.model.modules() if hasattr(m, "initialized")).initialized):
        if r.is_main:
            gb = WindowBatches(len(r.train_ds), r.cfg.batch_size, r.cfg.seed).indices(0)
            x0 = augment(r.train_ds, gb, 0, r.cfg, r.data.skeleton)
            state = torch.get_rng_state()
            r.model.data_init(torch.from_numpy(x0).to(r.dev))
            torch.set_rng_state(state)  # the init pass must not shift the dropout stream
    if r.distributed:
        broadcast_module(r.model)
        from torch.nn.parallel import DistributedDataParallel

        r.module = DistributedDataParallel(r.model, device_ids=[r.dev.index] if r.dev.type == "cuda" else None)


@dataclass
class _Loop:
    """The steps' bookkeeping, built by `_start_loop`: the log and the bar, the clocks of the
    wall time, of the logged rate and of the time budget's probe, and the budget's refix."""

    log: RunLog
    bar: Any
    summary: dict
    budget_s: float
    asked: int  # the steps asked for: a budget may shorten the run, never lengthen it
    t0: float
    t_probe: float
    t_rate: float
    s_rate: int
    refix: int = -1  # the step at which a budget fixes the run's length again (-1: none yet)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.log.close()


def _start_loop(r: _Run, name: str, progress: bool) -> _Loop:
    """The bookkeeping of steps from `r.start`: the log opened, a tqdm bar if `progress`
    (rank 0), the clocks started."""
    summary = data_summary(r.data, len(r.train_ds), len(r.val), r.cfg.window)
    log = RunLog(r.run, r.is_main)
    bar = None
    if progress and r.is_main:
        from tqdm import tqdm

        bar = tqdm(total=r.cfg.steps, initial=r.start, desc=f"train {name}", dynamic_ncols=True)
    t0 = time.perf_counter()
    return _Loop(log, bar, summary, 60.0 * r.cfg.time_budget_min, r.cfg.steps, t0, t0, t0, r.start)


def _train_one(r: _Run, batches: WindowBatches, final_batches: WindowBatches | None, step: int, world: int,
               refix: int) -> tuple[float, float]:
    """The optimiser step at (0-based) `step` on its augmented batch; returns the loss (of the
    global batch under DDP) and the lr it ran at.  A non-finite loss stops the run with a
    one-line error naming the last good checkpoint."""
    # the final phase starts from a step fixed by the run's length (set once the budget
    # has fixed it, before the phase begins), so a resumed run switches at the same step
    if final_batches is not None and step >= max(final_phase_start(r.cfg), refix):
        ds, idx = r.final_ds, final_batches.indices(step)
    else:
        ds, idx = r.train_ds, batches.indices(step)
    x = torch.from_numpy(augment(ds, idx, step, r.cfg, r.data.skeleton)).to(r.dev)
    lr = r.opt.param_groups[0]["lr"]
    try:
        loss = train_step(r.model, r.module, r.opt, r.sched, x, r.cfg)
    except FloatingPointError as e:
        last = r.run / "last.pt"
        saved = saved_step(last)
        good = f"{last} (step {saved}), intact" if saved is not None else "none written yet"
        raise GraphMoGlowError(
            f"loss is {e.args[0]} at step {step + 1}; stopped. Last good checkpoint: {good}") from None
    if r.distributed:  # log the global batch's loss, not rank 0's share of it
        loss = _global_mean(loss, world, r.dev)
    return loss, lr


def _time_budget(r: _Run, loop: _Loop, done: int, now: float, wall: float, resume: bool, name: str) -> None:
    """After step `done`: the probe's step time (printed once by rank 0) and, under a time
    budget with a schedule sized to the run, the run's length fixed from the speed so far."""
    if done == r.start + BUDGET_WARMUP_STEPS:
        loop.t_probe = now
    probe_end = r.start + BUDGET_WARMUP_STEPS + BUDGET_PROBE_STEPS
    if done == probe_end and r.is_main:
        per = (now - loop.t_probe) / BUDGET_PROBE_STEPS
        _say(f"train {name}: {per:.3f} s/step measured over steps {done - BUDGET_PROBE_STEPS + 1}-"
             f"{done} ({60.0 / per:.0f} steps/min, {r.cfg.precision})")
    if loop.budget_s > 0 and r.cfg.schedule != "noam" and not resume and done in (probe_end, loop.refix):
        # A schedule sized to the run needs its length; Noam's does not, so a Noam run
        # simply trains until the budget (or `steps`) runs out.  The first estimate
        # adds 5 % for the validation and checkpoints its probe did not see; the
        # second, at a quarter of the run, has seen them.
        per_step = (now - loop.t_probe) / (done - r.start - BUDGET_WARMUP_STEPS)
        if done == probe_end:
            per_step *= 1.05
        _set_steps(r, max(done, min(loop.asked, int((loop.budget_s - wall) / per_step) + done)))
        if done == probe_end:
            loop.refix = max(done + 1, r.cfg.steps // 4)
        if loop.bar is not None:
            loop.bar.total = r.cfg.steps


def _record(r: _Run, loop: _Loop, done: int, now: float, wall: float, loss: float, lr: float) -> None:
    """After step `done`: validation (every `eval_every` steps and at the end; best.pt on a
    new best), the log row, last.pt (every `ckpt_every` steps and at the end), the bar.  A run
    past its time budget ends here: its length becomes `done`."""
    out_of_time = loop.budget_s > 0 and wall >= loop.budget_s
    final = done == r.cfg.steps or out_of_time
    rate = (done - loop.s_rate) / max(now - loop.t_rate, 1e-9)
    row: dict[str, Any] = {}
    if done % r.cfg.eval_every == 0 or final:
        stats = evaluate_nll(r.model, r.val, r.cfg.batch_size, r.dev)
        row.update(val_nll=f"{stats['nll_nats_per_dim']:.6f}",
                   val_bits_per_frame=f"{stats['nll_bits_per_frame']:.3f}")
        if stats["nll_nats_per_dim"] < r.best_val:
            r.best_val = stats["nll_nats_per_dim"]
            if r.is_main:
                save_checkpoint(r.run / "best.pt", r.model, r.cfg, done, r.opt, r.sched, r.best_val, loop.summary,
                                wall)
    if row or done % r.cfg.log_every == 0:
        loop.log.row(step=done, lr=f"{lr:.6g}", train_nll=f"{loss:.6f}", steps_per_s=f"{rate:.3f}",
                     wall_s=f"{wall:.1f}", **row)
        loop.t_rate, loop.s_rate = now, done
    if out_of_time:
        _set_steps(r, done)  # the checkpoint then says the run is complete
    if r.is_main and (done % r.cfg.ckpt_every == 0 or final):
        save_checkpoint(r.run / "last.pt", r.model, r.cfg, done, r.opt, r.sched, r.best_val, loop.summary, wall)
    if loop.bar is not None:
        loop.bar.update(1)
        loop.bar.set_postfix(loss=f"{loss:.3f}", nll=row.get("val_nll", "-"), it_s=f"{rate:.2f}")


def train(model_cfg: ModelConfig, train_cfg: TrainConfig, data_dir: str | Path, out: str | Path,
          resume: bool = False, device: str = "auto", progress: bool = True) -> dict:
    """Train (or resume) a run; returns a summary dict (step, best val NLL, wall s, paths,
    precision).  The precision is `train_cfg.precision` ("auto" by default), resolved on the
    device; rank 0 prints it at the start and the measured step time once it is known."""
    world, rank = int(os.environ.get("WORLD_SIZE", "1")), int(os.environ.get("RANK", "0"))
    r = _setup(model_cfg, train_cfg, data_dir, out, device)
    _resume_or_start(r, resume)
    if r.is_main:
        _say(f"train {model_cfg.model}: precision {r.cfg.precision} on {describe_device(r.dev)}, "
             f"{torch.get_num_threads()} thread(s), from step {r.start}")
    batches = WindowBatches(len(r.train_ds), r.cfg.batch_size, r.cfg.seed, world, rank)
    final_batches = (WindowBatches(len(r.final_ds), final_batch_size(r.cfg, r.data.window), r.cfg.seed,
                                   world, rank) if r.final_ds is not None else None)
    _init_actnorm(r, world, rank)
    if r.is_main:
        r.run.mkdir(parents=True, exist_ok=True)
    loop = _start_loop(r, model_cfg.model, progress)
    done = r.start
    try:
        step = r.start
        while step < r.cfg.steps:
            loss, lr = _train_one(r, batches, final_batches, step, world, loop.refix)
            done = step = step + 1
            now = time.perf_counter()
            wall = r.wall_prev + now - loop.t0
            _time_budget(r, loop, done, now, wall, resume, model_cfg.model)
            _record(r, loop, done, now, wall, loss, lr)
    finally:
        loop.close()
    if r.distributed:
        import torch.distributed as dist

        dist.barrier()
    return {"step": max(done, r.start), "best_val_nll": r.best_val, "precision": r.cfg.precision,
            "wall_s": r.wall_prev + time.perf_counter() - loop.t0, "last": str(r.run / "last.pt"),
            "best": str(r.run / "best.pt")}


# -- command line -----------------------------------------------------------------------
def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="prepared data folder (graphmoglow prepare)")
    parser.add_argument("--model", required=True, choices=MODELS)
    parser.add_argument("--preset", default="cpu", choices=list(TRAINING_PRESETS),
                        help="paper = the paper's hyperparameters; cpu = <= 30 min on one core; long = a 115-min budget; tiny = seconds")
    parser.add_argument("--steps", type=int, help="total optimiser steps (overrides the preset)")
    parser.add_argument("--time-budget", type=float, metavar="MINUTES",
                        help="train for this wall-clock budget: the length (and a step-sized schedule) is "
                             f"fixed from the first {BUDGET_PROBE_STEPS} steps' speed; stops at the budget")
    parser.add_argument("--out", help="run folder (default runs/<model>-<preset>)")
    parser.add_argument("--resume", action="store_true", help="continue RUN/last.pt exactly")
    add_precision_arguments(parser, default=None)  # None: the preset's / config file's (auto)
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--config", help="JSON or TOML file of settings ({model: {...}, train: {...}} or flat)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override one setting, e.g. --set hidden=256 --set train.lr=5e-4")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar")


def train_command(args: argparse.Namespace) -> int:
    sets = list(args.set) + ([f"train.time_budget_min={args.time_budget}"] if args.time_budget else [])
    if args.precision is not None:
        sets.append(f"train.precision={args.precision}")
    mc, tc = resolve_config(args.model, args.preset, args.config, sets, args.steps, args.seed)
    out = args.out or f"runs/{args.model}-{args.preset}"
    result = train(mc, tc, args.data, out, resume=args.resume, device=args.device, progress=not args.no_progress)
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(result))
    return 0
