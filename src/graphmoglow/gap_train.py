"""Training a `gapflow.GapFlow`: the job `GapTrainConfig` / `train_gap` and ``graphmoglow train-gap``.

Each step draws a batch of training windows (mirrored / time-reversed with p = 0.5, as `train`
does: `data.augment`), one random hidden-marker mask per window (`masks.training_mask`: the
kinds of gaps filling meets), and minimises the negative log-likelihood of the hidden
coordinates given the rest (nats per hidden coordinate, cm space).  Every `eval_every` steps it
fills a fixed set of validation masks (the paper protocol and 1-s gaps x right arm, left leg,
both, 4 random; the mean of `eval_samples` draws) and keeps the checkpoint with the lowest mean
validation error as ``best.pt`` -- the model that is shipped; ``last.pt`` holds the optimiser,
schedule and RNG, and ``--resume`` goes on from it (the same batches, masks and noise as an
unbroken run: all are drawn from (seed, step)).  Runs stop at `steps` or after `time_budget_min`.
`exclude`: clips whose name contains this text are left out of training and validation (the
out-of-content study: train without a style, fill that style).

    graphmoglow train-gap --data prepared/bandai --out out/gap --time-budget-min 60

Where it sits: a job above `gapflow` and `data`, beside `train`; its checkpoint is the
`checkpoint` format with ``kind: gapflow`` (`gapflow_io`).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from .batches import augment
from .data import load_prepared
from .errors import GraphMoGlowError
from .gapflow import GapFlowConfig, build_gapflow
from .gapflow_io import load_gapflow_run, save_gapflow
from .masks import protocol_mask, training_mask
from .precision import add_precision_arguments, cpu_name, resolve_precision
from .reconstruction.chosen import JOINT_START

#: a GapFlow's base name -> the baseline fitted for it (`starts.parse_start` syntax)
BASES = {"joint_gaussian": JOINT_START}

#: the validation settings a run is scored and selected on: (joints, mask kind)
EVAL_SETTINGS = tuple((j, k) for k in ("paper", "gap1") for j in ("right_arm", "left_leg", "right_arm+left_leg", "random4"))


@dataclass
class GapTrainConfig:
    """One GapFlow training run.

    Arguments:
        data: prepared data folder.
        out: run folder (``last.pt``, ``best.pt``, ``log.jsonl``).
        steps: total optimiser steps (the schedule's length).
        time_budget_min: stop after this many minutes (0 = no limit); `--resume` goes on.
        batch_size: windows per step.
        lr: peak learning rate (Adam; 200 warm-up steps, cosine to 5 % at `steps`).
        mean_weight: weight of the mean head's squared error (per hidden coordinate, standardised
            units) beside the negative log-likelihood.
        eval_every: steps between validation fills (and checkpoints).
        eval_samples: draws averaged per validation fill.
        seed: run seed (batches, masks, noise, initialisation).
        exclude: leave out clips whose name contains this (train and validation).
        precision: auto | fp32 | bf16 (`precision.resolve_precision`).
        resume: go on from ``out/last.pt``.
        stop_after: stop after this many steps of this run (0 = none), a checkpoint written.
        model: `GapFlowConfig` fields.
    """

    data: str = "prepared/bandai"
    out: str = "out/gap"
    steps: int = 6000
    time_budget_min: float = 0.0
    batch_size: int = 32
    lr: float = 1e-3
    mean_weight: float = 1.0
    eval_every: int = 500
    eval_samples: int = 8
    seed: int = 0
    exclude: str = ""
    precision: str = "auto"
    resume: bool = False
    stop_after: int = 0
    model: dict = field(default_factory=dict)


def _lr_factor(step: int, total: int, warmup: int = 200) -> float:
    if step < warmup:
        return (step + 1) / warmup
    p = min(1.0, (step - warmup) / max(1, total - warmup))
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * p))


def kept_clip_arrays(data, split: str, exclude: str) -> list[np.ndarray]:
    """The full clips (T_i, D) of `split` a run keeps (`PreparedData.kept_clips`)."""
    return [c for c, k in zip(data.clips(split), data.kept_clips(split, exclude)) if k]


def _train_windows(data, exclude: str):
    """The training split's lazy windows and the indices of those of kept clips."""
    windows = data.window_dataset("train")
    return windows, np.nonzero(data.kept_clips("train", exclude)[windows.index.window_clip])[0]


def validation_set(data, exclude: str = "", seed: int = 1, every: int = 2) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """[(joints, kind, windows (N, W, D) cm, hidden (N, W, M))] of `EVAL_SETTINGS` on every
    `every`-th window of the validation split (without the `exclude` clips), masks of seed `seed`."""
    keep = data.kept_clips("val", exclude)[data.split("val")["window_clip"]]
    windows = data.windows("val")[keep][::every].astype(np.float32)
    n, t_len, _ = windows.shape
    return [(j, k, windows, protocol_mask(j, data.skeleton, n, t_len, 10, k, data.fps, seed)) for j, k in EVAL_SETTINGS]


@torch.no_grad()
def validation_errors(model, settings, samples: int, seed: int = 0, estimate: str = "draws") -> dict[str, float]:
    """Mean hidden-marker error (cm) of the fill (`gapfill.gap_fill`: the mean of `samples` draws,
    or with ``estimate="head"`` the mean head), per setting, and their mean."""
    from .reconstruction.gapfill import gap_fill

    out = {}
    for joints, kind, windows, hidden in settings:
        filled, _ = gap_fill(model, windows, hidden, samples=samples, seed=seed, estimate=estimate, bones=False)
        d = np.linalg.norm((filled - windows)[..., : model.pose_dim].reshape(*hidden.shape, 3), axis=-1)
        out[f"{joints}/{kind}"] = float(d[hidden].mean())
    out["mean"] = float(np.mean(list(out.values())))
    return out


def _batch(windows, train_ids: np.ndarray, step: int, cfg: GapTrainConfig, skeleton, model=None):
    rng = np.random.default_rng([cfg.seed, step])
    idx = train_ids[rng.choice(len(train_ids), size=cfg.batch_size, replace=False)]
    aug = SimpleNamespace(mirror=True, reverse=True, noise_cm=0.0, seed=cfg.seed)
    clips = augment(windows, idx, step, aug, skeleton)
    hidden = np.stack([training_mask(np.random.default_rng([cfg.seed, step, b, 7]), clips.shape[1], skeleton)
                       for b in range(len(idx))])
    noise = rng.standard_normal((len(idx), clips.shape[1], skeleton.pose_dim)).astype(np.float32)
    base = None
    if model is not None and model.config.base != "none":
        from .reconstruction.gapfill import base_fill

        base = torch.from_numpy(base_fill(model, clips, hidden))
    return torch.from_numpy(clips), torch.from_numpy(hidden), torch.from_numpy(noise), base


def _set_resid_scale(model, data, cfg: GapTrainConfig, batches: int = 16) -> None:
    """`GapFlow.resid_scale` from `batches` training batches (of steps 10^9 + b: not the run's own):
    the RMS of what the base fill gets wrong, per standardised coordinate, floored at 1e-3."""
    windows, ids = _train_windows(data, cfg.exclude)
    total = torch.zeros(model.pose_dim, dtype=torch.float64)
    count = torch.zeros(model.pose_dim, dtype=torch.float64)
    for b in range(batches):
        clips, hidden, _, base = _batch(windows, ids, 10**9 + b, cfg, data.skeleton, model)
        err = ((clips - base) / model.std)[..., : model.pose_dim].double()
        h3 = hidden.repeat_interleave(3, dim=-1)
        total += (err * err * h3).sum(dim=(0, 1))
        count += h3.sum(dim=(0, 1))
    scale = torch.sqrt(total / count.clamp(min=1)).where(count > 0, torch.ones_like(total))
    model.resid_scale.copy_(scale.clamp(min=1e-3).float())


def _setup(cfg: GapTrainConfig, data, bf16: bool):
    out = Path(cfg.out)
    if cfg.resume and (out / "last.pt").is_file():
        model, opt_state, run = load_gapflow_run(out / "last.pt")
        model.set_bf16(bf16)
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        opt.load_state_dict(opt_state)
        return model, opt, run
    if cfg.resume:
        print(f"train-gap: no {out / 'last.pt'} to resume; starting", flush=True)
    torch.manual_seed(cfg.seed)
    model = build_gapflow(GapFlowConfig.from_dict(cfg.model), data.skeleton, data.mean, data.std, bf16=bf16)
    if model.config.base != "none":  # fitted on the run's own training clips
        from .gapflow_io import attach_base
        from .reconstruction.starts import fit_baseline, parse_start

        name, kw = parse_start(BASES[model.config.base])
        filler = fit_baseline(name, kept_clip_arrays(data, "train", cfg.exclude), kw)
        attach_base(model, {"name": name, "arrays": filler.to_arrays(compact=True)})
        _set_resid_scale(model, data, cfg)
    return model, torch.optim.Adam(model.parameters(), lr=cfg.lr), {"step": 0, "best": float("inf"), "wall_s": 0.0}


def train_gap(cfg: GapTrainConfig) -> dict:
    """Train (or go on training) a GapFlow; returns the run's summary (also ``out/summary.json``)."""
    data = load_prepared(cfg.data)
    skeleton = data.skeleton
    precision = resolve_precision(cfg.precision, "cpu")
    model, opt, run = _setup(cfg, data, precision == "bf16")
    windows, train_ids = _train_windows(data, cfg.exclude)
    if len(train_ids) < cfg.batch_size:
        raise GraphMoGlowError(f"only {len(train_ids)} training windows for a batch of {cfg.batch_size}")
    settings = validation_set(data, cfg.exclude)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"train_config": asdict(cfg), "precision": precision, "cpu": cpu_name(),
            "data": {"root": cfg.data, "fps": data.fps, "train_windows": int(len(train_ids))}}
    print(f"train-gap: {sum(p.numel() for p in model.parameters()) / 1e6:.2f} M parameters, "
          f"{len(train_ids)} windows, precision {precision}, {cpu_name()}", flush=True)
    t0, wall0, step = time.perf_counter(), run["wall_s"], run["step"]
    first = step
    model.train()
    while step < cfg.steps:
        if cfg.time_budget_min and (time.perf_counter() - t0) / 60 >= cfg.time_budget_min:
            break
        if cfg.stop_after and step - first >= cfg.stop_after:
            break
        for g in opt.param_groups:
            g["lr"] = cfg.lr * _lr_factor(step, cfg.steps)
        clips, hidden, noise, base = _batch(windows, train_ids, step, cfg, skeleton, model)
        nll, err2 = model.losses(clips, hidden, noise, base)
        loss = nll + cfg.mean_weight * err2
        if not torch.isfinite(loss):
            raise GraphMoGlowError(f"train-gap: the loss is {loss.item()} at step {step}; try a lower --lr")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        step += 1
        if step % 50 == 0:
            print(f"step {step} loss {loss.item():.4f} ({(time.perf_counter() - t0) / max(1, step - first):.2f} s/step)",
                  flush=True)
        if step % cfg.eval_every == 0 or step == cfg.steps:
            run = _evaluate(model, opt, settings, cfg, run, step, wall0 + time.perf_counter() - t0, meta, loss.item())
    run = _evaluate(model, opt, settings, cfg, run, step, wall0 + time.perf_counter() - t0, meta, None) \
        if run.get("evaluated") != step else run
    summary = {"step": step, "best_val_error_cm": run["best"], "best_step": run.get("best_step"),
               "wall_s": run["wall_s"], "precision": precision, "cpu": cpu_name()}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def _evaluate(model, opt, settings, cfg, run, step, wall_s, meta, loss):
    model.eval()
    errors = validation_errors(model, settings, cfg.eval_samples)
    if model.head is not None:
        head = validation_errors(model, settings, cfg.eval_samples, estimate="head")
        errors["head_mean"] = head["mean"]
    model.train()
    run = {**run, "step": step, "wall_s": wall_s, "evaluated": step}
    line = {"step": step, "loss": loss, "val_error_cm": errors, "wall_s": round(wall_s, 1)}
    print(json.dumps(line), flush=True)
    with open(Path(cfg.out) / "log.jsonl", "a") as f:
        f.write(json.dumps(line) + "\n")
    if errors["mean"] < run["best"]:
        run.update(best=errors["mean"], best_step=step)
        save_gapflow(Path(cfg.out) / "best.pt", model, {**meta, "step": step, "val_error_cm": errors, "wall_s": wall_s})
    save_gapflow(Path(cfg.out) / "last.pt", model, {**meta, "step": step, "val_error_cm": errors, "wall_s": wall_s},
                 optimizer=opt.state_dict(), run=run)
    return run


def _parse_model_set(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise GraphMoGlowError(f"--set {item!r}: expected key=value")
        out[key] = json.loads(value) if value[:1] in "[0123456789-" else value
    return out


def add_train_gap_arguments(p: argparse.ArgumentParser) -> None:
    d = GapTrainConfig()
    p.add_argument("--data", default=d.data, help=f"prepared data folder (default {d.data})")
    p.add_argument("--out", default=d.out, help=f"run folder (default {d.out})")
    p.add_argument("--steps", type=int, default=d.steps, help=f"optimiser steps, the schedule's length (default {d.steps})")
    p.add_argument("--time-budget-min", type=float, default=d.time_budget_min, help="stop after this many minutes (0 = none)")
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--mean-weight", type=float, default=d.mean_weight, help="weight of the mean head's squared error")
    p.add_argument("--eval-every", type=int, default=d.eval_every)
    p.add_argument("--eval-samples", type=int, default=d.eval_samples)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--exclude", default=d.exclude, help="leave out clips whose name contains this text")
    p.add_argument("--resume", action="store_true", help="go on from OUT/last.pt")
    p.add_argument("--stop-after", type=int, default=d.stop_after, help="stop after this many steps of this run (0 = none)")
    p.add_argument("--set", dest="model", action="append", default=[], metavar="KEY=VALUE",
                   help="GapFlow config field (width, dilations, steps, hidden, layers)")
    add_precision_arguments(p)


def train_gap_command(args: argparse.Namespace) -> int:
    from .cli import config_from_args

    args.model = _parse_model_set(args.model)
    print(json.dumps(train_gap(config_from_args(GapTrainConfig, args)), indent=1))
    return 0
