"""Training of MG / SMG / STMG: presets, the `graphmoglow train` command, checkpoints, DDP.

Where it sits: reads a prepared data folder (``train.npz``/``val.npz`` ``clips`` and
``meta.json``, see docs/CONTRACTS.md), builds a flow with `graphmoglow.models.build_model`
and writes RUN/last.pt, RUN/best.pt, RUN/log.csv (and TensorBoard events when the optional
`tensorboard` package is installed).  `load_checkpoint` is how every other module gets a
trained model back.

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

Learning rate (MoGlow's "Noam" schedule): lr = base * (s+1) / warmup during warm-up, then
base * sqrt(warmup / (s+1)), never below `lr_floor` after warm-up.  Gradients are clipped by
value (5) then by norm (100), as MoGlow does.  The loss is the NLL in nats per pose
dimension (cm space), the unit every log line reports; bits per frame go with validation.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import random
import time
import tomllib
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch
from torch import nn

from . import features
from .atomic import save_with
from .errors import GraphMoGlowError, InputFileError
from .models import MODELS, ModelConfig, MotionFlow, build_model
from .skeleton import Skeleton

CHECKPOINT_FORMAT = "graphmoglow-checkpoint"
CHECKPOINT_VERSION = 1


@dataclass
class TrainConfig:
    """Optimisation and bookkeeping of one run (saved in every checkpoint).

    Arguments:
        preset: name of the preset it started from.
        steps: total optimiser steps.
        batch_size: windows per global batch (split over DDP ranks).
        lr: Adam's base learning rate.
        warmup: Noam warm-up steps.
        lr_floor: lowest learning rate after warm-up.
        clip_value: gradient clipping by value (0 = off).
        clip_norm: gradient clipping by global norm (0 = off).
        mirror: lateral mirroring augmentation (p = 0.5 per window).
        reverse: time-reversal augmentation (p = 0.5 per window).
        eval_every: steps between validation passes.
        ckpt_every: steps between checkpoints (RUN/last.pt).
        log_every: steps between CSV rows.
        val_windows: at most this many validation windows (evenly spaced), 0 = all.
        seed: seed of the initialisation, data order, augmentation and dropout.
        noise_cm: std (cm) of Gaussian noise added to the training poses (0 = off).  The
            pose has exactly constant channels (the hips' x and z in the root frame are 0
            by definition of the root), so its density is singular; without noise the
            graph-layout flows (SMG, STMG), whose 3x3 mixing keeps the hips' degenerate
            channels inside one node, diverge within two optimiser steps (NLL 1e10 at
            step 2 on the Bandai set).  0.01 cm is far below capture noise and bounds the
            density; validation and test data are never noised.
    """

    preset: str = "paper"
    steps: int = 80_000
    batch_size: int = 100
    lr: float = 1e-3
    warmup: int = 1000
    lr_floor: float = 1e-4
    clip_value: float = 5.0
    clip_norm: float = 100.0
    mirror: bool = True
    reverse: bool = True
    eval_every: int = 1000
    ckpt_every: int = 500
    log_every: int = 10
    val_windows: int = 2000
    seed: int = 0
    noise_cm: float = 0.01


#: preset -> (model overrides, train overrides).  ``paper``: the paper's / MoGlow's values
#: (history dropout 0.95 = MoGlow's locomotion configuration).  ``cpu``: see docs below.
PRESETS: dict[str, tuple[dict, dict]] = {
    "paper": ({}, {}),
    # Sized from short timing runs on the shared 2-core machine (benchmarks/bench_train.py,
    # batch 32, 70 targets): MG at K=8 / hidden 128 took 1.5 s/step at best (9 s under the
    # other engineers' load), STMG with 2 ST-GCN blocks ~7 s, so STMG keeps one block.
    # 1000 steps x ~1.5 s = ~25 min uncontended; the lead should re-time before a long run.
    "cpu": (
        {"steps": 8, "hidden": 128, "gcn_features": 8, "stgcn_features": 8, "stgcn_layers": 1,
         "history_dropout": 0.7},
        {"steps": 1000, "batch_size": 32, "warmup": 100, "eval_every": 100, "ckpt_every": 50,
         "log_every": 10, "val_windows": 256},
    ),
    "tiny": (
        {"steps": 2, "hidden": 8, "gcn_features": 3, "gcn_layers": 1, "stgcn_features": 3,
         "stgcn_layers": 1, "history_dropout": 0.5},
        {"steps": 6, "batch_size": 4, "warmup": 2, "eval_every": 3, "ckpt_every": 3,
         "log_every": 1, "val_windows": 8},
    ),
}


# -- configuration ----------------------------------------------------------------------
def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _apply(model_cfg: ModelConfig, train_cfg: TrainConfig, key: str, value: Any, where: str):
    mk = {f.name for f in fields(ModelConfig)}
    tk = {f.name for f in fields(TrainConfig)}
    section, _, name = key.rpartition(".")
    if section not in ("", "model", "train"):
        raise GraphMoGlowError(f"{where}: unknown section {section!r} in {key!r} (use model. or train.)")
    # A bare key goes to whichever config has it; "steps" exists in both, so bare "steps"
    # means training steps (the --steps meaning) and the flow depth is "model.steps".
    if section == "model" or (section == "" and name in mk and name not in tk):
        if name not in mk:
            raise GraphMoGlowError(f"{where}: unknown model setting {name!r}")
        return replace(model_cfg, **{name: value}), train_cfg
    if name not in tk:
        raise GraphMoGlowError(f"{where}: unknown setting {key!r}")
    return model_cfg, replace(train_cfg, **{name: value})


def _read_config_file(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as e:
        raise InputFileError(path, f"cannot read config: {e.strerror or e}") from None
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
        line = getattr(e, "lineno", None)
        raise InputFileError(path, f"malformed config: {e}", line) from None
    if not isinstance(data, dict):
        raise InputFileError(path, "config must be a table/object")
    flat: dict[str, Any] = {}
    for k, v in data.items():
        if k in ("model", "train") and isinstance(v, dict):
            flat.update({f"{k}.{kk}": vv for kk, vv in v.items()})
        else:
            flat[k] = v
    return flat


def resolve_config(model: str, preset: str, config_file: Optional[str] = None,
                   sets: Optional[list[str]] = None, steps: Optional[int] = None,
                   seed: Optional[int] = None) -> tuple[ModelConfig, TrainConfig]:
    """Preset, then config file, then --set, then --steps / --seed (later wins)."""
    if preset not in PRESETS:
        raise GraphMoGlowError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if model not in MODELS:
        raise GraphMoGlowError(f"unknown model {model!r}; choose one of {', '.join(MODELS)}")
    m_over, t_over = PRESETS[preset]
    mc = replace(ModelConfig(model=model), **m_over)
    tc = replace(TrainConfig(preset=preset), **t_over)
    if config_file:
        for k, v in _read_config_file(Path(config_file)).items():
            mc, tc = _apply(mc, tc, k, v, config_file)
    for item in sets or []:
        if "=" not in item:
            raise GraphMoGlowError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        mc, tc = _apply(mc, tc, k.strip(), _parse_value(v.strip()), "--set")
    if steps is not None:
        tc = replace(tc, steps=steps)
    if seed is not None:
        tc = replace(tc, seed=seed)
    if mc.model != model:
        raise GraphMoGlowError(f"the config sets model={mc.model!r} but --model is {model!r}")
    mc.validate()
    if tc.batch_size < 1 or tc.steps < 0:
        raise GraphMoGlowError("batch_size must be >= 1 and steps >= 0")
    return mc, tc


# -- data -------------------------------------------------------------------------------
@dataclass
class TrainingData:
    """Windows and metadata of a prepared folder (clips in cm, not standardised).

    Arguments:
        path: the folder.
        train: (N, W, D) float32 training windows.
        val: (N_val, W, D) float32 validation windows.
        meta: meta.json contents.
        skeleton: the skeleton it describes.
    """

    path: Path
    train: np.ndarray
    val: np.ndarray
    meta: dict
    skeleton: Skeleton

    @property
    def mean(self) -> np.ndarray:
        return np.asarray(self.meta["mean"], dtype=np.float64)

    @property
    def std(self) -> np.ndarray:
        return np.asarray(self.meta["std"], dtype=np.float64)

    def summary(self) -> dict:
        return {"path": str(self.path), "fps": self.meta.get("fps"), "window": int(self.train.shape[1]),
                "dim": int(self.train.shape[2]), "n_train": int(len(self.train)), "n_val": int(len(self.val)),
                "version": self.meta.get("version"), "units": self.meta.get("units", "cm")}


def _load_clips(path: Path, dim: Optional[int]) -> np.ndarray:
    if not path.exists():
        raise InputFileError(path, "missing (run `graphmoglow prepare` first)")
    try:
        with np.load(path) as f:
            clips = np.asarray(f["clips"], dtype=np.float32)
    except KeyError:
        raise InputFileError(path, "has no 'clips' array") from None
    except (OSError, ValueError) as e:
        raise InputFileError(path, f"not a readable npz file: {e}") from None
    if clips.ndim != 3 or (dim is not None and clips.shape[2] != dim):
        raise InputFileError(path, f"'clips' has shape {clips.shape}; expected (N, W, {dim})")
    return clips


def load_training_data(data_dir: str | Path) -> TrainingData:
    """Read DIR/meta.json, DIR/train.npz and DIR/val.npz, checking shapes against the skeleton."""
    d = Path(data_dir)
    meta_path = d / "meta.json"
    if not meta_path.exists():
        raise InputFileError(meta_path, "missing (is this a prepared data folder?)")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as e:
        raise InputFileError(meta_path, f"malformed JSON: {e.msg}", e.lineno) from None
    for key in ("skeleton", "mean", "std"):
        if key not in meta:
            raise InputFileError(meta_path, f"has no {key!r}")
    try:
        skeleton = Skeleton.from_dict(meta["skeleton"])
    except GraphMoGlowError as e:
        raise InputFileError(meta_path, str(e)) from None
    dim = skeleton.pose_dim + 3
    if len(meta["mean"]) != dim or len(meta["std"]) != dim:
        raise InputFileError(meta_path, f"mean/std must have {dim} entries for skeleton {skeleton.name}")
    train = _load_clips(d / "train.npz", dim)
    val = _load_clips(d / "val.npz", dim)
    if len(train) == 0:
        raise InputFileError(d / "train.npz", "has no windows")
    return TrainingData(d, train, val, meta, skeleton)


class WindowBatches:
    """Deterministic batches: the windows and augmentation of step s depend only on s.

    Arguments:
        n: number of training windows.
        batch_size: global batch size.
        seed: run seed.
        world: DDP world size; rank: this process's rank.
    """

    def __init__(self, n: int, batch_size: int, seed: int, world: int = 1, rank: int = 0):
        if batch_size % world:
            raise GraphMoGlowError(f"batch_size {batch_size} is not divisible by {world} processes")
        if n < batch_size:
            raise GraphMoGlowError(f"only {n} training windows for a batch of {batch_size}")
        from torch.utils.data import DistributedSampler

        self.local = batch_size // world
        self.sampler = DistributedSampler(range(n), num_replicas=world, rank=rank, shuffle=True,
                                          seed=seed, drop_last=True)
        self.per_epoch = len(self.sampler) // self.local
        self._epoch, self._order = -1, np.zeros(0, dtype=np.int64)

    def indices(self, step: int) -> np.ndarray:
        epoch, i = divmod(step, self.per_epoch)
        if epoch != self._epoch:
            self.sampler.set_epoch(epoch)
            self._epoch, self._order = epoch, np.fromiter(iter(self.sampler), dtype=np.int64)
        return self._order[i * self.local : (i + 1) * self.local]


def augment(windows: np.ndarray, idx: np.ndarray, step: int, cfg: TrainConfig, skeleton: Skeleton) -> np.ndarray:
    """Mirror / reverse each window with p = 0.5 and add the pose noise (`noise_cm`), all
    decided by (seed, step, window index) so that a resumed run sees the same batches."""
    out = windows.copy()
    if not (cfg.mirror or cfg.reverse or cfg.noise_cm > 0):
        return out
    pose_dim = skeleton.pose_dim
    for b, i in enumerate(idx):
        rng = np.random.default_rng([cfg.seed, step, int(i)])
        u = rng.random(2)
        if cfg.mirror and u[0] < 0.5:
            out[b] = features.mirror(out[b], skeleton)
        if cfg.reverse and u[1] < 0.5:
            out[b] = features.reverse(out[b])
        if cfg.noise_cm > 0:
            out[b, :, :pose_dim] += rng.normal(0.0, cfg.noise_cm, size=out[b, :, :pose_dim].shape)
    return out


# -- optimisation -----------------------------------------------------------------------
def noam_factor(step: int, cfg: TrainConfig) -> float:
    """Multiplier of the base lr at (0-based) step `step`."""
    s = step + 1
    if s <= cfg.warmup:
        return s / cfg.warmup
    return max(math.sqrt(cfg.warmup / s), cfg.lr_floor / cfg.lr)


def make_optimizer(model: nn.Module, cfg: TrainConfig):
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: noam_factor(s, cfg))
    return opt, sched


def train_step(model: MotionFlow, module: nn.Module, opt: torch.optim.Optimizer, sched: Any,
               batch: torch.Tensor, cfg: TrainConfig) -> float:
    """One optimiser step on `batch` (raw cm windows).  `module` is the model or its DDP
    wrapper (whose forward is `log_prob`).  Returns the loss (nats/dim) before the step;
    raises on a non-finite loss *before* touching any parameter."""
    model.train()
    opt.zero_grad(set_to_none=True)
    loss = -module(batch).mean() / model.pose_dim
    value = float(loss.detach())
    if not math.isfinite(value):
        raise FloatingPointError(value)
    loss.backward()
    if cfg.clip_value > 0:
        torch.nn.utils.clip_grad_value_(model.parameters(), cfg.clip_value)
    if cfg.clip_norm > 0:
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.clip_norm)
    opt.step()
    sched.step()
    return value


@torch.no_grad()
def evaluate_nll(model: MotionFlow, windows: np.ndarray, batch_size: int, device: torch.device) -> dict:
    """Validation NLL without dropout (eval mode, no gradients) over `windows`."""
    from .metrics.errors import dataset_nll

    r = dataset_nll(model, windows, batch_size, device=device)
    return {"nll_nats_per_dim": r["nats_per_dim"], "nll_nats_per_frame": r["nats_per_frame"],
            "nll_bits_per_frame": r["bits_per_frame"]}


def broadcast_module(model: nn.Module) -> None:
    """Copy rank 0's parameters and buffers (ActNorm's init included) to every rank."""
    import torch.distributed as dist

    for t in list(model.parameters()) + list(model.buffers()):
        dist.broadcast(t.data, src=0)


# -- checkpoints ------------------------------------------------------------------------
def _rng_state() -> dict:
    np_state = np.random.get_state()
    return {"python": random.getstate(), "numpy": [np_state[0], np_state[1].tolist(), *np_state[2:]],
            "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []}


def _set_rng_state(state: dict) -> None:
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state((n[0], np.asarray(n[1], dtype=np.uint32), *n[2:]))
    torch.set_rng_state(state["torch"])
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: Path, model: MotionFlow, train_cfg: TrainConfig, step: int, opt: Any, sched: Any,
                    best_val: float, data_summary: dict, wall_s: float) -> None:
    """Self-describing checkpoint, written atomically (temp file + rename)."""
    ckpt = {
        "format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
        "model_config": model.config.to_dict(), "train_config": asdict(train_cfg),
        "skeleton": model.skeleton.to_dict(),
        "mean": model.mean.double().cpu().tolist(), "std": model.std.double().cpu().tolist(),
        "step": step, "model": model.state_dict(),
        "optimizer": opt.state_dict() if opt is not None else None,
        "scheduler": sched.state_dict() if sched is not None else None,
        "rng": _rng_state(), "best_val_nll": best_val, "data": data_summary, "wall_s": wall_s,
    }
    save_with(path, lambda tmp: torch.save(ckpt, tmp))


def _read_checkpoint(path: str | Path, map_location: Any = "cpu") -> dict:
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "checkpoint not found")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises many types for a foreign or truncated file
        raise InputFileError(path, f"not a graphmoglow checkpoint ({type(e).__name__})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise InputFileError(path, "not a graphmoglow checkpoint (no format marker)")
    if ckpt.get("format_version", 0) > CHECKPOINT_VERSION:
        raise InputFileError(path, f"checkpoint format {ckpt['format_version']} is newer than this graphmoglow")
    return ckpt


def _model_from(ckpt: dict, path: Path) -> MotionFlow:
    try:
        config = ModelConfig.from_dict(ckpt["model_config"])
        skeleton = Skeleton.from_dict(ckpt["skeleton"])
        model = build_model(config, skeleton, np.asarray(ckpt["mean"]), np.asarray(ckpt["std"]))
        model.load_state_dict(ckpt["model"], strict=True)
    except (GraphMoGlowError, KeyError, RuntimeError, TypeError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputFileError(path, f"checkpoint does not match its model config: {first}") from None
    return model


def load_checkpoint(path: str | Path, map_location: Any = "cpu") -> tuple[MotionFlow, dict]:
    """(model in eval mode, info) from a checkpoint written by `graphmoglow train`.

    `info`: model_config, train_config, skeleton (dict), mean, std, step, best_val_nll,
    data (meta summary), wall_s, path."""
    path = Path(path)
    ckpt = _read_checkpoint(path, map_location)
    model = _model_from(ckpt, path).to(map_location if isinstance(map_location, (str, torch.device)) else "cpu")
    model.eval()
    info = {k: ckpt.get(k) for k in ("model_config", "train_config", "skeleton", "mean", "std", "step",
                                     "best_val_nll", "data", "wall_s")}
    info["path"] = str(path)
    return model, info


# -- logging ----------------------------------------------------------------------------
LOG_FIELDS = ["step", "lr", "train_nll", "val_nll", "val_bits_per_frame", "steps_per_s", "wall_s"]


def _trim_log(path: Path, upto: int) -> None:
    """Keep the CSV rows of steps <= `upto` (rows past the resumed checkpoint were lost)."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("step", "").isdigit() and int(r["step"]) <= upto]

    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, LOG_FIELDS)
            w.writeheader()
            w.writerows(rows)

    save_with(path, write)


class RunLog:
    """CSV (always) and TensorBoard (if installed) logs of rank 0."""

    def __init__(self, run: Path, enabled: bool):
        self.enabled = enabled
        self.path = run / "log.csv"
        self.tb = None
        if not enabled:
            return
        if not self.path.exists():
            with open(self.path, "w", newline="") as f:
                csv.DictWriter(f, LOG_FIELDS).writeheader()
        try:
            from torch.utils.tensorboard import SummaryWriter  # needs the optional package

            self.tb = SummaryWriter(str(run / "tb"))
        except Exception:
            self.tb = None

    def row(self, **values: Any) -> None:
        if not self.enabled:
            return
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, LOG_FIELDS).writerow({k: values.get(k, "") for k in LOG_FIELDS})
        if self.tb is not None:
            for k in ("lr", "train_nll", "val_nll", "val_bits_per_frame", "steps_per_s"):
                if values.get(k) not in (None, ""):
                    self.tb.add_scalar(k, float(values[k]), int(values["step"]))

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


# -- the loop ---------------------------------------------------------------------------
def _pick_device(name: str, local_rank: int) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise GraphMoGlowError("--device cuda requested but no CUDA device is available")
        return torch.device("cuda", local_rank)
    if name != "cpu":
        raise GraphMoGlowError(f"unknown device {name!r}; use auto, cpu or cuda")
    return torch.device("cpu")


def _val_subset(val: np.ndarray, n: int) -> np.ndarray:
    if n <= 0 or len(val) <= n:
        return val
    return val[np.linspace(0, len(val) - 1, n).round().astype(np.int64)]


def _same_model_config(a: dict, b: dict) -> list[str]:
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


def train(model_cfg: ModelConfig, train_cfg: TrainConfig, data_dir: str | Path, out: str | Path,
          resume: bool = False, device: str = "auto", bf16: bool = False, progress: bool = True) -> dict:
    """Train (or resume) a run; returns a summary dict (step, best val NLL, wall s, paths)."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    dev = _pick_device(device, local_rank)
    distributed = world > 1
    if distributed and not dist.is_initialized():
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    is_main = rank == 0
    run = Path(out)
    data = load_training_data(data_dir)
    if len(data.val) == 0:
        raise InputFileError(data.path / "val.npz", "has no windows (validation needs some)")
    if data.train.shape[1] <= model_cfg.history:
        raise InputFileError(data.path / "train.npz",
                             f"windows of {data.train.shape[1]} frames are too short for history {model_cfg.history}")

    random.seed(train_cfg.seed)
    np.random.seed(train_cfg.seed)
    torch.manual_seed(train_cfg.seed)
    model = build_model(model_cfg, data.skeleton, data.mean, data.std).to(dev)
    model.set_bf16(bf16)
    opt, sched = make_optimizer(model, train_cfg)
    start, best_val, wall_prev = 0, math.inf, 0.0

    last = run / "last.pt"
    if resume:
        ckpt = _read_checkpoint(last, map_location=dev)
        diff = _same_model_config(ckpt["model_config"], model_cfg.to_dict())
        if diff:
            raise GraphMoGlowError(f"{last}: --resume with a different model config ({', '.join(diff)} differ)")
        for k in ("batch_size", "seed"):
            if ckpt["train_config"].get(k) != getattr(train_cfg, k):
                raise GraphMoGlowError(f"{last}: --resume with a different {k} would not continue the same run")
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        _set_rng_state(ckpt["rng"])
        start, best_val, wall_prev = int(ckpt["step"]), float(ckpt["best_val_nll"]), float(ckpt.get("wall_s", 0.0))
        if is_main:
            _trim_log(run / "log.csv", start)
    elif is_main and last.exists():
        raise GraphMoGlowError(f"{run} already holds a run (last.pt); use --resume or another --out")

    batches = WindowBatches(len(data.train), train_cfg.batch_size, train_cfg.seed, world, rank)
    if not bool(next(m for m in model.modules() if hasattr(m, "initialized")).initialized):
        # ActNorm's data-dependent init on the first *global* batch, by rank 0 only.
        if is_main:
            gb = WindowBatches(len(data.train), train_cfg.batch_size, train_cfg.seed).indices(0)
            x0 = augment(data.train[gb], gb, 0, train_cfg, data.skeleton)
            state = torch.get_rng_state()
            model.data_init(torch.from_numpy(x0).to(dev))
            torch.set_rng_state(state)  # the init pass must not shift the dropout stream
    if distributed:
        broadcast_module(model)
        from torch.nn.parallel import DistributedDataParallel

        module: nn.Module = DistributedDataParallel(model, device_ids=[local_rank] if dev.type == "cuda" else None)
    else:
        module = model

    val = _val_subset(data.val, train_cfg.val_windows)
    summary = data.summary()
    if is_main:
        run.mkdir(parents=True, exist_ok=True)
    log = RunLog(run, is_main)
    bar = None
    if progress and is_main:
        from tqdm import tqdm

        bar = tqdm(total=train_cfg.steps, initial=start, desc=f"train {model_cfg.model}", dynamic_ncols=True)
    t0 = time.perf_counter()
    t_rate, s_rate = t0, start
    step = start
    try:
        for step in range(start, train_cfg.steps):
            idx = batches.indices(step)
            x = torch.from_numpy(augment(data.train[idx], idx, step, train_cfg, data.skeleton)).to(dev)
            lr = opt.param_groups[0]["lr"]
            try:
                loss = train_step(model, module, opt, sched, x, train_cfg)
            except FloatingPointError as e:
                saved = _saved_step(last)
                good = f"{last} (step {saved[0]}), intact" if saved else "none written yet"
                raise GraphMoGlowError(
                    f"loss is {e.args[0]} at step {step + 1}; stopped. Last good checkpoint: {good}") from None
            done = step + 1
            now = time.perf_counter()
            wall = wall_prev + now - t0
            rate = (done - s_rate) / max(now - t_rate, 1e-9)
            row: dict[str, Any] = {}
            if done % train_cfg.eval_every == 0 or done == train_cfg.steps:
                stats = evaluate_nll(model, val, train_cfg.batch_size, dev)
                row.update(val_nll=f"{stats['nll_nats_per_dim']:.6f}",
                           val_bits_per_frame=f"{stats['nll_bits_per_frame']:.3f}")
                if stats["nll_nats_per_dim"] < best_val:
                    best_val = stats["nll_nats_per_dim"]
                    if is_main:
                        save_checkpoint(run / "best.pt", model, train_cfg, done, opt, sched, best_val, summary, wall)
            if row or done % train_cfg.log_every == 0:
                log.row(step=done, lr=f"{lr:.6g}", train_nll=f"{loss:.6f}", steps_per_s=f"{rate:.3f}",
                        wall_s=f"{wall:.1f}", **row)
                t_rate, s_rate = now, done
            if is_main and (done % train_cfg.ckpt_every == 0 or done == train_cfg.steps):
                save_checkpoint(last, model, train_cfg, done, opt, sched, best_val, summary, wall)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.3f}", nll=row.get("val_nll", "-"), it_s=f"{rate:.2f}")
    finally:
        if bar is not None:
            bar.close()
        log.close()
    if distributed:
        dist.barrier()
    return {"step": train_cfg.steps if train_cfg.steps > start else start, "best_val_nll": best_val,
            "wall_s": wall_prev + time.perf_counter() - t0, "last": str(last), "best": str(run / "best.pt")}


def _saved_step(path: Path) -> Optional[tuple[int]]:
    if not path.exists():
        return None
    try:
        return (int(_read_checkpoint(path)["step"]),)
    except GraphMoGlowError:
        return None


# -- command line -----------------------------------------------------------------------
def add_train_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="prepared data folder (graphmoglow prepare)")
    parser.add_argument("--model", required=True, choices=MODELS)
    parser.add_argument("--preset", default="cpu", choices=list(PRESETS),
                        help="paper = the paper's hyperparameters; cpu = <= 30 min on 2 cores; tiny = seconds")
    parser.add_argument("--steps", type=int, help="total optimiser steps (overrides the preset)")
    parser.add_argument("--out", help="run folder (default runs/<model>-<preset>)")
    parser.add_argument("--resume", action="store_true", help="continue RUN/last.pt exactly")
    parser.add_argument("--bf16", action="store_true", help="bfloat16 autocast for LSTMs and graph convs")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--config", help="JSON or TOML file of settings ({model: {...}, train: {...}} or flat)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override one setting, e.g. --set hidden=256 --set train.lr=5e-4")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar")


def train_command(args: argparse.Namespace) -> int:
    mc, tc = resolve_config(args.model, args.preset, args.config, args.set, args.steps, args.seed)
    out = args.out or f"runs/{args.model}-{args.preset}"
    result = train(mc, tc, args.data, out, resume=args.resume, device=args.device, bf16=args.bf16,
                   progress=not args.no_progress)
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(result))
    return 0
